"""Primitive sets: names, arities, types, semantics and complexities (docs/design.md).

The table below is the single source of truth for every primitive. The Forest's torch kernels
(``gp_torchrl.trees.forest``) and the numpy reference (``numpy_primitives``) implement exactly these
semantics; complexities follow Table 5.2 (GP-DQN) and Table 5.1 (Tree GP) of the thesis.
"""

from __future__ import annotations

import functools
import random
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from deap import gp

__all__ = [
    "DIV_EPS",
    "EXP_MAX",
    "LOG_EPS",
    "PRIMITIVES",
    "PRIMITIVE_SETS",
    "PrimitiveSpec",
    "complexity",
    "make_pset",
    "node_complexity",
    "resolve_names",
    "numpy_primitives",
]

DIV_EPS = 1e-6
"""``div(a, b)`` is ``a / b`` where ``abs(b) > DIV_EPS``, else 1.0."""
LOG_EPS = 1e-6
"""``log(a)`` is ``log(abs(a))`` where ``abs(a) > LOG_EPS``, else 0.0."""
EXP_MAX = 20.0
"""``exp(a)`` is ``exp(min(a, EXP_MAX))``."""


@dataclass(frozen=True)
class PrimitiveSpec:
    """One row of the primitive table: ``name(args) -> ret`` with its complexity."""

    name: str
    args: tuple[type, ...]
    ret: type
    complexity: int

    @property
    def arity(self) -> int:
        return len(self.args)


_F, _B = float, bool
PRIMITIVES: dict[str, PrimitiveSpec] = {
    spec.name: spec
    for spec in (
        PrimitiveSpec("add", (_F, _F), _F, 1),
        PrimitiveSpec("sub", (_F, _F), _F, 1),
        PrimitiveSpec("mul", (_F, _F), _F, 1),
        PrimitiveSpec("div", (_F, _F), _F, 2),
        PrimitiveSpec("sin", (_F,), _F, 4),
        PrimitiveSpec("dif", (_F, _F, _F), _F, 5),
        PrimitiveSpec("exp", (_F,), _F, 3),
        PrimitiveSpec("log", (_F,), _F, 3),
        PrimitiveSpec("gt", (_F, _F), _B, 4),
        PrimitiveSpec("lt", (_F, _F), _B, 4),
        PrimitiveSpec("and_", (_B, _B), _B, 4),
        PrimitiveSpec("or_", (_B, _B), _B, 4),
        PrimitiveSpec("if_then_else", (_B, _F, _F), _F, 5),
    )
}
"""Every primitive the library knows, by DEAP name."""

PRIMITIVE_SETS: dict[str, tuple[str, ...]] = {
    # Table 5.2 of the thesis: the GP-DQN default set.
    "gpdqn": ("add", "sub", "mul", "div", "sin", "dif"),
    # Videau et al. 2022, "small" and "extended" typed sets (Tree GP).
    "small": ("add", "sub", "mul", "div", "if_then_else", "gt", "and_", "or_"),
    "extended": (
        "add", "sub", "mul", "div", "if_then_else", "gt", "and_", "or_", "exp", "log", "sin",
    ),
}
"""Named primitive sets accepted by :func:`make_pset`."""

TERMINAL_COMPLEXITY = 1
"""Variables and constants (trainable floats, or the literals True/False) cost 1 each."""


# --- numpy reference semantics (used by the reference evaluator and by tests) ---------------------
def _np_div(a, b):
    a, b = np.asarray(a), np.asarray(b)
    safe = np.abs(b) > DIV_EPS
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return np.where(safe, a / np.where(safe, b, 1.0), 1.0)


def _np_log(a):
    a = np.asarray(a)
    safe = np.abs(a) > LOG_EPS
    return np.where(safe, np.log(np.where(safe, np.abs(a), 1.0)), 0.0)


def _np_exp(a):
    return np.exp(np.minimum(a, EXP_MAX))


def _np_sigmoid(a):
    # 1 / (1 + exp(-a)) without overflow warnings for very negative a.
    with np.errstate(over="ignore"):
        return 1.0 / (1.0 + np.exp(-np.asarray(a)))


def _np_dif(a, b, c):
    s = _np_sigmoid(a)
    return s * b + (1.0 - s) * c


def _as_bool(a):
    return np.asarray(a) != 0


numpy_primitives: dict[str, object] = {
    "add": np.add,
    "sub": np.subtract,
    "mul": np.multiply,
    "div": _np_div,
    "sin": np.sin,
    "dif": _np_dif,
    "exp": _np_exp,
    "log": _np_log,
    "gt": np.greater,
    "lt": np.less,
    "and_": lambda a, b: np.logical_and(_as_bool(a), _as_bool(b)),
    "or_": lambda a, b: np.logical_or(_as_bool(a), _as_bool(b)),
    "if_then_else": lambda a, b, c: np.where(_as_bool(a), b, c),
}
"""numpy implementations of the primitive semantics, keyed by name (an independent reference)."""


