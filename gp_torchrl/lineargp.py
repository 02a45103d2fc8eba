"""Linear GP: register-machine programs (Brameier & Banzhaf) as policies, after Videau et al. 2022.

A *program* is a list of instructions ``Instruction(op, dest, a, b)`` run in order on a register
file of floats (Videau's layout, ``GPRL/genetic_programming/linearGP.py``)::

    r = [calc 0 .. n_calc-1 | inputs x0 .. x{n-1} | constants c0 .. c{m-1}]

* calculation registers start at 0.0 and are the only ones written; the first ``n_outputs`` of
  them are the outputs (``r[0] .. r[A-1]``);
* input registers hold the raw observation, constant registers the program's constants
  (``spec.constants``); both are read-only.

Instructions (``op``: name, complexity, what ``r[dest]`` gets; ``a``/``b`` are register indices):

========  ====  =====================================================================
add       1     ``r[a] + r[b]``  (``sub``, ``mul``: ``-``, ``*``, also 1)
pow       2     ``|r[a]| ** r[b]`` if ``|r[b]| <= 10`` and ``1e-3 < |r[a]| < 1e3``, else 1.0
div       2     ``r[a] / r[b]`` if ``|r[b]| > 1e-6``, else 1.0            (docs/design.md)
mod       4     ``fmod(r[a], r[b])`` (C ``fmod``, sign of ``r[a]``) if ``|r[b]| > 1e-3``, else 0.0
sin       4     ``sin(r[a])``                                                (1 operand)
exp       4     ``exp(min(r[a], 20))``                                       (1 operand, DESIGN)
log       3     ``log(|r[a]|)`` if ``|r[a]| > 1e-6``, else 0.0               (1 operand, DESIGN)
ifneg     4     ``-r[a]`` if ``r[a] > r[b]``, else ``r[a]``   (Videau's "if neg")
gt, lt    4     ``r[a] > r[b]`` / ``r[a] < r[b]`` as 0.0 / 1.0 (not in Videau's sets)
if_gt     4     branch: run the next instruction only where ``r[a] > r[b]``  (no ``dest``)
if_lt     4     branch: run the next instruction only where ``r[a] < r[b]``  (no ``dest``)
========  ====  =====================================================================

Encoding: every instruction has all four fields and all of them are valid register indices
(``dest`` a calculation register, ``a``/``b`` any register); one-operand ops ignore ``b`` (kept,
as in Videau's code, for a later change of op) and branches ignore ``dest`` (0 when drawn;
Videau's 255 is no register).
Every result written to a register is clipped to ``[-REGISTER_LIMIT, REGISTER_LIMIT]``.
Consecutive branches are a conjunction (nested ifs); a branch with no instruction after it does
nothing. Branches make the program a per-row computation: each observation row follows its own
path, there is no data-dependent control flow across rows.

Actions: argmax over the ``A`` output registers (ties: lowest index). With ``spec.threshold``
every output is read as ``r[i] > 0`` and given as 0.0 / 1.0, so a one-register two-action spec
works with ``gp_torchrl.actors.ArgmaxAction`` (action 1 where the output is non-zero).

Complexity: sum of the op complexities over the *effective* instructions (introns removed by
the standard backward liveness analysis, Brameier & Banzhaf Algorithm 3.1).

Evaluation: :class:`ProgramBatch` runs a whole population as one torch module, one step per
instruction position (of the intron-free programs), a few vectorised torch calls per step;
:func:`reference_outputs` is an independent instruction-by-instruction numpy interpreter.

What comes from Videau's code (``GPRL/genetic_programming/linearGP.py``, ``experiments/linGP.py``
and ``conf/conf_lingp_1234.yml`` of the public copy MadhuriMapari/AIML-589-Project):

* the register layout and initial values (calculation registers 0.0, constants 1.0 .. 10.0 from
  ``np.arange(1, nb + 1)``), ``n_calc = 4`` and 10 constants, initial lengths 2 .. 5;
* the instruction set, the op sets (``"small"``: + - * / and the two branches; ``"extended"``:
  + sin exp log; ``"all"``: Videau's 12 ops), the op complexities (``opcode_complexity``);
* ``randomInstruction``: with probability ``p_const`` = 0.3 one operand is a constant register
  (never both), with probability ``p_branch`` = 0.3 a branch; the last instruction of a random
  program is never a branch; ``to_effective`` (a guarded instruction keeps its ``dest`` live);
* ``mutate``: deletion (0.6), insertion (0.3), swap (0.1) and modification (0.5), each tried
  independently in that order, as in ``linGP.mutate`` (and thesis section 5.2); deletion of a
  random instruction, insertion at a random place with ``dest`` drawn from the registers live
  there, swap of effective instructions, and ``mutInstr``'s modification of an effective
  instruction: register (0.3), op (0.3) or constant (0.4, N(0, 1) added to a constant read by
  an effective instruction; constants are per program, so they live in each program's spec);
* outputs: ``action_space.n`` output registers and argmax, also for two actions (Videau's
  one-register ``> 0`` rule is never reached for discrete Gym spaces); ``make_spec`` offers the
  thresholded single register as an option.

What was changed: div, log and exp follow docs/design.md (Videau: ``|b| > 1e-3``, ``|a| > 1e-5``,
``|a| < 32``, and 1e7 when undefined); pow's undefined value is 1.0 as div's (Videau: 1e7);
results are clipped at a fixed 1e15 (Videau: ``sqrt`` of the dtype's largest float), so float32
and float64 agree and float32 never overflows to inf; consecutive branches are AND-ed (Videau's
``np.logical_and(tmp, mask)`` discards its result, so only the first condition counts) and a
branch masks rows (Videau's batched ``execute`` skips the next instruction for every row unless
all rows pass; its policies run one observation at a time, where both agree); ``gt``/``lt`` as
0/1 registers are an addition (docs/design.md's comparisons), outside the named sets; only Python's
``random`` is used (Videau also draws from ``np.random``); a modified or inserted instruction
gets its ``dest`` from the registers live right *after* it, the ones that make it effective
(Videau: before it); a modified register operand is a constant with probability ``p_const``
(Videau's ``mutInstr`` uses its constant-mutation weight 0.4 there, a name clash); the length
is bounded by ``spec.max_length`` (Videau: unbounded).
``mutate(..., exclusive=True)`` applies exactly one of the four operators instead.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import random
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any, NamedTuple

import numpy as np
import sympy
import torch
from deap import base, tools
from omegaconf import OmegaConf
from torch import nn

from gp_torchrl.actors import make_policy_actor
from gp_torchrl.evolution import ReturnComplexityFitness, perturb_value
from gp_torchrl.export import (
    _number,
    _RoundedPrinter,
    _simplify,
    _sympy_div,
    _sympy_exp,
    _sympy_if,
    _sympy_log,
)
from gp_torchrl.primitives import DIV_EPS, EXP_MAX, LOG_EPS
from gp_torchrl.reevaluation import ReevaluatedAlgorithm

__all__ = [
    "MAX_FORMULA_NODES",
    "MAX_PROGRAM_LENGTH",
    "MAX_REGISTERS",
    "OPS",
    "OP_SETS",
    "REGISTER_LIMIT",
    "Instruction",
    "LinearGP",
    "LinearGPSpec",
    "OpSpec",
    "Program",
    "ProgramBatch",
    "ProgramParseError",
    "check_program",
    "complexity",
    "delete_effective",
    "effective_instructions",
    "formula_size",
    "formula_strings",
    "init_population",
    "insert_input_term",
    "make_spec",
    "make_toolbox",
    "mutate",
    "perturb_constants",
    "program_from_dict",
    "program_to_dict",
    "random_instruction",
    "random_program",
    "reference_outputs",
    "remove_introns",
    "to_listing",
    "to_sympy",
]

REGISTER_LIMIT = 1e15
"""Every value written to a register is clipped to ``[-REGISTER_LIMIT, REGISTER_LIMIT]``."""
MOD_EPS = 1e-3
"""``mod(a, b)`` is ``fmod(a, b)`` where ``abs(b) > MOD_EPS``, else 0.0 (Videau)."""
POW_MAX_EXPONENT = 10.0
"""``pow(a, b)`` is ``|a| ** b`` where ``abs(b) <= 10`` and ``1e-3 < |a| < 1e3`` (Videau)."""
POW_BASE_RANGE = (1e-3, 1e3)
MAX_PROGRAM_LENGTH = 10_000
"""Longest program (and largest ``spec.max_length``) accepted anywhere."""
MAX_REGISTERS = 10_000
"""Largest register file (calculation + input + constant registers) accepted anywhere."""


# --- instruction set ----------------------------------------------------------------------------
@dataclass(frozen=True)
class OpSpec:
    """One instruction kind: ``arity`` source registers read, ``branch`` if it guards the next
    instruction instead of writing ``dest``."""

    name: str
    arity: int
    complexity: int
    branch: bool = False


OPS: dict[str, OpSpec] = {
    op.name: op
    for op in (
        OpSpec("add", 2, 1),
        OpSpec("sub", 2, 1),
        OpSpec("mul", 2, 1),
        OpSpec("pow", 2, 2),
        OpSpec("div", 2, 2),
        OpSpec("mod", 2, 4),
        OpSpec("sin", 1, 4),
        OpSpec("exp", 1, 4),
        OpSpec("log", 1, 3),
        OpSpec("ifneg", 2, 4),
        OpSpec("gt", 2, 4),
        OpSpec("lt", 2, 4),
        OpSpec("if_gt", 2, 4, branch=True),
        OpSpec("if_lt", 2, 4, branch=True),
    )
}
"""Every instruction kind, by name (complexities: Videau's ``opcode_complexity``)."""

OP_SETS: dict[str, tuple[str, ...]] = {
    "small": ("add", "sub", "mul", "div", "if_gt", "if_lt"),
    "extended": ("add", "sub", "mul", "div", "sin", "exp", "log", "if_gt", "if_lt"),
    "all": (
        "add", "sub", "mul", "pow", "div", "mod", "sin", "exp", "log", "ifneg", "if_gt", "if_lt",
    ),
}
"""Videau's ``function_set`` masks of ``experiments/linGP.py``."""

VIDEAU_CONSTANTS = tuple(float(i) for i in range(1, 11))
"""Videau's constant registers: ``np.arange(1, regConstSize + 1)`` with ``regConstSize = 10``."""


class Instruction(NamedTuple):
    """``r[dest] = op(r[a], r[b])``; one-operand ops ignore ``b``, branches ignore ``dest``."""

    op: str
    dest: int
    a: int
    b: int


def _sources(ins: Instruction) -> tuple[int, ...]:
    """Registers an instruction reads."""
    return (ins.a,) if OPS[ins.op].arity == 1 else (ins.a, ins.b)


def _is_branch(ins: Instruction) -> bool:
    return OPS[ins.op].branch


# --- spec ---------------------------------------------------------------------------------------
def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_real(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _is_finite_real(x) -> bool:
    """A real number (not a bool) that is a finite float (huge ints are not)."""
    if not (_is_real(x) or isinstance(x, np.floating)):
        return False
    try:
        return math.isfinite(float(x))
    except OverflowError:
        return False


@dataclass(frozen=True)
class LinearGPSpec:
    """Register layout, instruction set and variation settings of a family of programs.

    Attributes:
        n_inputs: observation features, registers ``n_calc .. n_calc + n_inputs - 1``.
        n_outputs: output registers ``0 .. n_outputs - 1`` (the first calculation registers).
        n_calc: calculation registers ``0 .. n_calc - 1`` (start at 0.0; the only ones written).
        constants: values of the read-only constant registers, after the inputs.
        ops: instruction kinds that variation draws from (names of :data:`OPS`).
        threshold: outputs are ``r[i] > 0`` as 0.0 / 1.0 (one register for two actions).
        min_length, max_length: bounds on the number of instructions (variation keeps them).
        p_const: probability that a drawn instruction reads a constant register (one operand).
        p_branch: probability that a drawn instruction is a branch (if ``ops`` has one).

    Raises ValueError on an impossible spec. Programs of one population share everything but
    ``constants`` (constant mutation changes a program's own copy).
    """

    n_inputs: int
    n_outputs: int
    n_calc: int
    constants: tuple[float, ...] = VIDEAU_CONSTANTS
    ops: tuple[str, ...] = OP_SETS["small"]
    threshold: bool = False
    min_length: int = 1
    max_length: int = 128
    p_const: float = 0.3
    p_branch: float = 0.3

    def __post_init__(self):
        for name in ("n_inputs", "n_outputs", "n_calc", "min_length", "max_length"):
            if not _is_int(getattr(self, name)):
                raise ValueError(f"{name} must be an int, got {getattr(self, name)!r:.60}")
        if self.n_inputs < 1 or self.n_outputs < 1:
            raise ValueError(f"need n_inputs >= 1 and n_outputs >= 1, got {self.n_inputs}, "
                             f"{self.n_outputs}")
        if self.n_calc < self.n_outputs:
            raise ValueError(f"n_calc ({self.n_calc}) must be >= n_outputs ({self.n_outputs}): "
                             "the outputs are the first calculation registers")
        if isinstance(self.constants, (str, bytes)) or not isinstance(self.constants, Iterable):
            raise ValueError(f"constants must be a sequence of floats, got {self.constants!r:.60}")
        constants = tuple(self.constants)
        if not all(_is_finite_real(c) for c in constants):
            raise ValueError(f"constants must be finite real numbers, got {constants!r:.80}")
        constants = tuple(float(c) for c in constants)
        object.__setattr__(self, "constants", constants)
        if self.n_calc + self.n_inputs + len(constants) > MAX_REGISTERS:
            raise ValueError(f"more than {MAX_REGISTERS} registers")
        if isinstance(self.ops, str) or not isinstance(self.ops, Iterable):
            raise ValueError(f"ops must be a sequence of op names, got {self.ops!r:.60}")
        ops = tuple(self.ops)
        unknown = [op for op in ops if not isinstance(op, str) or op not in OPS]
        if unknown:
            raise ValueError(f"unknown op(s) {unknown!r:.80}; known ops: {sorted(OPS)}")
        if len(set(ops)) != len(ops):
            raise ValueError(f"duplicate ops in {ops}")
        if not any(not OPS[op].branch for op in ops):
            raise ValueError(f"ops {ops} need at least one non-branch op")
        object.__setattr__(self, "ops", ops)
        if not isinstance(self.threshold, bool):
            raise ValueError(f"threshold must be a bool, got {self.threshold!r:.60}")
        if not 1 <= self.min_length <= self.max_length <= MAX_PROGRAM_LENGTH:
            raise ValueError(f"need 1 <= min_length <= max_length <= {MAX_PROGRAM_LENGTH}, got "
                             f"{self.min_length}, {self.max_length}")
        for name in ("p_const", "p_branch"):
            value = getattr(self, name)
            if not _is_real(value) or not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {value!r:.60}")
            object.__setattr__(self, name, float(value))

    @property
    def n_constants(self) -> int:
        return len(self.constants)

    @property
    def n_registers(self) -> int:
        return self.n_calc + self.n_inputs + self.n_constants

    @property
    def input_offset(self) -> int:
        """Index of register ``x0``."""
        return self.n_calc

    @property
    def constant_offset(self) -> int:
        """Index of the first constant register."""
        return self.n_calc + self.n_inputs

    @property
    def value_ops(self) -> tuple[str, ...]:
        return tuple(op for op in self.ops if not OPS[op].branch)

    @property
    def branch_ops(self) -> tuple[str, ...]:
        return tuple(op for op in self.ops if OPS[op].branch)

    @property
    def layout(self) -> tuple[int, int, int, int, bool]:
        """What programs evaluated together must share: ``(n_inputs, n_outputs, n_calc,
        n_constants, threshold)``."""
        return (self.n_inputs, self.n_outputs, self.n_calc, self.n_constants, self.threshold)


def make_spec(
    n_inputs: int,
    n_actions: int,
    *,
    ops: str | Sequence[str] = "small",
    n_calc: int | None = None,
    constants: Sequence[float] = VIDEAU_CONSTANTS,
    single_output: bool = False,
    min_length: int = 1,
    max_length: int = 128,
    p_const: float = 0.3,
    p_branch: float = 0.3,
) -> LinearGPSpec:
    """Videau's defaults for a discrete action space of ``n_actions``.

    ``n_actions`` output registers read by argmax, also for two actions (as Videau's
    ``experiments/linGP.py``: ``OUTPUT = action_space.n``); ``single_output=True`` (two actions
    only) uses one thresholded register instead (action 1 where ``r[0] > 0``). ``n_calc``
    defaults to ``max(4, n_outputs)`` (Videau's ``regCalcSize`` = 4), ``constants`` to
    1.0 .. 10.0, ``ops`` to Videau's ``"small"`` set (or ``"extended"``, ``"all"``, or names).
    """
    if not _is_int(n_actions) or n_actions < 2:
        raise ValueError(f"n_actions must be an int >= 2 (a discrete action space), got "
                         f"{n_actions!r}")
    if single_output and n_actions != 2:
        raise ValueError(f"single_output needs exactly 2 actions, got {n_actions}")
    if isinstance(ops, str):
        if ops not in OP_SETS:
            raise ValueError(f"unknown op set {ops!r}; known sets: {sorted(OP_SETS)}")
        ops = OP_SETS[ops]
    n_outputs = 1 if single_output else n_actions
    return LinearGPSpec(
        n_inputs=n_inputs,
        n_outputs=n_outputs,
        n_calc=max(4, n_outputs) if n_calc is None else n_calc,
        constants=tuple(constants),
        ops=tuple(ops),
        threshold=single_output,
        min_length=min_length,
        max_length=max_length,
        p_const=p_const,
        p_branch=p_branch,
    )


# --- programs -----------------------------------------------------------------------------------
class Program(list):
    """A list of :class:`Instruction` with its spec and a :class:`ReturnComplexityFitness`.

    ``returns`` holds the episode returns of its assessment; ``phenotype`` is None (Linear GP
    trains nothing: the assessed program is the genotype). Survives ``copy.deepcopy``.
    """

    def __init__(self, instructions: Iterable[Sequence] = (), spec: LinearGPSpec | None = None):
        if not isinstance(spec, LinearGPSpec):
            raise TypeError(f"a Program needs a LinearGPSpec, got {type(spec).__name__}")
        super().__init__(Instruction(*ins) for ins in instructions)
        self.spec = spec
        self.fitness = ReturnComplexityFitness()
        self.returns: list[float] = []
        self.phenotype = None

    @property
    def complexity(self) -> int:
        """Sum of op complexities over the effective instructions."""
        return complexity(self)

    def __repr__(self) -> str:
        return f"Program({list(self)!r}, spec={self.spec!r})"


def check_program(program: Program) -> None:
    """Raise ValueError unless ``program`` is a valid program of its spec: a :class:`Program`
    of :class:`Instruction`, length within ``[min_length, max_length]``, ops of ``spec.ops``,
    ``dest`` a calculation register and ``a``/``b`` registers, all plain ints."""
    if not isinstance(program, Program) or not isinstance(program.spec, LinearGPSpec):
        raise ValueError(f"not a Program with a LinearGPSpec: {type(program).__name__}")
    spec = program.spec
    if not spec.min_length <= len(program) <= spec.max_length:
        raise ValueError(f"program of {len(program)} instructions, the spec allows "
                         f"{spec.min_length} .. {spec.max_length}")
    for i, ins in enumerate(program):
        if not isinstance(ins, Instruction):
            raise ValueError(f"instruction {i} is a {type(ins).__name__}, not an Instruction")
        _check_instruction(ins, spec, f"instruction {i}")


def _check_instruction(ins: Instruction, spec: LinearGPSpec, where: str) -> None:
    if not isinstance(ins.op, str) or ins.op not in spec.ops:
        raise ValueError(f"{where}: op {ins.op!r:.60} is not one of the spec's ops {spec.ops}")
    if not _is_int(ins.dest) or not 0 <= ins.dest < spec.n_calc:
        raise ValueError(f"{where}: dest must be a calculation register index in "
                         f"[0, {spec.n_calc}), got {ins.dest!r:.60}")
    for field in ("a", "b"):
        value = getattr(ins, field)
        if not _is_int(value) or not 0 <= value < spec.n_registers:
            raise ValueError(f"{where}: source {field} must be a register index in "
                             f"[0, {spec.n_registers}), got {value!r:.60}")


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
    if not (_is_int(min_length) and _is_int(max_length)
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


# --- liveness -----------------------------------------------------------------------------------
def _liveness(program: Sequence[Instruction], n_outputs: int, start: int = 0):
    """Backward liveness over ``program[start:]`` (Brameier & Banzhaf, Algorithm 3.1).

    Returns ``(effective, live)``: the indices (>= start, descending) of the instructions that
    can affect an output register, and the registers live just before ``program[start]``.
    A non-branch instruction is effective if its ``dest`` is live; it then kills ``dest``
    (unless a branch guards it: where the branch fails the old value survives) and makes its
    sources live. The branches right before an effective instruction are effective too and
    make their sources live; any other branch is an intron.
    """
    live = set(range(n_outputs))
    effective: list[int] = []
    k = len(program) - 1
    while k >= start:
        ins = program[k]
        if _is_branch(ins) or ins.dest not in live:
            k -= 1
            continue
        effective.append(k)
        if not (k > 0 and _is_branch(program[k - 1])):
            live.discard(ins.dest)
        live.update(_sources(ins))
        k -= 1
        while k >= start and _is_branch(program[k]):
            effective.append(k)
            live.update(_sources(program[k]))
            k -= 1
    return effective, live


def effective_instructions(program: Program) -> list[int]:
    """Indices (ascending) of the instructions that can affect an output register."""
    effective, _ = _liveness(program, program.spec.n_outputs)
    return effective[::-1]


def remove_introns(program: Program) -> Program:
    """A new Program of the effective instructions only (same spec, fresh fitness); its
    outputs are those of ``program`` on every input, bit for bit."""
    return Program([program[i] for i in effective_instructions(program)], program.spec)


def complexity(program: Program) -> int:
    """Sum of op complexities (:data:`OPS`) over the effective instructions."""
    return sum(OPS[program[i].op].complexity for i in effective_instructions(program))


# --- mutation -----------------------------------------------------------------------------------
def _live_calc_after(program: Program, index: int) -> list[int]:
    """Calculation registers live right after instruction ``index`` (sorted)."""
    _, live = _liveness(program, program.spec.n_outputs, start=index + 1)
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
    if not _is_branch(ins):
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
        const = [r for r in _sources(program[i]) if r >= first]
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
    place: the Linear GP counterpart of :func:`gp_torchrl.evolution.insert_linear`, a shifted or
    scaled input as a new term. ``d`` is drawn from the calculation registers live there (so the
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
    read = {r - first for i in effective_instructions(program) for r in _sources(program[i])
            if r >= first}
    free = [c for c in range(spec.n_constants) if c not in read]
    if len(program) >= spec.max_length or not ops or not free:
        return False
    places = [i for i in range(len(program) + 1) if i == 0 or not _is_branch(program[i - 1])]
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
        if random.random() < 0.5 and not _is_branch(ins):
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
            if _is_branch(ins):  # a branch's dest is a placeholder: draw a real one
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


# --- reference interpreter (numpy) --------------------------------------------------------------
def _np_pow(a, b):
    aa = np.abs(a)
    ok = (np.abs(b) <= POW_MAX_EXPONENT) & (aa > POW_BASE_RANGE[0]) & (aa < POW_BASE_RANGE[1])
    with np.errstate(all="ignore"):
        return np.where(ok, np.power(np.where(ok, aa, 1.0), np.where(ok, b, 0.0)), 1.0)


def _np_div(a, b):
    ok = np.abs(b) > DIV_EPS
    return np.where(ok, a / np.where(ok, b, 1.0), 1.0)


def _np_mod(a, b):
    ok = np.abs(b) > MOD_EPS
    return np.where(ok, np.fmod(a, np.where(ok, b, 1.0)), 0.0)


def _np_log(a):
    ok = np.abs(a) > LOG_EPS
    return np.where(ok, np.log(np.where(ok, np.abs(a), 1.0)), 0.0)


_NP_OPS = {
    "add": lambda a, b: a + b,
    "sub": lambda a, b: a - b,
    "mul": lambda a, b: a * b,
    "pow": _np_pow,
    "div": _np_div,
    "mod": _np_mod,
    "sin": lambda a, b: np.sin(a),
    "exp": lambda a, b: np.exp(np.minimum(a, EXP_MAX)),
    "log": lambda a, b: _np_log(a),
    "ifneg": lambda a, b: np.where(a > b, -a, a),
    "gt": lambda a, b: (a > b).astype(a.dtype),
    "lt": lambda a, b: (a < b).astype(a.dtype),
    "if_gt": lambda a, b: a > b,
    "if_lt": lambda a, b: a < b,
}


def reference_outputs(program: Program, obs: np.ndarray, *, dtype=np.float64) -> np.ndarray:
    """Outputs ``[B, A]`` of ``program`` on observations ``obs [B, n_inputs]``, by a plain
    interpreter running every instruction in order (introns included), in ``dtype`` (float64
    by default; float32 only to measure rounding in tests)."""
    spec = program.spec
    obs = np.asarray(obs, dtype=dtype)
    if obs.ndim != 2 or obs.shape[1] != spec.n_inputs:
        raise ValueError(f"obs must be [B, {spec.n_inputs}], got shape {obs.shape}")
    registers = np.zeros((spec.n_registers, obs.shape[0]), dtype=dtype)
    registers[spec.input_offset:spec.constant_offset] = obs.T
    registers[spec.constant_offset:] = np.asarray(spec.constants, dtype=dtype)[:, None]
    guard = None  # rows where the pending branches hold (None: no pending branch)
    for ins in program:
        a, b = registers[ins.a], registers[ins.b]
        if _is_branch(ins):
            holds = _NP_OPS[ins.op](a, b)
            guard = holds if guard is None else guard & holds
            continue
        with np.errstate(all="ignore"):
            value = _NP_OPS[ins.op](a, b)
        value = np.clip(value, -REGISTER_LIMIT, REGISTER_LIMIT)
        if guard is not None:
            value = np.where(guard, value, registers[ins.dest])
        registers[ins.dest] = value
        guard = None
    out = registers[: spec.n_outputs].T.copy()
    if spec.threshold:
        out = (out > 0).astype(dtype)
    return out


# --- batched torch evaluation -------------------------------------------------------------------
def _t_pow(a, b):
    aa = a.abs()
    ok = (b.abs() <= POW_MAX_EXPONENT) & (aa > POW_BASE_RANGE[0]) & (aa < POW_BASE_RANGE[1])
    return torch.where(ok, aa.pow(b), 1.0)


def _t_div(a, b):
    return (a / b).masked_fill_(b.abs() <= DIV_EPS, 1.0)


def _t_mod(a, b):
    return torch.fmod(a, b).masked_fill_(b.abs() <= MOD_EPS, 0.0)


def _t_log(a):
    aa = a.abs()
    return aa.log().masked_fill_(aa <= LOG_EPS, 0.0)


# Each kernel returns a new tensor (never a view of its arguments): results are clipped in place.
_TORCH_OPS = {
    "add": torch.add,
    "sub": torch.sub,
    "mul": torch.mul,
    "pow": _t_pow,
    "div": _t_div,
    "mod": _t_mod,
    "sin": lambda a, b: torch.sin(a),
    "exp": lambda a, b: torch.exp(a.clamp(max=EXP_MAX)),
    "log": lambda a, b: _t_log(a),
    "ifneg": lambda a, b: torch.where(a > b, -a, a),
    "gt": lambda a, b: (a > b).to(a.dtype),  # lt and the branches are compiled to a > b
}
_BOUNDED_OPS = frozenset({"sin", "exp", "log", "gt", "lt"})  # results never need clipping
NATIVE_LGP_OPS = ("add", "sub", "mul", "div", "gt", "lt", "ifneg", "if_gt", "if_lt")
"""The ops of :meth:`ProgramBatch.numpy_forward` (C++; the order of its ``LgpOp`` codes)."""
_SWAPPED = {"lt": "gt", "if_lt": "if_gt"}  # a < b is b > a: one comparison kernel for both


@dataclass
class _Step:
    """One instruction position of the intron-free programs, for all programs that have one.

    ``m`` rows: the value instructions sorted by op (``segments``: op, start, end), then the
    branches (all compiled to ``a > b``: first those starting a chain, then those continuing
    one). ``gather`` holds flat register indices (``k * n_registers + r``): operand ``a`` of
    every row, operand ``b`` of every row, then (if a value row is guarded) the old value of
    every value row's ``dest``.
    """

    gather: torch.Tensor  # [2 m (+ n_value)]
    m: int
    n_value: int
    n_fresh: int  # branch rows that start a chain (the rest continue one)
    segments: list[tuple[str, int, int]]
    clip: bool
    dest: torch.Tensor  # [n_value]
    guard_k: torch.Tensor | None  # [n_value] guard row of each value row (K: always true)
    fresh_k: torch.Tensor | None  # programs of the chain-starting branch rows
    chain_k: torch.Tensor | None  # programs of the chain-continuing branch rows

    def apply(self, fn) -> _Step:
        return dataclasses.replace(
            self,
            **{
                f.name: fn(getattr(self, f.name))
                for f in dataclasses.fields(self)
                if isinstance(getattr(self, f.name), torch.Tensor)
            },
        )


def _segments(ops: list[str]) -> list[tuple[str, int, int]]:
    """Runs of equal ops in a sorted op list, as ``(op, start, end)`` row ranges."""
    segments = []
    start = 0
    for i in range(1, len(ops) + 1):
        if i == len(ops) or ops[i] != ops[start]:
            segments.append((ops[start], start, i))
            start = i
    return segments


def _compile_step(programs: Sequence[Program], pos: int, n_registers: int, device) -> _Step:
    """The :class:`_Step` of instruction position ``pos``."""
    op_order = {name: i for i, name in enumerate(OPS)}
    values, fresh, chained = [], [], []
    for k, prog in enumerate(programs):
        if pos >= len(prog):
            continue
        ins = prog[pos]
        if ins.op in _SWAPPED:
            ins = ins._replace(op=_SWAPPED[ins.op], a=ins.b, b=ins.a)
        after_branch = pos > 0 and _is_branch(prog[pos - 1])
        if not _is_branch(ins):
            values.append((op_order[ins.op], k, ins, after_branch))
        else:
            (chained if after_branch else fresh).append((0, k, ins, after_branch))
    values.sort(key=lambda row: row[:2])
    rows = values + fresh + chained
    base = [k * n_registers for _, k, _, _ in rows]
    gather = [off + ins.a for off, (_, _, ins, _) in zip(base, rows, strict=True)]
    gather += [off + _sources(ins)[-1] for off, (_, _, ins, _) in zip(base, rows, strict=True)]
    dest = [k * n_registers + ins.dest for _, k, ins, _ in values]
    guarded = any(g for *_, g in values)
    if guarded:
        gather += dest
    as_index = partial(torch.tensor, dtype=torch.long, device=device)
    value_ops = [ins.op for _, _, ins, _ in values]
    return _Step(
        gather=as_index(gather),
        m=len(rows),
        n_value=len(values),
        n_fresh=len(fresh),
        segments=_segments(value_ops),
        clip=any(op not in _BOUNDED_OPS for op in value_ops),
        dest=as_index(dest),
        guard_k=(as_index([k if g else len(programs) for _, k, _, g in values])
                 if guarded else None),
        fresh_k=as_index([k for _, k, _, _ in fresh]) if fresh else None,
        chain_k=as_index([k for _, k, _, _ in chained]) if chained else None,
    )


class ProgramBatch(nn.Module):
    """K Linear GP programs evaluated together as one torch module (no trainable parameters).

    Args:
        programs: K programs whose specs share ``layout`` (inputs, outputs, calculation and
            constant register counts, threshold); their constants may differ.
        device, dtype: where and in which floating dtype registers live (float32 default).

    The programs are compiled without their introns. Step ``p`` runs instruction ``p`` of every
    program at once (programs shorter than ``p + 1`` take no part: they are padded with
    no-ops) on the flat register file ``[K * n_registers, B]``: one gather of all operands (and
    of the old values where a branch guards the write), one call per op present at that
    position (a few for the protected ops), one clip, one ``torch.where`` if a write is guarded,
    one scatter of the results; branch rows compare (``a < b`` is compiled as ``b > a``) into a
    guard ``[K + 1, B]`` (row K always true, the guard of unguarded writes). There is no Python
    loop over programs or rows. No autograd is needed (nothing is trainable).

    Forward maps observations ``[K, *batch, n_inputs]`` (each program its own) or
    ``[B, n_inputs]`` (shared by all) to outputs ``[K, *batch, A]`` (``[K, B, A]``),
    ``A = spec.n_outputs``; thresholded specs give 0.0 / 1.0.
    """

    def __init__(
        self,
        programs: Sequence[Program],
        device: torch.device | str | None = "cpu",
        dtype: torch.dtype = torch.float32,
    ):
        super().__init__()
        if not dtype.is_floating_point:
            raise ValueError(f"dtype must be a floating dtype, got {dtype}")
        self.programs = list(programs)
        if not self.programs:
            raise ValueError("ProgramBatch needs at least one program")
        for k, prog in enumerate(self.programs):
            if not isinstance(prog, Program):
                raise TypeError(f"program {k} is a {type(prog).__name__}, not a Program")
            if prog.spec.layout != self.programs[0].spec.layout:
                raise ValueError(f"program {k} has layout {prog.spec.layout}, program 0 has "
                                 f"{self.programs[0].spec.layout} (n_inputs, n_outputs, "
                                 "n_calc, n_constants, threshold)")
            any_op = dataclasses.replace(prog.spec, ops=tuple(OPS))  # any known op runs
            for i, ins in enumerate(prog):
                _check_instruction(ins, any_op, f"program {k} instruction {i}")
        spec = self.programs[0].spec
        self.n_inputs, self.n_outputs, self.n_calc = spec.n_inputs, spec.n_outputs, spec.n_calc
        self.n_registers, self.threshold = spec.n_registers, spec.threshold
        self.effective = [remove_introns(p) for p in self.programs]
        # exact values, so that a dtype move (e.g. float32 -> float64) loses nothing
        exact = np.array([p.spec.constants for p in self.programs], dtype=np.float64)
        self._exact_constants = exact.reshape(len(self.programs), spec.n_constants)
        self.register_buffer(
            "constants", torch.as_tensor(self._exact_constants, dtype=dtype, device=device)
        )
        length = max(len(p) for p in self.effective)
        device = self.constants.device
        self._steps = [_compile_step(self.effective, pos, self.n_registers, device)
                       for pos in range(length)]
        self._has_branches = any(step.m > step.n_value for step in self._steps)

    @property
    def n_programs(self) -> int:
        return len(self.programs)

    @property
    def n_steps(self) -> int:
        """Instruction positions evaluated: the longest intron-free program."""
        return len(self._steps)

    def _apply(self, fn, recurse=True):
        super()._apply(fn, recurse)
        self._steps = [step.apply(fn) for step in self._steps]
        self.constants = torch.as_tensor(self._exact_constants, dtype=self.constants.dtype,
                                         device=self.constants.device)
        return self

    def extra_repr(self) -> str:
        return (f"programs={self.n_programs}, inputs={self.n_inputs}, outputs={self.n_outputs}, "
                f"steps={self.n_steps}, threshold={self.threshold}")

    def numpy_forward(self, rows: int):
        """The programs as a compiled (C++) interpreter of numpy observations ``[K * rows,
        n_inputs]`` (row ``k * rows + j``: program k's row j) returning ``[K, rows, A]`` numpy
        outputs, the values :meth:`forward` gives, bit for bit; or None where it cannot: an
        instruction outside :data:`NATIVE_LGP_OPS` (whose IEEE results are exact: sin, exp, log,
        pow and mod are left to torch), a CUDA batch, or the compiled evaluator unavailable
        (see :mod:`gp_torchrl._native`). For narrow calls in a loop (an assessment's steps): the
        output array is reused by the next call."""
        from gp_torchrl import native as _native

        constants = self.constants
        ops = {ins.op for program in self.effective for ins in program}
        if (not constants.is_cpu or constants.dtype not in (torch.float32, torch.float64)
                or not ops <= set(NATIVE_LGP_OPS) or not _native.enabled()):
            return None
        module = _native.load()
        if module is None:
            return None
        code = np.array([(NATIVE_LGP_OPS.index(ins.op), ins.dest, ins.a, _sources(ins)[-1])
                         for program in self.effective for ins in program],
                        dtype=np.int32).reshape(-1, 4)
        start = np.cumsum([0] + [len(p) for p in self.effective]).astype(np.int32)
        dtype = np.float64 if constants.dtype is torch.float64 else np.float32
        values = np.ascontiguousarray(constants.numpy(), dtype=dtype)
        out = np.empty((self.n_programs, rows, self.n_outputs), dtype=dtype)
        shape = (self.n_programs * rows, self.n_inputs)
        fixed = (dtype is np.float64, code.ctypes.data, start.ctypes.data, self.n_programs,
                 self.n_registers, self.n_calc, self.n_inputs, self.n_outputs, rows,
                 bool(self.threshold), values.ctypes.data)
        out_ptr, obs_ptr = out.ctypes.data, _native.DataPointer()

        def forward(observation: np.ndarray) -> np.ndarray:
            observation = np.ascontiguousarray(observation, dtype=dtype)
            if observation.shape != shape:
                raise ValueError(f"expected observations of shape {shape}, got "
                                 f"{observation.shape}")
            module.evaluate_lgp(*fixed, obs_ptr(observation), out_ptr, DIV_EPS, REGISTER_LIMIT)
            return out

        forward.arrays = (code, start, values)  # (kept alive with the function)
        return forward

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        """``[K, *batch, n_inputs]`` or ``[B, n_inputs]`` observations -> ``[K, *batch, A]``."""
        K, n_in, n_calc = self.n_programs, self.n_inputs, self.n_calc
        if observation.shape[-1:] != (n_in,) or observation.dim() < 2:
            raise ValueError(f"observations must be [B, {n_in}] or [K, *batch, {n_in}], got "
                             f"shape {tuple(observation.shape)}")
        if observation.dim() > 2 and observation.shape[0] != K:
            raise ValueError(f"observations of shape {tuple(observation.shape)}: the leading "
                             f"dim must be the {K} programs (or pass [B, {n_in}] to share them)")
        observation = observation.to(self.constants.dtype)
        if observation.dim() == 2:
            batch = observation.shape[:1]
            inputs = observation.t()  # [n_in, B], broadcast over K
        else:
            batch = observation.shape[1:-1]
            inputs = observation.reshape(K, -1, n_in).transpose(1, 2)  # [K, n_in, B]
        width = inputs.shape[-1]
        # calculation registers 0, then the inputs, then the constants: [K, n_registers, B]
        registers = torch.cat(
            [self.constants.new_zeros(()).expand(K, n_calc, width),
             inputs.expand(K, n_in, width),
             self.constants.unsqueeze(-1).expand(-1, -1, width)],
            dim=1,
        )
        flat = registers.view(K * self.n_registers, width)
        # guard[k]: rows where program k's pending branches hold; row K is always true
        guard = (torch.ones(K + 1, width, dtype=torch.bool, device=flat.device)
                 if self._has_branches else None)
        for step in self._steps:
            m, n_value = step.m, step.n_value
            operands = flat.index_select(0, step.gather)
            a, b = operands[:m], operands[m:2 * m]
            if n_value:
                parts = [_TORCH_OPS[op](a[s:e], b[s:e]) for op, s, e in step.segments]
                value = parts[0] if len(parts) == 1 else torch.cat(parts)
                if step.clip:
                    value.clamp_(-REGISTER_LIMIT, REGISTER_LIMIT)
                if step.guard_k is not None:
                    holds = guard.index_select(0, step.guard_k)
                    value = torch.where(holds, value, operands[2 * m:])
                flat.index_copy_(0, step.dest, value)
            if m > n_value:
                holds = torch.gt(a[n_value:], b[n_value:])
                n_fresh = step.n_fresh
                if step.fresh_k is not None:
                    guard.index_copy_(0, step.fresh_k, holds[:n_fresh])
                if step.chain_k is not None:
                    chain = guard.index_select(0, step.chain_k) & holds[n_fresh:]
                    guard.index_copy_(0, step.chain_k, chain)
        out = registers[:, : self.n_outputs].transpose(1, 2)  # [K, width, A]
        if self.threshold:
            out = (out > 0).to(registers.dtype)
        return out.reshape(K, *batch, self.n_outputs)


# --- export: listing and sympy ------------------------------------------------------------------
_INFIX = {"add": "+", "sub": "-", "mul": "*", "pow": "^", "div": "/", "mod": "%", "gt": ">",
          "lt": "<", "if_gt": ">", "if_lt": "<"}


def _instruction_text(ins: Instruction) -> str:
    r = "r[{}]".format
    if OPS[ins.op].branch:
        return f"if ({r(ins.a)} {_INFIX[ins.op]} {r(ins.b)})"
    if ins.op in _INFIX:
        return f"{r(ins.dest)} = {r(ins.a)} {_INFIX[ins.op]} {r(ins.b)}"
    if ins.op == "ifneg":
        return f"{r(ins.dest)} = {r(ins.a)} > {r(ins.b)} ? -{r(ins.a)} : {r(ins.a)}"
    return f"{r(ins.dest)} = {ins.op}({r(ins.a)})"


def to_listing(program: Program) -> str:
    """The effective instructions in the style of the thesis' Listing 5.1: a comment naming the
    outputs, the initial register file, then the body; a branch indents what it guards."""
    spec = program.spec
    outputs = ", ".join(f"r[{i}]" for i in range(spec.n_outputs))
    if spec.threshold:
        head = f"// output: {outputs} > 0 (action 1 where true)"
    elif spec.n_outputs == 1:
        head = f"// output: {outputs}"
    else:
        head = f"// outputs: {outputs} (action: argmax)"
    registers = (["0.0"] * spec.n_calc + [f"x{i}" for i in range(spec.n_inputs)]
                 + [repr(c) for c in spec.constants])
    lines = [head, "r = {" + ", ".join(registers) + "}", "void individual(r){"]
    depth = 1
    for ins in remove_introns(program):
        lines.append("    " * depth + _instruction_text(ins))
        depth = depth + 1 if _is_branch(ins) else 1
    lines.append("}")
    return "\n".join(lines)


_fmod = sympy.Function("fmod")
"""C ``fmod`` (sign of the dividend) as an undefined sympy function; ``lambdify`` it with
``modules=[{"fmod": numpy.fmod}, "numpy"]``."""


def _sympy_pow(a, b):
    va, vb = _number(a), _number(b)
    if va is not None and vb is not None:
        ok = abs(vb) <= POW_MAX_EXPONENT and POW_BASE_RANGE[0] < abs(va) < POW_BASE_RANGE[1]
        return sympy.Float(abs(va) ** vb) if ok else sympy.Float(1.0)
    return sympy.Abs(a) ** b


def _sympy_mod(a, b):
    va, vb = _number(a), _number(b)
    if vb is not None and abs(vb) <= MOD_EPS:
        return sympy.Float(0.0)
    if va is not None and vb is not None:
        return sympy.Float(math.fmod(va, vb))
    return _fmod(a, b)


_SYMPY_OPS = {
    "add": lambda a, b: a + b,
    "sub": lambda a, b: a - b,
    "mul": lambda a, b: a * b,
    "pow": _sympy_pow,
    "div": _sympy_div,
    "mod": _sympy_mod,
    "sin": lambda a, b: sympy.sin(a),
    "exp": lambda a, b: _sympy_exp(a),
    "log": lambda a, b: _sympy_log(a),
    "ifneg": lambda a, b: _sympy_if(sympy.Gt(a, b), -a, a),
    "gt": lambda a, b: _sympy_if(sympy.Gt(a, b), sympy.Float(1.0), sympy.Float(0.0)),
    "lt": lambda a, b: _sympy_if(sympy.Lt(a, b), sympy.Float(1.0), sympy.Float(0.0)),
    "if_gt": sympy.Gt,
    "if_lt": sympy.Lt,
}


MAX_FORMULA_NODES = 400
"""Largest formula (in tree nodes, see :func:`formula_size`) that :func:`to_sympy` builds."""


def formula_size(program: Program) -> int:
    """Node count of the largest output formula written as a tree without sharing (an upper
    bound of what sympy builds; a guarded write counts its condition and both values)."""
    spec = program.spec
    size = [1] * spec.n_registers
    guard = 0
    for ins in remove_introns(program):
        value = 1 + sum(size[r] for r in _sources(ins))
        if _is_branch(ins):
            guard += value
            continue
        if guard:
            value += guard + size[ins.dest]
            guard = 0
        size[ins.dest] = value
    return max(size[: spec.n_outputs])


def to_sympy(program: Program, *, simplify: bool = True) -> list:
    """One sympy expression per output register, by symbolic execution of the effective
    instructions.

    Inputs are ``sympy.Symbol("x0") ..``, constants ``sympy.Float``, calculation registers
    start at 0. div, log, exp are written as gp_torchrl.export writes them (``a/b``,
    ``log(Abs(a))``, ``exp(a)``; protections applied where the argument is a number, not shown
    otherwise), ``pow`` as ``Abs(a)**b`` and ``mod`` as ``fmod(a, b)`` likewise; ``ifneg`` and
    ``gt``/``lt`` are ``Piecewise``; a guarded instruction gives ``Piecewise((new, conditions),
    (old, True))``. The register clip at 1e15 is not shown. Thresholded outputs are ``expr > 0``.
    Raises ValueError if :func:`formula_size` exceeds :data:`MAX_FORMULA_NODES` (nested
    branches double the formula each time: sympy would take minutes); sympy itself may raise
    (e.g. TypeError) on large nested formulas. :func:`formula_strings` never raises.
    """
    spec = program.spec
    size = formula_size(program)
    if size > MAX_FORMULA_NODES:
        raise ValueError(f"formula of {size} nodes (more than {MAX_FORMULA_NODES})")
    registers: list = [sympy.Integer(0)] * spec.n_calc
    registers += [sympy.Symbol(f"x{i}") for i in range(spec.n_inputs)]
    registers += [sympy.Float(c) for c in spec.constants]
    guard = None
    for ins in remove_introns(program):
        value = _SYMPY_OPS[ins.op](registers[ins.a], registers[ins.b])
        if _is_branch(ins):
            guard = value if guard is None else sympy.And(guard, value)
            continue
        if guard is not None:
            value = _sympy_if(guard, value, registers[ins.dest])
            guard = None
        registers[ins.dest] = value
    exprs = registers[: spec.n_outputs]
    if simplify:
        exprs = [_simplify(e) for e in exprs]
    if spec.threshold:
        exprs = [sympy.Gt(e, 0) for e in exprs]
    return exprs


def formula_strings(program: Program, digits: int = 4) -> list[str]:
    """Readable simplified formulas, one per output register, constants rounded to ``digits``
    significant digits (e.g. ``3.013*x2 + x3``)."""
    printer = _RoundedPrinter(digits)
    try:
        return [printer.doprint(e) for e in to_sympy(program)]
    except (RecursionError, TypeError, ValueError, ZeroDivisionError) as err:
        # sympy pathologies on deeply nested Piecewise formulas (recursion; folding a division
        # into a branch that is 0 gives zoo, which sympy then refuses to compare): the listing
        # remains the exact description
        reason = str(err) if isinstance(err, ValueError) else f"sympy {type(err).__name__}"
        return [f"(no formula: {reason}; see the listing)"] * program.spec.n_outputs


# --- JSON ---------------------------------------------------------------------------------------
class ProgramParseError(ValueError):
    """A stored program entry that is not a valid Linear GP program."""


_RESERVED = ("program", "listing", "complexity", "formula")
_SPEC_FIELDS = tuple(f.name for f in dataclasses.fields(LinearGPSpec))


def program_to_dict(program: Program, **fields) -> dict[str, Any]:
    """JSON-ready entry: ``{**fields, "program": {spec fields..., "instructions": [[op, dest,
    a, b], ...]}, "listing": str, "complexity": int, "formula": [str per output]}``.

    ``fields`` are e.g. ``env``, ``algo``, ``return_mean``; raises ValueError if one would
    overwrite a computed key or the program is not valid (it could not be loaded back).
    """
    clash = sorted(set(fields) & set(_RESERVED))
    if clash:
        raise ValueError(f"fields {clash} are computed by program_to_dict")
    check_program(program)
    return {
        **fields,
        "program": program_body(program),
        "listing": to_listing(program),
        "complexity": complexity(program),
        "formula": formula_strings(program),
    }


def program_body(program: Program) -> dict[str, Any]:
    """The ``"program"`` field of :func:`program_to_dict` alone (no formula: cheap)."""
    spec = program.spec
    body: dict[str, Any] = {}
    for name in _SPEC_FIELDS:
        value = getattr(spec, name)
        body[name] = list(value) if isinstance(value, tuple) else value
    body["instructions"] = [[ins.op, ins.dest, ins.a, ins.b] for ins in program]
    return body


def _parse_error(where: str, message: str) -> ProgramParseError:
    return ProgramParseError(f"{where}: {message}")


def program_from_dict(entry: Mapping[str, Any]) -> Program:
    """Parse and validate the ``"program"`` of a stored entry (see :func:`program_to_dict`).

    Everything is checked, nothing evaluated: ``entry`` must be a dict whose ``"program"`` is a
    dict with exactly the spec fields and ``"instructions"``; ints must be JSON integers (not
    bools, floats or strings), constants finite numbers, ops known and in the spec's ``ops``,
    ``dest`` a calculation register, sources registers, the length within the spec's bounds.
    The other keys of ``entry`` are ignored. Raises :class:`ProgramParseError` with a one-line
    message naming the offending field.
    """
    if not isinstance(entry, Mapping):
        raise ProgramParseError(f"an entry must be a JSON object, got {type(entry).__name__}")
    body = entry.get("program")
    if not isinstance(body, Mapping):
        raise ProgramParseError(f"'program' must be a JSON object, got {type(body).__name__}")
    expected = set(_SPEC_FIELDS) | {"instructions"}
    missing = sorted(expected - set(body))
    unknown = sorted(str(k)[:40] for k in set(body) - expected)
    if missing:
        raise ProgramParseError(f"program: missing field(s) {missing}")
    if unknown:
        raise ProgramParseError(f"program: unknown field(s) {unknown}")
    for name in ("constants", "ops", "instructions"):
        if not isinstance(body[name], list):
            raise _parse_error(f"program.{name}", f"must be a list, got "
                               f"{type(body[name]).__name__}")
    if len(body["constants"]) > MAX_REGISTERS:
        raise _parse_error("program.constants", f"more than {MAX_REGISTERS} constants")
    if len(body["ops"]) > len(OPS):
        raise _parse_error("program.ops", f"more than the {len(OPS)} known ops")
    for i, c in enumerate(body["constants"]):
        if not _is_finite_real(c):
            raise _parse_error(f"program.constants[{i}]", f"must be a finite number, got {c!r:.60}")
    for i, op in enumerate(body["ops"]):
        if not isinstance(op, str) or op not in OPS:
            raise _parse_error(f"program.ops[{i}]", f"unknown op {op!r:.60}; known ops: "
                               f"{sorted(OPS)}")
    try:
        spec = LinearGPSpec(**{name: body[name] for name in _SPEC_FIELDS})
    except ValueError as err:
        raise _parse_error("program", str(err)) from None
    instructions = body["instructions"]
    if not spec.min_length <= len(instructions) <= spec.max_length:
        raise _parse_error("program.instructions", f"{len(instructions)} instructions, the spec "
                           f"allows {spec.min_length} .. {spec.max_length}")
    program = Program((), spec)
    for i, raw in enumerate(instructions):
        where = f"program.instructions[{i}]"
        if not isinstance(raw, list) or len(raw) != 4:
            raise _parse_error(where, f"must be a list [op, dest, a, b], got {raw!r:.60}")
        ins = Instruction(*raw)
        try:
            _check_instruction(ins, spec, where)
        except ValueError as err:
            raise ProgramParseError(str(err)) from None
        program.append(ins)
    return program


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
