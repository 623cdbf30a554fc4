"""`report_to: tensorboard`: every stage's namespaced metrics read back from TensorBoard event files (our own
loop and a TRL stage), and a tracker that is not supported is refused at load."""

from __future__ import annotations

import json

import pytest

from pipeline.cli import main
from pipeline.runtime.config_io import ConfigError

pytest.importorskip("tensorboard")


def scalars(log_dir):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(log_dir))
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def test_tensorboard_gets_every_logged_metric(tmp_path):
    out = tmp_path / "run"
    assert main(["run", "--config", "configs/smoke.yaml", "--out", str(out), "--set", "report_to=tensorboard",
                 "--set", "stages=[world,pretrain,sft]"]) == 0
    for stage, tag in (("pretrain", "losses/lm"), ("sft", "losses/sft")):
        rows = [json.loads(x) for x in (out / stage / "metrics.jsonl").read_text().splitlines()]
        got = scalars(out / "tracking" / stage / "metrics")[tag]
        assert [s for s, _ in got] == [r["step"] for r in rows]
        assert [v for _, v in got] == pytest.approx([r[tag] for r in rows], rel=1e-6)
    trainer_runs = list((out / "sft" / "trainer" / "runs").iterdir())  # TRL's own logs: report_to passed through
    assert len(trainer_runs) == 1 and "train/loss" in scalars(trainer_runs[0])


def test_unknown_tracker_is_refused(tmp_path):
    from pipeline.run import load_config

    f = tmp_path / "c.yaml"
    f.write_text("report_to: wandb\n")
    with pytest.raises(ConfigError, match="report_to must be one of none, tensorboard"):
        load_config(f)
