// The bond family's forces and breakage in one pass over each bond slot: an XLA FFI kernel for CPUs.
//
// For each node i (a row of the padded [N, M] family, pdjax/bonds.py) and each slot k with partner
// j = nbr[i, k], one visit computes what pdjax/terms/pmb.py, contact.py (its family part),
// breakage.py and smooth_breakage.py compute as separate [N, M] passes:
//   - the bond vector and length, in LAMMPS's absolute-position arithmetic or the displacement form;
//   - the stretch s, the PMB weight c V_j lam s live / r and the short-range contact weight;
//   - the force density on i, sum over slots of w dx;
//   - breaking: sharp (s > min(s0_i, s0_j)) or the smooth history h = max(h, (s - s_crit) / s00);
//   - Eq. 8: the new s0_i from the bonds live at the start of the step (a hard or a soft maximum).
// Rows are independent, so threads take blocks of rows with no atomics, and a row's sums run in a
// fixed order whatever the thread count: results do not depend on it.  The arithmetic is written in
// the JAX kernel's order and compiled without contraction into fused multiply-adds (as LAMMPS's
// generic x86-64 build has none); XLA may contract, so the two kernels agree to round-off.

#include <limits>
#include <vector>

#include "bond_common.h"

namespace {

using namespace pdjax;  // NOLINT: the shared pieces of the bond kernels



// Four lanes of T (a 256-bit vector of doubles, 128-bit of floats): one partner's x, y, z and s0.
template <typename T>
struct Lanes {
  typedef T V __attribute__((vector_size(4 * sizeof(T))));
};

template <typename V, typename T>
inline V load(const T* p) {
  V v;
  __builtin_memcpy(&v, p, sizeof v);
  return v;
}

template <typename V, typename T>
inline void store(T* p, V v) {
  __builtin_memcpy(p, &v, sizeof v);
}

#if defined(__clang__)
#define PDJAX_SHUFFLE(a, b, i, j, k, l) __builtin_shufflevector(a, b, i, j, k, l)
#else
#define PDJAX_SHUFFLE(a, b, i, j, k, l) __builtin_shuffle(a, b, I{i, j, k, l})
#endif

// Rows q[0..3] (x, y, z, s) of four partners to the columns x, y, z, s of the four.
template <typename V>
inline void transpose4(const V* q, V& x, V& y, V& z, V& s) {
  using I = decltype(V{} < V{});  // the integer vector of V's width, for __builtin_shuffle
  const V t0 = PDJAX_SHUFFLE(q[0], q[1], 0, 4, 2, 6), t1 = PDJAX_SHUFFLE(q[0], q[1], 1, 5, 3, 7);
  const V t2 = PDJAX_SHUFFLE(q[2], q[3], 0, 4, 2, 6), t3 = PDJAX_SHUFFLE(q[2], q[3], 1, 5, 3, 7);
  x = PDJAX_SHUFFLE(t0, t2, 0, 1, 4, 5), z = PDJAX_SHUFFLE(t0, t2, 2, 3, 6, 7);
  y = PDJAX_SHUFFLE(t1, t3, 0, 1, 4, 5), s = PDJAX_SHUFFLE(t1, t3, 2, 3, 6, 7);
}

template <typename T>
struct Problem : Inputs<T> {
  const typename Lanes<T>::V* node;  // [N] (x, y, z, s0) of every node, packed for one read per partner
  T* f;  // [3, N]
  bool* intact_out;
  T* hist_out;
  T* s0_out;
};



template <typename T>
inline T soft_s0(const T* cand, const T* mu, int64_t m, T temp) {  // smooth_breakage._node_s0
  bool any = false;
  T top = -std::numeric_limits<T>::infinity();
  T total = 0;
  for (int64_t k = 0; k < m; ++k) {
    total += mu[k];
    if (mu[k] > 0) {
      any = true;
      top = std::max(top, cand[k]);
    }
  }
  if (!any) return T(kNoBonds);
  T sum = 0;
  for (int64_t k = 0; k < m; ++k)
    if (mu[k] > 0) sum += mu[k] * std::exp((cand[k] - top) / temp);
  return top + temp * std::log(sum / total);
}

// sum_k w_k d_k in four interleaved partial sums, added in a fixed order: the same bits for any
// thread count, without the latency of one sequential chain.
template <typename T>
inline T row_sum(const T* __restrict w, const T* __restrict d, int64_t m) {
  T part[4] = {0, 0, 0, 0};
  int64_t k = 0;
  for (; k + 4 <= m; k += 4)
    for (int l = 0; l < 4; ++l) part[l] += w[k + l] * d[k + l];
  for (; k < m; ++k) part[0] += w[k] * d[k];
  return (part[0] + part[1]) + (part[2] + part[3]);
}

// Per-row scratch: what the slot loop leaves for the row's sums (L1-resident, M entries each).
template <typename T>
struct Scratch {
  std::vector<T> dx, dy, dz, w, s, crit, cand, mu;
  explicit Scratch(int64_t m) : dx(m), dy(m), dz(m), w(m), s(m), crit(m), cand(m), mu(m) {}
};

// One row: Abs picks the arithmetic, M the breakage rule, Contact the family contact, Hist Eq. 8.
// Its loops have no branches and no carried sums, so they vectorise (sqrt and division in SIMD);
// the sums over the row come last, in four fixed lanes.
template <typename T, bool Abs, int64_t M, bool Contact, bool Hist>
void row(const Problem<T>& a, int64_t i, Scratch<T>& sc) {
  const int64_t n = a.n, m = a.m;
  const T big = std::numeric_limits<T>::max();
  const T never = M == kSharp ? std::numeric_limits<T>::infinity() : T(kNoBonds);
  const T crit0 = a.step >= a.first_break ? a.s00 : never;
  const T p0 = a.pos[i], p1 = a.pos[n + i], p2 = a.pos[2 * n + i];
  const T *px = a.pos, *py = a.pos + n, *pz = a.pos + 2 * n;
  const int32_t* __restrict nbr = a.nbr + i * m;
  const T *__restrict x0 = a.xi[0].row(i), *__restrict x1 = a.xi[1].row(i), *__restrict x2 = a.xi[2].row(i);
  const T *__restrict len = a.len.row(i), *__restrict vlam = a.vlam.row(i);
  const T *__restrict vol = a.vol.row(i), *__restrict r0 = a.r0.row(i);
  const int64_t base = i * m;
  const uint8_t* __restrict mask = reinterpret_cast<const uint8_t*>(a.mask + base);
  const uint8_t* __restrict intact = reinterpret_cast<const uint8_t*>(a.intact + base);
  const T* __restrict hist = a.hist + base;
  uint8_t* __restrict intact_out = reinterpret_cast<uint8_t*>(a.intact_out + base);
  T* __restrict hist_out = a.hist_out + base;
  T *__restrict ox = sc.dx.data(), *__restrict oy = sc.dy.data(), *__restrict oz = sc.dz.data();
  T *__restrict ow = sc.w.data(), *__restrict os = sc.s.data(), *__restrict oc = sc.crit.data();
  T *__restrict cand = sc.cand.data(), *__restrict mus = sc.mu.data();
  const T s0i = Hist ? a.s0[i] : T(0);
  const T c = a.c, kc = a.kc, s00 = a.s00, alpha = a.alpha, width = a.width, dmax = a.dmax;
  // Loops of one element type each (a byte array in a loop of doubles would widen its vectors
  // 8-fold and spill): partners' values, then the bond arithmetic, then breaking, then the sums.
  // Each partner's x, y, z (and s0) are one 4-wide load from the packed copy `a.node`, four partners
  // transposed at a time: one read per partner instead of a gather per coordinate.
  using V = typename Lanes<T>::V;
  const V P0 = {p0, p0, p0, p0}, P1 = {p1, p1, p1, p1}, P2 = {p2, p2, p2, p2};
  int64_t k = 0;
  for (; k + 4 <= m; k += 4) {
    const V q[4] = {a.node[nbr[k]], a.node[nbr[k + 1]], a.node[nbr[k + 2]], a.node[nbr[k + 3]]};
    V cx, cy, cz, cs;
    transpose4(q, cx, cy, cz, cs);
    if constexpr (Abs) {
      store(ox + k, cx - P0), store(oy + k, cy - P1), store(oz + k, cz - P2);
    } else {  // (xi + u_j) - u_i, as the JAX kernel rounds it
      store(ox + k, (load<V>(x0 + k) + cx) - P0);
      store(oy + k, (load<V>(x1 + k) + cy) - P1);
      store(oz + k, (load<V>(x2 + k) + cz) - P2);
    }
    if constexpr (M != kUnbreakable && Hist) store(oc + k, cs);
  }
  for (; k < m; ++k) {
    const int64_t j = nbr[k];
    if constexpr (Abs) {
      ox[k] = px[j] - p0;
      oy[k] = py[j] - p1;
      oz[k] = pz[j] - p2;
    } else {
      ox[k] = (x0[k] + px[j]) - p0;
      oy[k] = (x1[k] + py[j]) - p1;
      oz[k] = (x2[k] + pz[j]) - p2;
    }
    if constexpr (M != kUnbreakable && Hist) oc[k] = a.s0[j];
  }
  const uint8_t* __restrict on = M == kSharp ? intact : mask;
#pragma omp simd
  for (int64_t k = 0; k < m; ++k) mus[k] = T(on[k]);
#pragma omp simd
  for (int64_t k = 0; k < m; ++k) {
    const T dx = ox[k], dy = oy[k], dz = oz[k];
    const T r2 = dx * dx + dy * dy + dz * dz;
    T r, s;
    if constexpr (Abs) {  // pmb.geometry_absolute and pmb.stretch_absolute
      const T ra = len[k];
      r = std::sqrt(r2 > 0 ? r2 : ra * ra);
      const T dr = r - ra;
      s = (std::abs(dr) < T(kNearZero) ? T(0) : dr) / ra;
    } else {
      r = std::sqrt(r2);
      s = r * len[k] - T(1.0);
    }
    const T inv_r = T(1.0) / r;
    T live = mus[k];
    if constexpr (M == kSmooth) live = live * intactness(hist[k], width);
    T w = c * vlam[k] * s * live * inv_r;
    if constexpr (Contact) {  // contact.family_weight
      const T d = lo(T(0.9) * r0[k], dmax);
      const T gap = r < d ? r - d : T(0);
      w = w + kc * vol[k] * gap * inv_r;
    }
    ow[k] = w, os[k] = s;
    if constexpr (M == kSmooth) mus[k] = live;
  }
  if constexpr (M != kUnbreakable) {  // breaking in a loop of its own, which vectorises too
#pragma omp simd
    for (int64_t k = 0; k < m; ++k) {
      const T s = os[k];
      const T crit = Hist ? lo(s0i, oc[k]) : crit0;
      if constexpr (M == kSharp) {
        intact_out[k] = intact[k] & uint8_t(!(s > crit));
        if constexpr (Hist) cand[k] = intact[k] ? s : big;
      } else {
        hist_out[k] = hi(hist[k], (s - crit) / s00);
        if constexpr (Hist) cand[k] = s00 - alpha * s;
      }
    }
  }
  const T* o[3] = {ox, oy, oz};
  for (int d = 0; d < 3; ++d) a.f[d * n + i] = row_sum(ow, o[d], m);
  if (!Hist) return;
  if (M == kSharp) {
    // Eq. 8 as LAMMPS evaluates it, the largest s00 - alpha s over the bonds intact at the start, is
    // s00 - alpha min s to the bit (rounding is monotone); a node without such a bond keeps DBL_MAX
    T least[8] = {big, big, big, big, big, big, big, big};  // lanes: a minimum in any order is exact
    int64_t k = 0;
    for (; k + 8 <= m; k += 8)
      for (int l = 0; l < 8; ++l) least[l] = lo(least[l], cand[k + l]);
    for (; k < m; ++k) least[0] = lo(least[0], cand[k]);
    for (int l = 1; l < 8; ++l) least[0] = lo(least[0], least[l]);
    a.s0_out[i] = least[0] < big ? s00 - alpha * least[0] : big;
  }
  if (M == kSmooth) {
    T temp = width * (alpha * s00);
    a.s0_out[i] = soft_s0(cand, mus, m, temp > 0 ? temp : T(1.0));
  }
}

template <typename T, bool Abs, int64_t M, bool Contact, bool Hist>
void rows(const Problem<T>& a, int64_t lo, int64_t hi) {
  Scratch<T> sc(a.m);
  for (int64_t i = lo; i < hi; ++i) row<T, Abs, M, Contact, Hist>(a, i, sc);
}

template <typename T>
using RowsFn = void (*)(const Problem<T>&, int64_t, int64_t);

template <typename T, bool Abs, int64_t M>
RowsFn<T> pick(bool contact, bool hist) {
  if (contact) return hist ? rows<T, Abs, M, true, true> : rows<T, Abs, M, true, false>;
  return hist ? rows<T, Abs, M, false, true> : rows<T, Abs, M, false, false>;
}

template <typename T, bool Abs>
RowsFn<T> pick(int64_t mode, bool contact, bool hist) {
  if (mode == kSharp) return pick<T, Abs, kSharp>(contact, hist);
  if (mode == kSmooth) return pick<T, Abs, kSmooth>(contact, hist);
  return pick<T, Abs, kUnbreakable>(contact, false);
}



template <ffi::DataType D>
ffi::Error bond_family(ffi::ThreadPool pool, ffi::Buffer<D> pos, ffi::Buffer<ffi::S32> nbr,
                       ffi::Buffer<D> xi, ffi::Buffer<D> len, ffi::Buffer<D> vlam, ffi::Buffer<D> vol,
                       ffi::Buffer<D> r0, ffi::Buffer<ffi::PRED> mask, ffi::Buffer<ffi::PRED> intact,
                       ffi::Buffer<D> hist, ffi::Buffer<D> s0, ffi::Buffer<D> coef, ffi::Buffer<ffi::S32> step,
                       int64_t absolute, int64_t mode, int64_t contact, int64_t history, int64_t first_break,
                       ffi::ResultBuffer<D> f, ffi::ResultBuffer<ffi::PRED> intact_out,
                       ffi::ResultBuffer<D> hist_out, ffi::ResultBuffer<D> s0_out) {
  using T = ffi::NativeType<D>;
  Problem<T> a{};
  ffi::Error error = read<D>(Args<D>{pos, nbr, xi, len, vlam, vol, r0, mask, intact, hist, s0, coef, step},
                             absolute != 0, first_break, a);
  if (error.failure()) return error;
  a.f = f->typed_data();
  a.intact_out = intact_out->typed_data();
  a.hist_out = hist_out->typed_data();
  a.s0_out = s0_out->typed_data();
  using V = typename Lanes<T>::V;
  std::vector<V> node(a.n);
  for (int64_t j = 0; j < a.n; ++j)
    node[j] = V{a.pos[j], a.pos[a.n + j], a.pos[2 * a.n + j], history ? a.s0[j] : T(0)};
  a.node = node.data();
  RowsFn<T> fn = absolute ? pick<T, true>(mode, contact != 0, history != 0)
                          : pick<T, false>(mode, contact != 0, history != 0);
  run_rows(pool, a.n, [&a, fn](int64_t lo, int64_t hi) { fn(a, lo, hi); });
  return ffi::Error::Success();
}

template <ffi::DataType D>
auto binding() {
  return bind_args<D>()
      .template Attr<int64_t>("absolute")
      .template Attr<int64_t>("mode")
      .template Attr<int64_t>("contact")
      .template Attr<int64_t>("history")
      .template Attr<int64_t>("first_break")
      .template Ret<ffi::Buffer<D>>()
      .template Ret<ffi::Buffer<ffi::PRED>>()
      .template Ret<ffi::Buffer<D>>()
      .template Ret<ffi::Buffer<D>>();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(PdjaxBondFamilyF64, bond_family<ffi::F64>, binding<ffi::F64>());
XLA_FFI_DEFINE_HANDLER_SYMBOL(PdjaxBondFamilyF32, bond_family<ffi::F32>, binding<ffi::F32>());
