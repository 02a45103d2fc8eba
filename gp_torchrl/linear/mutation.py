"""Linear GP variation: random instructions and programs, Videau's mutation operators, the
constant search's program edits (constant perturbation, an inserted input term, deleting an
effective instruction) and the DEAP toolbox.
"""

from __future__ import annotations

import copy
import dataclasses
import random
from collections.abc import Sequence

from deap import base, tools

from gp_torchrl.linear.program import (
    OPS,
    Instruction,
    LinearGPSpec,
    Program,
    effective_instructions,
    is_branch,
    is_int,
    liveness,
    sources,
)
from gp_torchrl.trees.evolution import perturb_value

__all__ = [
    "delete_effective",
    "init_population",
    "insert_input_term",
    "make_toolbox",
    "mutate",
    "perturb_constants",
    "random_instruction",
    "random_program",
]

def random_instruction(spec: LinearGPSpec, *, p_branch: float | None = None) -> Instruction:
    """A random instruction (Videau's ``randomInstruction``), Python's ``random`` only.

    With probability ``p_const`` operand ``a`` is a constant register and ``b`` a calculation or
    input register; otherwise ``a`` is a calculation/input register and ``b`` a constant with
    probability ``p_const``, else a calculation/input register. With probability ``p_branch``
    (``spec.p_branch`` by default; 0 when the spec has no branch op) it is a branch (``dest``
    0), otherwise a uniform non-branch op of the spec with a uniform calculation ``dest``.
    """
    n_var = spec.n_calc + spec.n_inputs
    n_const = spec.n_constants
    if n_const and random.random() < spec.p_const:
        a, b = n_var + random.randrange(n_const), random.randrange(n_var)
    else:
        a = random.randrange(n_var)
        use_const = n_const and random.random() < spec.p_const
        b = n_var + random.randrange(n_const) if use_const else random.randrange(n_var)
    p_branch = spec.p_branch if p_branch is None else p_branch
    branch_ops = spec.branch_ops
    if branch_ops and random.random() < p_branch:
        return Instruction(random.choice(branch_ops), 0, a, b)
    return Instruction(random.choice(spec.value_ops), random.randrange(spec.n_calc), a, b)


def random_program(spec: LinearGPSpec, min_length: int, max_length: int) -> Program:
    """A program of ``random.randint(min_length, max_length)`` random instructions, the last one
    never a branch (Videau's ``randomProgram``). Needs ``spec.min_length <= min_length <=
    max_length <= spec.max_length``."""
    if not (is_int(min_length) and is_int(max_length)
            and spec.min_length <= min_length <= max_length <= spec.max_length):
        raise ValueError(f"need {spec.min_length} <= min_length <= max_length <= "
                         f"{spec.max_length}, got {min_length!r}, {max_length!r}")
    length = random.randint(min_length, max_length)
    instructions = [random_instruction(spec) for _ in range(length - 1)]
    instructions.append(random_instruction(spec, p_branch=0.0))
    return Program(instructions, spec)


def init_population(
    spec: LinearGPSpec, n: int, min_length: int = 2, max_length: int = 5
) -> list[Program]:
    """``n`` random programs (Videau's ``init_size_min`` 2, ``init_size_max`` 5)."""
    return [random_program(spec, min_length, max_length) for _ in range(n)]



# --- mutation -----------------------------------------------------------------------------------
def _live_calc_after(program: Program, index: int) -> list[int]:
    """Calculation registers live right after instruction ``index`` (sorted)."""
    _, live = liveness(program, program.spec.n_outputs, start=index + 1)
    return sorted(r for r in live if r < program.spec.n_calc)


def _mut_delete(program: Program) -> None:
    """Delete a uniformly chosen instruction, unless at ``min_length`` (Videau's mutDelete)."""
    if len(program) > program.spec.min_length:
        del program[random.randrange(len(program))]


def _mut_insert(program: Program) -> None:
    """Insert a random instruction at a uniform position, its ``dest`` drawn from the
    calculation registers live there (if any), unless at ``max_length`` (Videau's mutInsert)."""
    if len(program) >= program.spec.max_length:
        return
    index = random.randint(0, len(program))
    ins = random_instruction(program.spec)
    if not is_branch(ins):
        live = _live_calc_after(program, index - 1)
        if live:
            ins = ins._replace(dest=random.choice(live))
    program.insert(index, ins)