# --- primitive sets -----------------------------------------------------------------------------
@functools.cache
def _uniform_constant(low: float, high: float):
    """One generating function per range, so DEAP sees the same function for the same range."""
    return functools.partial(random.uniform, low, high)


def resolve_names(primitives: str | Iterable[str]) -> tuple[str, ...]:
    if isinstance(primitives, str):
        if primitives not in PRIMITIVE_SETS:
            raise ValueError(
                f"unknown primitive set {primitives!r}; known sets: {sorted(PRIMITIVE_SETS)}"
            )
        return PRIMITIVE_SETS[primitives]
    names = tuple(primitives)
    unknown = [n for n in names if n not in PRIMITIVES]
    if unknown:
        raise ValueError(f"unknown primitive(s) {unknown}; known primitives: {sorted(PRIMITIVES)}")
    if not names:
        raise ValueError("a primitive set needs at least one primitive")
    return names


def make_pset(
    n_inputs: int,
    primitives: str | Sequence[str] = "gpdqn",
    *,
    output_type: type = float,
    constant_range: tuple[float, float] = (-1.0, 1.0),
    constants: bool = True,
) -> gp.PrimitiveSetTyped:
    """Build a DEAP primitive set with the names and semantics of docs/design.md.

    Args:
        n_inputs: number of observation features; the arguments are named ``x0 .. x{n-1}``.
        primitives: a named set (``"gpdqn"``, ``"small"``, ``"extended"``) or a list of names
            from :data:`PRIMITIVES`.
        output_type: ``float`` (Q-values, argmax policies) or ``bool`` (one tree deciding
            between two actions, as Videau's Tree GP does).
        constant_range: ephemeral constants are drawn from ``U(low, high)`` (Python's
            ``random``, so ``random.seed`` makes tree generation reproducible).
        constants: add the trainable ephemeral constant ``const``.

    The set is typed (``float`` inputs); when a primitive takes a ``bool`` argument, the literals
    ``True`` and ``False`` are added as bool terminals so trees of any depth can be generated.
    The callables stored in the set are the numpy reference semantics, so ``gp.compile`` on the
    set is the independent reference evaluator (it uses ``eval``: never call it on loaded data).
    """
    if not isinstance(n_inputs, int) or isinstance(n_inputs, bool) or n_inputs < 1:
        raise ValueError(f"n_inputs must be a positive int, got {n_inputs!r}")
    if output_type not in (float, bool):
        raise ValueError(f"output_type must be float or bool, got {output_type!r}")
    low, high = (float(v) for v in constant_range)
    if not (np.isfinite(low) and np.isfinite(high) and low <= high):
        raise ValueError(f"constant_range must be finite with low <= high, got {constant_range}")
    names = resolve_names(primitives)

    pset = gp.PrimitiveSetTyped("MAIN", [float] * n_inputs, output_type, prefix="x")
    for name in names:
        spec = PRIMITIVES[name]
        pset.addPrimitive(numpy_primitives[name], list(spec.args), spec.ret, name=name)
    if constants:
        pset.addEphemeralConstant("const", _uniform_constant(low, high), float)
    needs_bool_terminals = output_type is bool or any(
        bool in PRIMITIVES[n].args for n in names
    )
    if needs_bool_terminals:
        pset.addTerminal(True, bool, name="True")
        pset.addTerminal(False, bool, name="False")
    produces = {PRIMITIVES[n].ret for n in names}
    if output_type is bool and bool not in produces:
        # Without a bool-returning primitive every bool tree is a literal: still valid, but
        # almost certainly a configuration mistake.
        raise ValueError(f"output_type=bool needs a bool primitive (gt, lt, and_, or_) in {names}")
    pset.gp_torchrl_primitives = names  # what make_pset was asked for, for export and checks
    return pset


def node_complexity(node) -> int:
    """Complexity of one DEAP node: the table's value for primitives, 1 for terminals."""
    if isinstance(node, gp.Primitive):
        try:
            return PRIMITIVES[node.name].complexity
        except KeyError:
            raise ValueError(f"unknown primitive {node.name!r}") from None
    return TERMINAL_COMPLEXITY


def complexity(individual) -> int:
    """Sum of node complexities over all trees of an individual (or over one tree)."""
    trees = [individual] if isinstance(individual, gp.PrimitiveTree) else individual
    return sum(node_complexity(node) for tree in trees for node in tree)
