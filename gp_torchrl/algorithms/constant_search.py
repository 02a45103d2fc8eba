"""A memetic step: a paired (1+1) search on the constants of the fittest individuals.

Selection on a few noisy episodes per individual cannot climb a narrow peak of return in a
constant that lies behind a valley: on MountainCar-v0 the start direction hangs on a threshold of
the position, and a constant 0.03-0.04 off it costs 3-6 of return (README). This search, once per
generation (``algo.constant_search``, off by default: ``top: 0``), compares each of the fittest
individuals with a mutant of its constants on the same start states, where small differences are
measured without the noise of the starts, and keeps the mutant when it is at least as good.
It is an addition to the published algorithms, not part of them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from gp_torchrl.run.config import ConfigError, Schema, from_node, key

__all__ = ["ConstantSearch", "ConstantSearchSettings", "constant_search_settings"]


@dataclass
class ConstantSearchSettings(Schema):
    """``algo.constant_search``: the memetic search on the constants (off at ``top: 0``)."""

    section: ClassVar[str] = "algo.constant_search"
    top: int = key(0, "individuals searched per generation: the fittest with constants", "int",
                   low=0)
    steps: int = key(1, "(1+1) steps per generation for each of them", "int", low=1)
    episodes: int = key(50, "paired episodes per step, for the parent and each mutant", "int",
                        low=1)
    mutants: int = key(1, "mutants per place and step: the best is compared with the parent",
                       "int", low=1)
    rate: float = key(0.7, "probability that a constant changes in a step (one at least does)",
                      "float", low=0, high=1)
    log_sigma: float = key(0.5, "a change is c * exp(N(0, log_sigma)) or, as often, ...",
                           "float", low=0)
    sigma: float = key(0.1, "... c + N(0, sigma * (|c| + 0.1))", "float", low=0)
    mutation_rate: float = key(0.0, "share of mutants made by the algorithm's mutation",
                               "float", low=0, high=1)
    insert_rate: float = key(0.0, "of the others, share made by inserting a constant term",
                             "float", low=0, high=1)
    shrink_rate: float = key(0.0, "of the others, share made by shrinking", "float", low=0,
                             high=1)
    ties: str = key("accept", "a tie: accept, or only from a mutant not more complex (simpler)",
                    "str", choices=("accept", "simpler"))
    max_complexity: int | None = key(None, "no mutant grows past this complexity (or its "
                                     "parent's)", "int", low=1, null=True)
    insert_grid: int = key(0, ">= 2: an inserted constant takes this many grid values at once "
                           "(0: off)", "int", low=0)
    scale_rate: float = key(0.0, "trees: of the others, share made by scaling an output by "
                            "each of scale_grid", "float", low=0, high=1)
    scale_grid: list = key([0.5, 2.0, 4.0, 8.0], "the factors a scaling tries at once",
                           "floats")
    max_episodes: int | None = key(None, "a search stops before a step that would pass this "
                                   "many episodes (null: no limit)", "int", low=1, null=True)

    def check(self) -> None:
        if self.insert_grid == 1:
            raise ConfigError(f"{self.section}.insert_grid must be 0 (off) or an integer >= 2, "
                              "got 1")
        if not self.scale_grid or not all(math.isfinite(g) and g > 0 for g in self.scale_grid):
            raise ConfigError(f"{self.section}.scale_grid must be a non-empty list of positive "
                              f"factors, got {list(self.scale_grid)}")

    def episodes_at_most(self, pool: int) -> int:
        """Episodes of one generation's search over a pool of ``pool`` individuals, at most
        (fewer when fewer of the fittest have constants)."""
        per_mutant = max(1, self.insert_grid,  # an insertion or a scaling: its whole grid
                         len(self.scale_grid) if self.scale_rate > 0 else 1)
        most = (1 + self.mutants * per_mutant) * min(self.top, pool) * self.episodes * self.steps
        return most if self.max_episodes is None else min(most, self.max_episodes)


def constant_search_settings(node) -> ConstantSearchSettings:
    """``algo.constant_search`` as :class:`ConstantSearchSettings` (absent: off)."""
    if node is None:
        return ConstantSearchSettings()
    return from_node(ConstantSearchSettings, node)


class ConstantSearch:
    """A paired (1+1) search on the constants of the fittest, once per generation (memetic).

    The places searched are those of the ``top`` fittest individuals (ranked once per
    generation) for which ``perturbed(ind)`` gives a mutant, None when it cannot be changed. A
    mutant is a new individual with its constants changed; or, a share ``mutation_rate`` of the
    time, changed by the algorithm's mutation; or, a share ``insert_rate`` of the other times,
    with a new constant term: for trees ``add(s, c)`` or ``mul(s, c)`` put in place of a random
    subtree ``s`` (:func:`~gp_torchrl.trees.evolution.insert_linear`), for Linear GP an instruction
    ``r = x + c`` or ``r = x * c`` (:func:`~gp_torchrl.linear.mutation.insert_input_term`), c a new
    constant; or (trees), a share ``scale_rate`` of the remaining times, one output tree
    scaled: the same tree times each factor of ``scale_grid`` at once, a family of mutants of
    which the best stands for it (:meth:`~gp_torchrl.trees.trees.TreeGenome.scale_output`;
    with clipped Box actions, how hard the policy pushes); or, a share ``shrink_rate`` of the
    remaining times, made smaller: for trees by
    DEAP's ``gp.mutShrink``, for Linear GP by deleting an effective instruction, so that ties
    also let complexity fall.

    Each step, parents and ``mutants`` mutants per parent (a (1+lambda) step; 1 by default) run
    ``episodes`` episodes each on common start states (episode j of every one of them from the
    same seed), all in one batch. The best mutant of a parent on them (the first of the best)
    replaces the parent when at least as good, with those returns (ties accepted, so that
    plateaus are crossed; with ``ties="simpler"`` only by a mutant not more complex, so that
    neutral growth is not). A parent that stays keeps its new returns.

    With ``max_episodes``, the search stops before a step whose episodes (every parent's and
    mutant's, families whole) would take its total past that many: a budget known before the
    step runs (its frames at most ``max_episodes`` times the episode limit).

    With ``max_complexity``, a mutant more complex than both that limit and its parent is drawn
    again, as one that cannot be made: the search then never grows an individual past the limit
    (one already above it, from evolution, may still have its constants tuned or be shrunk).
    Individuals give their complexity as ``ind.complexity``.

    With ``insert_grid: G``, an inserted constant is not one random value: the insertion comes
    as G mutants, its constant at G evenly spaced values over the insertion's range (Linear
    GP: ``algo.constants``; trees: ``algo.constant_range``; ``perturbed`` gives them as the
    mutant's ``grid``), all in the step's batch, and the best of them stands for it, so that
    a narrow window of the new constant is found in one step. A scaling (``scale_rate``) is
    such a family too, one member per factor of ``scale_grid``.
    """

    def __init__(self, settings: ConstantSearchSettings, perturbed: Callable,
                 assess_paired: Callable[[Sequence, int], list[list[float]]]):
        self.settings = settings
        self._perturbed = perturbed
        self._assess_paired = assess_paired

    def _too_complex(self, mutant, ind) -> bool:
        limit = self.settings.max_complexity
        return limit is not None and mutant.complexity > max(limit, ind.complexity)

    @staticmethod
    def _family(mutant) -> list:
        """The mutants one draw stands for: an insertion's grid, else the mutant itself."""
        return getattr(mutant, "grid", None) or [mutant]

    def _mutant(self, ind, tries: int = 100):
        """``perturbed(ind)``, drawn again while it is None or too complex (at most ``tries``
        times)."""
        for _ in range(tries):
            mutant = self._perturbed(ind)
            if mutant is not None and not self._too_complex(mutant, ind):
                return mutant
        return None

    def run(self, pool: list, set_fitness: Callable) -> int:
        """Search in place over ``pool`` (its entries may be replaced); ``set_fitness(ind)``
        recomputes a fitness from ``ind.returns``. Returns the number of episodes run."""
        settings = self.settings
        if settings.top == 0:
            return 0
        ranked = sorted(range(len(pool)), key=lambda i: -pool[i].fitness.values[0])  # stable
        places, mutants = [], []
        for i in ranked:
            if len(places) == settings.top:
                break
            mutant = self._perturbed(pool[i])  # None: ind cannot be changed
            if mutant is not None and self._too_complex(mutant, pool[i]):
                mutant = self._mutant(pool[i])
            if mutant is not None:
                places.append(i)
                mutants.append(mutant)
        episodes = 0
        for step in range(settings.steps):
            if step:  # a kept mutant of the mutation may have no constants: then draw again
                drawn = [(i, self._mutant(pool[i])) for i in places]
                places = [i for i, mutant in drawn if mutant is not None]
                mutants = [mutant for _, mutant in drawn if mutant is not None]
            if not places:
                break
            groups = [[member for m in [mutant, *(self._mutant(pool[i])
                                                  for _ in range(settings.mutants - 1))]
                       if m is not None for member in self._family(m)]
                      for i, mutant in zip(places, mutants, strict=True)]
            flat = [mutant for group in groups for mutant in group]
            parents = [pool[i] for i in places]
            cost = (len(places) + len(flat)) * settings.episodes
            if settings.max_episodes is not None and episodes + cost > settings.max_episodes:
                break  # (a budget: the step would pass it)
            results = self._assess_paired(parents + flat, settings.episodes)
            offset = len(places)
            for j, i in enumerate(places):
                mine, scores = results[j], results[offset:offset + len(groups[j])]
                offset += len(groups[j])
                best = max(range(len(scores)), key=lambda b: np.mean(scores[b]))  # the first
                mutant, theirs = groups[j][best], scores[best]
                gain = np.mean(theirs) - np.mean(mine)
                mutant.returns = list(theirs)
                if gain == 0 and settings.ties == "simpler":
                    set_fitness(mutant)  # its complexity, to compare
                    keep = mutant.fitness.values[1] <= pool[i].fitness.values[1]
                else:
                    keep = gain >= 0
                if keep:
                    pool[i] = mutant
                else:
                    pool[i].returns.extend(mine)
                set_fitness(pool[i])
            episodes += cost
        return episodes
