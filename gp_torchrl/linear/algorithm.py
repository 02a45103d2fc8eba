"""Linear GP, the algorithm: Videau's mutation-only loop on register programs."""

from __future__ import annotations

from omegaconf import OmegaConf

from gp_torchrl.algorithms.reevaluation import ReevaluatedAlgorithm
from gp_torchrl.linear.genome import ProgramGenome
from gp_torchrl.linear.mutation import make_toolbox
from gp_torchrl.linear.program import make_spec

__all__ = ["LinearGP"]


# --- the evolutionary loop (driven by gp_torchrl.run.experiment.run) --------------------------
class LinearGP(ReevaluatedAlgorithm):
    """Videau's Linear GP: mutation only (``varOr`` with ``cxpb = 0``), one episode per new
    program and the re-evaluation rounds of ``gp_torchrl.algorithms.reevaluation``, ``mu``
    survivors by a tournament of ``tournament_size`` (5) on (mean return, complexity);
    ``best.json``: the least complex among the programs with at least ``final_pick_share`` of the
    most episodes."""

    name = "lineargp"
    state_keys, state_required = ProgramGenome.state_keys, ProgramGenome.state_required

    def __init__(self, cfg, ctx):
        super().__init__(cfg, ctx)
        algo = cfg.algo
        self.spec = make_spec(
            ctx.n_inputs, ctx.n_actions, ops=_ops(algo.operators),
            n_calc=algo.calculation_registers, constants=tuple(algo.constants),
            max_length=algo.max_length,
        )
        self.toolbox = make_toolbox(
            self.spec, init_min_length=algo.init_min_length,
            init_max_length=algo.init_max_length, tournament_size=algo.tournament_size,
            **OmegaConf.to_container(algo.mutation, resolve=True),
        )
        self.genome = ProgramGenome(self.spec, self.toolbox, constants=algo.constants)
        self.setup_reevaluation(self.genome.complexity)

    def new_individuals(self, n: int) -> list:
        return self.toolbox.population(n)

    def select(self, pool: list, k: int) -> list:
        """``k`` survivors by tournament; a program chosen twice is cloned (with its returns),
        so that no two places of the population are one object."""
        chosen, seen = [], set()
        for ind in self.toolbox.select(pool, k):
            chosen.append(self.toolbox.clone(ind) if id(ind) in seen else ind)
            seen.add(id(ind))
        return chosen


def _ops(operators):
    return operators if isinstance(operators, str) else tuple(operators)
