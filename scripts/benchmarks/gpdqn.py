"""``python scripts/bench.py gpdqn``: GP-DQN training throughput (env frames/s, learning on)
against raw gymnasium stepping, and where the training time goes.

Env frames per second of ``train_population`` (learning on: policy, DQN updates,
target updates) on the project's default GP-DQN config (Hydra ``conf/``, K = evolution.mu,
N = algo.lanes_per_individual), beside a raw gymnasium ``SyncVectorEnv`` of the same K*N lanes
stepping random actions, repeats interleaved; then, from separate runs under cProfile (the
standard library's profiler: no function of the code under test is replaced), where the
training wall time goes, by the files it is spent in (env, policy, DQN update, loop).
``--train-freq T`` sets algo.dqn.train_freq: T env steps per collector batch, then
algo.dqn.updates_per_step updates, so the update parts fall to about 1/T per env step. Episode
lengths (so the number of env steps and the share of paused lanes) follow the learning, so frames
and steps differ between values of T.
Exit 0 even when a target FAILs (2 for bad arguments).
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import math
import random
import statistics
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import torch

from benchmarks.profiling import profile_parts
from benchmarks.timing import Timing, fmt_time, print_table, time_calls
from gp_torchrl.trees.primitives import make_pset

GPDQN_ENVS = ("lunar", "cartpole")  # conf/env/<name>.yaml
GPDQN_TARGETS = {"LunarLander-v3": 0.5, "CartPole-v1": 0.3}  # GP-DQN frames/s over raw frames/s
GPDQN_QUICK = {"mu": 4, "lanes": 2, "episodes": 2, "max_episode_steps": 100}
RAW_MIN_TIME = 0.25  # seconds of raw SyncVectorEnv stepping per repeat (quick: --min-time)
CONF_DIR = Path(__file__).resolve().parents[2] / "conf"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``gpdqn`` beside the shared ones."""
    parser.add_argument("--episodes", type=int, default=None,
                        help="training episodes per individual (default: algo.train_episodes)")
    parser.add_argument("--individuals", type=int, default=None,
                        help="K, individuals trained together (default: evolution.mu)")
    parser.add_argument("--lanes", type=int, default=None,
                        help="N, lanes per individual (default: algo.lanes_per_individual)")
    parser.add_argument("--envs", default=",".join(GPDQN_ENVS),
                        help=f"comma-separated conf/env names (default {','.join(GPDQN_ENVS)})")
    parser.add_argument("--train-freq", type=int, default=None,
                        help="env steps per collector batch (default: algo.dqn.train_freq)")
    parser.add_argument("--pool", type=int, default=None, metavar="L",
                        help="L env lanes shared by all individuals, at most N each (default: "
                             "algo.lane_pool; 0: lanes bound to individuals)")
    parser.add_argument("--collector", action="store_true",
                        help="gather the steps with torchrl's Collector, not the direct loop")
    parser.add_argument("--split-runs", type=int, default=None,
                        help="cProfile'd runs per env for the time split (default 3, quick 1; "
                             "0: no split)")
    parser.add_argument("--profile", type=int, default=0, metavar="N",
                        help="also print the top N functions of one cProfile'd run per env")


@dataclass
class GpdqnCase:
    """One environment's benchmark inputs, from the project's Hydra config."""

    name: str  # conf/env name
    env_id: str
    max_episode_steps: int
    k: int  # individuals (evolution.mu)
    n: int  # lanes per individual (with a pool: at most)
    episodes: int
    n_actions: int
    pset: object
    population: list
    dqn: object
    replay: object
    target: object
    notes: list[str]
    pool: int | None = None  # L lanes shared by all individuals (algo.lane_pool)
    direct: bool = True  # the direct loop (else torchrl's Collector)

    @property
    def lanes(self) -> int:
        return self.pool or self.k * self.n

    @property
    def layout(self) -> str:
        return f"pool {self.pool} (N<={self.n})" if self.pool else f"{self.k}x{self.n}={self.lanes}"


