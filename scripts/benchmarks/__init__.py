"""Benchmarks run by ``scripts/bench.py <name>``: one module per benchmark (forest, gpdqn,
baselines, distill, workers), each with ``main(args) -> int`` and ``add_arguments(parser)`` for
its own options; shared helpers in ``timing`` (timing, printing), ``naive`` (the naive
evaluators), ``operon`` (the pyoperon adapter) and ``profiling`` (time split from cProfile)."""