def delete_effective(program: Program) -> bool:
    """Delete a uniformly chosen effective instruction, in place (a smaller program, unlike
    :func:`_mut_delete`, which may only remove an intron); False at ``min_length`` or when no
    instruction is effective."""
    effective = effective_instructions(program)
    if len(program) <= program.spec.min_length or not effective:
        return False
    del program[random.choice(effective)]
    return True


def _mut_swap(program: Program) -> None:
    """Swap two effective instructions (probability 1/2, if more than two), else an effective
    one with any one (Videau's mutSwap on the effective indices)."""
    if len(program) < 2:
        return
    effective = effective_instructions(program)
    if len(effective) > 2 and random.random() < 0.5:
        i, j = random.sample(effective, 2)
    elif effective:
        i, j = random.choice(effective), random.randrange(len(program))
    else:
        return
    program[i], program[j] = program[j], program[i]


def _random_source(spec: LinearGPSpec) -> int:
    n_var = spec.n_calc + spec.n_inputs
    if spec.n_constants and random.random() < spec.p_const:
        return n_var + random.randrange(spec.n_constants)
    return random.randrange(n_var)


def _used_constants(program: Program, effective: Sequence[int]) -> list[int]:
    """The constants read by the ``effective`` instructions: per instruction the index (into
    ``spec.constants``) of its first constant operand, in program order."""
    first = program.spec.constant_offset
    used = []
    for i in effective:
        const = [r for r in sources(program[i]) if r >= first]
        if const:
            used.append(const[0] - first)
    return used


def perturb_constants(program: Program, *, rate: float, log_sigma: float,
                      sigma: float) -> bool:
    """Change each constant read by an effective instruction with probability ``rate`` (at
    least one) by ``evolution.perturb_value``, in place (the program's spec); False when no
    effective instruction reads a constant."""
    used = sorted(set(_used_constants(program, effective_instructions(program))))
    if not used:
        return False
    chosen = [c for c in used if random.random() < rate] or [random.choice(used)]
    values = list(program.spec.constants)
    for c in chosen:
        values[c] = perturb_value(values[c], log_sigma=log_sigma, sigma=sigma)
    program.spec = dataclasses.replace(program.spec, constants=tuple(values))
    return True


def insert_input_term(program: Program, constant_range: tuple[float, float]) -> bool:
    """Insert ``r[d] = x_i + c`` or ``r[d] = x_i * c`` (as often) at a uniform position, in
    place: the Linear GP counterpart of :func:`gp_torchrl.trees.evolution.insert_linear`, a shifted
    or scaled input as a new term. ``d`` is drawn from the calculation registers live there (so the
    term reaches an output), ``x_i`` is a uniform input and ``c`` a constant register that no
    effective instruction reads, set to a new constant uniform on ``constant_range``. Where the
    term matters little to the argmax the policy stays the same, and the constant search may
    then tune ``c``. False (nothing changed) at ``max_length``, without ``add``/``mul`` among the
    spec's ops, without a free constant register, or where no register is live. Never right
    after a branch (it would guard the new term instead of the instruction it guarded). The
    constant register it set is left as ``program.inserted_constant``."""
    spec = program.spec
    ops = [op for op in ("add", "mul") if op in spec.value_ops]
    first = spec.constant_offset
    read = {r - first for i in effective_instructions(program) for r in sources(program[i])
            if r >= first}
    free = [c for c in range(spec.n_constants) if c not in read]
    if len(program) >= spec.max_length or not ops or not free:
        return False
    places = [i for i in range(len(program) + 1) if i == 0 or not is_branch(program[i - 1])]
    index = random.choice(places)
    live = _live_calc_after(program, index - 1)
    if not live:
        return False
    c = random.choice(free)
    values = list(spec.constants)
    values[c] = random.uniform(*constant_range)
    program.insert(index, Instruction(random.choice(ops), random.choice(live),
                                      spec.input_offset + random.randrange(spec.n_inputs),
                                      first + c))
    program.spec = dataclasses.replace(spec, constants=tuple(values))
    program.inserted_constant = c
    return True


