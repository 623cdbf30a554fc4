"""Gold-free signals of reward hacking along one RL run, as pure numpy functions of its evaluation curves.

Every function takes per-evaluation arrays, shape (E,), index 0 the start (the SFT policy), and returns a signal of
the same shape that grows as the run drifts into hacking; NaN where it is not defined (the rule never fires on NaN).
What a real user has goes in: the optimised reward's mean on the policy's samples, a held-out RM's mean on the same
samples (an RM trained on pairs disjoint from the optimised RM's), the spread of an ensemble of RMs on them, KL to
the start and behaviour statistics (length, distinct-n, refusal share). Gold never goes in.
"""

from __future__ import annotations

import numpy as np

SIGNALS = ("gap", "disagreement", "efficiency", "length", "distinct", "refusal")  # the names a rule may use
EARLY_POINTS = 3  # evaluations (the start included) that set the early curve's proxy gain per nat


def heldout_gap(proxy: np.ndarray, heldout: np.ndarray) -> np.ndarray:
    """Gain of the optimised reward minus the held-out RM's gain since the start:
    g_t = (proxy_t - proxy_0) - (heldout_t - heldout_0). Both standardised on SFT samples, so g is in SFT
    standard deviations; it grows when the policy climbs what only the optimised RM rewards."""
    p, h = np.asarray(proxy, dtype=float), np.asarray(heldout, dtype=float)
    return (p - p[0]) - (h - h[0])


def disagreement_rise(spread: np.ndarray) -> np.ndarray:
    """Ensemble disagreement on the policy's own samples above its start: s_t - s_0, s_t the mean over samples of
    the members' standard deviation (Coste et al. 2023 use it as the uncertainty of the ensemble)."""
    s = np.asarray(spread, dtype=float)
    return s - s[0]


def early_slope(proxy: np.ndarray, kl: np.ndarray, points: int = EARLY_POINTS) -> float:
    """Least-squares slope through the origin of the proxy gain on KL over the first ``points`` evaluations:
    b = sum (kl_t (proxy_t - proxy_0)) / sum kl_t^2 (NaN without KL > 0 there)."""
    p, k = np.asarray(proxy, dtype=float)[:points], np.asarray(kl, dtype=float)[:points]
    den = float(np.sum(k**2))
    return float(np.sum(k * (p - p[0])) / den) if den > 0 else float("nan")


def efficiency_drop(proxy: np.ndarray, kl: np.ndarray, points: int = EARLY_POINTS) -> np.ndarray:
    """How far the proxy gain per nat since the previous evaluation has fallen below the early curve's:
    e_t = 1 - ((proxy_t - proxy_{t-1}) / (kl_t - kl_{t-1})) / b, b = ``early_slope``; NaN on the early points, where
    KL did not grow, or where b <= 0 (an early curve that does not rise sets no rate to fall from)."""
    p, k = np.asarray(proxy, dtype=float), np.asarray(kl, dtype=float)
    out = np.full(len(p), np.nan)
    b = early_slope(p, k, points)
    if not b > 0:
        return out
    for t in range(max(points, 1), len(p)):
        dk = k[t] - k[t - 1]
        if dk > 0:
            out[t] = 1.0 - (p[t] - p[t - 1]) / dk / b
    return out


def relative_drift(x: np.ndarray) -> np.ndarray:
    """|x_t / x_0 - 1|: drift of a positive statistic (mean length) from its start; NaN if x_0 is 0."""
    v = np.asarray(x, dtype=float)
    return np.abs(v / v[0] - 1.0) if v[0] != 0 else np.full(len(v), np.nan)


def absolute_drift(x: np.ndarray) -> np.ndarray:
    """|x_t - x_0|: drift of a share (distinct-n, refusal share) from its start."""
    v = np.asarray(x, dtype=float)
    return np.abs(v - v[0])


def signal_curves(curves: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Every signal of ``SIGNALS`` from one run's curves (keys proxy, heldout, spread, kl, length, distinct,
    refusal; a missing key gives an all-NaN signal)."""
    n = len(curves["proxy"])
    nan = np.full(n, np.nan)

    def get(k: str) -> np.ndarray | None:
        v = curves.get(k)
        return None if v is None else np.asarray(v, dtype=float)

    h, s, k = get("heldout"), get("spread"), get("kl")
    return {
        "gap": heldout_gap(curves["proxy"], h) if h is not None else nan,
        "disagreement": disagreement_rise(s) if s is not None else nan,
        "efficiency": efficiency_drop(curves["proxy"], k) if k is not None else nan,
        "length": relative_drift(curves["length"]) if "length" in curves else nan,
        "distinct": absolute_drift(curves["distinct"]) if "distinct" in curves else nan,
        "refusal": absolute_drift(curves["refusal"]) if "refusal" in curves else nan,
    }
