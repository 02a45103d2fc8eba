"""Tree GP: Videau et al.'s multi-objective tree GP baseline (EuroGP 2022), batched on TorchRL.

Policies are typed DEAP trees over Videau's "small" or "extended" primitive set: with two actions
one bool tree (true = action 1), with more actions one float tree per action and the argmax
(docs/design.md). A generation (see ``gp_torchrl.algorithms.reevaluation``):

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

from dataclasses import dataclass

from omegaconf import DictConfig

from gp_torchrl.algorithms.algorithm import RunContext, TreeAlgoSettings
from gp_torchrl.algorithms.reevaluation import BaselineSettings, ReevaluatedAlgorithm
from gp_torchrl.run.config import key
from gp_torchrl.trees.evolution import (
    init_population,
    make_toolbox,
    select_nsga2,
    within_complexity,
)
from gp_torchrl.trees.primitives import make_pset, resolve_names
from gp_torchrl.trees.trees import TreeGenome

__all__ = ["TreeGP", "TreeGPConfig"]


@dataclass
class TreeGPConfig(BaselineSettings, TreeAlgoSettings):
    """``algo`` of Tree GP (conf/algo/treegp.yaml)."""

    constant_range: list = key([-20.0, 20.0], "initial constants ~ U(low, high)", "floats",
                               length=2)
    node_replacement_rate: float = key(0.4, "node replacement share, else subtree mutation",
                                       "float", low=0, high=1)


class TreeGP(ReevaluatedAlgorithm):
    name = "treegp"
    schema = TreeGPConfig
    box_actions = True
    state_keys, state_required = TreeGenome.state_keys, TreeGenome.state_required

    def __init__(self, cfg: DictConfig, ctx: RunContext):
        super().__init__(cfg, ctx)
        algo, evo = cfg.algo, cfg.evolution
        self.primitives = list(resolve_names(algo.primitives))
        # one bool tree (true = action 1) for two actions; else one float tree per action (the
        # argmax) or, for Box actions, per action dimension (clipped to the bounds, as GPRL)
        self.bool_policy = ctx.n_actions == 2 and ctx.spaces is None
        self.n_trees = 1 if self.bool_policy else ctx.n_actions
        self.pset = make_pset(
            ctx.n_inputs, self.primitives, output_type=bool if self.bool_policy else float,
            constant_range=tuple(algo.constant_range),
        )
        self.toolbox = make_toolbox(
            self.pset,
            height_limit=evo.height_limit,
            complexity_limit=evo.get("complexity_limit"),
            constant_mutation_rate=algo.constant_mutation_rate,
            constant_sigma=algo.constant_sigma,
            constant_relative=True,
            node_replacement_rate=algo.node_replacement_rate,
        )
        self.genome = TreeGenome(self.pset, self.toolbox, primitives=self.primitives,
                                 n_trees=self.n_trees, height_limit=evo.height_limit,
                                 constant_range=algo.constant_range)
        self.setup_reevaluation(self.genome.complexity)

    def new_individuals(self, n: int) -> list:
        evo = self.cfg.evolution
        return within_complexity(
            lambda m: init_population(self.pset, m, self.n_trees, min_depth=evo.init_min_depth,
                                      max_depth=evo.init_max_depth),
            n, evo.get("complexity_limit"))

    def select(self, pool: list, k: int) -> list:
        return select_nsga2(pool, k, distinct=self.cfg.evolution.get("distinct_objectives", False))
