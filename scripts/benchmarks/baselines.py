"""``python scripts/bench.py baselines``: Tree GP / Linear GP assessment frames/s against raw
gymnasium ``SyncVectorEnv`` stepping on the same K lanes; Discrete envs and, with pendulum, Box
actions (the policies' outputs clipped to the bounds)."""

from __future__ import annotations

import argparse
import random
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from benchmarks.timing import print_table

CONF_DIR = Path(__file__).resolve().parents[2] / "conf"
BASELINE_ENVS = ("cartpole", "lunar", "pendulum")  # conf/env/<name>.yaml (pendulum: Box actions)
BASELINE_TARGET = 0.5  # assessment frames/s over raw SyncVectorEnv frames/s on the same K lanes


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``baselines`` beside the shared ones."""
    parser.add_argument("--individuals", type=int, default=None,
                        help="K, individuals assessed together (default: the tuned Tree GP "
                             "evolution.lambda_)")
    parser.add_argument("--envs", default=",".join(BASELINE_ENVS),
                        help=f"comma-separated conf/env names (default {','.join(BASELINE_ENVS)})")
    parser.add_argument("--algo", default="both", choices=("both", "treegp", "lineargp"),
                        help="whose assessment: Tree GP, Linear GP or both (default)")


def _baseline_populations(algorithm, k: int, env_name: str, algo: str) -> dict[str, list]:
    """Two populations of ``k``: the random initial one of the algorithm, and, when committed
    results exist (``results/<env>_<algo>/seed*/pareto.json``), an evolved one (their entries,
    cycled to ``k``), whose longer episodes keep more lanes busy."""
    import json

    from gp_torchrl.linear import program_from_dict
    from gp_torchrl.trees.evolution import Individual, init_population
    from gp_torchrl.trees.export import individual_from_dict

    if algo == "lineargp":
        populations = {"initial (random)": algorithm.toolbox.population(k)}
    else:
        evo = algorithm.cfg.evolution
        populations = {"initial (random)": init_population(
            algorithm.pset, k, algorithm.n_trees, min_depth=evo.init_min_depth,
            max_depth=evo.init_max_depth)}
    entries = []
    for path in sorted((CONF_DIR.parent / "results").glob(f"{env_name}_{algo}/seed*/pareto.json")):
        entries.extend(json.loads(path.read_text()))
    if entries:
        def parse(entry):  # parsed with the project's own parsers (no eval)
            if algo == "lineargp":
                return program_from_dict(entry)
            return Individual(individual_from_dict(entry, algorithm.pset))

        populations["evolved (results/ fronts)"] = [parse(entries[i % len(entries)])
                                                     for i in range(k)]
    return populations


BASELINE_SLICES = 10  # ours and raw alternate this many times within one repeat


def _run_for(fn: Callable[[], int], seconds: float) -> tuple[int, int, float]:
    """(frames, calls, elapsed s) of calling ``fn`` (returns its frames) for ``seconds``."""
    frames, calls, t0 = 0, 0, time.perf_counter()
    while True:
        frames += fn()
        calls += 1
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds:
            return frames, calls, elapsed


def _paired_rates(ours: Callable[[], int], raw: Callable[[], int], min_time: float,
                  slices: int = BASELINE_SLICES) -> tuple[float, float, float]:
    """(ours frames/s, raw frames/s, ours frames per call): ``ours`` and ``raw`` (each returns
    its frames) called in turn for ``min_time / slices`` s each, ``slices`` times, so that the
    shared machine's changes of speed, which last seconds, fall on both alike."""
    ours_total, raw_total = np.zeros(3), np.zeros(3)  # frames, calls, seconds
    for _ in range(slices):
        ours_total += _run_for(ours, min_time / slices)
        raw_total += _run_for(raw, min_time / slices)
    (frames, calls, seconds), (raw_frames, _, raw_seconds) = ours_total, raw_total
    return frames / seconds, raw_frames / raw_seconds, frames / calls


