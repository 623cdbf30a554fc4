"""How a number is written into a report table: the one formatter of every markdown and HTML table."""

from __future__ import annotations

import math
import numbers
from typing import Any


def fmt(x: Any, nd: int = 3, missing: str = "-") -> str:
    """A table cell: ``x`` to ``nd`` decimals; ``missing`` for None, a non-number or a non-finite number."""
    if isinstance(x, numbers.Real) and math.isfinite(x):
        return f"{float(x):.{nd}f}"
    return missing