def _gpdqn_case(name: str, args) -> GpdqnCase:
    """Compose ``config.yaml`` with ``env=<name>`` (Hydra) and build the training inputs."""
    import gymnasium as gym
    from hydra import compose, initialize_config_dir

    from gp_torchrl.algorithms.dqn_training import dqn_settings
    from gp_torchrl.trees.evolution import init_population

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        cfg = compose("config", overrides=[f"env={name}"])
    algo, evo = cfg.algo, cfg.evolution
    k, n, episodes = evo.mu, algo.lanes_per_individual, algo.train_episodes
    max_steps = cfg.env.max_episode_steps
    if args.quick:
        k, n, episodes = GPDQN_QUICK["mu"], GPDQN_QUICK["lanes"], GPDQN_QUICK["episodes"]
        max_steps = min(max_steps, GPDQN_QUICK["max_episode_steps"])
    if args.episodes is not None:
        episodes = args.episodes
    k = args.individuals if args.individuals is not None else k
    n = args.lanes if args.lanes is not None else n
    probe = gym.make(cfg.env.id)
    n_inputs, n_actions = int(probe.observation_space.shape[0]), int(probe.action_space.n)
    probe.close()

    dqn, replay, target = dqn_settings(cfg)  # the run's own parsing (unknown keys: errors)
    if args.train_freq is not None:
        dqn = dataclasses.replace(dqn, train_freq=args.train_freq)
    pset = make_pset(n_inputs, algo.primitives, constant_range=tuple(algo.constant_range))
    random.seed(args.seed)
    population = init_population(pset, k, n_actions, min_depth=evo.init_min_depth,
                                 max_depth=evo.init_max_depth)
    pool = args.pool if args.pool is not None else algo.get("lane_pool")
    pool = pool or None
    notes = [
        f"{cfg.env.id}: K={k} individuals x N={n} lanes"
        f"{f' (at most, from a pool of {pool})' if pool else ''}, "
        f"{episodes} training episodes each, "
        f"{'torchrl Collector' if args.collector else 'direct loop'}, "
        f"max_episode_steps={max_steps}; {dqn}; {replay}; {target}; "
        f"make_pset({n_inputs}, {algo.primitives!r}), random.seed({args.seed}), "
        f"init_population(..., min_depth={evo.init_min_depth}, max_depth={evo.init_max_depth}): "
        f"{sum(len(t) for ind in population for t in ind)} nodes in {k * n_actions} trees"
    ]
    return GpdqnCase(name, cfg.env.id, max_steps, k, n, episodes, n_actions, pset, population,
                     dqn, replay, target, notes, pool, not args.collector)


def _gpdqn_train(case: GpdqnCase, seed: int):
    """One ``train_population`` call on fresh lanes and a fresh copy of the population.

    Returns ``(TrainResult, wall seconds of the call)``. Lanes, population and torch's RNG are
    rebuilt the same way every time, so every run does the same work (same frames).
    """
    import copy

    from gp_torchrl.algorithms.dqn_training import train_population
    from gp_torchrl.rl.envs import make_lanes

    shape = (1, case.pool) if case.pool else (case.k, case.n)
    env = make_lanes(case.env_id, *shape, seed=2 * seed, max_episode_steps=case.max_episode_steps)
    individuals = copy.deepcopy(case.population)
    torch.manual_seed(seed)
    try:
        t0 = time.perf_counter()
        result = train_population(
            individuals, case.pset, env, train_episodes=case.episodes, dqn=case.dqn,
            replay=case.replay, target=case.target, direct=case.direct,
            lanes_per_individual=case.n if case.pool else None,
        )
        wall = time.perf_counter() - t0
    finally:
        env.close()
    return result, wall


def _raw_stepper(case: GpdqnCase, seed: int):
    """Raw gymnasium ``SyncVectorEnv`` of K*N lanes (or the pool's L; default autoreset),
    random actions."""
    import gymnasium as gym

    lanes = case.lanes
    vec = gym.vector.SyncVectorEnv(
        [lambda: gym.make(case.env_id, max_episode_steps=case.max_episode_steps)
         for _ in range(lanes)]
    )
    vec.reset(seed=seed)
    vec.action_space.seed(seed)

    def step():
        vec.step(vec.action_space.sample())

    return vec, step