def bench_baseline_env(name: str, args, min_time: float) -> tuple[list, list]:
    """Rows and notes of one environment of ``bench_baselines``."""
    import gymnasium as gym
    from hydra import compose, initialize_config_dir

    from gp_torchrl.algorithms.algorithm import RunContext
    from gp_torchrl.rl.assessment import assess
    from gp_torchrl.rl.env_config import probe
    from gp_torchrl.rl.envs import make_lanes, reseed
    from gp_torchrl.run.experiment import ALGORITHMS

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        cfg = compose("config", overrides=[f"env={name}", f"algo={args.algo}"])
    spaces = probe(cfg.env.id)  # (Discrete or Box actions)
    k = args.individuals or (8 if args.quick else cfg.evolution.lambda_)
    max_steps = min(cfg.env.max_episode_steps, 100) if args.quick else cfg.env.max_episode_steps
    random.seed(args.seed)
    algorithm = ALGORITHMS[args.algo](cfg, RunContext(cfg, spaces.n_inputs, spaces.n_actions,
                                                      spaces=spaces))
    env = make_lanes(cfg.env.id, k, 1, seed=0, max_episode_steps=max_steps)
    vec = gym.vector.SyncVectorEnv(
        [lambda: gym.make(cfg.env.id, max_episode_steps=max_steps) for _ in range(k)])
    vec.reset(seed=args.seed)
    vec.action_space.seed(args.seed)
    calls = [0]

    def raw() -> int:
        vec.step(vec.action_space.sample())
        return k

    rows, notes = [], []
    for label, population in _baseline_populations(algorithm, k, name, args.algo).items():
        policy = algorithm.policy(population)

        def ours(policy=policy) -> int:
            reseed(env, args.seed * 1000 + calls[0])  # a new set of episodes every call
            calls[0] += 1
            return assess(env, policy, 1).frames

        ours()  # warm-up
        ours_rates, raw_rates, ratios, per_call = [], [], [], []
        for _ in range(args.repeats):
            rate, raw_rate, frames = _paired_rates(ours, raw, min_time)
            ours_rates.append(rate)
            raw_rates.append(raw_rate)
            ratios.append(rate / raw_rate)
            per_call.append(frames)
        ours_rate, raw_rate = statistics.median(ours_rates), statistics.median(raw_rates)
        ratio = statistics.median(ratios)  # of the repeats' own ratios
        rows.append([cfg.env.id, label, f"K={k}", f"{ours_rate:,.0f}", f"{raw_rate:,.0f}",
                     f"{ratio:.2f}x", f">= {BASELINE_TARGET:g}x",
                     f"**{'PASS' if ratio >= BASELINE_TARGET else 'FAIL'}**"])
        notes.append(f"{cfg.env.id}, {label}: {statistics.median(per_call):,.0f} frames per "
                     f"assessment of {k} episodes (max_episode_steps={max_steps})")
    env.close()
    vec.close()
    return rows, notes


def main(args) -> int:
    """Tree GP / Linear GP assessment frames/s vs raw SyncVectorEnv on the same lanes."""
    torch.set_num_threads(1)
    min_time = 0.3 if args.quick else 2.0
    algos = ("treegp", "lineargp") if args.algo == "both" else (args.algo,)
    rows, notes = [], []
    for algo in algos:
        for name in args.envs.split(","):
            one = argparse.Namespace(**{**vars(args), "algo": algo})
            env_rows, env_notes = bench_baseline_env(name, one, min_time)
            rows += [[algo, *row] for row in env_rows]
            notes += [f"{algo}: {note}" for note in env_notes]
    print(f"{' and '.join(algos)} assessment (1 episode per individual, K lanes, greedy, exact "
          f"episode accounting) vs raw gymnasium SyncVectorEnv of K lanes (random actions, "
          f"autoreset); each of {args.repeats} repeats alternates the two {BASELINE_SLICES} "
          f"times for >= {min_time / BASELINE_SLICES:g} s each; the medians of the repeats' "
          f"rates, and of their ratios")
    for note in notes:
        print(f"- {note}")
    print_table(["algo", "env", "population", "lanes", "assess frames/s", "raw frames/s",
                 "ratio", "target", "result"], rows, markdown=True)
    return 0  # a missed speed target is reported, not an error

