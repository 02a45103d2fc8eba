"""The level-wise program of a Forest: K individuals' trees compiled into one flat value buffer.

K individuals, each a list of A DEAP trees (one per output), are compiled into one flat program:
every node of every tree gets a row of a value buffer ``V [n_nodes, B]``. Rows are ordered
leaves first (trainable constants, fixed literals, input variables), then the inner nodes grouped
by height and primitive, so that each (height, primitive) group is one contiguous block computed
by one vectorised op from its children's rows (one ``index_select``). The number of torch calls
grows with tree height and the number of primitives, not with K.

This module holds the compilation (:func:`compile_trees`, :func:`layout`) and the program it gives
(:class:`ForestProgram`: forward over the groups, and the hand-written reverse sweep with the
per-primitive kernels ``_FORWARD`` / ``_BACKWARD``); :class:`~gp_torchrl.trees.forest.Forest`
wraps it as a module.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from deap import gp

from gp_torchrl.trees.primitives import DIV_EPS, EXP_MAX, LOG_EPS, PRIMITIVES

__all__ = [
    "ARITIES",
    "LEAF_CONST",
    "LEAF_FIXED",
    "LEAF_VAR",
    "NATIVE_DTYPES",
    "NATIVE_RAW",
    "N_LEAF_KINDS",
    "OPS",
    "ForestProgram",
    "check_individuals",
    "compile_trees",
    "layout",
    "short_repr",
    "terminal_kinds",
]

LEAF_CONST, LEAF_FIXED, LEAF_VAR = 0, 1, 2
N_LEAF_KINDS = 3
OPS = tuple(PRIMITIVES)  # op code = index in this tuple
_OP_CODE = {name: code for code, name in enumerate(OPS)}
ARITIES = np.asarray([PRIMITIVES[name].arity for name in OPS], dtype=np.int64)
NATIVE_DTYPES = (torch.float32, torch.float64)
NATIVE_RAW = ("key", "children", "root_ids", "var_ids", "var_feature", "const_ids", "const_src",
               "fixed_ids", "fixed_values")  # what the compiled evaluator's program is built from


# --- forward kernels: write the group's values into ``out`` ([n, B]) from ``ch`` ([arity, n, B]) --
def _fwd_add(ch, out):
    torch.add(ch[0], ch[1], out=out)


def _fwd_sub(ch, out):
    torch.sub(ch[0], ch[1], out=out)


def _fwd_mul(ch, out):
    torch.mul(ch[0], ch[1], out=out)


def _fwd_div(ch, out):
    a, b = ch[0], ch[1]
    torch.div(a, b, out=out)
    out.masked_fill_(b.abs() <= DIV_EPS, 1.0)


def _fwd_sin(ch, out):
    torch.sin(ch[0], out=out)


def _fwd_dif(ch, out):
    a, b, c = ch[0], ch[1], ch[2]
    # sigmoid(a) * b + (1 - sigmoid(a)) * c, as written: forms through (b - c) overflow for
    # huge b, c of opposite signs, and c + s * (b - c) loses c when the sigmoid saturates
    s = torch.sigmoid(a)
    torch.mul(s, b, out=out)
    out.addcmul_(1.0 - s, c)


def _fwd_exp(ch, out):
    torch.clamp(ch[0], max=EXP_MAX, out=out)
    out.exp_()


def _fwd_log(ch, out):
    torch.abs(ch[0], out=out)
    small = out <= LOG_EPS
    out.log_()
    out.masked_fill_(small, 0.0)


def _fwd_gt(ch, out):
    out.copy_(ch[0] > ch[1])


def _fwd_lt(ch, out):
    out.copy_(ch[0] < ch[1])


def _fwd_and(ch, out):
    out.copy_((ch[0] != 0) & (ch[1] != 0))


def _fwd_or(ch, out):
    out.copy_((ch[0] != 0) | (ch[1] != 0))


def _fwd_if_then_else(ch, out):
    torch.where(ch[0] != 0, ch[1], ch[2], out=out)


_FORWARD = {
    "add": _fwd_add,
    "sub": _fwd_sub,
    "mul": _fwd_mul,
    "div": _fwd_div,
    "sin": _fwd_sin,
    "dif": _fwd_dif,
    "exp": _fwd_exp,
    "log": _fwd_log,
    "gt": _fwd_gt,
    "lt": _fwd_lt,
    "and_": _fwd_and,
    "or_": _fwd_or,
    "if_then_else": _fwd_if_then_else,
}


# --- backward kernels: write d(out)/d(child) * g into ``dst`` ([arity, n, B]) --------------------
# ``ch`` are the children's values ([arity, n, B], or None where the kernel needs none), ``y`` the
# group's own values and ``g`` its gradient ([n, B]). Every child row is written exactly once
# (each node has one parent), which lets the reverse sweep scatter with ``index_copy_``.
def _bwd_add(ch, y, g, dst):
    dst.copy_(g.unsqueeze(0).expand_as(dst))


def _bwd_sub(ch, y, g, dst):
    dst[0].copy_(g)
    torch.neg(g, out=dst[1])


def _bwd_mul(ch, y, g, dst):
    torch.mul(g, ch[1], out=dst[0])
    torch.mul(g, ch[0], out=dst[1])


def _bwd_div(ch, y, g, dst):
    b = ch[1]
    torch.div(g, b, out=dst[0])
    dst[0].masked_fill_(b.abs() <= DIV_EPS, 0.0)
    torch.mul(dst[0], y, out=dst[1])  # d(a/b)/db = -(a/b)/b; 0 where the guard returns 1.0
    dst[1].neg_()


def _bwd_sin(ch, y, g, dst):
    torch.cos(ch[0], out=dst[0])
    dst[0].mul_(g)


def _bwd_dif(ch, y, g, dst):
    a, b, c = ch[0], ch[1], ch[2]
    s = torch.sigmoid(a)
    torch.mul(g, s, out=dst[1])  # d/db = s
    torch.sub(g, dst[1], out=dst[2])  # d/dc = 1 - s
    gs = dst[1] * (1.0 - s)  # d/da = s (1 - s) (b - c) = s (1 - s) b - s (1 - s) c
    torch.mul(gs, b, out=dst[0])
    dst[0].addcmul_(gs, c, value=-1.0)


def _bwd_exp(ch, y, g, dst):
    torch.mul(g, y, out=dst[0])
    dst[0].masked_fill_(ch[0] >= EXP_MAX, 0.0)


def _bwd_log(ch, y, g, dst):
    a = ch[0]
    torch.div(g, a, out=dst[0])
    dst[0].masked_fill_(a.abs() <= LOG_EPS, 0.0)


def _bwd_if_then_else(ch, y, g, dst):
    dst[0].zero_()
    dst[1].copy_(g)
    dst[1].masked_fill_(ch[0] == 0, 0.0)
    torch.sub(g, dst[1], out=dst[2])


def _bwd_zero(ch, y, g, dst):
    dst.zero_()


_BACKWARD = {
    "add": _bwd_add,
    "sub": _bwd_sub,
    "mul": _bwd_mul,
    "div": _bwd_div,
    "sin": _bwd_sin,
    "dif": _bwd_dif,
    "exp": _bwd_exp,
    "log": _bwd_log,
    "gt": _bwd_zero,
    "lt": _bwd_zero,
    "and_": _bwd_zero,
    "or_": _bwd_zero,
    "if_then_else": _bwd_if_then_else,
}
_BACKWARD_NEEDS_CHILDREN = frozenset({"mul", "div", "sin", "dif", "exp", "log", "if_then_else"})


@dataclass
class _Group:
    """One (height, primitive) block of rows ``[start, end)`` of the value buffer."""

    op: str
    start: int
    end: int
    children: torch.Tensor  # [arity * n] rows of the children, argument-major
    n_grad: int  # the first n_grad rows of the block have a trainable constant below them
    grad_children: torch.Tensor  # [arity * n_grad] children rows of those first n_grad nodes
    # add/sub run as one fused gather-and-sum (embedding_bag over bags of 2 children; the 1-D
    # form with offsets measured ~8 % faster than 2-D bags)
    bag: torch.Tensor | None = None  # [n * arity] children, node-major
    bag_offsets: torch.Tensor | None = None  # [n] start of each node's bag
    bag_weights: torch.Tensor | None = None  # [n * arity] (sub: +1, -1)

    @property
    def arity(self) -> int:
        return PRIMITIVES[self.op].arity

    def apply(self, fn) -> _Group:
        def opt(t):
            return None if t is None else fn(t)

        return _Group(
            self.op, self.start, self.end, fn(self.children), self.n_grad,
            fn(self.grad_children), opt(self.bag), opt(self.bag_offsets), opt(self.bag_weights),
        )

    def run(self, values: torch.Tensor, scratch: torch.Tensor | None = None):
        """Compute this block's rows of ``values``; returns the gathered children (or None)."""
        width = values.shape[1]
        out = values[self.start : self.end]
        if self.bag is not None:
            summed = F.embedding_bag(
                self.bag, values, self.bag_offsets, mode="sum",
                per_sample_weights=self.bag_weights,
            )
            out.copy_(summed)
            return None
        rows = self.children
        if scratch is None:
            children = values.index_select(0, rows)
        else:
            children = scratch[: rows.numel() * width].view(rows.numel(), width)
            torch.index_select(values, 0, rows, out=children)
        children = children.view(self.arity, -1, width)
        _FORWARD[self.op](children, out)
        return children


