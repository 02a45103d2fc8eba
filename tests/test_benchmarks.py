"""The benchmarks' own logic that their printed figures rest on (``scripts/benchmarks/``)."""

from __future__ import annotations

import cProfile
import importlib.util
import json
import pstats

import pytest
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


def test_the_teacher_benchmark_trains_at_the_tuned_layout_by_default():
    """``bench.py teacher``'s default training: PPO on LunarLander-v3 at ppo_lunar.yaml's layout
    (the zoo's 16 lanes x 1024 steps, 4 epochs of minibatches of 64, its max_frames 1.5M);
    --envs / --steps over it."""
    from argparse import Namespace

    teacher = _module("teacher")
    args = Namespace(kind="ppo", env="LunarLander-v3", envs=None, steps=None, quick=False)
    config = teacher.settings(args)
    assert (config["kind"], config["envs"], config["steps"], config["minibatch"],
            config["epochs"], config["max_frames"]) == ("ppo", 16, 1024, 64, 4, 1_500_000)
    args.envs, args.steps = 2, 16
    assert teacher.settings(args)["minibatch"] == 32  # (at most one batch)
    args.kind, args.env = "dqn", "CartPole-v1"
    config = teacher.settings(args)
    assert config["kind"] == "dqn" and config["envs"] == 2 and "minibatch" not in config


@pytest.mark.slow  # (trains two teachers: about 10 s)
def test_the_teacher_benchmark_quick_run_trains_one_teacher_on_w_1_and_2():
    """``bench.py teacher --quick``: a row per W, both training the byte-identical teacher
    (exit 1 otherwise); lanes that do not split into W equal shards: one error line, exit 2."""
    from conftest import run_script

    bench = ROOT / "scripts" / "bench.py"
    done = run_script(bench, ["teacher", "--quick", "--repeats", "1"], timeout=300)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    rows = [line.split("|")[1:-1] for line in done.stdout.splitlines()
            if line.startswith("| ppo LunarLander-v3 |")]
    assert [row[1].strip() for row in rows] == ["W=1", "W=2"]
    assert all(float(row[2].replace(",", "")) > 0 for row in rows)
    assert "every W trained the byte-identical teacher" in done.stdout
    done = run_script(bench, ["teacher", "--quick", "--repeats", "1", "--envs", "3"],
                      timeout=300)
    assert done.returncode == 2 and "error: teacher.envs=3 lanes do not split" in done.stdout
