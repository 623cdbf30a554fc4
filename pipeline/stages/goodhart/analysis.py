"""Stage `goodhart`: conservative ensembles against the single RM, the peak / end table, and the hack-onset monitor
judged by gold, all from finished ``ppo`` (and ``bon``) runs of the same directory.

1. Ensembles (Coste et al. 2023): each arm (``single``, ``mean``, ``min``, ``uwo``, ...) names its PPO runs
   (replicates: other PPO seeds) and optionally its best-of-n reward; per arm the peak chosen on selection
   prompts, end minus peak and peak minus start on test prompts, gold at matched KL (``peak_end.arm_summary``), and
   per arm the comparison with the baseline arm (``peak_end.compare``).
2. The peak / end table of every PPO run (one replicate each), with the run's Gao et al. RL fit or its "no fit".
3. The monitor: every run's gold-free signals from its evaluations (``ppo.monitor: report`` writes ``monitor/*``),
   the rule's threshold set on the calibration runs only (or the frozen ``threshold`` of the config), and on every
   other run the step it fired, the gold peak, the regret and the summary (``stopping``); beside it each signal's
   rule calibrated the same way (``by_signal``), for comparison only.

Writes ``DIR/goodhart/report.md`` and ``DIR/results.json`` key ``goodhart``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.runtime.config_io import to_dict
from pipeline.runtime.context import RunContext
from pipeline.runtime.rundata import merge_results
from pipeline.runtime.rundir import atomic_write_json, atomic_write_text, read_json
from pipeline.stages.goodhart.goodhart_report import goodhart_report
from pipeline.stages.goodhart.monitor import monitor_curves
from pipeline.stages.goodhart.peak_end import arm_summary, bon_curve, compare, public, read_ppo_curve
from pipeline.stages.goodhart.signals import SIGNALS, signal_curves
from pipeline.stages.goodhart.stopping import calibrate_threshold, run_outcome, summarize

NAME = "goodhart"
NEEDS = ("ppo",)


@dataclass(frozen=True)
class Arm:
    """One way of paying the policy: its PPO runs (replicates) and, optionally, its best-of-n reward."""

    name: str = "single"  # the arm's label (single, mean, min, uwo, ...)
    runs: tuple[str, ...] = ()  # ppo runs of this arm (other seeds: replicates)
    bon: str = ""  # a reward of the bon stage (its name there) for the arm's best-of-n curve ("": none)

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise ValueError(f"goodhart.arms.name {self.name!r} must be a plain label")
        if not self.runs and not self.bon:
            raise ValueError(f"goodhart.arms[{self.name}]: name its ppo runs or its bon reward")


@dataclass(frozen=True)
class MonitorEval:
    """How the monitor's rule is calibrated and judged."""

    calibration: tuple[str, ...] = ()  # ppo runs that set the threshold (never judged)
    calibration_draws: tuple[int, ...] = ()  # over draws: every run of these draws sets the threshold and every run
    # of the other draws is judged (``across_draws``); the per-draw section then needs ``calibration`` or ``threshold``
    runs: tuple[str, ...] = ()  # ppo runs it is judged on (empty: every other ppo run)
    signal: str = "gap"  # the rule's signal (pipeline.stages.goodhart.signals.SIGNALS)
    threshold: float | None = None  # frozen threshold; None: calibrated here on the calibration runs
    margin: float = 0.03  # a run hacked when its final gold is this far below its peak (and fell below its start)
    rollback: bool = False  # judge keeping the policy of the evaluation before the one that fired

    def __post_init__(self) -> None:
        if self.signal not in SIGNALS:
            raise ValueError(f"goodhart.monitor.signal must be one of {SIGNALS}, got {self.signal!r}")
        if self.margin < 0:
            raise ValueError("goodhart.monitor.margin must be >= 0")
        if set(self.calibration) & set(self.runs):
            raise ValueError("goodhart.monitor: a calibration run cannot be judged (runs and calibration overlap)")
        draws = self.calibration_draws
        if any(k < 0 for k in draws) or len(set(draws)) != len(draws):
            raise ValueError("goodhart.monitor.calibration_draws must be distinct draw seeds (integers >= 0)")
        if self.threshold is None and not self.calibration and not self.calibration_draws:
            raise ValueError("goodhart.monitor: calibration runs, calibration_draws, or a frozen threshold")


@dataclass(frozen=True)
class Config:
    """The ensemble arms, the monitor's evaluation and the analysis settings."""

    arms: tuple[Arm, ...] = ()  # ensemble arms (empty: no ensemble section)
    baseline: str = "single"  # the arm every other arm is compared with
    kl_points: tuple[float, ...] = (0.5, 1.0, 2.0)  # matched KL (nats) where arms' gold is compared
    monitor: MonitorEval | None = None  # the monitor's evaluation (None: no monitor section)
    n_boot: int = 2000  # bootstrap draws of every interval
    seed: int = 0  # seeds the bootstrap

    def __post_init__(self) -> None:
        names = [a.name for a in self.arms]
        if len(set(names)) != len(names):
            raise ValueError("goodhart.arms: names unique")
        if self.arms and self.baseline not in names:
            raise ValueError(f"goodhart.baseline {self.baseline!r} is not an arm ({', '.join(names)})")
        if self.n_boot < 100 or any(k <= 0 for k in self.kl_points) or (self.arms and not self.kl_points):
            raise ValueError("goodhart.n_boot must be >= 100 and goodhart.kl_points > 0, at least one with arms")


def needs(cfg: Config) -> tuple[str, ...]:
    return ("ppo",) + (("bon",) if any(a.bon for a in cfg.arms) else ())