# held equal to DEAP's gp.compile + numpy (float64, float32) by tests/test_forest.py::
# test_forest_matches_numpy_reference_on_random_trees and
# ::test_float32_forest_matches_float32_reference
@dataclass
class ForestProgram:
    """The compiled layout of a Forest: plain index tensors, no autograd state.

    Rows of the value buffer: ``[0, n_const)`` trainable constants, then ``n_fixed`` literals
    (True/False), then ``K * n_inputs`` input rows (row ``k * n_inputs + i``: feature i of
    individual k; every variable leaf of individual k reads that row), then the inner nodes.
    """

    n_nodes: int  # rows of the value buffer
    n_const: int
    n_fixed: int
    n_inputs: int
    n_individuals: int
    const_src: torch.Tensor  # [n_const] flat index into constants.view(-1)
    fixed_values: torch.Tensor  # [n_fixed]
    groups: list[_Group]
    roots: torch.Tensor  # [K * A] row of each tree's root, individual-major
    max_children: int  # the largest group's number of children rows
    node_rows: np.ndarray | None = None  # [n tree nodes] each node's row (the compiled sweep's)
    node_place: np.ndarray | None = None  # [n tree nodes, 3] position in group, n_grad, n

    @property
    def input_rows(self) -> slice:
        start = self.n_const + self.n_fixed
        return slice(start, start + self.n_individuals * self.n_inputs)

    def apply(self, fn) -> ForestProgram:
        """A copy with ``fn`` applied to every tensor (device moves, dtype casts)."""
        out = copy.copy(self)
        out.const_src, out.fixed_values, out.roots = (
            fn(self.const_src), fn(self.fixed_values), fn(self.roots)
        )
        out.groups = [g.apply(fn) for g in self.groups]
        return out

    def _fill_leaves(self, constants, inputs, values, per_individual, constants_too=True):
        if constants_too:
            c, f = self.n_const, self.n_const + self.n_fixed
            values[:c] = constants.reshape(-1).index_select(0, self.const_src).unsqueeze(1)
            values[c:f] = self.fixed_values.unsqueeze(1)
        rows = values[self.input_rows]
        if per_individual:
            rows.copy_(inputs)
        else:
            rows.view(self.n_individuals, self.n_inputs, -1).copy_(inputs.unsqueeze(0))

    def evaluate(
        self, constants: torch.Tensor, inputs: torch.Tensor, per_individual: bool
    ) -> tuple[torch.Tensor, list[torch.Tensor | None]]:
        """The value buffer ``V [n_nodes, B]`` and each group's gathered children.

        ``inputs`` is ``[K * n_inputs, B]`` when ``per_individual`` (row ``k * n_inputs + i`` is
        feature i of individual k's observations), else ``[n_inputs, B]`` shared by all.
        """
        values = inputs.new_empty((self.n_nodes, inputs.shape[1]))
        self._fill_leaves(constants, inputs, values, per_individual)
        gathered = [group.run(values) for group in self.groups]
        return values, gathered

    def evaluate_roots(
        self, constants: torch.Tensor, inputs: torch.Tensor, per_individual: bool, chunk: int
    ) -> torch.Tensor:
        """The roots' values, observation-major ``[B, K * A]``, ``chunk`` columns at a time.

        Column chunks keep the value buffer small enough to stay in cache and to be reused
        (large fresh buffers cost a page fault per 4 KiB on every call).
        """
        total = inputs.shape[1]
        chunk = max(1, min(chunk, total))
        scratch = inputs.new_empty(self.max_children * chunk)
        out = inputs.new_empty((total, self.roots.numel()))
        values = None
        for begin in range(0, total, chunk):
            width = min(chunk, total - begin)
            fresh = values is None or width != values.shape[1]
            if fresh:
                values = inputs.new_empty((self.n_nodes, width))
            # constants and literals are the same in every chunk: written once per buffer
            self._fill_leaves(
                constants, inputs[:, begin : begin + width], values, per_individual, fresh
            )
            for group in self.groups:
                group.run(values, scratch)
            out[begin : begin + width] = values.index_select(0, self.roots).t()
        return out

    # held equal to per-tree torch autograd by tests/test_forest.py::
    # test_gradients_match_per_tree_autograd (and ::test_gradcheck)
    def backward(
        self,
        values: torch.Tensor,
        gathered: list[torch.Tensor | None],
        grad_roots: torch.Tensor,
        all_rows: bool,
    ) -> torch.Tensor:
        """Reverse sweep: the gradient buffer ``G [n_nodes, B]`` given ``grad_roots [K*A, B]``.

        With ``all_rows`` False only nodes with a trainable constant below them are visited
        (enough for the constants' gradient). Each of those has one parent, so its row is
        written exactly once (``index_copy_``); other rows are left unwritten and never read.
        True visits every node and accumulates (input rows are shared by many leaves).
        """
        width = values.shape[1]
        if all_rows:
            grads = torch.zeros_like(values)
            scatter = grads.index_add_
        else:
            grads = torch.empty_like(values)
            scatter = grads.index_copy_
        scatter(0, self.roots, grad_roots)
        for group, children in zip(reversed(self.groups), reversed(gathered), strict=True):
            n = group.end - group.start if all_rows else group.n_grad
            if n == 0:
                continue
            rows = group.children if all_rows else group.grad_children
            stop = group.start + n
            if children is not None:
                children = children[:, :n]  # the first n nodes' children (argument-major)
            dst = values.new_empty((group.arity, n, width))
            own, grad = values[group.start : stop], grads[group.start : stop]
            _BACKWARD[group.op](children, own, grad, dst)
            scatter(0, rows, dst.view(-1, width))
        return grads


