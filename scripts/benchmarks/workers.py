"""``python scripts/bench.py workers``: env lanes in W shards (``env.workers``) vs one process.

Two cases, each on the project's Hydra config with its tuned file:

(a) one GP-DQN LunarLander-v3 generation (``env=lunar algo=gpdqn``: generation 0, ``mu``
    individuals each trained for ``algo.train_episodes`` DQN episodes then assessed greedily
    for ``algo.eval_episodes``, on K x N lanes), frames/s of the whole generation;
(b) one Tree GP CartPole-v1 assessment round (``env=cartpole algo=treegp``: ``lambda_`` random
    individuals, ``algo.reevaluation.simulation_budget`` greedy episodes each, one lane each).

For every W (``--workers``, default 1,2) a RunContext of that W runs the same work: the same
population, seeds and call counter, so every W steps exactly the same episodes (the runs are
byte-identical on every W) and only the wall time differs. The W's are interleaved, repeat by
repeat (W=1, W=2, W=1, W=2, ...), beside a raw single-process gymnasium ``SyncVectorEnv`` of
the same number of lanes stepping random actions (default autoreset), so that the shared
machine's changes of speed fall on all of them alike; each rate is the median over repeats,
each ratio the median of the repeats' own ratios. The machine's load average is printed before
and after (the 2-core machine these figures come from is shared).
"""

from __future__ import annotations

import argparse
import os
import random
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import torch

CONF_DIR = Path(__file__).resolve().parents[2] / "conf"
TARGET_A = 1.4  # W=2 against W=1, case (a), on a 2-core machine


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--workers", default="1,2",
                        help="comma-separated W values, the first is the baseline (default 1,2)")
    parser.add_argument("--cases", default="gpdqn,treegp",
                        help="comma-separated cases: gpdqn (a), treegp (b) (default both)")


def _compose(overrides: list[str]):
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        return compose("config", overrides=overrides)


def _context(cfg, workers: int):
    from omegaconf import OmegaConf

    from gp_torchrl.algorithms.algorithm import RunContext
    from gp_torchrl.rl.env_config import probe_env

    cfg = OmegaConf.merge(cfg, {"env": {"workers": workers}})
    return cfg, RunContext(cfg, *probe_env(cfg.env.id))


def _gpdqn_case(args, workers: int):
    """(a): a callable running GP-DQN generation 0 afresh (same seeds every call) -> frames."""
    from gp_torchrl.algorithms.gpdqn import GPDQN

    overrides = ["env=lunar", "algo=gpdqn"]
    if args.quick:
        overrides += ["evolution.mu=6", "algo.eval_episodes=2", "env.max_episode_steps=200"]
    cfg, ctx = _context(_compose(overrides), workers)
    algorithm = GPDQN(cfg, ctx)

    def generation() -> int:
        random.seed(args.seed)
        torch.manual_seed(args.seed)
        ctx.totals.update(episodes=0, frames=0, diverged=0, env_calls=0)
        algorithm.initial_population()
        return ctx.totals["frames"]

    lanes = cfg.evolution.mu * cfg.algo.lanes_per_individual
    note = (f"(a) GP-DQN {cfg.env.id} generation 0 (tuned config): K={cfg.evolution.mu} x "
            f"N={cfg.algo.lanes_per_individual} lanes, {cfg.algo.train_episodes} training + "
            f"{cfg.algo.eval_episodes} greedy episodes per individual, train_freq "
            f"{cfg.algo.dqn.train_freq}, max_episode_steps {cfg.env.max_episode_steps}")
    return generation, ctx, lanes, cfg, note


def _treegp_case(args, workers: int):
    """(b): a callable running one Tree GP assessment round (same seeds every call) -> frames."""
    from gp_torchrl.algorithms.treegp import TreeGP

    overrides = ["env=cartpole", "algo=treegp"]
    if args.quick:
        overrides += ["evolution.lambda_=8", "env.max_episode_steps=100"]
    cfg, ctx = _context(_compose(overrides), workers)
    algorithm = TreeGP(cfg, ctx)
    random.seed(args.seed)
    population = algorithm.new_individuals(cfg.evolution.lambda_)
    policy = algorithm.policy(population)
    k, episodes = len(population), int(cfg.algo.reevaluation.simulation_budget)

    def round_() -> int:
        ctx.totals.update(episodes=0, frames=0, diverged=0, env_calls=0)
        return ctx.assess(policy, k, 1, episodes).frames

    note = (f"(b) Tree GP {cfg.env.id} assessment round (tuned config): K={k} random "
            f"individuals x 1 lane, {episodes} greedy episodes each (simulation_budget), "
            f"max_episode_steps {cfg.env.max_episode_steps}")
    return round_, ctx, k, cfg, note


def _raw(cfg, lanes: int, seed: int) -> tuple[Callable[[], int], object]:
    """A raw single-process SyncVectorEnv of ``lanes`` lanes, random actions: one step -> frames."""
    import gymnasium as gym

    vec = gym.vector.SyncVectorEnv(
        [lambda: gym.make(cfg.env.id, max_episode_steps=cfg.env.max_episode_steps)
         for _ in range(lanes)])
    vec.reset(seed=seed)
    vec.action_space.seed(seed)

    def step() -> int:
        vec.step(vec.action_space.sample())
        return lanes

    return step, vec


