"""Linear GP export: the listing (thesis Listing 5.1), sympy formulas and the JSON entry
(written, and parsed back without evaluating anything).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import sympy

from gp_torchrl.linear.program import (
    MAX_REGISTERS,
    MOD_EPS,
    OPS,
    POW_BASE_RANGE,
    POW_MAX_EXPONENT,
    Instruction,
    LinearGPSpec,
    Program,
    check_instruction,
    check_program,
    complexity,
    is_branch,
    is_finite_real,
    remove_introns,
    sources,
)
from gp_torchrl.trees.export import (
    RoundedPrinter,
    simplify_formula,
    sympy_div,
    sympy_exp,
    sympy_if,
    sympy_log,
    sympy_number,
)

__all__ = [
    "MAX_FORMULA_NODES",
    "ProgramParseError",
    "formula_size",
    "formula_strings",
    "program_body",
    "program_from_dict",
    "program_to_dict",
    "to_listing",
    "to_sympy",
]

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
    if spec.continuous:
        head = f"// outputs: {outputs} (actions: clipped to the bounds)"
    elif spec.threshold:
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
        depth = depth + 1 if is_branch(ins) else 1
    lines.append("}")
    return "\n".join(lines)


_fmod = sympy.Function("fmod")
"""C ``fmod`` (sign of the dividend) as an undefined sympy function; ``lambdify`` it with
``modules=[{"fmod": numpy.fmod}, "numpy"]``."""


def _sympy_pow(a, b):
    va, vb = sympy_number(a), sympy_number(b)
    if va is not None and vb is not None:
        ok = abs(vb) <= POW_MAX_EXPONENT and POW_BASE_RANGE[0] < abs(va) < POW_BASE_RANGE[1]
        return sympy.Float(abs(va) ** vb) if ok else sympy.Float(1.0)
    return sympy.Abs(a) ** b


def _sympy_mod(a, b):
    va, vb = sympy_number(a), sympy_number(b)
    if vb is not None and abs(vb) <= MOD_EPS:
        return sympy.Float(0.0)
    if va is not None and vb is not None:
        return sympy.Float(math.fmod(va, vb))
    return _fmod(a, b)


# The sympy forms of reference._NP_OPS: tests/test_lineargp.py::
# test_sympy_formula_evaluates_to_reference_outputs holds the formulas to reference_outputs.
_SYMPY_OPS = {
    "add": lambda a, b: a + b,
    "sub": lambda a, b: a - b,
    "mul": lambda a, b: a * b,
    "pow": _sympy_pow,
    "div": sympy_div,
    "mod": _sympy_mod,
    "sin": lambda a, b: sympy.sin(a),
    "exp": lambda a, b: sympy_exp(a),
    "log": lambda a, b: sympy_log(a),
    "ifneg": lambda a, b: sympy_if(sympy.Gt(a, b), -a, a),
    "gt": lambda a, b: sympy_if(sympy.Gt(a, b), sympy.Float(1.0), sympy.Float(0.0)),
    "lt": lambda a, b: sympy_if(sympy.Lt(a, b), sympy.Float(1.0), sympy.Float(0.0)),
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
        value = 1 + sum(size[r] for r in sources(ins))
        if is_branch(ins):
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
    start at 0. div, log, exp are written as gp_torchrl.trees.export writes them (``a/b``,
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
        if is_branch(ins):
            guard = value if guard is None else sympy.And(guard, value)
            continue
        if guard is not None:
            value = sympy_if(guard, value, registers[ins.dest])
            guard = None
        registers[ins.dest] = value
    exprs = registers[: spec.n_outputs]
    if simplify:
        exprs = [simplify_formula(e) for e in exprs]
    if spec.threshold:
        exprs = [sympy.Gt(e, 0) for e in exprs]
    return exprs


def formula_strings(program: Program, digits: int = 4) -> list[str]:
    """Readable simplified formulas, one per output register, constants rounded to ``digits``
    significant digits (e.g. ``3.013*x2 + x3``)."""
    printer = RoundedPrinter(digits)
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


_RESERVED = ("program", "listing", "complexity", "formula", "action_bounds")
_SPEC_FIELDS = tuple(f.name for f in dataclasses.fields(LinearGPSpec))
_OPTIONAL_FIELDS = ("continuous",)
"""Spec fields written only where they differ from their default (a discrete program's JSON is
the same as before they existed)."""


def program_to_dict(program: Program, *, action_bounds=None, **fields) -> dict[str, Any]:
    """JSON-ready entry: ``{**fields, "program": {spec fields..., "instructions": [[op, dest,
    a, b], ...]}, "listing": str, "complexity": int, "formula": [str per output]}``.

    ``fields`` are e.g. ``env``, ``algo``, ``return_mean``; raises ValueError if one would
    overwrite a computed key or the program is not valid (it could not be loaded back).

    A continuous program (``spec.continuous``, a Box policy) needs ``action_bounds`` (``(low,
    high)``, one bound per output): the entry gets ``"action_bounds": [[low, ...], [high,
    ...]]`` and each formula reads ``clip(<formula>, low, high)``; its ``"program"`` holds
    ``"continuous": true``. A discrete program takes none (its entry is as it always was).
    """
    from gp_torchrl.trees.export import bounds_field, clipped_formulas

    clash = sorted(set(fields) & set(_RESERVED))
    if clash:
        raise ValueError(f"fields {clash} are computed by program_to_dict")
    check_program(program)
    spec = program.spec
    if spec.continuous != (action_bounds is not None):
        raise ValueError("a continuous program's entry needs action_bounds, a discrete one's "
                         "takes none")
    formulas = formula_strings(program)
    extra: dict[str, Any] = {}
    if action_bounds is not None:
        extra["action_bounds"] = bounds_field(action_bounds, spec.n_outputs)
        formulas = clipped_formulas(formulas, extra["action_bounds"])
    return {
        **fields,
        **extra,
        "program": program_body(program),
        "listing": to_listing(program),
        "complexity": complexity(program),
        "formula": formulas,
    }


def program_body(program: Program) -> dict[str, Any]:
    """The ``"program"`` field of :func:`program_to_dict` alone (no formula: cheap)."""
    spec = program.spec
    body: dict[str, Any] = {}
    for name in _SPEC_FIELDS:
        value = getattr(spec, name)
        if name in _OPTIONAL_FIELDS and value is False:
            continue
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
    missing = sorted(expected - set(_OPTIONAL_FIELDS) - set(body))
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
        if not is_finite_real(c):
            raise _parse_error(f"program.constants[{i}]", f"must be a finite number, got {c!r:.60}")
    for i, op in enumerate(body["ops"]):
        if not isinstance(op, str) or op not in OPS:
            raise _parse_error(f"program.ops[{i}]", f"unknown op {op!r:.60}; known ops: "
                               f"{sorted(OPS)}")
    try:
        spec = LinearGPSpec(**{name: body[name] for name in _SPEC_FIELDS if name in body})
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
            check_instruction(ins, spec, where)
        except ValueError as err:
            raise ProgramParseError(str(err)) from None
        program.append(ins)
    return program


