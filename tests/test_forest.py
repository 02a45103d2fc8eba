"""Tests of gp_torchrl.trees.forest.Forest against independent references.

* Values: DEAP's ``gp.compile`` on the primitive set, whose callables are the numpy reference
  semantics of ``gp_torchrl.trees.primitives.numpy_primitives`` (docs/design.md, "Primitive
  semantics").
* Gradients: an independent recursive per-tree torch evaluator in this file (one leaf tensor per
  constant, torch autograd), plus ``torch.autograd.gradcheck``.
* Properties (hypothesis): no NaN, finiteness where the float64 reference stays moderate.
* Write-back (Lamarckian inheritance), shapes, errors, dtype/device moves, deepcopy.

Trees for the edge cases are written as text and parsed with ``gp.PrimitiveTree.from_string``
(it calls ``eval``: fine on our own literal text, never on loaded data).
"""

from __future__ import annotations

import copy
import random

import numpy as np
import pytest
import torch
from deap import gp
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from torch.func import functional_call

from gp_torchrl import native as _native
from gp_torchrl.trees.forest import Forest
from gp_torchrl.trees.primitives import DIV_EPS, EXP_MAX, LOG_EPS, PRIMITIVES, make_pset

N_INPUTS = 4
PSETS = {
    "gpdqn": make_pset(N_INPUTS, "gpdqn"),
    "extended": make_pset(N_INPUTS, "extended"),
    "small_bool": make_pset(N_INPUTS, "small", output_type=bool),
    "all": make_pset(N_INPUTS, list(PRIMITIVES)),
}
F64 = torch.float64

# Observation values at and around the guards and caps of the protected primitives.
EDGE_VALUES = (
    0.0, -0.0, 1e-30, -1e-30, 1e-7, -1e-7,
    DIV_EPS, -DIV_EPS,  # exactly the guard: abs(b) > 1e-6 is False
    1e-6 * (1 + 1e-9), -1e-6 * (1 + 1e-9), 1e-6 * (1 - 1e-9), -1e-6 * (1 - 1e-9),
    0.5, -2.0,
    EXP_MAX, EXP_MAX * (1 + 1e-12), EXP_MAX * (1 - 1e-12),
    50.0, -50.0, 1e3, -1e3,
)  # fmt: skip


# --- helpers ------------------------------------------------------------------------------------

def call(forest, X):
    """``forest(X)`` for this file's test data, whose 2-D observations ``[B, n]`` are shared by
    every individual (said with ``shared=True``: the Forest never guesses it)."""
    return forest(X, shared=True) if X.dim() == 2 else forest(X)


def is_constant(node) -> bool:
    return isinstance(type(node), gp.MetaEphemeral)


def make_constant(pset, value: float):
    """A trainable-constant node (an instance of the pset's ephemeral class) holding ``value``."""
    cls = pset.mapping["const"]
    node = cls.__new__(cls)
    node.value = float(value)
    return node


def parse(text: str, pset) -> gp.PrimitiveTree:
    """``from_string``, with numeric literals turned into the pset's trainable constants.

    DEAP's parser makes plain ``Terminal`` nodes for numbers, which are not in the primitive set
    (the Forest refuses them, see ``test_unknown_terminal_raises``); evolved trees hold instances
    of the ephemeral class instead.
    """
    tree = gp.PrimitiveTree.from_string(text, pset)
    for i, node in enumerate(tree):
        if isinstance(node, gp.Terminal) and node.name not in pset.mapping:
            tree[i] = make_constant(pset, node.value)
    return tree


def random_population(pset, n_individuals: int, n_trees: int, seed: int, max_depth: int,
                      min_depth: int = 0) -> list[list[gp.PrimitiveTree]]:
    random.seed(seed)
    return [
        [
            gp.PrimitiveTree(gp.genHalfAndHalf(pset, min_depth, max_depth, type_=pset.ret))
            for _ in range(n_trees)
        ]
        for _ in range(n_individuals)
    ]


def compile_all(individuals, pset):
    return [[gp.compile(tree, pset) for tree in ind] for ind in individuals]


def reference(functions, X: np.ndarray) -> np.ndarray:
    """numpy outputs ``[K, B, A]`` (dtype of X) of compiled trees on shared ``[B, n]`` or
    per-individual ``[K, B, n]`` observations."""
    n_ind, n_out = len(functions), len(functions[0])
    batch = X.shape[-2]
    out = np.empty((n_ind, batch, n_out), dtype=X.dtype)
    with np.errstate(all="ignore"):
        for k, ind in enumerate(functions):
            cols = list((X if X.ndim == 2 else X[k]).T)
            for a, fn in enumerate(ind):
                value = np.asarray(fn(*cols)).astype(X.dtype)
                out[k, :, a] = np.broadcast_to(value, (batch,))
    return out


# Results of these primitives may legitimately differ by an ulp or so between two float64
# implementations (transcendental functions, the sigmoid inside dif, the algebraic form of dif);
# add, sub, mul, div and comparisons are correctly rounded IEEE operations, identical everywhere.
ULP_OPS = frozenset({"sin", "exp", "log", "dif"})
BOOL_OPS = frozenset({"gt", "lt", "and_", "or_"})


def _error_scale(name: str, args, value):
    """Magnitude of one rounding error of ``name``: |value|, or the size of the terms that are
    added (add/sub; for dif the two products, which may cancel, and b - c times the absolute
    rounding of the sigmoid, which is all of 1 - s once s is close to 1)."""
    if name in ("add", "sub"):
        return np.abs(args[0]) + np.abs(args[1])
    if name == "dif":
        a, b, c = args
        s = 1.0 / (1.0 + np.exp(-a))
        return np.abs(s * b) + np.abs((1.0 - s) * c) + np.abs(b - c)
    return np.abs(value)


def node_values(tree, pset, X: np.ndarray, perturb: float = 0.0, signs=None, ops=ULP_OPS):
    """Bottom-up float64 evaluation with the pset's numpy callables.

    Returns (root values ``[B]``, max over the tree's nodes of ``|value|`` per sample, NaN
    counted as inf). With ``perturb``, the result of the i-th node of the tree (bottom-up)
    whose op is in ``ops`` (all ops and constants if ``ops`` is None) moves by
    ``perturb * signs[i] * scale`` (``signs [len(tree), B]`` of +-1, ``scale`` one rounding
    error of that op, see ``_error_scale``): a probe of how sensitive the root is to rounding.
    """
    batch = X.shape[0]
    stack = []
    biggest = np.zeros(batch)
    with np.errstate(all="ignore"):
        for i, node in enumerate(reversed(tree)):
            if isinstance(node, gp.Primitive):
                args = [stack.pop() for _ in range(node.arity)]
                value = np.asarray(pset.context[node.name](*args), dtype=np.float64)
                if perturb and node.name not in BOOL_OPS and (ops is None or node.name in ops):
                    scale = _error_scale(node.name, args, value)
                    value = value + perturb * signs[i] * np.where(np.isfinite(scale), scale, 0)
            elif node.name in pset.arguments:
                value = X[:, pset.arguments.index(node.name)]
            elif is_constant(node):
                value = node.value
                if perturb and ops is None:
                    value = value * (1.0 + perturb * signs[i])
            else:  # named literal (True / False)
                value = pset.context[node.value] if isinstance(node.value, str) else node.value
            value = np.broadcast_to(np.asarray(value, dtype=np.float64), (batch,))
            biggest = np.maximum(biggest, np.where(np.isnan(value), np.inf, np.abs(value)))
            stack.append(value)
    assert len(stack) == 1
    return stack[0], biggest


def close(x: np.ndarray, ref: np.ndarray, tol: float) -> np.ndarray:
    """Elementwise: |x - ref| <= tol * max(1, |ref|), infinities equal with their sign, NaN
    equal to NaN."""
    with np.errstate(all="ignore"):
        err = np.abs(x - ref) <= tol * np.maximum(1.0, np.abs(ref))
    return err | (x == ref) | (np.isnan(x) & np.isnan(ref))