# (group, part, path fragments, what it covers); the order of the split table. A function's own
# time goes to the first part one of whose fragments is in its file's path ("/"-separated);
# builtins, the standard library and numpy belong to no part: their time goes to their callers.
GPDQN_PARTS = (
    ("env", "gym simulators", ("/gymnasium/envs/", "/Box2D/"),
     "the environments' own code (gymnasium/envs: CartPole, LunarLander's Box2D calls)"),
    ("env", "gymnasium vector, wrappers", ("/gymnasium/",),
     "SyncVectorEnv, TimeLimit / order-enforcing / checker wrappers, spaces (sampling, checks)"),
    ("env", "gp_torchrl lanes", ("/gp_torchrl/rl/envs.py", "/gp_torchrl/rl/assessment.py"),
     "the lane vector env (partial resets, step mask), LaneAccounts / EpisodeTracker, "
     "TrackEpisodes"),
    ("env", "torchrl envs", ("/torchrl/envs/",),
     "EnvBase.step / reset / step_and_maybe_reset, GymWrapper, transforms, step_mdp"),
    ("env", "torchrl collector", ("/torchrl/collectors/",),
     "Collector iteration (with --collector; the direct loop does not use it)"),
    ("policy", "Forest",
     ("/gp_torchrl/trees/forest.py", "/gp_torchrl/trees/program.py", "/gp_torchrl/native/"),
     "Forest forward (policy, loss online and target), the reverse sweep, compile, write-back; "
     "the compiled evaluator's Python side"),
    ("policy", "torchrl modules", ("/torchrl/modules/",),
     "EGreedyModule, QValueModule, actors' plumbing"),
    ("policy", "gp_torchrl actors", ("/gp_torchrl/rl/actors.py",),
     "the Forest's TensorDict actors"),
    ("update", "torchrl objectives", ("/torchrl/objectives/",),
     "DQNLoss, the TD(0) estimator, HardUpdate / SoftUpdate"),
    ("update", "torchrl data", ("/torchrl/data/",), "replay buffers, storages, samplers, specs"),
    ("update", "torch optim", ("/torch/optim/",), "Adam step, zero_grad, optimizer hooks"),
    ("update", "torch autograd", ("/torch/autograd/", "/torch/_tensor.py"),
     "Tensor.backward and the autograd Function machinery"),
    ("loop", "gpdqn", ("/gp_torchrl/algorithms/gpdqn.py",),
     "train_population: the direct loop, update(), epsilon schedule, lane pool, replay adapter"),
    ("loop", "tensordict", ("/tensordict/",), "TensorDict construction, indexing, to_module"),
    ("loop", "torch (Python)", ("/torch/",), "torch's other Python layers (nn.Module calls, ...)"),
    ("other", "gp_torchrl (other)", ("/gp_torchrl/",), "the rest of gp_torchrl"),
    ("other", "other Python", ("",), "any other package (hydra, omegaconf, deap, ...)"),
)
STEP_FUNCTION = ("/gp_torchrl/rl/envs.py", "step")  # one call per env step of all lanes


def _gpdqn_split(case: GpdqnCase, seed: int, runs: int):
    """Profiled runs (cProfile): {part: seconds per run}, calls per run, env steps per run,
    walls, garbage-collector seconds per run (``gc.callbacks``; inside the parts' times)."""
    import cProfile
    import pstats

    totals: dict[str, float] = {}
    calls: dict[str, float] = {}
    walls, steps, gc_s = [], [], []
    for _ in range(runs):
        pauses = []

        def on_gc(phase, _info, pauses=pauses):
            pauses.append((phase, time.perf_counter()))

        gc.callbacks.append(on_gc)
        profiler = cProfile.Profile()
        t0 = time.perf_counter()
        try:
            profiler.enable()
            result, _ = _gpdqn_train(case, seed)
        finally:
            profiler.disable()
            gc.callbacks.remove(on_gc)
        walls.append(time.perf_counter() - t0)
        gc_s.append(sum(b[1] - a[1] for a, b in zip(pauses[::2], pauses[1::2], strict=False)))
        seconds, n_calls, n_steps = profile_parts(
            pstats.Stats(profiler).stats, GPDQN_PARTS, STEP_FUNCTION)
        steps.append(n_steps)
        for p, v in seconds.items():
            totals[p] = totals.get(p, 0.0) + v / runs
        for p, c in n_calls.items():
            calls[p] = calls.get(p, 0) + c / runs
    return totals, calls, steps, walls, statistics.median(gc_s), result


def _gpdqn_profile(case: GpdqnCase, seed: int, top: int) -> None:
    import cProfile
    import pstats

    profiler = cProfile.Profile()
    profiler.enable()
    _gpdqn_train(case, seed)
    profiler.disable()
    print(f"\n# cProfile of one {case.env_id} run (top {top} by own time; profiler overhead "
          "inflates Python-heavy calls)")
    pstats.Stats(profiler).sort_stats("tottime").print_stats(top)


