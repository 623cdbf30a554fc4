"""Old names kept for one release (house v2 moved modules into one folder per method family).

``moved(old, targets)`` is a module ``__getattr__`` (PEP 562) for a module whose contents moved: an attribute
of the old path is looked up in ``targets`` in order, returned with a ``DeprecationWarning`` naming the new path.
Used by ``pipeline.prm``, ``pipeline.cai`` and the packages ``pipeline.stages.ppo`` / ``dpo`` / ``prm`` (modules
before house v2). Nothing imports through them; they go in the next release.
"""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Callable
from typing import Any


def moved(old: str, targets: tuple[str, ...]) -> Callable[[str], Any]:
    """A module ``__getattr__`` serving ``old``'s names from ``targets``, with a deprecation warning."""
    def __getattr__(name: str) -> Any:
        if not name.startswith("__"):  # dunder probes (pickle, inspect, pytest) are not old names
            for module in targets:
                mod = importlib.import_module(module)
                if hasattr(mod, name):
                    warnings.warn(f"{old}.{name} moved to {module}.{name}; the old path goes in the next release",
                                  DeprecationWarning, stacklevel=2)
                    return getattr(mod, name)
        raise AttributeError(f"module {old!r} has no attribute {name!r}")

    return __getattr__
