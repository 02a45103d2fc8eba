"""The benchmarks' own logic that their printed figures rest on (``scripts/benchmarks/``)."""

from __future__ import annotations

import cProfile
import importlib.util
import json
import pstats

from conftest import ROOT


def _module(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / "benchmarks" /
                                                  f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def step(n: int) -> str:
    # own time here, and in builtins / the standard library called from here
    return json.dumps(sorted(range(n), key=lambda i: -i))


def workload() -> None:
    for _ in range(7):
        step(20_000)


def test_the_time_split_gives_each_functions_own_time_to_its_file_and_builtins_to_callers():
    profiling = _module("profiling")
    parts = (("g", "this test", ("/tests/test_benchmarks.py",), ""),
             ("g", "rest", ("",), ""))
    profiler = cProfile.Profile()
    profiler.enable()
    workload()
    profiler.disable()
    stats = pstats.Stats(profiler).stats
    seconds, calls, steps = profiling.profile_parts(stats, parts,
                                                    ("tests/test_benchmarks.py", "step"))
    own = sum(tt for _cc, _nc, tt, _ct, _callers in stats.values())
    assert abs(sum(seconds.values()) - own) <= 1e-9 * max(own, 1.0)  # every second, once
    # sorted, json.dumps and the key lambda (called from here) all count for this file
    assert seconds["this test"] >= 0.95 * own, seconds
    assert steps == 7
    assert calls["this test"] == 1 + 7 + 7 * 20_000  # workload, step, the key lambda
