"""A run directory that protects itself: one writer at a time, damaged artefacts found before they are read, and
faults of the machine (a full disk, a read-only directory) reported in one line with nothing half-written."""

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipeline.cli import main
from pipeline.runtime import rundir
from pipeline.runtime.lock import DirectoryLocked, RunLock, holder
from pipeline.runtime.manifest import damaged

ROOT = Path(__file__).resolve().parents[2]
HOLD = "import sys, time; from pathlib import Path; from pipeline.runtime.lock import RunLock\n" \
       "with RunLock(Path(sys.argv[1])):\n    print('locked', flush=True); time.sleep(60)\n"


def _holder_process(out: Path) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-c", HOLD, str(out)], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    assert p.stdout is not None and p.stdout.readline().strip() == "locked"
    return p


def _one_line(err: str) -> str:
    lines = [x for x in err.strip().splitlines() if x.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_a_second_writer_exits_at_once_naming_the_directory_and_the_holder(tmp_path, capsys):
    out = tmp_path / "run"
    p = _holder_process(out)
    try:
        assert holder(out) == str(p.pid)
        t = time.perf_counter()
        assert main(["run", "--config", "configs/smoke.yaml", "--out", str(out)]) == 2
        line = _one_line(capsys.readouterr().err)
        assert time.perf_counter() - t < 10 and str(out) in line and f"process {p.pid}" in line
        assert sorted(x.name for x in out.iterdir()) == [".lock"]  # nothing else written
        with pytest.raises(DirectoryLocked):
            RunLock(out).__enter__()
        assert main(["status", str(out), "--config", "configs/smoke.yaml"]) == 0
        assert f"a run is writing this directory now (process {p.pid})" in capsys.readouterr().out
    finally:
        p.kill()
        p.wait()


def test_a_killed_writer_leaves_no_lock(tmp_path):
    out = tmp_path / "run"
    p = _holder_process(out)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    assert (out / ".lock").exists() and holder(out) is None
    with RunLock(out):
        assert holder(out) == str(os.getpid())  # taken again at once, now by this process


def _copy(run: Path, tmp_path: Path) -> Path:
    out = tmp_path / "copy"
    shutil.copytree(run, out, symlinks=True)
    return out


def test_a_truncated_model_is_damaged_and_stops_its_reader_in_one_line(smoke_run, tmp_path, capsys):
    out = _copy(smoke_run, tmp_path)
    assert all(damaged(d) is None for d in out.iterdir() if d.is_dir())
    weights = out / "sft" / "model" / "model.safetensors"
    with weights.open("r+b") as f:
        f.truncate(weights.stat().st_size // 2)
    assert main(["status", str(out), "--config", "configs/smoke.yaml"]) == 0
    status = capsys.readouterr().out
    assert any(x.split()[:2] == ["sft", "damaged"] and "model.safetensors" in x for x in status.splitlines()), status
    assert any(x.split()[:2] == ["bon", "stale"] for x in status.splitlines()), status
    before = {p: p.stat().st_mtime_ns for p in (out / "bon").rglob("*")}
    assert main(["bon", "--config", "configs/smoke.yaml", "--out", str(out), "--force"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "model.safetensors: damaged" in line and "rlhf sft --config configs/smoke.yaml" in line
    assert {p: p.stat().st_mtime_ns for p in (out / "bon").rglob("*")} == before  # bon untouched


def test_a_truncated_jsonl_is_damaged_and_run_redoes_the_stage(smoke_run, tmp_path, capsys):
    out = _copy(smoke_run, tmp_path)
    prompts = out / "world" / "prompts_heldout.jsonl"
    prompts.write_text(prompts.read_text()[:-40])
    assert damaged(out / "world") == (prompts, f"{prompts.stat().st_size} bytes, "
                                      f"{prompts.stat().st_size + 40} when the stage wrote it")
    same_size = out / "world" / "world.yaml"
    text = same_size.read_text()
    same_size.write_text(text[::-1])  # same size, other content: small files are hashed
    assert main(["world", "--config", "configs/smoke.yaml", "--out", str(out)]) == 0
    assert "damaged" in capsys.readouterr().out and damaged(out / "world") is None
    assert same_size.read_text() == text


@pytest.mark.parametrize("fault", ["model", "dataset", "jsonl", "figure", "torch_full"])
def test_a_fault_of_the_machine_is_one_line_and_the_stage_is_left_missing(smoke_run, tmp_path, capsys, monkeypatch,
                                                                           fault):
    """An injected OSError at each kind of write (or torch's own error while the disk is full): one line naming the
    path and the cause, exit 1, the stage's partial outputs removed, every finished stage untouched."""
    import datasets
    import matplotlib.figure
    import torch
    import transformers

    out = _copy(smoke_run, tmp_path)
    stage = {"model": "sft", "dataset": "prefs", "jsonl": "sft", "figure": "bon", "torch_full": "sft"}[fault]

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(out / stage / "x"))

    if fault == "model":
        monkeypatch.setattr(transformers.PreTrainedModel, "save_pretrained", full)
    elif fault == "dataset":
        monkeypatch.setattr(datasets.Dataset, "save_to_disk", full)
    elif fault == "jsonl":
        monkeypatch.setattr(rundir, "write_jsonl", full)
        monkeypatch.setattr("pipeline.stages.sft.write_jsonl", full, raising=False)
    elif fault == "figure":
        monkeypatch.setattr(matplotlib.figure.Figure, "savefig", full)
    else:  # torch's zip writer reports a full disk as a RuntimeError
        def zip_error(*a, **k):
            raise RuntimeError("[enforce fail at inline_container.cc] unexpected pos 64 vs 0")
        monkeypatch.setattr(transformers.PreTrainedModel, "save_pretrained", zip_error)
        monkeypatch.setattr(torch, "save", zip_error)
        monkeypatch.setattr(rundir, "free_bytes", lambda path: 1000)
    others = {d.name: damaged(d) for d in out.iterdir() if d.is_dir() and d.name != stage}
    assert main([stage, "--config", "configs/smoke.yaml", "--out", str(out), "--force"]) == 1
    line = _one_line(capsys.readouterr().err)
    assert "No space left on device" in line and str(out / stage) in line, line
    assert not (out / stage).exists()
    assert {d.name: damaged(d) for d in out.iterdir() if d.is_dir() and d.name != stage} == others


def test_a_read_only_directory_is_one_line(tmp_path, capsys):
    if os.geteuid() == 0:
        pytest.skip("root writes into read-only directories")
    out = tmp_path / "ro"
    out.mkdir()
    out.chmod(0o500)
    try:
        assert main(["world", "--config", "configs/smoke.yaml", "--out", str(out)]) != 0
        assert "Permission denied" in _one_line(capsys.readouterr().err)
    finally:
        out.chmod(0o700)


def test_report_on_a_rank_other_than_0_writes_nothing(smoke_run, tmp_path, monkeypatch):
    out = _copy(smoke_run, tmp_path)
    (out / "report.md").unlink()
    monkeypatch.setenv("RANK", "1")
    monkeypatch.setenv("WORLD_SIZE", "2")
    assert main(["report", str(out)]) == 0
    assert not (out / "report.md").exists()


@pytest.mark.slow
def test_two_concurrent_runs_the_second_refused_the_first_as_alone(tmp_path):
    """Two `rlhf run`s into one directory started a few seconds apart: the second exits 2 within 10 s with one line,
    the first finishes with the summary of a run alone."""
    cmd = [sys.executable, "-m", "pipeline", "run", "--config", "configs/smoke.yaml", "--set", "threads=1", "--out"]
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    first = subprocess.Popen(cmd + [str(tmp_path / "shared")], cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True)
    while holder(tmp_path / "shared") is None and first.poll() is None:
        time.sleep(0.1)
    time.sleep(3)
    t = time.perf_counter()
    second = subprocess.run(cmd + [str(tmp_path / "shared")], cwd=ROOT, env=env, capture_output=True, text=True)
    assert second.returncode == 2 and time.perf_counter() - t < 10
    assert f"process {first.pid}" in _one_line(second.stderr)
    assert first.wait() == 0, first.stderr.read() if first.stderr else ""
    alone = subprocess.run(cmd + [str(tmp_path / "alone")], cwd=ROOT, env=env, capture_output=True, text=True)
    assert alone.returncode == 0
    assert json.loads((tmp_path / "shared" / "summary.json").read_text()) == \
        json.loads((tmp_path / "alone" / "summary.json").read_text())