def terminal_kinds(pset) -> dict[str, tuple[int, object]]:
    """Map each terminal name of ``pset`` to (leaf kind, payload)."""
    kinds: dict[str, tuple[int, object]] = {}
    for i, name in enumerate(pset.arguments):
        kinds[name] = (LEAF_VAR, i)
    for terminals in pset.terminals.values():
        for term in terminals:
            if isinstance(term, gp.MetaEphemeral):  # a class: its instances are constants
                kinds[term.name] = (LEAF_CONST, None)
            elif term.name not in kinds:
                value = term.value
                if isinstance(value, str):  # a named terminal: DEAP keeps its value in context
                    value = pset.context.get(value, value)
                if not isinstance(value, (bool, int, float, np.number)):
                    raise ValueError(f"terminal {term.name!r} has a non-numeric value {value!r}")
                kinds[term.name] = (LEAF_FIXED, float(value))
    return kinds


def short_repr(value, limit: int = 120) -> str:
    """``repr(value)``, cut to ``limit`` characters (for error messages)."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def check_individuals(individuals) -> int:
    """The number of trees per individual; ``TypeError`` / ``ValueError`` for a malformed
    population (empty, a bare tree, or individuals of different tree counts)."""
    if len(individuals) == 0:
        raise ValueError("a Forest needs at least one individual")
    n_outputs = len(individuals[0])
    for k, ind in enumerate(individuals):
        if isinstance(ind, gp.PrimitiveTree):
            raise TypeError(
                f"individual {k} is a single PrimitiveTree; an individual is a list of trees "
                "(one per output): wrap it as [tree]"
            )
        if len(ind) != n_outputs or n_outputs == 0:
            raise ValueError(
                f"every individual needs the same non-zero number of trees: individual 0 has "
                f"{n_outputs}, individual {k} has {len(ind)}"
            )
    return n_outputs


_LISTS = ("key", "has_const", "child0", "child1", "child2", "const_src", "fixed_values",
          "var_feature", "var_owner", "const_ids", "var_ids", "fixed_ids", "root_ids")


def compile_trees(individuals, pset):
    """Lay out all nodes of all trees; returns (program arrays, constants, constant positions).

    Per node: group key (leaf kind, or N_LEAF_KINDS + height * n_ops + op), has-constant flag,
    children ids (-1 padded to 3), leaf payload (:func:`_lay_out_tree`)."""
    kinds = terminal_kinds(pset)
    lists: dict[str, list] = {name: [] for name in _LISTS}
    const_values: list[list[float]] = []
    const_positions: list[list[tuple[int, int]]] = []
    node_id = 0
    for k, individual in enumerate(individuals):
        values_k: list[float] = []
        positions_k: list[tuple[int, int]] = []
        for a, tree in enumerate(individual):
            node_id, tree_consts = _lay_out_tree(tree, k, a, kinds, lists, node_id)
            for const_id, value, pos in reversed(tree_consts):  # number them in prefix order
                lists["const_ids"].append(const_id)
                lists["const_src"].append((k, len(values_k)))
                values_k.append(value)
                positions_k.append((a, pos))
        const_values.append(values_k)
        const_positions.append(positions_k)
    ints = {name: np.asarray(lists[name], np.int64) for name in (
        "key", "const_ids", "var_ids", "var_feature", "var_owner", "fixed_ids", "root_ids")}
    return dict(
        **ints,
        has_const=np.asarray(lists["has_const"], dtype=bool),
        children=np.stack([np.asarray(lists[c], np.int64)
                           for c in ("child0", "child1", "child2")], axis=1),
        const_src=lists["const_src"],
        fixed_values=np.asarray(lists["fixed_values"], np.float64),
        const_values=const_values,
        const_positions=const_positions,
    )


def _lay_out_tree(tree, k: int, a: int, kinds: dict, lists: dict, node_id: int):
    """Tree ``a`` of individual ``k`` appended to ``lists`` (its nodes from ``node_id`` on, in
    reverse prefix order, children before parents): (the next node id, its constants as
    (node id, value, position))."""
    n_ops = len(OPS)
    stack: list[tuple[int, int, bool]] = []  # (node id, height, has constant)
    tree_consts: list[tuple[int, float, int]] = []  # (node id, value, position)
    for pos in range(len(tree) - 1, -1, -1):
        node = tree[pos]
        arity = node.arity
        if arity == 0:
            try:
                kind, payload = kinds[node.name]
            except KeyError:
                raise ValueError(
                    f"individual {k}, tree {a}: terminal {node.name!r} is not in the "
                    "primitive set (a number read by DEAP's PrimitiveTree.from_string "
                    "is not a trainable constant: parse with gp_torchrl.parse_tree)"
                ) from None
            if kind == LEAF_CONST:
                tree_consts.append((node_id, float(node.value), pos))
            elif kind == LEAF_VAR:
                lists["var_ids"].append(node_id)
                lists["var_feature"].append(payload)
                lists["var_owner"].append(k)
            else:
                lists["fixed_ids"].append(node_id)
                lists["fixed_values"].append(payload)
            kids, height, below, key = [], 0, kind == LEAF_CONST, kind
        else:
            code = _OP_CODE.get(node.name)
            if code is None:
                raise ValueError(
                    f"individual {k}, tree {a}: primitive {node.name!r} has no Forest "
                    f"kernel; known primitives: {list(OPS)}"
                )
            if len(stack) < arity:
                raise ValueError(f"individual {k}, tree {a} is not a valid prefix tree")
            kids = [stack.pop() for _ in range(arity)]
            height = 1 + max(h for _, h, _ in kids)
            below = any(c for _, _, c in kids)
            key = N_LEAF_KINDS + height * n_ops + code
        lists["key"].append(key)
        lists["has_const"].append(below)
        for i, child in enumerate(("child0", "child1", "child2")):
            lists[child].append(kids[i][0] if i < len(kids) else -1)
        stack.append((node_id, height, below))
        node_id += 1
    if len(stack) != 1:
        raise ValueError(f"individual {k}, tree {a} is not a valid prefix tree")
    lists["root_ids"].append(stack[0][0])
    return node_id, tree_consts


def layout(raw, n_individuals: int, n_inputs: int, c_max: int, dtype, device) -> ForestProgram:
    """Sort nodes into contiguous (height, primitive) blocks and build the index tensors."""
    key, has_const, children = raw["key"], raw["has_const"], raw["children"]
    n_const, n_fixed = len(raw["const_ids"]), len(raw["fixed_ids"])
    n_leaf_rows = n_const + n_fixed + n_individuals * n_inputs
    # Within a block, nodes with a constant below them come first (the backward sweep for the
    # constants' gradient visits only those). Variable leaves get no row of their own.
    is_var = key == LEAF_VAR
    order = np.lexsort((~has_const, key))
    order = order[~is_var[order]]
    slot = np.empty(len(key), dtype=np.int64)
    slot[order] = np.arange(len(order))
    slot[raw["var_ids"]] = n_const + n_fixed + raw["var_owner"] * n_inputs + raw["var_feature"]
    inner = order[n_const + n_fixed :]
    slot[inner] += n_individuals * n_inputs
    sorted_key = key[inner]
    boundaries = np.flatnonzero(np.diff(sorted_key)) + 1
    starts = np.concatenate([[0], boundaries]).astype(np.int64)
    ends = np.concatenate([boundaries, [len(inner)]]).astype(np.int64)

    def tensor(array, dtype=torch.long):
        return torch.as_tensor(np.ascontiguousarray(array), dtype=dtype, device=device)

    n_ops = len(OPS)
    groups = []
    place = np.zeros((len(key), 3), dtype=np.int64)
    for start, end in zip(starts.tolist(), ends.tolist(), strict=True):
        if start == end:
            continue
        op = OPS[(int(sorted_key[start]) - N_LEAF_KINDS) % n_ops]
        arity = PRIMITIVES[op].arity
        ids = inner[start:end]
        rows = slot[children[ids, :arity]].T  # [arity, n]
        n_grad = int(has_const[ids].sum())
        place[ids, 0] = np.arange(end - start)
        place[ids, 1] = n_grad
        place[ids, 2] = end - start
        group = _Group(
            op, n_leaf_rows + start, n_leaf_rows + end, tensor(rows.reshape(-1)), n_grad,
            tensor(rows[:, :n_grad].reshape(-1)),
        )
        if op in ("add", "sub"):
            group.bag = tensor(rows.T.reshape(-1))
            group.bag_offsets = tensor(np.arange(0, rows.size, arity))
            if op == "sub":
                group.bag_weights = tensor(np.tile([1.0, -1.0], end - start), dtype)
        groups.append(group)
    const_order = np.argsort(slot[raw["const_ids"]])
    const_src = np.asarray([k * c_max + j for k, j in raw["const_src"]], np.int64).reshape(-1)
    fixed_order = np.argsort(slot[raw["fixed_ids"]])
    return ForestProgram(
        n_nodes=n_leaf_rows + len(inner),
        n_const=n_const,
        n_fixed=n_fixed,
        n_inputs=n_inputs,
        n_individuals=n_individuals,
        const_src=tensor(const_src[const_order]),
        fixed_values=tensor(raw["fixed_values"][fixed_order], dtype),
        groups=groups,
        roots=tensor(slot[raw["root_ids"]]),
        max_children=max((g.children.numel() for g in groups), default=0),
        node_rows=slot,
        node_place=place,
    )
