"""Tests of gp_torchrl.linear: the Linear GP register machine (Videau et al. 2022).

* Values: ProgramBatch (torch, batched over the population) against ``reference_outputs``, the
  plain instruction-by-instruction numpy interpreter, on random programs of every op with edge
  observations and constants; intron removal against the reference.
* Structure: liveness on hand-built programs, complexity, listing and formulas written by hand.
* Variation: length bounds, deletion twice as likely as insertion, validity, determinism,
  DEAP's varOr.
* JSON: exact round trip, and a table of malformed entries that must all be refused.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import random

import numpy as np
import pytest
import sympy
import torch
from deap import algorithms

from gp_torchrl.linear import (
    MAX_FORMULA_NODES,
    MAX_PROGRAM_LENGTH,
    OP_SETS,
    OPS,
    Instruction,
    LinearGPSpec,
    Program,
    ProgramBatch,
    ProgramParseError,
    check_program,
    complexity,
    effective_instructions,
    formula_size,
    formula_strings,
    init_population,
    make_spec,
    make_toolbox,
    mutate,
    program_from_dict,
    program_to_dict,
    random_program,
    reference_outputs,
    remove_introns,
    to_listing,
    to_sympy,
)
from gp_torchrl.linear import mutation as lgp_mutation
from gp_torchrl.rl.actors import ArgmaxAction

ALL_OPS = tuple(OPS)
I = Instruction  # noqa: E741

# Observation values at and around the guards of the protected ops, and large values.
EDGE_VALUES = (
    0.0, -0.0, 1e-7, -1e-7, 1e-6, -1e-6, 1e-3, -1e-3, 1.0, -1.0, 0.5, 20.0, -20.0,
    10.0, 1e3, -1e3, 1e6, -1e8, 1e12, -1e20,
)  # fmt: skip
# Constants: zero, tiny, guards, large.
EDGE_CONSTANTS = (0.0, 1.0, -1.0, 1e-7, -1e-7, 2.5, 1e3, -3.7, 1e-3, 20.0, 1e6, 10.0)


# --- helpers ------------------------------------------------------------------------------------
def edge_observations(rng, batch: int, n: int) -> np.ndarray:
    """``[batch, n]`` float64 holding float32-exact values: the first rows are each edge value
    in every feature, the rest uniform in [-3, 3] with about 40 % edge values mixed in."""
    X = rng.uniform(-3.0, 3.0, size=(batch, n))
    pick = rng.random((batch, n)) < 0.4
    X[pick] = rng.choice(EDGE_VALUES, size=int(pick.sum()))
    m = min(batch, len(EDGE_VALUES))
    X[:m] = np.asarray(EDGE_VALUES[:m])[:, None]
    return X.astype(np.float32).astype(np.float64)


def random_population(spec: LinearGPSpec, n: int, seed: int, max_length: int = 40):
    """``n`` random programs of 1 .. max_length instructions, each with its own constants
    (mostly edge constants, some random)."""
    random.seed(seed)
    programs = []
    for _ in range(n):
        consts = tuple(random.choice(EDGE_CONSTANTS) if random.random() < 0.7
                       else random.uniform(-5, 5) for _ in range(spec.n_constants))
        programs.append(random_program(dataclasses.replace(spec, constants=consts), 1,
                                       max_length))
    return programs


def close(x: np.ndarray, ref: np.ndarray, tol: float) -> np.ndarray:
    """Elementwise ``|x - ref| <= tol * max(1, |ref|)``."""
    return np.abs(x - ref) <= tol * np.maximum(1.0, np.abs(ref))


def references(programs, X: np.ndarray, dtype=np.float64) -> np.ndarray:
    """``[K, B, A]`` reference outputs (``X`` shared ``[B, n]`` or per program ``[K, B, n]``)."""
    return np.stack([
        reference_outputs(p, X if X.ndim == 2 else X[k], dtype=dtype)
        for k, p in enumerate(programs)
    ]).astype(np.float64)


def assert_matches(out, ref, mask, tol, programs, what):
    bad = mask & ~close(out, ref, tol)
    if bad.any():
        lines = [
            f"  k={k} b={b} a={a}: batch {out[k, b, a]!r}, reference {ref[k, b, a]!r}, "
            f"program {list(programs[k])[:8]}"
            for k, b, a in np.argwhere(bad)[:5]
        ]
        pytest.fail(f"{what}: {int(bad.sum())} mismatches\n" + "\n".join(lines))


def hand_spec(**changes) -> LinearGPSpec:
    """r0 r1 r2 calc | r3 = x0, r4 = x1 | r5 = 2.0, r6 = 0.5; output r0."""
    spec = LinearGPSpec(n_inputs=2, n_outputs=1, n_calc=3, constants=(2.0, 0.5), ops=ALL_OPS)
    return dataclasses.replace(spec, **changes)


def hand_program(**spec_changes) -> Program:
    """A program with introns of every kind; effective: 1, 2, 3, 4, 7 (hand-computed)."""
    return Program([
        I("div", 0, 4, 6),    # 0  intron: r0 is overwritten by 1 (unguarded) before any read
        I("mul", 0, 3, 5),    # 1  r0 = 2 x0; effective only because 3 is guarded
        I("if_lt", 0, 4, 6),  # 2  effective branch: guards 3
        I("add", 0, 4, 6),    # 3  r0 = x1 + 0.5 where x1 < 0.5 (old r0 survives elsewhere)
        I("mul", 1, 3, 3),    # 4  r1 = x0 * x0, read by 7
        I("if_gt", 0, 3, 4),  # 5  intron: guards an intron
        I("sin", 2, 3, 0),    # 6  intron: r2 is never read
        I("sub", 0, 0, 1),    # 7  r0 = r0 - r1
        I("exp", 1, 0, 0),    # 8  intron: r1 only feeds 9
        I("add", 2, 1, 5),    # 9  intron: r2 is not an output
        I("if_gt", 0, 0, 5),  # 10 intron: a branch with nothing after it
    ], hand_spec(**spec_changes))


def all_ops_program() -> Program:
    """Every op once, outputs r0 and r1 (registers: r0..r3 calc, r4..r6 = x0..x2,
    r7..r9 = 2.0, 0.5, 3.0)."""
    spec = LinearGPSpec(n_inputs=3, n_outputs=2, n_calc=4, constants=(2.0, 0.5, 3.0),
                        ops=ALL_OPS)
    return Program([
        I("pow", 2, 4, 7), I("mod", 3, 5, 9), I("add", 0, 2, 3), I("sin", 1, 6, 6),
        I("if_gt", 0, 4, 5), I("if_lt", 0, 6, 9), I("mul", 1, 1, 0), I("exp", 2, 8, 8),
        I("log", 3, 5, 5), I("div", 0, 0, 2), I("sub", 1, 1, 3), I("ifneg", 3, 4, 5),
        I("add", 0, 0, 3), I("gt", 2, 5, 6), I("add", 1, 1, 2), I("lt", 2, 4, 6),
        I("sub", 0, 0, 2),
    ], spec)


# --- 1. ProgramBatch against the reference interpreter -----------------------------------------
@pytest.mark.parametrize("threshold", [False, True])
@pytest.mark.parametrize("shared", [True, False])
def test_program_batch_matches_reference(threshold, shared):
    """320 random programs of every op (1 .. 40 instructions, about 30 % branches), edge
    observations and constants, shared ([B, n]) or per-program ([K, B, n]) observations.

    float64: every output equals the reference to 1e-9 (relative to max(1, |ref|)).
    float32: the same to 1e-5 wherever the computation is well-conditioned, i.e. where the
    reference run in float32 stays within 1e-6 of the float64 one (sin of 1e12, fmod of a large
    value, cancellations, comparisons of nearly equal values are not; at least 95 % are).
    """
    spec = LinearGPSpec(n_inputs=3, n_outputs=1 if threshold else 2, n_calc=4,
                        constants=EDGE_CONSTANTS, ops=ALL_OPS, threshold=threshold, max_length=40)
    programs = random_population(spec, 320, seed=7 + threshold + 2 * shared)
    rng = np.random.default_rng(1 + shared)
    X = edge_observations(rng, 48, 3) if shared else np.stack(
        [edge_observations(rng, 12, 3) for _ in programs])
    ref = references(programs, X)
    assert np.isfinite(ref).all()
    with torch.no_grad():
        out64 = ProgramBatch(programs, dtype=torch.float64)(torch.as_tensor(X)).numpy()
        batch32 = ProgramBatch(programs)
        out32 = batch32(torch.as_tensor(X, dtype=torch.float32)).numpy()
    assert out64.shape == out32.shape == ref.shape
    assert out32.dtype == np.float32
    assert_matches(out64, ref, np.ones(ref.shape, bool), 1e-9, programs, "float64")
    mask = close(references(programs, X, dtype=np.float32), ref, 1e-6)
    assert mask.mean() > 0.95, mask.mean()
    assert_matches(out32.astype(np.float64), ref, mask, 1e-5, programs, "float32")
    if threshold:
        assert set(np.unique(out32)) <= {0.0, 1.0}
    # the batch really evaluates the intron-free programs, one step per position
    assert batch32.n_steps == max(len(remove_introns(p)) for p in programs)
    assert sum(len(p) for p in batch32.effective) < sum(len(p) for p in programs)


def test_protected_ops_on_their_guards():
    """Each protected op exactly at, just inside and just outside its guard (float64 and
    float32 against the reference, and the values docs/design.md / the module docstring state)."""
    spec = LinearGPSpec(n_inputs=2, n_outputs=1, n_calc=1, constants=(), ops=ALL_OPS)
    x = [0.0, 1e-6, 1.0000001e-6, -1e-6, 1e-3, 1.0001e-3, 999.9, 1e3, 20.0, 21.0, 1e20]
    X = np.array([[a, b] for a in x for b in x + [10.0, 10.5, -10.0]])
    cases = {
        "div": np.where(np.abs(X[:, 1]) > 1e-6, X[:, 0] / np.where(X[:, 1] == 0, 1, X[:, 1]),
                        1.0),
        "log": np.where(np.abs(X[:, 0]) > 1e-6, np.log(np.abs(X[:, 0]) + (X[:, 0] == 0)), 0.0),
        "exp": np.exp(np.minimum(X[:, 0], 20.0)),
        "mod": np.where(np.abs(X[:, 1]) > 1e-3, np.fmod(X[:, 0], np.where(X[:, 1] == 0, 1,
                                                                          X[:, 1])), 0.0),
    }
    ok = (np.abs(X[:, 1]) <= 10) & (np.abs(X[:, 0]) > 1e-3) & (np.abs(X[:, 0]) < 1e3)
    with np.errstate(all="ignore"):
        cases["pow"] = np.where(ok, np.abs(X[:, 0]) ** X[:, 1], 1.0)
    for op, expected in cases.items():
        prog = Program([I(op, 0, 1, 2)], spec)
        expected = np.clip(expected, -1e15, 1e15)
        np.testing.assert_allclose(reference_outputs(prog, X)[:, 0], expected, rtol=1e-12,
                                   err_msg=op)
        # float32 decides the guards in float32 (float32(1e-3) > 1e-3): against the reference
        # run in float32 there
        out = ProgramBatch([prog], dtype=torch.float64)(torch.as_tensor(X)).numpy()[0, :, 0]
        np.testing.assert_allclose(out, reference_outputs(prog, X)[:, 0], rtol=1e-12,
                                   err_msg=f"{op} float64")
        X32 = X.astype(np.float32)
        out = ProgramBatch([prog])(torch.as_tensor(X32)).numpy()[0, :, 0]
        ref32 = reference_outputs(prog, X32, dtype=np.float32)[:, 0]
        np.testing.assert_allclose(out, ref32, rtol=1e-6, err_msg=f"{op} float32")
    # clipping: x1 * x1 (float32: 3e38 ** 2 overflows to inf) and its square stay at the
    # register limit; 0 - that at minus the limit
    prog = Program([I("mul", 0, 2, 2), I("mul", 0, 0, 0), I("sub", 0, 1, 0)], spec)
    X = np.array([[0.0, 1e20], [0.0, -1e20], [0.0, 3e38]])
    np.testing.assert_array_equal(reference_outputs(prog, X)[:, 0], [-1e15] * 3)
    for dtype in (torch.float64, torch.float32):
        out = ProgramBatch([prog], dtype=dtype)(torch.as_tensor(X, dtype=dtype))
        torch.testing.assert_close(out[0, :, 0], torch.full((3,), -1e15, dtype=dtype),
                                   rtol=0, atol=0)


def test_branches_guard_rows_independently():
    """``if`` chains are conjunctions evaluated per row; shared and per-program observations;
    a thresholded single output works with ArgmaxAction."""
    spec = LinearGPSpec(n_inputs=2, n_outputs=1, n_calc=2, constants=(0.0, 5.0),
                        ops=ALL_OPS, threshold=True)
    # r0 = 5 where x0 > 0 and x1 < 0, else -5 (r0 = 0 - 5 first)
    prog = Program([
        I("sub", 0, 4, 5), I("if_gt", 0, 2, 4), I("if_lt", 0, 3, 4), I("add", 0, 5, 4),
    ], spec)
    other = Program([I("if_lt", 0, 2, 3), I("add", 0, 2, 5)], spec)  # 5 + x0 where x0 < x1
    X = np.array([[1.0, -1.0], [1.0, 1.0], [-1.0, -1.0], [-1.0, 1.0], [-6.0, 2.0]])
    expected = {0: [1.0, 0.0, 0.0, 0.0, 0.0], 1: [0.0, 0.0, 0.0, 1.0, 0.0]}
    batch = ProgramBatch([prog, other])
    out = batch(torch.as_tensor(X, dtype=torch.float32))
    assert out.shape == (2, 5, 1)
    for k, p in enumerate((prog, other)):
        np.testing.assert_array_equal(reference_outputs(p, X)[:, 0], expected[k])
        np.testing.assert_array_equal(out[k, :, 0].numpy(), expected[k])
    actions = ArgmaxAction()(out)
    assert actions.dtype == torch.int64
    np.testing.assert_array_equal(actions.numpy(), np.array([expected[0], expected[1]]))
    # per-program observations: program 1 sees the rows reversed
    per = torch.as_tensor(np.stack([X, X[::-1]]), dtype=torch.float32)
    out = batch(per).numpy()
    np.testing.assert_array_equal(out[0, :, 0], expected[0])
    np.testing.assert_array_equal(out[1, :, 0], reference_outputs(other, X[::-1])[:, 0])


@pytest.mark.parametrize("threshold", [False, True])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["f32", "f64"])
def test_numpy_forward_gives_forwards_outputs_bit_for_bit(threshold, dtype):
    """ProgramBatch.numpy_forward (the compiled interpreter of the direct assessment loop) on
    300 random programs of its ops (branches, chains, protected division at its guard, the
    register limit) with edge observations and constants: the very outputs of forward, NaN and
    infinities included; its output array is reused; wrong shapes raise; programs with an op
    it leaves to torch (sin) give None."""
    from gp_torchrl import native as _native
    from gp_torchrl.linear import NATIVE_LGP_OPS

    assert _native.load() is not None, _native._state["error"]  # CI has g++: never skip
    spec = LinearGPSpec(n_inputs=3, n_outputs=1 if threshold else 2, n_calc=4,
                        constants=EDGE_CONSTANTS, ops=NATIVE_LGP_OPS, threshold=threshold,
                        max_length=40)
    programs = random_population(spec, 300, seed=31 + threshold)
    rng = np.random.default_rng(5)
    rows = 9
    X = np.stack([edge_observations(rng, rows, 3) for _ in programs]).astype(np.float32)
    batch = ProgramBatch(programs, dtype=dtype)
    forward = batch.numpy_forward(rows)
    out = forward(X.reshape(-1, 3))
    with torch.no_grad():
        expected = batch(torch.as_tensor(X)).numpy()
    assert out.shape == expected.shape == (300, rows, spec.n_outputs)
    assert out.dtype == expected.dtype
    same = (out == expected) | (np.isnan(out) & np.isnan(expected))
    assert same.all(), np.argwhere(~same)[:5]
    if not threshold:  # large values were reached
        assert np.abs(expected[np.isfinite(expected)]).max() > 1e6
    else:
        assert set(np.unique(out)) == {0.0, 1.0}
    again = forward(X[::-1].reshape(-1, 3).copy())
    assert again is out
    with torch.no_grad():
        np.testing.assert_array_equal(again, batch(torch.as_tensor(X[::-1].copy())).numpy())
    with pytest.raises(ValueError, match="shape"):
        forward(X)
    spec = dataclasses.replace(spec, ops=("add", "sin"))
    assert ProgramBatch(random_population(spec, 20, seed=3)).numpy_forward(rows) is None


def test_program_batch_shapes_errors_and_moves():
    spec = make_spec(3, 3, ops="all")
    programs = random_population(spec, 6, seed=3, max_length=12)
    batch = ProgramBatch(programs)
    X = torch.randn(6, 2, 4, 3)
    out = batch(X)
    assert out.shape == (6, 2, 4, 3) and out.dtype == torch.float32
    flat = batch(X.reshape(6, 8, 3))
    torch.testing.assert_close(out.reshape(6, 8, 3), flat, rtol=0, atol=0)
    for k, p in enumerate(programs):
        ref = reference_outputs(p, X[k].reshape(8, 3).numpy().astype(np.float64))
        np.testing.assert_allclose(flat[k].numpy(), ref, rtol=1e-5, atol=1e-5)
    moved = ProgramBatch(programs).to(torch.float64)
    direct = ProgramBatch(programs, dtype=torch.float64)
    x = torch.randn(5, 3, dtype=torch.float64)
    torch.testing.assert_close(moved(x), direct(x), rtol=0, atol=0)
    assert moved.constants.dtype == torch.float64
    with pytest.raises(ValueError, match=r"must be \[B, 3\]"):
        batch(torch.randn(5, 4))
    with pytest.raises(ValueError, match="leading dim"):
        batch(torch.randn(5, 2, 3))
    with pytest.raises(ValueError, match="at least one"):
        ProgramBatch([])
    with pytest.raises(ValueError, match="layout"):
        ProgramBatch([programs[0], random_program(make_spec(4, 3), 1, 3)])
    with pytest.raises(ValueError, match="dest"):
        ProgramBatch([Program([I("add", 9, 0, 0)], spec)])
    # programs without effective instructions output the initial registers (0)
    empty = ProgramBatch([Program([I("add", 3, 4, 5)], spec)])
    assert empty.n_steps == 0
    assert (empty(torch.randn(2, 3)) == 0).all()


# --- 2. introns, liveness, complexity ----------------------------------------------------------
def test_effective_instructions_of_hand_built_program():
    prog = hand_program()
    assert effective_instructions(prog) == [1, 2, 3, 4, 7]
    assert remove_introns(prog) == [prog[i] for i in (1, 2, 3, 4, 7)]
    # mul 1 + if_lt 4 + add 1 + mul 1 + sub 1
    assert complexity(prog) == prog.complexity == 8
    # unguarded, instruction 1 kills r0: then only 3 (now unguarded), 4 and 7 are effective
    unguarded = Program([ins for i, ins in enumerate(prog) if i != 2], prog.spec)
    assert effective_instructions(unguarded) == [2, 3, 6]
    assert complexity(unguarded) == 3
    # two outputs: r1 (written last by 8) becomes live, and with it 4 and 7 via 8
    two = Program(prog, hand_spec(n_outputs=2))
    assert effective_instructions(two) == [1, 2, 3, 4, 7, 8]
    assert complexity(two) == 12
    X = np.array([[1.5, -2.0], [0.3, 0.7], [-1.0, 0.5], [2.0, 0.49]])
    x0, x1 = X[:, 0], X[:, 1]
    expected = np.where(x1 < 0.5, x1 + 0.5, 2.0 * x0) - x0 * x0
    np.testing.assert_allclose(reference_outputs(prog, X)[:, 0], expected, rtol=1e-15)


def test_complexity_costs():
    """Videau's opcode complexities; branches count when effective."""
    expected = {"add": 1, "sub": 1, "mul": 1, "pow": 2, "div": 2, "mod": 4, "sin": 4,
                "exp": 4, "log": 3, "ifneg": 4, "gt": 4, "lt": 4, "if_gt": 4, "if_lt": 4}
    assert {name: op.complexity for name, op in OPS.items()} == expected
    spec = hand_spec()
    for name in expected:
        if OPS[name].branch:
            prog = Program([I(name, 0, 3, 4), I("add", 0, 3, 4)], spec)
            assert complexity(prog) == expected[name] + 1
        else:
            assert complexity(Program([I(name, 0, 3, 4)], spec)) == expected[name]
            assert complexity(Program([I(name, 1, 3, 4)], spec)) == 0  # r1 is not an output


