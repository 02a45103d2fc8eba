"""Benchmarks run by ``scripts/bench.py <name>``: one module per benchmark, each with
``add_arguments(parser)`` and ``main(args) -> int``."""
