"""``python scripts/bench.py teacher``: a distillation teacher's training frames/s on W = 1 and
W = 2 env workers (``env.workers``), beside raw env stepping.

The training is ``gp_torchrl.rl.teacher_train.collect``: ``--batches`` collector batches of the
teacher (its networks, losses and optimiser built afresh, torch seeded ``--seed`` each time),
each learned from as a real training learns, with no greedy measure (those stay in one process on
every W). Default: PPO on LunarLander-v3 at its tuned layout (conf/teacher/tuned/ppo_lunar.yaml
over the schema's defaults: rl-baselines3-zoo's 16 lanes x 1024 steps a batch, 4 epochs of
minibatches of 64); ``--kind``, ``--env``, ``--envs``
and ``--steps`` change it (other kinds and envs: the schema's defaults). W = 1 steps the lanes in
this process; W = 2 in a TorchRL ``ParallelEnv`` of 2 worker processes of half the lanes each
(started once per training: its start and end are inside the timed call). Every W trains the
same teacher (checked: byte-equal weights), so only the wall time differs.

The W's are interleaved repeat by repeat (W=1, W=2, W=1, ...), each repeat followed by a raw
single-process gymnasium ``SyncVectorEnv`` of the same lanes stepping random actions (default
autoreset) for as long as one training took, so that the shared machine's changes of speed fall
on all of them alike; each rate is the median over repeats, each ratio the median of the
repeats' own ratios. The machine's load average is printed before and after.
"""

from __future__ import annotations

import argparse
import io
import os
import statistics
import time
from pathlib import Path

import torch

CONF_DIR = Path(__file__).resolve().parents[2] / "conf"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--kind", default="ppo", choices=("ppo", "dqn", "sac"),
                        help="teacher kind (default ppo)")
    parser.add_argument("--env", default="LunarLander-v3", help="Gymnasium id")
    parser.add_argument("--envs", type=int, default=None,
                        help="lanes (teacher.envs; default: the tuned file's or the schema's)")
    parser.add_argument("--steps", type=int, default=None,
                        help="steps per lane per batch (teacher.steps; default as --envs)")
    parser.add_argument("--batches", type=int, default=2,
                        help="collector batches per timed training (default 2)")
    parser.add_argument("--workers", default="1,2",
                        help="comma-separated W values, the first is the baseline (default 1,2)")


def settings(args) -> dict:
    """The teacher config: the schema's defaults of ``--kind`` (PPO on LunarLander-v3: with
    conf/teacher/tuned/ppo_lunar.yaml over them), ``--envs`` / ``--steps`` over those."""
    from omegaconf import OmegaConf

    from gp_torchrl.rl.teacher import TEACHER_SCHEMAS
    from gp_torchrl.run.config import defaults

    config = defaults(TEACHER_SCHEMAS[args.kind])
    if args.kind == "ppo" and args.env == "LunarLander-v3":
        tuned = OmegaConf.load(CONF_DIR / "teacher" / "tuned" / "ppo_lunar.yaml")
        config.update(OmegaConf.to_container(tuned))
    if args.quick:
        config.update(envs=4, steps=16, minibatch=16, epochs=1, batch_size=16,
                      learning_starts=0, buffer_size=1000)
    for name in ("envs", "steps"):
        if getattr(args, name) is not None:
            config[name] = getattr(args, name)
    if "minibatch" in config:
        config["minibatch"] = min(config["minibatch"], config["envs"] * config["steps"])
    return {key: value for key, value in config.items()
            if key in TEACHER_SCHEMAS[args.kind].__dataclass_fields__}


def _training(args, config: dict, workers: int):
    """One timed training on ``workers``: (frames, seconds, the network's bytes)."""
    from gp_torchrl.rl.teacher_train import collect

    torch.manual_seed(args.seed)
    t0 = time.perf_counter()
    frames, network = collect(config, args.env, None, args.seed, args.batches, workers=workers)
    seconds = time.perf_counter() - t0
    buffer = io.BytesIO()
    torch.save(network.state_dict(), buffer)
    return frames, seconds, buffer.getvalue()


