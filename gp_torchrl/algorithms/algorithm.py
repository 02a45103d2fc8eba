"""What every algorithm (gpdqn, treegp, lineargp) shares: the run context and the base class.

:class:`RunContext` owns the env lanes and the episode/frame counters of one run. Every call that
touches an environment goes through it and reseeds the lanes from the run seed and a call
counter (:meth:`RunContext.next_seed`), so a run resumed from a checkpoint replays exactly what
an uninterrupted one would (the counter is part of the checkpoint).

:class:`Algorithm` is the interface ``experiment.run`` drives, one generation at a time. What
depends on the representation of an individual (the batched module, variation, smaller variants,
identity, complexity, JSON entries and the checkpoint form) is its genome's, ``self.genome``
(:class:`~gp_torchrl.genome.Genome`: trees or register programs); the rest is written once here.
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
from deap import tools
from omegaconf import DictConfig
from torchrl.envs import EnvBase

from gp_torchrl.algorithms.constant_search import (
    ConstantSearch,
    ConstantSearchSettings,
    constant_search_settings,
)
from gp_torchrl.genome import Genome
from gp_torchrl.rl.actors import make_policy_actor
from gp_torchrl.rl.assessment import Assessment, assess
from gp_torchrl.rl.env_config import SEED_CALLS
from gp_torchrl.rl.envs import make_lanes, reseed
from gp_torchrl.rl.spaces import EnvSpaces
from gp_torchrl.run.config import ConfigError, Schema, group, key
from gp_torchrl.trees.evolution import (
    init_population,
    make_toolbox,
    select_nsga2,
    within_complexity,
)
from gp_torchrl.trees.forest import Forest
from gp_torchrl.trees.primitives import make_pset, resolve_names
from gp_torchrl.trees.trees import TreeGenome

__all__ = ["DIVERGED_RETURN", "Algorithm", "EvolutionConfig", "RunContext", "TreeAlgoSettings",
           "TreeLoop", "TreeLoopSettings", "set_fitness"]

DIVERGED_RETURN = -1e9  # fitness of a diverged / non-finite individual (finite, for NSGA-II)


# --- settings ---------------------------------------------------------------------------------
@dataclass
class EvolutionConfig(Schema):
    """``evolution``: the population loop shared by every algorithm."""

    section: ClassVar[str] = "evolution"
    mu: int = key(20, "population size", "int", low=1)
    lambda_: int = key(20, "offspring per generation", "int", low=1)
    generations: int = key(10, "generations after the initial population", "int", low=0)
    max_episodes: int | None = key(None, "episode budget: stop before a generation would exceed "
                                   "it", "int", low=1, null=True)
    max_frames: int | None = key(None, "frame budget: no generation starts once frames reach "
                                 "it", "int", low=1, null=True)
    cxpb: float = key(0.3, "varOr crossover probability", "float", low=0, high=1)
    mutpb: float = key(0.6, "varOr mutation probability", "float", low=0, high=1)
    height_limit: int = key(8, "staticLimit on every tree's height (trees)", "int", low=1)
    complexity_limit: int | None = key(None, "staticLimit on an individual's complexity (trees; "
                                       "null: none)", "int", low=1, null=True)
    distinct_objectives: bool = key(False, "NSGA-II takes copies of one (return, complexity) "
                                    "only after every distinct one", "bool")
    init_min_depth: int = key(1, "genHalfAndHalf least depth of the initial trees", "int",
                              low=0)
    init_max_depth: int = key(3, "genHalfAndHalf greatest depth of the initial trees", "int",
                              low=0)

    def check(self) -> None:
        if self.cxpb + self.mutpb > 1:
            raise ConfigError(f"evolution.cxpb + mutpb must be at most 1, got {self.cxpb} + "
                              f"{self.mutpb}")
        if self.cxpb > 0 and self.mu < 2:
            raise ConfigError("crossover needs at least 2 parents: set evolution.mu >= 2 or "
                              "cxpb=0")
        if self.init_max_depth < self.init_min_depth:
            raise ConfigError("evolution.init_max_depth must be >= init_min_depth")


@dataclass
class TreeAlgoSettings(Schema):
    """The ``algo`` keys of every tree algorithm (gpdqn, treegp, distill)."""

    section: ClassVar[str] = "algo"
    top_groups: ClassVar[dict] = {}
    name: str = key("treegp", "the algorithm (conf/algo/<name>.yaml)", "str")
    primitives: Any = key("small", "a primitive set's name or a list of primitives", "names")
    constant_range: list = key([-1.0, 1.0], "initial constants ~ U(low, high)", "floats",
                               length=2)
    constant_mutation_rate: float = key(0.2, "share of mutations that perturb constants",
                                        "float", low=0, high=1)
    constant_sigma: float = key(0.1, "Gaussian constant mutation's sigma", "float", low=0)
    constant_search: ConstantSearchSettings = group(ConstantSearchSettings, "the memetic "
                                                    "search on the constants")

    def check(self) -> None:
        low, high = self.constant_range
        if not low < high:
            raise ConfigError(f"algo.constant_range must be [low, high] with low < high, got "
                              f"{list(self.constant_range)}")
        try:
            resolve_names(self.primitives if isinstance(self.primitives, str)
                          else list(self.primitives))
        except ValueError as error:
            raise ConfigError(f"algo.primitives: {error}") from None


@dataclass
class TreeLoopSettings(TreeAlgoSettings):
    """The ``algo`` keys of :class:`TreeLoop` algorithms whose individuals are trained on env
    episodes before they are assessed (gpdqn, pg)."""

    train_episodes: int = key(10, "M: training episodes per new individual", "int", low=1)
    eval_episodes: int = key(5, "E: greedy episodes that measure fitness", "int", low=1)
    lanes_per_individual: int = key(4, "N: env lanes each individual runs in parallel", "int",
                                    low=1)
    lane_pool: int | None = key(None, "L: lanes shared by all individuals in training (CPU); "
                                "null: N bound to each", "int", low=1, null=True)
    train_survivors: bool = key(False, "also keep training the survivors each generation",
                                "bool")
    reassess_episodes: int | None = key(None, "more greedy episodes per survivor each "
                                        "generation", "int", low=0, null=True)
    lamarckian: bool = key(True, "write trained constants back into the trees", "bool")
    constant_relative: bool = key(True, "constant mutation c + N(0, sigma |c|), else "
                                  "c + N(0, sigma)", "bool")

    def check(self) -> None:
        super().check()
        if self.reassess_episodes and self.train_survivors:
            raise ConfigError("algo.reassess_episodes needs train_survivors=false (trained "
                              "survivors are assessed afresh every generation)")


class RunContext:
    """Env lanes, seeds and counters of one run (``cfg``: the run's config)."""

    def __init__(self, cfg: DictConfig, n_inputs: int, n_actions: int, out_dir=None,
                 spaces: EnvSpaces | None = None):
        self.cfg = cfg
        # the env's action space (None: discrete, n_actions of them); Box: n_actions dimensions
        # in [spaces.low, spaces.high], every policy's outputs clipped to them
        self.spaces = spaces if spaces is not None and spaces.continuous else None
        self.out_dir = out_dir  # the run folder (None: no files, e.g. in tests)
        self.env_id = cfg.env.id
        self.max_episode_steps = cfg.env.max_episode_steps
        self.device = cfg.device
        self.seed = int(cfg.seed)
        self.workers = int(cfg.env.get("workers") or 1)  # env worker processes per env
        self.n_inputs, self.n_actions = n_inputs, n_actions
        self.totals = {"episodes": 0, "frames": 0, "diverged": 0, "env_calls": 0}
        self._lanes: dict[tuple[int, int], EnvBase] = {}

    def next_seed(self) -> int:
        """The base seed of the next training/assessment call (disjoint from the final
        re-measurement's :meth:`final_seed`: even vs odd multiples of ``SEED_CALLS``)."""
        calls = self.totals["env_calls"]
        if calls >= SEED_CALLS:
            raise RuntimeError(f"more than {SEED_CALLS} env calls in one run")
        self.totals["env_calls"] = calls + 1
        return 2 * self.seed * SEED_CALLS + calls

    def final_seed(self) -> int:
        return (2 * self.seed + 1) * SEED_CALLS

    def lanes(self, k: int, n: int, *, common: bool = False) -> EnvBase:
        """A ``[k, n]`` env (built once per shape), reseeded for the next call (``common``: every
        individual's lanes get the same seeds, :func:`~gp_torchrl.rl.envs.reseed`)."""
        if (k, n) not in self._lanes:
            self._lanes[(k, n)] = make_lanes(
                self.env_id, k, n, seed=0, max_episode_steps=self.max_episode_steps,
                workers=self.workers,
            )
        env = self._lanes[(k, n)]
        reseed(env, self.next_seed(), common=common)
        return env

    def count(self, episodes: int, frames: int, diverged: int = 0) -> None:
        self.totals["episodes"] += int(episodes)
        self.totals["frames"] += int(frames)
        self.totals["diverged"] += int(diverged)

    def assess(self, policy, k: int, lanes: int, quota: int | torch.Tensor, *,
               common: bool = False, observe=None) -> Assessment:
        """Greedy episodes of ``k`` individuals (``policy`` reads ``[k, lanes, n]``), counted;
        ``common``: on common start states (lane j of every individual seeded alike);
        ``observe``: see :func:`~gp_torchrl.rl.assessment.assess`."""
        result = assess(self.lanes(k, lanes, common=common), policy, quota, observe=observe)
        self.count(result.episodes, result.frames)
        return result

    def close(self, *shapes: tuple[int, int]) -> None:
        """Close the envs of ``shapes`` (``(k, n)``; a later call builds them again), or all."""
        for shape in shapes or list(self._lanes):
            env = self._lanes.pop(shape, None)
            if env is not None:
                env.close()


class Algorithm:
    """One algorithm of a run. Subclasses set ``name``, ``schema`` (the dataclass of their
    ``algo`` node, whose ``top_groups`` name the top-level groups only they read) and
    ``self.genome`` (the :class:`~gp_torchrl.genome.Genome` of their individuals), implement
    :meth:`initial_population` and :meth:`next_generation`, and are listed once in
    ``gp_torchrl.algorithms.ALGORITHMS`` (docs/design.md: adding an algorithm)."""

    name = ""
    schema: ClassVar[type[Schema]]
    box_actions: ClassVar[bool] = False  # whether it takes a (bounded, flat) Box action space
    genome: Genome
    # the keys of the genome's checkpoint form (its ``state_keys``, ``state_required``), on the
    # class: ``experiment`` checks a checkpoint before it builds the algorithm
    state_keys: tuple[str, ...] = ()
    state_required: tuple[str, ...] = ()

    def __init__(self, cfg: DictConfig, ctx: RunContext):
        self.cfg, self.ctx = cfg, ctx
        self.constant_search = ConstantSearch(
            constant_search_settings(cfg.algo.get("constant_search")), self.perturbed,
            self._assess_paired,
        )

    def prepare(self) -> None:
        """What the algorithm needs beyond its settings, after a checkpoint was accepted and
        before the first generation (distill: its teacher, which it may train and save in the
        run folder): building the algorithm writes nothing."""

    @classmethod
    def check_run(cls, values: dict) -> None:
        """The checks across config nodes (``values``: {top-level name: its checked settings},
        ``run.config.check_config``'s) that no one node can make: ConfigError of one line."""

    @classmethod
    def check_spaces(cls, cfg: DictConfig, spaces) -> None:
        """The checks of the config against the env's spaces (``rl.spaces.EnvSpaces``; a Box
        action space reaches here only where ``box_actions``): ConfigError of one line."""

    # --- evolution ---
    @classmethod
    def episodes_needed(cls, cfg: DictConfig, generation: int) -> int:
        """The env episodes generation ``generation`` (0: the initial population) runs: known
        in advance, so an episode budget (``evolution.max_episodes``) is checked before work."""
        raise NotImplementedError

    def initial_population(self) -> list:
        """The assessed generation 0."""
        raise NotImplementedError

    def next_generation(self, population: list, generation: int) -> list:
        """Offspring, their assessment, and the ``mu`` survivors of population + offspring."""
        raise NotImplementedError

    def recommend(self, population: list):
        """The individual ``best.json`` recommends: the highest fitness, then the simplest."""
        return max(population, key=lambda ind: (ind.fitness.values[0], -ind.fitness.values[1]))

    def perturbed(self, ind, settings: ConstantSearchSettings | None = None):
        """For the constant search (``algo.constant_search``, or ``settings``): a new
        individual, what was assessed of ``ind`` with its constants changed (or, with
        probability ``mutation_rate``, changed by the genome's mutation, or else, with
        probability ``insert_rate``, by its ``insert_term``, or else, with probability
        ``scale_rate``, by its ``scale_output`` (a family: ``mutant.grid``), or else, with
        probability ``shrink_rate``, by its ``shrink``), or None when that cannot change it."""
        return self._perturb(self.genome.assessed_copy(ind),
                             settings or self.constant_search.settings)

    def _perturb(self, mutant, search):
        """``mutant`` (a fresh copy) changed in place for :meth:`perturbed`, or None."""
        genome = self.genome
        if search.mutation_rate > 0 and random.random() < search.mutation_rate:
            return genome.mutate(mutant)
        if search.insert_rate > 0 and random.random() < search.insert_rate and \
                genome.insert_term(mutant):
            if search.insert_grid:
                mutant.grid = genome.insert_grid(mutant, search.insert_grid)
            return mutant
        if search.scale_rate > 0 and random.random() < search.scale_rate:
            grid = genome.scale_output(mutant, search.scale_grid)
            if grid:
                mutant.grid = grid
                return mutant
        if search.shrink_rate > 0 and random.random() < search.shrink_rate and genome.shrink(
                mutant):
            return mutant
        if not genome.perturb_constants(mutant, rate=search.rate, log_sigma=search.log_sigma,
                                        sigma=search.sigma):
            return None
        return mutant

    # --- the final validation (``final_validation``) ---
    def final_candidate(self, ind) -> bool:
        """Whether ``ind`` may stand beside the recommended pick in the final validation."""
        return True

    def final_candidates(self, population: Sequence, first, k: int,
                         pool: str = "fittest") -> list:
        """``first`` (the recommended pick), then the fittest others of ``population`` (highest
        mean return, then the least complex; each distinct individual once, diverged ones and
        those :meth:`final_candidate` rejects left out), ``k`` at most in all. ``pool="front"``:
        the others come from the population's first Pareto front (return and complexity) only,
        so the candidates span the complexities that trade return."""
        if pool == "front":
            population = tools.sortNondominated(population, len(population),
                                                first_front_only=True)[0]
        chosen, seen = [first], {self.key(first)}
        for ind in sorted(population, key=lambda ind: (-ind.fitness.values[0],
                                                       ind.fitness.values[1])):  # stable
            if len(chosen) >= k:
                break
            key = self.key(ind)
            if key in seen or ind.fitness.values[0] <= DIVERGED_RETURN or not \
                    self.final_candidate(ind):
                continue
            seen.add(key)
            chosen.append(ind)
        return chosen

    def validate(self, candidates: Sequence, episodes: int, tolerance: float = 0.0,
                 min_return: float | None = None) -> tuple:
        """``candidates`` on ``episodes`` paired episodes each (common start states, one batch,
        its env closed after): the least complex of those whose mean reaches the highest mean
        less ``tolerance``, or ``min_return`` where that is lower (then the highest mean, then
        the first; at 0 and None: the highest mean, then the least complex), its place in
        ``candidates``, its mean and every candidate's mean. Its returns and fitness stay those
        of the run."""
        results = self._assess_paired(candidates, episodes)
        self.ctx.close((len(candidates), episodes))  # a shape of its own: not kept
        means = [float(np.mean(returns)) for returns in results]
        bar = max(means) - tolerance
        if min_return is not None:
            bar = min(bar, min_return)
        rank = min((i for i in range(len(candidates)) if means[i] >= bar),
                   key=lambda i: (candidates[i].fitness.values[1], -means[i], i))
        return candidates[rank], rank, means[rank], means

    # --- the final search (``final_search``) ---
    def search_final(self, candidates: Sequence, settings: ConstantSearchSettings) -> tuple:
        """The constant search once more, on ``candidates`` only (``final_search``, after
        evolution): the ``settings.top`` fittest of them get ``settings.steps`` paired steps of
        :class:`ConstantSearch` (fresh common start states each step; ``mutation_rate``,
        ``insert_rate``, ``shrink_rate`` and ``max_complexity`` as in
        ``algo.constant_search``). Returns the candidates with each kept mutant in its
        parent's place (its returns: those of the steps since it was kept; the others are the
        candidates themselves, untouched: the population is not changed) and the number of
        places that changed."""
        def mean_fitness(ind):
            ind.fitness.values = (float(np.mean(ind.returns)), float(self.genome.complexity(ind)))

        copies = []
        for ind in candidates:  # the search extends a parent's returns: it runs on copies
            copy = self.genome.assessed_copy(ind)
            copy.returns, copy.fitness.values = list(ind.returns), ind.fitness.values
            copies.append(copy)
        pool = list(copies)
        ConstantSearch(settings, lambda ind: self.perturbed(ind, settings),
                       self._assess_paired).run(pool, mean_fitness)
        changed = [new is not copy for copy, new in zip(copies, pool, strict=True)]
        return [new if change else ind for ind, new, change in
                zip(candidates, pool, changed, strict=True)], sum(changed)

    # --- the final pruning (``final_prune``) ---
    def smaller_variants(self, ind) -> list:
        """Every individual one edit smaller than ``ind`` (the genome's), each distinct one
        once."""
        return self.genome.smaller_variants(ind)

    def prune(self, ind, episodes: int, max_steps: int):
        """``ind`` made smaller while its greedy policy does not lose return: each step, it and
        all its :meth:`smaller_variants` run ``episodes`` paired episodes (common start states,
        one batch), and the least complex variant whose mean is at least its own (then the
        highest mean, then the first) takes its place, with those returns. Stops when none is,
        or after ``max_steps`` steps. Returns the pruned individual (``ind`` itself when nothing
        was removed) and the number of steps that removed something."""
        current, removed = ind, 0
        for _ in range(max_steps):
            variants = self.smaller_variants(current)
            if not variants:
                break
            results = self._assess_paired([current, *variants], episodes)
            self.ctx.close((1 + len(variants), episodes))  # a shape per step: not kept
            mine = float(np.mean(results[0]))
            kept = [(self.genome.complexity(variant), -float(np.mean(returns)), k)
                    for k, (variant, returns) in enumerate(zip(variants, results[1:],
                                                              strict=True))
                    if np.mean(returns) >= mine]
            if not kept:
                break
            k = min(kept)[2]
            current = variants[k]
            current.returns = list(results[1 + k])
            removed += 1
        return current, removed

    def _assess_paired(self, individuals: Sequence, episodes: int) -> list[list[float]]:
        """One greedy episode on each of ``episodes`` lanes per individual, lane j of every
        individual from the same seed (common random numbers)."""
        result = self.ctx.assess(self.policy(individuals), len(individuals), episodes, episodes,
                                 common=True)
        return [[float(r) for r in row] for row in result.returns.tolist()]

    def policy(self, individuals: Sequence):
        """A greedy actor for ``individuals`` (reads ``"observation"`` ``[K, N, n]``): the
        argmax of the genome's batched module, or (Box actions) its outputs clipped to the
        bounds."""
        return self.actor(self.genome.compile(individuals, device=self.ctx.device))

    def actor(self, module):
        """The greedy actor of a batched module: its argmax, or (Box actions) its outputs
        clipped to the bounds."""
        spaces = self.ctx.spaces
        if spaces is None:
            return make_policy_actor(module)
        return make_policy_actor(module, action_low=spaces.low, action_high=spaces.high)

    # --- state beyond the population (e.g. a dataset), and best.json's extras ---
    def checkpoint_state(self, out_dir, generation: int) -> dict | None:
        """What the checkpoint of ``generation`` holds beside the population (JSON; large data
        in files of its own in ``out_dir``, named and hashed here). None: nothing."""
        return None

    def restore_state(self, state: dict, out_dir) -> None:
        """Take back what :meth:`checkpoint_state` wrote (``ValueError``: it does not fit)."""

    def final_recorder(self):
        """An ``observe`` callback for best.json's fresh episodes, or None."""
        return None

    def final_report(self, best, recorder) -> dict:
        """Entries best.json adds (after its fresh episodes, seen by :meth:`final_recorder`)."""
        return {}

    # --- files (the genome's forms) ---
    def key(self, ind) -> tuple:
        """What makes two individuals the same entry of ``pareto.json``."""
        return self.genome.key(ind)

    def entry(self, ind, **extra) -> dict:
        """The JSON entry of ``pareto.json`` / ``best.json`` (docs/design.md schema)."""
        returns = ind.returns
        return self.genome.to_entry(
            ind,
            env=self.ctx.env_id,
            algo=self.name,
            return_mean=float(np.mean(returns)) if returns else math.nan,
            return_std=float(np.std(returns)) if returns else math.nan,
            episodes=len(returns),
            **({} if self.ctx.spaces is None else {"action_bounds": self.ctx.spaces.bounds}),
            **extra,
        )

    def save(self, ind) -> dict:
        """The checkpoint form of an individual (exact)."""
        return self.genome.save(ind)

    def load(self, state: dict):
        """The individual :meth:`save` wrote (a null return: NaN)."""
        return self.genome.load(state)

    def check_loaded(self, ind) -> None:
        """ValueError when a loaded individual does not fit this run."""
        self.genome.check_loaded(ind)


def set_fitness(ind, diverged: bool) -> None:
    """(mean return, complexity); a diverged individual (or a non-finite mean) is marked worst."""
    mean = float(np.mean(ind.returns))
    if diverged or not math.isfinite(mean):
        mean = DIVERGED_RETURN  # marked worst; the run goes on
    ind.fitness.values = (mean, float(ind.complexity))


class TreeLoop(Algorithm):
    """GP-DQN's (mu + lambda) loop of Q-trees (one float tree per action), shared by its
    siblings (GP-DQN, distill): each new individual's constants are trained by the sibling's
    :meth:`_train_and_assess` and it is assessed greedily (``algo.eval_episodes``); survivors
    may be re-assessed (``algo.reassess_episodes``); NSGA-II keeps ``mu`` of mu + lambda."""

    state_keys, state_required = TreeGenome.state_keys, TreeGenome.state_required
    observer = None  # an ``observe`` callback of every assessment (distill: the states visited)

    def __init__(self, cfg: DictConfig, ctx: RunContext):
        super().__init__(cfg, ctx)
        self.setup_trees(cfg, ctx)

    def setup_trees(self, cfg: DictConfig, ctx: RunContext) -> None:
        """The primitive set (one float tree per action), the DEAP toolbox and the genome."""
        algo, evo = cfg.algo, cfg.evolution
        self.primitives = list(resolve_names(algo.primitives))
        self.pset = make_pset(
            ctx.n_inputs, self.primitives, constant_range=tuple(algo.constant_range)
        )
        self.toolbox = make_toolbox(
            self.pset,
            height_limit=evo.height_limit,
            complexity_limit=evo.get("complexity_limit"),
            constant_mutation_rate=algo.constant_mutation_rate,
            constant_sigma=algo.constant_sigma,
            constant_relative=algo.constant_relative,
            term_rate=algo.get("term_mutation_rate") or 0.0,
        )
        self.genome = TreeGenome(self.pset, self.toolbox, primitives=self.primitives,
                                 n_trees=ctx.n_actions, height_limit=evo.height_limit,
                                 constant_range=algo.constant_range)

    def _train_and_assess(self, individuals: list) -> None:
        """Train the constants of ``individuals`` and set their returns and fitness."""
        raise NotImplementedError

    def train_on_lanes(self, individuals: list, train) -> None:
        """Train ``individuals`` on the run's lanes, then :meth:`assess_trained`: ``train(env,
        lanes_per_individual)`` trains them on ``env`` (``[K, N]`` lanes, individual k's
        ``[k, :]``; with ``algo.lane_pool``, a pool of that many lanes and N the most one
        individual runs at once) and returns its frames, episodes, ``[K]`` diverged and trained
        individuals, all counted."""
        if not individuals:
            return
        algo, ctx = self.cfg.algo, self.ctx
        k, lanes = len(individuals), algo.lanes_per_individual
        pool = algo.get("lane_pool")  # L lanes shared by all, N at most per individual
        result = train(ctx.lanes(1, pool) if pool else ctx.lanes(k, lanes),
                       lanes if pool else None)
        ctx.count(result.episodes, result.frames, int(result.diverged.sum()))
        self.assess_trained(individuals, result.trained, result.diverged.tolist())

    def assess_trained(self, individuals: list, trained: list, diverged: list) -> None:
        """The greedy assessment of ``individuals`` after training: their ``trained`` trees
        (the individuals themselves when Lamarckian, else copies, kept as their phenotypes)
        run ``algo.eval_episodes`` episodes each on ``algo.lanes_per_individual`` lanes (the
        argmax of their outputs, seen by :attr:`observer`); returns and fitness are set, a
        ``diverged`` one marked worst."""
        algo, ctx = self.cfg.algo, self.ctx
        forest = Forest(trained, self.pset, device=ctx.device)
        assessment = ctx.assess(self.actor(forest), len(individuals), algo.lanes_per_individual,
                                algo.eval_episodes, observe=self.observer)
        for ind, phenotype, returns, bad in zip(individuals, trained,
                                                assessment.returns.tolist(), diverged,
                                                strict=True):
            ind.phenotype = None if algo.lamarckian else phenotype
            ind.returns = [float(r) for r in returns]
            set_fitness(ind, bad)

    def _reassess(self, survivors: list) -> None:
        """``reassess_episodes`` more greedy episodes for each survivor (not trained), added to
        its returns: the fitness of an individual that stays is measured on ever more episodes,
        so one lucky assessment does not keep it in the population for good."""
        episodes = self.cfg.algo.get("reassess_episodes") or 0
        if not survivors or episodes <= 0:
            return
        k, lanes = len(survivors), self.cfg.algo.lanes_per_individual
        assessment = self.ctx.assess(self.policy(survivors), k, lanes, episodes,
                                     observe=self.observer)
        for ind, returns in zip(survivors, assessment.returns.tolist(), strict=True):
            diverged = ind.fitness.values[0] == DIVERGED_RETURN
            ind.returns = ind.returns + [float(r) for r in returns]
            set_fitness(ind, diverged)

    def recommend(self, population: list):
        """The highest fitness, then the simplest; with ``reassess_episodes``, among those
        re-assessed at least once (if any): a newcomer's few episodes may be lucky ones."""
        algo = self.cfg.algo
        extra = algo.get("reassess_episodes") or 0
        if extra > 0:
            measured = [ind for ind in population if len(ind.returns) >= algo.eval_episodes + extra]
            population = measured or population
        return super().recommend(population)

    def initial_trees(self, n: int) -> list:
        """``n`` new individuals of ramped half-and-half trees (``evolution.init_*_depth``),
        within ``evolution.complexity_limit``."""
        return within_complexity(self.draw_trees, n, self.cfg.evolution.get("complexity_limit"))

    def draw_trees(self, n: int) -> list:
        evo = self.cfg.evolution
        return init_population(self.pset, n, self.ctx.n_actions, min_depth=evo.init_min_depth,
                               max_depth=evo.init_max_depth)

    def initial_population(self) -> list:
        population = self.initial_trees(self.cfg.evolution.mu)
        self._train_and_assess(population)
        self._search_constants(population)
        return population

    def next_generation(self, population: list, generation: int) -> list:
        evo = self.cfg.evolution
        offspring = self.make_offspring(population, evo.lambda_)
        if self.cfg.algo.train_survivors:
            self._train_and_assess(offspring + population)
        else:
            self._train_and_assess(offspring)
            self._reassess(population)
        pool = population + offspring
        self._search_constants(pool)
        return self.select(pool, evo.mu)

    def make_offspring(self, population: list, n: int) -> list:
        """``n`` new individuals by ``varOr`` (``evolution.cxpb``, ``mutpb``)."""
        evo = self.cfg.evolution
        return self.genome.vary(population, n, evo.cxpb, evo.mutpb)

    def select(self, pool: list, k: int) -> list:
        """``k`` survivors of ``pool`` by NSGA-II (``evolution.distinct_objectives``)."""
        return select_nsga2(pool, k, distinct=self.cfg.evolution.get("distinct_objectives",
                                                                     False))

    def _search_constants(self, pool: list) -> None:
        """The constant search (``algo.constant_search``) on the greedy policies of ``pool``,
        after training: a kept mutant is a new individual of the searched constants (not
        diverged); a parent that stays keeps its mark."""
        self.constant_search.run(pool, lambda ind: set_fitness(
            ind, ind.fitness.valid and ind.fitness.values[0] == DIVERGED_RETURN))
