"""Videau et al.'s re-evaluation loop (EuroGP 2022), shared by Tree GP and Linear GP.

Their ``eaMuPlusLambdaUCB`` (GPRL ``algorithms.py`` / ``UCB.py``), one generation at a time:

1. ``lambda_`` offspring by DEAP's ``varOr``; every new individual gets 1 episode.
2. ``simulation_budget`` rounds: in each round the ``parallel_update`` individuals with the highest
   current fitness over population + offspring (distinct within a round) get one more episode
   each, and their fitness is recomputed. Fitness (:func:`ucb_fitness`):
   ``mean(returns) + c * sqrt(log(budget + offset + 1) / n)``, ``offset`` = episodes the
   individual had before this generation; every shipped config of theirs sets ``c = 0``, so it is
   the running mean.
3. ``mu`` survivors of population + offspring by the algorithm's selection.

The budget grows on a schedule (:func:`simulation_budget`): for ``generation > g`` it is ``v``.
Batched: the episodes of one step (all offspring, or one round) run at once on parallel env lanes,
through ``assess(individuals, quota)``, which returns one list of new returns per individual and
is the only place that touches an environment.

Ties: Videau's heap pops equal fitness in insertion order, and an individual pushed back after
its episode goes behind the others; :class:`Reevaluation` keeps the same order with a counter.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from gp_torchrl.algorithms.algorithm import Algorithm
from gp_torchrl.algorithms.constant_search import constant_search_settings
from gp_torchrl.run.config import Schema, from_node, group, key

__all__ = [
    "BaselineSettings",
    "ReevaluatedAlgorithm",
    "Reevaluation",
    "ReevaluationSettings",
    "episodes_per_generation",
    "pick_best_assessed",
    "pick_most_assessed",
    "recommend",
    "reevaluation_settings",
    "simulation_budget",
    "ucb_fitness",
]


def ucb_fitness(returns: Sequence[float], budget: int, offset: int, c: float) -> float:
    """``mean(returns) + c * sqrt(log(budget + offset + 1) / n)`` (Videau's ``UCBFitness``)."""
    n = len(returns)
    if n == 0:
        raise ValueError("an individual needs at least one return to have a fitness")
    mean = float(np.mean(returns))
    if c == 0:
        return mean
    return mean + c * math.sqrt(math.log(budget + offset + 1) / n)


def simulation_budget(generation: int, initial: int, schedule: Sequence[Sequence[int]]) -> int:
    """The budget of ``generation``: ``initial``, or ``v`` of the last ``[g, v]`` of ``schedule``
    (sorted by ``g``) with ``generation > g``."""
    budget = initial
    for threshold, value in sorted((int(g), int(v)) for g, v in schedule):
        if generation > threshold:
            budget = value
    return budget


@dataclass
class ReevaluationSettings(Schema):
    """``algo.reevaluation`` (Tree GP, Linear GP): the re-assessment rounds of the fittest."""

    section: ClassVar[str] = "algo.reevaluation"
    simulation_budget: int = key(5, "rounds per generation at the start", "int", low=0)
    parallel_update: int = key(16, "individuals re-assessed per round", "int", low=1)
    exploration_c: float = key(0.0, "c of the UCB bonus (0 in all of Videau's configs)",
                               "float", low=0)
    budget_schedule: list = key([], "[[g, v], ...]: generation > g -> budget v", "pairs")

    def budget(self, generation: int) -> int:
        return simulation_budget(generation, self.simulation_budget, self.budget_schedule)


@dataclass
class BaselineSettings(Schema):
    """The keys of the two baselines (Videau et al. 2022)."""

    final_pick: str = key("videau", "best.json: videau (least complex among the most "
                          "re-assessed) or best", "str", choices=("videau", "best"))
    final_pick_share: float = key(0.8, "videau: this share of the most episodes at least",
                                  "float", low=0, low_open=True, high=1)
    final_pick_min_episodes: int = key(10, "best: among those with this many episodes",
                                       "int", low=1)
    reevaluation: ReevaluationSettings = group(ReevaluationSettings, "re-assessment rounds")


def reevaluation_settings(node) -> ReevaluationSettings:
    """``algo.reevaluation`` as :class:`ReevaluationSettings` (checked: ``config.ConfigError``)."""
    return from_node(ReevaluationSettings, node)


def episodes_per_generation(cfg, generation: int) -> int:
    """Episodes of one generation of a config (``evolution`` and ``algo.reevaluation``): one per
    new individual, plus ``budget * parallel_update`` (capped by the pool size), plus at most
    those of the constant search (``algo.constant_search``, off by default)."""
    evo = cfg.evolution
    settings = reevaluation_settings(cfg.algo.reevaluation)
    new, pool = (evo.mu, evo.mu) if generation == 0 else (evo.lambda_, evo.mu + evo.lambda_)
    search = constant_search_settings(cfg.algo.get("constant_search"))
    return (new + settings.budget(generation) * min(settings.parallel_update, pool)
            + search.episodes_at_most(pool))


AssessFn = Callable[[Sequence, int], list[list[float]]]


class Reevaluation:
    """One generation's assessments: :meth:`assess_new` then :meth:`rounds`.

    Individuals need ``returns`` (a list, extended in place) and ``fitness`` (DEAP, two values:
    return and complexity); ``complexity_of(ind)`` gives the second value.
    """

    def __init__(
        self, settings: ReevaluationSettings, assess: AssessFn, complexity_of: Callable
    ):
        self.settings = settings
        self._assess = assess
        self._complexity_of = complexity_of

    def set_fitness(self, ind, budget: int, offset: int) -> None:
        value = ucb_fitness(ind.returns, budget, offset, self.settings.exploration_c)
        if not math.isfinite(value):
            value = -1e9  # NaN/inf returns: worst (finite, so NSGA-II can sort it)
        ind.fitness.values = (value, float(self._complexity_of(ind)))

    def assess_new(self, individuals: Sequence, budget: int) -> None:
        """One episode for each new individual (all at once); their returns start afresh."""
        if not individuals:
            return
        for ind in individuals:
            ind.returns = []
        for ind, new in zip(individuals, self._assess(individuals, 1), strict=True):
            ind.returns.extend(new)
            self.set_fitness(ind, budget, offset=0)

    def rounds(self, pool: Sequence, offsets: Sequence[int], budget: int) -> int:
        """``budget`` rounds over ``pool``; ``offsets[i]``: episodes ``pool[i]`` had before this
        generation. Returns the number of episodes run."""
        if budget == 0 or not pool:
            return 0
        for ind, offset in zip(pool, offsets, strict=True):
            self.set_fitness(ind, budget, offset)  # the budget enters the UCB bonus
        take = min(self.settings.parallel_update, len(pool))
        order = list(range(len(pool)))  # heap insertion order, for ties
        counter = len(pool)
        episodes = 0
        for _ in range(budget):
            ranked = sorted(range(len(pool)), key=lambda i: (-pool[i].fitness.values[0], order[i]))
            chosen = ranked[:take]
            results = self._assess([pool[i] for i in chosen], 1)
            for i, new in zip(chosen, results, strict=True):
                pool[i].returns.extend(new)
                self.set_fitness(pool[i], budget, offsets[i])
                order[i] = counter  # pushed back behind the others
                counter += 1
            episodes += take
        return episodes


def pick_best_assessed(individuals: Sequence, min_episodes: int = 10):
    """The highest mean return among the individuals with at least ``min_episodes`` episodes
    (all of them if none has that many); ties: the least complex, then the most episodes."""
    if not individuals:
        raise ValueError("no individuals to pick from")
    candidates = [ind for ind in individuals if len(ind.returns) >= min_episodes]
    return max(candidates or individuals, key=lambda ind: (
        ind.fitness.values[0], -ind.fitness.values[1], len(ind.returns)))


def recommend(individuals: Sequence, rule: str, share: float, min_episodes: int):
    """``best.json``'s individual by ``rule``: ``"videau"`` (:func:`pick_most_assessed`) or
    ``"best"`` (:func:`pick_best_assessed`)."""
    if rule == "videau":
        return pick_most_assessed(individuals, share)
    if rule == "best":
        return pick_best_assessed(individuals, min_episodes)
    raise ValueError(f"unknown final_pick {rule!r}: videau or best")


def pick_most_assessed(individuals: Sequence, share: float = 0.8):
    """Videau's final pick: the least complex individual among those with at least ``share``
    of the largest number of episodes (ties: higher fitness, then first)."""
    if not individuals:
        raise ValueError("no individuals to pick from")
    most = max(len(ind.returns) for ind in individuals)
    candidates = [ind for ind in individuals if len(ind.returns) >= share * most]
    return min(candidates, key=lambda ind: (ind.fitness.values[1], -ind.fitness.values[0]))


class ReevaluatedAlgorithm(Algorithm):
    """An algorithm on Videau's generation (Tree GP, Linear GP): subclasses set ``genome``
    (whose ``vary`` draws the offspring) and implement :meth:`new_individuals` and :meth:`select`;
    ``self.reevaluation`` is built from ``algo.reevaluation`` by :meth:`setup_reevaluation`."""

    def setup_reevaluation(self, complexity_of: Callable) -> None:
        self.settings = reevaluation_settings(self.cfg.algo.reevaluation)
        self.reevaluation = Reevaluation(self.settings, self._assess, complexity_of)

    def new_individuals(self, n: int) -> list:
        """``n`` random individuals (the initial population)."""
        raise NotImplementedError

    def select(self, pool: list, k: int) -> list:
        """``k`` survivors of ``pool`` (population + offspring)."""
        raise NotImplementedError

    @classmethod
    def episodes_needed(cls, cfg, generation: int) -> int:
        return episodes_per_generation(cfg, generation)

    def _assess(self, individuals: Sequence, episodes: int) -> list[list[float]]:
        """``episodes`` greedy episodes for each of ``individuals``, all at once on ``[K, 1]``
        lanes."""
        result = self.ctx.assess(self.policy(individuals), len(individuals), 1, episodes)
        return [[float(r) for r in row] for row in result.returns.tolist()]

    def _search_constants(self, pool: list, offsets: Sequence[int], budget: int) -> None:
        """The constant search over ``pool`` (``offsets``: as for the rounds; mutants: 0)."""
        offset_of = {id(ind): offset for ind, offset in zip(pool, offsets, strict=True)}
        self.constant_search.run(pool, lambda ind: self.reevaluation.set_fitness(
            ind, budget, offset_of.get(id(ind), 0)))

    def initial_population(self) -> list:
        population = self.new_individuals(self.cfg.evolution.mu)
        budget = self.settings.budget(0)
        self.reevaluation.assess_new(population, budget)
        self.reevaluation.rounds(population, [0] * len(population), budget)
        self._search_constants(population, [0] * len(population), budget)
        return population

    def next_generation(self, population: list, generation: int) -> list:
        evo = self.cfg.evolution
        budget = self.settings.budget(generation)
        offsets = [len(ind.returns) for ind in population]  # episodes before this generation
        offspring = self.genome.vary(population, evo.lambda_, evo.cxpb, evo.mutpb)
        self.reevaluation.assess_new(offspring, budget)
        pool = population + offspring
        offsets += [0] * len(offspring)
        self.reevaluation.rounds(pool, offsets, budget)
        self._search_constants(pool, offsets, budget)
        return self.select(pool, evo.mu)

    def final_candidate(self, ind) -> bool:
        """At least ``algo.final_pick_min_episodes`` episodes (as the ``best`` pick asks)."""
        return len(ind.returns) >= self.cfg.algo.final_pick_min_episodes

    def recommend(self, population: list):
        algo = self.cfg.algo
        return recommend(population, algo.final_pick, algo.final_pick_share,
                         algo.final_pick_min_episodes)
