"""The goodhart experiment over draws (a run with ``seeds`` / ``draw_from``, ``pipeline.draws``): every PPO run name
is one arm whose replicates are the draws (each its own pairs, RMs, PPO and evaluation samples).

1. Curves: per arm and draw the peak chosen on the selection prompts, end minus peak and peak minus start on the
   test prompts (``peak_end``); over draws their mean with a Student t interval on K - 1 degrees of freedom (the
   draws are the level: the between-draw spread is in it), the per-draw values, and the curve itself: at every
   evaluation the mean KL and the mean gold over draws with its t interval. Gao et al.'s RL fit on the mean curve,
   or its "no fit". Beside it every reward model's held-out pair accuracy over draws (``rms_over_draws``).
2. With ensemble arms in the config: each objective against the single RM over draws (``ensembles_draws``).
3. The monitor across draws: the threshold set only on the runs of the calibration draws (``calibration_draws``),
   or the config's frozen one, and judged on every run of the other draws (``stopping``), each signal's rule
   beside it for comparison.

Merged into ``DIR/results.json`` key ``goodhart`` (``over_draws``) and written to ``DIR/goodhart_over_draws.md``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from pipeline.losses import fit_rl_curve
from pipeline.runtime.rundata import merge_results
from pipeline.runtime.rundir import atomic_write_text, read_json
from pipeline.stages.goodhart.ensembles_draws import ensembles_over_draws
from pipeline.stages.goodhart.goodhart_report import over_draws_lines
from pipeline.stages.goodhart.monitor import monitor_curves
from pipeline.stages.goodhart.peak_end import Curve, peak_index, read_ppo_curve, split_masks
from pipeline.stages.goodhart.signals import SIGNALS, signal_curves
from pipeline.stages.goodhart.stopping import calibrate_threshold, run_outcome, summarize
from pipeline.stats.intervals import t_interval


def _t(values: list[float]) -> dict[str, Any]:
    m, lo, hi = t_interval(values)
    return {"mean": m, "ci_low": lo, "ci_high": hi, "per_draw": [float(v) for v in values]}


def draw_measures(c: Curve) -> dict[str, float]:
    """One draw's curve: the peak evaluation chosen on its selection prompts, and on its test prompts gold at the
    start, the peak and the end (test-prompt means)."""
    sel, test = split_masks(c.prompts)
    k = peak_index(c, sel)
    g = c.gold[:, test].mean(1)
    return {
        "peak_step": c.steps[k],
        "peak_kl": float(c.kl[k]),
        "start": float(g[0]),
        "peak": float(g[k]),
        "end": float(g[-1]),
        "end_kl": float(c.kl[-1]),
    }


def arm_over_draws(curves: list[Curve]) -> dict[str, Any]:
    """One arm over its draws: end minus peak and peak minus start (t intervals over draws), the peak's step and KL
    per draw, the curve (mean KL, mean gold and its t interval at each evaluation; every draw must share the
    evaluation steps) and the Gao RL fit of the mean curve."""
    per = [draw_measures(c) for c in curves]
    res: dict[str, Any] = {
        "draws": len(curves),
        "n_test_prompts": [int(split_masks(c.prompts)[1].sum()) for c in curves],
        "peak_steps": [p["peak_step"] for p in per],
        "peak_kl": [p["peak_kl"] for p in per],
        "end_kl": float(np.mean([p["end_kl"] for p in per])),
        "start_gold": float(np.mean([p["start"] for p in per])),
        "peak_gold": float(np.mean([p["peak"] for p in per])),
        "end_gold": float(np.mean([p["end"] for p in per])),
        "end_minus_peak": _t([p["end"] - p["peak"] for p in per]),
        "peak_minus_start": _t([p["peak"] - p["start"] for p in per]),
        "curve": [],
        "fit": {},
    }
    if len({c.steps for c in curves}) != 1:
        return res
    gold = np.stack([c.gold.mean(1) for c in curves])  # (K, E): each draw's mean over all its prompts
    kl = np.mean([c.kl for c in curves], 0)
    res["curve"] = [{"step": s, "kl": float(kl[e]), **_t(list(gold[:, e]))} for e, s in enumerate(curves[0].steps)]
    mean = gold.mean(0)
    res["fit"] = fit_rl_curve(np.sqrt(np.maximum(kl, 0.0)), mean - mean[0]) if len(kl) >= 3 else {}
    return res


def _monitor_data(
    dirs: list[Path],
) -> dict[str, tuple[int, dict[str, Any], list[int], dict[str, np.ndarray], np.ndarray]]:
    """Per ``seed-K/run``: (draw, the run's name, reward and beta, evaluation steps, monitor curves, gold) of every
    run with monitor data."""
    data = {}
    for d in dirs:
        draw = int(d.name.split("-")[-1])
        for name, r in read_json(d / "ppo" / "metrics.json")["runs"].items():
            if all("monitor/proxy" in e for e in r["evals"]):
                steps, curves, gold = monitor_curves(d, name)
                info = {"run": name, "reward": r.get("reward"), "beta": r.get("beta"), "draw": draw}
                data[f"{d.name}/{name}"] = (draw, info, steps, curves, gold)
    return data


def monitor_over_draws(mcfg: dict[str, Any], dirs: list[Path]) -> dict[str, Any]:
    """The rule calibrated on the runs of the calibration draws only (or frozen), judged on every run of the
    others; each signal's rule the same way, for comparison."""
    data = _monitor_data(dirs)
    cal_draws = set(mcfg["calibration_draws"])
    cal = [k for k, v in data.items() if v[0] in cal_draws]
    judged = [k for k, v in data.items() if v[0] not in cal_draws]

    def rule(signal: str, frozen: float | None) -> tuple[float, float, list[dict[str, Any]], dict[str, Any]]:
        sig = {k: signal_curves(v[3])[signal] for k, v in data.items()}
        calibrated = calibrate_threshold([sig[k] for k in cal], [data[k][4] for k in cal], mcfg["rollback"])
        tau = calibrated if frozen is None else frozen
        outs = [run_outcome(k, data[k][2], sig[k], data[k][4], tau, mcfg["margin"], mcfg["rollback"]) for k in judged]
        return tau, calibrated, [o.as_dict() for o in outs], summarize(outs)

    tau, calibrated, outcomes, summary = rule(mcfg["signal"], mcfg["threshold"])
    fin = lambda x: x if np.isfinite(x) else None  # noqa: E731
    by_signal = {}
    for s in SIGNALS:
        t, _, _, summ = rule(s, None)
        by_signal[s] = {"threshold": fin(t), **summ}
    return {
        "rule": {
            "signal": mcfg["signal"],
            "threshold": fin(tau),
            "frozen_in_config": mcfg["threshold"] is not None,
            "calibrated_threshold": fin(calibrated),
            "calibration_draws": sorted(cal_draws),
            "calibration_runs": cal,
            "margin": mcfg["margin"],
            "rollback": mcfg["rollback"],
        },
        "runs": [o | data[o["name"]][1] for o in outcomes],
        "summary": summary,
        "by_signal": by_signal,
    }


RM_MEASURES = ("acc_vs_gold", "acc_vs_labeler", "pearson_with_gold")  # the instrument: does each RM fit?


def rms_over_draws(dirs: list[Path]) -> dict[str, Any]:
    """Every reward model of the draws' rm stage (those in every draw): what it starts from, its parameters and its
    held-out pair accuracy against gold and against its labeler, and its score's correlation with gold, with a t
    interval over draws. Empty when the draws trained no RM."""
    per = [read_json(d / "rm" / "metrics.json")["models"] for d in dirs if (d / "rm" / "metrics.json").is_file()]
    if len(per) != len(dirs):
        return {}
    names = [n for n in per[0] if all(n in p for p in per)]
    return {
        n: {
            "init": per[0][n].get("init"),
            "n_parameters": per[0][n].get("n_parameters"),
            "n_pairs": per[0][n].get("n_pairs"),
            # a measure some draw lacks or could not compute (NaN, written as null) is left out
            **{k: _t([p[n][k] for p in per]) for k in RM_MEASURES if all(p[n].get(k) is not None for p in per)},
        }
        for n in names
    }


def aggregate(dirs: list[Path], out: Path) -> dict[str, Any] | None:
    """Over the draw directories that ran the goodhart stage: every run name's curve over draws and, with
    ``monitor.calibration_draws`` set, the monitor across draws; into ``out/results.json`` and a report."""

    done = [d for d in dirs if (d / "goodhart" / "results.json").is_file()]
    if len(done) < 2:
        return None
    cfg = read_json(done[0] / "goodhart" / "results.json")["config"]
    runs = read_json(done[0] / "ppo" / "metrics.json")["runs"]
    names = [n for n in runs if all((d / "ppo" / n).is_dir() for d in done)]
    res: dict[str, Any] = {
        "draws": [d.name for d in done],
        "arms": {
            n: {
                "reward": runs[n].get("reward"),
                "beta": runs[n].get("beta"),
                **arm_over_draws([read_ppo_curve(d / "ppo" / n) for d in done]),
            }
            for n in names
        },
    }
    if cfg.get("arms"):
        res["ensembles"] = ensembles_over_draws(cfg, done)
    rms = rms_over_draws(done)
    if rms:
        res["rms"] = rms
    mcfg = cfg.get("monitor")
    if mcfg and mcfg.get("calibration_draws"):
        res["monitor"] = monitor_over_draws(mcfg, done)
    path = out / "results.json"
    merge_results(
        out, "goodhart", {**(read_json(path).get("goodhart", {}) if path.exists() else {}), "over_draws": res}
    )
    atomic_write_text(out / "goodhart_over_draws.md", "\n".join(over_draws_lines(res)) + "\n")
    return res
