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


def test_the_raw_side_by_side_ceiling_steps_every_lane_in_its_own_processes():
    """``bench.py workers``' "raw W processes" column: W forked processes that only step, each
    its share of the lanes; the rate counts the frames of all of them (none lost, none twice)."""
    from omegaconf import OmegaConf

    workers = _module("workers")
    cfg = OmegaConf.create({"env": {"id": "CartPole-v1", "max_episode_steps": 50}})
    step, vec = workers._raw(cfg, 3, 0)
    assert step() == 3
    vec.close()
    done = workers._raw_side_by_side(cfg, 3, 2, 0, 0.3)
    assert [lanes for lanes, _, _ in done] == [2, 1]  # (split as env.workers splits 3 lanes)
    for lanes, frames, seconds in done:  # whole vector steps, for about the time asked
        assert frames > 0 and frames % lanes == 0 and seconds >= 0.3
    rate = workers._side_by_side_rate(done)
    assert rate == sum(f for _, f, _ in done) / max(s for _, _, s in done)
