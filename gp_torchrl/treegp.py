"""Tree GP: Videau et al.'s multi-objective tree GP baseline (EuroGP 2022), batched on TorchRL.

Policies are typed DEAP trees over Videau's "small" or "extended" primitive set: with two actions
one bool tree (true = action 1), with more actions one float tree per action and the argmax
(DESIGN.md). A generation (see ``gp_torchrl.reevaluation``):

1. ``lambda_`` offspring by ``varOr``: ``cxOnePoint`` on one random tree (``cxpb``), mutation
   (``mutpb``): 20 % Gaussian perturbation of every constant (sigma = 0.1 |c|), else node
   replacement (0.4) or ``mutUniform`` with ``genFull(0, 2)``, all under a static height limit
   of 17; initial trees by ``genHalfAndHalf(1, 4)``, constants U(-20, 20).
2. One episode per offspring, then ``simulation_budget`` rounds of one more episode for the
   ``parallel_update`` fittest of population + offspring.
3. ``mu`` survivors by NSGA-II on (mean return, complexity with the Table 5.1 costs).

Every assessment runs all its individuals at once: one Forest, one ``[K, 1]`` env of lanes.
The recommended individual (``best.json``) is Videau's pick (``final_pick: videau``): the least
complex among those with at least 80 % of the most episodes; or (``final_pick: best``) the
highest mean return among those with at least ``final_pick_min_episodes`` episodes.
"""

from __future__ import annotations

from collections.abc import Sequence

from omegaconf import DictConfig, OmegaConf

from gp_torchrl.algorithm import Algorithm, RunContext
from gp_torchrl.evolution import init_population, make_toolbox, select_nsga2, vary
from gp_torchrl.primitives import PRIMITIVE_SETS, make_pset
from gp_torchrl.reevaluation import (
    Reevaluation,
    ReevaluationSettings,
    episodes_per_generation,
    recommend,
)

__all__ = ["TreeGP", "reevaluation_settings"]


def reevaluation_settings(node: DictConfig) -> ReevaluationSettings:
    """``algo.reevaluation`` as :class:`ReevaluationSettings` (unknown keys: ``TypeError``)."""
    return ReevaluationSettings(**OmegaConf.to_container(node, resolve=True))


class TreeGP(Algorithm):
    name = "treegp"

    def __init__(self, cfg: DictConfig, ctx: RunContext):
        super().__init__(cfg, ctx)
        algo, evo = cfg.algo, cfg.evolution
        names = algo.primitives
        self.primitives = list(PRIMITIVE_SETS[names] if isinstance(names, str) else names)
        self.bool_policy = ctx.n_actions == 2  # one bool tree: true = action 1
        self.n_trees = 1 if self.bool_policy else ctx.n_actions
        self.pset = make_pset(
            ctx.n_inputs, self.primitives, output_type=bool if self.bool_policy else float,
            constant_range=tuple(algo.constant_range),
        )
        self.toolbox = make_toolbox(
            self.pset,
            height_limit=evo.height_limit,
            constant_mutation_rate=algo.constant_mutation_rate,
            constant_sigma=algo.constant_sigma,
            constant_relative=True,
            node_replacement_rate=algo.node_replacement_rate,
        )
        self.settings = reevaluation_settings(algo.reevaluation)
        self.reevaluation = Reevaluation(self.settings, self._assess, lambda ind: ind.complexity)

    def _assess(self, individuals: Sequence, episodes: int) -> list[list[float]]:
        """``episodes`` greedy episodes for each of ``individuals``, all at once."""
        result = self.ctx.assess(self.policy(individuals), len(individuals), 1, episodes)
        return [[float(r) for r in row] for row in result.returns.tolist()]

    @classmethod
    def episodes_needed(cls, cfg: DictConfig, generation: int) -> int:
        return episodes_per_generation(cfg, generation)

    def initial_population(self) -> list:
        evo = self.cfg.evolution
        population = init_population(
            self.pset, evo.mu, self.n_trees, min_depth=evo.init_min_depth,
            max_depth=evo.init_max_depth,
        )
        budget = self.settings.budget(0)
        self.reevaluation.assess_new(population, budget)
        self.reevaluation.rounds(population, [0] * len(population), budget)
        return population

    def next_generation(self, population: list, generation: int) -> list:
        evo = self.cfg.evolution
        budget = self.settings.budget(generation)
        offsets = [len(ind.returns) for ind in population]
        offspring = vary(population, self.toolbox, evo.lambda_, evo.cxpb, evo.mutpb)
        self.reevaluation.assess_new(offspring, budget)
        pool = population + offspring
        self.reevaluation.rounds(pool, offsets + [0] * len(offspring), budget)
        return select_nsga2(pool, evo.mu)

    def recommend(self, population: list):
        algo = self.cfg.algo
        return recommend(population, algo.final_pick, algo.final_pick_share,
                         algo.final_pick_min_episodes)
