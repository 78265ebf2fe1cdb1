// What the bond family's kernels share: the forward pass (bond_family.cc) and its derivatives
// (bond_tangent.cc) read the same inputs, in the same arithmetic, and share the same threads.

#pragma once

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <memory>
#include <thread>
#include <utility>

#include "xla/ffi/api/ffi.h"

namespace pdjax {

namespace ffi = xla::ffi;

constexpr double kNearZero = 2.2204e-16;  // LAMMPS peri/pmb: |r - r0| below this counts as zero
constexpr double kNoBonds = 1.0;          // smooth s0 of a node without live bonds (smooth_breakage.NO_BONDS)
enum Mode : int64_t { kUnbreakable = 0, kSharp = 1, kSmooth = 2 };

template <typename T>
struct Rows {  // a per-slot array stored [N, M], or [1, M] shared by every row (a lattice)
  const T* p = nullptr;
  int64_t stride = 0;
  const T* row(int64_t i) const { return p + i * stride; }
};

// Minimum and maximum by value, as jnp.minimum and jnp.maximum pick for ordered operands: the slot
// loop then holds selects, not the conditional loads std::min's references can make.
template <typename T>
inline T lo(T a, T b) { return b < a ? b : a; }
template <typename T>
inline T hi(T a, T b) { return a < b ? b : a; }

template <typename T>
inline T intactness(T h, T width) {  // smooth_breakage.intactness, mu = g(h / w)
  T t = lo(hi(T(0.5) * (h / width + T(1.0)), T(0.0)), T(1.0));
  return T(1.0) - t * t * t * (T(10.0) + t * (T(-15.0) + T(6.0) * t));
}

// The inputs of one force call of the bond family, in bond_kernel.py's order.
template <typename T>
struct Inputs {
  int64_t n, m;
  const T* pos;  // [3, N]: absolute positions x, or displacements u
  const int32_t* nbr;
  Rows<T> xi[3];   // displacement form: reference bond vector
  Rows<T> len;     // absolute: |x0_j - x0_i| (LAMMPS's r0); displacement: 1 / r0
  Rows<T> vlam;    // V_j lam
  Rows<T> vol;     // V_j (contact)
  Rows<T> r0;      // r0 (contact distance)
  const bool* mask;
  const bool* intact;  // sharp state
  const T* hist;       // smooth state
  const T* s0;         // [N]
  T c, s00, alpha, kc, width, dmax;
  int32_t step;
  int64_t first_break;
};

template <typename T, ffi::DataType D>
Rows<T> rows_of(const ffi::Buffer<D>& b, int64_t m) {
  auto dims = b.dimensions();
  return Rows<T>{b.typed_data(), dims[dims.size() - 2] == 1 ? 0 : m};
}

// The 13 arguments every bond-family kernel takes first, checked and named.
template <ffi::DataType D>
struct Args {
  ffi::Buffer<D> pos;
  ffi::Buffer<ffi::S32> nbr;
  ffi::Buffer<D> xi, len, vlam, vol, r0;
  ffi::Buffer<ffi::PRED> mask, intact;
  ffi::Buffer<D> hist, s0, coef;
  ffi::Buffer<ffi::S32> step;
};

template <ffi::DataType D>
ffi::Error read(const Args<D>& b, bool absolute, int64_t first_break, Inputs<ffi::NativeType<D>>& a) {
  using T = ffi::NativeType<D>;
  auto nd = b.nbr.dimensions();
  if (nd.size() != 2 || b.pos.dimensions().size() != 2 || b.pos.dimensions()[0] != 3 ||
      b.pos.dimensions()[1] != nd[0])
    return ffi::Error::InvalidArgument("bond kernel: positions must be [3, N] and partners [N, M]");
  if (b.coef.element_count() != 6) return ffi::Error::InvalidArgument("bond kernel: 6 coefficients expected");
  a.n = nd[0];
  a.m = nd[1];
  a.pos = b.pos.typed_data();
  a.nbr = b.nbr.typed_data();
  if (!absolute) {
    auto xd = b.xi.dimensions();
    const int64_t plane = xd[1] * xd[2];
    for (int d = 0; d < 3; ++d) a.xi[d] = Rows<T>{b.xi.typed_data() + d * plane, xd[1] == 1 ? 0 : a.m};
  }
  a.len = rows_of<T>(b.len, a.m);
  a.vlam = rows_of<T>(b.vlam, a.m);
  a.vol = rows_of<T>(b.vol, a.m);
  a.r0 = rows_of<T>(b.r0, a.m);
  a.mask = b.mask.typed_data();
  a.intact = b.intact.typed_data();
  a.hist = b.hist.typed_data();
  a.s0 = b.s0.typed_data();
  const T* k = b.coef.typed_data();
  a.c = k[0], a.s00 = k[1], a.alpha = k[2], a.kc = k[3], a.width = k[4], a.dmax = k[5];
  a.step = *b.step.typed_data();
  a.first_break = first_break;
  return ffi::Error::Success();
}

// The binding of the 13 arguments, in Args's order.
template <ffi::DataType D>
auto bind_args() {
  return ffi::Ffi::Bind()
      .Ctx<ffi::ThreadPool>()
      .template Arg<ffi::Buffer<D>>()          // pos
      .template Arg<ffi::Buffer<ffi::S32>>()   // nbr
      .template Arg<ffi::Buffer<D>>()          // xi
      .template Arg<ffi::Buffer<D>>()          // len
      .template Arg<ffi::Buffer<D>>()          // vlam
      .template Arg<ffi::Buffer<D>>()          // vol
      .template Arg<ffi::Buffer<D>>()          // r0
      .template Arg<ffi::Buffer<ffi::PRED>>()  // mask
      .template Arg<ffi::Buffer<ffi::PRED>>()  // intact
      .template Arg<ffi::Buffer<D>>()          // hist
      .template Arg<ffi::Buffer<D>>()          // s0
      .template Arg<ffi::Buffer<D>>()          // coef
      .template Arg<ffi::Buffer<ffi::S32>>();  // step
}

// count tasks fn(b), b = 0 .. count - 1, shared by the calling thread and the XLA CPU client's
// intra-op pool.  The caller never waits for a helper that has not started: with several host devices
// every pool thread may be running a kernel of its own, and waiting there would deadlock.  So the
// shared counters live on the heap, a helper that starts after the caller closed the call does
// nothing, and the caller waits only for helpers already inside a task (they read this call's buffers).
template <typename F>
struct Tasks {
  F fn;
  int64_t count;
  std::atomic<int64_t> next{0}, busy{0};
  std::atomic<bool> closed{false};
  Tasks(F f, int64_t c) : fn(std::move(f)), count(c) {}

  void work() {
    for (int64_t b = next.fetch_add(1); b < count; b = next.fetch_add(1)) fn(b);
  }
};

template <typename F>
void run_tasks(ffi::ThreadPool& pool, int64_t count, F fn) {
  auto job = std::make_shared<Tasks<F>>(std::move(fn), count);
  const int64_t helpers = std::min<int64_t>(std::max<int64_t>(pool.num_threads() - 1, 0), count - 1);
  for (int64_t h = 0; h < helpers; ++h)
    pool.Schedule([job] {
      job->busy.fetch_add(1);
      if (!job->closed.load()) job->work();
      job->busy.fetch_sub(1);
    });
  job->work();
  job->closed.store(true);
  while (job->busy.load() > 0) std::this_thread::yield();
}

constexpr int64_t kBlock = 128;  // rows per task

// Rows lo .. hi - 1 of f(row range) in blocks over the pool's threads.
template <typename F>
void run_rows(ffi::ThreadPool& pool, int64_t n, F fn) {
  run_tasks(pool, (n + kBlock - 1) / kBlock, [fn, n](int64_t b) { fn(b * kBlock, std::min(n, (b + 1) * kBlock)); });
}

}  // namespace pdjax