@pytest.mark.slow
def test_removing_introns_keeps_outputs_on_random_programs():
    """Intron removal keeps reference outputs bit for bit; complexity is the cost sum of the
    intron-free program; removal is idempotent; and changing any intron (its op and sources,
    keeping dest) never changes the outputs (the effective set is not too small)."""
    spec = LinearGPSpec(n_inputs=3, n_outputs=2, n_calc=4, constants=EDGE_CONSTANTS,
                        ops=ALL_OPS, max_length=40)
    programs = random_population(spec, 200, seed=11)
    X = edge_observations(np.random.default_rng(5), 24, 3)
    random.seed(0)
    n_introns = 0
    for prog in programs:
        ref = reference_outputs(prog, X)
        clean = remove_introns(prog)
        np.testing.assert_array_equal(reference_outputs(clean, X), ref)
        assert complexity(prog) == sum(OPS[ins.op].complexity for ins in clean)
        assert effective_instructions(clean) == list(range(len(clean)))
        assert remove_introns(clean) == clean
        effective = set(effective_instructions(prog))
        for i, ins in enumerate(prog):
            if i in effective:
                continue
            n_introns += 1
            kinds = [op for op in ALL_OPS if OPS[op].branch == OPS[ins.op].branch]
            changed = Program(prog, prog.spec)
            changed[i] = ins._replace(op=random.choice(kinds), a=random.randrange(19),
                                      b=random.randrange(19))
            np.testing.assert_array_equal(reference_outputs(changed, X), ref)
    assert n_introns > 500


