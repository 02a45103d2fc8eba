"""The naive evaluators the Forest is measured against: DEAP's ``gp.compile`` of each tree run
on numpy columns (also the float64 reference of the values), and per-tree eager torch autograd
(every node one torch op, every constant its own leaf tensor)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from deap import gp

from gp_torchrl.trees.primitives import DIV_EPS, EXP_MAX, LOG_EPS


def compile_numpy(individuals, pset):
    """DEAP's ``gp.compile`` of every tree (numpy callables), done once outside the timing."""
    return [[gp.compile(tree, pset) for tree in ind] for ind in individuals]


def numpy_columns(obs: torch.Tensor, k: int):
    """Per individual, the columns of its [B, n] float32 observations as contiguous arrays."""
    x = obs.numpy()
    if x.ndim == 2:
        cols = tuple(np.ascontiguousarray(c) for c in x.T)
        return [cols] * k
    return [tuple(np.ascontiguousarray(c) for c in x[i].T) for i in range(k)]


def numpy_forward(funcs, cols) -> Callable[[], None]:
    """One call per tree over the B rows: ``f(*columns)``."""

    def run():
        for fs, c in zip(funcs, cols, strict=True):
            for f in fs:
                f(*c)

    return run


def numpy_outputs(funcs, cols, b: int) -> np.ndarray:
    """Reference outputs [K, B, A] (float64) from the numpy evaluator."""
    out = np.empty((len(funcs), b, len(funcs[0])))
    for i, (fs, c) in enumerate(zip(funcs, cols, strict=True)):
        for j, f in enumerate(fs):
            out[i, :, j] = np.broadcast_to(np.asarray(f(*c), dtype=np.float64), (b,))
    return out


def count_float64_promotions(funcs, cols) -> int:
    """Trees whose numpy result is float64 (a constant-only subtree evaluates in float64)."""
    return sum(
        np.asarray(f(*c)).dtype == np.float64 for fs, c in zip(funcs, cols, strict=True) for f in fs
    )



# --- naive per-tree torch autograd ---------------------------------------------------------------
def _t_div(a, b):
    safe = b.abs() > DIV_EPS
    return torch.where(safe, a / torch.where(safe, b, 1.0), 1.0)


def _t_log(a):
    safe = a.abs() > LOG_EPS
    return torch.where(safe, torch.log(torch.where(safe, a.abs(), 1.0)), 0.0)


def _t_dif(a, b, c):
    s = torch.sigmoid(a)
    return s * b + (1.0 - s) * c


def _t_bool(a):
    return a if a.dtype == torch.bool else a != 0


TORCH_PRIMITIVES: dict[str, Callable] = {
    "add": torch.add,
    "sub": torch.sub,
    "mul": torch.mul,
    "div": _t_div,
    "sin": torch.sin,
    "dif": _t_dif,
    "exp": lambda a: torch.exp(torch.clamp(a, max=EXP_MAX)),
    "log": _t_log,
    "gt": torch.gt,
    "lt": torch.lt,
    "and_": lambda a, b: torch.logical_and(_t_bool(a), _t_bool(b)),
    "or_": lambda a, b: torch.logical_or(_t_bool(a), _t_bool(b)),
    "if_then_else": lambda a, b, c: torch.where(_t_bool(a), b, c),
}
"""Torch versions of the docs/design.md primitive semantics, for the naive per-tree baseline."""


def naive_tree(tree: gp.PrimitiveTree, pset, leaves: list[torch.Tensor], dtype=torch.float32):
    """Closure evaluating ``tree`` node by node with eager torch ops (recursion done once here).

    Each constant becomes its own 0-dim leaf tensor with ``requires_grad``, appended to ``leaves``.
    The closure takes the tuple of input columns (each [B]).
    """
    arg_index = {name: i for i, name in enumerate(pset.arguments)}

    def build(i: int):
        node = tree[i]
        if isinstance(node, gp.Primitive):
            fn = TORCH_PRIMITIVES[node.name]
            children, j = [], i + 1
            for _ in range(node.arity):
                child, j = build(j)
                children.append(child)
            if node.arity == 1:
                (a,) = children
                return (lambda x: fn(a(x))), j
            if node.arity == 2:
                a, b = children
                return (lambda x: fn(a(x), b(x))), j
            a, b, c = children
            return (lambda x: fn(a(x), b(x), c(x))), j
        if isinstance(node.value, str) and node.value in arg_index:
            idx = arg_index[node.value]
            return (lambda x: x[idx]), i + 1
        if isinstance(node.value, bool):
            t = torch.tensor(node.value)
            return (lambda x: t), i + 1
        p = torch.tensor(float(node.value), dtype=dtype, requires_grad=True)
        leaves.append(p)
        return (lambda x: p), i + 1

    fn, end = build(0)
    assert end == len(tree)
    return fn


def naive_torch(individuals, pset, obs: torch.Tensor):
    """Per-tree eager torch autograd: every tree evaluated, outputs summed, one backward."""
    leaves: list[list[torch.Tensor]] = []
    trees = []
    for ind in individuals:
        ind_leaves: list[torch.Tensor] = []
        trees.append([naive_tree(t, pset, ind_leaves, obs.dtype) for t in ind])
        leaves.append(ind_leaves)
    k, b = obs.shape[0], obs.shape[1]
    cols = [tuple(obs[i].T.contiguous()) for i in range(k)]  # data layout, outside the timing
    flat_leaves = [p for ls in leaves for p in ls]

    def run():
        for p in flat_leaves:
            p.grad = None
        outs = []
        for fs, x in zip(trees, cols, strict=True):
            for f in fs:
                y = f(x)
                outs.append(y.expand(b) if y.dim() == 0 else y)
        torch.stack(outs).sum().backward()

    return run, leaves


