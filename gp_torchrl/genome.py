"""What an algorithm needs from a genome: the :class:`Genome` protocol.

A *genome* is one kind of individual and everything the algorithms do with it that depends on
its representation. :class:`~gp_torchrl.algorithms.algorithm.Algorithm` is written against this
protocol (``self.genome``); each algorithm builds one genome for its run:

* :class:`gp_torchrl.trees.trees.TreeGenome`: DEAP syntax trees (``evolution.Individual``, one tree
  per output), compiled to a :class:`~gp_torchrl.trees.forest.Forest`: GP-DQN, Tree GP and distill;
* :class:`gp_torchrl.linear.genome.ProgramGenome`: register programs
  (:class:`~gp_torchrl.linear.program.Program`), compiled to a
  :class:`~gp_torchrl.linear.batch.ProgramBatch`: Linear GP.

Individuals of every genome carry ``fitness`` (DEAP, two values: mean return and complexity),
``returns`` (the episode returns of their assessment) and ``phenotype`` (None, or the trees that
were assessed when they differ from the genotype). Where they start from is the algorithm's
(initial populations differ by algorithm: ramped trees, sparse linear trees, random programs).
"""

from __future__ import annotations

from collections.abc import Hashable, Sequence
from typing import Any, Protocol, runtime_checkable

import torch
from deap import base
from torch import nn

__all__ = ["Genome"]


@runtime_checkable
class Genome(Protocol):
    """What :class:`~gp_torchrl.algorithms.algorithm.Algorithm` needs from a kind of individual."""

    toolbox: base.Toolbox
    """DEAP's ``clone`` and ``mutate`` (and ``mate`` where crossover exists), under the run's
    limits (height, complexity, length): what :meth:`vary` and :meth:`mutate` use."""
    state_keys: tuple[str, ...]
    """The keys of :meth:`save`'s dict (a checkpoint's individuals have these only)."""
    state_required: tuple[str, ...]
    """The keys every saved individual has."""

    # --- evaluation ---
    def compile(self, individuals: Sequence, device: torch.device | str | None = "cpu"
                ) -> nn.Module:
        """The (assessed) ``individuals`` as one batched torch module: observations
        ``[K, *batch, n_inputs]`` (or ``[B, n_inputs]``, shared) to outputs ``[K, *batch, A]``,
        the argmax of which is the greedy action."""
        ...

    def complexity(self, ind) -> float:
        """The second objective of ``ind`` (minimised)."""
        ...

    def key(self, ind) -> Hashable:
        """Identity: two individuals of one key are the same entry of ``pareto.json`` (dedup)."""
        ...

    # --- variation ---
    def vary(self, population: Sequence, lambda_: int, cxpb: float, mutpb: float) -> list:
        """``lambda_`` offspring of ``population`` (DEAP's ``varOr``: crossover, mutation or
        reproduction), never aliasing it, their fitness invalidated."""
        ...

    def mutate(self, ind):
        """``ind`` mutated in place by the toolbox's mutation; returns it."""
        ...

    def assessed_copy(self, ind):
        """A fresh individual of what was assessed of ``ind`` (for the constant search)."""
        ...

    def perturb_constants(self, ind, *, rate: float, log_sigma: float, sigma: float) -> bool:
        """Each constant of ``ind`` changed with probability ``rate`` (at least one), in place;
        False when it has none."""
        ...

    def insert_term(self, ind) -> bool:
        """A new constant term in ``ind``, in place; False when none fits."""
        ...

    def insert_grid(self, ind, n: int) -> list:
        """``n`` copies of ``ind`` (just changed by :meth:`insert_term`), the new constant at
        ``n`` evenly spaced values (``NotImplementedError`` where the genome has no grid)."""
        ...

    def scale_output(self, ind, factors) -> list:
        """One output of ``ind`` times each of ``factors``: ``ind`` changed in place by the
        first and a copy per factor, or ``[]`` when none can be scaled
        (``NotImplementedError`` where the genome has no such change)."""
        ...

    def shrink(self, ind) -> bool:
        """``ind`` made smaller by one random edit, in place; False when it cannot be."""
        ...

    def smaller_variants(self, ind) -> list:
        """Every individual one edit smaller than ``ind``, each distinct one once (for
        ``final_prune``)."""
        ...

    # --- files (parsed, never evaluated) ---
    def to_entry(self, ind, *, env: str, algo: str, **fields) -> dict[str, Any]:
        """The JSON entry of ``pareto.json`` / ``best.json`` (docs/design.md schema)."""
        ...

    def save(self, ind) -> dict[str, Any]:
        """The checkpoint form of ``ind`` (JSON, exact)."""
        ...

    def load(self, state: dict[str, Any]):
        """The individual :meth:`save` wrote, parsed by the genome's own strict parser."""
        ...

    def check_loaded(self, ind) -> None:
        """``ValueError`` when a loaded individual does not fit this run."""
        ...