# --- 3. variation ---------------------------------------------------------------------------------
def test_random_program_and_population():
    spec = make_spec(4, 2)
    random.seed(3)
    first = init_population(spec, 50)
    random.seed(3)
    again = init_population(spec, 50)
    assert first == again
    for prog in first:
        check_program(prog)
        assert 2 <= len(prog) <= 5
        assert not OPS[prog[-1].op].branch
        assert prog.fitness is not first[0].fitness or prog is first[0]
    assert any(OPS[ins.op].branch for p in first for ins in p)
    assert any(ins.a >= spec.constant_offset or ins.b >= spec.constant_offset
               for p in first for ins in p)
    with pytest.raises(ValueError, match="min_length"):
        random_program(spec, 0, 3)
    with pytest.raises(ValueError, match="min_length"):
        random_program(spec, 3, spec.max_length + 1)


def test_mutate_respects_lengths_and_keeps_programs_valid():
    spec = make_spec(4, 3, ops="all", min_length=2, max_length=6)
    random.seed(21)
    programs = init_population(spec, 20, 2, 6)
    lengths = set()
    changed = 0
    for _ in range(150):
        for i, prog in enumerate(programs):
            before = (list(prog), prog.spec)
            (mutant,) = mutate(prog)
            assert mutant is prog  # in place
            check_program(mutant)
            lengths.add(len(mutant))
            changed += (list(mutant), mutant.spec) != before
            programs[i] = mutant
    assert lengths == {2, 3, 4, 5, 6}  # both bounds reached, never crossed
    assert changed > 0.7 * 150 * 20