def _raw_side_by_side(cfg, lanes: int, workers: int, seed: int,
                      seconds: float) -> list[tuple[int, int, float]]:
    """``workers`` raw SyncVectorEnvs (the lanes split as ``env.workers`` splits them), each
    stepping random actions in its own forked process for ``seconds``, all at once: what this
    machine gives W processes that only step, with no parent and no pipes (the ceiling of W
    env workers here). Returns each process's (lanes, frames, seconds)."""
    import multiprocessing as mp

    context = mp.get_context("fork")
    results, go = context.Queue(), context.Event()
    size, extra = divmod(lanes, workers)

    def work(n: int, worker_seed: int) -> None:
        torch.set_num_threads(1)
        step, vec = _raw(cfg, n, worker_seed)
        go.wait()
        results.put((n, *_raw_for(step, seconds)))
        vec.close()

    procs = [context.Process(target=work, args=(size + (w < extra), seed + w))
             for w in range(min(workers, lanes))]
    for proc in procs:
        proc.start()
    go.set()
    done = sorted((results.get(timeout=seconds + 120) for _ in procs), reverse=True)
    for proc in procs:
        proc.join()
    return done


def _side_by_side_rate(done: list[tuple[int, int, float]]) -> float:
    """frames/s of all the side-by-side processes together."""
    return sum(frames for _, frames, _ in done) / max(elapsed for _, _, elapsed in done)


def _timed(fn: Callable[[], int]) -> tuple[int, float]:
    t0 = time.perf_counter()
    frames = fn()
    return frames, time.perf_counter() - t0


def _raw_for(step: Callable[[], int], seconds: float) -> tuple[int, float]:
    frames, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        frames += step()
    return frames, time.perf_counter() - t0


def _bench_case(name: str, args, workers: list[int]) -> tuple[list, list[str]]:
    make = {"gpdqn": _gpdqn_case, "treegp": _treegp_case}[name]
    runs, ctxs = {}, []
    try:
        for w in workers:
            fn, ctx, lanes, cfg, note = make(args, w)
            ctxs.append(ctx)
            runs[w] = fn
        raw_step, vec = _raw(cfg, lanes, args.seed)
        frames = {w: runs[w]() for w in workers}  # warm-up (workers started, code compiled)
        if len(set(frames.values())) != 1:
            raise RuntimeError(f"{name}: the W's stepped different frames: {frames}")
        rates: dict[int, list[float]] = {w: [] for w in workers}
        raw_rates: list[float] = []
        side_rates: dict[int, list[float]] = {w: [] for w in workers}
        for _ in range(args.repeats):
            for w in workers:
                f, seconds = _timed(runs[w])
                rates[w].append(f / seconds)
            raw_seconds_asked = max(0.2, seconds / len(workers))
            raw_frames, raw_seconds = _raw_for(raw_step, raw_seconds_asked)
            raw_rates.append(raw_frames / raw_seconds)
            for w in workers:
                side_rates[w].append(raw_rates[-1] if w == 1 else _side_by_side_rate(
                    _raw_side_by_side(cfg, lanes, w, args.seed, raw_seconds_asked)))
        vec.close()
    finally:
        for ctx in ctxs:
            ctx.close()
    base = workers[0]
    rows = []
    for w in workers:
        ratio = statistics.median(a / b for a, b in zip(rates[w], rates[base], strict=True))
        raw_ratio = statistics.median(a / b for a, b in zip(rates[w], raw_rates, strict=True))
        ceiling = statistics.median(a / b for a, b in zip(side_rates[w], raw_rates, strict=True))
        target = ""
        if name == "gpdqn" and base == 1 and w == 2:
            target = f">= {TARGET_A:g}x: **{'PASS' if ratio >= TARGET_A else 'FAIL'}**"
        rows.append([name, cfg.env.id, f"W={w}", f"{statistics.median(rates[w]):,.0f}",
                     f"{statistics.median(raw_rates):,.0f}", f"{ratio:.2f}x",
                     f"{raw_ratio:.2f}x", f"{statistics.median(side_rates[w]):,.0f}",
                     f"{ceiling:.2f}x", target])
    notes = [note + f"; {frames[base]:,} frames per call, {lanes} raw lanes"]
    return rows, notes


def main(args) -> int:
    """Frames/s of a GP-DQN generation and a Tree GP assessment round on W env workers."""
    from benchmarks.timing import print_table

    torch.set_num_threads(1)
    try:
        workers = [int(w) for w in args.workers.split(",") if w.strip()]
    except ValueError:
        workers = []
    if not workers or min(workers) < 1:
        print(f"error: --workers must be comma-separated integers >= 1, got {args.workers!r}")
        return 2
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = sorted(set(cases) - {"gpdqn", "treegp"})
    if unknown or not cases:
        print(f"error: unknown case(s) {unknown or cases}: gpdqn, treegp")
        return 2
    load_before = os.getloadavg()
    rows, notes = [], []
    for name in cases:
        case_rows, case_notes = _bench_case(name, args, workers)
        rows += case_rows
        notes += case_notes
    load_after = os.getloadavg()
    print(f"env workers: frames/s of the same work on W = {', '.join(map(str, workers))} shards "
          f"(W - 1 worker processes and the main's own; W=1: in-process), {args.repeats} "
          f"interleaved repeats (medians), beside a raw single-process gymnasium SyncVectorEnv "
          f"of the same lanes (random actions)")
    print(f"- machine: {os.cpu_count()} CPUs; load average (1, 5, 15 min) before "
          f"{', '.join(f'{x:.2f}' for x in load_before)}, after "
          f"{', '.join(f'{x:.2f}' for x in load_after)}")
    for note in notes:
        print(f"- {note}")
    print("- raw W processes: W raw SyncVectorEnvs of the same lanes split W ways, each in its own "
          "process, side by side (no parent, no pipes): the most W env workers can give here; "
          "its ratio is against the raw 1-process rate")
    print_table(["case", "env", "workers", "frames/s", "raw 1-process frames/s",
                 f"vs W={workers[0]}", "vs raw", "raw W processes frames/s",
                 "raw W vs raw 1", "target"], rows, markdown=True)
    return 0
