"""Compiled CPU evaluator for the Forest's no-grad forward (an Operon-style interpreter).

The trees are compiled into one flat instruction list, tree after tree (reversed prefix order,
i.e. postfix with the children right to left). A C++ loop runs it over chunks of observation rows
(``Forest.native_chunk``, 256): for each chunk, for each tree, every instruction computes one
node's values for the chunk's rows into a small stack of slots (a slot per stack position, so a
tree needs no more slots than its stack depth and everything stays in L1), then the root (slot 0)
goes to the output ``[K, B, A]``. Variables are read from a transposed copy of the chunk's
observations; constants and literals are broadcast into their slot. One C++ call per forward,
float32 or float64, one thread, the GIL released.

Semantics are those of the torch kernels in ``gp_torchrl.trees.program`` (docs/design.md, "Primitive
semantics"), operation for operation, and so are the roundings where possible: ``sin``, ``exp`` and
``log`` call what torch's CPU kernels call, MKL's VML (high-accuracy mode) when libtorch_cpu carries
it, and the SLEEF vectors of torch's CPU capability (AVX2 / AVX-512) for the sigmoid of ``dif``,
whose ``s * b + (1 - s) * c`` ends in a fused multiply-add as torch's ``addcmul_`` does. No
``-ffast-math``, no other contraction. The results match the torch path bit for bit except where
torch rounds the scalar tail of a SIMD loop differently (an ulp). Every function used works element
by element (VML's array calls, SLEEF's exp with a padded tail, ``std::``), so results do not depend
on the chunk size, the batch size or a row's position. Without VML / SLEEF (other CPUs or torch
builds): ``std::sin``, ``std::exp``, ``std::log``.

The same module holds a plain interpreter of Linear GP register programs (``evaluate_lgp``,
``ProgramBatch.numpy_forward``): program by program, row by row, instruction by instruction, for
the ops whose IEEE results are exact (+, -, *, protected /, the comparisons, ifneg and the
branches), so it gives ``ProgramBatch``'s torch outputs bit for bit.

The C++ is ``native.cpp`` beside this ``__init__.py`` (package data), compiled with
``torch.utils.cpp_extension.load`` at first use (1.5-3 s on this project's machines: the source
includes only ``Python.h``, no torch headers; it links libtorch_cpu for VML and SLEEF) and
cached by torch in its extensions folder (default ``~/.cache/torch_extensions``, or
``TORCH_EXTENSIONS_DIR``), keyed by a hash of the source and flags. ``GP_TORCHRL_NATIVE=0`` in
the environment disables it (read once, at the first no-grad forward); when compilation or
loading fails it warns once and the Forest keeps its torch path.
"""

from __future__ import annotations

import hashlib
import os
import platform
import shutil
import sys
import threading
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from gp_torchrl.trees.primitives import DIV_EPS, EXP_MAX, LOG_EPS

_FLOAT64 = torch.float64

__all__ = ["NATIVE_OPS", "DataPointer", "NativeProgram", "build_program", "enabled", "load"]

ENV_VAR = "GP_TORCHRL_NATIVE"

NATIVE_OPS = (
    "add", "sub", "mul", "div", "sin", "dif", "exp", "log", "gt", "lt", "and_", "or_",
    "if_then_else",
    "fill_constant",  # a0: flat index into constants.view(-1)
    "fill_literal",  # a0: index into the literal table (float64)
    "copy_input",  # a0: input operand (a tree that is one variable)
)  # fmt: skip
"""Instruction codes (the index in this tuple), the same order as the C++ enum of ``native.cpp``."""

SOURCE_PATH = Path(__file__).resolve().parent / "native.cpp"
"""The C++ source of the compiled evaluators (package data of this package)."""


_lock = threading.Lock()
_state: dict[str, object] = {"module": None, "error": None, "compile_s": None, "enabled": None}


def enabled() -> bool:
    """False when the environment variable ``GP_TORCHRL_NATIVE`` is 0 / false / off / no (read
    once, at the first forward that asks)."""
    flag = _state["enabled"]
    if flag is None:
        value = os.environ.get(ENV_VAR, "1").strip().lower()
        flag = _state["enabled"] = value not in ("0", "false", "off", "no")
    return flag