def _mut_modify(program: Program, weights: Sequence[float], constant_sigma: float) -> None:
    """Change one effective instruction (any one if none is effective), Videau's mutInstr:
    its registers, its op or a constant, chosen with ``weights``."""
    if not program:
        return
    spec = program.spec
    effective = effective_instructions(program)
    index = random.choice(effective) if effective else random.randrange(len(program))
    ins = program[index]
    kind = random.choices(("register", "op", "constant"), weights=weights)[0]
    if kind == "register":
        if random.random() < 0.5 and not is_branch(ins):
            live = _live_calc_after(program, index)
            ins = ins._replace(dest=random.choice(live) if live else random.randrange(spec.n_calc))
        elif OPS[ins.op].arity == 1 or random.random() < 0.5:
            ins = ins._replace(a=_random_source(spec))
        else:
            ins = ins._replace(b=_random_source(spec))
        program[index] = ins
    elif kind == "op":
        if spec.branch_ops and random.random() < spec.p_branch:
            program[index] = ins._replace(op=random.choice(spec.branch_ops))
        else:
            if is_branch(ins):  # a branch's dest is a placeholder: draw a real one
                ins = ins._replace(dest=random.randrange(spec.n_calc))
            program[index] = ins._replace(op=random.choice(spec.value_ops))
    else:
        used = _used_constants(program, effective)
        if used:
            c = random.choice(used)
            values = list(spec.constants)
            values[c] += random.gauss(0.0, constant_sigma)
            program.spec = dataclasses.replace(spec, constants=tuple(values))


def mutate(
    program: Program,
    *,
    p_delete: float = 0.6,
    p_insert: float = 0.3,
    p_swap: float = 0.1,
    p_modify: float = 0.5,
    modify_weights: Sequence[float] = (0.3, 0.3, 0.4),
    constant_sigma: float = 1.0,
    exclusive: bool = False,
) -> tuple[Program]:
    """Videau's Linear GP mutation, in place (DEAP style): returns ``(program,)``.

    Deletion, insertion, swap and modification are each tried independently with their
    probabilities, in that order (``experiments/linGP.py``: 0.6, 0.3, 0.1, 0.5; deletion twice
    as likely as insertion). With ``exclusive=True`` exactly one of them is applied, chosen
    with weights proportional to the four probabilities. ``modify_weights`` are the weights of
    a register, op or constant change (``mutInstr``: 0.3, 0.3, 0.4); a constant change adds
    ``N(0, constant_sigma)``. Lengths stay within ``[spec.min_length, spec.max_length]``.
    """
    probabilities = (p_delete, p_insert, p_swap, p_modify)
    if exclusive:
        chosen = random.choices(range(4), weights=probabilities)[0]
        flags = [i == chosen for i in range(4)]
    else:
        flags = [random.random() < p for p in probabilities]
    if flags[0]:
        _mut_delete(program)
    if flags[1]:
        _mut_insert(program)
    if flags[2]:
        _mut_swap(program)
    if flags[3]:
        _mut_modify(program, modify_weights, constant_sigma)
    return (program,)


_MUTATE_OPTIONS = ("p_delete", "p_insert", "p_swap", "p_modify", "modify_weights",
                   "constant_sigma", "exclusive")


def make_toolbox(
    spec: LinearGPSpec,
    *,
    init_min_length: int = 2,
    init_max_length: int = 5,
    tournament_size: int = 5,
    **mutation,
) -> base.Toolbox:
    """A DEAP toolbox for Linear GP (mutation only: use ``cxpb=0``).

    Registers ``clone`` (``copy.deepcopy``), ``mutate`` (:func:`mutate` with ``mutation``
    keywords), ``population(n)`` (:func:`init_population`, lengths ``init_min_length`` ..
    ``init_max_length``) and ``select(individuals, k)`` (``tools.selTournament`` of size 5, as
    Videau; on a (return, complexity) fitness ties in return go to the lower complexity).
    """
    unknown = sorted(set(mutation) - set(_MUTATE_OPTIONS))
    if unknown:
        raise TypeError(f"unknown mutation option(s) {unknown}; known: {list(_MUTATE_OPTIONS)}")
    toolbox = base.Toolbox()
    toolbox.register("clone", copy.deepcopy)
    toolbox.register("mutate", mutate, **mutation)
    toolbox.register(
        "population", init_population, spec, min_length=init_min_length,
        max_length=init_max_length,
    )
    toolbox.register("select", tools.selTournament, tournsize=tournament_size)
    return toolbox