@pytest.mark.parametrize("exclusive", [False, True])
def test_deletion_twice_as_likely_as_insertion(monkeypatch, exclusive):
    """Count the operators mutate applies over 6000 seeded calls: deletion/insertion about
    2 (0.6 vs 0.3); independent mode tries each with its probability, exclusive mode applies
    exactly one per call."""
    counts = {"delete": 0, "insert": 0, "swap": 0, "modify": 0}
    for name in counts:
        original = getattr(lgp_mutation, f"_mut_{name}")

        def counting(*args, _name=name, _original=original, **kwargs):
            counts[_name] += 1
            return _original(*args, **kwargs)

        monkeypatch.setattr(lgp_mutation, f"_mut_{name}", counting)
    spec = make_spec(4, 2, ops="extended", max_length=40)
    random.seed(99)
    prog = random_program(spec, 20, 20)
    n = 6000
    for _ in range(n):
        before = sum(counts.values())
        mutate(prog, exclusive=exclusive)
        if exclusive:
            assert sum(counts.values()) == before + 1
    ratio = counts["delete"] / counts["insert"]
    assert 1.75 < ratio < 2.25, counts
    total = 1.5 if exclusive else 1.0
    for name, p in (("delete", 0.6), ("insert", 0.3), ("swap", 0.1), ("modify", 0.5)):
        expected = n * p / total
        assert abs(counts[name] - expected) < 5 * np.sqrt(expected), counts


