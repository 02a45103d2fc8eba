"""Compiled CPU evaluator for the Forest's no-grad forward (an Operon-style interpreter).

The trees are compiled into one flat instruction list, tree after tree (reversed prefix order,
i.e. postfix with the children right to left). A C++ loop runs it over chunks of observation rows
(``Forest.native_chunk``, 256): for each chunk, for each tree, every instruction computes one
node's values for the chunk's rows into a small stack of slots (a slot per stack position, so a
tree needs no more slots than its stack depth and everything stays in L1), then the root (slot 0)
goes to the output ``[K, B, A]``. Variables are read from a transposed copy of the chunk's
observations; constants and literals are broadcast into their slot. One C++ call per forward,
float32 or float64, one thread, the GIL released.

Semantics are those of the torch kernels in ``gp_torchrl.forest`` (docs/design.md, "Primitive
semantics"), operation for operation, and so are the roundings where possible: ``sin``, ``exp``
and ``log`` call what torch's CPU kernels call, MKL's VML (high-accuracy mode) when libtorch_cpu
carries it, and the SLEEF vectors of torch's CPU capability (AVX2 / AVX-512) for the sigmoid of
``dif``, whose ``s * b + (1 - s) * c`` ends in a fused multiply-add as torch's ``addcmul_`` does.
No ``-ffast-math``, no other contraction. The results match the torch path bit for bit except
where torch rounds the scalar tail of a SIMD loop differently (an ulp). Every function used works
element by element (VML's array calls, SLEEF's exp with a padded tail, ``std::``), so results do
not depend on the chunk size, the batch size or a row's position. Without VML / SLEEF (other CPUs
or torch builds): ``std::sin``, ``std::exp``, ``std::log``.

The same module holds a plain interpreter of Linear GP register programs (``evaluate_lgp``,
``ProgramBatch.numpy_forward``): program by program, row by row, instruction by instruction, for
the ops whose IEEE results are exact (+, -, *, protected /, the comparisons, ifneg and the
branches), so it gives ``ProgramBatch``'s torch outputs bit for bit.

The module is compiled with ``torch.utils.cpp_extension.load_inline`` at first use (1.5-3 s on
this project's machines: the source includes only ``Python.h``, no torch headers; it links
libtorch_cpu for VML and SLEEF) and cached by torch in its extensions folder (default
``~/.cache/torch_extensions``, or ``TORCH_EXTENSIONS_DIR``), keyed by a hash of the source and
flags. ``GP_TORCHRL_NATIVE=0`` in the environment disables it (read once, at the first no-grad
forward); when compilation or loading fails it warns once and the Forest keeps its torch path.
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

import numpy as np
import torch

from gp_torchrl.primitives import DIV_EPS, EXP_MAX, LOG_EPS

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
"""Instruction codes (the index in this tuple), the same order as the C++ enum below."""

_SOURCE = r"""
#include <Python.h>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <new>
#if defined(GP_SLEEF_AVX512) || defined(GP_SLEEF_AVX2)
#include <immintrin.h>
#endif