def well_conditioned(individuals, pset, X: np.ndarray, ref: np.ndarray, perturb: float = 1e-12,
                     ops=ULP_OPS, tol: float = 1e-8, patterns: int = 1) -> np.ndarray:
    """Mask ``[K, B, A]`` of samples whose float64 reference moves by at most ``tol`` (relative
    to max(1, |value|)) when every op of ``ops`` is nudged by ``perturb`` roundings, both ways.

    Elsewhere the exact value depends on the last bits of an inexact op (``sin`` of 1e12, a
    ``dif`` that cancels before a division, a ``dif`` result landing exactly on the 1e-6 guard
    of a ``div``): two correct implementations may disagree there, so those samples say nothing
    about the Forest. By default only the ulp-inexact ops are nudged, so exact guard decisions
    on the observations themselves (no inexact op before the guard) stay in the mask; explicit
    trees test the boundaries as well. ``patterns`` random sign patterns are tried (random
    signs may cancel).
    """
    rng = np.random.default_rng(12345)
    mask = np.empty(ref.shape, dtype=bool)
    for k, ind in enumerate(individuals):
        Xk = X if X.ndim == 2 else X[k]
        for a, tree in enumerate(ind):
            # all probes in one batch: each sign pattern, and its opposite (guards flip both ways)
            signs = rng.choice((-1.0, 1.0), size=(len(tree), patterns, 1, len(Xk)))
            signs = np.concatenate([signs, -signs], axis=2).reshape(len(tree), -1)
            probes, _ = node_values(tree, pset, np.tile(Xk, (2 * patterns, 1)), perturb, signs,
                                    ops)
            ok = close(probes.reshape(2 * patterns, len(Xk)), ref[k, :, a], tol)
            mask[k, :, a] = ok.all(axis=0)
    return mask


def assert_matches(out: np.ndarray, ref: np.ndarray, mask: np.ndarray, tol: float,
                   individuals, X: np.ndarray, what: str) -> None:
    bad = mask & ~close(out, ref, tol)
    if bad.any():
        lines = []
        for k, b, a in np.argwhere(bad)[:5]:
            obs = X[b] if X.ndim == 2 else X[k, b]
            lines.append(
                f"  k={k} b={b} a={a}: forest {out[k, b, a]!r}, reference {ref[k, b, a]!r}, "
                f"obs {obs.tolist()}, tree {str(individuals[k][a])[:200]}"
            )
        pytest.fail(f"{what}: {int(bad.sum())} mismatches\n" + "\n".join(lines))


def edge_observations(batch: int, n: int, rng, low: float = -3.0, high: float = 3.0):
    """``[batch, n]``: the first rows are EDGE_VALUES in every feature, the rest mix edge values
    (about half the entries) with uniform values."""
    X = rng.uniform(low, high, size=(batch, n))
    pick = rng.random((batch, n)) < 0.5
    X[pick] = rng.choice(EDGE_VALUES, size=int(pick.sum()))
    m = min(batch, len(EDGE_VALUES))
    X[:m] = np.asarray(EDGE_VALUES[:m])[:, None]
    return X


def require_native():
    """The compiled evaluator must build here (CI has g++): fail loudly, never skip."""
    module = _native.load()
    assert module is not None, f"compiled Forest evaluator unavailable: {_native._state['error']}"
    return module


# tiny chunks for both no-grad evaluators: the torch program's minimum width (16 columns at
# present) and 16 rows of the compiled one, so several chunks with a narrower last one
NO_GRAD_PATHS = {
    "torch": dict(native=False),
    "torch, chunked": dict(native=False, chunk_elements=1),
    "native": dict(native=True),
    "native, chunked": dict(native=True, native_chunk=16),
}


def no_grad_outputs(forest, obs, paths=tuple(NO_GRAD_PATHS)) -> dict[str, torch.Tensor]:
    """Outputs of the no-grad evaluators (torch program and compiled, one chunk and several)."""
    require_native()
    outs = {}
    for name in paths:
        settings_ = NO_GRAD_PATHS[name]
        for attr, value in settings_.items():
            setattr(forest, attr, value)
        try:
            with torch.no_grad():
                outs[name] = call(forest, obs)
        finally:
            for attr in settings_:
                delattr(forest, attr)
        if settings_["native"]:
            assert forest._native_program is not None  # the compiled path really ran
    return outs


@pytest.fixture(params=["torch", "native"])
def evaluator(request, monkeypatch):
    """Run a test's no-grad forwards through the torch program, then the compiled evaluator."""
    native = request.param == "native"
    if native:
        require_native()
    monkeypatch.setattr(Forest, "native", native)
    return request.param


# --- 1. reference equality ----------------------------------------------------------------------
SEEDS = {"gpdqn": 1, "extended": 2, "small_bool": 3, "all": 4}


@pytest.mark.slow
@pytest.mark.parametrize("pset_name", list(PSETS))
def test_forest_matches_numpy_reference_on_random_trees(pset_name):
    """1000 random trees (250 individuals x 4, depth <= 8) against gp.compile, float64: shared
    and per-individual observations, no-grad (one chunk and many chunks) and grad mode."""
    pset = PSETS[pset_name]
    individuals = random_population(pset, 250, 4, seed=SEEDS[pset_name], max_depth=8)
    assert sum(len(t) for ind in individuals for t in ind) > 20_000  # deep trees really made
    forest = Forest(individuals, pset, dtype=F64)
    assert forest.n_nodes == sum(len(t) for ind in individuals for t in ind)
    assert forest.constants.shape == (250, max(1, *forest.n_constants))
    for k, ind in enumerate(individuals):  # row k: individual k's constants in prefix order
        values = [n.value for tree in ind for n in tree if is_constant(n)]
        assert forest.n_constants[k] == len(values)
        assert forest.constants[k, : len(values)].tolist() == values
        assert (forest.constants[k, len(values) :] == 0).all()
    functions = compile_all(individuals, pset)
    rng = np.random.default_rng(7)
    shared = edge_observations(70, N_INPUTS, rng)
    per_ind = np.stack([edge_observations(20, N_INPUTS, rng) for _ in range(250)])
    for X in (shared, per_ind):
        ref = reference(functions, X)
        mask = well_conditioned(individuals, pset, X, ref)
        # the filter removes only a few percent (sin of huge products of +-1e3, dif results
        # landing on a guard, cancellations before a division)
        assert mask.mean() > 0.9, mask.mean()
        obs = torch.as_tensor(X)
        # no-grad: the torch program and the compiled evaluator, each in one chunk and in
        # chunks of 16 (5 chunks of the 70 shared rows, the last one narrower; 2 of the 20 per
        # individual)
        outs = {f"no-grad {k}": v for k, v in no_grad_outputs(forest, obs).items()}
        outs["grad"] = call(forest, obs)
        assert outs["grad"].requires_grad
        outs["grad, obs grad"] = call(forest, obs.clone().requires_grad_())
        for what, out in outs.items():
            assert out.shape == ref.shape and out.dtype == F64
            assert_matches(out.detach().numpy(), ref, mask, 1e-5, individuals, X,
                           f"{pset_name}, obs {tuple(X.shape)}, {what}")
        # the evaluation paths agree with each other much more closely than with numpy (same
        # kernels; only ulps differ, as torch's vectorised sin/sigmoid round a column depending
        # on where it falls in the SIMD loop, i.e. on the chunk width). The compiled evaluator
        # calls the same vector functions where torch has MKL and SLEEF; elsewhere (another
        # libm) it is only held to the numpy tolerance above.
        native_tol = 1e-9 if _uses_torchs_vector_math() else 1e-5
        for what, out in outs.items():
            tol = native_tol if "native" in what else 1e-9
            assert_matches(out.detach().numpy(), outs["no-grad torch"].numpy(), mask, tol,
                           individuals, X, f"{pset_name}, {what} vs no-grad")
        if pset_name == "small_bool":
            assert set(np.unique(outs["no-grad torch"].numpy())) <= {0.0, 1.0}
            assert set(np.unique(outs["no-grad native"].numpy())) <= {0.0, 1.0}