def test_mutate_is_deterministic_under_seed():
    spec = make_spec(4, 2, ops="all")
    random.seed(1)
    parents = init_population(spec, 30)

    def mutants(seed):
        random.seed(seed)
        return [mutate(copy.deepcopy(p))[0] for p in parents for _ in range(3)]

    a, b, c = mutants(5), mutants(5), mutants(6)
    assert [(list(m), m.spec) for m in a] == [(list(m), m.spec) for m in b]
    assert [(list(m), m.spec) for m in a] != [(list(m), m.spec) for m in c]


def test_constant_mutation_changes_only_the_mutant():
    spec = hand_spec()
    prog = Program([I("mul", 0, 3, 5)], spec)  # reads constant register 5 (= 2.0)
    random.seed(4)
    clone = copy.deepcopy(prog)
    mutate(clone, p_delete=0, p_insert=0, p_swap=0, p_modify=1, modify_weights=(0, 0, 1))
    assert list(clone) == list(prog)
    assert clone.spec.constants[0] != 2.0 and clone.spec.constants[1] == 0.5
    assert prog.spec.constants == (2.0, 0.5)
    x = np.array([[1.5, 0.0]])
    np.testing.assert_allclose(reference_outputs(clone, x)[0, 0], 1.5 * clone.spec.constants[0])
    batch = ProgramBatch([prog, clone], dtype=torch.float64)  # constants may differ per program
    out = batch(torch.as_tensor(x)).numpy()
    np.testing.assert_allclose(out[:, 0, 0], [3.0, 1.5 * clone.spec.constants[0]])


