"""Draws (pipeline.draws): the shared stages once, each draw's stages with its own seeds, the links between them,
and what a run over draws reports when draws fail."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import pytest

import pipeline.draws as draws
from pipeline.cli import main
from pipeline.evaluate import EvalConfig
from pipeline.run import RunConfig, shared_eval
from pipeline.runtime import executor, parallel
from pipeline.runtime.rundir import found_seed_dirs, seed_dir, seed_of

ROOT = Path(__file__).resolve().parents[2]
SMOKE = str(ROOT / "configs" / "smoke.yaml")
CHAIN = ("world", "pretrain", "sft", "prefs")


def test_draw_scope_splits_the_chain_at_draw_from():
    cfg = RunConfig(stages=CHAIN, seeds=(0, 1), draw_from="sft")
    assert draws.shared_stages(cfg) == ("world", "pretrain")
    assert draws.draw_stages(cfg) == ("sft", "prefs")
    whole = replace(cfg, draw_from="")
    assert draws.shared_stages(whole) == () and draws.draw_stages(whole) == CHAIN


def test_found_draw_directories_come_in_order_of_their_seed(tmp_path):
    for k in (10, 9, 100, 2):
        seed_dir(tmp_path, k).mkdir()
    (seed_dir(tmp_path, 9) / "DONE").touch()
    (seed_dir(tmp_path, 100) / "DONE").touch()
    (tmp_path / "seed-old").mkdir()  # not a draw's directory
    (tmp_path / "seed-5").touch()  # a file, not a directory
    assert [seed_of(d) for d in found_seed_dirs(tmp_path)] == [2, 9, 10, 100]
    assert [seed_of(d) for d in found_seed_dirs(tmp_path, "DONE")] == [9, 100]


def test_draw_from_outside_the_chain_is_one_line(tmp_path, capsys):
    assert main(["run", "--config", SMOKE, "--out", str(tmp_path / "r"), "--set", "draw_from=grpo"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"rlhf: error: {SMOKE}: draw_from: 'grpo' is not a stage of the chain") and \
        err.count("\n") == 1
    assert not (tmp_path / "r").exists()


def test_each_draw_has_its_own_seed_and_evaluation_seeds():
    cfg = RunConfig(stages=CHAIN, seeds=(0, 3), draw_from="prefs", policy_eval=EvalConfig())
    a, b = draws.draw_config(cfg, 0), draws.draw_config(cfg, 3)
    assert (a.seed, b.seed) == (0, 3) and a.stages == b.stages == ("prefs",) and not a.seeds
    assert len({a.eval.seed, b.eval.seed, shared_eval(a).seed, shared_eval(b).seed}) == 4
    assert shared_eval(b).seed != b.eval.seed  # the SFT baseline's stream stays apart from the policies'


def test_shared_stages_run_once_and_every_draw_links_them(tmp_path, monkeypatch):
    calls = []

    def fake_chain(cfg, out, force=False, log=print, verify=False):
        calls.append((cfg.seed, cfg.stages, out.name))
        for name in cfg.stages:
            (out / name).mkdir(parents=True, exist_ok=True)
            (out / name / "DONE").write_text("")
        return {}

    monkeypatch.setattr(draws, "run_chain", fake_chain)
    monkeypatch.setattr(draws, "compute_verdicts", lambda dirs, cfg: {"verdicts": [], "margin": None})
    monkeypatch.setattr(draws, "write_draws_summary", lambda cfg, out, stats, failed: {"seeds": list(cfg.seeds)})
    monkeypatch.setattr(draws, "render_report", lambda out, dirs, stats: out / "report.md")
    cfg = RunConfig(stages=CHAIN, seeds=(0, 1), draw_from="sft", parallel_draws=1, seed=7)
    draws.run_draws(cfg, tmp_path, log=lambda _: None)
    assert calls == [(7, ("world", "pretrain"), "shared"), (0, ("sft", "prefs"), "seed-0"),
                     (1, ("sft", "prefs"), "seed-1")]
    for k in (0, 1):
        link = tmp_path / f"seed-{k}" / "pretrain"
        assert link.is_symlink() and os.readlink(link) == os.path.join("..", "shared", "pretrain")
        assert (link / "DONE").exists()
    draws.run_draws(cfg, tmp_path, log=lambda _: None)  # again: the links are kept as they are
    assert (tmp_path / "seed-0" / "world").is_symlink()


def test_failed_draws_are_left_out_and_all_failed_is_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(draws, "run_chain", lambda *a, **k: {})
    monkeypatch.setattr(executor, "run_all", lambda job, cfg, out, force, verify, log: {1: "WorkerCrashedError: x"})
    seen = {}
    monkeypatch.setattr(draws, "compute_verdicts", lambda dirs, cfg: seen.setdefault("dirs", dirs) and {})
    monkeypatch.setattr(draws, "write_draws_summary", lambda cfg, out, stats, failed: {"failed": failed})
    monkeypatch.setattr(draws, "render_report", lambda out, dirs, stats: out / "report.md")
    cfg = RunConfig(stages=("sft",), seeds=(0, 1))
    assert draws.run_draws(cfg, tmp_path, log=lambda _: None) == {"failed": {1: "WorkerCrashedError: x"}}
    assert seen["dirs"] == [tmp_path / "seed-0"]
    with pytest.raises(draws.DrawsFailed, match="every draw failed: seed-1: WorkerCrashedError"):
        draws.run_draws(replace(cfg, seeds=(1,)), tmp_path, log=lambda _: None)


def test_a_resumed_run_gives_the_executor_only_the_draws_left(tmp_path, monkeypatch):
    """Draw 0 finished before (its stages done, its summary written), draw 1 stopped half-way, draw 2 never ran:
    the executor plans for 1 and 2 alone (a finished draw would hold a worker and its cores); ``force`` redoes all,
    and the verdicts still read every draw."""
    for name in ("sft", "prefs"):
        (tmp_path / "seed-0" / name).mkdir(parents=True)
        (tmp_path / "seed-0" / name / "DONE").write_text("")
    (tmp_path / "seed-0" / "summary.json").write_text("{}")
    (tmp_path / "seed-1" / "sft").mkdir(parents=True)
    (tmp_path / "seed-1" / "sft" / "DONE").write_text("")
    given, read = [], []
    monkeypatch.setattr(draws, "run_chain", lambda *a, **k: {})
    monkeypatch.setattr(executor, "run_all", lambda job, cfg, out, force, verify, log: given.append(cfg.seeds) or {})
    monkeypatch.setattr(draws, "compute_verdicts", lambda dirs, cfg: read.append(dirs) or {})
    monkeypatch.setattr(draws, "write_draws_summary", lambda cfg, out, stats, failed: {})
    monkeypatch.setattr(draws, "render_report", lambda out, dirs, stats: out / "report.md")
    cfg = RunConfig(stages=CHAIN, seeds=(0, 1, 2), draw_from="sft")
    draws.run_draws(cfg, tmp_path, log=lambda _: None)
    draws.run_draws(cfg, tmp_path, force=True, log=lambda _: None)
    assert given == [(1, 2), (0, 1, 2)] and read[0] == [tmp_path / f"seed-{k}" for k in (0, 1, 2)]
    assert draws.pending_draws(replace(cfg, seeds=(0,)), tmp_path) == ()


@pytest.mark.parametrize("threads, parallel_draws, seeds, plan", [
    (2, 0, 6, (2, 1)), (2, 1, 6, (1, 2)), (4, 0, 3, (3, 1)), (2, 0, 1, (1, 2)), (4, 2, 6, (2, 2)),
])
def test_local_draws_side_by_side_split_the_threads(threads, parallel_draws, seeds, plan, monkeypatch):
    monkeypatch.setattr(parallel, "shares_one_device", lambda: False)
    cfg = RunConfig(seeds=tuple(range(seeds)), threads=threads, parallel_draws=parallel_draws)
    assert executor.local_plan(cfg) == plan


def test_a_draw_in_a_worker_prefixes_its_lines(capsys):
    executor.Prefixed(4)("[1/3] rm ...")
    assert capsys.readouterr().out == "seed-4: [1/3] rm ...\n"


def test_draws_left_over_after_full_rounds_run_here_on_every_thread(tmp_path, monkeypatch):
    monkeypatch.setattr(parallel, "shares_one_device", lambda: False)
    sent, here = [], []
    monkeypatch.setattr(parallel, "map_runs", lambda fn, calls, workers, threads: sent.extend(
        (c[3], c[1].threads, workers, threads) for c in calls))

    def job(cfg, out, seed, force, verify, log):
        here.append((seed, cfg.threads))

    cfg = RunConfig(seeds=(0, 1, 2, 3, 4), threads=2)
    executor.run_all(job, cfg, tmp_path, False, False, lambda _: None)
    assert sent == [(k, 1, 2, 1) for k in (0, 1, 2, 3)] and here == [(4, 2)]


def test_a_draw_sharing_its_sft_model_reads_sft_from_its_own_step_0_evaluation():
    from pipeline.stats.verdicts import draw_sft_rows

    rows = {"ppo": {"ppo_b0.05 beta=None step=50": {"p": (0.9, 2.0)},
                    "ppo_b0.05 beta=None step=0": {"p": (0.4, 0.001), "q": (0.2, 0.0)}}}
    assert draw_sft_rows(rows) == {"p": (0.4, 0.0), "q": (0.2, 0.0)}
    assert draw_sft_rows({"ppo": {"ppo_b0.05 beta=None step=50": {"p": (0.9, 2.0)}}}) == {}
