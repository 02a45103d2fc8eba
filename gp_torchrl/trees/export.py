"""Export of individuals: prefix strings, a safe parser, sympy formulas and JSON files.

An *individual* is a list of ``deap.gp.PrimitiveTree`` (one tree per output); a *tree* is one
``gp.PrimitiveTree``. Trees are written in DEAP's prefix syntax with the constants inlined as
Python float literals, e.g. ``add(mul(x2, 3.0125), x3)``; :func:`parse_tree` reads that syntax
back with its own tokenizer and recursive-descent parser. Nothing loaded is ever evaluated: no
``eval``/``exec``, no ``gp.compile``, no ``PrimitiveTree.from_string``.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import sympy
from deap import gp
from sympy.printing.str import StrPrinter

from gp_torchrl.trees.primitives import DIV_EPS, EXP_MAX, LOG_EPS, complexity

__all__ = [
    "MAX_DEPTH",
    "MAX_NODES",
    "MAX_TEXT_LENGTH",
    "RoundedPrinter",
    "TreeParseError",
    "bounds_field",
    "clipped_formulas",
    "formula_strings",
    "individual_from_dict",
    "individual_to_dict",
    "load_individuals",
    "parse_tree",
    "simplify_formula",
    "sympy_div",
    "sympy_exp",
    "sympy_if",
    "sympy_log",
    "sympy_number",
    "to_string",
    "to_sympy",
]

MAX_TEXT_LENGTH = 100_000
"""Longest tree text :func:`parse_tree` accepts, in characters."""
MAX_NODES = 10_000
"""Largest tree :func:`parse_tree` accepts, in nodes."""
MAX_DEPTH = 200
"""Deepest nesting :func:`parse_tree` accepts (the root is at depth 0)."""

CONSTANT_NAME = "const"
"""Name of the ephemeral constant class in the primitive sets of :func:`make_pset`."""


class TreeParseError(ValueError):
    """A tree text (or a stored entry holding one) that is not a valid tree of the set."""


def _split(x) -> tuple[list[gp.PrimitiveTree], bool]:
    """``(trees, single)``: the trees of a tree or an individual, and whether it was one tree."""
    if isinstance(x, gp.PrimitiveTree):
        return [x], True
    trees = list(x)
    for i, tree in enumerate(trees):
        if not isinstance(tree, gp.PrimitiveTree):
            raise TypeError(f"individual item {i} is {type(tree).__name__}, not a PrimitiveTree")
    return trees, False


def _is_constant(node) -> bool:
    return isinstance(type(node), gp.MetaEphemeral)


def _fold(tree: gp.PrimitiveTree, leaf: Callable, primitive: Callable):
    """Bottom-up fold of a prefix tree without recursion (the stack scheme of DEAP's ``str``)."""
    stack: list[tuple[Any, list]] = []
    for node in tree:
        stack.append((node, []))
        while len(stack[-1][1]) == stack[-1][0].arity:
            node, args = stack.pop()
            value = primitive(node, args) if isinstance(node, gp.Primitive) else leaf(node)
            if not stack:
                return value
            stack[-1][1].append(value)
    raise ValueError(f"incomplete tree of {len(tree)} nodes")


# --- strings ------------------------------------------------------------------------------------
def _format_leaf(node) -> str:
    return repr(float(node.value)) if _is_constant(node) else node.format()


def _tree_string(tree: gp.PrimitiveTree) -> str:
    return _fold(tree, _format_leaf, lambda node, args: node.format(*args))


def to_string(x: gp.PrimitiveTree | Sequence[gp.PrimitiveTree]) -> str | list[str]:
    """DEAP prefix string of a tree, or the list of strings of an individual (one per tree).

    Constants print as ``repr(float(value))`` (also when a value was written back as a numpy or
    torch scalar), so :func:`parse_tree` gives back bit-identical values. For trees of Python
    float constants this equals ``str(tree)``. Non-finite constants print as ``nan``/``inf``,
    which :func:`parse_tree` rejects (and :func:`individual_to_dict` refuses to export).
    """
    trees, single = _split(x)
    strings = [_tree_string(tree) for tree in trees]
    return strings[0] if single else strings


# --- parsing ------------------------------------------------------------------------------------
_TOKEN = re.compile(
    r"(?P<space>[ \t\r\n\f\v]+)"
    r"|(?P<number>[+-]?[0-9]+(?:\.[0-9]+)?(?:[eE][+-]?[0-9]+)?)"
    r"|(?P<name>[A-Za-z_][A-Za-z0-9_]*)"
    r"|(?P<punct>[(),])"
)


class _Token(NamedTuple):
    kind: str  # "number", "name", "punct" or "end"
    text: str
    pos: int

    def __str__(self) -> str:
        if self.kind == "end":
            return f"end of input at position {self.pos}"
        text = self.text if len(self.text) <= 40 else self.text[:37] + "..."
        return f"{text!r} at position {self.pos}"

    def unexpected(self) -> str:
        return f"unexpected {self}" if self.kind == "end" else f"unexpected token {self}"


class _Tokens:
    """Lazy tokenizer with one token of look-ahead, so errors come in text order."""

    def __init__(self, text: str):
        self.text, self.pos = text, 0
        self._peeked: _Token | None = None

    def peek(self) -> _Token:
        if self._peeked is None:
            self._peeked = self._scan()
        return self._peeked

    def next(self) -> _Token:
        token = self.peek()
        self._peeked = None
        return token

    def _scan(self) -> _Token:
        while self.pos < len(self.text):
            match = _TOKEN.match(self.text, self.pos)
            if match is None:
                char = self.text[self.pos]
                raise TreeParseError(f"unexpected character {char!r} at position {self.pos}")
            self.pos = match.end()
            if match.lastgroup != "space":
                return _Token(match.lastgroup, match.group(), match.start())
        return _Token("end", "", self.pos)


def _type_name(type_) -> str:
    return getattr(type_, "__name__", str(type_))


def _leaf_or_primitive(token: _Token, pset: gp.PrimitiveSetTyped):
    """The DEAP node a NUMBER or NAME token stands for."""
    if token.kind == "number":
        cls = pset.mapping.get(CONSTANT_NAME)
        if not isinstance(cls, gp.MetaEphemeral):
            raise TreeParseError(f"constant {token} but the primitive set has no constants")
        value = float(token.text)
        if not math.isfinite(value):
            raise TreeParseError(f"constant {token} is not a finite float")
        node = cls.__new__(cls)
        node.value = value
        return node
    if token.kind == "name":
        # Primitives, the arguments x0..x{n-1} and named terminals such as True/False; the
        # ephemeral classes (e.g. "const") are types, not nodes, and are refused.
        node = pset.mapping.get(token.text)
        if isinstance(node, (gp.Primitive, gp.Terminal)):
            return node
        raise TreeParseError(f"unknown token {token}")
    raise TreeParseError(f"{token.unexpected()}, expected an expression")


def _parse_expr(tokens: _Tokens, pset, expected, depth: int, nodes: list) -> None:
    """Append the prefix nodes of one ``expr`` of type ``expected`` to ``nodes``."""
    token = tokens.next()
    if depth > MAX_DEPTH:
        raise TreeParseError(f"nesting deeper than {MAX_DEPTH} at {token}")
    if len(nodes) >= MAX_NODES:
        raise TreeParseError(f"more than {MAX_NODES} nodes at {token}")
    node = _leaf_or_primitive(token, pset)
    if node.ret != expected:
        raise TreeParseError(
            f"type error: {token} gives {_type_name(node.ret)}, {_type_name(expected)} expected"
        )
    nodes.append(node)
    if isinstance(node, gp.Primitive):
        _parse_args(tokens, pset, node, token, depth, nodes)
    elif tokens.peek().text == "(":
        raise TreeParseError(f"{token} takes no arguments")


def _parse_args(tokens: _Tokens, pset, prim: gp.Primitive, head: _Token, depth, nodes) -> None:
    """Parse ``'(' expr (',' expr)* ')'`` with exactly ``prim.arity`` typed arguments."""
    token = tokens.next()
    if token.text != "(":
        raise TreeParseError(f"expected '(' after {head}, got {token}")
    for i, arg_type in enumerate(prim.args):
        if i:
            token = tokens.next()
            if token.text == ")":
                raise TreeParseError(f"{head} takes {prim.arity} arguments, got {i} ({token})")
            if token.text != ",":
                raise TreeParseError(f"{token.unexpected()}, expected ',' or ')'")
        _parse_expr(tokens, pset, arg_type, depth + 1, nodes)
    token = tokens.next()
    if token.text == ",":
        raise TreeParseError(f"{head} takes {prim.arity} arguments, got more ({token})")
    if token.text != ")":
        raise TreeParseError(f"{token.unexpected()}, expected ')'")


def parse_tree(text: str, pset: gp.PrimitiveSetTyped) -> gp.PrimitiveTree:
    """Parse a prefix tree string (the output of :func:`to_string`) into a ``PrimitiveTree``.

    Grammar: ``expr := NUMBER | NAME | NAME '(' expr (',' expr)* ')'``, with whitespace between
    tokens. A NAME is a primitive of ``pset`` with exactly as many arguments as its arity, an
    argument ``x{i}`` of the set, or a named terminal of the set (``True``/``False``); a NUMBER
    (``[+-]digits[.digits][e[+-]digits]``, finite) becomes a new ``const`` ephemeral holding
    ``float(NUMBER)``. Types are checked: each argument must return the type the primitive
    declares and the root must return ``pset.ret``. At most :data:`MAX_TEXT_LENGTH` characters,
    :data:`MAX_NODES` nodes and :data:`MAX_DEPTH` levels of nesting.

    Nothing is evaluated. Every failure raises :class:`TreeParseError` with a one-line message
    naming the offending token and its character position.
    """
    if not isinstance(text, str):
        raise TreeParseError(f"a tree must be a str, got {type(text).__name__}")
    if len(text) > MAX_TEXT_LENGTH:
        raise TreeParseError(f"tree text of {len(text)} characters (at most {MAX_TEXT_LENGTH})")
    tokens, nodes = _Tokens(text), []
    _parse_expr(tokens, pset, pset.ret, 0, nodes)
    token = tokens.next()
    if token.kind != "end":
        raise TreeParseError(f"unexpected token {token} after the end of the tree")
    return gp.PrimitiveTree(nodes)


# --- sympy ----------------------------------------------------------------------------------------
def sympy_number(expr) -> float | None:
    """The value of a numeric (symbol-free, real) sympy expression, else None."""
    if not expr.is_number:
        return None
    try:
        return float(expr)
    except TypeError:  # complex or undefined
        return None


def sympy_div(a, b):
    """``div`` in sympy: 1.0 where ``b`` is a number within ``DIV_EPS`` of 0, else ``a / b``."""
    value = sympy_number(b)
    if value is not None and abs(value) <= DIV_EPS:
        return sympy.Float(1.0)
    return a / b


def sympy_log(a):
    """``log`` in sympy: 0.0 where ``a`` is a number within ``LOG_EPS`` of 0, else ``log(|a|)``."""
    value = sympy_number(a)
    if value is not None and abs(value) <= LOG_EPS:
        return sympy.Float(0.0)
    return sympy.log(sympy.Abs(a))


def sympy_exp(a):
    """``exp`` in sympy, its argument clipped at ``EXP_MAX`` where it is a number."""
    value = sympy_number(a)
    return sympy.exp(sympy.Float(EXP_MAX) if value is not None and value > EXP_MAX else a)


def _sympy_dif(a, b, c):
    # sigmoid(a) * b + (1 - sigmoid(a)) * c, written so that b == c cancels.
    return c + (b - c) / (1 + sympy.exp(-a))


def sympy_if(a, b, c):
    """``if_then_else`` in sympy: ``b`` if ``a`` else ``c`` (folded where ``a`` is known)."""
    if a is sympy.true or b == c:
        return b
    if a is sympy.false:
        return c
    # evaluate=False: sympy's eager collapsing of nested Piecewise can recurse without end.
    return sympy.Piecewise((b, a), (c, True), evaluate=False)


_SYMPY_PRIMITIVES: dict[str, Callable] = {
    "add": lambda a, b: a + b,
    "sub": lambda a, b: a - b,
    "mul": lambda a, b: a * b,
    "div": sympy_div,
    "sin": sympy.sin,
    "dif": _sympy_dif,
    "exp": sympy_exp,
    "log": sympy_log,
    "gt": sympy.Gt,
    "lt": sympy.Lt,
    "and_": sympy.And,
    "or_": sympy.Or,
    "if_then_else": sympy_if,
}


def _sympy_leaf(node):
    if _is_constant(node):
        value = float(node.value)
        if not math.isfinite(value):
            raise ValueError(f"non-finite constant {value!r} has no formula")
        return sympy.Float(value)
    if node.name in ("True", "False"):
        return sympy.true if node.name == "True" else sympy.false
    return sympy.Symbol(node.name)


def _sympy_primitive(node, args):
    try:
        return _SYMPY_PRIMITIVES[node.name](*args)
    except KeyError:
        raise ValueError(f"primitive {node.name!r} has no sympy form") from None


def simplify_formula(expr):
    """Cheap, bounded simplification: common factors pulled out of sums, kept if shorter.

    ``sympy.simplify`` is not used: it took more than 3 s on some random 8-operation GP-DQN
    formulas. ``factor_terms`` took at most ~0.15 s on random depth-6 trees.
    """
    try:
        candidate = sympy.factor_terms(expr)
    except RecursionError:
        return expr
    return candidate if sympy.count_ops(candidate) < sympy.count_ops(expr) else expr


def _tree_sympy(tree: gp.PrimitiveTree, simplify: bool):
    expr = _fold(tree, _sympy_leaf, _sympy_primitive)
    return simplify_formula(expr) if simplify else expr


def to_sympy(x: gp.PrimitiveTree | Sequence[gp.PrimitiveTree], *, simplify: bool = True):
    """sympy expression of a tree, or the list of expressions of an individual.

    Variables are ``sympy.Symbol("x0") ..`` (no assumptions), constants ``sympy.Float`` (the exact
    double). ``add/sub/mul`` are ``+ - *``; ``div(a, b)`` is ``a/b``, ``log(a)`` is
    ``log(Abs(a))`` and ``exp(a)`` is ``exp(a)``: the protections (``abs(b) <= 1e-6`` gives 1.0,
    ``abs(a) <= 1e-6`` gives 0.0, ``a`` clipped at 20) are applied exactly where the argument is
    a number, and not shown where it depends on the inputs. ``dif(a, b, c)`` is
    ``c + (b - c)/(1 + exp(-a))``; ``gt/lt`` are relationals, ``and_/or_`` are ``And/Or``,
    ``if_then_else(a, b, c)`` is ``Piecewise((b, a), (c, True))``, ``True/False`` are
    ``sympy.true/false``.

    sympy's automatic canonicalisation (like terms merged, numbers folded) always applies; with
    ``simplify=True`` common factors are also pulled out (cheap: no ``sympy.simplify``).
    """
    trees, single = _split(x)
    exprs = [_tree_sympy(tree, simplify) for tree in trees]
    return exprs[0] if single else exprs


class RoundedPrinter(StrPrinter):
    """sympy's str printer with floats rounded to ``digits`` significant digits."""

    def __init__(self, digits: int):
        super().__init__()
        self.digits = digits

    def _print_Float(self, expr) -> str:
        return f"{float(expr):.{self.digits}g}"


def formula_strings(
    individual: gp.PrimitiveTree | Sequence[gp.PrimitiveTree], digits: int = 4
) -> list[str]:
    """Readable simplified formulas, one per tree, constants rounded to ``digits`` significant
    digits (e.g. ``3.013*x2 + x3``); for JSON output and reports."""
    trees, _ = _split(individual)
    printer = RoundedPrinter(digits)
    strings = []
    for tree in trees:
        try:
            strings.append(printer.doprint(to_sympy(tree)))
        except RecursionError:  # a sympy pathology on deeply nested formulas: show the tree
            strings.append(to_string(tree))
    return strings




# --- JSON -----------------------------------------------------------------------------------------
_RESERVED = ("trees", "complexity", "formula", "action_bounds")


def bounds_field(action_bounds, n_outputs: int) -> list[list[float]]:
    """The ``"action_bounds"`` of a Box policy's entry, ``[[low, ...], [high, ...]]``, from
    ``(low, high)`` (sequences or arrays, one bound per output), checked by
    :func:`gp_torchrl.bounds.action_bounds` (ValueError, one line)."""
    from gp_torchrl.bounds import action_bounds as check_bounds

    low, high = check_bounds(action_bounds, n_outputs)
    return [list(low), list(high)]


def clipped_formulas(formulas: Sequence[str], bounds: Sequence[Sequence[float]]) -> list[str]:
    """``clip(<formula>, low, high)`` per output (a Box policy's action: its output clipped to
    the bounds), the bounds written exactly (``repr``)."""
    low, high = bounds
    return [f"clip({text}, {float(lo)!r}, {float(hi)!r})"
            for text, lo, hi in zip(formulas, low, high, strict=True)]


def _check_finite(trees: list[gp.PrimitiveTree]) -> None:
    for i, tree in enumerate(trees):
        for node in tree:
            if _is_constant(node) and not math.isfinite(float(node.value)):
                raise ValueError(f"tree {i} has a non-finite constant {float(node.value)!r}")


def individual_to_dict(individual: Sequence[gp.PrimitiveTree], *, action_bounds=None,
                       **fields) -> dict[str, Any]:
    """JSON-ready entry of an individual (docs/design.md schema).

    Returns ``{**fields, "trees": [prefix string per tree], "complexity": int,
    "formula": [formula string per tree]}``; ``fields`` are e.g. ``env``, ``algo``,
    ``return_mean``, ``return_std``, ``episodes``. Raises ValueError if a constant is not finite
    (the entry could not be loaded back) or a field would overwrite a computed key.

    ``action_bounds`` (``(low, high)``, one bound per tree): a Box policy's entry (continuous
    control): it gets ``"action_bounds": [[low, ...], [high, ...]]`` (after ``fields``) and
    each formula reads ``clip(<formula>, low, high)``. Without it (discrete) the entry is as it
    always was.
    """
    trees, _ = _split(individual)
    clash = sorted(set(fields) & set(_RESERVED))
    if clash:
        raise ValueError(f"fields {clash} are computed by individual_to_dict")
    _check_finite(trees)
    formulas = formula_strings(trees)
    extra: dict[str, Any] = {}
    if action_bounds is not None:
        extra["action_bounds"] = bounds_field(action_bounds, len(trees))
        formulas = clipped_formulas(formulas, extra["action_bounds"])
    return {
        **fields,
        **extra,
        "trees": to_string(trees),
        "complexity": complexity(trees),
        "formula": formulas,
    }


def individual_from_dict(
    entry: Mapping[str, Any], pset: gp.PrimitiveSetTyped, *, n_outputs: int | None = None
) -> list[gp.PrimitiveTree]:
    """Parse the ``trees`` of a stored entry (see :func:`individual_to_dict`) into an individual.

    Raises ValueError if ``entry`` is not a dict with a non-empty ``trees`` list of strings or
    has not ``n_outputs`` trees (when given), and :class:`TreeParseError` naming the tree index
    if a tree does not parse. The other fields are ignored.
    """
    if not isinstance(entry, Mapping):
        raise ValueError(f"an entry must be a JSON object, got {type(entry).__name__}")
    texts = entry.get("trees")
    if not isinstance(texts, list) or not texts or not all(isinstance(t, str) for t in texts):
        raise ValueError("an entry needs 'trees': a non-empty list of strings")
    if n_outputs is not None and len(texts) != n_outputs:
        raise ValueError(f"entry has {len(texts)} trees, {n_outputs} expected (one per output)")
    individual = []
    for i, text in enumerate(texts):
        try:
            individual.append(parse_tree(text, pset))
        except TreeParseError as err:
            raise TreeParseError(f"tree {i}: {err}") from None
    return individual


def load_individuals(
    path: str | os.PathLike, pset: gp.PrimitiveSetTyped, *, n_outputs: int | None = None
) -> list[list[gp.PrimitiveTree]]:
    """Read individuals from a JSON file written by :func:`save_individuals`.

    The file holds one entry, a list of entries, or ``{"individuals": [entries]}``; each entry is
    parsed with :func:`individual_from_dict`. Returns a list of individuals (one per entry).
    Raises ValueError (TreeParseError for trees) naming the file and the entry index.
    """
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except (ValueError, RecursionError) as err:  # JSONDecodeError, UnicodeDecodeError, nesting
        raise ValueError(f"{path}: malformed JSON: {err}") from None
    entries = data
    if isinstance(data, dict):
        entries = data["individuals"] if "individuals" in data else [data]
    if not isinstance(entries, list):
        raise ValueError(f"{path}: expected an entry or a list of entries, got JSON {data!r:.40}")
    individuals = []
    for i, entry in enumerate(entries):
        try:
            individuals.append(individual_from_dict(entry, pset, n_outputs=n_outputs))
        except ValueError as err:
            raise type(err)(f"{path}: entry {i}: {err}") from None
    return individuals