def test_program_survives_deepcopy():
    prog = hand_program()
    prog.fitness.values = (12.5, 8.0)
    prog.returns = [10.0, 15.0]
    clone = copy.deepcopy(prog)
    assert type(clone) is Program and list(clone) == list(prog)
    assert clone.spec == prog.spec and clone.phenotype is None
    assert clone.fitness.values == (12.5, 8.0) and clone.fitness is not prog.fitness
    assert clone.returns == [10.0, 15.0] and clone.returns is not prog.returns
    assert clone.complexity == 8
    fresh = Program([], hand_spec())
    assert not fresh.fitness.valid and fresh.returns == [] and fresh.phenotype is None
    assert fresh.fitness is not Program([], hand_spec()).fitness
    with pytest.raises(TypeError, match="LinearGPSpec"):
        Program([])


def test_var_or_gives_valid_unaliased_offspring():
    spec = make_spec(4, 2)
    toolbox = make_toolbox(spec)
    random.seed(8)
    population = toolbox.population(20)
    for i, prog in enumerate(population):
        prog.fitness.values = (float(i), float(prog.complexity))
        prog.returns = [float(i)]
    snapshot = [(list(p), p.spec, list(p.returns)) for p in population]
    offspring = algorithms.varOr(population, toolbox, 30, cxpb=0.0, mutpb=1.0)
    assert len(offspring) == 30
    ids = {id(p) for p in population} | {id(p.returns) for p in population}
    for child in offspring:
        check_program(child)
        assert not child.fitness.valid
        assert id(child) not in ids and id(child.returns) not in ids
        child.append(I("add", 0, 0, 0))  # mutate further: parents must not see it
        child.returns.append(-1.0)
    assert [(list(p), p.spec, list(p.returns)) for p in population] == snapshot
    survivors = toolbox.select(population, 5)
    assert len(survivors) == 5 and all(s in population for s in survivors)
    with pytest.raises(TypeError, match="unknown mutation option"):
        make_toolbox(spec, p_deletion=0.5)


def test_make_spec_defaults():
    spec = make_spec(4, 2)
    assert (spec.n_inputs, spec.n_outputs, spec.n_calc, spec.threshold) == (4, 2, 4, False)
    assert spec.constants == tuple(float(i) for i in range(1, 11))
    assert spec.ops == OP_SETS["small"] == ("add", "sub", "mul", "div", "if_gt", "if_lt")
    assert (spec.p_const, spec.p_branch) == (0.3, 0.3)
    single = make_spec(4, 2, single_output=True)
    assert (single.n_outputs, single.threshold) == (1, True)
    assert make_spec(8, 4).n_calc == 4 and make_spec(8, 6).n_calc == 6
    assert make_spec(2, 3, ops="extended").ops == OP_SETS["extended"]
    for bad in (dict(n_actions=1), dict(n_actions=3, single_output=True), dict(ops="huge"),
                dict(ops=("add", "nop")), dict(ops=("if_gt",)), dict(n_calc=1)):
        kwargs = {"n_inputs": 4, "n_actions": 2, **bad}
        with pytest.raises(ValueError):
            make_spec(**kwargs)


# --- 4. export ------------------------------------------------------------------------------------
def test_listing_and_formula_of_hand_built_program():
    listing = "\n".join([
        "// output: r[0]",
        "r = {0.0, 0.0, 0.0, x0, x1, 2.0, 0.5}",
        "void individual(r){",
        "    r[0] = r[3] * r[5]",
        "    if (r[4] < r[6])",
        "        r[0] = r[4] + r[6]",
        "    r[1] = r[3] * r[3]",
        "    r[0] = r[0] - r[1]",
        "}",
    ])
    assert to_listing(hand_program()) == listing
    assert formula_strings(hand_program()) == [
        "-x0**2 + Piecewise((x1 + 0.5, x1 < 0.5), (2*x0, True))"
    ]
    thresholded = hand_program(threshold=True)
    assert to_listing(thresholded).splitlines()[0] == "// output: r[0] > 0 (action 1 where true)"
    assert formula_strings(thresholded) == [
        "-x0**2 + Piecewise((x1 + 0.5, x1 < 0.5), (2*x0, True)) > 0"
    ]
    spec = LinearGPSpec(n_inputs=1, n_outputs=2, n_calc=2, constants=(1.5,), ops=ALL_OPS)
    prog = Program([
        I("if_gt", 0, 2, 3), I("if_lt", 0, 3, 2), I("sin", 0, 2, 1), I("ifneg", 1, 2, 3),
        I("pow", 0, 0, 3), I("gt", 1, 1, 2),
    ], spec)
    assert to_listing(prog).splitlines()[1:] == [
        "r = {0.0, 0.0, x0, 1.5}",
        "void individual(r){",
        "    if (r[2] > r[3])",
        "        if (r[3] < r[2])",
        "            r[0] = sin(r[2])",
        "    r[1] = r[2] > r[3] ? -r[2] : r[2]",
        "    r[0] = r[0] ^ r[3]",
        "    r[1] = r[1] > r[2]",
        "}",
    ]
    assert to_listing(prog).splitlines()[0] == "// outputs: r[0], r[1] (action: argmax)"


