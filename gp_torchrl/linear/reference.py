"""The Linear GP reference interpreter: every instruction in order (introns included), numpy.

Paired with the fast path :class:`gp_torchrl.linear.batch.ProgramBatch` (torch, the whole
population at once): ``tests/test_lineargp.py::test_program_batch_matches_reference`` holds them
equal (and ``::test_removing_introns_keeps_outputs_on_random_programs`` holds intron removal to
this interpreter, bit for bit).
"""

from __future__ import annotations

import numpy as np

from gp_torchrl.linear.program import (
    MOD_EPS,
    POW_BASE_RANGE,
    POW_MAX_EXPONENT,
    REGISTER_LIMIT,
    Program,
    is_branch,
)
from gp_torchrl.trees.primitives import DIV_EPS, EXP_MAX, LOG_EPS

__all__ = ["reference_outputs"]

# --- reference interpreter (numpy) --------------------------------------------------------------
def _np_pow(a, b):
    aa = np.abs(a)
    ok = (np.abs(b) <= POW_MAX_EXPONENT) & (aa > POW_BASE_RANGE[0]) & (aa < POW_BASE_RANGE[1])
    with np.errstate(all="ignore"):
        return np.where(ok, np.power(np.where(ok, aa, 1.0), np.where(ok, b, 0.0)), 1.0)


def _np_div(a, b):
    ok = np.abs(b) > DIV_EPS
    return np.where(ok, a / np.where(ok, b, 1.0), 1.0)


def _np_mod(a, b):
    ok = np.abs(b) > MOD_EPS
    return np.where(ok, np.fmod(a, np.where(ok, b, 1.0)), 0.0)


def _np_log(a):
    ok = np.abs(a) > LOG_EPS
    return np.where(ok, np.log(np.where(ok, np.abs(a), 1.0)), 0.0)


# The reference semantics of every op; batch._TORCH_OPS (torch) and export._SYMPY_OPS (sympy) are
# held to them by tests/test_lineargp.py::test_program_batch_matches_reference,
# ::test_protected_ops_on_their_guards and ::test_sympy_formula_evaluates_to_reference_outputs.
_NP_OPS = {
    "add": lambda a, b: a + b,
    "sub": lambda a, b: a - b,
    "mul": lambda a, b: a * b,
    "pow": _np_pow,
    "div": _np_div,
    "mod": _np_mod,
    "sin": lambda a, b: np.sin(a),
    "exp": lambda a, b: np.exp(np.minimum(a, EXP_MAX)),
    "log": lambda a, b: _np_log(a),
    "ifneg": lambda a, b: np.where(a > b, -a, a),
    "gt": lambda a, b: (a > b).astype(a.dtype),
    "lt": lambda a, b: (a < b).astype(a.dtype),
    "if_gt": lambda a, b: a > b,
    "if_lt": lambda a, b: a < b,
}


# Paired with the fast path batch.ProgramBatch.forward: tests/test_lineargp.py::
# test_program_batch_matches_reference holds them equal.
def reference_outputs(program: Program, obs: np.ndarray, *, dtype=np.float64) -> np.ndarray:
    """Outputs ``[B, A]`` of ``program`` on observations ``obs [B, n_inputs]``, by a plain
    interpreter running every instruction in order (introns included), in ``dtype`` (float64
    by default; float32 only to measure rounding in tests). A continuous spec's outputs are the
    raw registers (the Box actor clips them to the action bounds)."""
    spec = program.spec
    obs = np.asarray(obs, dtype=dtype)
    if obs.ndim != 2 or obs.shape[1] != spec.n_inputs:
        raise ValueError(f"obs must be [B, {spec.n_inputs}], got shape {obs.shape}")
    registers = np.zeros((spec.n_registers, obs.shape[0]), dtype=dtype)
    registers[spec.input_offset:spec.constant_offset] = obs.T
    registers[spec.constant_offset:] = np.asarray(spec.constants, dtype=dtype)[:, None]
    guard = None  # rows where the pending branches hold (None: no pending branch)
    for ins in program:
        a, b = registers[ins.a], registers[ins.b]
        if is_branch(ins):
            holds = _NP_OPS[ins.op](a, b)
            guard = holds if guard is None else guard & holds
            continue
        with np.errstate(all="ignore"):
            value = _NP_OPS[ins.op](a, b)
        value = np.clip(value, -REGISTER_LIMIT, REGISTER_LIMIT)
        if guard is not None:
            value = np.where(guard, value, registers[ins.dest])
        registers[ins.dest] = value
        guard = None
    out = registers[: spec.n_outputs].T.copy()
    if spec.threshold:
        out = (out > 0).astype(dtype)
    return out