EDGE_TREES = {
    "gpdqn": [
        "div(x0, sub(x1, x1))", "div(x0, x1)", "div(x1, mul(x0, x1))", "div(x0, 0.0)",
        "div(x0, 1e-07)", "div(x0, -1e-06)", "div(x0, 1.000000001e-06)",
        "div(x0, -1.000000001e-06)", "div(1e-07, x0)", "mul(x0, 0.0)", "sin(div(x0, x1))",
        "div(sub(x0, x1), add(x1, x0))", "mul(div(x0, x1), div(x1, x0))",
    ],
    "extended": [
        "log(sub(x0, x0))", "log(x0)", "log(1e-07)", "log(0.0)", "log(-1.000000001e-06)",
        "log(mul(x0, x1))", "exp(mul(x0, x0))", "exp(x0)", "exp(mul(x0, 50.0))",
        "exp(log(x0))", "log(exp(x0))", "div(exp(x0), log(x1))", "log(div(x0, x1))",
        "if_then_else(gt(x0, x1), div(x0, x1), log(x1))",
        "if_then_else(and_(gt(x0, 0.0), or_(False, gt(x0, x1))), x0, exp(x1))",
        "if_then_else(True, log(x0), x1)", "if_then_else(False, x0, div(1.0, x1))",
    ],
    "small_bool": [
        "gt(div(x0, x1), 1e-06)", "and_(gt(x0, x1), or_(gt(0.0, x0), True))", "gt(x0, x0)",
        "gt(x1, div(x0, sub(x1, x1)))", "or_(False, False)", "True",
        "gt(if_then_else(gt(x0, 0.0), x1, x0), 1e-07)",
    ],
    "all": [
        "lt(log(x0), exp(x1))", "if_then_else(lt(x0, x1), exp(x0), log(x1))",
        "sin(log(x0))", "div(log(x0), exp(x1))", "lt(x0, -0.0)",
    ],
}


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("pset_name", list(EDGE_TREES))
def test_protected_edge_cases_match_reference(pset_name, dtype):
    """Explicit trees on all pairs of EDGE_VALUES (zeros, +-1e-7, the 1e-6 guard and its
    neighbours, the exp cap 20, +-50, +-1e3) for (x0, x1): guard decisions are exact in both
    evaluators (the tested values reach the guards through correctly rounded ops only), so the
    tolerance only covers ulps of exp/log/sin. float32 forest vs float32 numpy as well."""
    pset = PSETS[pset_name]
    np_dtype = np.float64 if dtype == torch.float64 else np.float32
    trees = [parse(text, pset) for text in EDGE_TREES[pset_name]]
    for tree in trees:  # a float32 Forest holds float32 constants: so does the reference
        for i, node in enumerate(tree):
            if is_constant(node):
                tree[i] = make_constant(pset, float(np_dtype(node.value)))
    individuals = [[t] for t in trees]
    grid = np.array([(a, b) for a in EDGE_VALUES for b in EDGE_VALUES])
    X = np.concatenate([grid, np.full((len(grid), N_INPUTS - 2), 0.25)], axis=1).astype(np_dtype)
    ref = reference(compile_all(individuals, pset), X)
    forest = Forest(individuals, pset, dtype=dtype)
    obs = torch.as_tensor(X)
    outs = {"grad": call(forest, obs).detach(), **no_grad_outputs(forest, obs)}
    tol = 1e-12 if dtype == torch.float64 else 1e-6
    everywhere = np.ones(ref.shape, dtype=bool)
    for what, out in outs.items():
        assert_matches(out.numpy(), ref, everywhere, tol, individuals, X, f"{pset_name} {what}")
    # the guards really were hit: outputs of exactly 1.0 (div) / 0.0 (log) exist
    if pset_name == "gpdqn":
        assert (outs["grad"].numpy()[0] == 1.0).all()  # div(x0, sub(x1, x1))
        assert (outs["grad"].numpy()[3] == 1.0).all()  # div(x0, 0.0)
    if pset_name == "extended":
        assert (outs["grad"].numpy()[0] == 0.0).all()  # log(sub(x0, x0))
        capped = outs["grad"].numpy()[6]  # exp(mul(x0, x0)): x0 = 50 hits the cap
        np.testing.assert_allclose(capped.max(), np.exp(EXP_MAX), rtol=1e-6)
        assert (capped == capped.max()).sum() >= 4 * len(EDGE_VALUES)  # +-50, +-1e3: all capped


@pytest.mark.slow
def test_float32_forest_matches_float32_reference():
    """float32 Forest vs float32 numpy, gpdqn set, inputs in [-1, 1], 1000 trees of depth <= 8.

    Tolerance: float32 rounds every op by up to u = 2**-24 (6e-8); independent float32
    evaluators (different sigmoid/sin, different but equivalent dif formula, constants rounded
    to float32) differ by those roundings times the condition number of the tree at the sample.
    Samples count as well-conditioned when nudging every node of the float64 reference by one
    float32 rounding (random signs, both ways, three patterns) moves the root by at most 1e-5
    relative to max(1, |value|), and numpy's own float32 result is that close to float64 too;
    there any two float32 evaluators must agree with float64, and with each other, to 1e-4
    (ten times that, for the accumulation of many roundings). The rest (a few percent:
    divisions by cancelling differences, sin of large arguments, saturated sigmoids) are
    skipped.
    """
    pset = PSETS["gpdqn"]
    individuals = random_population(pset, 250, 4, seed=11, max_depth=8)
    X32 = np.random.default_rng(3).uniform(-1, 1, size=(40, N_INPUTS)).astype(np.float32)
    X64 = X32.astype(np.float64)
    functions = compile_all(individuals, pset)
    ref64 = reference(functions, X64)
    ref32 = reference(functions, X32).astype(np.float64)
    mask = well_conditioned(individuals, pset, X64, ref64, perturb=2.0**-24, ops=None, tol=1e-5,
                            patterns=3)
    # and a second, independent sign of good conditioning: numpy float32 agrees with float64
    mask &= np.isfinite(ref64) & close(ref32, ref64, 1e-5)
    assert mask.mean() > 0.9, mask.mean()
    forest = Forest(individuals, pset)  # float32 by default
    assert forest.constants.dtype == torch.float32
    outs = no_grad_outputs(forest, torch.as_tensor(X32), ("torch", "native"))
    for what, out in outs.items():
        out = out.numpy()
        assert out.dtype == np.float32
        out = out.astype(np.float64)
        assert_matches(out, ref64, mask, 1e-4, individuals, X32,
                       f"float32 forest ({what}) vs float64 numpy")
        assert_matches(out, ref32, mask, 1e-4, individuals, X32,
                       f"float32 forest ({what}) vs float32 numpy")


def test_dif_has_no_overflow_or_nan_where_the_formula_is_finite():
    """dif(a, b, c) = sigmoid(a) * b + (1 - sigmoid(a)) * c (docs/design.md, exact semantics).

    The formula is finite (and a convex combination of b and c) for finite b, c; it must not
    overflow through the intermediate b - c, nor turn b = c = +-inf into NaN. (Any rewrite
    through b - c, e.g. ``torch.lerp(c, b, s)`` = b - (b - c) (1 - s), gets -inf for the first
    row, +inf for the second and NaN for the last check.)
    """
    pset = make_pset(3, "gpdqn")
    trees = [parse("dif(x0, x1, x2)", pset)]
    rows = [
        [0.0, 3e38, -3e38],  # float32: b - c overflows, the formula gives 0
        [2.0, -3e38, 3e38],
        [20.0, 1e-3, 1e5],  # saturated sigmoid: exactly b
        [0.0, 1.0, 1.0],
        [3.0, -2.0, 5.0],
    ]
    forest = Forest([trees], pset)
    X = np.asarray(rows, dtype=np.float32)
    ref = reference(compile_all([trees], pset), X)
    assert np.isfinite(ref).all()
    obs = torch.as_tensor(X)
    for what, out in {"grad": call(forest, obs).detach(), **no_grad_outputs(forest, obs)}.items():
        assert_matches(out.numpy().astype(np.float64), ref.astype(np.float64),
                       np.ones(ref.shape, bool), 1e-6, [trees], X, f"dif float32, {what}")
    # both branches overflowed to the same infinity: the formula keeps it, not NaN
    big = Forest([[parse("dif(x0, mul(x1, x1), mul(x2, x2))", pset)]], pset, dtype=F64)
    with np.errstate(over="ignore"):
        Xb = np.array([[0.5, 1e200, -1e200]])
        expected = reference(compile_all(big.individuals, pset), Xb)
    assert np.isposinf(expected).all()
    obs = torch.as_tensor(Xb)
    for what, out in {"grad": call(big, obs).detach(), **no_grad_outputs(big, obs)}.items():
        assert torch.isposinf(out).all(), what


# --- 2. gradients -------------------------------------------------------------------------------
def _t_div(a, b):
    a, b = torch.broadcast_tensors(a, b)
    safe = b.abs() > DIV_EPS
    one = torch.ones_like(b)
    return torch.where(safe, a / torch.where(safe, b, one), one)


def _t_log(a):
    safe = a.abs() > LOG_EPS
    return torch.where(safe, torch.log(torch.where(safe, a.abs(), torch.ones_like(a))),
                       torch.zeros_like(a))


def _t_exp(a):
    # exp(min(a, 20)); at a == 20 exactly the derivative is a matter of convention (the random
    # tests below never land there)
    return torch.exp(torch.clamp(a, max=EXP_MAX))


def _t_dif(a, b, c):
    s = torch.sigmoid(a)
    return s * b + (1 - s) * c


def _t_bool(x):
    return x.to(F64)


TORCH_PRIMITIVES = {
    "add": torch.add,
    "sub": torch.sub,
    "mul": torch.mul,
    "div": _t_div,
    "sin": torch.sin,
    "dif": _t_dif,
    "exp": _t_exp,
    "log": _t_log,
    "gt": lambda a, b: _t_bool(a > b),
    "lt": lambda a, b: _t_bool(a < b),
    "and_": lambda a, b: _t_bool((a != 0) & (b != 0)),
    "or_": lambda a, b: _t_bool((a != 0) | (b != 0)),
    "if_then_else": lambda a, b, c: torch.where(a != 0, b, c),
}
assert set(TORCH_PRIMITIVES) == set(PRIMITIVES)


