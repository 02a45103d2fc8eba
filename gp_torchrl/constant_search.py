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

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from omegaconf import OmegaConf

__all__ = ["ConstantSearch", "ConstantSearchSettings", "constant_search_settings"]


@dataclass
class ConstantSearchSettings:
    """``algo.constant_search`` in the config (off by default: ``top: 0``)."""

    top: int = 0  # individuals searched per generation: the fittest that have constants
    steps: int = 1  # (1+1) steps per generation for each of them
    episodes: int = 50  # paired episodes per step, for the parent and for its mutant
    rate: float = 0.7  # probability that a constant changes in a step (at least one does)
    log_sigma: float = 0.5  # a change is c * exp(N(0, log_sigma)) or, as often, ...
    sigma: float = 0.1  # ... c + N(0, sigma * (|c| + 0.1))
    mutation_rate: float = 0.0  # share of mutants made by the algorithm's mutation instead
    insert_rate: float = 0.0  # of the others, share made by inserting add(s, c) or mul(s, c)
    ties: str = "accept"  # a mutant as good as its parent: accept, or only if not more complex

    def __post_init__(self):
        if self.top < 0 or self.steps < 1 or self.episodes < 1:
            raise ValueError(f"need top >= 0, steps >= 1 and episodes >= 1, got {self.top}, "
                             f"{self.steps} and {self.episodes}")
        if not 0 <= self.rate <= 1 or self.log_sigma < 0 or self.sigma < 0:
            raise ValueError(f"need 0 <= rate <= 1 and sigmas >= 0, got rate {self.rate}, "
                             f"log_sigma {self.log_sigma}, sigma {self.sigma}")
        if self.ties not in ("accept", "simpler"):
            raise ValueError(f"ties must be 'accept' or 'simpler', got {self.ties!r}")
        if not 0 <= self.mutation_rate <= 1 or not 0 <= self.insert_rate <= 1:
            raise ValueError(f"need 0 <= mutation_rate, insert_rate <= 1, got "
                             f"{self.mutation_rate} and {self.insert_rate}")

    def episodes_at_most(self, pool: int) -> int:
        """Episodes of one generation's search over a pool of ``pool`` individuals, at most
        (fewer when fewer of the fittest have constants)."""
        return 2 * min(self.top, pool) * self.episodes * self.steps


def constant_search_settings(node) -> ConstantSearchSettings:
    """``algo.constant_search`` as :class:`ConstantSearchSettings` (absent: off)."""
    if node is None:
        return ConstantSearchSettings()
    return ConstantSearchSettings(**OmegaConf.to_container(node, resolve=True))


class ConstantSearch:
    """A paired (1+1) search on the constants of the fittest, once per generation (memetic).

    The places searched are those of the ``top`` fittest individuals (ranked once per
    generation) for which ``perturbed(ind)`` gives a mutant: a new individual with its
    constants changed (or, a share ``mutation_rate`` of the time, changed by the algorithm's
    mutation; or, a share ``insert_rate`` of the other times, for trees, with ``add(s, c)`` or
    ``mul(s, c)`` put in place of a random subtree ``s``, c a new constant:
    :func:`~gp_torchrl.evolution.insert_linear`), None when it cannot be changed. Each step,
    parents and mutants run ``episodes`` episodes each on common start states (episode j of
    every one of them from the same seed), all in one batch, and a mutant at least as good as
    its parent on them replaces it, with those returns (ties accepted, so that plateaus are
    crossed; with ``ties="simpler"`` only by a mutant not more complex, so that neutral growth
    is not). A parent that stays keeps its new returns.
    """

    def __init__(self, settings: ConstantSearchSettings, perturbed: Callable,
                 assess_paired: Callable[[Sequence, int], list[list[float]]]):
        self.settings = settings
        self._perturbed = perturbed
        self._assess_paired = assess_paired

    def _mutant(self, ind, tries: int = 100):
        """``perturbed(ind)``, drawn again while it is None (at most ``tries`` times)."""
        for _ in range(tries):
            mutant = self._perturbed(ind)
            if mutant is not None:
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
            mutant = self._perturbed(pool[i])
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
            parents = [pool[i] for i in places]
            results = self._assess_paired(parents + mutants, settings.episodes)
            for j, i in enumerate(places):
                mine, theirs = results[j], results[len(places) + j]
                gain = np.mean(theirs) - np.mean(mine)
                mutants[j].returns = list(theirs)
                if gain == 0 and settings.ties == "simpler":
                    set_fitness(mutants[j])  # its complexity, to compare
                    keep = mutants[j].fitness.values[1] <= pool[i].fitness.values[1]
                else:
                    keep = gain >= 0
                if keep:
                    pool[i] = mutants[j]
                else:
                    pool[i].returns.extend(mine)
                set_fitness(pool[i])
            episodes += 2 * len(places) * settings.episodes
        return episodes