def test_sympy_formula_evaluates_to_reference_outputs():
    prog = all_ops_program()
    exprs = to_sympy(prog)
    assert len(exprs) == 2
    symbols = sympy.symbols("x0 x1 x2")
    assert set().union(*(e.free_symbols for e in exprs)) <= set(symbols)
    functions = [sympy.lambdify(symbols, e, modules=[{"fmod": np.fmod}, "numpy"])
                 for e in exprs]
    rng = np.random.default_rng(2)
    X = rng.uniform(-2.5, 2.5, size=(40, 3))  # away from the guards: protections not shown
    X[np.abs(X) < 0.05] = 0.3
    ref = reference_outputs(prog, X)
    assert len(np.unique(ref[:, 1])) > 10  # both branch outcomes and varied values
    for a, fn in enumerate(functions):
        got = np.broadcast_to(np.asarray(fn(*X.T), dtype=np.float64), (len(X),))
        np.testing.assert_allclose(got, ref[:, a], rtol=1e-10, atol=1e-12)
    # and the hand-built program, substituting numbers
    prog = hand_program()
    (expr,) = to_sympy(prog)
    for row in ([1.5, -2.0], [0.3, 0.7], [-1.0, 0.25]):
        value = float(expr.subs({sympy.Symbol("x0"): row[0], sympy.Symbol("x1"): row[1]}))
        assert value == pytest.approx(reference_outputs(prog, np.array([row]))[0, 0], rel=1e-12)


def test_sympy_applies_protections_to_numbers():
    spec = hand_spec(constants=(0.0, 1e-7))
    cases = {
        "div": (I("div", 0, 3, 5), 1.0),  # x0 / 0 -> 1
        "log": (I("log", 0, 6, 6), 0.0),  # log(|1e-7|) -> 0
        "mod": (I("mod", 0, 3, 6), 0.0),  # fmod(x0, 1e-7) -> 0
        "pow": (I("pow", 0, 5, 3), None),  # |0| ** x0: Abs(0)**x0 not numeric, see below
    }
    for name, (ins, expected) in cases.items():
        (expr,) = to_sympy(Program([ins], spec))
        if expected is not None:
            assert expr == expected, name
    (expr,) = to_sympy(Program([I("pow", 0, 6, 6)], spec))  # |1e-7| ** 1e-7: out of domain
    assert expr == 1.0
    (expr,) = to_sympy(Program([I("exp", 0, 5, 5), I("mul", 0, 0, 6), I("exp", 0, 0, 0)],
                               hand_spec(constants=(30.0, 1.0))))
    assert float(expr) == pytest.approx(np.exp(20.0))  # exp(exp(30) capped) capped at 20


def test_formula_size_bounds_sympy_work():
    """Nested guarded writes double the formula: past MAX_FORMULA_NODES to_sympy refuses and
    formula_strings (hence program_to_dict) falls back to the listing."""
    # hand program: r0 = (x1 < 0.5 ? x1 + 0.5 : 2 x0) - x0 * x0
    # sizes: 1: 3; 2 (branch): 3; 3: 3 + guard 3 + old 3 = 9; 4: 3; 7: 1 + 9 + 3 = 13
    assert formula_size(hand_program()) == 13
    spec = hand_spec()
    doubling = [I("add", 0, 3, 4)]
    for _ in range(12):  # if (x0 > r0) r0 = r0 * r0: each guarded write more than doubles
        doubling += [I("if_gt", 0, 3, 0), I("mul", 0, 0, 0)]
    prog = Program(doubling, spec)
    assert formula_size(prog) > MAX_FORMULA_NODES
    with pytest.raises(ValueError, match="nodes"):
        to_sympy(prog)
    (text,) = formula_strings(prog)
    assert "see the listing" in text
    entry = program_to_dict(prog)
    assert entry["formula"] == [text]
    assert list(program_from_dict(json.loads(json.dumps(entry)))) == list(prog)


# --- 5. JSON --------------------------------------------------------------------------------------
def test_json_round_trip_is_exact():
    spec = LinearGPSpec(n_inputs=4, n_outputs=3, n_calc=5, constants=EDGE_CONSTANTS,
                        ops=ALL_OPS, max_length=12)
    programs = random_population(spec, 30, seed=17, max_length=12)
    programs.append(hand_program(threshold=True))
    X = edge_observations(np.random.default_rng(0), 16, 4)
    for prog in programs:
        entry = program_to_dict(prog, env="CartPole-v1", algo="lineargp", return_mean=1.5)
        text = json.dumps(entry)
        loaded = program_from_dict(json.loads(text))
        assert list(loaded) == list(prog) and loaded.spec == prog.spec
        assert all(type(ins) is Instruction for ins in loaded)
        assert entry["env"] == "CartPole-v1" and entry["return_mean"] == 1.5
        assert entry["complexity"] == complexity(prog)
        assert entry["listing"] == to_listing(prog)
        assert entry["formula"] == formula_strings(prog)
        assert len(entry["formula"]) == prog.spec.n_outputs
        Xp = X[:, : prog.spec.n_inputs]
        np.testing.assert_array_equal(reference_outputs(loaded, Xp), reference_outputs(prog, Xp))
        a = ProgramBatch([prog])(torch.as_tensor(Xp, dtype=torch.float32))
        b = ProgramBatch([loaded])(torch.as_tensor(Xp, dtype=torch.float32))
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    with pytest.raises(ValueError, match="computed"):
        program_to_dict(programs[0], complexity=3)
    with pytest.raises(ValueError, match="dest"):
        program_to_dict(Program([I("add", 7, 0, 0)], hand_spec()))