_SLEEF = {  # torch's CPU capability -> (define, compiler flags, the SLEEF functions used)
    "AVX512": ("GP_SLEEF_AVX512", ["-mavx512f", "-mavx512dq", "-mavx512vl", "-mavx512bw", "-mavx2",
                                   "-mfma"], ("Sleef_expf16_u10", "Sleef_expd8_u10")),
    "AVX2": ("GP_SLEEF_AVX2", ["-mavx2", "-mfma"], ("Sleef_expf8_u10", "Sleef_expd4_u10")),
}  # fmt: skip
_VML = ("vmsSin", "vmsExp", "vmsLn", "vmsCos", "vmdSin", "vmdExp", "vmdLn", "vmdCos")


def _vector_flags() -> list[str]:
    """Compiler flags for the vector math torch itself uses here (see the C++ source): SLEEF's
    exp for the CPU capability torch dispatches to, MKL's VML when libtorch_cpu carries it. Both
    are looked up in libtorch_cpu first, so a torch build without them gets ``std::`` functions
    instead of a link error."""
    if platform.machine().lower() not in ("x86_64", "amd64") or sys.platform != "linux":
        return []
    import ctypes

    try:
        lib = ctypes.CDLL(os.path.join(os.path.dirname(torch.__file__), "lib", "libtorch_cpu.so"))
    except OSError:
        return []
    flags = []
    sleef = _SLEEF.get(torch.backends.cpu.get_cpu_capability())
    if sleef is not None and all(hasattr(lib, f) for f in sleef[2]):
        flags += [*sleef[1], f"-D{sleef[0]}"]
    if torch.backends.mkl.is_available() and all(hasattr(lib, f) for f in _VML):
        flags.append("-DGP_MKL_VML")
    return flags


def _ensure_ninja_on_path() -> None:
    """torch's JIT builds with ninja from PATH; the pip package's binary may not be on it."""
    if shutil.which("ninja") is not None:
        return
    try:
        import ninja
    except ImportError:
        return
    os.environ["PATH"] = ninja.BIN_DIR + os.pathsep + os.environ.get("PATH", "")


def _compile():
    from torch.utils.cpp_extension import load

    # no -ffast-math and no contraction: each operation rounds as torch's kernels do
    cflags = ["-O3", "-ffp-contract=off", *_vector_flags()]
    # the name carries a hash of the source and flags: an edited file or another CPU capability
    # gets a build of its own (the compiler's messages name native.cpp and its lines)
    source = SOURCE_PATH.read_bytes()
    digest = hashlib.sha256(source + " ".join(cflags).encode()).hexdigest()[:16]
    _ensure_ninja_on_path()
    return load(
        name=f"gp_torchrl_native_{digest}",
        sources=[str(SOURCE_PATH)],
        extra_cflags=cflags,
        verbose=False,
    )


def load():
    """The compiled module, or None when it cannot be built (warns once, then stays None)."""
    module = _state["module"]
    if module is not None or _state["error"] is not None:
        return module
    with _lock:
        if _state["module"] is None and _state["error"] is None:
            import time

            t0 = time.perf_counter()
            try:
                _state["module"] = _compile()
            except Exception as e:  # no compiler, no ninja, a link error: keep the torch path
                error = _state["error"] = f"{type(e).__name__}: {e}"
                if len(error) > 700:  # the build log's end says what failed
                    error = f"{error[:200]} ... {error[-450:]}"
                warnings.warn(
                    "gp_torchrl: the compiled Forest evaluator is unavailable, using the torch "
                    f"path for no-grad forwards ({error}); set {ENV_VAR}=0 to silence this",
                    RuntimeWarning,
                    stacklevel=3,
                )
            _state["compile_s"] = time.perf_counter() - t0
    return _state["module"]


