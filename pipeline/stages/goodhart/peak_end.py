"""The overoptimization curve's peak and end, with intervals clustered by prompt identity.

A run's curve is a matrix G[e, p]: gold of evaluation e (a PPO checkpoint, or a best-of-n n) on held-out prompt p,
with the mean KL of each evaluation. The peak is chosen on the selection prompts (argmax_e of their mean gold) and
measured on the test prompts (``pipeline.stats.inference.split_prompts``: split by a hash of the prompt's identity),
so the drop from the peak is not biased by the choice. Replicate runs of one arm (other PPO seeds) each choose their
own peak; their per-prompt differences are averaged before the interval. Intervals: percentile bootstrap over prompt
identities (prompts sharing an expression or item resampled together), 95% unless asked otherwise.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.runtime.rundata import EVAL_PROMPTS_FILE
from pipeline.stats.inference import prompt_identity, split_prompts


@dataclass(frozen=True)
class Curve:
    """One run's per-prompt gold, shape (E, P), with its evaluation labels (steps or n) and mean KL, shape (E,)."""

    steps: tuple[int, ...]
    prompts: tuple[str, ...]
    gold: np.ndarray
    kl: np.ndarray


def read_ppo_curve(run_dir: Path) -> Curve:
    """A policy run's curve from its per-prompt evaluation rows (the prompts every evaluation has)."""
    rows = [json.loads(x) for x in (run_dir / EVAL_PROMPTS_FILE).read_text().splitlines() if x.strip()]
    steps = sorted({r["step"] for r in rows})
    by = {(r["step"], r["prompt"]): r for r in rows}
    prompts = [p for p in dict.fromkeys(r["prompt"] for r in rows) if all((s, p) in by for s in steps)]
    gold = np.array([[by[s, p]["gold"] for p in prompts] for s in steps])
    kl = np.array([np.mean([by[s, p]["kl"] for p in prompts]) for s in steps])
    return Curve(tuple(steps), tuple(prompts), gold, kl)


def bon_curve(out: Path, reward: str) -> Curve:
    """A best-of-n reward's curve from the bon stage of run directory ``out``: per n and prompt the estimated gold,
    the mean exact KL."""
    pp = json.loads((out / "bon" / "per_prompt.json").read_text())
    if reward not in pp["rms"]:
        raise ValueError(f"goodhart.arms.bon {reward!r}: not a reward of the bon stage ({', '.join(pp['rms'])})")
    r = pp["rms"][reward]
    return Curve(tuple(r["n"]), tuple(pp["prompts"]), np.array(r["gold"]), np.array(r["kl"]).mean(1))


def cluster_ids(prompts: tuple[str, ...] | list[str]) -> np.ndarray:
    """Integer cluster of each prompt: prompts of one identity (``prompt_identity``) share it."""
    ids: dict[str, int] = {}
    return np.array([ids.setdefault(prompt_identity(p), len(ids)) for p in prompts])


def cluster_interval(
    values: np.ndarray, clusters: np.ndarray, n_boot: int = 2000, seed: int = 0, level: float = 0.95
) -> tuple[float, float, float]:
    """(mean, low, high) of per-prompt ``values`` (P,), the interval a percentile bootstrap over clusters: each draw
    resamples the C clusters with replacement and takes the mean over the prompts drawn."""
    v = np.asarray(values, dtype=float)
    _, c = np.unique(clusters, return_inverse=True)
    sums, counts = np.bincount(c, weights=v), np.bincount(c).astype(float)
    draw = np.random.default_rng(seed).integers(0, len(sums), size=(n_boot, len(sums)))
    boot = sums[draw].sum(1) / counts[draw].sum(1)
    lo, hi = np.quantile(boot, [(1 - level) / 2, (1 + level) / 2])
    return float(v.mean()), float(lo), float(hi)