def _gpdqn_measure(name: str, args, split_runs: int, raw_time: float, notes: list[str]):
    """One env: interleaved timed repeats (GP-DQN, raw), then the profiled split runs."""
    case = _gpdqn_case(name, args)
    notes.extend(case.notes)
    lanes = case.lanes
    t_start = time.perf_counter()
    vec, raw_step = _raw_stepper(case, args.seed)
    try:
        # warm-up: one training run (imports, first-call costs) and a few raw steps
        result, _ = _gpdqn_train(case, args.seed)
        raw_step_s = time_calls(raw_step, 3)
        raw_calls = max(1, math.ceil(raw_time / max(raw_step_s, 1e-9)))
        gp_runs, raw_runs, frames = [], [], []
        for _ in range(args.repeats):
            result, wall = _gpdqn_train(case, args.seed)
            gp_runs.append(wall)
            frames.append(result.frames)
            raw_runs.append(time_calls(raw_step, raw_calls))
    finally:
        vec.close()
    gp_t = Timing(statistics.median(gp_runs), gp_runs, 1)
    raw_t = Timing(statistics.median(raw_runs), raw_runs, raw_calls)
    gp_rate = statistics.median(f / w for f, w in zip(frames, gp_runs, strict=True))
    raw_rate = lanes / raw_t.median
    split = _gpdqn_split(case, args.seed, split_runs) if split_runs > 0 else None
    print(f"# {case.env_id} done in {time.perf_counter() - t_start:.1f} s", flush=True)
    if args.profile:
        _gpdqn_profile(case, args.seed, args.profile)
    return case, result, gp_t, raw_t, gp_rate, raw_rate, frames, split


