"""The one table-cell formatter."""

import math

import numpy as np

from pipeline.report.cells import fmt


def test_numbers_and_what_is_not_a_number():
    assert fmt(0.12345) == "0.123" and fmt(2, 1) == "2.0" and fmt(np.float32(0.5)) == "0.500"
    assert fmt(None) == fmt(math.nan) == fmt(math.inf) == fmt("x") == "-"
    assert fmt(None, missing="n/a") == "n/a"