def _set(path, value):
    """Entry mutator: set ``entry[path[0]][path[1]]... = value``."""
    def change(entry):
        target = entry
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value
        return entry
    return change


def _delete(*path):
    def change(entry):
        target = entry
        for key in path[:-1]:
            target = target[key]
        del target[path[-1]]
        return entry
    return change


P, INS = "program", ("program", "instructions")
# hand_program: 3 calc registers (0..2), inputs 3, 4, constants 5, 6; 11 instructions
MALFORMED = {
    "entry is a list": lambda e: [e],
    "entry is a string": lambda e: json.dumps(e),
    "no program": _delete(P),
    "program is a string": _set((P,), "r[0] = x0"),
    "program is a list": _set((P,), [["add", 0, 3, 4]]),
    "missing field": _delete(P, "n_calc"),
    "unknown field": _set((P, "evil"), 1),
    "instructions not a list": _set(INS, "add 0 3 4"),
    "instruction is a string": _set((*INS, 0), "r[0] = r[3] / r[6]"),
    "instruction is a dict": _set((*INS, 0), {"op": "add", "dest": 0, "a": 3, "b": 4}),
    "instruction of 3 fields": _set((*INS, 0), ["add", 0, 3]),
    "instruction of 5 fields": _set((*INS, 0), ["add", 0, 3, 4, 5]),
    "unknown op": _set((*INS, 0, 0), "nop"),
    "op is code": _set((*INS, 0, 0), "__import__('os')"),
    "op is an expression": _set((*INS, 0, 0), "9**9**9**9"),
    "op is an int": _set((*INS, 0, 0), 0),
    "op outside the spec's ops": _set((P, "ops"), ["add", "sub", "mul", "if_gt", "if_lt"]),
    "dest = input register": _set((*INS, 0, 1), 3),
    "dest = constant register": _set((*INS, 0, 1), 6),
    "dest out of range": _set((*INS, 0, 1), 99),
    "dest negative": _set((*INS, 0, 1), -1),
    "source out of range": _set((*INS, 0, 2), 7),
    "source negative": _set((*INS, 0, 3), -1),
    "index is code": _set((*INS, 0, 2), "__import__('os')"),
    "index is an expression": _set((*INS, 0, 2), "9**9**9**9"),
    "index is a numeric string": _set((*INS, 0, 2), "3"),
    "index is a float": _set((*INS, 0, 2), 3.0),
    "index is a bool": _set((*INS, 0, 1), True),
    "index is huge": _set((*INS, 0, 2), 9 ** 99),
    "index is null": _set((*INS, 0, 3), None),
    "constant inf": _set((P, "constants", 0), float("inf")),
    "constant nan": _set((P, "constants", 1), float("nan")),
    "constant huge int": _set((P, "constants", 0), 10 ** 400),
    "constant string": _set((P, "constants", 0), "1e400"),
    "constant bool": _set((P, "constants", 0), True),
    "constants not a list": _set((P, "constants"), "2.0, 0.5"),
    "ops not a list": _set((P, "ops"), "add"),
    "ops unknown": _set((P, "ops"), ["add", "exec"]),
    "ops duplicate": _set((P, "ops"), ["add", "add", "sub", "mul", "div", "sin", "exp"]),
    "ops only branches": _set((P, "ops"), ["if_gt", "if_lt"]),
    "n_inputs string": _set((P, "n_inputs"), "2"),
    "n_inputs bool": _set((P, "n_inputs"), True),
    "n_inputs zero": _set((P, "n_inputs"), 0),
    "n_inputs code": _set((P, "n_inputs"), "__import__('os')"),
    "n_calc below n_outputs": _set((P, "n_outputs"), 4),
    "too many registers": _set((P, "n_inputs"), 10 ** 9),
    "threshold string": _set((P, "threshold"), "yes"),
    "min above max": _set((P, "min_length"), 20),
    "max_length unbounded": _set((P, "max_length"), MAX_PROGRAM_LENGTH + 1),
    "longer than max_length": _set((P, "max_length"), 5),
    "empty program": _set(INS, []),
    "p_const above 1": _set((P, "p_const"), 2.0),
    "p_branch string": _set((P, "p_branch"), "0.3"),
}


@pytest.mark.parametrize("case", list(MALFORMED))
def test_program_from_dict_rejects_malformed_entries(case):
    entry = json.loads(json.dumps(program_to_dict(hand_program())))
    program_from_dict(copy.deepcopy(entry))  # the untouched entry loads
    bad = MALFORMED[case](copy.deepcopy(entry))
    with pytest.raises(ProgramParseError) as info:
        program_from_dict(bad)
    message = str(info.value)
    assert message and "\n" not in message and len(message) < 400, message


def test_program_from_dict_reads_json_text_with_non_finite_constants_as_errors():
    entry = program_to_dict(hand_program())
    text = json.dumps(entry).replace('"constants": [2.0, 0.5]', '"constants": [NaN, Infinity]')
    assert "NaN" in text
    with pytest.raises(ProgramParseError, match="finite"):
        program_from_dict(json.loads(text))