class NativeProgram:
    """A Forest's instruction list for the compiled evaluator (int32 arrays, dtype-free)."""

    def __init__(self, code: np.ndarray, tree_start: np.ndarray, literals: np.ndarray,
                 n_slots: int, sweep_code: np.ndarray | None = None,
                 sweep_place: np.ndarray | None = None):
        self.code = np.ascontiguousarray(code, dtype=np.int32)  # [n_code, 5]
        # the same instructions on the torch program's rows, for the reverse sweep (or None)
        # (and each node's place in its torch group: position, the group's n_grad, its size)
        self.sweep_code = self.sweep_place = None
        if sweep_code is not None:
            self.sweep_code = np.ascontiguousarray(sweep_code, dtype=np.int32)
            self.sweep_place = np.ascontiguousarray(sweep_place, dtype=np.int32)
        self.tree_start = np.ascontiguousarray(tree_start, dtype=np.int32)  # [n_trees + 1]
        self.literals = np.ascontiguousarray(literals, dtype=np.float64)
        if self.literals.size == 0:
            self.literals = np.zeros(1)
        self.n_slots = int(n_slots)
        self.n_trees = len(self.tree_start) - 1
        self._pointers()

    def _pointers(self):
        self.code_ptr = self.code.ctypes.data
        self.sweep_code_ptr = self.sweep_place_ptr = None
        if self.sweep_code is not None:
            self.sweep_code_ptr = self.sweep_code.ctypes.data
            self.sweep_place_ptr = self.sweep_place.ctypes.data
        self.tree_start_ptr = self.tree_start.ctypes.data
        self.literals_ptr = self.literals.ctypes.data

    def __setstate__(self, state):  # copies and unpickled programs hold new arrays
        self.__dict__.update(state)
        self._pointers()


class DataPointer:
    """``array.ctypes.data`` with the last array's value kept: reading ``ndarray.ctypes`` costs
    about a microsecond, and the loops of an assessment pass the same observation buffer at
    every step. The array is held, so the same object means the same memory."""

    __slots__ = ("array", "pointer")

    def __init__(self):
        self.array, self.pointer = None, 0

    def __call__(self, array: np.ndarray) -> int:
        if array is not self.array:
            self.array, self.pointer = array, array.ctypes.data
        return self.pointer


def build_program(raw, op_names: Sequence[str], arities: np.ndarray, c_max: int,
                  leaf_kinds: tuple[int, int, int], n_leaf_kinds: int,
                  node_rows: np.ndarray | None = None,
                  node_place: np.ndarray | None = None) -> NativeProgram:
    """Instructions from ``gp_torchrl.trees.program.compile_trees``'s arrays (vectorised, no loop
    per node).

    Nodes come tree after tree, each tree in reversed prefix order, so a stack evaluates them:
    a node with arity ``r`` finds its children on top of the stack and leaves its value at stack
    position ``p = S - r`` (``S`` the stack size before it), child ``i`` sitting at
    ``p + r - 1 - i``. Slot = stack position. Variable leaves emit nothing (their parent reads
    the input row), constants and literals a fill, a one-variable tree a copy. Each instruction
    is ``(op, dst, a0, a1, a2)``: ``dst`` a slot, the operands rows of the C++ buffer (slots,
    two scratch rows, inputs) or, for the fills, an index into the constants / literals.
    """
    leaf_const, leaf_fixed, leaf_var = leaf_kinds
    key = raw["key"]
    n_nodes = len(key)
    is_leaf = key < n_leaf_kinds
    code_of_op = np.asarray([NATIVE_OPS.index(name) for name in op_names], dtype=np.int64)
    op = np.where(is_leaf, 0, (key - n_leaf_kinds) % len(op_names))
    arity = np.where(is_leaf, 0, arities[op])
    roots = raw["root_ids"]
    tree_of = np.zeros(n_nodes, dtype=np.int64)
    tree_of[roots[:-1] + 1] = 1
    tree_of = np.cumsum(tree_of)
    # stack size before each node: every finished tree left exactly one value
    after = np.cumsum(1 - arity) - tree_of
    before = after - (1 - arity)
    pos = before - arity
    n_slots = max(1, int(after.max())) if n_nodes else 1

    # how a parent reads each node: a row of the C++ buffer, the node's slot, or for a variable
    # the input row of its feature (after the slots and the two scratch rows)
    operand = pos.copy()
    feature = np.full(n_nodes, -1, dtype=np.int64)
    feature[raw["var_ids"]] = raw["var_feature"]
    is_var = key == leaf_var
    operand[is_var] = n_slots + 2 + feature[is_var]

    children = raw["children"]
    args = np.full((n_nodes, 3), -1, dtype=np.int64)
    inner = ~is_leaf
    for i in range(3):
        has = inner & (arity > i)
        args[has, i] = operand[children[has, i]]
    ops = np.where(is_leaf, -1, code_of_op[op])
    ops[key == leaf_const] = NATIVE_OPS.index("fill_constant")
    ops[key == leaf_fixed] = NATIVE_OPS.index("fill_literal")
    const_src = np.asarray(raw["const_src"], dtype=np.int64).reshape(-1, 2)  # (k, j) pairs
    args[raw["const_ids"], 0] = const_src[:, 0] * c_max + const_src[:, 1]
    args[raw["fixed_ids"], 0] = np.arange(len(raw["fixed_ids"]))
    root_var = roots[is_var[roots]]
    ops[root_var] = NATIVE_OPS.index("copy_input")
    args[root_var, 0] = operand[root_var]
    emit = ~is_var
    emit[root_var] = True
    ids = np.flatnonzero(emit)
    code = np.stack([ops[ids], pos[ids], args[ids, 0], args[ids, 1], args[ids, 2]], axis=1)
    starts = np.concatenate([[0], roots[:-1] + 1])
    tree_start = np.searchsorted(ids, np.concatenate([starts, [n_nodes]]))
    if len(code) and (code.max() >= 2**31 or code.min() < -(2**31)):
        raise ValueError("forest too large for the compiled evaluator's int32 instructions")
    # the reverse sweep's code: the same instructions on the torch program's rows (node_rows:
    # _layout's row of every node, variables on their input rows)
    sweep_code = sweep_place = None
    if node_rows is not None:
        row_args = args.copy()  # (fills: their constant / literal index)
        for i in range(3):
            has = inner & (arity > i)
            row_args[has, i] = node_rows[children[has, i]]
        sweep_code = np.stack([ops[ids], node_rows[ids], row_args[ids, 0], row_args[ids, 1],
                               row_args[ids, 2]], axis=1)
        sweep_place = node_place[ids]
    return NativeProgram(code, tree_start, raw["fixed_values"], n_slots, sweep_code, sweep_place)