def _raw(env_id: str, lanes: int, seed: int):
    """A raw single-process SyncVectorEnv of ``lanes`` lanes, random actions."""
    import gymnasium as gym

    vec = gym.vector.SyncVectorEnv([lambda: gym.make(env_id) for _ in range(lanes)])
    vec.reset(seed=seed)
    vec.action_space.seed(seed)
    return vec


def _raw_rate(vec, seconds: float) -> float:
    frames, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        vec.step(vec.action_space.sample())
        frames += vec.num_envs
    return frames / (time.perf_counter() - t0)


def _workers(text: str) -> list[int]:
    try:
        workers = [int(w) for w in text.split(",") if w.strip()]
    except ValueError:
        return []
    return workers if workers and min(workers) >= 1 else []


def main(args) -> int:
    """A teacher's training frames/s on W = 1 and W = 2 env workers, beside raw env stepping."""
    from benchmarks.timing import print_table
    from gp_torchrl.rl.teacher import TeacherError
    from gp_torchrl.run.config import ConfigError

    torch.set_num_threads(1)
    workers = _workers(args.workers)
    if not workers:
        print(f"error: --workers must be comma-separated integers >= 1, got {args.workers!r}")
        return 2
    if args.quick:
        args.batches = 1
    config = settings(args)
    try:
        first = {w: _training(args, config, w) for w in workers}  # warm-up, and the check
    except (ConfigError, TeacherError, ValueError) as error:
        print(f"error: {str(error).splitlines()[0]}")
        return 2
    if len({(frames, weights) for frames, _, weights in first.values()}) != 1:
        print(f"FAIL: the W's trained different teachers (frames "
              f"{[f for f, _, _ in first.values()]})")
        return 1
    load_before = os.getloadavg()
    vec = _raw(args.env, config["envs"], args.seed)
    rates: dict[int, list[float]] = {w: [] for w in workers}
    raw_rates: list[float] = []
    try:
        for _ in range(args.repeats):
            for w in workers:
                frames, seconds, _ = _training(args, config, w)
                rates[w].append(frames / seconds)
            raw_rates.append(_raw_rate(vec, max(0.2, seconds / len(workers))))
    finally:
        vec.close()
    load_after = os.getloadavg()
    base = workers[0]
    rows = []
    for w in workers:
        ratio = statistics.median(a / b for a, b in zip(rates[w], rates[base], strict=True))
        raw = statistics.median(a / b for a, b in zip(rates[w], raw_rates, strict=True))
        rows.append([f"{args.kind} {args.env}", f"W={w}", f"{statistics.median(rates[w]):,.0f}",
                     f"{statistics.median(raw_rates):,.0f}", f"{ratio:.2f}x", f"{raw:.2f}x"])
    frames = first[base][0]
    print(f"teacher training: frames/s of the same {args.kind} training on W = "
          f"{', '.join(map(str, workers))} env workers (W=1: in-process; W > 1: a TorchRL "
          f"ParallelEnv of W processes), {args.repeats} interleaved repeats (medians), beside a "
          f"raw single-process gymnasium SyncVectorEnv of the same lanes (random actions)")
    print(f"- machine: {os.cpu_count()} CPUs; load average (1, 5, 15 min) before "
          f"{', '.join(f'{x:.2f}' for x in load_before)}, after "
          f"{', '.join(f'{x:.2f}' for x in load_after)}")
    print(f"- {args.env}: {config['envs']} lanes x {config['steps']} steps a batch, "
          f"{args.batches} batch(es) per training ({frames:,} frames, learning included; the "
          f"ParallelEnv's start and end too); every W trained the byte-identical teacher")
    print_table(["teacher", "workers", "frames/s", "raw 1-process frames/s",
                 f"vs W={base}", "vs raw"], rows, markdown=True)
    return 0
