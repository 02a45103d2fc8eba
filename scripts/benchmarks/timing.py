"""Timing and printing helpers shared by the benchmarks of ``scripts/bench.py``.

Timing: every measured callable is warmed up, then called ``n`` times per repeat (``n`` chosen so a
repeat lasts at least ``min_time``), with the garbage collector off; repeats of the evaluators that
are compared are interleaved (ours, baseline, ours, baseline, ...) so that noise from the shared
machine hits both; each reported time is the median over repeats of the per-call time, and every
ratio is a ratio of medians measured in the same run.
"""

from __future__ import annotations

import gc
import math
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass


# --- timing --------------------------------------------------------------------------------------
@dataclass
class Timing:
    """Per-call seconds of one callable: the median over repeats, and every repeat."""

    median: float
    runs: list[float]
    calls_per_repeat: int

    @property
    def spread(self) -> float:
        """(max - min) / median over repeats: a rough noise indicator."""
        return (max(self.runs) - min(self.runs)) / self.median if self.median > 0 else 0.0


def time_calls(fn: Callable[[], object], n: int) -> float:
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        return (time.perf_counter() - t0) / n
    finally:
        if gc_was_enabled:
            gc.enable()


def measure(
    fns: dict[str, Callable[[], object]], repeats: int, min_time: float, warmup: int = 1
) -> dict[str, Timing]:
    """Time several callables with interleaved repeats; median per-call seconds of each."""
    calls = {}
    for name, fn in fns.items():
        for _ in range(warmup):
            fn()
        one = time_calls(fn, 1)
        calls[name] = max(1, math.ceil(min_time / max(one, 1e-9)))
    runs: dict[str, list[float]] = {name: [] for name in fns}
    gc.collect()
    for _ in range(repeats):
        for name, fn in fns.items():
            runs[name].append(time_calls(fn, calls[name]))
    return {
        name: Timing(statistics.median(r), r, calls[name]) for name, r in runs.items()
    }



# --- formatting ----------------------------------------------------------------------------------
def fmt_time(s: float | None) -> str:
    if s is None or not math.isfinite(s):
        return "-"
    if s < 1e-3:
        return f"{s * 1e6:.1f} us"
    if s < 1.0:
        return f"{s * 1e3:.2f} ms"
    return f"{s:.2f} s"


def fmt_rate(r: float | None) -> str:
    """Node evaluations (or elements) per second."""
    if r is None or not math.isfinite(r):
        return "-"
    if r >= 1e9:
        return f"{r / 1e9:.2f} G/s"
    if r >= 1e6:
        return f"{r / 1e6:.1f} M/s"
    return f"{r / 1e3:.1f} k/s"


def print_table(headers: Sequence[str], rows: Sequence[Sequence[str]], markdown: bool = False):
    widths = [max(len(str(h)), *(len(str(r[i])) for r in rows)) for i, h in enumerate(headers)]
    if markdown:
        print("| " + " | ".join(str(h) for h in headers) + " |")
        print("|" + "|".join("---" for _ in headers) + "|")
        for r in rows:
            print("| " + " | ".join(str(c) for c in r) + " |")
        return
    line = "  ".join(str(h).ljust(w) for h, w in zip(headers, widths, strict=True))
    print(line)
    print("-" * len(line))
    for r in rows:
        print("  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)))


