#!/usr/bin/env python
"""Benchmarks for gp_torchrl (CPU, one torch thread): a dispatcher to ``scripts/benchmarks/``.

    python scripts/bench.py forest              # the Forest against its baselines
    python scripts/bench.py forest --quick      # tiny sizes: a smoke test that runs in seconds
    python scripts/bench.py forest --repeats 9
    python scripts/bench.py gpdqn               # GP-DQN training frames/s vs raw env stepping
    python scripts/bench.py gpdqn --quick       # a smoke run of a few seconds
    python scripts/bench.py gpdqn --episodes 5 --envs lunar --profile 30
    python scripts/bench.py gpdqn --train-freq 8  # 8 env steps per collector batch (algo.dqn)
    python scripts/bench.py baselines           # Tree GP assessment frames/s vs raw env stepping
    python scripts/bench.py baselines --algo lineargp --quick
    python scripts/bench.py workers             # env.workers: W=1 vs W=2
    python scripts/bench.py distill             # distill's batched constant fit
    python scripts/bench.py teacher             # a teacher's training frames/s: W=1 vs W=2
    python scripts/bench.py teacher --kind dqn --env CartPole-v1 --envs 16 --quick

Every subcommand is a module of ``scripts/benchmarks/`` (``forest``, ``gpdqn``, ``baselines``,
``distill``, ``workers``, ``teacher``) with ``main(args) -> int`` (prints its own table, returns
an exit status) and, for its own options, ``add_arguments(parser)``; each module's docstring
says what it measures. The shared timing and printing helpers are ``benchmarks/timing.py``,
the naive evaluators ``benchmarks/naive.py``, the pyoperon adapter ``benchmarks/operon.py``. To
add one, write ``benchmarks/<name>.py`` and register it in ``COMMANDS``; ``--repeats``,
``--quick``, ``--seed`` and ``--min-time`` are shared by all.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import torch

try:  # run from a checkout without installing the package
    import gp_torchrl.trees.primitives  # noqa: F401
except ImportError:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import baselines, distill, forest, gpdqn, teacher, workers  # noqa: E402

# --- CLI -----------------------------------------------------------------------------------------
COMMANDS = {
    "forest": forest,
    "gpdqn": gpdqn,
    "baselines": baselines,
    "distill": distill,
    "workers": workers,
    "teacher": teacher,
}
"""Subcommand name -> its module (``main(args)``, optionally ``add_arguments(parser)``)."""


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--repeats", type=int, default=None,
                        help="timed repeats per measurement (median reported; default 7, quick 3)")
    common.add_argument("--quick", action="store_true",
                        help="tiny sizes: a smoke test that runs in a few seconds")
    common.add_argument("--seed", type=int, default=0, help="seed of trees and observations")
    common.add_argument("--min-time", type=float, default=None,
                        help="seconds per timed repeat (calls are looped to reach it; "
                             "default 0.05, quick 0.005)")
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name, module in COMMANDS.items():
        doc = (module.main.__doc__ or module.__doc__ or name).strip().splitlines()[0]
        command = sub.add_parser(name, parents=[common], help=doc, description=doc)
        if hasattr(module, "add_arguments"):
            module.add_arguments(command)
    args = parser.parse_args(argv)
    if args.repeats is None:
        args.repeats = 3 if args.quick else 7
    if args.min_time is None:
        args.min_time = 0.005 if args.quick else 0.05
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")
    if args.min_time < 0:
        parser.error("--min-time must be >= 0")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(1)
    return COMMANDS[args.command].main(args)


if __name__ == "__main__":
    sys.exit(main())