def main(args) -> int:
    """GP-DQN training throughput (env frames/s, learning on) vs raw SyncVectorEnv stepping."""
    names = [s.strip() for s in args.envs.split(",") if s.strip()]
    unknown = [s for s in names if not (CONF_DIR / "env" / f"{s}.yaml").exists()]
    if unknown or not names:
        print(f"bench gpdqn: unknown env config(s) {unknown or names}; known: "
              f"{sorted(p.stem for p in (CONF_DIR / 'env').glob('*.yaml'))}", file=sys.stderr)
        return 2
    for option in ("episodes", "individuals", "lanes", "train_freq"):
        value = getattr(args, option)
        if value is not None and value < 1:
            print(f"bench gpdqn: --{option.replace('_', '-')} must be >= 1, got {value}",
                  file=sys.stderr)
            return 2
    split_runs = args.split_runs if args.split_runs is not None else (1 if args.quick else 3)
    raw_time = args.min_time if args.quick else max(args.min_time, RAW_MIN_TIME)
    import gymnasium
    import torchrl

    print(
        f"# bench gpdqn: torch {torch.__version__}, torchrl {torchrl.__version__}, gymnasium "
        f"{gymnasium.__version__}, {torch.get_num_threads()} thread, repeats={args.repeats}, "
        f"split runs={split_runs}, seed={args.seed}{' (quick)' if args.quick else ''}"
    )
    print("# GP-DQN frames/s = TrainResult.frames (steps on counted lanes) / wall of one "
          "train_population call (fresh make_lanes + population copy per call, not timed);")
    print(f"# raw frames/s = K*N per SyncVectorEnv.step(action_space.sample()) (default "
          f"autoreset), >= {raw_time}s per repeat; repeats interleaved, medians reported")
    results, notes = [], []
    crashed = []
    for name in names:
        try:
            results.append(_gpdqn_measure(name, args, split_runs, raw_time, notes))
        except Exception:  # a crash is an error (exit 1), unlike a missed target
            crashed.append(name)
            notes.append(f"env {name} crashed:\n{traceback.format_exc()}")
            print(f"# {name} CRASHED", flush=True)

    for case, result, gp_t, raw_t, gp_rate, raw_rate, frames, split in results:
        lanes = case.lanes
        print()
        print(f"## {case.env_id}: K={case.k}, lanes {case.layout}, "
              f"{case.episodes} episodes per individual")
        print(
            f"GP-DQN: {statistics.median(frames):,.0f} frames "
            f"({'same' if len(set(frames)) == 1 else 'varying'} every run), {result.episodes} "
            f"episodes, {result.updates} updates, {fmt_time(gp_t.median)} per train_population "
            f"[{fmt_time(min(gp_t.runs))} .. {fmt_time(max(gp_t.runs))}] -> "
            f"{gp_rate:,.0f} frames/s"
        )
        print(
            f"raw SyncVectorEnv({lanes}): {fmt_time(raw_t.median)} per step "
            f"[{fmt_time(min(raw_t.runs))} .. {fmt_time(max(raw_t.runs))}], "
            f"{raw_t.calls_per_repeat} steps/repeat -> {raw_rate:,.0f} frames/s; "
            f"ratio {gp_rate / raw_rate:.3f}x"
        )
        if split is None:  # --split-runs 0
            continue
        parts, calls, steps, walls, gc_s, _ = split
        n_steps = statistics.median(steps)
        wall = statistics.median(walls)
        used = statistics.median(frames) / (n_steps * lanes) if n_steps else float("nan")
        print(
            f"time split ({len(walls)} cProfile'd run(s), {fmt_time(wall)} wall, "
            f"{(wall / gp_t.median - 1):+.0%} vs unprofiled): {n_steps:,.0f} env steps of "
            f"{lanes} lanes, {used:.0%} of lane-steps counted (the rest: lanes paused once "
            f"their individual has its episodes); per step {fmt_time(wall / max(n_steps, 1))} "
            f"in all, raw stepping of all {lanes} lanes {fmt_time(raw_t.median)}"
        )
        total = sum(parts.values())
        rows, group_s = [], {}
        for group, part, _fragments, _what in GPDQN_PARTS:
            s = parts.get(part, 0.0)
            group_s[group] = group_s.get(group, 0.0) + s
            c = calls.get(part, 0)
            rows.append([group, part, f"{c:,.0f}", fmt_time(s), fmt_time(s / c) if c else "-",
                         fmt_time(s / n_steps) if n_steps else "-", f"{s / total:.1%}"])
        print_table(["group", "part", "calls", "time/run", "per call", "per env step", "share"],
                    rows)
        print("groups: " + ", ".join(f"{g} {s / total:.1%}" for g, s in group_s.items())
              + f"; garbage collection {fmt_time(gc_s)} per run, inside the parts")
        target = GPDQN_TARGETS.get(case.env_id)
        if target is not None and n_steps:
            per_step = statistics.median(frames) / n_steps
            budget = per_step / (target * raw_rate)
            sim = (parts.get("gym simulators", 0.0)
                   + parts.get("gymnasium vector, wrappers", 0.0)) / n_steps
            print(
                f"budget: {target:g}x of raw needs <= {fmt_time(budget)} per env step at this "
                f"run's {per_step:.1f} counted frames per step; gym (simulators, vector env) "
                f"takes {fmt_time(sim)} of it, leaving {fmt_time(budget - sim)} for everything "
                f"else, which takes {fmt_time(total / n_steps - sim)} now "
                f"({(total / n_steps - sim) / max(budget - sim, 1e-9):.1f}x over)"
                if budget > sim else
                f"budget: {target:g}x of raw needs <= {fmt_time(budget)} per env step at this "
                f"run's {per_step:.1f} counted frames per step, less than gym alone takes "
                f"({fmt_time(sim)})"
            )

    print()
    print("- parts: each function's own time (cProfile tottime) by the file it is in; builtins, "
          "the standard library and numpy count for their callers; calls: Python calls in the "
          "part's files")
    for _group, part, _fragments, what in GPDQN_PARTS:
        print(f"- {part}: {what}")
    for note in notes:
        print(f"- {note}")
    print()
    md = []
    for case, _result, _gp, _raw, gp_rate, raw_rate, _f, _s in results:
        ratio = gp_rate / raw_rate
        target = GPDQN_TARGETS.get(case.env_id)
        verdict = "-" if target is None else ("PASS" if ratio >= target else "FAIL")
        md.append([case.env_id, case.layout, f"{gp_rate:,.0f}",
                   f"{raw_rate:,.0f}", f"{ratio:.3f}x",
                   "-" if target is None else f">= {target:g}x", f"**{verdict}**"])
    md.extend([name, "-", "-", "-", "-", "-", "**ERROR**"] for name in crashed)
    print_table(["env", "lanes", "GP-DQN frames/s", "raw frames/s", "ratio", "target", "result"],
                md, markdown=True)
    return 1 if crashed else 0  # a missed speed target is reported, not an error