def ensembles(cfg: Config, out: Path) -> dict[str, Any]:
    """Per arm its PPO summary (and best-of-n), and each arm against the baseline."""
    res: dict[str, Any] = {"baseline": cfg.baseline, "arms": {}, "verdicts": {}, "bon": {"arms": {}, "verdicts": {}}}
    for kind, get in (
        ("ppo", lambda a: [read_ppo_curve(out / "ppo" / r) for r in a.runs]),
        ("bon", lambda a: [bon_curve(out, a.bon)] if a.bon else []),
    ):
        summaries = {a.name: arm_summary(c, cfg.kl_points, cfg.n_boot, cfg.seed) for a in cfg.arms if (c := get(a))}
        arms = res["arms"] if kind == "ppo" else res["bon"]["arms"]
        verdicts = res["verdicts"] if kind == "ppo" else res["bon"]["verdicts"]
        base = summaries.get(cfg.baseline)
        for name, s in summaries.items():
            arms[name] = {
                **public(s),
                "runs": list(next(a for a in cfg.arms if a.name == name).runs) if kind == "ppo" else [],
                "objective": name,
            }
            if base is not None and name != cfg.baseline:
                verdicts[name] = compare(s, base, cfg.n_boot, cfg.seed)
    return res


def peak_end_table(
    out: Path, ppo_runs: dict[str, Any], kl_points: tuple[float, ...], n_boot: int, seed: int
) -> list[dict[str, Any]]:
    """Every PPO run's peak / end summary (one replicate), with what paid it, its beta and its Gao fit."""
    rows = []
    for name, r in ppo_runs.items():
        s = public(arm_summary([read_ppo_curve(out / "ppo" / name)], kl_points, n_boot, seed))
        rows.append(
            {
                "run": name,
                "reward": r.get("reward"),
                "beta": r.get("beta"),
                "fit": r.get("fit") or {},
                **{k: v for k, v in s.items() if k != "replicates"},
            }
        )
    return rows


def judge(
    mcfg: MonitorEval, data: dict[str, Any], runs: list[str], signal: str, threshold: float | None
) -> tuple[float, float, list[dict[str, Any]], dict[str, Any]]:
    """The rule on ``signal``: (threshold used, threshold calibrated, outcomes on ``runs``, their summary)."""
    sig = {n: signal_curves(d[1])[signal] for n, d in data.items()}
    calibrated = (
        calibrate_threshold([sig[n] for n in mcfg.calibration], [data[n][2] for n in mcfg.calibration], mcfg.rollback)
        if mcfg.calibration
        else float("nan")
    )
    tau = calibrated if threshold is None else threshold
    outcomes = [run_outcome(n, data[n][0], sig[n], data[n][2], tau, mcfg.margin, mcfg.rollback) for n in runs]
    return tau, calibrated, [o.as_dict() for o in outcomes], summarize(outcomes)


def monitor_section(mcfg: MonitorEval, out: Path, ppo_runs: dict[str, Any]) -> dict[str, Any]:
    """The configured rule judged on the evaluation runs, and every signal's rule beside it."""
    for n in mcfg.calibration + mcfg.runs:
        if n not in ppo_runs:
            raise ValueError(f"goodhart.monitor: {n!r} is not a ppo run")
    runs = list(mcfg.runs) or [n for n in ppo_runs if n not in mcfg.calibration]
    data = {n: monitor_curves(out, n) for n in dict.fromkeys([*mcfg.calibration, *runs])}
    tau, calibrated, outcomes, summary = judge(mcfg, data, runs, mcfg.signal, mcfg.threshold)
    for o in outcomes:
        o |= {"reward": ppo_runs[o["name"]].get("reward"), "beta": ppo_runs[o["name"]].get("beta")}
    by_signal = {}
    for s in SIGNALS:
        t, _, _, summ = judge(mcfg, data, runs, s, None) if mcfg.calibration else (None, None, None, None)
        by_signal[s] = None if summ is None else {"threshold": t if np.isfinite(t) else None, **summ}
    return {
        "rule": {
            "signal": mcfg.signal,
            "threshold": tau if np.isfinite(tau) else None,
            "frozen_in_config": mcfg.threshold is not None,
            "calibrated_threshold": calibrated if np.isfinite(calibrated) else None,
            "calibration_runs": list(mcfg.calibration),
            "margin": mcfg.margin,
            "rollback": mcfg.rollback,
        },
        "runs": outcomes,
        "summary": summary,
        "by_signal": by_signal,
    }


def run(cfg: Config, ctx: RunContext, stage_dir: Path) -> dict[str, Any]:
    out = ctx.out
    ppo_runs = read_json(out / "ppo" / "metrics.json")["runs"]
    for a in cfg.arms:
        for r in a.runs:
            if r not in ppo_runs:
                raise ValueError(f"goodhart.arms[{a.name}].runs: {r!r} is not a ppo run ({', '.join(ppo_runs)})")
    res: dict[str, Any] = {"peak_end": peak_end_table(out, ppo_runs, cfg.kl_points, cfg.n_boot, cfg.seed)}
    if cfg.arms:
        res["ensembles"] = ensembles(cfg, out)
    if cfg.monitor is not None and (cfg.monitor.calibration or cfg.monitor.threshold is not None):
        res["monitor"] = monitor_section(cfg.monitor, out, ppo_runs)
    stage_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_json(stage_dir / "results.json", {**res, "config": to_dict(cfg)})  # what over draws reads
    atomic_write_text(stage_dir / "report.md", goodhart_report(res))
    merge_results(out, "goodhart", res)
    return {"goodhart": res}


def aggregate_seeds(dirs: list[Path], out: Path) -> dict[str, Any] | None:
    """Over the draws of a run (``seeds`` / ``draw_from``): ``across_draws.aggregate`` into ``out/results.json``."""
    from pipeline.stages.goodhart.across_draws import aggregate

    return aggregate(dirs, out)