def evaluate(module, program: NativeProgram, constants, obs, out, per_individual: bool,
             chunk: int) -> None:
    """Fill ``out [K, B, A]`` (contiguous) from contiguous CPU ``obs`` ([B, n] or [K, B, n])
    and ``constants`` ([K, C_max]), all float32 or all float64."""
    shape = obs.shape
    module.evaluate(
        constants.dtype is _FLOAT64, program.code_ptr, program.tree_start_ptr, program.n_trees,
        out.shape[-1], program.n_slots, shape[-1], shape[-2], max(1, int(chunk)),
        constants.data_ptr(), program.literals_ptr, obs.data_ptr(), per_individual,
        out.data_ptr(), DIV_EPS, LOG_EPS, EXP_MAX,
    )



def sweep(module, program: NativeProgram, values, grad_roots, n_const: int,
          n_leaf_rows: int):
    """The reverse sweep for the constants' gradient: ``[n_nodes, B]`` gradients (rows
    ``[0, n_const)`` are the constants'; rows of nodes without a constant below them and of
    literals and inputs are not meaningful) from the torch forward's ``values [n_nodes, B]`` and
    ``grad_roots [K * A, B]``, both contiguous and of one dtype."""
    grads = torch.empty_like(values)
    module.sweep(
        values.dtype is _FLOAT64, program.sweep_code_ptr, program.sweep_place_ptr,
        program.tree_start_ptr,
        program.n_trees, n_const, n_leaf_rows, values.shape[1], values.data_ptr(),
        grad_roots.data_ptr(), grads.data_ptr(), DIV_EPS, LOG_EPS, EXP_MAX,
    )
    return grads


def evaluate_rows(module, program: NativeProgram, constants, obs, per_individual: bool,
                  n_nodes: int, input_row: int):
    """The torch program's value buffer ``[n_nodes, B]`` (the rows of
    ``gp_torchrl.trees.program.ForestProgram``) for contiguous CPU ``obs`` ([B, n] or [K, B, n])
    and ``constants``, of one dtype."""
    batch, n_inputs = obs.shape[-2], obs.shape[-1]
    values = constants.new_empty((n_nodes, batch))
    module.evaluate_rows(
        constants.dtype is _FLOAT64, program.sweep_code_ptr, program.sweep_place_ptr,
        program.tree_start_ptr, program.n_trees, constants.shape[0], n_inputs, input_row, batch,
        constants.data_ptr(), program.literals_ptr, obs.data_ptr(), per_individual,
        values.data_ptr(), DIV_EPS, LOG_EPS, EXP_MAX,
    )
    return values