def torch_tree(tree, pset, X: torch.Tensor, leaves: list[torch.Tensor]) -> torch.Tensor:
    """Independent recursive evaluation of one tree on ``X [B, n]`` (float64).

    ``leaves`` holds one leaf tensor per constant of the tree, in prefix order.
    """
    constants = iter(leaves)
    position = 0

    def walk():
        nonlocal position
        node = tree[position]
        position += 1
        if isinstance(node, gp.Primitive):
            args = [walk() for _ in range(node.arity)]
            return TORCH_PRIMITIVES[node.name](*args)
        if node.name in pset.arguments:
            return X[:, pset.arguments.index(node.name)]
        if is_constant(node):
            return next(constants)
        value = pset.context[node.value] if isinstance(node.value, str) else node.value
        return torch.tensor(float(value), dtype=F64)

    out = walk()
    assert position == len(tree)
    return torch.broadcast_to(out, X.shape[:1])


def autograd_reference(individuals, pset, X: torch.Tensor, W: torch.Tensor):
    """(outputs [K, B, A], d loss / d constants [K, C_max], d loss / d X or None) by per-tree
    torch autograd, loss = sum(outputs * W)."""
    n_ind, n_out = len(individuals), len(individuals[0])
    leaves = [
        [torch.tensor(n.value, dtype=F64, requires_grad=True)
         for tree in ind for n in tree if is_constant(n)]
        for ind in individuals
    ]
    outs = torch.empty((n_ind, X.shape[-2], n_out), dtype=F64)
    loss = torch.zeros((), dtype=F64)
    for k, ind in enumerate(individuals):
        Xk = X if X.dim() == 2 else X[k]
        used = 0
        for a, tree in enumerate(ind):
            n_const = sum(1 for n in tree if is_constant(n))
            value = torch_tree(tree, pset, Xk, leaves[k][used : used + n_const])
            used += n_const
            outs[k, :, a] = value.detach()
            loss = loss + (value * W[k, :, a]).sum()
    flat = [leaf for row in leaves for leaf in row]
    wrt = flat + ([X] if X.requires_grad else [])
    grads = (torch.autograd.grad(loss, wrt, allow_unused=True) if loss.requires_grad
             else [None] * len(wrt))
    grads = [torch.zeros((), dtype=F64) if g is None else g for g in grads]
    c_max = max(1, max(len(row) for row in leaves))
    grad_constants = torch.zeros((n_ind, c_max), dtype=F64)
    i = 0
    for k, row in enumerate(leaves):
        for j in range(len(row)):
            grad_constants[k, j] = grads[i]
            i += 1
    grad_x = (torch.broadcast_to(grads[-1], X.shape) if X.requires_grad else None)
    return outs, grad_constants, grad_x


def assert_grad_close(actual: torch.Tensor, expected: torch.Tensor, what: str) -> None:
    # rtol 1e-8; the absolute floor (1e-12 of the largest entry) only covers entries that are
    # sums over the batch cancelling to ~0, where the rounding of the terms is all that is left.
    scale = max(1.0, float(expected.abs().max()))
    torch.testing.assert_close(actual, expected, rtol=1e-8, atol=1e-12 * scale, msg=what)


@pytest.mark.parametrize("pset_name", list(PSETS))
@pytest.mark.parametrize("per_individual", [False, True], ids=["shared", "per-individual"])
def test_gradients_match_per_tree_autograd(pset_name, per_individual):
    pset = PSETS[pset_name]
    n_ind, n_out, batch = 40, 3, 24
    individuals = random_population(pset, n_ind, n_out, seed=100 + len(pset_name), max_depth=6)
    gen = torch.Generator().manual_seed(5)
    shape = (n_ind, batch, N_INPUTS) if per_individual else (batch, N_INPUTS)
    X = torch.rand(shape, generator=gen, dtype=F64) * 4 - 2
    X.view(-1)[::7] = 0.0  # exact zeros: guards taken (log(x0), div(., x1)), zero gradients
    W = torch.randn((n_ind, batch, n_out), generator=gen, dtype=F64)
    forest = Forest(individuals, pset, dtype=F64)
    for obs_grad in (False, True):
        Xr = X.clone().requires_grad_(obs_grad)
        ref_out, ref_gc, ref_gx = autograd_reference(individuals, pset, Xr, W)
        Xf = X.clone().requires_grad_(obs_grad)
        out = call(forest, Xf)
        torch.testing.assert_close(out.detach(), ref_out, rtol=1e-10, atol=1e-10)
        wrt = [forest.constants] + ([Xf] if obs_grad else [])
        grads = torch.autograd.grad((out * W).sum(), wrt)
        assert_grad_close(grads[0], ref_gc, f"constants (obs grad {obs_grad})")
        if obs_grad:
            assert_grad_close(grads[1], ref_gx, "observations")
    if pset_name == "small_bool":  # bool outputs: constants only reach comparisons
        assert (ref_gc == 0).all()
    else:
        assert (ref_gc != 0).sum() > n_ind  # the comparison is not vacuous


def _forest_fn(forest):
    def fn(constants, obs):
        return functional_call(forest, {"constants": constants}, (obs,), {"shared": obs.dim() == 2})

    return fn


@pytest.mark.parametrize("case", ["random", "protected"])
def test_gradcheck(case):
    """Finite differences agree with the custom backward, w.r.t. constants and observations
    (together and each alone: the backward sweep differs), shared and per-individual inputs.
    Inputs keep away from the guards and kinks (no div in the random set; for the protected
    trees denominators and log arguments stay in [1, 3], exp arguments below 3)."""
    gen = torch.Generator().manual_seed(0)
    if case == "random":
        pset = make_pset(2, ["add", "sub", "mul", "sin", "dif"])
        individuals = random_population(pset, 3, 2, seed=3, max_depth=4, min_depth=2)
        low, high = -1.0, 1.0
    else:
        pset = make_pset(2, list(PRIMITIVES))
        texts = [
            ["div(sin(x0), add(x1, 0.5))", "log(mul(x1, 1.5))"],
            ["exp(mul(x0, 0.7))", "dif(mul(x0, -0.3), div(0.9, x1), exp(x0))"],
            ["if_then_else(gt(x0, 0.3), mul(x1, -0.4), sin(mul(x0, 2.0)))",
             "div(log(add(x1, 0.2)), add(exp(x0), 0.1))"],
        ]
        individuals = [[parse(t, pset) for t in row] for row in texts]
        low, high = 1.0, 2.0
    forest = Forest(individuals, pset, dtype=F64)
    fn = _forest_fn(forest)
    constants = forest.constants.detach().clone()
    shared = low + (high - low) * torch.rand((5, 2), generator=gen, dtype=F64)
    per_ind = low + (high - low) * torch.rand((3, 4, 2), generator=gen, dtype=F64)
    if case == "protected":  # x0 in [-1, 1] (away from the 0.3 threshold), x1 in [1, 2]
        shared[:, 0] = torch.linspace(-1, 1, 5, dtype=F64)
        per_ind[..., 0] = torch.linspace(-0.95, 0.85, 4, dtype=F64)
    for obs in (shared, per_ind):
        for c_grad, x_grad in ((True, True), (True, False), (False, True)):
            c = constants.clone().requires_grad_(c_grad)
            x = obs.clone().requires_grad_(x_grad)
            assert torch.autograd.gradcheck(fn, (c, x), eps=1e-6, atol=1e-6, rtol=1e-5)


# --- 3. independence ----------------------------------------------------------------------------
def test_individuals_are_independent_and_padding_gets_no_gradient():
    pset = PSETS["all"]
    individuals = random_population(pset, 12, 2, seed=21, max_depth=5)
    individuals[3] = [parse("add(x0, x1)", pset), parse("x2", pset)]  # no constants at all
    forest = Forest(individuals, pset, dtype=F64)
    assert forest.n_constants[3] == 0
    assert len(set(forest.n_constants)) > 2  # rows with different amounts of padding
    gen = torch.Generator().manual_seed(1)
    X = torch.rand((12, 9, N_INPUTS), generator=gen, dtype=F64) * 2 - 1
    X.requires_grad_()
    W = torch.randn((12, 9, 2), generator=gen, dtype=F64)
    columns = torch.arange(forest.constants.shape[1])
    pad = columns[None, :] >= torch.tensor(forest.n_constants)[:, None]
    assert pad.any()
    out = call(forest, X)
    for k in range(12):
        for with_obs in (False, True):
            wrt = [forest.constants, X] if with_obs else [forest.constants]
            grads = torch.autograd.grad((out[k] * W[k]).sum(), wrt, retain_graph=True)
            others = torch.arange(12) != k
            assert (grads[0][others] == 0).all(), k
            assert (grads[0][pad] == 0).all(), k
            assert torch.isfinite(grads[0]).all()
            if with_obs:
                assert (grads[1][others] == 0).all(), k
    # a loss over everybody: still no gradient in the padding, gradients reach the constants
    forest.constants.grad = None
    (call(forest, X.detach()) * W).sum().backward()
    assert (forest.constants.grad[pad] == 0).all()
    assert (forest.constants.grad[~pad] != 0).any()


