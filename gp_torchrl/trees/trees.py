"""The tree genome (:class:`TreeGenome`): DEAP syntax trees behind the
:class:`~gp_torchrl.genome.Genome` protocol, for GP-DQN, Tree GP and distill.

An individual is an ``evolution.Individual`` (A trees, one per output, or one bool tree); what
was assessed is its ``assessed_trees`` (the phenotype where training left the genotype alone).
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence

import numpy as np
from deap import base, gp

from gp_torchrl.trees.evolution import (
    Individual,
    insert_linear,
    perturb_constants,
    scale_output,
    set_constant,
    vary,
)
from gp_torchrl.trees.export import individual_to_dict, parse_tree, to_string
from gp_torchrl.trees.forest import Forest

__all__ = ["TreeGenome"]


class TreeGenome:
    """Trees over ``pset``, varied by ``toolbox`` (``evolution.make_toolbox``).

    Args:
        pset: the primitive set (its inputs, primitives and constant range).
        toolbox: DEAP's ``clone``, ``mate`` and ``mutate`` under the run's limits.
        primitives: the primitive names written in each JSON entry.
        n_trees: trees per individual (one per action, or one bool tree).
        height_limit: the height :meth:`insert_term` keeps within (``evolution.height_limit``).
        constant_range: the initial constants' range (``algo.constant_range``), over which
            :meth:`insert_grid` lays an inserted constant.
    """

    state_keys: tuple[str, ...] = ("trees", "fitness", "returns", "phenotype")
    state_required: tuple[str, ...] = ("trees", "fitness", "returns")

    def __init__(self, pset: gp.PrimitiveSetTyped, toolbox: base.Toolbox, *,
                 primitives: Sequence[str], n_trees: int, height_limit: int,
                 constant_range: Sequence[float] = (-1.0, 1.0)):
        self.pset, self.toolbox = pset, toolbox
        self.constant_range = (float(constant_range[0]), float(constant_range[1]))
        self.primitives = list(primitives)
        self.n_trees, self.height_limit = n_trees, height_limit

    # --- evaluation ---
    def compile(self, individuals: Sequence, device="cpu") -> Forest:
        return Forest([ind.assessed_trees for ind in individuals], self.pset, device=device)

    def complexity(self, ind) -> int:
        return ind.complexity

    def key(self, ind) -> tuple:
        return tuple(to_string(ind.assessed_trees))

    # --- variation ---
    def vary(self, population: Sequence, lambda_: int, cxpb: float, mutpb: float) -> list:
        return vary(population, self.toolbox, lambda_, cxpb, mutpb)

    def mutate(self, ind):
        (ind,) = self.toolbox.mutate(ind)
        return ind

    def assessed_copy(self, ind) -> Individual:
        return Individual(gp.PrimitiveTree(list(tree)) for tree in ind.assessed_trees)

    def perturb_constants(self, ind, *, rate: float, log_sigma: float, sigma: float) -> bool:
        """:func:`~gp_torchrl.trees.evolution.perturb_constants`."""
        return perturb_constants(ind, rate=rate, log_sigma=log_sigma, sigma=sigma)

    def insert_term(self, ind) -> bool:
        """:func:`~gp_torchrl.trees.evolution.insert_linear` (``add(s, c)`` or ``mul(s, c)`` in
        place of a random subtree ``s``), within the height limit."""
        return insert_linear(ind, self.pset, height_limit=self.height_limit)

    def insert_grid(self, ind, n: int) -> list:
        """``n`` copies of ``ind`` (just changed by :meth:`insert_term`), its new constant at
        ``n`` evenly spaced values over ``constant_range`` (the initial constants')."""
        a, i = ind.inserted_constant
        copies = []
        for value in np.linspace(*self.constant_range, n).tolist():
            copy = Individual(gp.PrimitiveTree(list(tree)) for tree in ind)
            set_constant(copy[a], i, value)
            copies.append(copy)
        return copies

    def scale_output(self, ind, factors) -> list:
        """:func:`~gp_torchrl.trees.evolution.scale_output`, within the height limit."""
        return scale_output(ind, self.pset, factors, height_limit=self.height_limit)

    def shrink(self, ind) -> bool:
        """DEAP's ``gp.mutShrink`` (a branch replaced by one of its arguments, never the root)
        on a random tree of ``ind`` that it can shrink, in place; False when none can be."""
        for a in random.sample(range(len(ind)), len(ind)):
            before = list(ind[a])
            gp.mutShrink(ind[a])
            if list(ind[a]) != before:
                return True
        return False

    def smaller_variants(self, ind) -> list:
        """Every individual one edit smaller than ``ind``: in one of its (assessed) trees one
        node replaced by one of its arguments of the node's type (the root too), each distinct
        variant once."""
        variants, seen = [], {self.key(ind)}
        trees = [gp.PrimitiveTree(list(tree)) for tree in ind.assessed_trees]
        for a, tree in enumerate(trees):
            for i, node in enumerate(tree):
                end = tree.searchSubtree(i).stop
                child = i + 1
                for arg_type in getattr(node, "args", ()):
                    child_end = tree.searchSubtree(child).stop
                    if arg_type == node.ret:
                        new = tree[:i] + tree[child:child_end] + tree[end:]
                        variant = Individual(
                            gp.PrimitiveTree(new) if b == a else gp.PrimitiveTree(list(other))
                            for b, other in enumerate(trees))
                        if self.key(variant) not in seen:
                            seen.add(self.key(variant))
                            variants.append(variant)
                    child = child_end
        return variants

    # --- files ---
    def to_entry(self, ind, *, env: str, algo: str, **fields) -> dict:
        return individual_to_dict(ind.assessed_trees, env=env, algo=algo,
                                  primitives=list(self.primitives), **fields)

    def save(self, ind) -> dict:
        """The checkpoint form (exact: constants as ``repr`` floats)."""
        return {
            "trees": to_string(ind),
            "fitness": list(ind.fitness.values),
            "returns": list(ind.returns),
            "phenotype": None if ind.phenotype is None else to_string(ind.phenotype),
        }

    def load(self, state: dict):
        """The individual :meth:`save` wrote (a null return: NaN)."""
        ind = Individual(parse_tree(text, self.pset) for text in state["trees"])
        ind.fitness.values = tuple(state["fitness"])
        ind.returns = [math.nan if r is None else float(r) for r in state["returns"]]
        if state.get("phenotype") is not None:
            ind.phenotype = [parse_tree(text, self.pset) for text in state["phenotype"]]
        return ind

    def check_loaded(self, ind) -> None:
        """ValueError when a loaded individual's number of trees is not ``n_trees``."""
        expected = self.n_trees
        for name, trees in (("trees", ind), ("phenotype", ind.phenotype)):
            if trees is not None and len(trees) != expected:
                raise ValueError(f"{name}: {len(trees)} trees, this run's individuals have "
                                 f"{expected}")
