"""Linear GP (``algo=lineargp``), the algorithm: Videau's mutation-only loop on register programs
(the programs themselves: :mod:`gp_torchrl.linear`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from omegaconf import OmegaConf

from gp_torchrl.algorithms.constant_search import ConstantSearchSettings
from gp_torchrl.algorithms.reevaluation import BaselineSettings, ReevaluatedAlgorithm
from gp_torchrl.linear.genome import ProgramGenome
from gp_torchrl.linear.mutation import make_toolbox
from gp_torchrl.linear.program import make_spec
from gp_torchrl.run.config import ConfigError, Schema, group, key

__all__ = ["LinearGP", "LinearGPConfig", "LinearMutationConfig"]


# --- settings -------------------------------------------------------------------------------------
@dataclass
class LinearMutationConfig(Schema):
    """``algo.mutation`` (Linear GP): each tried independently per offspring."""

    section: ClassVar[str] = "algo.mutation"
    p_delete: float = key(0.6, "probability of deleting an instruction", "float", low=0, high=1)
    p_insert: float = key(0.3, "probability of inserting one", "float", low=0, high=1)
    p_swap: float = key(0.1, "probability of swapping two", "float", low=0, high=1)
    p_modify: float = key(0.5, "probability of changing a register, op or constant", "float",
                          low=0, high=1)
    modify_weights: list = key([0.3, 0.3, 0.4], "weights of register, op, constant changes",
                               "floats", low=0, length=3)
    constant_sigma: float = key(1.0, "a constant change: + N(0, constant_sigma)", "float", low=0)
    exclusive: bool = key(False, "one of the four per offspring instead of each", "bool")


@dataclass
class LinearGPConfig(BaselineSettings):
    """``algo`` of Linear GP (conf/algo/lineargp.yaml)."""

    section: ClassVar[str] = "algo"
    top_groups: ClassVar[dict] = {}
    name: str = key("lineargp", "the algorithm (conf/algo/<name>.yaml)", "str")
    operators: Any = key("small", "an op set's name (small, extended, all) or a list", "names")
    calculation_registers: int = key(4, "registers r0.. (the first n_actions are the outputs)",
                                     "int", low=1)
    constants: list = key([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0],
                          "read-only constant registers", "floats")
    init_min_length: int = key(2, "least instructions of an initial program", "int", low=1)
    init_max_length: int = key(5, "most instructions of an initial program", "int", low=1)
    max_length: int = key(128, "most instructions of any program", "int", low=1)
    tournament_size: int = key(5, "survivors: tournaments of this size", "int", low=1)
    mutation: LinearMutationConfig = group(LinearMutationConfig, "Videau's mutation")
    constant_search: ConstantSearchSettings = group(ConstantSearchSettings, "the memetic "
                                                    "search on the constants")

    def check(self) -> None:
        if not self.init_min_length <= self.init_max_length <= self.max_length:
            raise ConfigError("need algo.init_min_length <= init_max_length <= max_length")
        try:  # the spec checks the op set, the registers and the constants
            make_spec(2, 2, ops=self.operators if isinstance(self.operators, str)
                      else tuple(self.operators), n_calc=self.calculation_registers,
                      constants=tuple(self.constants), max_length=self.max_length)
        except (TypeError, ValueError) as error:
            raise ConfigError(f"algo: {error}".splitlines()[0]) from None


# --- the evolutionary loop (driven by gp_torchrl.run.experiment.run) --------------------------
class LinearGP(ReevaluatedAlgorithm):
    """Videau's Linear GP: mutation only (``varOr`` with ``cxpb = 0``), one episode per new
    program and the re-evaluation rounds of ``gp_torchrl.algorithms.reevaluation``, ``mu``
    survivors by a tournament of ``tournament_size`` (5) on (mean return, complexity);
    ``best.json``: the least complex among the programs with at least ``final_pick_share`` of the
    most episodes."""

    name = "lineargp"
    schema = LinearGPConfig
    box_actions = True  # one output register per action dimension, clipped to the bounds
    state_keys, state_required = ProgramGenome.state_keys, ProgramGenome.state_required

    def __init__(self, cfg, ctx):
        super().__init__(cfg, ctx)
        algo = cfg.algo
        self.spec = make_spec(
            ctx.n_inputs, ctx.n_actions, ops=_ops(algo.operators),
            n_calc=algo.calculation_registers, constants=tuple(algo.constants),
            max_length=algo.max_length, continuous=ctx.spaces is not None,
        )
        self.toolbox = make_toolbox(
            self.spec, init_min_length=algo.init_min_length,
            init_max_length=algo.init_max_length, tournament_size=algo.tournament_size,
            **OmegaConf.to_container(algo.mutation, resolve=True),
        )
        self.genome = ProgramGenome(self.spec, self.toolbox, constants=algo.constants)
        self.setup_reevaluation(self.genome.complexity)

    @classmethod
    def check_run(cls, values: dict) -> None:
        if values["evolution"].cxpb != 0:
            raise ConfigError("Linear GP is mutation only: set evolution.cxpb=0")
        if values["evolution"].complexity_limit is not None:
            raise ConfigError("evolution.complexity_limit is the trees' (Linear GP bounds its "
                              "programs by algo.max_length): set it to null")
        for name, search in (("algo.constant_search", values["algo"].constant_search),
                             ("final_search", values.get("final_search"))):
            if search is not None and search.scale_rate > 0:
                raise ConfigError(f"{name}.scale_rate is the trees' (Linear GP's outputs are "
                                  "registers): set it to 0")
        if values["evolution"].distinct_objectives:
            raise ConfigError("evolution.distinct_objectives is for NSGA-II (gpdqn, treegp); "
                              "Linear GP chooses its survivors by tournaments")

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
