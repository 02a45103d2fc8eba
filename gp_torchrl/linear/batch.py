"""The Linear GP fast path: :class:`ProgramBatch`, a population of programs as one torch module,
and its compiled (C++) twin :meth:`ProgramBatch.numpy_forward`.

Paired paths, each held equal by a test:

* :meth:`ProgramBatch.forward` (torch) and the numpy reference interpreter
  :func:`gp_torchrl.linear.reference.reference_outputs`:
  ``tests/test_lineargp.py::test_program_batch_matches_reference``;
* :meth:`ProgramBatch.numpy_forward` (C++) and :meth:`ProgramBatch.forward`, bit for bit:
  ``tests/test_lineargp.py::test_numpy_forward_gives_forwards_outputs_bit_for_bit``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial

import numpy as np
import torch
from torch import nn

from gp_torchrl.linear.program import (
    MOD_EPS,
    OPS,
    POW_BASE_RANGE,
    POW_MAX_EXPONENT,
    REGISTER_LIMIT,
    Program,
    check_instruction,
    is_branch,
    remove_introns,
    sources,
)
from gp_torchrl.trees.primitives import DIV_EPS, EXP_MAX, LOG_EPS

__all__ = ["NATIVE_LGP_OPS", "ProgramBatch"]

# --- batched torch evaluation -------------------------------------------------------------------
def _t_pow(a, b):
    aa = a.abs()
    ok = (b.abs() <= POW_MAX_EXPONENT) & (aa > POW_BASE_RANGE[0]) & (aa < POW_BASE_RANGE[1])
    return torch.where(ok, aa.pow(b), 1.0)


def _t_div(a, b):
    return (a / b).masked_fill_(b.abs() <= DIV_EPS, 1.0)


def _t_mod(a, b):
    return torch.fmod(a, b).masked_fill_(b.abs() <= MOD_EPS, 0.0)


def _t_log(a):
    aa = a.abs()
    return aa.log().masked_fill_(aa <= LOG_EPS, 0.0)


# Each kernel returns a new tensor (never a view of its arguments): results are clipped in place.
# The torch kernels of reference._NP_OPS, held to them by tests/test_lineargp.py::
# test_program_batch_matches_reference and ::test_protected_ops_on_their_guards.
_TORCH_OPS = {
    "add": torch.add,
    "sub": torch.sub,
    "mul": torch.mul,
    "pow": _t_pow,
    "div": _t_div,
    "mod": _t_mod,
    "sin": lambda a, b: torch.sin(a),
    "exp": lambda a, b: torch.exp(a.clamp(max=EXP_MAX)),
    "log": lambda a, b: _t_log(a),
    "ifneg": lambda a, b: torch.where(a > b, -a, a),
    "gt": lambda a, b: (a > b).to(a.dtype),  # lt and the branches are compiled to a > b
}
_BOUNDED_OPS = frozenset({"sin", "exp", "log", "gt", "lt"})  # results never need clipping
NATIVE_LGP_OPS = ("add", "sub", "mul", "div", "gt", "lt", "ifneg", "if_gt", "if_lt")
"""The ops of :meth:`ProgramBatch.numpy_forward` (C++; the order of its ``LgpOp`` codes)."""
_SWAPPED = {"lt": "gt", "if_lt": "if_gt"}  # a < b is b > a: one comparison kernel for both


@dataclass
class _Step:
    """One instruction position of the intron-free programs, for all programs that have one.

    ``m`` rows: the value instructions sorted by op (``segments``: op, start, end), then the
    branches (all compiled to ``a > b``: first those starting a chain, then those continuing
    one). ``gather`` holds flat register indices (``k * n_registers + r``): operand ``a`` of
    every row, operand ``b`` of every row, then (if a value row is guarded) the old value of
    every value row's ``dest``.
    """

    gather: torch.Tensor  # [2 m (+ n_value)]
    m: int
    n_value: int
    n_fresh: int  # branch rows that start a chain (the rest continue one)
    segments: list[tuple[str, int, int]]
    clip: bool
    dest: torch.Tensor  # [n_value]
    guard_k: torch.Tensor | None  # [n_value] guard row of each value row (K: always true)
    fresh_k: torch.Tensor | None  # programs of the chain-starting branch rows
    chain_k: torch.Tensor | None  # programs of the chain-continuing branch rows

    def apply(self, fn) -> _Step:
        return dataclasses.replace(
            self,
            **{
                f.name: fn(getattr(self, f.name))
                for f in dataclasses.fields(self)
                if isinstance(getattr(self, f.name), torch.Tensor)
            },
        )


def _segments(ops: list[str]) -> list[tuple[str, int, int]]:
    """Runs of equal ops in a sorted op list, as ``(op, start, end)`` row ranges."""
    segments = []
    start = 0
    for i in range(1, len(ops) + 1):
        if i == len(ops) or ops[i] != ops[start]:
            segments.append((ops[start], start, i))
            start = i
    return segments


def _compile_step(programs: Sequence[Program], pos: int, n_registers: int, device) -> _Step:
    """The :class:`_Step` of instruction position ``pos``."""
    op_order = {name: i for i, name in enumerate(OPS)}
    values, fresh, chained = [], [], []
    for k, prog in enumerate(programs):
        if pos >= len(prog):
            continue
        ins = prog[pos]
        if ins.op in _SWAPPED:
            ins = ins._replace(op=_SWAPPED[ins.op], a=ins.b, b=ins.a)
        after_branch = pos > 0 and is_branch(prog[pos - 1])
        if not is_branch(ins):
            values.append((op_order[ins.op], k, ins, after_branch))
        else:
            (chained if after_branch else fresh).append((0, k, ins, after_branch))
    values.sort(key=lambda row: row[:2])
    rows = values + fresh + chained
    base = [k * n_registers for _, k, _, _ in rows]
    gather = [off + ins.a for off, (_, _, ins, _) in zip(base, rows, strict=True)]
    gather += [off + sources(ins)[-1] for off, (_, _, ins, _) in zip(base, rows, strict=True)]
    dest = [k * n_registers + ins.dest for _, k, ins, _ in values]
    guarded = any(g for *_, g in values)
    if guarded:
        gather += dest
    as_index = partial(torch.tensor, dtype=torch.long, device=device)
    value_ops = [ins.op for _, _, ins, _ in values]
    return _Step(
        gather=as_index(gather),
        m=len(rows),
        n_value=len(values),
        n_fresh=len(fresh),
        segments=_segments(value_ops),
        clip=any(op not in _BOUNDED_OPS for op in value_ops),
        dest=as_index(dest),
        guard_k=(as_index([k if g else len(programs) for _, k, _, g in values])
                 if guarded else None),
        fresh_k=as_index([k for _, k, _, _ in fresh]) if fresh else None,
        chain_k=as_index([k for _, k, _, _ in chained]) if chained else None,
    )


class ProgramBatch(nn.Module):
    """K Linear GP programs evaluated together as one torch module (no trainable parameters).

    Args:
        programs: K programs whose specs share ``layout`` (inputs, outputs, calculation and
            constant register counts, threshold); their constants may differ.
        device, dtype: where and in which floating dtype registers live (float32 default).

    The programs are compiled without their introns. Step ``p`` runs instruction ``p`` of every
    program at once (programs shorter than ``p + 1`` take no part: they are padded with
    no-ops) on the flat register file ``[K * n_registers, B]``: one gather of all operands (and
    of the old values where a branch guards the write), one call per op present at that
    position (a few for the protected ops), one clip, one ``torch.where`` if a write is guarded,
    one scatter of the results; branch rows compare (``a < b`` is compiled as ``b > a``) into a
    guard ``[K + 1, B]`` (row K always true, the guard of unguarded writes). There is no Python
    loop over programs or rows. No autograd is needed (nothing is trainable).

    Forward maps observations ``[K, *batch, n_inputs]`` (each program its own) or
    ``[B, n_inputs]`` (shared by all) to outputs ``[K, *batch, A]`` (``[K, B, A]``),
    ``A = spec.n_outputs``; thresholded specs give 0.0 / 1.0. A continuous spec (a Box policy)
    gives its raw output registers, as any unthresholded one: the actor clips them
    (:func:`gp_torchrl.rl.actors.make_policy_actor` with bounds, :class:`ClipAction
    <gp_torchrl.rl.actors.ClipAction>`, also on the :meth:`numpy_forward` path).
    """

    def __init__(
        self,
        programs: Sequence[Program],
        device: torch.device | str | None = "cpu",
        dtype: torch.dtype = torch.float32,
    ):
        super().__init__()
        if not dtype.is_floating_point:
            raise ValueError(f"dtype must be a floating dtype, got {dtype}")
        self.programs = list(programs)
        if not self.programs:
            raise ValueError("ProgramBatch needs at least one program")
        for k, prog in enumerate(self.programs):
            if not isinstance(prog, Program):
                raise TypeError(f"program {k} is a {type(prog).__name__}, not a Program")
            if prog.spec.layout != self.programs[0].spec.layout:
                raise ValueError(f"program {k} has layout {prog.spec.layout}, program 0 has "
                                 f"{self.programs[0].spec.layout} (n_inputs, n_outputs, "
                                 "n_calc, n_constants, threshold)")
            if prog.spec.continuous != self.programs[0].spec.continuous:
                raise ValueError(f"program {k} has continuous={prog.spec.continuous}, program 0 "
                                 f"continuous={self.programs[0].spec.continuous}")
            any_op = dataclasses.replace(prog.spec, ops=tuple(OPS))  # any known op runs
            for i, ins in enumerate(prog):
                check_instruction(ins, any_op, f"program {k} instruction {i}")
        spec = self.programs[0].spec
        self.n_inputs, self.n_outputs, self.n_calc = spec.n_inputs, spec.n_outputs, spec.n_calc
        self.n_registers, self.threshold = spec.n_registers, spec.threshold
        self.continuous = spec.continuous  # (raw outputs either way; the actor clips a Box's)
        self.effective = [remove_introns(p) for p in self.programs]
        # exact values, so that a dtype move (e.g. float32 -> float64) loses nothing
        exact = np.array([p.spec.constants for p in self.programs], dtype=np.float64)
        self._exact_constants = exact.reshape(len(self.programs), spec.n_constants)
        self.register_buffer(
            "constants", torch.as_tensor(self._exact_constants, dtype=dtype, device=device)
        )
        length = max(len(p) for p in self.effective)
        device = self.constants.device
        self._steps = [_compile_step(self.effective, pos, self.n_registers, device)
                       for pos in range(length)]
        self._has_branches = any(step.m > step.n_value for step in self._steps)

    @property
    def n_programs(self) -> int:
        return len(self.programs)

    @property
    def n_steps(self) -> int:
        """Instruction positions evaluated: the longest intron-free program."""
        return len(self._steps)

    def _apply(self, fn, recurse=True):
        super()._apply(fn, recurse)
        self._steps = [step.apply(fn) for step in self._steps]
        self.constants = torch.as_tensor(self._exact_constants, dtype=self.constants.dtype,
                                         device=self.constants.device)
        return self

    def extra_repr(self) -> str:
        return (f"programs={self.n_programs}, inputs={self.n_inputs}, outputs={self.n_outputs}, "
                f"steps={self.n_steps}, threshold={self.threshold}")

    # Paired: numpy_forward (C++) and forward (torch, below) compute the same outputs, held equal
    # bit for bit by tests/test_lineargp.py::test_numpy_forward_gives_forwards_outputs_bit_for_bit;
    # forward is held to reference.reference_outputs by ::test_program_batch_matches_reference.
    def numpy_forward(self, rows: int):
        """The programs as a compiled (C++) interpreter of numpy observations ``[K * rows,
        n_inputs]`` (row ``k * rows + j``: program k's row j) returning ``[K, rows, A]`` numpy
        outputs, the values :meth:`forward` gives, bit for bit; or None where it cannot: an
        instruction outside :data:`NATIVE_LGP_OPS` (whose IEEE results are exact: sin, exp, log,
        pow and mod are left to torch), a CUDA batch, or the compiled evaluator unavailable
        (see :mod:`gp_torchrl.native`). For narrow calls in a loop (an assessment's steps): the
        output array is reused by the next call."""
        from gp_torchrl import native

        constants = self.constants
        ops = {ins.op for program in self.effective for ins in program}
        if (not constants.is_cpu or constants.dtype not in (torch.float32, torch.float64)
                or not ops <= set(NATIVE_LGP_OPS) or not native.enabled()):
            return None
        module = native.load()
        if module is None:
            return None
        code = np.array([(NATIVE_LGP_OPS.index(ins.op), ins.dest, ins.a, sources(ins)[-1])
                         for program in self.effective for ins in program],
                        dtype=np.int32).reshape(-1, 4)
        start = np.cumsum([0] + [len(p) for p in self.effective]).astype(np.int32)
        dtype = np.float64 if constants.dtype is torch.float64 else np.float32
        values = np.ascontiguousarray(constants.numpy(), dtype=dtype)
        out = np.empty((self.n_programs, rows, self.n_outputs), dtype=dtype)
        shape = (self.n_programs * rows, self.n_inputs)
        fixed = (dtype is np.float64, code.ctypes.data, start.ctypes.data, self.n_programs,
                 self.n_registers, self.n_calc, self.n_inputs, self.n_outputs, rows,
                 bool(self.threshold), values.ctypes.data)
        out_ptr, obs_ptr = out.ctypes.data, native.DataPointer()

        def forward(observation: np.ndarray) -> np.ndarray:
            observation = np.ascontiguousarray(observation, dtype=dtype)
            if observation.shape != shape:
                raise ValueError(f"expected observations of shape {shape}, got "
                                 f"{observation.shape}")
            module.evaluate_lgp(*fixed, obs_ptr(observation), out_ptr, DIV_EPS, REGISTER_LIMIT)
            return out

        forward.arrays = (code, start, values)  # (kept alive with the function)
        return forward

    # held equal to reference.reference_outputs (numpy) by tests/test_lineargp.py::
    # test_program_batch_matches_reference
    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        """``[K, *batch, n_inputs]`` or ``[B, n_inputs]`` observations -> ``[K, *batch, A]``."""
        K, n_in, n_calc = self.n_programs, self.n_inputs, self.n_calc
        if observation.shape[-1:] != (n_in,) or observation.dim() < 2:
            raise ValueError(f"observations must be [B, {n_in}] or [K, *batch, {n_in}], got "
                             f"shape {tuple(observation.shape)}")
        if observation.dim() > 2 and observation.shape[0] != K:
            raise ValueError(f"observations of shape {tuple(observation.shape)}: the leading "
                             f"dim must be the {K} programs (or pass [B, {n_in}] to share them)")
        observation = observation.to(self.constants.dtype)
        if observation.dim() == 2:
            batch = observation.shape[:1]
            inputs = observation.t()  # [n_in, B], broadcast over K
        else:
            batch = observation.shape[1:-1]
            inputs = observation.reshape(K, -1, n_in).transpose(1, 2)  # [K, n_in, B]
        width = inputs.shape[-1]
        # calculation registers 0, then the inputs, then the constants: [K, n_registers, B]
        registers = torch.cat(
            [self.constants.new_zeros(()).expand(K, n_calc, width),
             inputs.expand(K, n_in, width),
             self.constants.unsqueeze(-1).expand(-1, -1, width)],
            dim=1,
        )
        flat = registers.view(K * self.n_registers, width)
        # guard[k]: rows where program k's pending branches hold; row K is always true
        guard = (torch.ones(K + 1, width, dtype=torch.bool, device=flat.device)
                 if self._has_branches else None)
        for step in self._steps:
            m, n_value = step.m, step.n_value
            operands = flat.index_select(0, step.gather)
            a, b = operands[:m], operands[m:2 * m]
            if n_value:
                parts = [_TORCH_OPS[op](a[s:e], b[s:e]) for op, s, e in step.segments]
                value = parts[0] if len(parts) == 1 else torch.cat(parts)
                if step.clip:
                    value.clamp_(-REGISTER_LIMIT, REGISTER_LIMIT)
                if step.guard_k is not None:
                    holds = guard.index_select(0, step.guard_k)
                    value = torch.where(holds, value, operands[2 * m:])
                flat.index_copy_(0, step.dest, value)
            if m > n_value:
                holds = torch.gt(a[n_value:], b[n_value:])
                n_fresh = step.n_fresh
                if step.fresh_k is not None:
                    guard.index_copy_(0, step.fresh_k, holds[:n_fresh])
                if step.chain_k is not None:
                    chain = guard.index_select(0, step.chain_k) & holds[n_fresh:]
                    guard.index_copy_(0, step.chain_k, chain)
        out = registers[:, : self.n_outputs].transpose(1, 2)  # [K, width, A]
        if self.threshold:
            out = (out > 0).to(registers.dtype)
        return out.reshape(K, *batch, self.n_outputs)


