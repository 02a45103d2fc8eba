"""``python scripts/bench.py distill``: fitting the constants of K individuals to a teacher.

One batched Forest of K individuals (``gp_torchrl.algorithms.distill.fit_constants``: one Adam over
the ``[K, C]`` constants, one forward and one reverse sweep per step for all K) against a loop over
K single-individual Forests, each fitted alone with the same settings, the same steps and the
same batches (the same seed before each fit). Individuals: A = 4 random trees each (Lunar
Lander's 8 inputs, GP-DQN's primitive set, genHalfAndHalf of depth 2-4); dataset: ``--states``
observations labelled by a random 64x64 MLP teacher. Repeats alternate the two; the reported
times are medians and the ratio is theirs. Samples/s counts individual-states: K x steps x batch
per second. The fitted constants of both are checked equal (individuals never mix).
"""

from __future__ import annotations

import argparse
import random
import statistics
import time

import torch

from gp_torchrl import make_pset
from gp_torchrl.algorithms.distill import DAggerDataset, FitSettings, fit_constants
from gp_torchrl.rl.teacher import Teacher, TeacherSpec, make_network
from gp_torchrl.trees.evolution import init_population
from gp_torchrl.trees.forest import Forest

TARGET = 10.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--individuals", type=int, default=100, help="K (default 100)")
    parser.add_argument("--states", type=int, default=65536, help="dataset size (default 64k)")
    parser.add_argument("--steps", type=int, default=10, help="Adam steps per fit (default 10)")
    parser.add_argument("--batch", type=int, default=512,
                        help="states per step (default 512, algo.fit.batch_size)")
    parser.add_argument("--loss", default="ce", choices=("ce", "kl", "advantage"))


def _fit(population, pset, dataset, settings, seed) -> tuple[float, torch.Tensor]:
    forest = Forest([[list(t) for t in ind] for ind in population], pset)
    torch.manual_seed(seed)
    start = time.perf_counter()
    fit_constants(forest, dataset, settings)
    return time.perf_counter() - start, forest.constants.detach()


def main(args: argparse.Namespace) -> int:
    k, steps, batch = args.individuals, args.steps, args.batch
    if args.quick:
        k, steps, batch, args.states = min(k, 10), 2, 256, 4096
    if min(k, steps, batch, args.states) < 1:
        print("error: --individuals, --steps, --batch and --states must be >= 1")
        return 2
    random.seed(args.seed)
    torch.manual_seed(args.seed)
    pset = make_pset(8, "gpdqn")
    population = init_population(pset, k, 4, min_depth=2, max_depth=4)
    spec = TeacherSpec(kind="ppo", env_id="LunarLander-v3", n_inputs=8, n_actions=4,
                       hidden=[64, 64], activation="tanh")
    dataset = DAggerDataset(Teacher(make_network(spec), spec), capacity=args.states)
    dataset.add(torch.randn(args.states, 8))
    settings = FitSettings(loss=args.loss, steps=steps, batch_size=batch)
    nodes = Forest(population, pset).n_nodes

    batched_times, loop_times = [], []
    for repeat in range(args.repeats + 1):  # the first is a warm-up
        seconds, together = _fit(population, pset, dataset, settings, args.seed)
        loop, alone = 0.0, []
        for ind in population:
            s, constants = _fit([ind], pset, dataset, settings, args.seed)
            loop += s
            alone.append(constants[0])
        if repeat == 0:
            for i, row in enumerate(alone):  # the same fits, individual by individual
                n = Forest([population[i]], pset).n_constants[0]
                if not torch.equal(together[i, :n], row[:n]):
                    print(f"FAIL: individual {i}'s constants differ when fitted alone")
                    return 1
            continue
        batched_times.append(seconds)
        loop_times.append(loop)
    ours, base = statistics.median(batched_times), statistics.median(loop_times)
    samples = k * steps * batch
    ratio = base / ours
    print(f"K={k} A=4 nodes={nodes} states={args.states} steps={steps} batch={batch} "
          f"loss={args.loss}, {args.repeats} repeats")
    print("| fit | time | samples/s |")
    print("|---|---|---|")
    print(f"| one batched Forest (K={k}) | {ours * 1e3:.1f} ms | {samples / ours:,.0f} |")
    print(f"| loop over K single Forests | {base * 1e3:.1f} ms | {samples / base:,.0f} |")
    verdict = "PASS" if ratio >= TARGET else "FAIL"
    print(f"ratio: {ratio:.2f}x (target >= {TARGET:.0f}x): {verdict}")
    return 0