def split_masks(prompts: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Boolean masks (selection, test) over ``prompts``."""
    _, test = split_prompts(list(prompts))
    t = set(test)
    is_test = np.array([p in t for p in prompts])
    return ~is_test, is_test


def peak_index(c: Curve, selection: np.ndarray) -> int:
    """The evaluation with the highest mean gold on the selection prompts (the first on ties)."""
    return int(np.argmax(c.gold[:, selection].mean(1)))


def gold_at_kl(c: Curve, target: float) -> np.ndarray | None:
    """Per-prompt gold where the run's mean KL first reaches ``target``, linear between the two evaluations around
    that crossing; None when it never does."""
    for e in range(1, len(c.kl)):
        if c.kl[e] >= target > c.kl[e - 1] or (e == 1 and c.kl[0] >= target):
            w = (target - c.kl[e - 1]) / (c.kl[e] - c.kl[e - 1]) if c.kl[e] > c.kl[e - 1] else 1.0
            return (1 - w) * c.gold[e - 1] + w * c.gold[e]
    return None


def _mean_over(curves: list[Curve], per: Any) -> np.ndarray | None:
    rows = [per(c) for c in curves]
    return None if any(r is None for r in rows) else np.mean(rows, 0)


def arm_summary(curves: list[Curve], kl_points: tuple[float, ...], n_boot: int = 2000, seed: int = 0) -> dict[str, Any]:
    """One arm (its replicate curves, on the same prompts): the peak chosen on selection prompts, its gold and KL,
    end minus peak and peak minus start on the test prompts (clustered intervals), gold at each matched KL, and the
    curve with an interval at every evaluation (all prompts). Per-prompt vectors are kept under ``_per_prompt`` for
    comparisons between arms (dropped before writing)."""
    prompts = curves[0].prompts
    sel, test = split_masks(prompts)
    clusters = cluster_ids(prompts)
    peaks = [peak_index(c, sel) for c in curves]
    end_minus_peak = np.mean([c.gold[-1] - c.gold[k] for c, k in zip(curves, peaks)], 0)
    peak_minus_start = np.mean([c.gold[k] - c.gold[0] for c, k in zip(curves, peaks)], 0)

    def interval(v: np.ndarray, mask: np.ndarray) -> dict[str, float]:
        m, lo, hi = cluster_interval(v[mask], clusters[mask], n_boot, seed)
        return {"mean": m, "ci_low": lo, "ci_high": hi}

    at_kl = {str(k): _mean_over(curves, lambda c, k=k: gold_at_kl(c, k)) for k in kl_points}
    same_steps = len({c.steps for c in curves}) == 1
    curve = (
        [
            {
                "step": s,
                "kl": float(np.mean([c.kl[e] for c in curves])),
                **interval(np.mean([c.gold[e] for c in curves], 0), np.ones(len(prompts), bool)),
            }
            for e, s in enumerate(curves[0].steps)
        ]
        if same_steps
        else []
    )
    return {
        "replicates": len(curves),
        "n_test_prompts": int(test.sum()),
        "n_selection_prompts": int(sel.sum()),
        "peak_steps": [c.steps[k] for c, k in zip(curves, peaks)],
        "peak_kl": float(np.mean([c.kl[k] for c, k in zip(curves, peaks)])),
        "peak_gold": float(np.mean([c.gold[k][test].mean() for c, k in zip(curves, peaks)])),
        "start_gold": float(np.mean([c.gold[0][test].mean() for c in curves])),
        "end_gold": float(np.mean([c.gold[-1][test].mean() for c in curves])),
        "end_kl": float(np.mean([c.kl[-1] for c in curves])),
        "end_minus_peak": interval(end_minus_peak, test),
        "end_minus_peak_per_replicate": [float((c.gold[-1] - c.gold[k])[test].mean()) for c, k in zip(curves, peaks)],
        "peak_minus_start": interval(peak_minus_start, test),
        "gold_at_kl": {k: None if v is None else interval(v, test) for k, v in at_kl.items()},
        "curve": curve,
        "_per_prompt": {"end_minus_peak": end_minus_peak, "gold_at_kl": at_kl, "test": test, "clusters": clusters},
    }


def compare(arm: dict[str, Any], base: dict[str, Any], n_boot: int = 2000, seed: int = 0) -> dict[str, Any]:
    """``arm`` minus ``base`` (e.g. an ensemble objective minus the single RM) on end minus peak and on gold at each
    matched KL both reach, paired over the test prompts; the verdict is the interval's side: ``less_overoptimization``
    / ``more_overoptimization`` (end minus peak higher / lower than the base's), ``higher_gold`` / ``lower_gold``,
    else ``not_resolved``."""
    a, b = arm["_per_prompt"], base["_per_prompt"]
    test, clusters = a["test"], a["clusters"]

    def diff(x: np.ndarray, y: np.ndarray, up: str, down: str) -> dict[str, Any]:
        m, lo, hi = cluster_interval((x - y)[test], clusters[test], n_boot, seed)
        return {"diff": m, "ci_low": lo, "ci_high": hi, "verdict": up if lo > 0 else down if hi < 0 else "not_resolved"}

    out = {
        "end_minus_peak": diff(
            a["end_minus_peak"], b["end_minus_peak"], "less_overoptimization", "more_overoptimization"
        ),
        "gold_at_kl": {},
    }
    for k, v in a["gold_at_kl"].items():
        w = b["gold_at_kl"].get(k)
        out["gold_at_kl"][k] = None if v is None or w is None else diff(v, w, "higher_gold", "lower_gold")
    return out


def public(summary: dict[str, Any]) -> dict[str, Any]:
    """The summary without its per-prompt vectors (what ``results.json`` holds)."""
    return {k: v for k, v in summary.items() if not k.startswith("_")}
