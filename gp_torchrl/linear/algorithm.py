"""Linear GP, the algorithm: Videau's mutation-only loop on register programs."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from omegaconf import OmegaConf

from gp_torchrl.actors import make_policy_actor
from gp_torchrl.linear.batch import ProgramBatch
from gp_torchrl.linear.export import program_body, program_from_dict, program_to_dict
from gp_torchrl.linear.mutation import (
    delete_effective,
    insert_input_term,
    make_toolbox,
    perturb_constants,
)
from gp_torchrl.linear.program import (
    Program,
    complexity,
    effective_instructions,
    make_spec,
    remove_introns,
)
from gp_torchrl.reevaluation import ReevaluatedAlgorithm

__all__ = ["LinearGP"]

# --- the evolutionary loop (driven by gp_torchrl.experiment.run) ------------------------------
class LinearGP(ReevaluatedAlgorithm):
    """Videau's Linear GP: mutation only (``varOr`` with ``cxpb = 0``), one episode per new
    program and the re-evaluation rounds of ``gp_torchrl.reevaluation``, ``mu`` survivors by a
    tournament of ``tournament_size`` (5) on (mean return, complexity); ``best.json``: the least
    complex among the programs with at least ``final_pick_share`` of the most episodes."""

    name = "lineargp"
    perturb_constants = staticmethod(perturb_constants)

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
        self.setup_reevaluation(complexity)

    def new_individuals(self, n: int) -> list:
        return self.toolbox.population(n)

    def policy(self, individuals):
        return make_policy_actor(ProgramBatch(list(individuals), device=self.ctx.device))

    def perturbed(self, ind):
        return self._perturb(Program(ind, ind.spec), self.constant_search.settings)

    def insert_term(self, mutant) -> bool:
        """:func:`insert_input_term`, its constant uniform between the smallest and the largest
        of ``algo.constants``."""
        constants = self.cfg.algo.constants
        return bool(constants) and insert_input_term(mutant, (min(constants), max(constants)))

    def insert_grid(self, mutant, n: int) -> list:
        """``n`` copies of ``mutant`` (just made by :meth:`insert_term`), the constant register
        its new instruction reads set to ``n`` evenly spaced values from the smallest to the
        largest of ``algo.constants``."""
        register = mutant.inserted_constant
        constants = self.cfg.algo.constants
        grid = np.linspace(min(constants), max(constants), n)
        copies = []
        for value in grid.tolist():
            values = list(mutant.spec.constants)
            values[register] = value
            copies.append(Program(mutant, dataclasses.replace(mutant.spec,
                                                              constants=tuple(values))))
        return copies

    def shrink(self, mutant) -> bool:
        """:func:`delete_effective`."""
        return delete_effective(mutant)

    def smaller_variants(self, ind) -> list:
        """Every program one effective instruction shorter (none at ``min_length``), each
        distinct one once."""
        if len(ind) <= ind.spec.min_length:
            return []
        variants = {}
        for i in effective_instructions(ind):
            variant = Program([ins for j, ins in enumerate(ind) if j != i], ind.spec)
            variants.setdefault(self.key(variant), variant)
        variants.pop(self.key(ind), None)
        return list(variants.values())

    def select(self, pool: list, k: int) -> list:
        """``k`` survivors by tournament; a program chosen twice is cloned (with its returns),
        so that no two places of the population are one object."""
        chosen, seen = [], set()
        for ind in self.toolbox.select(pool, k):
            chosen.append(self.toolbox.clone(ind) if id(ind) in seen else ind)
            seen.add(id(ind))
        return chosen

    def key(self, ind) -> tuple:
        return (tuple(remove_introns(ind)), ind.spec.constants)

    def entry(self, ind, **extra) -> dict:
        returns = ind.returns
        return program_to_dict(
            ind, env=self.ctx.env_id, algo=self.name,
            return_mean=float(np.mean(returns)) if returns else math.nan,
            return_std=float(np.std(returns)) if returns else math.nan,
            episodes=len(returns), **extra,
        )

    def save(self, ind) -> dict:
        return {"program": program_body(ind), "fitness": list(ind.fitness.values),
                "returns": list(ind.returns)}

    state_keys = ("program", "fitness", "returns")
    state_required = state_keys

    def load(self, state: dict):
        ind = program_from_dict(state)
        ind.fitness.values = tuple(state["fitness"])
        ind.returns = [math.nan if r is None else float(r) for r in state["returns"]]
        return ind

    def check_loaded(self, ind) -> None:
        """ValueError when a loaded program's spec is not this run's (but for its constants'
        values, which the constant mutation changes)."""
        mine = dataclasses.replace(self.spec, constants=())
        theirs = dataclasses.replace(ind.spec, constants=())
        if theirs != mine:
            raise ValueError("program: its register layout or instruction set is not this "
                             "run's (another env or config)")


def _ops(operators):
    return operators if isinstance(operators, str) else tuple(operators)
