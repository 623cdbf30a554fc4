"""Standard errors and Student t intervals: the one home of ``sd / sqrt(n)`` and ``mean +- t sd / sqrt(n)``.

Every table in the project that puts an interval on a mean over seeds, prompts or problems reads it here, so a
"95% interval" means the same thing in every report.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def stderr(values: Sequence[float] | np.ndarray, below_two: float = float("nan")) -> float:
    """The standard error of a mean, sd(x, ddof=1) / sqrt(n), with ``below_two`` for fewer than two values (NaN: no
    error bar from one value; 0.0 where a caller reports a single cluster as exact). Shape: (n,) -> scalar."""
    x = np.asarray(values, dtype=float)
    if len(x) < 2:
        return below_two
    return float(x.std(ddof=1) / np.sqrt(len(x)))


def stderr_rows(values: np.ndarray) -> list[float]:
    """``stderr`` of every row of a (R, n) array, as a list of R floats (NaN for every row when n < 2)."""
    x = np.asarray(values, dtype=float)
    if x.shape[1] < 2:
        return [float("nan")] * x.shape[0]
    return (x.std(1, ddof=1) / np.sqrt(x.shape[1])).tolist()


def quantile_t(p: float, df: int | None) -> float:
    """The p quantile of Student's t on ``df`` degrees of freedom (the normal when ``df`` is None)."""
    from scipy.stats import norm, t

    return float(norm.ppf(p) if df is None else t.ppf(p, df))


def t_quantile(level: float, df: int) -> float:
    """The two-sided Student t critical value t_{df, (1 + level) / 2} (e.g. 2.776 for level 0.95, df 4)."""
    return quantile_t((1 + level) / 2, df)


def t_halfwidth(values: Sequence[float] | np.ndarray, level: float = 0.95) -> float | None:
    """Half-width of the t interval of a mean, sd(x, ddof=1) / sqrt(n) * t_{n-1, (1 + level) / 2}; None below two
    values (no interval from one draw)."""
    x = np.asarray(values, dtype=float)
    if len(x) < 2:
        return None
    return float(x.std(ddof=1) / np.sqrt(len(x)) * t_quantile(level, len(x) - 1))


def t_interval(values: Sequence[float] | np.ndarray, level: float = 0.95) -> tuple[float, float, float]:
    """(mean, low, high) of the Student t interval of the mean of ``values`` on n - 1 degrees of freedom; the
    bounds are NaN below two values."""
    x = np.asarray(values, dtype=float)
    m = float(x.mean()) if len(x) else float("nan")
    h = t_halfwidth(x, level)
    return (m, float("nan"), float("nan")) if h is None else (m, m - h, m + h)
