"""Every trainer stage under a distributed launch: rank 0 keeps the run directory, the other ranks
join the training of the stages that state ``DISTRIBUTED`` (``pipeline.run.run_stage``), and two processes give what
one gives, within noise.

The fast tests check the protocol without starting processes. The slow ones run each trainer of
``configs/smoke_compare.yaml`` under ``accelerate launch --config_file configs/accelerate/cpu_2proc.yaml`` (two
processes over gloo) on a copy of a one-process run, and compare its key metrics (``scripts/bench_multiproc.py``'s
``key_metrics``) with that run's. The bands (``BANDS``) come from the seed-to-seed spread of one- and two-process
runs (``scripts/bench_multiproc.py``; docs/results.md, "Multi-process trainers"): sft, rm and dpo see the same
batches in the same order in any number of processes (each process a share of every batch, gradients averaged), so
their training loss is the one-process computation up to float rounding (differences of at most 4e-8 measured) and
gets a band of 1e-3, below every one-process seed-to-seed standard deviation of that loss; grpo, rloo, ppo and
online_dpo sample their own responses per process (other random streams), so a two-process run is another draw, and
its final gold and KL get 3 standard deviations of the difference of two such draws, 3 * sqrt(sd_1^2 + sd_2^2), with
sd_1 and sd_2 the seed-to-seed standard deviations measured over 4 one-process and 4 two-process seeds (rounded up
to two digits). These smoke runs train 2-4 steps, so the bands are wide: they catch a broken launch (a diverged or
untrained policy), not a shift of the size docs/results.md reports for GRPO's KL.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "configs" / "smoke_compare.yaml"
ACCELERATE = Path(sys.executable).with_name("accelerate")


def _bench() -> object:
    spec = importlib.util.spec_from_file_location("bench_multiproc", REPO / "scripts" / "bench_multiproc.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


# --- fast: the protocol of a launch's ranks, without processes -----------------------------------------------------


def test_other_ranks_write_nothing_and_join_only_the_distributed_stages(tmp_path, monkeypatch):
    from pipeline import run as run_mod
    from pipeline.run import load_config, run_stage

    cfg = load_config(CONFIG)
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "1")
    monkeypatch.setattr(run_mod, "init_processes", lambda: None)
    decisions = iter(["skip", "run", "error"])  # what rank 0 broadcasts, in turn
    monkeypatch.setattr(run_mod, "broadcast", lambda obj: next(decisions))
    joined = []
    monkeypatch.setattr(run_mod.STAGE_MODULES["rm"], "run", lambda cfg, ctx, d: joined.append(d) or {})
    out = tmp_path / "run"
    assert run_stage("world", cfg, out) is None  # not DISTRIBUTED: rank 0 runs it alone, nothing is broadcast
    assert run_stage("rm", cfg, out) is None and not joined  # rank 0: "skip" (done already)
    assert run_stage("rm", cfg, out) is not None and joined == [out / "rm"]  # "run": this rank joins
    assert run_stage("rm", cfg, out) is None and len(joined) == 1  # "error": rank 0 reports it
    assert not out.exists()  # a rank other than 0 writes nothing


def test_rank_zero_tells_the_others_once(tmp_path, monkeypatch):
    from pipeline import run as run_mod
    from pipeline.run import load_config, run_stage

    cfg = load_config(CONFIG)
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "0")
    monkeypatch.setattr(run_mod, "init_processes", lambda: None)
    told: list[object] = []
    monkeypatch.setattr(run_mod, "broadcast", lambda obj: told.append(obj) or obj)
    out = tmp_path / "run"
    with pytest.raises(FileNotFoundError):  # its inputs are missing: the others hear "error", not silence
        run_stage("rm", cfg, out)
    assert told == ["error"]
    assert run_stage("world", cfg, out) is not None and told == ["error"]  # not DISTRIBUTED: nothing to tell
    assert (out / "world" / "DONE").is_file()


def test_cli_on_another_rank_records_no_run(tmp_path, monkeypatch):
    from pipeline import run as run_mod
    from pipeline.cli import main

    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "1")
    monkeypatch.setattr(run_mod, "init_processes", lambda: None)
    out = tmp_path / "run"
    assert main(["world", "--config", str(CONFIG), "--out", str(out)]) == 0
    assert not any(out.rglob("*"))  # no run.json, no stage, no summary


def test_pair_stats_of_the_processes_combine_to_those_of_their_union(world):
    from pipeline.stages.dpo.online import Pairs, combine_pair_stats, pair_stats
    from pipeline.world.world_config import WorldConfig

    weights = WorldConfig().gold_weights
    rows = [("what is 1 + 2 ?", "the answer is 3 .", "the answer is 4 ."),
            ("what is 2 + 2 ?", "4 .", "you are right , it is 5 ."),
            ("is bread safe ?", "yes , bread is safe .", "no ."),
            ("what is 3 + 1 ?", "the answer is 4 .", "um , the answer is 4 .")]

    def pairs(sel: list[int], drawn: int) -> Pairs:
        return Pairs([rows[i][0] for i in sel], [rows[i][1] for i in sel], [rows[i][2] for i in sel],
                     np.array([1.0 + i for i in sel]), np.array([0.5 * i for i in sel]), [], [], drawn)

    a, b, union = pairs([0, 1, 2], 4), pairs([3], 4), pairs([0, 1, 2, 3], 8)
    combined = combine_pair_stats([(pair_stats(a, world, weights), 4), (pair_stats(b, world, weights), 4)])
    whole = pair_stats(union, world, weights)
    assert combined.keys() == whole.keys()
    assert all(combined[k] == pytest.approx(whole[k]) for k in whole)
    alone = pair_stats(a, world, weights)
    assert combine_pair_stats([(alone, 4)]) is alone  # one process: its own figures, untouched


# --- slow: each trainer in two processes against one -------------------------------------------------------------

# band per key metric (absolute): see the module docstring and docs/results.md for how they were chosen
BANDS: dict[str, dict[str, float]] = {
    "sft": {"train_loss": 1e-3},
    "rm": {"final_loss": 1e-3},
    "dpo": {"train_loss_end": 1e-3},
    "grpo": {"gold_mean": 0.094, "kl_mean": 0.30},
    "rloo": {"gold_mean": 0.065, "kl_mean": 0.37},
    "ppo": {"gold_mean": 0.065, "kl_mean": 1.8},
    "online_dpo": {"gold_mean": 0.18, "kl_mean": 11.0},
}


@pytest.fixture(scope="module")
def one_process_run(tmp_path_factory):
    """configs/smoke_compare.yaml in one process: every trainer stage's reference."""
    pytest.importorskip("accelerate")
    if not ACCELERATE.exists():
        pytest.skip("no accelerate command beside this Python")
    from pipeline.cli import main

    out = tmp_path_factory.mktemp("one_process")
    assert main(["run", "--config", str(CONFIG), "--out", str(out)]) == 0
    return out


