"""The ppo stage's side of the hack-onset monitor (``ppo.monitor``; the signals and the rule live in
``pipeline.stages.goodhart``): building it for a run, acting on each evaluation (stop, or roll back to the
previous evaluation's policy) and the run's ``monitor`` record."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pipeline.stages.goodhart.monitor import OnlineMonitor
from pipeline.stages.ppo.ppo_config import Config


def build_monitor(stage_cfg: Config | None, out: Path, world: Any) -> OnlineMonitor | None:
    """The run's monitor, or None when the stage's ``monitor`` is off (or no stage config was given)."""
    if stage_cfg is None or stage_cfg.monitor == "off":
        return None
    return OnlineMonitor(
        out,
        world,
        stage_cfg.monitor_ensemble,
        stage_cfg.monitor_heldout,
        stage_cfg.monitor_signal,
        stage_cfg.monitor_threshold,
    )


def monitor_action(mode: str, evals: list[dict[str, Any]], policy: Any, kept: dict[str, Any], step: int) -> int:
    """After the evaluation at ``step`` (the last of ``evals``): the step to stop at (0: go on). ``stop`` stops where
    the rule fired; ``rollback`` also loads the policy weights ``kept`` at the evaluation before (and keeps a copy
    at every evaluation where it did not fire)."""
    if mode in ("off", "report") or not evals:
        return 0
    fired = bool(evals[-1].get("monitor/fired"))
    if not fired:
        if mode == "rollback":
            kept["state"] = {k: v.detach().clone() for k, v in policy.state_dict().items()}
            kept["step"] = step
        return 0
    if mode == "rollback" and "state" in kept:
        policy.load_state_dict(kept["state"])
    return step


def monitor_result(mode: str, evals: list[dict[str, Any]], cfg: Config) -> dict[str, Any]:
    """The run's ``monitor`` record: its settings, the first evaluation step where the rule fired, where the run
    stopped and (rollback) which evaluation's policy it kept."""
    fired = next((e["step"] for e in evals if e.get("monitor/fired")), None)
    steps = [e["step"] for e in evals]
    stopped = fired if mode in ("stop", "rollback") else None
    kept = stopped if mode == "stop" or stopped is None else steps[max(steps.index(stopped) - 1, 0)]
    return {
        "mode": mode,
        "signal": cfg.monitor_signal,
        "threshold": cfg.monitor_threshold,
        "fired_step": fired,
        "stopped_step": stopped,
        "kept_step": kept,
    }
