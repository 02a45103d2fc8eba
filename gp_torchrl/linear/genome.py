"""The program genome (:class:`ProgramGenome`): Linear GP's register programs behind the
:class:`~gp_torchrl.genome.Genome` protocol.

An individual is a :class:`~gp_torchrl.linear.program.Program`; what was assessed is the program
itself (Linear GP trains nothing, so there is no phenotype).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
from deap import base

from gp_torchrl.linear.batch import ProgramBatch
from gp_torchrl.linear.export import program_body, program_from_dict, program_to_dict
from gp_torchrl.linear.mutation import delete_effective, insert_input_term, perturb_constants
from gp_torchrl.linear.program import (
    LinearGPSpec,
    Program,
    complexity,
    effective_instructions,
    remove_introns,
)
from gp_torchrl.trees.evolution import vary

__all__ = ["ProgramGenome"]


class ProgramGenome:
    """Programs of ``spec``, varied by ``toolbox`` (``linear.mutation.make_toolbox``).

    Args:
        spec: the run's register layout and instruction set (a program's constants may differ).
        toolbox: DEAP's ``clone`` and ``mutate`` (mutation only: no crossover).
        constants: the run's initial constants (``algo.constants``): an inserted constant is
            drawn between the smallest and the largest.
    """

    state_keys: tuple[str, ...] = ("program", "fitness", "returns")
    state_required: tuple[str, ...] = state_keys

    def __init__(self, spec: LinearGPSpec, toolbox: base.Toolbox, *, constants: Sequence[float]):
        self.spec, self.toolbox = spec, toolbox
        self.constants = constants

    # --- evaluation ---
    def compile(self, individuals: Sequence, device="cpu") -> ProgramBatch:
        return ProgramBatch(list(individuals), device=device)

    def complexity(self, ind) -> int:
        return complexity(ind)

    def key(self, ind) -> tuple:
        return (tuple(remove_introns(ind)), ind.spec.constants)

    # --- variation ---
    def vary(self, population: Sequence, lambda_: int, cxpb: float, mutpb: float) -> list:
        return vary(population, self.toolbox, lambda_, cxpb, mutpb)

    def mutate(self, ind):
        (ind,) = self.toolbox.mutate(ind)
        return ind

    def assessed_copy(self, ind) -> Program:
        return Program(ind, ind.spec)

    def perturb_constants(self, ind, *, rate: float, log_sigma: float, sigma: float) -> bool:
        """:func:`~gp_torchrl.linear.mutation.perturb_constants` (the constants read by an
        effective instruction)."""
        return perturb_constants(ind, rate=rate, log_sigma=log_sigma, sigma=sigma)

    def insert_term(self, mutant) -> bool:
        """:func:`~gp_torchrl.linear.mutation.insert_input_term`, its constant uniform between
        the smallest and the largest of ``algo.constants``."""
        constants = self.constants
        return bool(constants) and insert_input_term(mutant, (min(constants), max(constants)))

    def insert_grid(self, mutant, n: int) -> list:
        """``n`` copies of ``mutant`` (just made by :meth:`insert_term`), the constant register
        its new instruction reads set to ``n`` evenly spaced values from the smallest to the
        largest of ``algo.constants``."""
        register = mutant.inserted_constant
        constants = self.constants
        grid = np.linspace(min(constants), max(constants), n)
        copies = []
        for value in grid.tolist():
            values = list(mutant.spec.constants)
            values[register] = value
            copies.append(Program(mutant, dataclasses.replace(mutant.spec,
                                                              constants=tuple(values))))
        return copies

    def scale_output(self, mutant, factors) -> list:
        raise NotImplementedError("Linear GP: scale_output is the trees' (set scale_rate=0)")

    def shrink(self, mutant) -> bool:
        """:func:`~gp_torchrl.linear.mutation.delete_effective`."""
        return delete_effective(mutant)

    def smaller_variants(self, ind) -> list:
        """Every program one effective instruction shorter and less complex (none at
        ``min_length``), each distinct one once. Dropping an instruction can make an
        overwritten one effective again (``r = a; r = b``: without the second, the first
        counts), so a shorter program is not always a simpler one: those are left out."""
        if len(ind) <= ind.spec.min_length:
            return []
        variants, mine = {}, self.complexity(ind)
        for i in effective_instructions(ind):
            variant = Program([ins for j, ins in enumerate(ind) if j != i], ind.spec)
            if self.complexity(variant) < mine:
                variants.setdefault(self.key(variant), variant)
        return list(variants.values())  # (never ind itself: that is not less complex)

    # --- files ---
    def to_entry(self, ind, *, env: str, algo: str, **fields) -> dict:
        return program_to_dict(ind, env=env, algo=algo, **fields)

    def save(self, ind) -> dict:
        return {"program": program_body(ind), "fitness": list(ind.fitness.values),
                "returns": list(ind.returns)}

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
