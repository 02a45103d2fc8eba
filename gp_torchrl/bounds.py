"""The bounds of a Box action space, as an entry's ``"action_bounds"`` holds them.

A module of the lowest layer: the exports (``trees/export.py``, ``linear/export.py``) write and
check them; ``rl/spaces.py`` reads them from a Gymnasium space.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["action_bounds", "one_line"]


def one_line(text: str) -> str:
    """``text`` on one line (every run of whitespace one space)."""
    return " ".join(str(text).split())


def _plain(value: Any) -> Any:
    """An array's (numpy, torch) values as a plain list; anything else as is."""
    if hasattr(value, "tolist") and not isinstance(value, (list, tuple)):
        return value.tolist()
    return value


def _bound_list(value: Any, name: str, n_outputs: int | None) -> tuple[float, ...]:
    value = _plain(value)
    if not isinstance(value, Sequence) or isinstance(value, (str, bytes)):
        raise ValueError(f"'action_bounds' {name} must be a list of numbers, got "
                         f"{type(value).__name__}")
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
            raise ValueError(f"'action_bounds' {name} must hold numbers, got {v!r:.40}")
        try:
            f = float(v)
        except OverflowError:
            f = math.inf
        if not math.isfinite(f):
            raise ValueError(f"'action_bounds' {name} must be finite, got {v!r:.40}")
        out.append(f)
    if not out or (n_outputs is not None and len(out) != n_outputs):
        expected = "at least one" if n_outputs is None else str(n_outputs)
        raise ValueError(f"'action_bounds' {name} has {len(out)} values, {expected} expected "
                         f"(one per output)")
    return tuple(out)


def action_bounds(value: Any, n_outputs: int | None = None) -> tuple[tuple[float, ...],
                                                                     tuple[float, ...]]:
    """``(low, high)`` float tuples of an ``"action_bounds"`` value ``[[low, ...], [high,
    ...]]`` (or a ``(low, high)`` pair of sequences or arrays), checked strictly: two lists of
    finite numbers (not bools) of equal length (``n_outputs``, when given), every low below
    its high. ValueError (one line) otherwise."""
    value = _plain(value)
    if (not isinstance(value, Sequence) or isinstance(value, (str, bytes))
            or len(value) != 2):
        raise ValueError(f"'action_bounds' must be [[low, ...], [high, ...]], got "
                         f"{one_line(repr(value))[:60]}")
    low = _bound_list(value[0], "low", n_outputs)
    high = _bound_list(value[1], "high", len(low))
    bad = [i for i, (lo, hi) in enumerate(zip(low, high, strict=True)) if not lo < hi]
    if bad:
        raise ValueError(f"'action_bounds': low must be below high, not at output {bad[0]} "
                         f"({low[bad[0]]!r} >= {high[bad[0]]!r})")
    return low, high