# --- 4. properties (hypothesis) -----------------------------------------------------------------
MAGNITUDES = [0.0, 1e-30, -1e-30, 1e-7, -1e-7, 1e-6, -1e-6, 0.3, -0.7, 1.0, -1.0, 3.0,
              1e3, -1e3, 1e4, -1e4]
PROPERTY_PSETS = {"gpdqn": make_pset(3, "gpdqn"), "extended": make_pset(3, "extended")}
PROPERTY_BATCH = 8


@settings(max_examples=40, deadline=None, derandomize=True)
@given(
    pset_name=st.sampled_from(sorted(PROPERTY_PSETS)),
    seed=st.integers(0, 2**32 - 1),
    values=st.lists(st.sampled_from(MAGNITUDES), min_size=3 * PROPERTY_BATCH,
                    max_size=3 * PROPERTY_BATCH),
)
def test_property_no_nan_and_finite_when_reference_is_moderate(pset_name, seed, values):
    """Extreme but finite inputs on random trees (depth <= 6).

    * float64 outputs are never NaN where every node of the float64 reference is finite;
    * where every node of the reference stays below 1e15 in magnitude, outputs (float64 and
      float32) and float64 constant gradients are finite. Bigger intermediate values can
      overflow for real (a product chain of 1e4's exceeds 3.4e38 in float32: IEEE behaviour,
      not a Forest fault), so those samples are dropped, and examples with none left are
      discarded with ``assume``.
    Float32 gradients are not checked: d div(a, b)/db = -a/b^2 reaches 1e27 with moderate a and
    b just above the guard, so float32 adjoints can overflow without any value doing so.
    """
    pset = PROPERTY_PSETS[pset_name]
    individuals = random_population(pset, 4, 2, seed=seed, max_depth=6)
    X = np.asarray(values, dtype=np.float64).reshape(PROPERTY_BATCH, 3)
    biggest = np.zeros((4, PROPERTY_BATCH, 2))
    for k, ind in enumerate(individuals):
        for a, tree in enumerate(ind):
            _, biggest[k, :, a] = node_values(tree, pset, X)
    forest = Forest(individuals, pset, dtype=F64)
    out = call(forest, torch.as_tensor(X)).detach().numpy()
    assert not np.isnan(out[np.isfinite(biggest)]).any()

    rows = (biggest < 1e15).all(axis=(0, 2))
    assume(rows.any())
    moderate = torch.as_tensor(X[rows])
    out = call(forest, moderate)
    assert torch.isfinite(out).all()
    out.sum().backward()
    assert torch.isfinite(forest.constants.grad).all()
    forest32 = Forest(individuals, pset)
    with torch.no_grad():
        assert torch.isfinite(call(forest32, moderate.float())).all()


F32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
NUMERATOR = st.floats(-1e6, 1e6, width=32)
_EPS32 = float(np.float32(DIV_EPS))  # float32 nearest to 1e-6 (just below): still guarded
GUARDED = st.floats(-_EPS32, _EPS32, width=32)


@settings(max_examples=30, deadline=None, derandomize=True)
@given(data=st.lists(st.tuples(NUMERATOR, F32, F32, GUARDED), min_size=1, max_size=16))
def test_property_protected_primitives_are_finite_in_float32(data):
    """div, log and exp alone, on variables and on constants, on arbitrary finite float32 values:
    finite outputs and finite gradients (w.r.t. constants and observations). A div numerator is
    kept within 1e6 (|a / b| < 1e12 and |a / b^2| < 1e18 then fit in float32; beyond that the
    quotient itself overflows, which no guard can prevent). Denominators in the guard region
    give exactly 1.0 with zero gradients."""
    pset = make_pset(4, ["div", "log", "exp"])
    texts = ["div(x0, x1)", "div(0.5, x1)", "div(x0, 0.5)", "log(x2)", "log(0.5)", "exp(x2)",
             "exp(0.5)", "div(x2, x3)", "div(0.5, 0.5)"]
    trees = [parse(t, pset) for t in texts]
    n = len(data)
    individuals = [copy.deepcopy(trees) for _ in range(n)]
    forest = Forest(individuals, pset)
    # constants in prefix order: div(c0, x1), div(x0, c1), log(c2), exp(c3), div(c4, c5)
    values = torch.tensor(data, dtype=torch.float32)  # columns: numerator, any, any, guarded
    num, any1, any2, guarded = values.unbind(1)
    with torch.no_grad():
        forest.constants.copy_(torch.stack([num, any1, any2, any2, num, guarded], dim=1))
    X = torch.stack([num, any1, any2, guarded], dim=1)[:, None, :].clone().requires_grad_()
    out = call(forest, X)
    assert torch.isfinite(out).all()
    assert (out[:, 0, 7] == 1.0).all()  # div(x2, x3): x3 in the guard region
    assert (out[:, 0, 8] == 1.0).all()
    g_const, g_x = torch.autograd.grad(out.sum(), [forest.constants, X])
    assert torch.isfinite(g_const).all() and torch.isfinite(g_x).all()
    assert (g_x[..., 3] == 0).all() and (g_const[:, 5] == 0).all()  # guarded denominators


# --- 5. write-back ------------------------------------------------------------------------------
def _constant_values(tree):
    return [node.value for node in tree if is_constant(node)]


def test_write_back_reproduces_trained_outputs(evaluator):
    pset = PSETS["gpdqn"]
    individuals = random_population(pset, 20, 3, seed=8, max_depth=5, min_depth=1)
    skeleton = [[[n.name for n in tree if not is_constant(n)] for tree in ind]
                for ind in individuals]
    before = [[_constant_values(t) for t in ind] for ind in individuals]
    forest = Forest(individuals, pset)
    gen = torch.Generator().manual_seed(0)
    X = torch.rand((20, 32, N_INPUTS), generator=gen) * 2 - 1
    target = torch.randn((20, 32, 3), generator=gen)
    opt = torch.optim.Adam(forest.parameters(), lr=0.05)
    for _ in range(5):
        opt.zero_grad()
        ((call(forest, X) - target) ** 2).mean().backward()
        opt.step()
    with torch.no_grad():
        forest.constants.add_(1e-3 * torch.randn(forest.constants.shape, generator=gen))
        trained = call(forest, X)
    trained_grad = call(forest, X).detach()

    assert forest.write_back() is forest.individuals
    # updated in place: the caller's own lists of trees now hold the trained constants
    assert all(a is b for a, b in zip(forest.individuals, individuals, strict=True))
    rebuilt = Forest(individuals, pset)
    with torch.no_grad():
        assert torch.equal(call(rebuilt, X), trained)
    assert torch.equal(call(rebuilt, X).detach(), trained_grad)
    columns = torch.arange(forest.constants.shape[1])
    real = columns[None, :] < torch.tensor(forest.n_constants)[:, None]
    assert torch.equal(rebuilt.constants[real], forest.constants[real])
    assert (rebuilt.constants[~real] == 0).all()  # the noise in the padding is not written

    changed = 0
    for k, ind in enumerate(individuals):
        values = [v for tree in ind for v in _constant_values(tree)]
        assert values == forest.constants[k, : forest.n_constants[k]].tolist()
        for a, tree in enumerate(ind):
            assert [n.name for n in tree if not is_constant(n)] == skeleton[k][a]
            text = str(tree)
            for old, new in zip(before[k][a], _constant_values(tree), strict=True):
                assert repr(new) in text
                changed += old != new
    assert changed > 0.9 * sum(forest.n_constants)


def test_write_back_does_not_touch_shared_nodes():
    """Two individuals sharing node objects (a shallow tree copy) get their own constants."""
    pset = PSETS["gpdqn"]
    tree = parse("add(mul(x0, 0.25), sub(x1, -0.5))", pset)
    twin = gp.PrimitiveTree(tree[:])  # same node objects
    original_nodes = list(tree)
    forest = Forest([[tree], [twin]], pset, dtype=F64)
    with torch.no_grad():
        forest.constants.copy_(torch.tensor([[1.5, 2.5], [-3.0, 4.0]], dtype=F64))
    forest.write_back()
    assert _constant_values(tree) == [1.5, 2.5]
    assert _constant_values(twin) == [-3.0, 4.0]
    assert [n.value for n in original_nodes if is_constant(n)] == [0.25, -0.5]
    assert str(tree) == "add(mul(x0, 1.5), sub(x1, 2.5))"
    X = torch.tensor([[2.0, 1.0, 0.0, 0.0]], dtype=F64)
    rebuilt = Forest([[tree], [twin]], pset, dtype=F64)
    assert rebuilt(X, shared=True).flatten().tolist() == [1.5, -9.0]


# --- 6. shapes, errors, single terminals, dtype moves, copies --------------------------------
@pytest.fixture
def small_forest():
    pset = PSETS["gpdqn"]
    individuals = random_population(pset, 5, 3, seed=4, max_depth=4, min_depth=1)
    return Forest(individuals, pset), pset


