"""Linear GP representation: the instruction set, the register layout (:class:`LinearGPSpec`),
:class:`Program` and its effective code (backward liveness, intron removal, complexity).

See :mod:`gp_torchrl.linear` for the register machine and what comes from Videau's code.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from gp_torchrl.trees.evolution import ReturnComplexityFitness

__all__ = [
    "MAX_PROGRAM_LENGTH",
    "MAX_REGISTERS",
    "MOD_EPS",
    "OPS",
    "OP_SETS",
    "POW_BASE_RANGE",
    "POW_MAX_EXPONENT",
    "REGISTER_LIMIT",
    "VIDEAU_CONSTANTS",
    "Instruction",
    "LinearGPSpec",
    "OpSpec",
    "Program",
    "check_instruction",
    "check_program",
    "complexity",
    "effective_instructions",
    "is_branch",
    "is_finite_real",
    "is_int",
    "is_real",
    "liveness",
    "make_spec",
    "remove_introns",
    "sources",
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


def sources(ins: Instruction) -> tuple[int, ...]:
    """Registers an instruction reads."""
    return (ins.a,) if OPS[ins.op].arity == 1 else (ins.a, ins.b)


def is_branch(ins: Instruction) -> bool:
    return OPS[ins.op].branch


# --- spec ---------------------------------------------------------------------------------------
def is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def is_real(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def is_finite_real(x) -> bool:
    """A real number (not a bool) that is a finite float (huge ints are not)."""
    if not (is_real(x) or isinstance(x, np.floating)):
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
        continuous: the outputs are a Box action, one raw register per action dimension (the
            actor clips them to the bounds, :class:`gp_torchrl.rl.actors.ClipAction`); never
            with ``threshold``. Evaluation is the same; it tells a saved program's kind.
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
    continuous: bool = False

    def __post_init__(self):
        for name in ("n_inputs", "n_outputs", "n_calc", "min_length", "max_length"):
            if not is_int(getattr(self, name)):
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
        if not all(is_finite_real(c) for c in constants):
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
        if not isinstance(self.continuous, bool):
            raise ValueError(f"continuous must be a bool, got {self.continuous!r:.60}")
        if self.continuous and self.threshold:
            raise ValueError("a continuous spec has raw outputs: threshold must be False")
        if not 1 <= self.min_length <= self.max_length <= MAX_PROGRAM_LENGTH:
            raise ValueError(f"need 1 <= min_length <= max_length <= {MAX_PROGRAM_LENGTH}, got "
                             f"{self.min_length}, {self.max_length}")
        for name in ("p_const", "p_branch"):
            value = getattr(self, name)
            if not is_real(value) or not 0.0 <= value <= 1.0:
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
    continuous: bool = False,
) -> LinearGPSpec:
    """Videau's defaults for a discrete action space of ``n_actions``, or, with
    ``continuous=True``, for a Box action space of ``n_actions`` dimensions (>= 1): one raw
    output register per dimension (never thresholded; the actor clips them to the bounds).

    ``n_actions`` output registers read by argmax, also for two actions (as Videau's
    ``experiments/linGP.py``: ``OUTPUT = action_space.n``); ``single_output=True`` (two actions
    only) uses one thresholded register instead (action 1 where ``r[0] > 0``). ``n_calc``
    defaults to ``max(4, n_outputs)`` (Videau's ``regCalcSize`` = 4), ``constants`` to
    1.0 .. 10.0, ``ops`` to Videau's ``"small"`` set (or ``"extended"``, ``"all"``, or names).
    """
    if continuous:
        if not is_int(n_actions) or n_actions < 1:
            raise ValueError(f"n_actions must be an int >= 1 (the Box's action dimensions), "
                             f"got {n_actions!r}")
        if single_output:
            raise ValueError("single_output (one thresholded register) is for two discrete "
                             "actions, not for a continuous spec")
    elif not is_int(n_actions) or n_actions < 2:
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
        continuous=continuous,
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
        check_instruction(ins, spec, f"instruction {i}")


def check_instruction(ins: Instruction, spec: LinearGPSpec, where: str) -> None:
    if not isinstance(ins.op, str) or ins.op not in spec.ops:
        raise ValueError(f"{where}: op {ins.op!r:.60} is not one of the spec's ops {spec.ops}")
    if not is_int(ins.dest) or not 0 <= ins.dest < spec.n_calc:
        raise ValueError(f"{where}: dest must be a calculation register index in "
                         f"[0, {spec.n_calc}), got {ins.dest!r:.60}")
    for field in ("a", "b"):
        value = getattr(ins, field)
        if not is_int(value) or not 0 <= value < spec.n_registers:
            raise ValueError(f"{where}: source {field} must be a register index in "
                             f"[0, {spec.n_registers}), got {value!r:.60}")



# --- liveness -----------------------------------------------------------------------------------
def liveness(program: Sequence[Instruction], n_outputs: int, start: int = 0):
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
        if is_branch(ins) or ins.dest not in live:
            k -= 1
            continue
        effective.append(k)
        if not (k > 0 and is_branch(program[k - 1])):
            live.discard(ins.dest)
        live.update(sources(ins))
        k -= 1
        while k >= start and is_branch(program[k]):
            effective.append(k)
            live.update(sources(program[k]))
            k -= 1
    return effective, live


def effective_instructions(program: Program) -> list[int]:
    """Indices (ascending) of the instructions that can affect an output register."""
    effective, _ = liveness(program, program.spec.n_outputs)
    return effective[::-1]


def remove_introns(program: Program) -> Program:
    """A new Program of the effective instructions only (same spec, fresh fitness); its
    outputs are those of ``program`` on every input, bit for bit."""
    return Program([program[i] for i in effective_instructions(program)], program.spec)


def complexity(program: Program) -> int:
    """Sum of op complexities (:data:`OPS`) over the effective instructions."""
    return sum(OPS[program[i].op].complexity for i in effective_instructions(program))


