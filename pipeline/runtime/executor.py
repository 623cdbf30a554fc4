"""Executors of independent draws: where each draw's chain runs.

``local`` (the default): one draw after another in this process, so an error stops the run as any stage's error
does. A draw is a plain function call ``job(cfg, out, seed, force=..., verify=..., log=...)`` that writes
``DIR/seed-K/``; an executor only decides where it runs and gathers which draws failed.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

EXECUTORS = ("local", "ray")

Job = Callable[..., Any]


def run_all(job: Job, cfg: Any, out: Path, force: bool, verify: bool, log: Callable[[str], None]) -> dict[int, str]:
    """Run ``job`` once per seed of ``cfg.seeds`` on ``cfg.executor``; returns the failed draws, seed -> why."""
    if cfg.executor == "local":
        for k in cfg.seeds:
            job(cfg, out, k, force=force, verify=verify, log=log)
        return {}
    raise ValueError(f"executor: unknown executor {cfg.executor!r} (known: {', '.join(EXECUTORS)})")
