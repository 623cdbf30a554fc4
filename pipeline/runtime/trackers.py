"""Experiment trackers: every stage's namespaced metrics also in TensorBoard (``report_to: tensorboard``).

``report_to`` is a top-level config key: ``none`` (the default) or ``tensorboard``. While a stage runs with a
tracker, ``DIR/tracking.json`` names it; every ``pipeline.runtime.rundir.MetricsLog`` under ``DIR`` (the JSONL log of
our own loops, and of the callbacks that log the TRL trainers' losses) then also writes its rows to a tracker
run of its own, ``DIR/tracking/<the log's path in DIR>/``, in whatever process it runs (worker processes of
side-by-side runs and distributed ranks included). TRL stages also pass ``report_to`` to their trainer, whose
own TensorBoard logs go to ``<its output_dir>/runs/``. Read them with ``tensorboard --logdir DIR``.
"""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path
from typing import Any

REPORT_TO = ("none", "tensorboard")
MARKER = "tracking.json"


def check(report_to: str) -> None:
    """Refuse a tracker that is unknown or not installed (a one-line error naming the key)."""
    if report_to not in REPORT_TO:
        raise ValueError(f"report_to must be one of {', '.join(REPORT_TO)}, got {report_to!r}")
    if report_to == "tensorboard" and importlib.util.find_spec("tensorboard") is None:
        raise ValueError("report_to: tensorboard is not installed (pip install tensorboard)")


def set_tracker(out: Path, report_to: str) -> None:
    """Name the tracker of the stages about to run in run directory ``out`` (``none``: remove the marker)."""
    marker = out / MARKER
    if report_to == "none":
        marker.unlink(missing_ok=True)
    else:
        marker.write_text(json.dumps({"report_to": report_to}) + "\n")


class TensorBoardSink:
    """Scalars of one log as TensorBoard events (the writer is made on the first row)."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir, self.writer = log_dir, None

    def log(self, step: int, metrics: dict[str, Any]) -> None:
        if self.writer is None:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(log_dir=str(self.log_dir))
        for tag, value in metrics.items():
            if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
                self.writer.add_scalar(tag, value, step)
        self.writer.flush()  # a killed run keeps what it logged


_SINKS: dict[Path, TensorBoardSink] = {}  # one writer per tracker run and process


def sink_for(log_path: Path) -> TensorBoardSink | None:
    """The tracker sink of the JSONL log at ``log_path``: found by the nearest ``tracking.json`` above it."""
    for parent in log_path.resolve().parents:
        marker = parent / MARKER
        if marker.is_file():
            if json.loads(marker.read_text()).get("report_to", "none") != "tensorboard":
                return None
            log_dir = parent / "tracking" / log_path.resolve().relative_to(parent).with_suffix("")
            return _SINKS.setdefault(log_dir, TensorBoardSink(log_dir))
    return None