namespace {

enum Op { ADD, SUB, MUL, DIV, SIN, DIF, EXP, LOG, GT, LT, AND, OR, ITE, FILL_C, FILL_L, COPY };
constexpr long ALIGN = 16;  // slot rows are padded to 16 elements (64 bytes for float)

// d[0..n) = f(a[0..n)) with a vector function: every element takes the vector code (a padded
// tail), so its result does not depend on where it sits
#define GP_VMAP(NAME, T, VT, W, LOAD, STORE, FN)                                               \
  inline void NAME(const T* a, T* d, long n) {                                                 \
    long j = 0;                                                                                \
    for (; j + W <= n; j += W) STORE(d + j, FN(LOAD(a + j)));                                  \
    if (j < n) {                                                                               \
      alignas(64) T t[W];                                                                      \
      for (long i = 0; i < W; ++i) t[i] = j + i < n ? a[j + i] : T(0);                         \
      STORE(t, FN(LOAD(t)));                                                                   \
      for (long i = 0; j + i < n; ++i) d[j + i] = t[i];                                        \
    }                                                                                          \
  }

// torch.sigmoid computes 1 / (1 + exp(-a)) with the SLEEF exp of its CPU capability (lane by
// lane: no branch on the other lanes, unlike SLEEF's sin), so does dif here
#if defined(GP_SLEEF_AVX512)
extern "C" __m512 Sleef_expf16_u10(__m512);
extern "C" __m512d Sleef_expd8_u10(__m512d);
GP_VMAP(sleef_exp, float, __m512, 16, _mm512_loadu_ps, _mm512_storeu_ps, Sleef_expf16_u10)
GP_VMAP(sleef_exp, double, __m512d, 8, _mm512_loadu_pd, _mm512_storeu_pd, Sleef_expd8_u10)
#elif defined(GP_SLEEF_AVX2)
extern "C" __m256 Sleef_expf8_u10(__m256);
extern "C" __m256d Sleef_expd4_u10(__m256d);
GP_VMAP(sleef_exp, float, __m256, 8, _mm256_loadu_ps, _mm256_storeu_ps, Sleef_expf8_u10)
GP_VMAP(sleef_exp, double, __m256d, 4, _mm256_loadu_pd, _mm256_storeu_pd, Sleef_expd4_u10)
#else
template <class T> inline void sleef_exp(const T* a, T* d, long n) {
  for (long j = 0; j < n; ++j) d[j] = std::exp(a[j]);
}
#endif

// torch.sin / exp / log run MKL's VML where torch has it (at::vml, high-accuracy mode, element
// by element); without it, std::sin and std::log, and the SLEEF exp above
#if defined(GP_MKL_VML)
extern "C" {  // MKL_INT n: a 64-bit register either way (LP64 reads its low half)
void vmsSin(long long, const float*, float*, long long);
void vmsExp(long long, const float*, float*, long long);
void vmsLn(long long, const float*, float*, long long);
void vmdSin(long long, const double*, double*, long long);
void vmdExp(long long, const double*, double*, long long);
void vmdLn(long long, const double*, double*, long long);
void vmsCos(long long, const float*, float*, long long);
void vmdCos(long long, const double*, double*, long long);
}
constexpr long long VML_MODE = 0x2 | 0x140000 | 0x100;  // VML_HA | FTZDAZ_OFF | ERRMODE_IGNORE
inline void vsin(const float* a, float* d, long n) { vmsSin(n, a, d, VML_MODE); }
inline void vexp(const float* a, float* d, long n) { vmsExp(n, a, d, VML_MODE); }
inline void vlog(const float* a, float* d, long n) { vmsLn(n, a, d, VML_MODE); }
inline void vsin(const double* a, double* d, long n) { vmdSin(n, a, d, VML_MODE); }
inline void vexp(const double* a, double* d, long n) { vmdExp(n, a, d, VML_MODE); }
inline void vlog(const double* a, double* d, long n) { vmdLn(n, a, d, VML_MODE); }
inline void vcos(const float* a, float* d, long n) { vmsCos(n, a, d, VML_MODE); }
inline void vcos(const double* a, double* d, long n) { vmdCos(n, a, d, VML_MODE); }
#else
template <class T> inline void vsin(const T* a, T* d, long n) {
  for (long j = 0; j < n; ++j) d[j] = std::sin(a[j]);
}
template <class T> inline void vexp(const T* a, T* d, long n) { sleef_exp(a, d, n); }
template <class T> inline void vlog(const T* a, T* d, long n) {
  for (long j = 0; j < n; ++j) d[j] = std::log(a[j]);
}
template <class T> inline void vcos(const T* a, T* d, long n) {
  for (long j = 0; j < n; ++j) d[j] = std::cos(a[j]);
}
#endif

// Slots never partially overlap: an output is either a distinct row or exactly its last child's
// row (same index, read before written), so the loops ignore assumed dependencies.
#define LOOP _Pragma("GCC ivdep") for (long j = 0; j < w; ++j)

struct Args {
  const int32_t* code;  // [n_code, 5]: op, dst, a0, a1, a2 (rows of the buffer, see run)
  const int32_t* tree_start;  // [n_trees + 1] first instruction of each tree
  long n_trees, n_outputs, n_slots, n_inputs, batch, chunk;
  const void* constants;  // [K * C_max] the Forest's dtype
  const double* literals;
  const void* obs;  // [B, n] shared, or [K, B, n] per individual
  int per_individual;
  void* out;  // [K, B, A]
  double div_eps, log_eps, exp_max;
};

// One instruction: node values d[0..w) from the operand rows ``ptr(row)`` (slots and inputs)
template <class T, class Ptr>
inline void exec(const int32_t* c, T* const d, Ptr ptr, const long w, T* const tmp,
                 T* const tmp2, const T* constants, const double* literals, const T div_eps,
                 const T log_eps, const T exp_max) {
  const T zero = T(0), one = T(1);
  switch (c[0]) {
    case ADD: { const T *a = ptr(c[2]), *b = ptr(c[3]); LOOP d[j] = a[j] + b[j]; break; }
    case SUB: { const T *a = ptr(c[2]), *b = ptr(c[3]); LOOP d[j] = a[j] - b[j]; break; }
    case MUL: { const T *a = ptr(c[2]), *b = ptr(c[3]); LOOP d[j] = a[j] * b[j]; break; }
    case DIV: {
      const T *a = ptr(c[2]), *b = ptr(c[3]);
      LOOP { const T q = a[j] / b[j]; d[j] = std::fabs(b[j]) <= div_eps ? one : q; }
      break;
    }
    case SIN: {  // the array functions never write in place
      vsin(ptr(c[2]), tmp, w);
      LOOP d[j] = tmp[j];
      break;
    }
    case DIF: {  // s = sigmoid(a) = 1 / (1 + exp(-a)); s * b + (1 - s) * c, term by term
      const T *a = ptr(c[2]), *b = ptr(c[3]), *e = ptr(c[4]);
      LOOP tmp[j] = -a[j];
      sleef_exp(tmp, tmp, w);
      LOOP tmp[j] = one / (one + tmp[j]);
#if defined(__FMA__)  // as torch's mul then addcmul_ (a fused multiply-add where vectors have one)
      LOOP d[j] = std::fma(one - tmp[j], e[j], tmp[j] * b[j]);
#else
      LOOP d[j] = tmp[j] * b[j] + (one - tmp[j]) * e[j];
#endif
      break;
    }
    case EXP: {  // exp(min(a, EXP_MAX)), NaN stays NaN
      const T* a = ptr(c[2]);
      LOOP tmp[j] = a[j] > exp_max ? exp_max : a[j];
      vexp(tmp, d, w);
      break;
    }
    case LOG: {
      const T* a = ptr(c[2]);
      LOOP tmp[j] = std::fabs(a[j]);
      vlog(tmp, tmp2, w);
      LOOP d[j] = tmp[j] <= log_eps ? zero : tmp2[j];
      break;
    }
    case GT: {
      const T *a = ptr(c[2]), *b = ptr(c[3]);
      LOOP d[j] = a[j] > b[j] ? one : zero;
      break;
    }
    case LT: {
      const T *a = ptr(c[2]), *b = ptr(c[3]);
      LOOP d[j] = a[j] < b[j] ? one : zero;
      break;
    }
    case AND: {
      const T *a = ptr(c[2]), *b = ptr(c[3]);
      LOOP d[j] = (a[j] != zero) & (b[j] != zero) ? one : zero;
      break;
    }
    case OR: {
      const T *a = ptr(c[2]), *b = ptr(c[3]);
      LOOP d[j] = (a[j] != zero) | (b[j] != zero) ? one : zero;
      break;
    }
    case ITE: {
      const T *a = ptr(c[2]), *b = ptr(c[3]), *e = ptr(c[4]);
      LOOP d[j] = a[j] != zero ? b[j] : e[j];
      break;
    }
    case FILL_C: { const T v = constants[c[2]]; LOOP d[j] = v; break; }
    case FILL_L: { const T v = T(literals[c[2]]); LOOP d[j] = v; break; }
    case COPY: { const T* a = ptr(c[2]); LOOP d[j] = a[j]; break; }
  }
}

template <class T> void run(const Args& g) {
  const long ch = std::min(g.chunk, g.batch);
  const long pitch = (ch + ALIGN - 1) / ALIGN * ALIGN;
  const long n_rows = g.n_slots + 2 + g.n_inputs;  // slots, two scratch rows, the inputs
  T* mem = static_cast<T*>(std::aligned_alloc(64, sizeof(T) * n_rows * pitch));
  if (mem == nullptr) throw std::bad_alloc();
  T* const slots = mem;
  T* const tmp = mem + g.n_slots * pitch;
  T* const tmp2 = tmp + pitch;
  T* const xb = tmp2 + pitch;
  const T* const constants = static_cast<const T*>(g.constants);
  const T* const obs = static_cast<const T*>(g.obs);
  T* const out = static_cast<T*>(g.out);
  const T div_eps = T(g.div_eps), log_eps = T(g.log_eps), exp_max = T(g.exp_max);
  const long n_in = g.n_inputs, n_out = g.n_outputs, batch = g.batch;
  // buffer rows: the stack slots, two scratch rows, then the chunk's inputs (feature-major)
  auto ptr = [=](int32_t row) -> const T* { return mem + row * pitch; };
  for (long r0 = 0; r0 < batch; r0 += ch) {
    const long w = std::min(ch, batch - r0);
    long loaded = -1;
    for (long t = 0; t < g.n_trees; ++t) {
      const long k = t / n_out;
      const long owner = g.per_individual ? k : 0;
      if (owner != loaded) {  // this chunk's observations, feature-major
        const T* src = obs + (owner * batch + r0) * n_in;
        for (long j = 0; j < w; ++j)
          for (long f = 0; f < n_in; ++f) xb[f * pitch + j] = src[j * n_in + f];
        loaded = owner;
      }
      for (long i = g.tree_start[t]; i < g.tree_start[t + 1]; ++i) {
        const int32_t* c = g.code + 5 * i;
        exec(c, slots + c[1] * pitch, ptr, w, tmp, tmp2, constants, g.literals, div_eps, log_eps,
             exp_max);
      }
      T* o = out + (k * batch + r0) * n_out + t % n_out;  // the root is slot 0
      for (long j = 0; j < w; ++j) o[j * n_out] = slots[j];
    }
  }
  std::free(mem);
}

// f() with the GIL released; None, or MemoryError when it threw (bad_alloc)
template <class F> PyObject* released(F f) {
  bool failed = false;
  Py_BEGIN_ALLOW_THREADS
  try {
    f();
  } catch (...) {
    failed = true;
  }
  Py_END_ALLOW_THREADS
  if (failed) return PyErr_NoMemory();
  Py_RETURN_NONE;
}

PyObject* evaluate(PyObject*, PyObject* args) {
  Args g;
  int is_double;
  unsigned long long code, tree_start, constants, literals, obs, out;
  if (!PyArg_ParseTuple(args, "pKKllllllKKKiKddd", &is_double, &code, &tree_start, &g.n_trees,
                        &g.n_outputs, &g.n_slots, &g.n_inputs, &g.batch, &g.chunk, &constants,
                        &literals, &obs, &g.per_individual, &out, &g.div_eps, &g.log_eps,
                        &g.exp_max))
    return nullptr;
  if (g.chunk < 1 || g.batch < 0 || g.n_slots < 1 || g.n_outputs < 1) {
    PyErr_SetString(PyExc_ValueError, "evaluate: bad sizes");
    return nullptr;
  }
  g.code = reinterpret_cast<const int32_t*>(code);
  g.tree_start = reinterpret_cast<const int32_t*>(tree_start);
  g.constants = reinterpret_cast<const void*>(constants);
  g.literals = reinterpret_cast<const double*>(literals);
  g.obs = reinterpret_cast<const void*>(obs);
  g.out = reinterpret_cast<void*>(out);
  return released([&] {
    if (g.batch > 0) {
      if (is_double) run<double>(g); else run<float>(g);
    }
  });
}

// Linear GP register programs (gp_torchrl.lineargp.ProgramBatch's semantics, instruction for
// instruction, for the ops whose IEEE results are exact: + - * protected /, the comparisons,
// ifneg and the branches). code: [n, 4] int32 rows op, dest, a, b of the intron-free programs,
// program k from start[k] to start[k + 1]; a branch guards the next instruction, consecutive
// branches chain (and).
enum LgpOp { L_ADD, L_SUB, L_MUL, L_DIV, L_GT, L_LT, L_IFNEG, L_IF_GT, L_IF_LT };

struct LgpArgs {
  const int32_t* code;
  const int32_t* start;
  long n_programs, n_registers, n_calc, n_inputs, n_outputs, rows;
  int threshold;
  const void* constants;  // [K, n_constants]
  const void* obs;  // [K * rows, n_inputs]
  void* out;  // [K, rows, n_outputs]
  double div_eps, limit;
};

template <class T> void run_lgp(const LgpArgs& g) {
  const long n_reg = g.n_registers, n_in = g.n_inputs, n_calc = g.n_calc;
  const long n_const = n_reg - n_calc - n_in;
  T* r = static_cast<T*>(std::malloc(sizeof(T) * (n_reg > 0 ? n_reg : 1)));
  if (r == nullptr) throw std::bad_alloc();
  const T* constants = static_cast<const T*>(g.constants);
  const T* obs = static_cast<const T*>(g.obs);
  T* out = static_cast<T*>(g.out);
  const T div_eps = T(g.div_eps), limit = T(g.limit), zero = T(0), one = T(1);
  for (long k = 0; k < g.n_programs; ++k) {
    for (long row = 0; row < g.rows; ++row) {
      for (long i = 0; i < n_calc; ++i) r[i] = zero;
      const T* x = obs + (k * g.rows + row) * n_in;
      for (long i = 0; i < n_in; ++i) r[n_calc + i] = x[i];
      for (long i = 0; i < n_const; ++i) r[n_calc + n_in + i] = constants[k * n_const + i];
      bool guard = true, after_branch = false;
      for (long i = g.start[k]; i < g.start[k + 1]; ++i) {
        const int32_t* c = g.code + 4 * i;
        const T a = r[c[2]], b = r[c[3]];
        if (c[0] == L_IF_GT || c[0] == L_IF_LT) {
          const bool holds = c[0] == L_IF_GT ? a > b : b > a;
          guard = after_branch ? (guard && holds) : holds;
          after_branch = true;
          continue;
        }
        T v;
        switch (c[0]) {
          case L_ADD: v = a + b; break;
          case L_SUB: v = a - b; break;
          case L_MUL: v = a * b; break;
          case L_DIV: { const T q = a / b; v = std::fabs(b) <= div_eps ? one : q; break; }
          case L_GT: v = a > b ? one : zero; break;
          case L_LT: v = b > a ? one : zero; break;
          default: v = a > b ? -a : a; break;  // L_IFNEG
        }
        if (c[0] != L_GT && c[0] != L_LT)  // clamp(-limit, limit); NaN stays NaN
          v = v < -limit ? -limit : (v > limit ? limit : v);
        if (!after_branch || guard) r[c[1]] = v;
        after_branch = false;
      }
      T* o = out + (k * g.rows + row) * g.n_outputs;
      for (long i = 0; i < g.n_outputs; ++i)
        o[i] = g.threshold ? (r[i] > zero ? one : zero) : r[i];
    }
  }
  std::free(r);
}

PyObject* evaluate_lgp(PyObject*, PyObject* args) {
  LgpArgs g;
  int is_double;
  unsigned long long code, start, constants, obs, out;
  if (!PyArg_ParseTuple(args, "pKKllllllpKKKdd", &is_double, &code, &start, &g.n_programs,
                        &g.n_registers, &g.n_calc, &g.n_inputs, &g.n_outputs, &g.rows,
                        &g.threshold, &constants, &obs, &out, &g.div_eps, &g.limit))
    return nullptr;
  if (g.n_programs < 0 || g.rows < 0 || g.n_outputs < 1 || g.n_outputs > g.n_calc ||
      g.n_registers < g.n_calc + g.n_inputs) {
    PyErr_SetString(PyExc_ValueError, "evaluate_lgp: bad sizes");
    return nullptr;
  }
  g.code = reinterpret_cast<const int32_t*>(code);
  g.start = reinterpret_cast<const int32_t*>(start);
  g.constants = reinterpret_cast<const void*>(constants);
  g.obs = reinterpret_cast<const void*>(obs);
  g.out = reinterpret_cast<void*>(out);
  return released([&] {
    if (is_double) run_lgp<double>(g); else run_lgp<float>(g);
  });
}

// --- gradients: gp_torchrl.forest's reverse sweep, on the torch program's value buffer ---------
// The sweep code is the evaluator's instruction list with rows of the torch program's buffer
// (``_Program``: constants, literals, inputs, inner nodes): (op, own row, child rows). The
// values are the torch forward's, so only the backward kernels run here.
struct SweepArgs {
  const int32_t* code;  // [n_code, 5]
  const int32_t* place;  // [n_code, 3]: a node's position in its torch group, n_grad, n_group
  const int32_t* tree_start;  // [n_trees + 1]
  long n_trees, n_const, n_leaf_rows, batch;
  const void* values;  // [n_nodes, B]: the torch forward's value buffer
  const void* grad_roots;  // [n_trees, B]
  void* grads;  // [n_nodes, B]: rows [0, n_const) receive the constants' gradients
  double div_eps, log_eps, exp_max;
};

// The kernels of gp_torchrl.forest._BACKWARD, operation for operation: each child's gradient
// from its parent's (every node has one parent, so it is written once), down to the constants;
// literal and input rows get nothing (as the torch sweep for the constants alone)
// torch.sigmoid runs SLEEF's exp on whole vector pairs of its tensor and std::exp on the rest
// (ATen's vectorized_loop: 2 x Vectorized<T>::size() elements a step): the elements of the
// torch sweep's sigmoid tensor ([n_grad, B] of the group) past the last full pair take std::exp
#if defined(GP_SLEEF_AVX512)
template <class T> constexpr long vector_pair() { return 2 * 64 / long(sizeof(T)); }
#elif defined(GP_SLEEF_AVX2)
template <class T> constexpr long vector_pair() { return 2 * 32 / long(sizeof(T)); }
#else
template <class T> constexpr long vector_pair() { return 1; }  // (std::exp everywhere)
#endif

// s[0..w) = torch.sigmoid of a[0..w), elements [first, first + w) of a tensor of n_el elements
template <class T> inline void torch_sigmoid(const T* a, T* s, long w, long first, long n_el) {
  const T one = T(1);
  LOOP s[j] = -a[j];
  sleef_exp(s, s, w);
  for (long j = std::max(0L, n_el - n_el % vector_pair<T>() - first); j < w; ++j)
    s[j] = std::exp(-a[j]);
  LOOP s[j] = one / (one + s[j]);
}

template <class T> void sweep(const SweepArgs& g) {
  const long w = g.batch, pitch = g.batch;
  const T* const values = static_cast<const T*>(g.values);
  T* const adj = static_cast<T*>(g.grads);
  T* tmp = static_cast<T*>(std::aligned_alloc(64, sizeof(T) * ((w + 15) / 16 * 16)));
  if (tmp == nullptr) throw std::bad_alloc();
  const T* const grad_roots = static_cast<const T*>(g.grad_roots);
  const T div_eps = T(g.div_eps), log_eps = T(g.log_eps), exp_max = T(g.exp_max);
  const T zero = T(0), one = T(1);
  const long n_const = g.n_const, n_leaf_rows = g.n_leaf_rows;
  auto val = [=](int32_t r) -> const T* { return values + r * pitch; };
  auto out = [=](int32_t r) -> T* {
    return r >= n_const && r < n_leaf_rows ? nullptr : adj + r * pitch;
  };
  for (long t = 0; t < g.n_trees; ++t) {
    const long last = g.tree_start[t + 1] - 1;  // postfix: the root comes last
    if (T* d = out(g.code[5 * last + 1])) LOOP d[j] = grad_roots[t * w + j];
    for (long i = last; i >= g.tree_start[t]; --i) {
      const int32_t* c = g.code + 5 * i;
      const T* const gr = adj + c[1] * pitch;
      const T* const y = val(c[1]);
      switch (c[0]) {
        case ADD: case SUB: {
          if (T* d = out(c[2])) LOOP d[j] = gr[j];
          if (T* d = out(c[3])) {
            if (c[0] == ADD) { LOOP d[j] = gr[j]; } else { LOOP d[j] = -gr[j]; }
          }
          break;
        }
        case MUL: {
          const T *a = val(c[2]), *b = val(c[3]);
          if (T* d = out(c[2])) LOOP d[j] = gr[j] * b[j];
          if (T* d = out(c[3])) LOOP d[j] = gr[j] * a[j];
          break;
        }
        case DIV: {  // d/da = g / b (0 where the guard returns 1.0); d/db = -(d/da * y)
          const T* b = val(c[3]);
          LOOP { const T q = gr[j] / b[j]; tmp[j] = std::fabs(b[j]) <= div_eps ? zero : q; }
          if (T* d = out(c[2])) LOOP d[j] = tmp[j];
          if (T* d = out(c[3])) LOOP d[j] = -(tmp[j] * y[j]);
          break;
        }
        case SIN: {
          if (T* d = out(c[2])) {
            vcos(val(c[2]), tmp, w);
            LOOP d[j] = tmp[j] * gr[j];
          }
          break;
        }
        case DIF: {  // s = sigmoid(a): d/db = g s, d/dc = g - g s, d/da = g s (1 - s) (b - c)
          const T *a = val(c[2]), *b = val(c[3]), *e = val(c[4]);
          T *da = out(c[2]), *db = out(c[3]), *dc = out(c[4]);
          torch_sigmoid(a, tmp, w, long(g.place[3 * i]) * w, long(g.place[3 * i + 1]) * w);
          for (long j = 0; j < w; ++j) {
            const T gb = gr[j] * tmp[j];
            const T gs = gb * (one - tmp[j]);
#if defined(__FMA__)  // torch's mul then addcmul_(value=-1): a fused multiply-add
            const T ga = std::fma(-gs, e[j], gs * b[j]);
#else
            const T ga = gs * b[j] + (-gs) * e[j];
#endif
            if (da) da[j] = ga;
            if (db) db[j] = gb;
            if (dc) dc[j] = gr[j] - gb;
          }
          break;
        }
        case EXP: {
          const T* a = val(c[2]);
          if (T* d = out(c[2])) LOOP d[j] = a[j] >= exp_max ? zero : gr[j] * y[j];
          break;
        }
        case LOG: {
          const T* a = val(c[2]);
          if (T* d = out(c[2])) {
            LOOP { const T q = gr[j] / a[j]; d[j] = std::fabs(a[j]) <= log_eps ? zero : q; }
          }
          break;
        }
        case ITE: {
          const T* a = val(c[2]);
          if (T* d = out(c[2])) LOOP d[j] = zero;
          if (T* d = out(c[3])) LOOP d[j] = a[j] == zero ? zero : gr[j];
          if (T* d = out(c[4])) LOOP d[j] = gr[j] - (a[j] == zero ? zero : gr[j]);
          break;
        }
        case GT: case LT: case AND: case OR: {
          if (T* d = out(c[2])) LOOP d[j] = zero;
          if (T* d = out(c[3])) LOOP d[j] = zero;
          break;
        }
        default: break;  // a constant's row already holds its gradient; literals, inputs: none
      }
    }
  }
  std::free(tmp);
}

PyObject* sweep_grads(PyObject*, PyObject* args) {
  SweepArgs g;
  int is_double;
  unsigned long long code, place, tree_start, values, grad_roots, grads;
  if (!PyArg_ParseTuple(args, "pKKKllllKKKddd", &is_double, &code, &place, &tree_start, &g.n_trees,
                        &g.n_const, &g.n_leaf_rows, &g.batch, &values, &grad_roots, &grads,
                        &g.div_eps, &g.log_eps, &g.exp_max))
    return nullptr;
  if (g.batch < 1 || g.n_trees < 1) {
    PyErr_SetString(PyExc_ValueError, "sweep: bad sizes");
    return nullptr;
  }
  g.code = reinterpret_cast<const int32_t*>(code);
  g.place = reinterpret_cast<const int32_t*>(place);
  g.tree_start = reinterpret_cast<const int32_t*>(tree_start);
  g.values = reinterpret_cast<const void*>(values);
  g.grad_roots = reinterpret_cast<const void*>(grad_roots);
  g.grads = reinterpret_cast<void*>(grads);
  return released([&] {
    if (is_double) sweep<double>(g); else sweep<float>(g);
  });
}

// The torch program's forward (gp_torchrl.forest._FORWARD on its (height, primitive) groups) in
// the evaluator's kernels, tree by tree, writing every node's row of the value buffer. torch's
// dif takes the sigmoid of its group's [n_group, B] children tensor: std::exp past the last
// full vector pair, as above; everything else rounds as the evaluator does.
struct RowsArgs {
  const int32_t* code;  // [n_code, 5] the sweep code
  const int32_t* place;  // [n_code, 3]
  const int32_t* tree_start;
  long n_trees, n_individuals, n_inputs, input_row, batch;
  int per_individual;
  const void* constants;
  const double* literals;
  const void* obs;  // [B, n] shared, or [K, B, n] per individual
  void* values;  // [n_nodes, B]
  double div_eps, log_eps, exp_max;
};

template <class T> void forward_rows(const RowsArgs& g) {
  const long w = g.batch, n_in = g.n_inputs;
  T* const values = static_cast<T*>(g.values);
  const T* const obs = static_cast<const T*>(g.obs);
  for (long k = 0; k < g.n_individuals; ++k) {  // the input rows, feature-major
    const T* src = obs + (g.per_individual ? k : 0) * w * n_in;
    T* dst = values + (g.input_row + k * n_in) * w;
    for (long j = 0; j < w; ++j)
      for (long f = 0; f < n_in; ++f) dst[f * w + j] = src[j * n_in + f];
  }
  const long pitch = (w + ALIGN - 1) / ALIGN * ALIGN;
  T* mem = static_cast<T*>(std::aligned_alloc(64, sizeof(T) * 2 * pitch));
  if (mem == nullptr) throw std::bad_alloc();
  T* const tmp = mem;
  T* const tmp2 = mem + pitch;
  const T* const constants = static_cast<const T*>(g.constants);
  const T div_eps = T(g.div_eps), log_eps = T(g.log_eps), exp_max = T(g.exp_max);
  const T one = T(1);
  auto ptr = [=](int32_t r) -> const T* { return values + r * w; };
  for (long i = 0; i < g.tree_start[g.n_trees]; ++i) {
    const int32_t* c = g.code + 5 * i;
    T* const d = values + c[1] * w;
    if (c[0] == COPY) continue;  // a one-variable tree: its root is the input row itself
    if (c[0] != DIF) {
      exec(c, d, ptr, w, tmp, tmp2, constants, g.literals, div_eps, log_eps, exp_max);
      continue;
    }
    const T *a = ptr(c[2]), *b = ptr(c[3]), *e = ptr(c[4]);
    torch_sigmoid(a, tmp, w, long(g.place[3 * i]) * w, long(g.place[3 * i + 2]) * w);
#if defined(__FMA__)
    LOOP d[j] = std::fma(one - tmp[j], e[j], tmp[j] * b[j]);
#else
    LOOP d[j] = tmp[j] * b[j] + (one - tmp[j]) * e[j];
#endif
  }
  std::free(mem);
}

PyObject* evaluate_rows(PyObject*, PyObject* args) {
  RowsArgs g;
  int is_double;
  unsigned long long code, place, tree_start, constants, literals, obs, values;
  if (!PyArg_ParseTuple(args, "pKKKlllllKKKiKddd", &is_double, &code, &place, &tree_start,
                        &g.n_trees, &g.n_individuals, &g.n_inputs, &g.input_row, &g.batch,
                        &constants, &literals, &obs, &g.per_individual, &values, &g.div_eps,
                        &g.log_eps, &g.exp_max))
    return nullptr;
  if (g.batch < 1 || g.n_trees < 1) {
    PyErr_SetString(PyExc_ValueError, "evaluate_rows: bad sizes");
    return nullptr;
  }
  g.code = reinterpret_cast<const int32_t*>(code);
  g.place = reinterpret_cast<const int32_t*>(place);
  g.tree_start = reinterpret_cast<const int32_t*>(tree_start);
  g.constants = reinterpret_cast<const void*>(constants);
  g.literals = reinterpret_cast<const double*>(literals);
  g.obs = reinterpret_cast<const void*>(obs);
  g.values = reinterpret_cast<void*>(values);
  return released([&] {
    if (is_double) forward_rows<double>(g); else forward_rows<float>(g);
  });
}

PyMethodDef methods[] = {
  {"evaluate", evaluate, METH_VARARGS, "Run a compiled forest program (see gp_torchrl._native)."},
  {"evaluate_lgp", evaluate_lgp, METH_VARARGS,
   "Run Linear GP register programs (see gp_torchrl._native)."},
  {"sweep", sweep_grads, METH_VARARGS, "The Forest's reverse sweep (gp_torchrl._native)."},
  {"evaluate_rows", evaluate_rows, METH_VARARGS,
   "The Forest's value buffer, as the torch program's (gp_torchrl._native)."},
  {nullptr, nullptr, 0, nullptr},
};

}  // namespace

