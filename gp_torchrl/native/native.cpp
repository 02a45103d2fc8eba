// The compiled evaluators of gp_torchrl (see gp_torchrl/native/__init__.py, which builds this file
// with torch.utils.cpp_extension.load at first use and documents the semantics and roundings):
// the Forest's postfix interpreter (evaluate, evaluate_rows) and its reverse sweep (sweep),
// and the Linear GP register-program interpreter (evaluate_lgp).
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

// Linear GP register programs (gp_torchrl.linear.ProgramBatch's semantics, instruction for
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

// --- gradients: gp_torchrl.trees.program's reverse sweep, on the torch program's value buffer ---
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

// The kernels of gp_torchrl.trees.program._BACKWARD, operation for operation: each child's gradient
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

// The torch program's forward (gp_torchrl.trees.program._FORWARD on its (height, primitive)
// groups) in the evaluator's kernels, tree by tree, writing every node's row of the value buffer.
// torch's dif takes the sigmoid of its group's [n_group, B] children tensor: std::exp past the
// last full vector pair, as above; everything else rounds as the evaluator does.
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
  {"evaluate", evaluate, METH_VARARGS, "Run a compiled forest program (see gp_torchrl.native)."},
  {"evaluate_lgp", evaluate_lgp, METH_VARARGS,
   "Run Linear GP register programs (see gp_torchrl.native)."},
  {"sweep", sweep_grads, METH_VARARGS, "The Forest's reverse sweep (gp_torchrl.native)."},
  {"evaluate_rows", evaluate_rows, METH_VARARGS,
   "The Forest's value buffer, as the torch program's (gp_torchrl.native)."},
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
