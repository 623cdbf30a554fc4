"""Executors of draws (pipeline.runtime.executor): local in turn, or a Ray task each with a retry.

The fast tests check the config, the flags, the error lines and the driver's bookkeeping (with a stand-in for
Ray); the slow ones run the smoke chain's draws on a local Ray instance, in a subprocess of the command line
(the suite's conftest pins this process to one core), one with a worker killed in the middle of a stage."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import types
from dataclasses import replace
from pathlib import Path

import pytest

from pipeline.cli import _run_flag_overrides, build_parser, main
from pipeline.draws import draw_config
from pipeline.run import RunConfig, load_config, shared_eval
from pipeline.runtime import executor
from pipeline.runtime.manifest import chain_states

ROOT = Path(__file__).resolve().parents[2]
SMOKE = str(ROOT / "configs" / "smoke.yaml")


def test_local_runs_each_draw_in_turn_in_this_process(tmp_path):
    calls = []

    def job(cfg, out, seed, force, verify, log):
        calls.append((seed, force, verify, os.getpid()))

    cfg = RunConfig(seeds=(3, 1), parallel_draws=1)
    assert executor.run_all(job, cfg, tmp_path, True, False, print) == {}
    assert calls == [(3, True, False, os.getpid()), (1, True, False, os.getpid())]


@pytest.mark.parametrize("key, value, line", [
    ("executor", "dask", "executor must be one of local, ray, got 'dask'"),
    ("ray_cpus_per_draw", "-1", "ray_cpus_per_draw must be >= 0, got -1"),
    ("ray_gpus_per_draw", "-0.5", "ray_gpus_per_draw must be >= 0, got -0.5"),
])
def test_bad_executor_settings_are_one_line_naming_the_key(tmp_path, capsys, key, value, line):
    assert main(["run", "--config", SMOKE, "--out", str(tmp_path / "r"), "--set", f"{key}={value}"]) == 2
    assert capsys.readouterr().err == f"rlhf: error: {SMOKE}: {line}\n"
    assert not (tmp_path / "r").exists()


def test_missing_ray_is_one_line_exit_2_before_anything_is_written(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    out = tmp_path / "r"
    assert main(["run", "--config", SMOKE, "--seeds", "0,1", "--executor", "ray", "--out", str(out)]) == 2
    assert capsys.readouterr().err == 'rlhf: error: executor: ray is not installed (pip install -e ".[ray]")\n'
    assert not out.exists()


def test_one_draw_needs_no_ray(monkeypatch):
    """Without seeds there is nothing to distribute: the chain runs in this process, Ray or not."""
    monkeypatch.setitem(sys.modules, "ray", None)
    executor.check(RunConfig(executor="ray"))
    with pytest.raises(ValueError, match="ray is not installed"):
        executor.check(RunConfig(executor="ray", seeds=(0, 1)))


def test_run_flags_stand_for_config_keys():
    args = build_parser().parse_args(["run", "--config", SMOKE, "--out", "x", "--seeds", "0,1", "--executor", "ray",
                                      "--ray-address", "10.0.0.1:6379"])
    cfg = load_config(SMOKE, args.set + _run_flag_overrides(args))
    assert (cfg.seeds, cfg.executor, cfg.ray_address) == ((0, 1), "ray", "10.0.0.1:6379")
    plain = build_parser().parse_args(["run", "--config", SMOKE, "--out", "x"])
    assert _run_flag_overrides(plain) == []
    assert load_config(SMOKE, []).executor == "local"


def test_a_draw_asks_for_its_threads_or_one_cpu():
    assert executor.cpus_per_draw(RunConfig()) == 1
    assert executor.cpus_per_draw(RunConfig(threads=3)) == 3
    assert executor.cpus_per_draw(RunConfig(threads=3, ray_cpus_per_draw=2)) == 2


def test_a_failure_is_one_line_of_the_draws_own_exception():
    class Wrapped(Exception):  # as Ray's RayTaskError: a traceback of lines, the draw's exception in ``cause``
        cause = FileNotFoundError("seed-1/sft: missing\nmore")

    assert executor.one_line(Wrapped("Traceback\n  ...")) == "FileNotFoundError: seed-1/sft: missing"
    assert executor.one_line(RuntimeError("")) == "RuntimeError"


def _stand_in_ray(monkeypatch, initialized=False, cpus=2.0):
    """A module ``ray`` that runs each task at once in this process; what the driver asked of it is recorded."""
    seen = {"init": [], "shutdown": 0, "options": None}
    ray = types.ModuleType("ray")
    ray.is_initialized = lambda: initialized
    ray.init = lambda **kw: seen["init"].append(kw)
    ray.cluster_resources = lambda: {"CPU": cpus, "GPU": 1.0}
    ray.shutdown = lambda: seen.__setitem__("shutdown", seen["shutdown"] + 1)

    class Ref:  # an object reference: hashable, by identity
        error: Exception | None = None
        value: object = None

    class Task:
        def options(self, **kw):
            seen["options"] = kw
            return self

        def remote(self, job, cfg, out, seed, force, verify):
            ref = Ref()
            try:
                ref.value = job(cfg, out, seed, force=force, verify=verify, log=print)
            except Exception as e:
                ref.error = e
            return ref

    ray.remote = lambda fn: Task()
    ray.wait = lambda refs, num_returns: (refs[:1], refs[1:])

    def get(ref):
        if ref.error is not None:
            raise ref.error
        return ref.value

    ray.get = get
    monkeypatch.setitem(sys.modules, "ray", ray)
    return seen


def test_ray_driver_names_a_failed_draw_keeps_the_others_and_shuts_its_instance_down(tmp_path, monkeypatch):
    seen = _stand_in_ray(monkeypatch)

    def job(cfg, out, seed, force, verify, log):
        if seed == 1:
            raise ValueError("sft: diverged")
        return {"seed": seed}

    lines = []
    cfg = RunConfig(seeds=(0, 1, 2), executor="ray", threads=2, ray_gpus_per_draw=0.5)
    failed = executor.run_all(job, cfg, tmp_path, False, False, lines.append)
    assert failed == {1: "failed 2 times; last: ValueError: sft: diverged"}
    assert seen["options"] == {"num_cpus": 2, "num_gpus": 0.5, "max_retries": 1, "retry_exceptions": True}
    [init] = seen["init"]
    assert init["address"] is None and init["include_dashboard"] is False and init["num_cpus"] >= 1
    assert seen["shutdown"] == 1
    assert any(line.startswith("== draw 1: failed") for line in lines)


def test_ray_driver_leaves_a_callers_connection_and_a_cluster_alone(tmp_path, monkeypatch):
    seen = _stand_in_ray(monkeypatch, initialized=True)
    cfg = RunConfig(seeds=(0,), executor="ray")
    assert executor.run_all(lambda *a, **k: None, cfg, tmp_path, False, False, print) == {}
    assert seen["init"] == [] and seen["shutdown"] == 0
    seen = _stand_in_ray(monkeypatch)
    executor.run_all(lambda *a, **k: None, replace(cfg, ray_address="ray://head:10001"), tmp_path, False, False, print)
    assert seen["init"][0]["address"] == "ray://head:10001" and "num_cpus" not in seen["init"][0]


def test_a_draw_larger_than_the_local_instance_is_refused(tmp_path, monkeypatch):
    _stand_in_ray(monkeypatch, cpus=2.0)
    cfg = RunConfig(seeds=(0, 1), executor="ray", ray_cpus_per_draw=4)
    with pytest.raises(ValueError, match="^ray_cpus_per_draw: a draw asks for 4 CPUs, the local Ray instance has 2"):
        executor.run_all(lambda *a, **k: None, cfg, tmp_path, False, False, print)


# --- slow: the smoke chain's draws on a local Ray instance ------------------------------------------------------


def _rlhf(out: Path, *flags: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "pipeline.cli", "run", "--config", SMOKE, "--seeds", "0,1", "--out", str(out), *flags]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900,
                          env={**os.environ, "HF_HUB_OFFLINE": "1", **(env or {})})
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def _comparisons(summary: dict) -> list[tuple]:
    return [(v["family"], v["a"], v["b"], v["level"]) for v in summary["verdicts"]]


@pytest.mark.slow
def test_ray_run_writes_what_a_local_run_writes(tmp_path):
    _rlhf(tmp_path / "local", "--executor", "local")
    _rlhf(tmp_path / "ray", "--executor", "ray")
    local, ray = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("local", "ray"))
    assert sorted(ray) == sorted(local)
    assert _comparisons(ray) == _comparisons(local) and ray["failed_draws"] == {}
    assert sorted(ray["per_seed"]) == ["0", "1"]
    assert (tmp_path / "ray" / "seed-1" / "draw.log").read_text().startswith("--- attempt in process")


@pytest.mark.slow
def test_a_draw_killed_mid_stage_is_retried_and_the_run_completes(tmp_path):
    out = tmp_path / "r"
    _rlhf(out, "--executor", "ray", env={executor.KILL_HOOK: "1:pretrain"})
    written = (out / "seed-1" / ".killed-by-test").read_text().split()
    assert "RUNNING" in written and "DONE" not in written  # killed inside the stage
    log = (out / "seed-1" / "draw.log").read_text()
    assert log.count("--- attempt") == 2
    assert "[1/8] world: already done, skipped" in log.split("--- attempt")[2]  # the retry kept the finished stage
    assert "[2/8] pretrain: done" in log.split("--- attempt")[2]  # and redid the half-written one
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed_draws"] == {} and summary["seeds"] == [0, 1]
    # every stage of the retried draw judged against its config, each file's hash checked
    cfg = load_config(SMOKE, [])
    draw = draw_config(cfg, 1)  # the draw's seed and its own evaluation seeds
    states = {s.name: s.state for s in chain_states(draw, out / "seed-1", draw.stages, shared_eval(draw), True)}
    assert set(states.values()) == {"done"} and len(states) == len(cfg.stages), states


@pytest.mark.slow
def test_a_draw_killed_on_every_attempt_is_named_and_the_other_kept(tmp_path):
    out = tmp_path / "r"
    _rlhf(out, "--executor", "ray", env={executor.KILL_HOOK: "1:sft:always"})
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seeds"] == [0] and sorted(summary["per_seed"]) == ["0"]
    assert list(summary["failed_draws"]) == ["seed-1"]
    assert summary["failed_draws"]["seed-1"].startswith("failed 2 times; last: ")
    assert "\n" not in summary["failed_draws"]["seed-1"]
