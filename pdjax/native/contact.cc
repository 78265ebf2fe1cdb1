// Short-range contact between nodes outside the bond family, searched afresh at every force call:
// an XLA FFI kernel for CPUs (pdjax/terms/contact_kernel.py calls it).
//
// Two nodes that start more than a horizon apart can come within the contact range r_c only after
// they moved more than (horizon - r_c) together, so one of them moved more than half of that.  Only
// these *mobile* nodes search (early in an impact none: the call is one pass over the nodes).  When
// some are, every node goes into a hash grid of cells r_c wide, and each mobile node tests the nodes
// of the 27 cells around it; a pair of two mobile nodes is taken by its lower index, so each pair is
// found once, and its force goes to both ends.  Nothing is kept between calls: no list to rebuild,
// no capacity to outgrow, and debris anywhere in space is found (the grid is hashed, not boxed).
//
// The pairs found are returned too (up to the output's capacity; the count says how many there
// were): JAX differentiates the force through them (contact_kernel.pair_force).  The arithmetic is
// pdjax/terms/contact.py's list force, in its order; the sums over pairs run in a fixed order (the
// mobile nodes ascending, their cells and chains in a fixed order), so results are reproducible.

#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

constexpr double kFarCell = 1e15;  // cell coordinates are clamped here (a position of ~1e12 m)

inline uint64_t cell_hash(int64_t cx, int64_t cy, int64_t cz) {
  uint64_t h = static_cast<uint64_t>(cx) * 0x9E3779B97F4A7C15ull;
  h ^= static_cast<uint64_t>(cy) * 0xC2B2AE3D27D4EB4Full + (h >> 29);
  h ^= static_cast<uint64_t>(cz) * 0x165667B19E3779F9ull + (h >> 32);
  return h ^ (h >> 31);
}

template <typename T>
inline int64_t cell_of(T x, T inv) {
  double c = std::floor(static_cast<double>(x) * static_cast<double>(inv));
  c = c > kFarCell ? kFarCell : (c < -kFarCell ? -kFarCell : c);
  return static_cast<int64_t>(c);
}

// One node in the grid: what a search reads of it, side by side, in the order of its cell's bucket.
template <typename T>
struct Entry {
  T x[3], x0[3];
  int64_t cell[3];
  int32_t id;
};

// Scratch kept between calls of one thread, so a step allocates nothing once the sizes settled.
template <typename T>
struct Scratch {
  std::vector<int32_t> start, fill, mobile, bucket;
  std::vector<uint8_t> is_mobile;
  std::vector<Entry<T>> parked, grid;  // in node order, then in bucket order
};

template <typename T>
struct Problem {
  int64_t n;
  const T *x, *x0, *vol;
  T k, rc, exclude, mobile;
  T* f;
  int32_t* pairs;  // [2, capacity]
  int64_t capacity;
};

// The mobile nodes, ascending; a node whose position is not finite neither searches nor is found.
template <typename T>
int64_t find_mobile(const Problem<T>& a, Scratch<T>& s) {
  const int64_t n = a.n;
  s.is_mobile.assign(n, 0);
  s.mobile.clear();
  const T m2 = a.mobile * a.mobile;
  for (int64_t i = 0; i < n; ++i) {
    const T dx = a.x[i] - a.x0[i], dy = a.x[n + i] - a.x0[n + i], dz = a.x[2 * n + i] - a.x0[2 * n + i];
    const T u2 = dx * dx + dy * dy + dz * dz;
    if (u2 > m2 && std::isfinite(u2)) {
      s.is_mobile[i] = 1;
      s.mobile.push_back(static_cast<int32_t>(i));
    }
  }
  return static_cast<int64_t>(s.mobile.size());
}

// Every finite node into the bucket of its cell (a counting sort: a bucket's nodes are contiguous,
// ascending); returns the bucket mask.
template <typename T>
uint64_t fill_grid(const Problem<T>& a, Scratch<T>& s) {
  const int64_t n = a.n;
  uint64_t size = 16;
  while (size < 2 * static_cast<uint64_t>(n)) size <<= 1;
  s.start.assign(size + 1, 0);
  s.bucket.resize(n);
  s.parked.resize(n);
  const T inv = T(1) / a.rc;
  for (int64_t i = 0; i < n; ++i) {
    const T p[3] = {a.x[i], a.x[n + i], a.x[2 * n + i]};
    if (!(std::isfinite(p[0]) && std::isfinite(p[1]) && std::isfinite(p[2]))) {
      s.bucket[i] = -1;
      continue;
    }
    Entry<T> e;
    for (int c = 0; c < 3; ++c) e.x[c] = p[c], e.x0[c] = a.x0[c * n + i], e.cell[c] = cell_of(p[c], inv);
    e.id = static_cast<int32_t>(i);
    s.bucket[i] = static_cast<int32_t>(cell_hash(e.cell[0], e.cell[1], e.cell[2]) & (size - 1));
    s.parked[i] = e;
    ++s.start[s.bucket[i] + 1];
  }
  for (uint64_t b = 0; b < size; ++b) s.start[b + 1] += s.start[b];
  s.grid.resize(s.start[size]);
  s.fill.assign(s.start.begin(), s.start.end() - 1);
  for (int64_t i = 0; i < n; ++i)
    if (s.bucket[i] >= 0) s.grid[s.fill[s.bucket[i]]++] = s.parked[i];
  return size - 1;
}