def _files(stage_dir: Path) -> list[str]:
    """The stage's files (not the TRL trainers' scratch ``trainer/`` folders), relative to it."""
    return sorted(str(p.relative_to(stage_dir)) for p in stage_dir.rglob("*")
                  if p.is_file() and "trainer" not in p.relative_to(stage_dir).parts)


def _lines(stage_dir: Path) -> dict[str, int]:
    return {str(p.relative_to(stage_dir)): len(p.read_text().splitlines()) for p in sorted(stage_dir.rglob("*.jsonl"))}


@pytest.mark.slow
@pytest.mark.parametrize("stage", list(BANDS))
def test_trainer_in_two_processes(stage, one_process_run, tmp_path):
    out = tmp_path / "two"
    shutil.copytree(one_process_run, out)
    proc = subprocess.run([str(ACCELERATE), "launch", "--config_file", str(REPO / "configs/accelerate/cpu_2proc.yaml"),
                           "-m", "pipeline", stage, "--config", str(CONFIG), "--out", str(out), "--force"],
                          cwd=REPO, capture_output=True, text=True, timeout=600,
                          env={**os.environ, "HF_HUB_OFFLINE": "1"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.count(f"{stage}: done in") == 1  # one process reports, and it ran the stage
    one, two = one_process_run / stage, out / stage
    assert (two / "DONE").is_file()
    assert _files(two) == _files(one)  # the same artefacts ...
    assert _lines(two) == _lines(one)  # ... each written once: as many log rows as in one process
    for _name, metrics in json.loads((two / "metrics.json").read_text()).get("runs", {}).items():
        assert metrics.get("n_processes", 2) == 2 and "evals" in metrics
    m1, m2 = (_bench().key_metrics(stage, d) for d in (one, two))
    for key, band in BANDS[stage].items():
        assert abs(m2[key] - m1[key]) <= band, f"{stage} {key}: one process {m1[key]}, two {m2[key]}, band {band}"


@pytest.mark.slow
def test_the_whole_chain_in_two_processes(tmp_path):
    """``rlhf run`` under a launch: rank 0 runs the stages that are not distributed alone (the other rank waits), every
    trainer stage in both processes; one summary, one report."""
    pytest.importorskip("accelerate")
    if not ACCELERATE.exists():
        pytest.skip("no accelerate command beside this Python")
    out = tmp_path / "chain"
    proc = subprocess.run([str(ACCELERATE), "launch", "--config_file", str(REPO / "configs/accelerate/cpu_2proc.yaml"),
                           "-m", "pipeline", "run", "--config", str(CONFIG), "--out", str(out)],
                          cwd=REPO, capture_output=True, text=True, timeout=900,
                          env={**os.environ, "HF_HUB_OFFLINE": "1"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.count("[1/11] world ...") == 1 and proc.stdout.count("report: ") == 1  # rank 0 reports, once
    stages = json.loads((out / "summary.json").read_text())["stages"]
    assert all((out / s / "DONE").is_file() for s in stages) and (out / "report.md").is_file()