#define GP_CAT2(a, b) a##b
#define GP_CAT(a, b) GP_CAT2(a, b)
#define GP_STR2(a) #a
#define GP_STR(a) GP_STR2(a)

PyMODINIT_FUNC GP_CAT(PyInit_, TORCH_EXTENSION_NAME)(void) {
  static PyModuleDef module = {
    PyModuleDef_HEAD_INIT, GP_STR(TORCH_EXTENSION_NAME), nullptr, -1, methods,
  };
  return PyModule_Create(&module);
}
"""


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
    from torch.utils.cpp_extension import load_inline

    # no -ffast-math and no contraction: each operation rounds as torch's kernels do
    cflags = ["-O3", "-ffp-contract=off", *_vector_flags()]
    digest = hashlib.sha256((_SOURCE + " ".join(cflags)).encode()).hexdigest()[:16]
    _ensure_ninja_on_path()
    return load_inline(
        name=f"gp_torchrl_native_{digest}",
        cpp_sources=[_SOURCE],
        extra_cflags=cflags,
        no_implicit_headers=True,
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
    """Instructions from ``gp_torchrl.forest._compile``'s arrays (vectorised, no loop per node).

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
    """The torch program's value buffer ``[n_nodes, B]`` (``gp_torchrl.forest._Program``'s rows)
    for contiguous CPU ``obs`` ([B, n] or [K, B, n]) and ``constants``, of one dtype."""
    batch, n_inputs = obs.shape[-2], obs.shape[-1]
    values = constants.new_empty((n_nodes, batch))
    module.evaluate_rows(
        constants.dtype is _FLOAT64, program.sweep_code_ptr, program.sweep_place_ptr,
        program.tree_start_ptr, program.n_trees, constants.shape[0], n_inputs, input_row, batch,
        constants.data_ptr(), program.literals_ptr, obs.data_ptr(), per_individual,
        values.data_ptr(), DIV_EPS, LOG_EPS, EXP_MAX,
    )
    return values
