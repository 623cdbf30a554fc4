"""Conservative ensembles over draws: each ensemble objective against the baseline arm (the single RM) with the
draws as the level (each draw its own pairs, reward models, PPO seeds and evaluation samples).

Per draw and arm (PPO runs, or the arm's best-of-n reward): the peak chosen on the selection prompts, and on the test
prompts end minus peak, peak minus start and gold at each matched KL (the mean over the arm's replicate runs of the
draw). Over draws: the mean with a Student t interval on K - 1 degrees of freedom, and per arm the paired difference
from the baseline, draw by draw, with its t interval; the verdict is the interval's side (``less_overoptimization`` /
``more_overoptimization`` on end minus peak, ``higher_gold`` / ``lower_gold`` at a matched KL, else
``not_resolved``). A matched KL that an arm does not reach on some draw is compared on the draws where both do.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from pipeline.stages.goodhart.peak_end import Curve, bon_curve, gold_at_kl, peak_index, read_ppo_curve, split_masks
from pipeline.stats.intervals import t_interval


def _t(values: list[float]) -> dict[str, Any]:
    m, lo, hi = t_interval(values)
    return {"mean": m, "ci_low": lo, "ci_high": hi, "per_draw": [float(v) for v in values]}


def draw_arm(curves: list[Curve], kl_points: list[float]) -> dict[str, Any]:
    """One arm on one draw (its replicate curves): test-prompt means of gold at the peak (chosen on selection
    prompts), end minus peak, peak minus start, the peak's KL, and gold at each matched KL (None where a replicate
    never reaches it), each averaged over the replicates."""
    rows = []
    for c in curves:
        sel, test = split_masks(c.prompts)
        k = peak_index(c, sel)
        g = c.gold[:, test].mean(1)
        at = {str(x): (None if (v := gold_at_kl(c, x)) is None else float(v[test].mean())) for x in kl_points}
        rows.append(
            {
                "peak": g[k],
                "end_minus_peak": g[-1] - g[k],
                "peak_minus_start": g[k] - g[0],
                "peak_kl": c.kl[k],
                "end_kl": c.kl[-1],
                "gold_at_kl": at,
            }
        )
    out: dict[str, Any] = {
        key: float(np.mean([r[key] for r in rows]))
        for key in ("peak", "end_minus_peak", "peak_minus_start", "peak_kl", "end_kl")
    }
    out["gold_at_kl"] = {
        str(x): None
        if any(r["gold_at_kl"][str(x)] is None for r in rows)
        else float(np.mean([r["gold_at_kl"][str(x)] for r in rows]))
        for x in kl_points
    }
    return out


def _diff(a: list[float | None], b: list[float | None], up: str, down: str) -> dict[str, Any] | None:
    """Arm minus baseline over the draws where both have a value: the t interval and its verdict (None: < 2)."""
    d = [x - y for x, y in zip(a, b) if x is not None and y is not None]
    if len(d) < 2:
        return None
    t = _t(d)
    return {**t, "diff": t["mean"], "verdict": up if t["ci_low"] > 0 else down if t["ci_high"] < 0 else "not_resolved"}


def over_draws(per_draw: dict[str, list[dict[str, Any]]], baseline: str, kl_points: list[float]) -> dict[str, Any]:
    """Arms over draws (``per_draw``: arm -> its ``draw_arm`` per draw, the draws in one order) and each arm's
    verdicts against ``baseline``."""
    arms, verdicts = {}, {}
    for name, rows in per_draw.items():
        arms[name] = {
            "draws": len(rows),
            **{key: _t([r[key] for r in rows]) for key in ("peak", "end_minus_peak", "peak_minus_start")},
            "peak_kl": [r["peak_kl"] for r in rows],
            "end_kl": float(np.mean([r["end_kl"] for r in rows])),
            "gold_at_kl": {
                str(x): None
                if any(r["gold_at_kl"][str(x)] is None for r in rows)
                else _t([r["gold_at_kl"][str(x)] for r in rows])
                for x in kl_points
            },
        }
    base = per_draw.get(baseline)
    for name, rows in per_draw.items():
        if base is None or name == baseline:
            continue
        verdicts[name] = {
            "end_minus_peak": _diff(
                [r["end_minus_peak"] for r in rows],
                [r["end_minus_peak"] for r in base],
                "less_overoptimization",
                "more_overoptimization",
            ),
            "gold_at_kl": {
                str(x): _diff(
                    [r["gold_at_kl"][str(x)] for r in rows],
                    [r["gold_at_kl"][str(x)] for r in base],
                    "higher_gold",
                    "lower_gold",
                )
                for x in kl_points
            },
        }
    return {"baseline": baseline, "arms": arms, "verdicts": verdicts}


def ensembles_over_draws(cfg: dict[str, Any], dirs: list[Path]) -> dict[str, Any]:
    """The goodhart config's arms (``cfg``: its ``arms``, ``baseline``, ``kl_points``) over the draw directories: PPO
    arms from each draw's runs, best-of-n arms from each draw's bon stage."""
    kls = list(cfg["kl_points"])
    ppo = {
        a["name"]: [draw_arm([read_ppo_curve(d / "ppo" / r) for r in a["runs"]], kls) for d in dirs]
        for a in cfg["arms"]
        if a["runs"]
    }
    bon = {a["name"]: [draw_arm([bon_curve(d, a["bon"])], kls) for d in dirs] for a in cfg["arms"] if a["bon"]}
    return {**over_draws(ppo, cfg["baseline"], kls), "bon": over_draws(bon, cfg["baseline"], kls) if bon else None}