// The pairs of mobile node i: their forces on both ends, and the pairs recorded.  A bucket may hold
// several cells: only the entries of the cell looked for count, so no node is met twice.
template <typename T>
void search(const Problem<T>& a, const Scratch<T>& s, int64_t i, uint64_t mask, int64_t& found) {
  const int64_t n = a.n;
  const T rc2 = a.rc * a.rc * T(1.0001), ex2 = a.exclude * a.exclude;  // rc2: a margin; r < r_c decides
  const T xi[3] = {a.x[i], a.x[n + i], a.x[2 * n + i]}, x0i[3] = {a.x0[i], a.x0[n + i], a.x0[2 * n + i]};
  const T inv = T(1) / a.rc;
  const int64_t ci[3] = {cell_of(xi[0], inv), cell_of(xi[1], inv), cell_of(xi[2], inv)};
  T fi[3] = {0, 0, 0};
  for (int64_t dz = -1; dz <= 1; ++dz)
    for (int64_t dy = -1; dy <= 1; ++dy)
      for (int64_t dx = -1; dx <= 1; ++dx) {
        const int64_t cx = ci[0] + dx, cy = ci[1] + dy, cz = ci[2] + dz;
        const uint64_t b = cell_hash(cx, cy, cz) & mask;
        for (int32_t q = s.start[b], end = s.start[b + 1]; q < end; ++q) {
          const Entry<T>& e = s.grid[q];
          const int32_t j = e.id;
          if (e.cell[0] != cx || e.cell[1] != cy || e.cell[2] != cz || j == i) continue;
          if (s.is_mobile[j] && j < i) continue;  // a pair of two mobile nodes: its lower index's
          const T d[3] = {e.x[0] - xi[0], e.x[1] - xi[1], e.x[2] - xi[2]};
          const T r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
          if (!(r2 < rc2)) continue;
          const T g[3] = {e.x0[0] - x0i[0], e.x0[1] - x0i[1], e.x0[2] - x0i[2]};
          if (!(g[0] * g[0] + g[1] * g[1] + g[2] * g[2] > ex2)) continue;  // the bond family's: not here
          const T r = std::sqrt(r2);
          if (!(r < a.rc)) continue;
          const T w = a.k * (r - a.rc) / r;
          const T wi = w * a.vol[j], wj = w * a.vol[i];
          for (int c = 0; c < 3; ++c) {
            fi[c] += wi * d[c];
            a.f[c * n + j] -= wj * d[c];
          }
          if (found < a.capacity) a.pairs[found] = static_cast<int32_t>(i), a.pairs[a.capacity + found] = j;
          ++found;
        }
      }
  for (int c = 0; c < 3; ++c) a.f[c * n + i] += fi[c];
}

template <ffi::DataType D>
ffi::Error contact(ffi::Buffer<D> x, ffi::Buffer<D> x0, ffi::Buffer<D> vol, ffi::Buffer<D> coef,
                   ffi::ResultBuffer<D> f, ffi::ResultBuffer<ffi::S32> pairs, ffi::ResultBuffer<ffi::S32> count) {
  using T = ffi::NativeType<D>;
  auto xd = x.dimensions();
  if (xd.size() != 2 || xd[0] != 3 || x0.element_count() != x.element_count() || vol.element_count() != xd[1])
    return ffi::Error::InvalidArgument("contact: positions and reference positions must be [3, N], volumes [N]");
  if (coef.element_count() != 4) return ffi::Error::InvalidArgument("contact: 4 coefficients expected");
  const T* k = coef.typed_data();
  Problem<T> a{xd[1], x.typed_data(), x0.typed_data(), vol.typed_data(), k[0], k[1], k[2], k[3],
               f->typed_data(), pairs->typed_data(), pairs->dimensions()[1]};
  std::memset(a.f, 0, sizeof(T) * 3 * a.n);
  std::memset(a.pairs, 0, sizeof(int32_t) * 2 * a.capacity);
  thread_local Scratch<T> s;
  int64_t found = 0;
  if (find_mobile(a, s) > 0) {
    const uint64_t mask = fill_grid(a, s);
    for (int32_t i : s.mobile) search(a, s, i, mask, found);
  }
  *count->typed_data() = static_cast<int32_t>(found > INT32_MAX ? INT32_MAX : found);
  return ffi::Error::Success();
}

template <ffi::DataType D>
auto binding() {
  return ffi::Ffi::Bind()
      .template Arg<ffi::Buffer<D>>()  // x [3, N]
      .template Arg<ffi::Buffer<D>>()  // x0 [3, N]
      .template Arg<ffi::Buffer<D>>()  // vol [N]
      .template Arg<ffi::Buffer<D>>()  // coef: 15 c / horizon, r_c, horizon, mobile threshold
      .template Ret<ffi::Buffer<D>>()  // f [3, N]
      .template Ret<ffi::Buffer<ffi::S32>>()   // pairs [2, capacity]
      .template Ret<ffi::Buffer<ffi::S32>>();  // count [1]
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(PdjaxContactF64, contact<ffi::F64>, binding<ffi::F64>());
XLA_FFI_DEFINE_HANDLER_SYMBOL(PdjaxContactF32, contact<ffi::F32>, binding<ffi::F32>());
