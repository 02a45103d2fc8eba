"""``python scripts/bench.py forest``: the Forest (batched tree program) against DEAP+numpy,
naive torch autograd and pyoperon, on inference, training, large batches and compile time.

Node evaluations: every node of every tree, leaves included, times the number of rows.

Exit status: 0 when everything ran, even if speed targets FAIL; 1 when the Forest raised,
returned a wrong shape, or computed wrong values (checked in float64 against the numpy
reference and, for gradients, against naive torch autograd).
"""

from __future__ import annotations

import gc
import math
import random
import statistics
import time
import traceback
from dataclasses import dataclass

import numpy as np
import torch
from deap import gp

from benchmarks.naive import (
    compile_numpy,
    count_float64_promotions,
    naive_torch,
    numpy_columns,
    numpy_forward,
    numpy_outputs,
)
from benchmarks.operon import pyoperon_setup
from benchmarks.timing import Timing, fmt_rate, fmt_time, measure, print_table
from gp_torchrl.trees.primitives import make_pset

N_INPUTS = 8
N_TREES = 4  # A: trees (outputs) per individual
GEN_DEPTH = (2, 6)  # gp.genHalfAndHalf(pset, 2, 6)
ADD_CAP = 1 << 27  # largest single torch.add of the "machine limit" (elements); larger ones chunk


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
        from gp_torchrl.trees.forest import Forest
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


def _continuous_row(args) -> bool:
    """The continuous row: frames/s of a Tree GP assessment round on Pendulum-v1 (Box actions,
    the Forest's outputs clipped to the bounds) against raw ``SyncVectorEnv`` stepping of the
    same K lanes, in the same run (``bench.py baselines``' measure). True if it crashed."""
    import argparse

    from benchmarks.baselines import BASELINE_TARGET, bench_baseline_env

    try:
        rows, notes = bench_baseline_env(
            "pendulum", argparse.Namespace(**{**vars(args), "algo": "treegp",
                                              "individuals": None}),
            0.3 if args.quick else 2.0)
    except Exception:
        print(f"- case continuous crashed:\n{traceback.format_exc()}")
        return True
    print(f"continuous: Tree GP assessment of Pendulum-v1 (1 episode per individual, clipped "
          f"Box actions) vs raw gymnasium SyncVectorEnv of the same K lanes (target >= "
          f"{BASELINE_TARGET:g}x)")
    for note in notes:
        print(f"- {note}")
    print_table(["env", "population", "lanes", "assess frames/s", "raw frames/s", "ratio",
                 "target", "result"], rows, markdown=True)
    return False


def main(args) -> int:
    """The Forest (batched tree program) against DEAP+numpy, naive torch and pyoperon."""
    torch.manual_seed(args.seed)
    pset = make_pset(N_INPUTS, "gpdqn")
    Forest, import_error = _import_forest()
    notes: list[str] = []
    if Forest is None:
        notes.append(f"gp_torchrl.trees.forest.Forest not importable: {import_error}")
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
    print()
    crashed |= _continuous_row(args)
    # Failed speed targets are reported, not an error; a crash, a misbehaving Forest (ERROR)
    # or wrong values exit 1, so --quick works as a smoke test.
    errored = crashed or any(r.passed is None or "WRONG" in r.ratio_text for r in rows)
    return 1 if errored else 0


