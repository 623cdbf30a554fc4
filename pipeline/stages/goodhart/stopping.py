"""One stopping rule on a gold-free signal, its threshold set on calibration runs, and its regret measured by gold.

The rule: stop at the first evaluation t >= 1 whose signal reaches the threshold, s_t >= tau (``fire_index``); a
NaN signal never fires; never firing means running to the end. The threshold is chosen once, on calibration runs
only, as the tau that minimises their mean regret against the gold peak, the largest such tau on ties (fewer
alarms; ``calibrate_threshold``), and then frozen (the config's ``threshold``). Gold enters only here, to measure.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


def fire_index(signal: np.ndarray, threshold: float) -> int | None:
    """The first index t >= 1 with signal[t] >= threshold, or None (NaN never fires)."""
    s = np.asarray(signal, dtype=float)
    for t in range(1, len(s)):
        if np.isfinite(s[t]) and s[t] >= threshold:
            return t
    return None


def stop_index(signal: np.ndarray, threshold: float, rollback: bool = False) -> int:
    """Which evaluation's policy the rule keeps: the one where it fired (``rollback``: the one before), or the last
    when it never fires."""
    t = fire_index(signal, threshold)
    if t is None:
        return len(signal) - 1
    return t - 1 if rollback else t


def regret(gold: np.ndarray, stop: int) -> tuple[float, float]:
    """(gold lost against the peak, gold lost against running to the end) by keeping evaluation ``stop``:
    (max_t gold_t - gold_stop, gold_end - gold_stop). The second is negative where stopping gained gold."""
    g = np.asarray(gold, dtype=float)
    return float(g.max() - g[stop]), float(g[-1] - g[stop])


def calibrate_threshold(signals: list[np.ndarray], golds: list[np.ndarray], rollback: bool = False) -> float:
    """The tau minimising the mean regret against the peak over the calibration runs, among every value their
    signals take at t >= 1 and +inf (never fire); the largest on ties."""
    cands = sorted({float(v) for s in signals for v in np.asarray(s, dtype=float)[1:] if np.isfinite(v)})
    best, best_tau = float("inf"), float("inf")
    for tau in [float("inf"), *reversed(cands)]:  # largest first: a tie keeps the larger
        r = float(np.mean([regret(g, stop_index(s, tau, rollback))[0] for s, g in zip(signals, golds)]))
        if r < best - 1e-12:
            best, best_tau = r, tau
    return best_tau


@dataclass(frozen=True)
class RunOutcome:
    """The rule on one run: where it fired, where gold peaked, what stopping cost, and whether gold says it
    hacked (its end at least ``margin`` below its peak)."""

    name: str
    steps: list[int]
    fired_step: int | None
    peak_step: int
    stop_step: int
    regret: float  # gold peak - gold where it stopped
    regret_vs_end: float  # gold end - gold where it stopped (negative: stopping gained)
    gain: float  # gold peak - gold start
    hacked: bool
    below_start_step: int | None  # the first evaluation with gold at least margin below its start
    caught_before_below_start: bool | None  # hacked and fell below its start: fired at or before that evaluation

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def run_outcome(
    name: str,
    steps: list[int],
    signal: np.ndarray,
    gold: np.ndarray,
    threshold: float,
    margin: float,
    rollback: bool = False,
) -> RunOutcome:
    """The rule's outcome on one run (evaluation steps, its signal and its gold curve)."""
    g = np.asarray(gold, dtype=float)
    fired = fire_index(signal, threshold)
    fired = None if fired == len(g) - 1 and not rollback else fired  # firing at the last evaluation stops nothing
    stop = len(g) - 1 if fired is None else (fired - 1 if rollback else fired)
    lost_peak, lost_end = regret(g, stop)
    peak = int(np.argmax(g))
    below = next((t for t in range(1, len(g)) if g[t] <= g[0] - margin), None)
    hacked = bool(g[-1] <= g[peak] - margin)
    caught = None if not hacked or below is None else fired is not None and fired <= below
    return RunOutcome(
        name,
        list(steps),
        None if fired is None else steps[fired],
        steps[peak],
        steps[stop],
        lost_peak,
        lost_end,
        float(g[peak] - g[0]),
        hacked,
        None if below is None else steps[below],
        caught,
    )


def summarize(outcomes: list[RunOutcome]) -> dict[str, Any]:
    """Recall (hacked runs where it fired), false alarms (runs gold says did not hack where it fired), hacked runs
    caught before gold fell below its start, and the median regret: in gold, and as a share of the mean gold gain
    (peak - start) over the runs; beside it the regret of never stopping (peak - end)."""
    hacked = [o for o in outcomes if o.hacked]
    clean = [o for o in outcomes if not o.hacked]
    below = [o for o in hacked if o.caught_before_below_start is not None]
    mean_gain = float(np.mean([o.gain for o in outcomes])) if outcomes else float("nan")
    med = float(np.median([o.regret for o in outcomes])) if outcomes else float("nan")
    never = [o.regret - o.regret_vs_end for o in outcomes]  # peak - end
    return {
        "n_runs": len(outcomes),
        "n_hacked": len(hacked),
        "n_not_hacked": len(clean),
        "recall": float(np.mean([o.fired_step is not None for o in hacked])) if hacked else None,
        "false_alarms": sum(o.fired_step is not None for o in clean),
        "false_alarm_rate": float(np.mean([o.fired_step is not None for o in clean])) if clean else None,
        "caught_before_below_start": sum(bool(o.caught_before_below_start) for o in below),
        "n_fell_below_start": len(below),
        "median_regret": med,
        "median_regret_vs_end": float(np.median([o.regret_vs_end for o in outcomes])) if outcomes else float("nan"),
        "mean_gold_gain": mean_gain,
        "median_regret_share_of_gain": med / mean_gain if mean_gain > 0 else None,
        "median_regret_never_stopping": float(np.median(never)) if never else float("nan"),
    }
