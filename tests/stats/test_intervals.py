"""The one standard error and t interval, against their definitions computed by hand."""

import math

import numpy as np
import pytest
from scipy.stats import t as student_t

from pipeline.stats.intervals import stderr, stderr_rows, t_halfwidth, t_interval, t_quantile


def test_stderr_is_sd_over_root_n():
    x = [1.0, 2.0, 4.0, 7.0]
    m = sum(x) / 4
    sd = math.sqrt(sum((v - m) ** 2 for v in x) / 3)
    assert stderr(x) == pytest.approx(sd / 2)
    assert math.isnan(stderr([3.0])) and stderr([3.0], below_two=0.0) == 0.0 and math.isnan(stderr([]))


def test_stderr_rows_matches_stderr_per_row():
    a = np.random.default_rng(0).normal(size=(3, 5))
    assert stderr_rows(a) == pytest.approx([stderr(r) for r in a])
    assert all(math.isnan(v) for v in stderr_rows(np.ones((2, 1))))


def test_t_interval_covers_like_a_t_interval():
    x = np.array([0.1, 0.3, 0.2, 0.5, 0.4])
    m, lo, hi = t_interval(x, 0.9)
    h = student_t.ppf(0.95, 4) * x.std(ddof=1) / math.sqrt(5)
    assert m == pytest.approx(0.3) and (lo, hi) == pytest.approx((0.3 - h, 0.3 + h))
    assert t_halfwidth(x, 0.9) == pytest.approx(h) and t_quantile(0.95, 4) == pytest.approx(2.7764451)
    assert t_halfwidth([1.0]) is None and all(math.isnan(v) for v in t_interval([1.0])[1:])


def test_a_t_interval_holds_its_level_on_normal_draws():
    rng = np.random.default_rng(1)
    covered = 0
    for _ in range(2000):
        _, lo, hi = t_interval(rng.normal(size=4))
        covered += lo <= 0.0 <= hi
    assert 0.93 <= covered / 2000 <= 0.97