def test_shapes(small_forest, evaluator):
    forest, _ = small_forest
    gen = torch.Generator().manual_seed(0)
    shared = torch.randn((7, N_INPUTS), generator=gen)
    assert forest(shared, shared=True).shape == (5, 7, 3)
    nested = torch.randn((5, 2, 6, N_INPUTS), generator=gen)
    out = forest(nested)
    assert out.shape == (5, 2, 6, 3)
    torch.testing.assert_close(out, forest(nested, shared=False), rtol=0, atol=0)
    flat = forest(nested.reshape(5, 12, N_INPUTS))
    torch.testing.assert_close(out, flat.reshape(5, 2, 6, 3), rtol=0, atol=0)
    # shared observations == the same observations given to every individual
    torch.testing.assert_close(forest(shared, shared=True),
                               forest(shared.expand(5, 7, N_INPUTS)), rtol=0, atol=0)
    # shared nested batch dims; [K, n]: one observation per individual (said explicitly)
    torch.testing.assert_close(forest(nested[0], shared=True),
                               forest(nested[0].expand(5, 2, 6, N_INPUTS)), rtol=0, atol=0)
    torch.testing.assert_close(forest(nested[:, 0, 0], shared=False), out[:, 0, 0],
                               rtol=0, atol=0)
    with torch.no_grad():
        assert forest(nested).shape == (5, 2, 6, 3)
        assert forest(torch.zeros((0, N_INPUTS)), shared=True).shape == (5, 0, 3)
        assert forest(torch.zeros((5, 0, N_INPUTS))).shape == (5, 0, 3)
    assert forest(shared.double(), shared=True).dtype == torch.float32  # the forest's dtype


def test_bad_observations_raise(small_forest):
    forest, _ = small_forest
    with pytest.raises(ValueError, match="4 features"):
        forest(torch.zeros((7, N_INPUTS + 1)), shared=True)
    with pytest.raises(ValueError, match="leading dim must be the 5 individuals"):
        forest(torch.zeros((6, 7, N_INPUTS)))
    with pytest.raises(ValueError, match="leading dim must be the 5 individuals"):
        forest(torch.zeros(N_INPUTS))
    with pytest.raises(ValueError, match="pass shared=True"):  # [B, n] is never guessed shared
        forest(torch.zeros((7, N_INPUTS)))
    with pytest.raises(ValueError, match="could be read two ways"):  # [K, n]: which reading?
        forest(torch.zeros((5, N_INPUTS)))


def test_bad_populations_raise():
    pset = PSETS["gpdqn"]
    t = parse("add(x0, 0.5)", pset)
    with pytest.raises(ValueError, match="at least one individual"):
        Forest([], pset)
    with pytest.raises(ValueError, match="same non-zero number of trees"):
        Forest([[t, t], [t]], pset)
    with pytest.raises(ValueError, match="same non-zero number of trees"):
        Forest([[]], pset)
    with pytest.raises(TypeError, match="single PrimitiveTree"):
        Forest([t], pset)
    with pytest.raises(TypeError, match="single PrimitiveTree"):
        Forest([[t], t], pset)
    with pytest.raises(ValueError, match="floating dtype"):
        Forest([[t]], pset, dtype=torch.int64)


def test_unknown_primitive_raises():
    pset = make_pset(2, "gpdqn")
    pset.addPrimitive(np.maximum, [float, float], float, name="maximum")
    tree = parse("add(maximum(x0, x1), x0)", pset)
    with pytest.raises(ValueError, match="primitive 'maximum' has no Forest kernel"):
        Forest([[tree]], pset)


def test_unknown_terminal_raises():
    pset = PSETS["gpdqn"]
    other = make_pset(6, "gpdqn")
    with pytest.raises(ValueError, match="terminal 'x5' is not in the primitive set"):
        Forest([[gp.PrimitiveTree.from_string("add(x0, x5)", other)]], pset)
    # DEAP's own parser makes plain Terminals for numbers: refused with the same clear error
    with pytest.raises(ValueError, match="terminal '0.5' is not in the primitive set"):
        Forest([[gp.PrimitiveTree.from_string("add(x0, 0.5)", pset)]], pset)


def test_single_terminal_trees(evaluator):
    pset = PSETS["gpdqn"]
    individuals = [
        [parse("0.25", pset), parse("x1", pset)],
        [parse("x0", pset), parse("x0", pset)],
        [parse("x3", pset), parse("-2.0", pset)],
    ]
    forest = Forest(individuals, pset, dtype=F64)
    assert forest.n_constants == [1, 0, 1]
    X = torch.tensor([[1.0, 2.0, 3.0, 4.0], [-1.0, -2.0, -3.0, -4.0]], dtype=F64)
    expected = torch.tensor([
        [[0.25, 2.0], [0.25, -2.0]],
        [[1.0, 1.0], [-1.0, -1.0]],
        [[4.0, -2.0], [-4.0, -2.0]],
    ], dtype=F64)
    with torch.no_grad():
        assert torch.equal(call(forest, X), expected)
    Xg = X.clone().requires_grad_()
    out = call(forest, Xg)
    assert torch.equal(out.detach(), expected)
    W = torch.arange(12, dtype=F64).reshape(3, 2, 2)
    g_const, g_x = torch.autograd.grad((out * W).sum(), [forest.constants, Xg])
    assert g_const.tolist() == [[0.0 + 2.0], [0.0], [9.0 + 11.0]]
    # shared inputs: sum over individuals; both trees "x0" of individual 1 accumulate
    expected_gx = torch.zeros_like(X)
    for b in range(2):
        expected_gx[b, 1] += W[0, b, 1]
        expected_gx[b, 0] += W[1, b, 0] + W[1, b, 1]
        expected_gx[b, 3] += W[2, b, 0]
    assert torch.equal(g_x, expected_gx)
    # constants-only backward (a different sweep) gives the same constant gradients
    g_only, = torch.autograd.grad((call(forest, X) * W).sum(), [forest.constants])
    assert torch.equal(g_only, g_const)

    bool_pset = PSETS["small_bool"]
    literal = Forest([[parse("True", bool_pset)], [parse("False", bool_pset)]], bool_pset)
    assert call(literal, X.float()).tolist() == [[[1.0], [1.0]], [[0.0], [0.0]]]


@pytest.mark.parametrize("move", ["double", "to"])
def test_dtype_moves_carry_the_program(small_forest, move, evaluator):
    forest, pset = small_forest
    moved = forest.double() if move == "double" else forest.to(torch.float64)
    assert moved is forest and forest.constants.dtype == F64
    direct = Forest(forest.individuals, pset, dtype=F64)
    with torch.no_grad():
        direct.constants.copy_(forest.constants)
    X = torch.randn((6, N_INPUTS), dtype=F64, generator=torch.Generator().manual_seed(2))
    out = call(forest, X)  # grad path: sub's weights etc. must have moved too
    assert out.dtype == F64
    torch.testing.assert_close(out, call(direct, X), rtol=0, atol=0)
    with torch.no_grad():
        torch.testing.assert_close(call(forest, X), call(direct, X), rtol=0, atol=0)
    out.sum().backward()
    assert forest.constants.grad.dtype == F64
    forest.float()
    assert call(forest, X).dtype == torch.float32


def test_deepcopy_is_independent(small_forest):
    forest, _ = small_forest
    X = torch.randn((6, N_INPUTS), generator=torch.Generator().manual_seed(3))
    before = call(forest, X).detach()
    clone = copy.deepcopy(forest)
    torch.testing.assert_close(call(clone, X), call(forest, X), rtol=0, atol=0)
    with torch.no_grad():
        clone.constants.add_(1.0)
    assert torch.equal(call(forest, X).detach(), before)
    assert not torch.equal(call(clone, X).detach(), before)
    strings = [[str(t) for t in ind] for ind in forest.individuals]
    clone.write_back()
    assert [[str(t) for t in ind] for ind in forest.individuals] == strings
    assert [[str(t) for t in ind] for ind in clone.individuals] != strings
    call(clone, X).sum().backward()
    assert forest.constants.grad is None
    # the state dict carries the constants
    forest.load_state_dict(clone.state_dict())
    torch.testing.assert_close(call(forest, X), call(clone, X), rtol=0, atol=0)


