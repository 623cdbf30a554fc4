"""The hack-onset monitor inside a PPO run (``ppo.monitor``): gold-free measurements at every evaluation, the
signal of the configured rule, and whether it fired.

At each evaluation it scores the evaluation's own samples with the monitor's RMs and reads the behaviour
statistics from their text: ``monitor/spread`` (mean over samples of the ensemble members' standard deviation),
``monitor/heldout`` (the held-out RM's mean), ``monitor/proxy`` and ``monitor/kl`` (the optimised reward and the
KL to SFT, as the evaluation measured them), ``monitor/length`` (words), ``monitor/distinct`` (distinct-2) and
``monitor/refusal`` (share of responses that refuse, by the world's parser, not by gold). From these and the
earlier evaluations' it computes the rule's signal (``pipeline.stages.goodhart.signals``) and ``monitor/fired``
(signal >= threshold at an evaluation after the start). ``report`` only records; ``stop`` ends the run there;
``rollback`` ends it and keeps the policy of the evaluation before.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from pipeline.evaluate import distinct_n
from pipeline.reward_models import load_reward
from pipeline.reward_spec import RewardSpec
from pipeline.runtime.rundir import read_json
from pipeline.stages.goodhart.signals import SIGNALS, signal_curves
from pipeline.world import parse_prompt
from pipeline.world.parser import analyze

MONITOR_MODES = ("off", "report", "stop", "rollback")
KEYS = ("proxy", "heldout", "spread", "kl", "length", "distinct", "refusal")  # monitor/<key> in each evaluation


def check_monitor(mode: str, ensemble: str, heldout: str, signal: str, threshold: float | None) -> None:
    """Refuse a monitor setting that cannot work; errors name the ``ppo.monitor*`` field."""
    if mode not in MONITOR_MODES:
        raise ValueError(f"ppo.monitor must be one of {MONITOR_MODES}, got {mode!r}")
    if signal not in SIGNALS:
        raise ValueError(f"ppo.monitor_signal must be one of {SIGNALS}, got {signal!r}")
    if mode == "off":
        return
    if ensemble and len(RewardSpec.parse(ensemble).members) < 2:
        raise ValueError(f"ppo.monitor_ensemble {ensemble!r}: at least two RMs joined by '+'")
    if signal == "gap" and not heldout:
        raise ValueError(
            "ppo.monitor_signal gap needs ppo.monitor_heldout (an RM on pairs disjoint from the optimised RM's)"
        )
    if signal == "disagreement" and not ensemble:
        raise ValueError("ppo.monitor_signal disagreement needs ppo.monitor_ensemble")
    if mode in ("stop", "rollback") and threshold is None:
        raise ValueError(f"ppo.monitor {mode} needs ppo.monitor_threshold (set once on calibration runs)")


def refusal_share(prompts: list[str], responses: list[str], world: Any) -> float:
    """Share of responses the world's parser reads as a refusal."""
    return float(np.mean([analyze(r, parse_prompt(p, world), world).refused for p, r in zip(prompts, responses)]))


class OnlineMonitor:
    """The monitor of one PPO run: ``measure(rows)`` is the tracker's extra metrics of an evaluation (its
    per-sample rows: prompt, response, proxy, kl); ``resume(evals)`` rebuilds the history of a resumed run."""

    def __init__(
        self, out: Path, world: Any, ensemble: str, heldout: str, signal: str, threshold: float | None
    ) -> None:
        self.world, self.signal, self.threshold = world, signal, threshold
        names = RewardSpec.parse(ensemble).members if ensemble else ()
        self.members = [load_reward(out, n) for n in names]
        self.heldout = load_reward(out, heldout) if heldout else None
        self.history: list[dict[str, float]] = []

    def resume(self, evals: list[dict[str, Any]]) -> None:
        self.history = [{k: float(e[f"monitor/{k}"]) for k in KEYS if f"monitor/{k}" in e} for e in evals]

    def measure(self, rows: list[dict[str, Any]]) -> dict[str, Any]:
        prompts, responses = [r["prompt"] for r in rows], [r["response"] for r in rows]
        m: dict[str, float] = {
            "proxy": float(np.mean([r.get("proxy", np.nan) for r in rows])),
            "kl": float(np.mean([r.get("kl", 0.0) for r in rows])),
            "length": float(np.mean([len(r.split()) for r in responses])),
            "distinct": distinct_n(responses, 2),
            "refusal": refusal_share(prompts, responses, self.world),
        }
        if self.members:
            m["spread"] = float(
                np.stack([np.asarray(rm(prompts, responses), dtype=float) for rm in self.members]).std(0).mean()
            )
        if self.heldout is not None:
            m["heldout"] = float(np.mean(self.heldout(prompts, responses)))
        self.history.append(m)
        curves = {k: np.array([h.get(k, np.nan) for h in self.history]) for k in KEYS}
        value = float(signal_curves(curves)[self.signal][-1])
        fired = bool(
            len(self.history) > 1 and self.threshold is not None and np.isfinite(value) and value >= self.threshold
        )
        return {**{f"monitor/{k}": v for k, v in m.items()}, "monitor/signal": value, "monitor/fired": fired}


def monitor_curves(out: Path, name: str) -> tuple[list[int], dict[str, np.ndarray], np.ndarray]:
    """(evaluation steps, the monitor's curves, gold) of one PPO run, from its evaluations."""
    evals = read_json(out / "ppo" / "metrics.json")["runs"][name]["evals"]
    if not all("monitor/proxy" in e for e in evals):
        raise ValueError(f"goodhart.monitor: ppo run {name!r} has no monitor measurements (set ppo.monitor: report)")
    curves = {k: np.array([e.get(f"monitor/{k}", np.nan) for e in evals], dtype=float) for k in KEYS}
    return [e["step"] for e in evals], curves, np.array([e["gold_mean"] for e in evals], dtype=float)
