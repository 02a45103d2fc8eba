#!/usr/bin/env python
"""Benchmarks for gp_torchrl (CPU, one torch thread).

    python scripts/bench.py forest              # the Forest against its baselines
    python scripts/bench.py forest --quick      # tiny sizes: a smoke test that runs in seconds
    python scripts/bench.py forest --repeats 9
    python scripts/bench.py gpdqn               # GP-DQN training frames/s vs raw env stepping
    python scripts/bench.py gpdqn --quick       # a smoke run of a few seconds
    python scripts/bench.py gpdqn --episodes 5 --envs lunar --profile 30
    python scripts/bench.py gpdqn --train-freq 8  # 8 env steps per collector batch (algo.dqn)
    python scripts/bench.py baselines           # Tree GP assessment frames/s vs raw env stepping
    python scripts/bench.py baselines --algo lineargp --quick
    python scripts/bench.py workers             # env.workers: W=1 vs W=2 (scripts/benchmarks/)

Every subcommand is a function in ``COMMANDS`` (name -> function taking the parsed arguments);
each prints its own table and returns an exit status. To add one, write ``bench_<name>(args)``
and register it in ``COMMANDS``; ``--repeats``, ``--quick`` and ``--seed`` are shared by all.

Timing: every measured callable is warmed up, then called ``n`` times per repeat (``n`` chosen so a
repeat lasts at least ``min_time``), with the garbage collector off; repeats of the evaluators that
are compared are interleaved (ours, baseline, ours, baseline, ...) so that noise from the shared
machine hits both; each reported time is the median over repeats of the per-call time, and every
ratio is a ratio of medians measured in the same run.

Node evaluations: every node of every tree, leaves included, times the number of rows.

``gpdqn``: env frames per second of ``train_population`` (learning on: policy, DQN updates,
target updates) on the project's default GP-DQN config (Hydra ``conf/``, K = evolution.mu,
N = algo.lanes_per_individual), beside a raw gymnasium ``SyncVectorEnv`` of the same K*N lanes
stepping random actions, repeats interleaved; then, from separate runs under cProfile (the
standard library's profiler: no function of the code under test is replaced), where the
training wall time goes, by the files it is spent in (env, policy, DQN update, loop).
``--train-freq T`` sets algo.dqn.train_freq: T env steps per collector batch, then
algo.dqn.updates_per_step updates, so the update parts fall to about 1/T per env step. Episode
lengths (so the number of env steps and the share of paused lanes) follow the learning, so frames
and steps differ between values of T.
Exit 0 even when a target FAILs (2 for bad arguments).

Exit status of ``forest``: 0 when everything ran, even if speed targets FAIL; 1 when the Forest
raised, returned a wrong shape, or computed wrong values (checked in float64 against the numpy
reference and, for gradients, against naive torch autograd).
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import math
import random
import statistics
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

try:  # run from a checkout without installing the package
    import gp_torchrl.primitives  # noqa: F401
except ImportError:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import distill as distill_bench  # noqa: E402  (scripts/benchmarks)
from deap import gp  # noqa: E402

from gp_torchrl.primitives import DIV_EPS, EXP_MAX, LOG_EPS, make_pset  # noqa: E402

N_INPUTS = 8
N_TREES = 4  # A: trees (outputs) per individual
GEN_DEPTH = (2, 6)  # gp.genHalfAndHalf(pset, 2, 6)
ADD_CAP = 1 << 27  # largest single torch.add of the "machine limit" (elements); larger ones chunk


# --- timing --------------------------------------------------------------------------------------
@dataclass
class Timing:
    """Per-call seconds of one callable: the median over repeats, and every repeat."""

    median: float
    runs: list[float]
    calls_per_repeat: int

    @property
    def spread(self) -> float:
        """(max - min) / median over repeats: a rough noise indicator."""
        return (max(self.runs) - min(self.runs)) / self.median if self.median > 0 else 0.0


def _time_calls(fn: Callable[[], object], n: int) -> float:
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        return (time.perf_counter() - t0) / n
    finally:
        if gc_was_enabled:
            gc.enable()


def measure(
    fns: dict[str, Callable[[], object]], repeats: int, min_time: float, warmup: int = 1
) -> dict[str, Timing]:
    """Time several callables with interleaved repeats; median per-call seconds of each."""
    calls = {}
    for name, fn in fns.items():
        for _ in range(warmup):
            fn()
        one = _time_calls(fn, 1)
        calls[name] = max(1, math.ceil(min_time / max(one, 1e-9)))
    runs: dict[str, list[float]] = {name: [] for name in fns}
    gc.collect()
    for _ in range(repeats):
        for name, fn in fns.items():
            runs[name].append(_time_calls(fn, calls[name]))
    return {
        name: Timing(statistics.median(r), r, calls[name]) for name, r in runs.items()
    }


def add_limit(n_elements: int, repeats: int, min_time: float) -> tuple[float, str]:
    """Elements per second of ``torch.add(a, b, out=c)`` over ``n_elements`` float32 elements.

    One big add when ``n_elements <= ADD_CAP``; above it, ``ceil(n / ADD_CAP)`` adds over buffers
    of ``ADD_CAP`` elements (memory-bandwidth bound either way).
    """
    n = min(n_elements, ADD_CAP)
    chunks = math.ceil(n_elements / n)
    a, b = torch.randn(n), torch.randn(n)
    c = torch.empty(n)

    def run():
        for _ in range(chunks):
            torch.add(a, b, out=c)

    t = measure({"add": run}, repeats, min_time)["add"].median
    how = f"1 add of {n_elements:,}" if chunks == 1 else f"{chunks} adds of {n:,}"
    return n_elements / t, how


# --- formatting ----------------------------------------------------------------------------------
def fmt_time(s: float | None) -> str:
    if s is None or not math.isfinite(s):
        return "-"
    if s < 1e-3:
        return f"{s * 1e6:.1f} us"
    if s < 1.0:
        return f"{s * 1e3:.2f} ms"
    return f"{s:.2f} s"


def fmt_rate(r: float | None) -> str:
    """Node evaluations (or elements) per second."""
    if r is None or not math.isfinite(r):
        return "-"
    if r >= 1e9:
        return f"{r / 1e9:.2f} G/s"
    if r >= 1e6:
        return f"{r / 1e6:.1f} M/s"
    return f"{r / 1e3:.1f} k/s"


def print_table(headers: Sequence[str], rows: Sequence[Sequence[str]], markdown: bool = False):
    widths = [max(len(str(h)), *(len(str(r[i])) for r in rows)) for i, h in enumerate(headers)]
    if markdown:
        print("| " + " | ".join(str(h) for h in headers) + " |")
        print("|" + "|".join("---" for _ in headers) + "|")
        for r in rows:
            print("| " + " | ".join(str(c) for c in r) + " |")
        return
    line = "  ".join(str(h).ljust(w) for h, w in zip(headers, widths, strict=True))
    print(line)
    print("-" * len(line))
    for r in rows:
        print("  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)))


# --- trees and reference evaluators --------------------------------------------------------------
def make_individuals(pset, k: int, seed: int) -> list[list[gp.PrimitiveTree]]:
    """K individuals x A trees, ramped half-and-half of depth 2-6, reproducible from ``seed``."""
    random.seed(seed)
    return [
        [gp.PrimitiveTree(gp.genHalfAndHalf(pset, *GEN_DEPTH)) for _ in range(N_TREES)]
        for _ in range(k)
    ]


def count_nodes(individuals) -> int:
    return sum(len(tree) for ind in individuals for tree in ind)


def make_obs(k: int | None, b: int, seed: int) -> torch.Tensor:
    """Standard normal observations, [K, B, n] (one batch per individual) or shared [B, n]."""
    g = torch.Generator().manual_seed(seed)
    shape = (b, N_INPUTS) if k is None else (k, b, N_INPUTS)
    return torch.randn(shape, generator=g, dtype=torch.float32)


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
    out = np.empty((len(funcs), b, N_TREES))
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


# --- pyoperon ------------------------------------------------------------------------------------
def pyoperon_setup(tree_lengths: list[int], obs: np.ndarray, seed: int):
    """pyoperon trees of the same lengths as ours (add, sub, mul, div, sin) over the same rows.

    Returns ``(run, node_count, note)``; ``run`` is None when pyoperon cannot do it.
    """
    try:
        import pyoperon as op
    except ImportError as e:
        return None, 0, f"pyoperon not importable ({e}); comparison skipped"
    try:
        x = np.asfortranarray(obs.astype(np.float32))
        ds = op.Dataset(x)
        problem = op.Problem(ds)
        config = 0
        for t in ("Add", "Sub", "Mul", "Div", "Sin", "Constant", "Variable"):
            config |= int(getattr(op.NodeType, t))
        problem.ConfigurePrimitiveSet(config)
        inputs = [v.Hash for v in sorted(ds.Variables, key=lambda v: v.Index)]
        pset = problem.PrimitiveSet  # keep a reference: the creator does not
        creator = op.BalancedTreeCreator(pset, inputs, 0.0)
        coeffs = op.NormalCoefficientInitializer()
        coeffs.ParameterizeDistribution(0.0, 1.0)
        rng = op.RandomGenerator(seed)
        trees = []
        for n in tree_lengths:
            t = creator(rng, n, 1, 1000)
            coeffs(rng, t)
            trees.append(t)
        rows = x.shape[0]
        rng_rows = op.Range(0, rows)
        result = np.zeros(len(trees) * rows, dtype=np.float32)

        keep = (x, problem, pset, creator)  # pyoperon holds raw references to these

        def run(keep=keep):
            op.EvaluateTrees(trees, ds, rng_rows, result, 1)

        run()
        finite = float(np.isfinite(result).mean())
        n_nodes = sum(t.Length for t in trees)
        version = str(getattr(op, "Version", lambda: "?")()).strip().splitlines()[0]
        note = (
            f"pyoperon ({version}): EvaluateTrees, nthread=1, "
            f"{len(trees)} BalancedTreeCreator trees with our trees' lengths (mean "
            f"{n_nodes / len(trees):.1f} nodes; add/sub/mul/div/sin, weighted variables), "
            f"{rows} rows, {finite:.1%} finite outputs"
        )
        return run, n_nodes, note
    except Exception as e:  # an API mismatch is a skipped comparison, not a failure
        return None, 0, f"pyoperon API unusable ({type(e).__name__}: {e}); comparison skipped"


# --- the forest benchmark ------------------------------------------------------------------------
@dataclass
class Row:
    case: str
    sizes: str
    ours_name: str
    base_name: str
    ours_s: float | None
    base_s: float | None
    ratio: float | None  # how the row's target reads it (see ratio_text)
    ratio_text: str
    target: str
    passed: bool | None  # None: not measured (error, or skipped)
    ours_rate: float | None = None  # node evals / s
    base_rate: float | None = None
    limit_rate: float | None = None  # torch.add elements / s over n_nodes * B elements

    @property
    def result(self) -> str:
        return {True: "PASS", False: "FAIL", None: "ERROR"}[self.passed]


class ForestError(RuntimeError):
    """The Forest under test misbehaved (raised, or returned a wrong shape)."""


def _import_forest():
    try:
        from gp_torchrl.forest import Forest
    except Exception as e:
        return None, f"{type(e).__name__}: {e}"
    return Forest, None


def _build_forest(Forest, individuals, pset, dtype=torch.float32):
    try:
        return Forest(individuals, pset, device="cpu", dtype=dtype)
    except Exception as e:
        raise ForestError(f"Forest(...) raised {type(e).__name__}: {e}") from e


def _forest_out(forest, obs, k, b):
    try:
        out = forest(obs, shared=obs.dim() == 2)
    except Exception as e:
        raise ForestError(
            f"forest(obs[{tuple(obs.shape)}]) raised {type(e).__name__}: {e}"
        ) from e
    if tuple(out.shape) != (k, b, N_TREES):
        raise ForestError(
            f"forest(obs[{tuple(obs.shape)}]) returned shape {tuple(out.shape)}, "
            f"expected {(k, b, N_TREES)}"
        )
    return out


def check_outputs(Forest, individuals, pset, obs, out32, funcs, label, notes, max_rows=64):
    """Check the Forest's values against the numpy reference; one note either way.

    Semantics: a float64 Forest against the numpy reference run on float64 columns (first
    ``max_rows`` rows), which must agree to 1e-9. Rounding: the float32 Forest (``out32``) and the
    float32 numpy reference against that float64 reference (deep trees amplify float32 rounding,
    so a few values differ for both; only the semantics check can fail).
    """
    k, rows = len(individuals), min(max_rows, obs.shape[-2])
    obs64 = obs[..., :rows, :].double()
    ref64 = numpy_outputs(funcs, numpy_columns(obs64, k), rows)
    ref32 = numpy_outputs(funcs, numpy_columns(obs[..., :rows, :], k), rows)
    got32 = out32[:, :rows].detach().double().numpy()

    def rel(a):
        return np.abs(a - ref64) / (1.0 + np.abs(ref64))

    fin = np.isfinite(ref64)
    try:
        with torch.no_grad():
            got64 = _forest_out(_build_forest(Forest, individuals, pset, torch.float64),
                                obs64, k, rows).numpy()
    except ForestError as e:
        notes.append(f"{label}: float64 Forest check not possible: {e}")
        got64 = None
    ok = True
    if got64 is not None:
        bad = int((~np.isfinite(got64) & fin).sum() + (rel(got64)[fin] > 1e-9).sum())
        ok = bad == 0
        verdict = "OK" if ok else f"MISMATCH in {bad} of {int(fin.sum())} values"
        notes.append(
            f"{label}: float64 Forest vs numpy float64 reference ({rows} rows): {verdict} "
            f"(max |d|/(1+|ref|) = {np.nanmax(rel(got64)[fin]):.1e}; ref finite {fin.mean():.1%})"
        )
    e32, n32 = rel(got32)[fin], rel(ref32)[fin]
    notes.append(
        f"{label}: float32 rounding vs float64 reference: Forest {int((e32 > 1e-3).sum())} values "
        f"> 1e-3 (max {np.nanmax(e32):.1e}), numpy float32 {int((n32 > 1e-3).sum())} "
        f"(max {np.nanmax(n32):.1e}), of {e32.size}"
    )
    return ok


def _grad(p: torch.Tensor) -> float:
    return 0.0 if p.grad is None else float(p.grad)


def check_gradients(Forest, individuals, pset, obs, notes):
    """d(sum of outputs)/d(constants) of a float64 Forest against float64 naive autograd.

    Per individual, the sum over its constants (independent of how the Forest orders them), and
    element by element in prefix order over the trees (the order Forest documents).
    """
    k, b = obs.shape[0], obs.shape[1]
    obs64 = obs.double()
    forest = _build_forest(Forest, individuals, pset, torch.float64)
    out = _forest_out(forest, obs64, k, b)
    out.sum().backward()
    grad = forest.constants.grad
    if grad is None or tuple(grad.shape) != tuple(forest.constants.shape):
        raise ForestError(
            f"float64 Forest: constants.grad is {None if grad is None else tuple(grad.shape)}, "
            f"constants {tuple(forest.constants.shape)}"
        )
    run, leaves = naive_torch(individuals, pset, obs64)
    run()
    got = grad.detach().numpy()
    ref_sum = np.array([sum(_grad(p) for p in ls) for ls in leaves])
    rel = np.abs(got.sum(axis=1) - ref_sum) / (1.0 + np.abs(ref_sum))
    bad_sum = int((~(rel <= 1e-9)).sum())
    values = forest.constants.detach().numpy()
    bad_el, n_el, max_el, in_prefix_order = 0, 0, 0.0, True
    for i, ls in enumerate(leaves):
        # Pair each naive constant with the Forest slot holding the same (float64) value.
        slots = []
        for p in ls:
            match = np.flatnonzero(values[i] == float(p.detach()))
            slots.append(int(match[0]) if match.size else -1)
        in_prefix_order &= slots == list(range(len(ls)))
        for p, j in zip(ls, slots, strict=True):
            e = abs(got[i, j] - _grad(p)) / (1.0 + abs(_grad(p))) if j >= 0 else math.inf
            bad_el += int(not e <= 1e-9)
            max_el = max(max_el, e)
        n_el += len(ls)
        used = set(slots)
        bad_el += sum(1 for j in range(values.shape[1]) if j not in used and got[i, j] != 0)
    notes.append(
        f"(b) float64 gradients vs naive autograd: per-individual sums "
        f"{'OK' if bad_sum == 0 else f'MISMATCH in {bad_sum} of {k}'} (max rel "
        f"{float(rel.max()):.1e}); per constant (paired by value) "
        f"{'OK' if bad_el == 0 else f'MISMATCH in {bad_el} of {n_el}'} (max rel {max_el:.1e}); "
        f"constants {'are' if in_prefix_order else 'are NOT'} stored in prefix order over "
        "the trees"
    )
    return bad_sum == 0 and bad_el == 0


def _mark_wrong(rows: list[Row], values_ok: bool) -> list[Row]:
    """A fast evaluator with wrong values does not pass: FAIL every row when the check failed."""
    if not values_ok:
        for r in rows:
            if r.passed is not None:
                r.passed = False
                r.ratio_text += " WRONG VALUES"
    return rows


def _sizes(k, b, n_nodes):
    return f"K={k} A={N_TREES} B={b} nodes={n_nodes}"


def _speedup_text(ratio: float) -> str:
    return f"{ratio:.2f}x faster" if ratio >= 1 else f"{1 / ratio:.1f}x slower ({ratio:.2f}x)"


def _timing_note(label: str, t: dict[str, Timing]) -> str:
    parts = [
        f"{name} {fmt_time(v.median)} [{fmt_time(min(v.runs))} .. {fmt_time(max(v.runs))}], "
        f"{v.calls_per_repeat} call(s)/repeat"
        for name, v in t.items()
    ]
    return f"{label} timings (median [min .. max] of {len(next(iter(t.values())).runs)}): " + (
        "; ".join(parts)
    )


def _speedup_row(case, sizes, ours_name, base_name, t_ours, t_base, target_x, rates):
    ratio = t_base / t_ours
    return Row(
        case, sizes, ours_name, base_name, t_ours, t_base, ratio, _speedup_text(ratio),
        f">= {target_x:g}x faster", ratio >= target_x, *rates,
    )


def _error_row(case, sizes, ours_name, base_name, t_base, target, base_rate=None):
    return Row(
        case, sizes, ours_name, base_name, None, t_base, None, "-", target, None,
        None, base_rate, None,
    )


def case_inference(Forest, pset, k, b, args, notes) -> list[Row]:
    """(a) Forest forward under no_grad vs gp.compile + numpy, one call per tree."""
    inds = make_individuals(pset, k, args.seed)
    n_nodes = count_nodes(inds)
    obs = make_obs(k, b, args.seed + 1)
    funcs = compile_numpy(inds, pset)
    cols = numpy_columns(obs, k)
    sizes = _sizes(k, b, n_nodes)
    limit, how = add_limit(n_nodes * b, args.repeats, args.min_time)
    notes.append(f"(a) machine limit: torch.add, {how} float32 elements: {fmt_rate(limit)}")
    fns = {"numpy": numpy_forward(funcs, cols)}
    err, values_ok = None, True
    if Forest is not None:
        try:
            forest = _build_forest(Forest, inds, pset)
            with torch.no_grad():
                out = _forest_out(forest, obs, k, b)
            values_ok = check_outputs(Forest, inds, pset, obs, out, funcs, "(a)", notes)

            def ours():
                with torch.no_grad():
                    forest(obs, shared=obs.dim() == 2)

            fns["forest"] = ours
        except ForestError as e:
            err = str(e)
    t = measure(fns, args.repeats, args.min_time)
    notes.append(_timing_note("(a)", t))
    rate = {name: n_nodes * b / t[name].median for name in t}
    name = "inference"
    if "forest" not in t:
        notes.append(f"(a) Forest ERROR: {err or 'no Forest'}")
        return [_error_row(name, sizes, "Forest fwd", "DEAP+numpy", t["numpy"].median,
                           ">= 10x faster", rate["numpy"])]
    return _mark_wrong([_speedup_row(name, sizes, "Forest fwd (no_grad)", "DEAP+numpy",
                                     t["forest"].median, t["numpy"].median, 10,
                                     (rate["forest"], rate["numpy"], limit))], values_ok)


def case_training(Forest, pset, k, b, args, notes) -> list[Row]:
    """(b) forward+backward vs forward, and vs naive per-tree torch autograd."""
    inds = make_individuals(pset, k, args.seed)
    n_nodes = count_nodes(inds)
    obs = make_obs(k, b, args.seed + 2)
    sizes = _sizes(k, b, n_nodes)
    limit, how = add_limit(n_nodes * b, args.repeats, args.min_time)
    notes.append(f"(b) machine limit: torch.add, {how} float32 elements: {fmt_rate(limit)}")
    naive_run, _ = naive_torch(inds, pset, obs)
    fns = {"naive": naive_run}
    err, values_ok = None, True
    if Forest is not None:
        try:
            forest = _build_forest(Forest, inds, pset)
            if not isinstance(getattr(forest, "constants", None), torch.nn.Parameter):
                raise ForestError("forest.constants is not an nn.Parameter")
            out = _forest_out(forest, obs, k, b)
            forest.constants.grad = None
            out.sum().backward()
            if forest.constants.grad is None:
                raise ForestError("forest.constants.grad is None after out.sum().backward()")
            values_ok = check_gradients(Forest, inds, pset, obs, notes)

            def fwd_grad():
                forest(obs, shared=obs.dim() == 2)

            def fwd_nograd():
                with torch.no_grad():
                    forest(obs, shared=obs.dim() == 2)

            def fwd_bwd():
                forest.constants.grad = None
                forest(obs, shared=obs.dim() == 2).sum().backward()

            fns.update(fwd_bwd=fwd_bwd, fwd=fwd_grad, fwd_nograd=fwd_nograd)
        except ForestError as e:
            err = str(e)
    t = measure(fns, args.repeats, args.min_time)
    notes.append(_timing_note("(b)", t))
    rate = {name: n_nodes * b / t[name].median for name in t}
    if "fwd_bwd" not in t:
        notes.append(f"(b) Forest ERROR: {err or 'no Forest'}")
        return [
            _error_row("training: fwd+bwd / fwd", sizes, "Forest fwd+bwd", "Forest fwd",
                       None, "<= 3x"),
            _error_row("training: vs naive", sizes, "Forest fwd+bwd", "naive torch fwd+bwd",
                       t["naive"].median, ">= 10x faster", rate["naive"]),
        ]
    over = t["fwd_bwd"].median / t["fwd"].median
    over_ng = t["fwd_bwd"].median / t["fwd_nograd"].median
    notes.append(
        f"(b) Forest forward under no_grad: {fmt_time(t['fwd_nograd'].median)} "
        f"({fmt_rate(rate['fwd_nograd'])}); fwd+bwd / no_grad fwd = {over_ng:.2f}x; "
        f"grad-mode fwd / no_grad fwd = {t['fwd'].median / t['fwd_nograd'].median:.2f}x"
    )
    return _mark_wrong([
        Row("training: fwd+bwd / fwd", sizes, "Forest fwd+bwd", "Forest fwd (grad mode)",
            t["fwd_bwd"].median, t["fwd"].median, over, f"{over:.2f}x slower", "<= 3x",
            over <= 3.0, rate["fwd_bwd"], rate["fwd"], limit),
        _speedup_row("training: vs naive", sizes, "Forest fwd+bwd", "naive torch fwd+bwd",
                     t["fwd_bwd"].median, t["naive"].median, 10,
                     (rate["fwd_bwd"], rate["naive"], limit)),
    ], values_ok)


def case_large(Forest, pset, k, b, args, notes) -> list[Row]:
    """(c) large forward (shared [B, n] observations) vs numpy and vs pyoperon."""
    inds = make_individuals(pset, k, args.seed)
    n_nodes = count_nodes(inds)
    obs = make_obs(None, b, args.seed + 3)
    funcs = compile_numpy(inds, pset)
    cols = numpy_columns(obs, k)
    sizes = _sizes(k, b, n_nodes)
    promoted = count_float64_promotions(funcs, cols)
    notes.append(
        f"(c) DEAP+numpy: {promoted} of {k * N_TREES} trees compute (partly) in float64 "
        "(constant-only subtrees of gp.compile'd code are float64 scalars)"
    )
    limit, how = add_limit(n_nodes * b, args.repeats, args.min_time)
    notes.append(f"(c) machine limit: torch.add, {how} float32 elements: {fmt_rate(limit)}")
    lengths = [len(tree) for ind in inds for tree in ind]
    op_run, op_nodes, op_note = pyoperon_setup(lengths, obs.numpy(), args.seed)
    notes.append(f"(c) {op_note}")
    fns = {"numpy": numpy_forward(funcs, cols)}
    if op_run is not None:
        fns["pyoperon"] = op_run
    err, values_ok = None, True
    if Forest is not None:
        try:
            forest = _build_forest(Forest, inds, pset)
            with torch.no_grad():
                out = _forest_out(forest, obs, k, b)
            values_ok = check_outputs(Forest, inds, pset, obs, out, funcs, "(c)", notes)
            del out

            def ours():
                with torch.no_grad():
                    forest(obs, shared=obs.dim() == 2)

            fns = {"forest": ours, **fns}
        except ForestError as e:
            err = str(e)
    t = measure(fns, args.repeats, args.min_time)
    notes.append(_timing_note("(c)", t))
    rate = {name: n_nodes * b / t[name].median for name in t}
    if "pyoperon" in t:
        rate["pyoperon"] = op_nodes * b / t["pyoperon"].median
    rows = []
    if "forest" not in t:
        notes.append(f"(c) Forest ERROR: {err or 'no Forest'}")
        rows.append(_error_row("large: vs numpy", sizes, "Forest fwd", "DEAP+numpy",
                               t["numpy"].median, ">= 2x faster", rate["numpy"]))
        if "pyoperon" in t:
            rows.append(_error_row("large: vs pyoperon", sizes, "Forest fwd", "pyoperon 1 thread",
                                   t["pyoperon"].median, ">= 0.3x its node-evals/s",
                                   rate["pyoperon"]))
        return rows
    rows.append(_speedup_row("large: vs numpy", sizes, "Forest fwd (no_grad)", "DEAP+numpy",
                             t["forest"].median, t["numpy"].median, 2,
                             (rate["forest"], rate["numpy"], limit)))
    if "pyoperon" in t:
        speed = rate["forest"] / rate["pyoperon"]
        rows.append(Row("large: vs pyoperon", sizes, "Forest fwd (no_grad)", "pyoperon 1 thread",
                        t["forest"].median, t["pyoperon"].median, speed,
                        f"{speed:.2f}x its node-evals/s", ">= 0.3x its node-evals/s",
                        speed >= 0.3, rate["forest"], rate["pyoperon"], limit))
    return _mark_wrong(rows, values_ok)


def case_compile(Forest, pset, k, b, args, notes) -> list[Row]:
    """(d) time to construct Forest(individuals, pset)."""
    inds = make_individuals(pset, k, args.seed)
    n_nodes = count_nodes(inds)
    sizes = f"K={k} A={N_TREES} nodes={n_nodes}"
    if Forest is None:
        return [_error_row("compile", sizes, "Forest(...)", "-", None, "< 50 ms")]
    try:
        t0 = time.perf_counter()
        _build_forest(Forest, inds, pset)
        first = time.perf_counter() - t0
        runs = []
        for _ in range(max(args.repeats, 5)):
            gc.collect()
            t0 = time.perf_counter()
            _build_forest(Forest, inds, pset)
            runs.append(time.perf_counter() - t0)
    except ForestError as e:
        notes.append(f"(d) Forest ERROR: {e}")
        return [_error_row("compile", sizes, "Forest(...)", "-", None, "< 50 ms")]
    med = statistics.median(runs)
    notes.append(
        f"(d) Forest construction: first {fmt_time(first)}, median {fmt_time(med)} "
        f"over {len(runs)} (min {fmt_time(min(runs))}, max {fmt_time(max(runs))}); "
        f"{n_nodes / med / 1e6:.2f} M nodes/s compiled"
    )
    return [Row("compile", sizes, "Forest(...)", "-", med, None, med, fmt_time(med), "< 50 ms",
                med < 0.050)]


FOREST_SIZES = {
    # case: (K, B); --quick shrinks them for a smoke test
    "full": {
        "inference": (100, 8), "training": (50, 128), "large": (500, 4096), "compile": (100, 0),
    },
    "quick": {
        "inference": (10, 8), "training": (5, 16), "large": (20, 256), "compile": (10, 0),
    },
}


def bench_forest(args) -> int:
    """The Forest (batched tree program) against DEAP+numpy, naive torch and pyoperon."""
    torch.manual_seed(args.seed)
    pset = make_pset(N_INPUTS, "gpdqn")
    Forest, import_error = _import_forest()
    notes: list[str] = []
    if Forest is None:
        notes.append(f"gp_torchrl.forest.Forest not importable: {import_error}")
    sizes = FOREST_SIZES["quick" if args.quick else "full"]
    cases = [
        ("inference", case_inference),
        ("training", case_training),
        ("large", case_large),
        ("compile", case_compile),
    ]
    print(
        f"# bench forest: torch {torch.__version__}, {torch.get_num_threads()} thread, "
        f"numpy {np.__version__}, repeats={args.repeats}, min_time={args.min_time}s, "
        f"seed={args.seed}{' (quick)' if args.quick else ''}"
    )
    print(
        f"# trees: make_pset({N_INPUTS}, 'gpdqn'), random.seed({args.seed}), "
        f"gp.genHalfAndHalf(pset, {GEN_DEPTH[0]}, {GEN_DEPTH[1]}), A={N_TREES} trees/individual; "
        "obs ~ torch.randn"
    )
    rows: list[Row] = []
    crashed = False
    for name, fn in cases:
        k, b = sizes[name]
        t0 = time.perf_counter()
        try:
            rows.extend(fn(Forest, pset, k, b, args, notes))
        except Exception:
            crashed = True
            notes.append(f"case {name} crashed:\n{traceback.format_exc()}")
        print(f"# case {name} done in {time.perf_counter() - t0:.1f} s", flush=True)

    print()
    headers = ["case", "sizes", "ours", "baseline", "ours time", "base time", "ratio",
               "target", "result", "ours nodes/s", "base nodes/s", "add limit", "ours/limit"]
    table = [
        [
            r.case, r.sizes, r.ours_name, r.base_name, fmt_time(r.ours_s), fmt_time(r.base_s),
            r.ratio_text, r.target, r.result, fmt_rate(r.ours_rate), fmt_rate(r.base_rate),
            fmt_rate(r.limit_rate),
            f"{r.ours_rate / r.limit_rate:.1%}" if r.ours_rate and r.limit_rate else "-",
        ]
        for r in rows
    ]
    print_table(headers, table)
    print()
    print("nodes/s: node evaluations per second (every node of every tree, leaves included,")
    print("times rows).")
    print("add limit: elements/s of torch.add(a, b, out=c) over nodes x B float32 elements (one")
    print("big add: the machine's elementwise limit); ours/limit = our nodes/s / that.")
    for note in notes:
        print(f"- {note}")
    print()
    md_headers = ["case", "sizes", "ours", "baseline", "ratio", "target", "result",
                  "ours nodes/s", "base nodes/s"]
    md_rows = [
        [r.case, r.sizes, f"{r.ours_name}: {fmt_time(r.ours_s)}",
         f"{r.base_name}: {fmt_time(r.base_s)}" if r.base_s else r.base_name,
         r.ratio_text, r.target, f"**{r.result}**", fmt_rate(r.ours_rate), fmt_rate(r.base_rate)]
        for r in rows
    ]
    print_table(md_headers, md_rows, markdown=True)
    # Failed speed targets are reported, not an error; a crash, a misbehaving Forest (ERROR)
    # or wrong values exit 1, so --quick works as a smoke test.
    errored = crashed or any(r.passed is None or "WRONG" in r.ratio_text for r in rows)
    return 1 if errored else 0


# --- the GP-DQN training benchmark ---------------------------------------------------------------
GPDQN_ENVS = ("lunar", "cartpole")  # conf/env/<name>.yaml
GPDQN_TARGETS = {"LunarLander-v3": 0.5, "CartPole-v1": 0.3}  # GP-DQN frames/s over raw frames/s
GPDQN_QUICK = {"mu": 4, "lanes": 2, "episodes": 2, "max_episode_steps": 100}
RAW_MIN_TIME = 0.25  # seconds of raw SyncVectorEnv stepping per repeat (quick: --min-time)
CONF_DIR = Path(__file__).resolve().parents[1] / "conf"


def gpdqn_args(parser: argparse.ArgumentParser) -> None:
    """The options of ``gpdqn`` beside the shared ones."""
    parser.add_argument("--episodes", type=int, default=None,
                        help="training episodes per individual (default: algo.train_episodes)")
    parser.add_argument("--individuals", type=int, default=None,
                        help="K, individuals trained together (default: evolution.mu)")
    parser.add_argument("--lanes", type=int, default=None,
                        help="N, lanes per individual (default: algo.lanes_per_individual)")
    parser.add_argument("--envs", default=",".join(GPDQN_ENVS),
                        help=f"comma-separated conf/env names (default {','.join(GPDQN_ENVS)})")
    parser.add_argument("--train-freq", type=int, default=None,
                        help="env steps per collector batch (default: algo.dqn.train_freq)")
    parser.add_argument("--pool", type=int, default=None, metavar="L",
                        help="L env lanes shared by all individuals, at most N each (default: "
                             "algo.lane_pool; 0: lanes bound to individuals)")
    parser.add_argument("--collector", action="store_true",
                        help="gather the steps with torchrl's Collector, not the direct loop")
    parser.add_argument("--split-runs", type=int, default=None,
                        help="cProfile'd runs per env for the time split (default 3, quick 1; "
                             "0: no split)")
    parser.add_argument("--profile", type=int, default=0, metavar="N",
                        help="also print the top N functions of one cProfile'd run per env")


@dataclass
class GpdqnCase:
    """One environment's benchmark inputs, from the project's Hydra config."""

    name: str  # conf/env name
    env_id: str
    max_episode_steps: int
    k: int  # individuals (evolution.mu)
    n: int  # lanes per individual (with a pool: at most)
    episodes: int
    n_actions: int
    pset: object
    population: list
    dqn: object
    replay: object
    target: object
    notes: list[str]
    pool: int | None = None  # L lanes shared by all individuals (algo.lane_pool)
    direct: bool = True  # the direct loop (else torchrl's Collector)

    @property
    def lanes(self) -> int:
        return self.pool or self.k * self.n

    @property
    def layout(self) -> str:
        return f"pool {self.pool} (N<={self.n})" if self.pool else f"{self.k}x{self.n}={self.lanes}"


def _gpdqn_case(name: str, args) -> GpdqnCase:
    """Compose ``config.yaml`` with ``env=<name>`` (Hydra) and build the training inputs."""
    import gymnasium as gym
    from hydra import compose, initialize_config_dir

    from gp_torchrl.evolution import init_population
    from gp_torchrl.gpdqn import dqn_settings

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        cfg = compose("config", overrides=[f"env={name}"])
    algo, evo = cfg.algo, cfg.evolution
    k, n, episodes = evo.mu, algo.lanes_per_individual, algo.train_episodes
    max_steps = cfg.env.max_episode_steps
    if args.quick:
        k, n, episodes = GPDQN_QUICK["mu"], GPDQN_QUICK["lanes"], GPDQN_QUICK["episodes"]
        max_steps = min(max_steps, GPDQN_QUICK["max_episode_steps"])
    if args.episodes is not None:
        episodes = args.episodes
    k = args.individuals if args.individuals is not None else k
    n = args.lanes if args.lanes is not None else n
    probe = gym.make(cfg.env.id)
    n_inputs, n_actions = int(probe.observation_space.shape[0]), int(probe.action_space.n)
    probe.close()

    dqn, replay, target = dqn_settings(cfg)  # the run's own parsing (unknown keys: errors)
    if args.train_freq is not None:
        dqn = dataclasses.replace(dqn, train_freq=args.train_freq)
    pset = make_pset(n_inputs, algo.primitives, constant_range=tuple(algo.constant_range))
    random.seed(args.seed)
    population = init_population(pset, k, n_actions, min_depth=evo.init_min_depth,
                                 max_depth=evo.init_max_depth)
    pool = args.pool if args.pool is not None else algo.get("lane_pool")
    pool = pool or None
    notes = [
        f"{cfg.env.id}: K={k} individuals x N={n} lanes"
        f"{f' (at most, from a pool of {pool})' if pool else ''}, "
        f"{episodes} training episodes each, "
        f"{'torchrl Collector' if args.collector else 'direct loop'}, "
        f"max_episode_steps={max_steps}; {dqn}; {replay}; {target}; "
        f"make_pset({n_inputs}, {algo.primitives!r}), random.seed({args.seed}), "
        f"init_population(..., min_depth={evo.init_min_depth}, max_depth={evo.init_max_depth}): "
        f"{sum(len(t) for ind in population for t in ind)} nodes in {k * n_actions} trees"
    ]
    return GpdqnCase(name, cfg.env.id, max_steps, k, n, episodes, n_actions, pset, population,
                     dqn, replay, target, notes, pool, not args.collector)


def _gpdqn_train(case: GpdqnCase, seed: int):
    """One ``train_population`` call on fresh lanes and a fresh copy of the population.

    Returns ``(TrainResult, wall seconds of the call)``. Lanes, population and torch's RNG are
    rebuilt the same way every time, so every run does the same work (same frames).
    """
    import copy

    from gp_torchrl.envs import make_lanes
    from gp_torchrl.gpdqn import train_population

    shape = (1, case.pool) if case.pool else (case.k, case.n)
    env = make_lanes(case.env_id, *shape, seed=2 * seed, max_episode_steps=case.max_episode_steps)
    individuals = copy.deepcopy(case.population)
    torch.manual_seed(seed)
    try:
        t0 = time.perf_counter()
        result = train_population(
            individuals, case.pset, env, train_episodes=case.episodes, dqn=case.dqn,
            replay=case.replay, target=case.target, direct=case.direct,
            lanes_per_individual=case.n if case.pool else None,
        )
        wall = time.perf_counter() - t0
    finally:
        env.close()
    return result, wall


def _raw_stepper(case: GpdqnCase, seed: int):
    """Raw gymnasium ``SyncVectorEnv`` of K*N lanes (or the pool's L; default autoreset),
    random actions."""
    import gymnasium as gym

    lanes = case.lanes
    vec = gym.vector.SyncVectorEnv(
        [lambda: gym.make(case.env_id, max_episode_steps=case.max_episode_steps)
         for _ in range(lanes)]
    )
    vec.reset(seed=seed)
    vec.action_space.seed(seed)

    def step():
        vec.step(vec.action_space.sample())

    return vec, step


# (group, part, path fragments, what it covers); the order of the split table. A function's own
# time goes to the first part one of whose fragments is in its file's path ("/"-separated);
# builtins, the standard library and numpy belong to no part: their time goes to their callers.
GPDQN_PARTS = (
    ("env", "gym simulators", ("/gymnasium/envs/", "/Box2D/"),
     "the environments' own code (gymnasium/envs: CartPole, LunarLander's Box2D calls)"),
    ("env", "gymnasium vector, wrappers", ("/gymnasium/",),
     "SyncVectorEnv, TimeLimit / order-enforcing / checker wrappers, spaces (sampling, checks)"),
    ("env", "gp_torchrl lanes", ("/gp_torchrl/envs.py",),
     "the lane vector env (partial resets, step mask), LaneAccounts / EpisodeTracker, "
     "TrackEpisodes"),
    ("env", "torchrl envs", ("/torchrl/envs/",),
     "EnvBase.step / reset / step_and_maybe_reset, GymWrapper, transforms, step_mdp"),
    ("env", "torchrl collector", ("/torchrl/collectors/",),
     "Collector iteration (with --collector; the direct loop does not use it)"),
    ("policy", "Forest", ("/gp_torchrl/forest.py", "/gp_torchrl/native/"),
     "Forest forward (policy, loss online and target), the reverse sweep, compile, write-back; "
     "the compiled evaluator's Python side"),
    ("policy", "torchrl modules", ("/torchrl/modules/",),
     "EGreedyModule, QValueModule, actors' plumbing"),
    ("policy", "gp_torchrl actors", ("/gp_torchrl/actors.py",), "the Forest's TensorDict actors"),
    ("update", "torchrl objectives", ("/torchrl/objectives/",),
     "DQNLoss, the TD(0) estimator, HardUpdate / SoftUpdate"),
    ("update", "torchrl data", ("/torchrl/data/",), "replay buffers, storages, samplers, specs"),
    ("update", "torch optim", ("/torch/optim/",), "Adam step, zero_grad, optimizer hooks"),
    ("update", "torch autograd", ("/torch/autograd/", "/torch/_tensor.py"),
     "Tensor.backward and the autograd Function machinery"),
    ("loop", "gpdqn", ("/gp_torchrl/gpdqn.py",),
     "train_population: the direct loop, update(), epsilon schedule, lane pool, replay adapter"),
    ("loop", "tensordict", ("/tensordict/",), "TensorDict construction, indexing, to_module"),
    ("loop", "torch (Python)", ("/torch/",), "torch's other Python layers (nn.Module calls, ...)"),
    ("other", "gp_torchrl (other)", ("/gp_torchrl/",), "the rest of gp_torchrl"),
    ("other", "other Python", ("",), "any other package (hydra, omegaconf, deap, ...)"),
)
STEP_FUNCTION = ("/gp_torchrl/envs.py", "step")  # one call per env step of all lanes


def _transparent(path: str, stdlib: str) -> bool:
    """Builtins, the standard library and numpy: their own time goes to their callers."""
    return path == "~" or path.startswith("<") or path.startswith(stdlib) or "/numpy/" in path


def _part_of(path: str) -> str:
    return next(part for _g, part, fragments, _w in GPDQN_PARTS
                if any(f in path for f in fragments))


def profile_parts(stats: dict) -> tuple[dict[str, float], dict[str, int], int]:
    """{part: own seconds}, {part: Python calls}, env steps, from ``pstats.Stats(...).stats``.

    Each function's own time (cProfile's ``tottime``) goes to its part; a builtin's, a standard
    library or numpy function's goes to its callers in proportion to the time it spent called
    from each (cProfile's per-caller cumulative time), through chains of such functions.
    """
    import sysconfig

    stdlib = sysconfig.get_paths()["stdlib"].replace("\\", "/")
    shares: dict[tuple, dict[str, float]] = {}

    def share(key, seen=()) -> dict[str, float]:  # {part: fraction} of a function's own time
        if key in shares:
            return shares[key]
        path = key[0].replace("\\", "/")
        if not _transparent(path, stdlib):
            shares[key] = {_part_of(path): 1.0}
            return shares[key]
        callers = {c: v[3] for c, v in stats[key][4].items() if c not in seen and c != key}
        total = sum(callers.values())
        if not callers or total <= 0:
            return {"other Python": 1.0}
        out: dict[str, float] = {}
        for caller, ct in callers.items():
            for part, f in share(caller, (*seen, key)).items():
                out[part] = out.get(part, 0.0) + f * ct / total
        if not seen:
            shares[key] = out
        return out

    seconds: dict[str, float] = {}
    calls: dict[str, int] = {}
    steps = 0
    for key, (_cc, nc, tt, _ct, _callers) in stats.items():
        path = key[0].replace("\\", "/")
        for part, f in share(key).items():
            seconds[part] = seconds.get(part, 0.0) + f * tt
        if not _transparent(path, stdlib):
            part = _part_of(path)
            calls[part] = calls.get(part, 0) + nc
        if path.endswith(STEP_FUNCTION[0]) and key[2] == STEP_FUNCTION[1]:
            steps += nc
    return seconds, calls, steps


def _gpdqn_split(case: GpdqnCase, seed: int, runs: int):
    """Profiled runs (cProfile): {part: seconds per run}, calls per run, env steps per run,
    walls, garbage-collector seconds per run (``gc.callbacks``; inside the parts' times)."""
    import cProfile
    import pstats

    totals: dict[str, float] = {}
    calls: dict[str, float] = {}
    walls, steps, gc_s = [], [], []
    for _ in range(runs):
        pauses = []

        def on_gc(phase, _info, pauses=pauses):
            pauses.append((phase, time.perf_counter()))

        gc.callbacks.append(on_gc)
        profiler = cProfile.Profile()
        t0 = time.perf_counter()
        try:
            profiler.enable()
            result, _ = _gpdqn_train(case, seed)
        finally:
            profiler.disable()
            gc.callbacks.remove(on_gc)
        walls.append(time.perf_counter() - t0)
        gc_s.append(sum(b[1] - a[1] for a, b in zip(pauses[::2], pauses[1::2], strict=False)))
        seconds, n_calls, n_steps = profile_parts(pstats.Stats(profiler).stats)
        steps.append(n_steps)
        for p, v in seconds.items():
            totals[p] = totals.get(p, 0.0) + v / runs
        for p, c in n_calls.items():
            calls[p] = calls.get(p, 0) + c / runs
    return totals, calls, steps, walls, statistics.median(gc_s), result


def _gpdqn_profile(case: GpdqnCase, seed: int, top: int) -> None:
    import cProfile
    import pstats

    profiler = cProfile.Profile()
    profiler.enable()
    _gpdqn_train(case, seed)
    profiler.disable()
    print(f"\n# cProfile of one {case.env_id} run (top {top} by own time; profiler overhead "
          "inflates Python-heavy calls)")
    pstats.Stats(profiler).sort_stats("tottime").print_stats(top)


def _gpdqn_measure(name: str, args, split_runs: int, raw_time: float, notes: list[str]):
    """One env: interleaved timed repeats (GP-DQN, raw), then the profiled split runs."""
    case = _gpdqn_case(name, args)
    notes.extend(case.notes)
    lanes = case.lanes
    t_start = time.perf_counter()
    vec, raw_step = _raw_stepper(case, args.seed)
    try:
        # warm-up: one training run (imports, first-call costs) and a few raw steps
        result, _ = _gpdqn_train(case, args.seed)
        raw_step_s = _time_calls(raw_step, 3)
        raw_calls = max(1, math.ceil(raw_time / max(raw_step_s, 1e-9)))
        gp_runs, raw_runs, frames = [], [], []
        for _ in range(args.repeats):
            result, wall = _gpdqn_train(case, args.seed)
            gp_runs.append(wall)
            frames.append(result.frames)
            raw_runs.append(_time_calls(raw_step, raw_calls))
    finally:
        vec.close()
    gp_t = Timing(statistics.median(gp_runs), gp_runs, 1)
    raw_t = Timing(statistics.median(raw_runs), raw_runs, raw_calls)
    gp_rate = statistics.median(f / w for f, w in zip(frames, gp_runs, strict=True))
    raw_rate = lanes / raw_t.median
    split = _gpdqn_split(case, args.seed, split_runs) if split_runs > 0 else None
    print(f"# {case.env_id} done in {time.perf_counter() - t_start:.1f} s", flush=True)
    if args.profile:
        _gpdqn_profile(case, args.seed, args.profile)
    return case, result, gp_t, raw_t, gp_rate, raw_rate, frames, split


def bench_gpdqn(args) -> int:
    """GP-DQN training throughput (env frames/s, learning on) vs raw SyncVectorEnv stepping."""
    names = [s.strip() for s in args.envs.split(",") if s.strip()]
    unknown = [s for s in names if not (CONF_DIR / "env" / f"{s}.yaml").exists()]
    if unknown or not names:
        print(f"bench gpdqn: unknown env config(s) {unknown or names}; known: "
              f"{sorted(p.stem for p in (CONF_DIR / 'env').glob('*.yaml'))}", file=sys.stderr)
        return 2
    for option in ("episodes", "individuals", "lanes", "train_freq"):
        value = getattr(args, option)
        if value is not None and value < 1:
            print(f"bench gpdqn: --{option.replace('_', '-')} must be >= 1, got {value}",
                  file=sys.stderr)
            return 2
    split_runs = args.split_runs if args.split_runs is not None else (1 if args.quick else 3)
    raw_time = args.min_time if args.quick else max(args.min_time, RAW_MIN_TIME)
    import gymnasium
    import torchrl

    print(
        f"# bench gpdqn: torch {torch.__version__}, torchrl {torchrl.__version__}, gymnasium "
        f"{gymnasium.__version__}, {torch.get_num_threads()} thread, repeats={args.repeats}, "
        f"split runs={split_runs}, seed={args.seed}{' (quick)' if args.quick else ''}"
    )
    print("# GP-DQN frames/s = TrainResult.frames (steps on counted lanes) / wall of one "
          "train_population call (fresh make_lanes + population copy per call, not timed);")
    print(f"# raw frames/s = K*N per SyncVectorEnv.step(action_space.sample()) (default "
          f"autoreset), >= {raw_time}s per repeat; repeats interleaved, medians reported")
    results, notes = [], []
    crashed = []
    for name in names:
        try:
            results.append(_gpdqn_measure(name, args, split_runs, raw_time, notes))
        except Exception:  # a crash is an error (exit 1), unlike a missed target
            crashed.append(name)
            notes.append(f"env {name} crashed:\n{traceback.format_exc()}")
            print(f"# {name} CRASHED", flush=True)

    for case, result, gp_t, raw_t, gp_rate, raw_rate, frames, split in results:
        lanes = case.lanes
        print()
        print(f"## {case.env_id}: K={case.k}, lanes {case.layout}, "
              f"{case.episodes} episodes per individual")
        print(
            f"GP-DQN: {statistics.median(frames):,.0f} frames "
            f"({'same' if len(set(frames)) == 1 else 'varying'} every run), {result.episodes} "
            f"episodes, {result.updates} updates, {fmt_time(gp_t.median)} per train_population "
            f"[{fmt_time(min(gp_t.runs))} .. {fmt_time(max(gp_t.runs))}] -> "
            f"{gp_rate:,.0f} frames/s"
        )
        print(
            f"raw SyncVectorEnv({lanes}): {fmt_time(raw_t.median)} per step "
            f"[{fmt_time(min(raw_t.runs))} .. {fmt_time(max(raw_t.runs))}], "
            f"{raw_t.calls_per_repeat} steps/repeat -> {raw_rate:,.0f} frames/s; "
            f"ratio {gp_rate / raw_rate:.3f}x"
        )
        if split is None:  # --split-runs 0
            continue
        parts, calls, steps, walls, gc_s, _ = split
        n_steps = statistics.median(steps)
        wall = statistics.median(walls)
        used = statistics.median(frames) / (n_steps * lanes) if n_steps else float("nan")
        print(
            f"time split ({len(walls)} cProfile'd run(s), {fmt_time(wall)} wall, "
            f"{(wall / gp_t.median - 1):+.0%} vs unprofiled): {n_steps:,.0f} env steps of "
            f"{lanes} lanes, {used:.0%} of lane-steps counted (the rest: lanes paused once "
            f"their individual has its episodes); per step {fmt_time(wall / max(n_steps, 1))} "
            f"in all, raw stepping of all {lanes} lanes {fmt_time(raw_t.median)}"
        )
        total = sum(parts.values())
        rows, group_s = [], {}
        for group, part, _fragments, _what in GPDQN_PARTS:
            s = parts.get(part, 0.0)
            group_s[group] = group_s.get(group, 0.0) + s
            c = calls.get(part, 0)
            rows.append([group, part, f"{c:,.0f}", fmt_time(s), fmt_time(s / c) if c else "-",
                         fmt_time(s / n_steps) if n_steps else "-", f"{s / total:.1%}"])
        print_table(["group", "part", "calls", "time/run", "per call", "per env step", "share"],
                    rows)
        print("groups: " + ", ".join(f"{g} {s / total:.1%}" for g, s in group_s.items())
              + f"; garbage collection {fmt_time(gc_s)} per run, inside the parts")
        target = GPDQN_TARGETS.get(case.env_id)
        if target is not None and n_steps:
            per_step = statistics.median(frames) / n_steps
            budget = per_step / (target * raw_rate)
            sim = (parts.get("gym simulators", 0.0)
                   + parts.get("gymnasium vector, wrappers", 0.0)) / n_steps
            print(
                f"budget: {target:g}x of raw needs <= {fmt_time(budget)} per env step at this "
                f"run's {per_step:.1f} counted frames per step; gym (simulators, vector env) "
                f"takes {fmt_time(sim)} of it, leaving {fmt_time(budget - sim)} for everything "
                f"else, which takes {fmt_time(total / n_steps - sim)} now "
                f"({(total / n_steps - sim) / max(budget - sim, 1e-9):.1f}x over)"
                if budget > sim else
                f"budget: {target:g}x of raw needs <= {fmt_time(budget)} per env step at this "
                f"run's {per_step:.1f} counted frames per step, less than gym alone takes "
                f"({fmt_time(sim)})"
            )

    print()
    print("- parts: each function's own time (cProfile tottime) by the file it is in; builtins, "
          "the standard library and numpy count for their callers; calls: Python calls in the "
          "part's files")
    for _group, part, _fragments, what in GPDQN_PARTS:
        print(f"- {part}: {what}")
    for note in notes:
        print(f"- {note}")
    print()
    md = []
    for case, _result, _gp, _raw, gp_rate, raw_rate, _f, _s in results:
        ratio = gp_rate / raw_rate
        target = GPDQN_TARGETS.get(case.env_id)
        verdict = "-" if target is None else ("PASS" if ratio >= target else "FAIL")
        md.append([case.env_id, case.layout, f"{gp_rate:,.0f}",
                   f"{raw_rate:,.0f}", f"{ratio:.3f}x",
                   "-" if target is None else f">= {target:g}x", f"**{verdict}**"])
    md.extend([name, "-", "-", "-", "-", "-", "**ERROR**"] for name in crashed)
    print_table(["env", "lanes", "GP-DQN frames/s", "raw frames/s", "ratio", "target", "result"],
                md, markdown=True)
    return 1 if crashed else 0  # a missed speed target is reported, not an error


# --- the baselines' assessment benchmark ----------------------------------------------------------
BASELINE_ENVS = ("cartpole", "lunar")  # conf/env/<name>.yaml
BASELINE_TARGET = 0.5  # assessment frames/s over raw SyncVectorEnv frames/s on the same K lanes


def baselines_args(parser: argparse.ArgumentParser) -> None:
    """The options of ``baselines`` beside the shared ones."""
    parser.add_argument("--individuals", type=int, default=None,
                        help="K, individuals assessed together (default: the tuned Tree GP "
                             "evolution.lambda_)")
    parser.add_argument("--envs", default=",".join(BASELINE_ENVS),
                        help=f"comma-separated conf/env names (default {','.join(BASELINE_ENVS)})")
    parser.add_argument("--algo", default="both", choices=("both", "treegp", "lineargp"),
                        help="whose assessment: Tree GP, Linear GP or both (default)")


def _baseline_populations(algorithm, k: int, env_name: str, algo: str) -> dict[str, list]:
    """Two populations of ``k``: the random initial one of the algorithm, and, when committed
    results exist (``results/<env>_<algo>/seed*/pareto.json``), an evolved one (their entries,
    cycled to ``k``), whose longer episodes keep more lanes busy."""
    import json

    from gp_torchrl.evolution import Individual, init_population
    from gp_torchrl.export import individual_from_dict
    from gp_torchrl.lineargp import program_from_dict

    if algo == "lineargp":
        populations = {"initial (random)": algorithm.toolbox.population(k)}
    else:
        evo = algorithm.cfg.evolution
        populations = {"initial (random)": init_population(
            algorithm.pset, k, algorithm.n_trees, min_depth=evo.init_min_depth,
            max_depth=evo.init_max_depth)}
    entries = []
    for path in sorted((CONF_DIR.parent / "results").glob(f"{env_name}_{algo}/seed*/pareto.json")):
        entries.extend(json.loads(path.read_text()))
    if entries:
        def parse(entry):  # parsed with the project's own parsers (no eval)
            if algo == "lineargp":
                return program_from_dict(entry)
            return Individual(individual_from_dict(entry, algorithm.pset))

        populations["evolved (results/ fronts)"] = [parse(entries[i % len(entries)])
                                                     for i in range(k)]
    return populations


BASELINE_SLICES = 10  # ours and raw alternate this many times within one repeat


def _run_for(fn: Callable[[], int], seconds: float) -> tuple[int, int, float]:
    """(frames, calls, elapsed s) of calling ``fn`` (returns its frames) for ``seconds``."""
    frames, calls, t0 = 0, 0, time.perf_counter()
    while True:
        frames += fn()
        calls += 1
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds:
            return frames, calls, elapsed


def _paired_rates(ours: Callable[[], int], raw: Callable[[], int], min_time: float,
                  slices: int = BASELINE_SLICES) -> tuple[float, float, float]:
    """(ours frames/s, raw frames/s, ours frames per call): ``ours`` and ``raw`` (each returns
    its frames) called in turn for ``min_time / slices`` s each, ``slices`` times, so that the
    shared machine's changes of speed, which last seconds, fall on both alike."""
    ours_total, raw_total = np.zeros(3), np.zeros(3)  # frames, calls, seconds
    for _ in range(slices):
        ours_total += _run_for(ours, min_time / slices)
        raw_total += _run_for(raw, min_time / slices)
    (frames, calls, seconds), (raw_frames, _, raw_seconds) = ours_total, raw_total
    return frames / seconds, raw_frames / raw_seconds, frames / calls


def _bench_baseline_env(name: str, args, min_time: float) -> tuple[list, list]:
    """Rows and notes of one environment of ``bench_baselines``."""
    import gymnasium as gym
    from hydra import compose, initialize_config_dir

    from gp_torchrl.algorithm import RunContext
    from gp_torchrl.envs import assess, make_lanes, reseed
    from gp_torchrl.experiment import ALGORITHMS

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        cfg = compose("config", overrides=[f"env={name}", f"algo={args.algo}"])
    probe = gym.make(cfg.env.id)
    n_inputs, n_actions = int(probe.observation_space.shape[0]), int(probe.action_space.n)
    probe.close()
    k = args.individuals or (8 if args.quick else cfg.evolution.lambda_)
    max_steps = min(cfg.env.max_episode_steps, 100) if args.quick else cfg.env.max_episode_steps
    random.seed(args.seed)
    algorithm = ALGORITHMS[args.algo](cfg, RunContext(cfg, n_inputs, n_actions))
    env = make_lanes(cfg.env.id, k, 1, seed=0, max_episode_steps=max_steps)
    vec = gym.vector.SyncVectorEnv(
        [lambda: gym.make(cfg.env.id, max_episode_steps=max_steps) for _ in range(k)])
    vec.reset(seed=args.seed)
    vec.action_space.seed(args.seed)
    calls = [0]

    def raw() -> int:
        vec.step(vec.action_space.sample())
        return k

    rows, notes = [], []
    for label, population in _baseline_populations(algorithm, k, name, args.algo).items():
        policy = algorithm.policy(population)

        def ours(policy=policy) -> int:
            reseed(env, args.seed * 1000 + calls[0])  # a new set of episodes every call
            calls[0] += 1
            return assess(env, policy, 1).frames

        ours()  # warm-up
        ours_rates, raw_rates, ratios, per_call = [], [], [], []
        for _ in range(args.repeats):
            rate, raw_rate, frames = _paired_rates(ours, raw, min_time)
            ours_rates.append(rate)
            raw_rates.append(raw_rate)
            ratios.append(rate / raw_rate)
            per_call.append(frames)
        ours_rate, raw_rate = statistics.median(ours_rates), statistics.median(raw_rates)
        ratio = statistics.median(ratios)  # of the repeats' own ratios
        rows.append([cfg.env.id, label, f"K={k}", f"{ours_rate:,.0f}", f"{raw_rate:,.0f}",
                     f"{ratio:.2f}x", f">= {BASELINE_TARGET:g}x",
                     f"**{'PASS' if ratio >= BASELINE_TARGET else 'FAIL'}**"])
        notes.append(f"{cfg.env.id}, {label}: {statistics.median(per_call):,.0f} frames per "
                     f"assessment of {k} episodes (max_episode_steps={max_steps})")
    env.close()
    vec.close()
    return rows, notes


def bench_baselines(args) -> int:
    """Tree GP / Linear GP assessment frames/s vs raw SyncVectorEnv on the same lanes."""
    torch.set_num_threads(1)
    min_time = 0.3 if args.quick else 2.0
    algos = ("treegp", "lineargp") if args.algo == "both" else (args.algo,)
    rows, notes = [], []
    for algo in algos:
        for name in args.envs.split(","):
            one = argparse.Namespace(**{**vars(args), "algo": algo})
            env_rows, env_notes = _bench_baseline_env(name, one, min_time)
            rows += [[algo, *row] for row in env_rows]
            notes += [f"{algo}: {note}" for note in env_notes]
    print(f"{' and '.join(algos)} assessment (1 episode per individual, K lanes, greedy, exact "
          f"episode accounting) vs raw gymnasium SyncVectorEnv of K lanes (random actions, "
          f"autoreset); each of {args.repeats} repeats alternates the two {BASELINE_SLICES} "
          f"times for >= {min_time / BASELINE_SLICES:g} s each; the medians of the repeats' "
          f"rates, and of their ratios")
    for note in notes:
        print(f"- {note}")
    print_table(["algo", "env", "population", "lanes", "assess frames/s", "raw frames/s",
                 "ratio", "target", "result"], rows, markdown=True)
    return 0  # a missed speed target is reported, not an error

def bench_workers(args) -> int:
    """Frames/s of a GP-DQN generation and a Tree GP assessment round on W env workers."""
    from benchmarks import workers  # scripts/benchmarks/workers.py

    return workers.main(args)


def workers_args(parser: argparse.ArgumentParser) -> None:
    from benchmarks import workers

    workers.add_arguments(parser)


# --- CLI -----------------------------------------------------------------------------------------
COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "forest": bench_forest,
    "gpdqn": bench_gpdqn,
    "baselines": bench_baselines,
    "distill": distill_bench.main,
    "workers": bench_workers,
}
"""Subcommand name -> benchmark function (prints its own table, returns an exit status)."""

COMMAND_ARGS: dict[str, Callable[[argparse.ArgumentParser], None]] = {
    "gpdqn": gpdqn_args,
    "distill": distill_bench.add_arguments,
    "baselines": baselines_args,
    "workers": workers_args,
}
"""Subcommand name -> function adding that subcommand's own options to its parser."""


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--repeats", type=int, default=None,
                        help="timed repeats per measurement (median reported; default 7, quick 3)")
    common.add_argument("--quick", action="store_true",
                        help="tiny sizes: a smoke test that runs in a few seconds")
    common.add_argument("--seed", type=int, default=0, help="seed of trees and observations")
    common.add_argument("--min-time", type=float, default=None,
                        help="seconds per timed repeat (calls are looped to reach it; "
                             "default 0.05, quick 0.005)")
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name, fn in COMMANDS.items():
        doc = (fn.__doc__ or name).strip().splitlines()[0]
        command = sub.add_parser(name, parents=[common], help=doc, description=doc)
        if name in COMMAND_ARGS:
            COMMAND_ARGS[name](command)
    args = parser.parse_args(argv)
    if args.repeats is None:
        args.repeats = 3 if args.quick else 7
    if args.min_time is None:
        args.min_time = 0.005 if args.quick else 0.05
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")
    if args.min_time < 0:
        parser.error("--min-time must be >= 0")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(1)
    return COMMANDS[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