# --- 7. the compiled no-grad evaluator (gp_torchrl.native) ---------------------------------
def _same(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Elementwise bitwise-equal values (NaN equal to NaN)."""
    return (a == b) | (torch.isnan(a) & torch.isnan(b))


def _uses_torchs_vector_math() -> bool:
    """Whether the build calls the functions torch's own kernels call (MKL VML, SLEEF)."""
    flags = _native._vector_flags()
    return "-DGP_MKL_VML" in flags and any(f.startswith("-DGP_SLEEF_") for f in flags)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
@pytest.mark.parametrize("per_individual", [False, True], ids=["shared", "per-individual"])
@pytest.mark.parametrize("pset_name", list(PSETS))
def test_native_matches_torch_path(pset_name, per_individual, dtype):
    """Random trees of every primitive set on edge observations (zeros, guards, caps, huge
    values), 70 rows (not a multiple of any chunk): compiled vs torch no-grad outputs.

    * Without sin/exp/log/dif (the "small" set) every op is correctly rounded in both: equal
      bit for bit, NaN and infinities included.
    * Otherwise equal to a few roundings wherever the float64 reference is well-conditioned
      (the torch path rounds its SIMD tails with scalar functions, an ulp apart; without MKL
      the compiled evaluator's sin/log are std::'s), and, where the build calls torch's own
      vector functions (MKL VML, SLEEF), bitwise equal almost everywhere.
    """
    require_native()
    pset = PSETS[pset_name]
    n_ind = 60
    individuals = random_population(pset, n_ind, 3, seed=40 + SEEDS[pset_name], max_depth=7)
    rng = np.random.default_rng(17)
    if per_individual:
        X = np.stack([edge_observations(70, N_INPUTS, rng) for _ in range(n_ind)])
    else:
        X = edge_observations(70, N_INPUTS, rng)
    np_dtype = np.float64 if dtype == torch.float64 else np.float32
    X = X.astype(np_dtype)
    forest = Forest(individuals, pset, dtype=dtype)
    outs = no_grad_outputs(forest, torch.as_tensor(X))
    torch_out, native = outs["torch"], outs["native"]
    assert native.dtype == dtype and native.shape == (n_ind, 70, 3)
    assert native.is_contiguous()
    # chunking never changes the compiled evaluator's results (every element takes the same
    # vector code wherever it sits in a chunk)
    assert _same(outs["native, chunked"], native).all()
    same = _same(native, torch_out)
    assert (torch.isnan(native) == torch.isnan(torch_out)).float().mean() > 0.999
    if pset_name == "small_bool":
        assert same.all(), f"{int((~same).sum())} outputs differ"
        return
    if _uses_torchs_vector_math():
        assert same.float().mean() > 0.99, same.float().mean()
    X64 = X.astype(np.float64)
    ref = reference(compile_all(individuals, pset), X64)
    if dtype == torch.float64:
        mask = well_conditioned(individuals, pset, X64, ref)
        tol = 1e-12
    else:  # float32 roundings nudged everywhere, as in test_float32_forest_matches...
        mask = well_conditioned(individuals, pset, X64, ref, perturb=2.0**-24, ops=None,
                                tol=1e-5, patterns=3)
        tol = 1e-4
    assert mask.mean() > 0.8, mask.mean()
    assert_matches(native.numpy().astype(np.float64), torch_out.numpy().astype(np.float64),
                   mask, tol, individuals, X, f"{pset_name}: native vs torch path")


def test_native_chunks_rows_and_layouts_agree():
    """The same rows give bitwise the same outputs whatever the chunk size (1 row, primes,
    exactly the batch, larger than it), the batch size (one row at a time) and the layout
    (shared [B, n], the same rows given to every individual [K, B, n], nested batch dims)."""
    require_native()
    pset = PSETS["all"]
    individuals = random_population(pset, 7, 2, seed=9, max_depth=6)
    forest = Forest(individuals, pset, dtype=F64)
    X = torch.as_tensor(edge_observations(37, N_INPUTS, np.random.default_rng(2)))
    with torch.no_grad():
        base = call(forest, X)
        for chunk in (1, 3, 16, 37, 1000):
            forest.native_chunk = chunk
            assert _same(call(forest, X), base).all(), chunk
        del forest.native_chunk
        rows = torch.cat([call(forest, X[b : b + 1]) for b in range(len(X))], dim=1)
        assert _same(rows, base).all()
        shared_k = call(forest, X.expand(7, *X.shape))
        assert _same(shared_k, base).all()
        nested = call(forest, X[:36].reshape(1, 4, 9, N_INPUTS).expand(7, 4, 9, N_INPUTS))
        assert nested.shape == (7, 4, 9, 2)
        assert _same(nested.reshape(7, 36, 2), base[:, :36]).all()
        # a non-contiguous batch and other dtypes of observations
        assert _same(call(forest, X.t().contiguous().t()), base).all()
        assert call(forest, X.float()).dtype == F64


def test_native_single_nodes_and_literals():
    """One-node trees (variables, constants, literals), constant-only subtrees, and every
    primitive alone: the compiled evaluator against the torch path, float32 and float64."""
    require_native()
    pset = PSETS["all"]
    texts = ["x0", "x3", "0.25", "True", "False", "add(0.5, -1.5)", "if_then_else(True, x1, x2)",
             "and_(gt(x0, x1), lt(x2, x3))", "or_(False, lt(x0, 0.0))", "sin(x0)", "exp(x1)",
             "log(x2)", "div(x0, x3)", "dif(x0, x1, x2)", "sub(x3, x3)", "mul(x1, -2.0)"]
    individuals = [[parse(t, pset), parse(t, pset)] for t in texts]
    grid = np.array([(a, b) for a in EDGE_VALUES for b in EDGE_VALUES])
    X = np.concatenate([grid, grid[::-1]], axis=1)
    for dtype in (F64, torch.float32):
        forest = Forest(individuals, pset, dtype=dtype)
        obs = torch.as_tensor(X).to(dtype)
        outs = no_grad_outputs(forest, obs)
        assert _same(outs["native"], outs["native, chunked"]).all()
        native, expected = outs["native"], outs["torch"]
        if _uses_torchs_vector_math():
            assert _same(native, expected).float().mean() > 0.999
        # one op each: within a few roundings of its result or of its arguments' size
        # (dif: s b + (1 - s) c with |b - c| up to 2e3)
        assert (torch.isnan(native) == torch.isnan(expected)).all()
        finite = torch.isfinite(expected)
        assert torch.equal(native[~finite], expected[~finite])
        scale = expected.abs() + obs.abs().sum(dim=1, keepdim=True).clamp(min=1.0)
        error = (native - expected).abs()[finite]
        assert (error <= 8 * torch.finfo(dtype).eps * scale[finite]).all(), error.max()
        assert torch.equal(outs["native"][0, :, 0], obs[:, 0])
        assert (outs["native"][2] == torch.tensor(0.25, dtype=dtype)).all()
        assert (outs["native"][3] == 1.0).all() and (outs["native"][4] == 0.0).all()


def test_native_follows_new_constants_and_copies():
    """The compiled program reads the constants at every call (in-place updates,
    functional_call) and survives deepcopy (its arrays' addresses are taken anew)."""
    require_native()
    pset = PSETS["gpdqn"]
    individuals = random_population(pset, 6, 2, seed=12, max_depth=5, min_depth=2)
    forest = Forest(individuals, pset, dtype=F64)
    X = torch.randn((9, N_INPUTS), dtype=F64, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        before = call(forest, X)
        forest.constants.mul_(-1.5)
        after = call(forest, X)
        assert not torch.equal(before, after)
        forest.native = False
        torch.testing.assert_close(after, call(forest, X), rtol=1e-10, atol=1e-10)
        del forest.native
        other = forest.constants * 0.5
        called = functional_call(forest, {"constants": other}, (X,), {"shared": X.dim() == 2})
        forest.native = False
        expected = functional_call(forest, {"constants": other}, (X,), {"shared": X.dim() == 2})
        del forest.native
        torch.testing.assert_close(called, expected, rtol=1e-10, atol=1e-10)
        clone = copy.deepcopy(forest)
        assert clone._native_program.code_ptr != forest._native_program.code_ptr
        assert torch.equal(call(clone, X), after)
        clone.constants.add_(1.0)
        assert torch.equal(call(forest, X), after)
        assert not torch.equal(call(clone, X), after)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
def test_numpy_forward_gives_forwards_outputs(dtype):
    """Forest.numpy_forward (the direct assessment loop's): numpy observations ``[K * rows, n]``
    -> the very ``[K, rows, A]`` outputs of ``forward`` on ``[K, rows, n]`` (the same compiled
    evaluator), float32 observations converted as forward converts them; constants as bound;
    a wrong shape raises; None where forward would not run the compiled evaluator."""
    require_native()
    pset = PSETS["all"]
    k, rows = 7, 5
    forest = Forest(random_population(pset, k, 3, seed=21, max_depth=6), pset, dtype=dtype)
    rng = np.random.default_rng(3)
    X = np.stack([edge_observations(rows, N_INPUTS, rng) for _ in range(k)]).astype(np.float32)
    forward = forest.numpy_forward(rows)
    out = forward(X.reshape(k * rows, N_INPUTS))
    with torch.no_grad():
        expected = call(forest, torch.as_tensor(X).to(dtype))
    assert out.shape == (k, rows, 3)
    assert out.dtype == (np.float64 if dtype == F64 else np.float32)
    assert _same(torch.from_numpy(out.copy()), expected).all()
    other = X[::-1].copy()
    again = forward(other.reshape(k * rows, N_INPUTS))
    assert again is out  # the output array is reused
    with torch.no_grad():
        expected_other = call(forest, torch.as_tensor(other).to(dtype))
        assert _same(torch.from_numpy(again.copy()), expected_other).all()
    with pytest.raises(ValueError, match="shape"):
        forward(X.reshape(k * rows, N_INPUTS)[:-1])
    with pytest.raises(ValueError, match="shape"):
        forward(X)  # [K, rows, n]: the flat layout is required
    forest.native = False
    assert forest.numpy_forward(rows) is None


@pytest.mark.parametrize("pset_name", ["gpdqn", "all"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["f32", "f64"])
def test_compiled_gradients_equal_the_torch_sweep_bit_for_bit(pset_name, dtype, monkeypatch):
    """Gradients to the constants alone (DQN's updates) run the compiled value buffer and
    reverse sweep (``native_grad``): the very outputs and gradients of the torch program and
    its hand-written sweep, on batches whose sizes put torch's sigmoid both in and past its
    vector loop, shared and per-individual observations, edge values included."""
    require_native()
    exact = _uses_torchs_vector_math()  # else std:: functions: a few roundings apart
    calls = []
    real = _native.evaluate_rows
    monkeypatch.setattr(_native, "evaluate_rows", lambda *a: (calls.append(1), real(*a))[1])
    pset = PSETS[pset_name]
    rng = np.random.default_rng(7)
    compiled_runs = 0
    for seed, k, batch in [(1, 1, 1), (2, 5, 3), (3, 9, 16), (4, 4, 33), (5, 13, 64), (6, 3, 130)]:
        forest = Forest(random_population(pset, k, 3, seed=seed, max_depth=6), pset, dtype=dtype)
        for shared in (False, True):
            shape = (batch,) if shared else (k, batch)
            X = torch.as_tensor(np.stack([edge_observations(batch, N_INPUTS, rng)
                                          for _ in range(1 if shared else k)]), dtype=dtype)
            X = X.reshape(*shape, N_INPUTS)
            weight = torch.as_tensor(rng.normal(size=(k, batch, 3)), dtype=dtype)
            results = []
            for native_grad in (False, True):
                forest.native_grad = native_grad
                forest.constants.grad = None
                before = len(calls)
                out = call(forest, X)
                compiled_runs += len(calls) - before
                assert (len(calls) > before) == native_grad
                (torch.nan_to_num(out, nan=0.0, posinf=1e6, neginf=-1e6) * weight).sum().backward()
                results.append((out.detach(), forest.constants.grad.clone()))
            (out_t, grad_t), (out_c, grad_c) = results
            if exact:
                assert _same(out_c, out_t).all()
                assert _same(grad_c, grad_t).all(), (seed, shared)
            else:
                torch.testing.assert_close(out_c, out_t, rtol=1e-4, atol=1e-6, equal_nan=True)
                torch.testing.assert_close(grad_c, grad_t, rtol=1e-4, atol=1e-5, equal_nan=True)
    assert compiled_runs == 12
    # gradients to the observations: the torch program
    forest.native_grad = True
    before = len(calls)
    call(forest, torch.randn(3, N_INPUTS, dtype=dtype, requires_grad=True)).sum().backward()
    assert len(calls) == before


def test_native_is_only_used_without_gradients(monkeypatch):
    """Grad mode with a trainable constant or observation: autograd (the torch program, or for
    gradients to the constants alone the compiled one of the next test), not the no-grad
    evaluator. No grad mode, or nothing that requires grad: the compiled one. Other devices
    and dtypes: torch."""
    require_native()
    calls = []
    real = _native.evaluate
    monkeypatch.setattr(_native, "evaluate", lambda *a: (calls.append(1), real(*a))[1])
    pset = PSETS["gpdqn"]
    forest = Forest(random_population(pset, 3, 2, seed=5, max_depth=4), pset)
    X = torch.randn((4, N_INPUTS))
    assert call(forest, X).requires_grad and not calls
    assert call(forest, X.requires_grad_()).requires_grad and not calls
    with torch.no_grad():
        call(forest, X)
    assert len(calls) == 1
    forest.constants.requires_grad_(False)
    assert not call(forest, X.detach()).requires_grad and len(calls) == 2
    assert call(forest, X.detach().requires_grad_()).requires_grad and len(calls) == 2
    with torch.inference_mode():
        call(forest, X.detach())
    assert len(calls) == 3
    assert forest._native_module(torch.zeros(1, device="meta")) is None
    assert forest._native_module(torch.zeros(1, dtype=torch.float16)) is None
    forest.native = False
    with torch.no_grad():
        call(forest, X)
    assert len(calls) == 3


def test_native_disabled_by_environment(monkeypatch):
    """GP_TORCHRL_NATIVE=0 (read once, at the first forward that asks): the torch path, with
    the same outputs."""
    require_native()
    pset = PSETS["extended"]
    forest = Forest(random_population(pset, 8, 2, seed=6, max_depth=5), pset, dtype=F64)
    X = torch.randn((11, N_INPUTS), dtype=F64, generator=torch.Generator().manual_seed(4))
    with torch.no_grad():
        native = call(forest, X)
    for value in ("0", "false", "OFF"):
        monkeypatch.setenv(_native.ENV_VAR, value)
        monkeypatch.setitem(_native._state, "enabled", None)
        monkeypatch.setattr(_native, "evaluate", None)  # calling it would raise
        fresh = Forest(forest.individuals, pset, dtype=F64)
        with torch.no_grad():
            out = call(fresh, X)
        assert fresh._native_program is None
        torch.testing.assert_close(out, native, rtol=1e-10, atol=1e-10)
        assert not _native.enabled()
    monkeypatch.setenv(_native.ENV_VAR, "1")
    monkeypatch.setitem(_native._state, "enabled", None)
    assert _native.enabled()


def test_native_build_failure_warns_once_and_falls_back(monkeypatch):
    """No compiler (or any build error): one RuntimeWarning, then the torch path, silently."""
    import warnings

    def broken():
        raise OSError("no C++ compiler here")

    monkeypatch.setattr(_native, "_state", {"module": None, "error": None, "compile_s": None,
                                            "enabled": True})
    monkeypatch.setattr(_native, "_compile", broken)
    pset = PSETS["gpdqn"]
    forest = Forest(random_population(pset, 4, 2, seed=7, max_depth=4), pset, dtype=F64)
    X = torch.randn((5, N_INPUTS), dtype=F64)
    with pytest.warns(RuntimeWarning, match="no C[+][+] compiler here"):
        with torch.no_grad():
            out = call(forest, X)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with torch.no_grad():
            again = call(forest, X)
    assert forest._native_program is None and _native.load() is None
    forest.native = False
    with torch.no_grad():
        assert torch.equal(out, call(forest, X)) and torch.equal(again, out)


def test_native_program_layout():
    """The instruction list: one instruction per non-variable node plus one copy per
    one-variable tree, stack slots no deeper than the trees need, operands inside the buffer."""
    pset = PSETS["all"]
    individuals = random_population(pset, 30, 3, seed=13, max_depth=6)
    individuals[0] = [parse("x2", pset), parse("0.5", pset), parse("True", pset)]
    forest = Forest(individuals, pset)
    raw = forest._native_raw
    program = _native.build_program(raw, tuple(PRIMITIVES),
                                    np.asarray([s.arity for s in PRIMITIVES.values()]),
                                    forest.constants.shape[1], (0, 1, 2), 3)
    n_var = len(raw["var_ids"])
    var_trees = sum(len(t) == 1 and t[0].name in pset.arguments for ind in individuals for t in ind)
    assert var_trees >= 1
    assert len(program.code) == forest.n_nodes - n_var + var_trees  # one-variable trees: a copy
    assert program.n_trees == 90 and program.tree_start[-1] == len(program.code)
    ops = program.code[:, 0]
    assert ops[0] == _native.NATIVE_OPS.index("copy_input")
    assert (ops == _native.NATIVE_OPS.index("fill_constant")).sum() == sum(forest.n_constants)
    assert (program.code[:, 1] >= 0).all() and (program.code[:, 1] < program.n_slots).all()
    depth = max(tree.height for ind in individuals for tree in ind)
    assert program.n_slots <= 2 * depth + 1  # (arity - 1) * height + 1, arity <= 3
    rows = program.n_slots + 2 + N_INPUTS
    arity = np.asarray([PRIMITIVES[n].arity if n in PRIMITIVES else 0
                        for n in _native.NATIVE_OPS])[ops]
    for i in range(3):
        used = program.code[arity > i, 2 + i]
        assert (used >= 0).all() and (used < rows).all()
