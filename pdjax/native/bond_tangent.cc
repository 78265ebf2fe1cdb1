// The derivatives of the bond family's force call (bond_family.cc): two XLA FFI kernels for CPUs.
//
//   tangent: the forward-mode derivative (JVP) of (f, smooth history, s0) in the displacements, the
//            history, s0 and the six coefficients (c, s00, alpha, contact stiffness, width, contact
//            distance), at one primal point;
//   adjoint: its transpose (VJP), the cotangents of those inputs from the cotangents of the outputs.
// Both recompute each bond's geometry from the positions instead of reading residuals, so a
// differentiated step stores nothing per bond beyond the breakage state the forward carries anyway.
// Derivatives follow JAX's conventions for the JAX kernel (pdjax/terms/pmb.py, smooth_breakage.py,
// breakage.py): a tie of max or min splits the derivative in halves (binary) or evenly (a reduction),
// LAMMPS's dead band of r - r0 differentiates as the identity, sharp breaking has no derivative.
// The tangent's rows are independent (no atomics); the adjoint scatters onto partners, so each of a
// fixed number of row ranges adds into its own buffer and the buffers are added in range order.

#include <limits>
#include <vector>

#include "bond_common.h"

namespace {

using namespace pdjax;  // NOLINT: the shared pieces of the bond kernels

// One bond slot at the primal point: what its tangent and adjoint read.
template <typename T>
struct Slot {
  T r, inv, q;    // length, 1 / r, ds / dr
  T flat;         // 0 where r does not move (absolute arithmetic, r2 = 0: a padding slot), else 1
  T s, live;      // stretch, what multiplies the force (intact, or on * mu(h))
  T lh, lw;       // d live / d h, d live / d width
  T w;            // force weight (PMB plus contact)
  T gap, near, gd;  // contact gap, 1 in contact, d gap / d dmax where in contact
};

template <typename T, bool Abs, int64_t M, bool Contact>
inline Slot<T> slot(const Inputs<T>& a, T dx, T dy, T dz, T len, T vl, T vol, T r0, T on, T h) {
  Slot<T> b;
  const T r2 = dx * dx + dy * dy + dz * dz;
  if constexpr (Abs) {  // pmb.geometry_absolute and pmb.stretch_absolute
    b.flat = r2 > 0 ? T(1) : T(0);
    b.r = std::sqrt(r2 > 0 ? r2 : len * len);
    const T dr = b.r - len;
    b.s = (std::abs(dr) < T(kNearZero) ? T(0) : dr) / len;
    b.q = T(1.0) / len;
  } else {
    b.flat = T(1);
    b.r = std::sqrt(r2);
    b.s = b.r * len - T(1.0);
    b.q = len;
  }
  b.inv = T(1.0) / b.r;
  b.live = on, b.lh = 0, b.lw = 0;
  if constexpr (M == kSmooth) {
    b.live = on * intactness(h, a.width);
    const T t = T(0.5) * (h / a.width + T(1.0));
    const T g = (t > 0 && t < 1) ? T(-30.0) * t * t * (T(1.0) - t) * (T(1.0) - t) * on : T(0);  // d live / d t
    b.lh = g * T(0.5) / a.width;
    b.lw = -g * T(0.5) * h / (a.width * a.width);
  }
  b.w = a.c * vl * b.s * b.live * b.inv;
  b.gap = 0, b.near = 0, b.gd = 0;
  if constexpr (Contact) {  // contact.family_weight, d = min(0.9 r0, dmax)
    const T far = T(0.9) * r0;
    const T d = lo(far, a.dmax);
    const bool in = b.r < d;
    b.near = in ? T(1) : T(0);
    b.gap = in ? b.r - d : T(0);
    b.gd = in ? (a.dmax < far ? T(1) : (a.dmax == far ? T(0.5) : T(0))) : T(0);
    b.w = b.w + a.kc * vol * b.gap * b.inv;
  }
  return b;
}

// Per-row scratch, M entries each (L1-resident).
template <typename T>
struct Scratch {
  std::vector<T> dx, dy, dz, tx, ty, tz, s0j, ts0j, cand, dcand, mu, dmu, fx, fy, fz, extra, on;
  explicit Scratch(int64_t m)
      : dx(m), dy(m), dz(m), tx(m), ty(m), tz(m), s0j(m), ts0j(m), cand(m), dcand(m), mu(m), dmu(m), fx(m), fy(m),
        fz(m), extra(m), on(m) {}
};

template <typename T>
inline T row_sum(const T* v, int64_t m) {  // four fixed lanes, as bond_family.cc's sums
  T part[4] = {0, 0, 0, 0};
  int64_t k = 0;
  for (; k + 4 <= m; k += 4)
    for (int l = 0; l < 4; ++l) part[l] += v[k + l];
  for (; k < m; ++k) part[0] += v[k];
  return (part[0] + part[1]) + (part[2] + part[3]);
}

// Bond vectors of row i, and (Tan) their tangents, partner s0 and its tangent, gathered into scratch,
// with the row's intact bonds (sharp) or mask.
template <typename T, bool Abs, int64_t M, bool Hist, bool Tan>
void gather(const Inputs<T>& a, int64_t i, const T* tpos, const T* ts0, Scratch<T>& sc) {
  const int64_t n = a.n, m = a.m;
  const T *px = a.pos, *py = a.pos + n, *pz = a.pos + 2 * n;
  const int32_t* nbr = a.nbr + i * m;
  for (int64_t k = 0; k < m; ++k) {
    const int64_t j = nbr[k];
    if constexpr (Abs) {
      sc.dx[k] = px[j] - px[i], sc.dy[k] = py[j] - py[i], sc.dz[k] = pz[j] - pz[i];
    } else {
      sc.dx[k] = (a.xi[0].row(i)[k] + px[j]) - px[i];
      sc.dy[k] = (a.xi[1].row(i)[k] + py[j]) - py[i];
      sc.dz[k] = (a.xi[2].row(i)[k] + pz[j]) - pz[i];
    }
    if constexpr (Tan) {
      sc.tx[k] = tpos[j] - tpos[i], sc.ty[k] = tpos[n + j] - tpos[n + i], sc.tz[k] = tpos[2 * n + j] - tpos[2 * n + i];
      if constexpr (Hist) sc.ts0j[k] = ts0[j];
    }
    if constexpr (Hist) sc.s0j[k] = a.s0[j];
  }
  const bool* on = (M == kSharp ? a.intact : a.mask) + i * m;  // as T: no bytes in the loops of doubles
  for (int64_t k = 0; k < m; ++k) sc.on[k] = T(on[k]);
}

// The smooth s0's temperature w alpha s00 (1 where that is 0) and its tangent.
template <typename T>
inline void temperature(const Inputs<T>& a, T ts00, T talpha, T tw, T& temp, T& dtemp) {
  const T raw = a.width * (a.alpha * a.s00);
  temp = raw > 0 ? raw : T(1.0);
  dtemp = raw > 0 ? tw * (a.alpha * a.s00) + a.width * (talpha * a.s00 + a.alpha * ts00) : T(0);
}

// Tangent of smooth_breakage._node_s0 from the candidates, mu and their tangents.
template <typename T>
T soft_tangent(const Scratch<T>& sc, int64_t m, T temp, T dtemp) {
  bool any = false;
  T top = -std::numeric_limits<T>::infinity(), total = 0, dtotal = 0;
  for (int64_t k = 0; k < m; ++k) {
    total += sc.mu[k], dtotal += sc.dmu[k];
    if (sc.mu[k] > 0) any = true, top = hi(top, sc.cand[k]);
  }
  if (!any) return T(0);
  T sum = 0, dsum = 0;
  for (int64_t k = 0; k < m; ++k) {
    if (!(sc.mu[k] > 0)) continue;
    const T e = std::exp((sc.cand[k] - top) / temp);
    sum += sc.mu[k] * e;
    dsum += sc.dmu[k] * e + sc.mu[k] * e * (sc.dcand[k] / temp - (sc.cand[k] - top) * dtemp / (temp * temp));
  }
  return dtemp * std::log(sum / total) + temp * (dsum / sum - dtotal / total);
}

// Tangent of breakage._node_s0: the mean tangent of the largest candidates of the intact bonds.
template <typename T>
T hard_tangent(const Scratch<T>& sc, int64_t m) {
  bool any = false;
  T best = -std::numeric_limits<T>::infinity();
  for (int64_t k = 0; k < m; ++k)
    if (sc.mu[k] > 0) any = true, best = hi(best, sc.cand[k]);
  if (!any) return T(0);
  T sum = 0, count = 0;
  for (int64_t k = 0; k < m; ++k)
    if (sc.mu[k] > 0 && sc.cand[k] == best) sum += sc.dcand[k], count += 1;
  return sum / count;
}

// ---- tangent ----

template <typename T>
struct Tangent : Inputs<T> {
  const T *tpos, *thist, *ts0, *tcoef;
  bool frozen;  // breaking reads the stretch without its derivative (damage.gradient = "frozen")
  T *tf, *thist_out, *ts0_out;
};

template <typename T, bool Abs, int64_t M, bool Contact, bool Hist>
void tangent_row(const Tangent<T>& a, int64_t i, Scratch<T>& sc) {
  const int64_t n = a.n, m = a.m, base = i * m;
  gather<T, Abs, M, Hist, true>(a, i, a.tpos, a.ts0, sc);
  const T tc = a.tcoef[0], ts00 = a.tcoef[1], talpha = a.tcoef[2], tkc = a.tcoef[3], tw = a.tcoef[4];
  const T tdmax = a.tcoef[5];
  const T s0i = Hist ? a.s0[i] : T(0), ts0i = Hist ? a.ts0[i] : T(0);
  const bool late = a.step >= a.first_break;
  const T sb_on = (M == kSmooth && a.frozen) ? T(0) : T(1);
  const T *__restrict len = a.len.row(i), *__restrict vlam = a.vlam.row(i), *__restrict vol = a.vol.row(i);
  const T *__restrict r0 = a.r0.row(i);
  const T* __restrict hist = M == kSmooth ? a.hist + base : nullptr;
  const T* __restrict thist = M == kSmooth ? a.thist + base : nullptr;
  T* __restrict thist_out = M == kSmooth ? a.thist_out + base : nullptr;
  T *__restrict fx = sc.fx.data(), *__restrict fy = sc.fy.data(), *__restrict fz = sc.fz.data();
  T *__restrict cand = sc.cand.data(), *__restrict dcand = sc.dcand.data();
  T *__restrict mu = sc.mu.data(), *__restrict dmu = sc.dmu.data();
  const T *__restrict ox = sc.dx.data(), *__restrict oy = sc.dy.data(), *__restrict oz = sc.dz.data();
  const T *__restrict otx = sc.tx.data(), *__restrict oty = sc.ty.data(), *__restrict otz = sc.tz.data();
  const T *__restrict os0j = sc.s0j.data(), *__restrict ots0j = sc.ts0j.data();
  const T* __restrict on = sc.on.data();
#pragma omp simd
  for (int64_t k = 0; k < m; ++k) {
    const T dx = ox[k], dy = oy[k], dz = oz[k], tx = otx[k], ty = oty[k], tz = otz[k];
    const T h = M == kSmooth ? hist[k] : T(0);
    const Slot<T> b = slot<T, Abs, M, Contact>(a, dx, dy, dz, len[k], vlam[k], vol[k], r0[k], on[k], h);
    const T dr = b.flat * (dx * tx + dy * ty + dz * tz) * b.inv;
    const T ds = dr * b.q, dinv = -dr * b.inv * b.inv;
    const T dlive = M == kSmooth ? b.lh * thist[k] + b.lw * tw : T(0);
    T dw = vlam[k] * (tc * b.s * b.live * b.inv + a.c * (ds * b.live * b.inv + b.s * dlive * b.inv + b.s * b.live * dinv));
    if constexpr (Contact) {
      const T dgap = b.near * dr - b.gd * tdmax;
      dw = dw + vol[k] * (tkc * b.gap * b.inv + a.kc * (dgap * b.inv + b.gap * dinv));
    }
    fx[k] = dw * dx + b.w * tx, fy[k] = dw * dy + b.w * ty, fz[k] = dw * dz + b.w * tz;
    const T dsb = sb_on * ds;
    if constexpr (M == kSmooth) {
      T crit, dcrit;
      if constexpr (Hist) {
        const T s0j = os0j[k], ts0j = ots0j[k];
        crit = lo(s0i, s0j);
        dcrit = s0j < s0i ? ts0j : (s0i < s0j ? ts0i : T(0.5) * (ts0i + ts0j));
      } else {
        crit = late ? a.s00 : T(kNoBonds);
        dcrit = late ? ts00 : T(0);
      }
      const T over = (b.s - crit) / a.s00;
      const T dover = (dsb - dcrit) / a.s00 - (b.s - crit) * ts00 / (a.s00 * a.s00);
      thist_out[k] = over > h ? dover : (h > over ? thist[k] : T(0.5) * (dover + thist[k]));
    }
    if constexpr (M != kUnbreakable && Hist) {
      cand[k] = a.s00 - a.alpha * b.s;
      dcand[k] = ts00 - talpha * b.s - a.alpha * dsb;
      mu[k] = b.live, dmu[k] = dlive;
    }
  }
  a.tf[i] = row_sum(sc.fx.data(), m), a.tf[n + i] = row_sum(sc.fy.data(), m), a.tf[2 * n + i] = row_sum(sc.fz.data(), m);
  if constexpr (Hist && M == kSmooth) {
    T temp, dtemp;
    temperature(a, ts00, talpha, tw, temp, dtemp);
    a.ts0_out[i] = soft_tangent(sc, m, temp, dtemp);
  }
  if constexpr (Hist && M == kSharp) a.ts0_out[i] = hard_tangent(sc, m);
}

// ---- adjoint ----

template <typename T>
struct Adjoint : Inputs<T> {
  const T *gf, *ghist, *gs0;  // cotangents of f, the history and s0 after the call
  bool frozen;
  T* ghist_in;                // cotangent of the history before the call (row-local)
};

// What a row range adds into: the positions' cotangent [3, N], s0's [N] and the six coefficients'.
template <typename T>
struct Sums {
  T *pos, *s0, *coef;
};

// Cotangents of the row's s0 (Eq. 8) in its candidates (cand) and mu (mu), and of the coefficients
// through the temperature; sc.cand and sc.mu hold the candidates and mu on entry.
template <typename T>
void soft_adjoint(const Adjoint<T>& a, T g, Scratch<T>& sc, int64_t m, T* coef) {
  bool any = false;
  T top = -std::numeric_limits<T>::infinity(), total = 0;
  for (int64_t k = 0; k < m; ++k) {
    total += sc.mu[k];
    if (sc.mu[k] > 0) any = true, top = hi(top, sc.cand[k]);
  }
  T temp, dtemp;
  temperature(a, T(0), T(0), T(0), temp, dtemp);
  T sum = 0, zsum = 0;
  for (int64_t k = 0; k < m; ++k) {
    const T z = sc.mu[k] > 0 ? (sc.cand[k] - top) / temp : T(0);
    sc.extra[k] = sc.mu[k] > 0 ? std::exp(z) : T(0);
    sum += sc.mu[k] * sc.extra[k], zsum += sc.mu[k] * sc.extra[k] * z;
  }
  for (int64_t k = 0; k < m; ++k) {  // dcand: cotangent of the candidate, dmu: of mu
    const bool live = any && sc.mu[k] > 0;
    sc.dcand[k] = live ? g * sc.mu[k] * sc.extra[k] / sum : T(0);
    sc.dmu[k] = live ? g * temp * (sc.extra[k] / sum - T(1.0) / total) : T(0);
  }
  if (any && a.width * (a.alpha * a.s00) > 0) {
    const T gt = g * (std::log(sum / total) - zsum / sum);
    coef[4] += gt * (a.alpha * a.s00), coef[2] += gt * a.width * a.s00, coef[1] += gt * a.width * a.alpha;
  }
}

template <typename T>
void hard_adjoint(T g, Scratch<T>& sc, int64_t m) {
  T best = -std::numeric_limits<T>::infinity(), count = 0;
  for (int64_t k = 0; k < m; ++k)
    if (sc.mu[k] > 0) best = hi(best, sc.cand[k]);
  for (int64_t k = 0; k < m; ++k) count += (sc.mu[k] > 0 && sc.cand[k] == best) ? T(1) : T(0);
  for (int64_t k = 0; k < m; ++k) {
    sc.dcand[k] = (sc.mu[k] > 0 && sc.cand[k] == best) ? g / count : T(0);
    sc.dmu[k] = 0;
  }
}

// The row's Eq. 8 cotangents (smooth or sharp) in its candidates and mu, from its candidates and mu.
template <typename T, bool Abs, int64_t M, bool Contact>
void eq8_adjoint(const Adjoint<T>& a, int64_t i, Scratch<T>& sc, T* coef) {
  const int64_t m = a.m;
  const T *__restrict len = a.len.row(i), *__restrict vlam = a.vlam.row(i), *__restrict vol = a.vol.row(i);
  const T *__restrict r0 = a.r0.row(i), *__restrict on = sc.on.data();
  const T* __restrict hist = M == kSmooth ? a.hist + i * m : nullptr;
  const T *__restrict ox = sc.dx.data(), *__restrict oy = sc.dy.data(), *__restrict oz = sc.dz.data();
  T *__restrict cand = sc.cand.data(), *__restrict mu = sc.mu.data();
  const T s00 = a.s00, alpha = a.alpha;
#pragma omp simd
  for (int64_t k = 0; k < m; ++k) {
    const T h = M == kSmooth ? hist[k] : T(0);
    const Slot<T> b = slot<T, Abs, M, Contact>(a, ox[k], oy[k], oz[k], len[k], vlam[k], vol[k], r0[k], on[k], h);
    cand[k] = s00 - alpha * b.s, mu[k] = b.live;
  }
  if constexpr (M == kSmooth) soft_adjoint(a, a.gs0[i], sc, m, coef);
  else hard_adjoint(a.gs0[i], sc, m);
}

// The row's cotangents onto its partners and itself (the scatter that keeps the slot loop apart):
// sc.fx, fy, fz hold each slot's cotangent of the bond vector, sc.extra and sc.ts0j the crit's to s0_j, s0_i.
template <typename T, bool ToS0>
void scatter(const Adjoint<T>& a, int64_t i, const Scratch<T>& sc, Sums<T> out) {
  const int64_t n = a.n, m = a.m;
  const int32_t* nbr = a.nbr + i * m;
  T* p = out.pos;
  for (int64_t k = 0; k < m; ++k) {
    const int64_t j = nbr[k];
    p[j] += sc.fx[k], p[n + j] += sc.fy[k], p[2 * n + j] += sc.fz[k];
    if constexpr (ToS0) out.s0[j] += sc.extra[k], out.s0[i] += sc.ts0j[k];
  }
  p[i] -= row_sum(sc.fx.data(), m), p[n + i] -= row_sum(sc.fy.data(), m), p[2 * n + i] -= row_sum(sc.fz.data(), m);
}

template <typename T, bool Abs, int64_t M, bool Contact, bool Hist>
void adjoint_row(const Adjoint<T>& a, int64_t i, Scratch<T>& sc, Sums<T> out) {
  const int64_t n = a.n, m = a.m, base = i * m;
  gather<T, Abs, M, Hist, false>(a, i, nullptr, nullptr, sc);
  const T *__restrict len = a.len.row(i), *__restrict vlam = a.vlam.row(i), *__restrict vol = a.vol.row(i);
  const T *__restrict r0 = a.r0.row(i), *__restrict on = sc.on.data();
  const T* __restrict hist = M == kSmooth ? a.hist + base : nullptr;
  const T* __restrict ghist = M == kSmooth ? a.ghist + base : nullptr;
  T* __restrict ghist_in = M == kSmooth ? a.ghist_in + base : nullptr;
  const T *__restrict ox = sc.dx.data(), *__restrict oy = sc.dy.data(), *__restrict oz = sc.dz.data();
  const T* __restrict os0j = sc.s0j.data();
  T *__restrict fx = sc.fx.data(), *__restrict fy = sc.fy.data(), *__restrict fz = sc.fz.data();
  T *__restrict gj = sc.extra.data(), *__restrict gi = sc.ts0j.data();  // the crit's cotangent to s0_j, s0_i
  const T gx = a.gf[i], gy = a.gf[n + i], gz = a.gf[2 * n + i];
  const T c = a.c, kc = a.kc, s00 = a.s00, alpha = a.alpha;
  T* coef = out.coef;
  if constexpr (M != kUnbreakable && Hist) eq8_adjoint<T, Abs, M, Contact>(a, i, sc, coef);  // needs the row's sums
  const T *__restrict gcand = sc.dcand.data(), *__restrict gmu = sc.dmu.data();
  const T s0i = Hist ? a.s0[i] : T(0);
  const bool late = a.step >= a.first_break;
  const T sb_on = (M == kSmooth && a.frozen) ? T(0) : T(1);
  T gc = 0, gs00 = 0, galpha = 0, gkc = 0, gw = 0, gdmax = 0;
#pragma omp simd reduction(+ : gc, gs00, galpha, gkc, gw, gdmax)
  for (int64_t k = 0; k < m; ++k) {
    const T dx = ox[k], dy = oy[k], dz = oz[k];
    const T h = M == kSmooth ? hist[k] : T(0);
    const Slot<T> b = slot<T, Abs, M, Contact>(a, dx, dy, dz, len[k], vlam[k], vol[k], r0[k], on[k], h);
    T gsb = 0, glive = 0, ghin = 0, gcrit_i = 0, gcrit_j = 0;
    if constexpr (M != kUnbreakable && Hist) {
      gs00 += gcand[k], galpha -= gcand[k] * b.s, gsb -= alpha * gcand[k];
      glive = gmu[k];
    }
    if constexpr (M == kSmooth) {
      const T crit = Hist ? lo(s0i, os0j[k]) : (late ? s00 : T(kNoBonds));
      const T over = (b.s - crit) / s00, gh = ghist[k];
      const T gover = over > h ? gh : (h > over ? T(0) : T(0.5) * gh);
      ghin = gh - gover;
      gsb += gover / s00, gs00 -= gover * (b.s - crit) / (s00 * s00);
      const T gcrit = -gover / s00;
      if constexpr (Hist) {
        const T s0j = os0j[k];
        gcrit_j = s0j < s0i ? gcrit : (s0i < s0j ? T(0) : T(0.5) * gcrit);
        gcrit_i = gcrit - gcrit_j;
      } else {
        gs00 += late ? gcrit : T(0);
      }
    }
    T gs = sb_on * gsb;
    const T gdw = gx * dx + gy * dy + gz * dz;  // f_i = sum w dx: cotangents of w and of dx
    gc += gdw * vlam[k] * b.s * b.live * b.inv;
    gs += gdw * c * vlam[k] * b.live * b.inv;
    glive += gdw * c * vlam[k] * b.s * b.inv;
    T ginv = gdw * c * vlam[k] * b.s * b.live, gr = 0;
    if constexpr (Contact) {
      const T ggap = gdw * kc * vol[k] * b.inv;
      gkc += gdw * vol[k] * b.gap * b.inv;
      ginv += gdw * kc * vol[k] * b.gap;
      gr += b.near * ggap, gdmax -= b.gd * ggap;
    }
    if constexpr (M == kSmooth) ghin += glive * b.lh, gw += glive * b.lw;
    gr += b.q * gs - b.inv * b.inv * ginv;
    const T scale = b.flat * gr * b.inv;
    fx[k] = b.w * gx + scale * dx, fy[k] = b.w * gy + scale * dy, fz[k] = b.w * gz + scale * dz;
    if constexpr (M == kSmooth) ghist_in[k] = ghin;
    gj[k] = gcrit_j, gi[k] = gcrit_i;
  }
  coef[0] += gc, coef[1] += gs00, coef[2] += galpha, coef[3] += gkc, coef[4] += gw, coef[5] += gdmax;
  scatter<T, M == kSmooth && Hist>(a, i, sc, out);
}

// ---- dispatch and entry points ----

template <typename P>
using RowFn = void (*)(const P&, int64_t, int64_t, void*);

template <typename T, bool Abs, int64_t M, bool Contact, bool Hist>
void tangent_rows(const Tangent<T>& a, int64_t lo, int64_t hi, void*) {
  Scratch<T> sc(a.m);
  for (int64_t i = lo; i < hi; ++i) tangent_row<T, Abs, M, Contact, Hist>(a, i, sc);
}

template <typename T, bool Abs, int64_t M, bool Contact, bool Hist>
void adjoint_rows(const Adjoint<T>& a, int64_t lo, int64_t hi, void* sums) {
  Scratch<T> sc(a.m);
  for (int64_t i = lo; i < hi; ++i) adjoint_row<T, Abs, M, Contact, Hist>(a, i, sc, *static_cast<Sums<T>*>(sums));
}

// The row function of a variant: Fn<T, Abs, M, Contact, Hist> for the runtime flags.
template <typename P, template <typename, bool, int64_t, bool, bool> class Fn, typename T>
RowFn<P> pick(bool absolute, int64_t mode, bool contact, bool hist) {
  auto by_mode = [&](auto abs) -> RowFn<P> {
    constexpr bool A = decltype(abs)::value;
    auto with = [&](auto m) -> RowFn<P> {
      constexpr int64_t Md = decltype(m)::value;
      if (contact) return hist ? Fn<T, A, Md, true, true>::fn : Fn<T, A, Md, true, false>::fn;
      return hist ? Fn<T, A, Md, false, true>::fn : Fn<T, A, Md, false, false>::fn;
    };
    if (mode == kSharp) return with(std::integral_constant<int64_t, kSharp>{});
    if (mode == kSmooth) return with(std::integral_constant<int64_t, kSmooth>{});
    return with(std::integral_constant<int64_t, kUnbreakable>{});
  };
  return absolute ? by_mode(std::true_type{}) : by_mode(std::false_type{});
}

template <typename T, bool A, int64_t Md, bool C, bool H>
struct TangentFn {
  static constexpr RowFn<Tangent<T>> fn = tangent_rows<T, A, Md, C, H && Md != kUnbreakable>;
};
template <typename T, bool A, int64_t Md, bool C, bool H>
struct AdjointFn {
  static constexpr RowFn<Adjoint<T>> fn = adjoint_rows<T, A, Md, C, H && Md != kUnbreakable>;
};

template <ffi::DataType D>
ffi::Error tangent(ffi::ThreadPool pool, ffi::Buffer<D> pos, ffi::Buffer<ffi::S32> nbr, ffi::Buffer<D> xi,
                   ffi::Buffer<D> len, ffi::Buffer<D> vlam, ffi::Buffer<D> vol, ffi::Buffer<D> r0,
                   ffi::Buffer<ffi::PRED> mask, ffi::Buffer<ffi::PRED> intact, ffi::Buffer<D> hist, ffi::Buffer<D> s0,
                   ffi::Buffer<D> coef, ffi::Buffer<ffi::S32> step, ffi::Buffer<D> tpos, ffi::Buffer<D> thist,
                   ffi::Buffer<D> ts0, ffi::Buffer<D> tcoef, int64_t absolute, int64_t mode, int64_t contact,
                   int64_t history, int64_t first_break, int64_t frozen, ffi::ResultBuffer<D> tf,
                   ffi::ResultBuffer<D> thist_out, ffi::ResultBuffer<D> ts0_out) {
  using T = ffi::NativeType<D>;
  Tangent<T> a{};
  ffi::Error error = read<D>(Args<D>{pos, nbr, xi, len, vlam, vol, r0, mask, intact, hist, s0, coef, step},
                             absolute != 0, first_break, a);
  if (error.failure()) return error;
  if (tpos.element_count() != 3 * a.n || tcoef.element_count() != 6)
    return ffi::Error::InvalidArgument("bond tangent: tangents must be [3, N] and [6]");
  a.tpos = tpos.typed_data(), a.thist = thist.typed_data(), a.ts0 = ts0.typed_data(), a.tcoef = tcoef.typed_data();
  a.frozen = frozen != 0;
  a.tf = tf->typed_data(), a.thist_out = thist_out->typed_data(), a.ts0_out = ts0_out->typed_data();
  RowFn<Tangent<T>> fn = pick<Tangent<T>, TangentFn, T>(absolute != 0, mode, contact != 0, history != 0);
  run_rows(pool, a.n, [&a, fn](int64_t lo, int64_t hi) { fn(a, lo, hi, nullptr); });
  if (mode != kSmooth) a.thist_out[0] = 0;  // the unused outputs are one element each
  if (!history) a.ts0_out[0] = 0;
  return ffi::Error::Success();
}

constexpr int64_t kRanges = 8;  // row ranges of the adjoint, each with its own sums: the bits do not depend on threads

template <ffi::DataType D>
ffi::Error adjoint(ffi::ThreadPool pool, ffi::Buffer<D> pos, ffi::Buffer<ffi::S32> nbr, ffi::Buffer<D> xi,
                   ffi::Buffer<D> len, ffi::Buffer<D> vlam, ffi::Buffer<D> vol, ffi::Buffer<D> r0,
                   ffi::Buffer<ffi::PRED> mask, ffi::Buffer<ffi::PRED> intact, ffi::Buffer<D> hist, ffi::Buffer<D> s0,
                   ffi::Buffer<D> coef, ffi::Buffer<ffi::S32> step, ffi::Buffer<D> gf, ffi::Buffer<D> ghist,
                   ffi::Buffer<D> gs0, int64_t absolute, int64_t mode, int64_t contact, int64_t history,
                   int64_t first_break, int64_t frozen, ffi::ResultBuffer<D> gpos, ffi::ResultBuffer<D> ghist_in,
                   ffi::ResultBuffer<D> gs0_in, ffi::ResultBuffer<D> gcoef) {
  using T = ffi::NativeType<D>;
  Adjoint<T> a{};
  ffi::Error error = read<D>(Args<D>{pos, nbr, xi, len, vlam, vol, r0, mask, intact, hist, s0, coef, step},
                             absolute != 0, first_break, a);
  if (error.failure()) return error;
  if (gf.element_count() != 3 * a.n) return ffi::Error::InvalidArgument("bond adjoint: f's cotangent must be [3, N]");
  a.gf = gf.typed_data(), a.ghist = ghist.typed_data(), a.gs0 = gs0.typed_data();
  a.frozen = frozen != 0;
  a.ghist_in = ghist_in->typed_data();
  RowFn<Adjoint<T>> fn = pick<Adjoint<T>, AdjointFn, T>(absolute != 0, mode, contact != 0, history != 0);
  const int64_t n = a.n, width = 4 * n + 6;
  std::vector<T> sums(kRanges * width, T(0));
  run_tasks(pool, kRanges, [&](int64_t r) {
    T* mine = sums.data() + r * width;
    Sums<T> out{mine, mine + 3 * n, mine + 4 * n};
    fn(a, r * n / kRanges, (r + 1) * n / kRanges, &out);
  });
  T *gp = gpos->typed_data(), *gk = gcoef->typed_data();
  T* gs = history ? gs0_in->typed_data() : nullptr;
  for (int64_t x = 0; x < 3 * n; ++x) gp[x] = 0;
  for (int64_t x = 0; x < n && gs; ++x) gs[x] = 0;
  for (int64_t x = 0; x < 6; ++x) gk[x] = 0;
  for (int64_t r = 0; r < kRanges; ++r) {  // in range order
    const T* mine = sums.data() + r * width;
    for (int64_t x = 0; x < 3 * n; ++x) gp[x] += mine[x];
    for (int64_t x = 0; x < n && gs; ++x) gs[x] += mine[3 * n + x];
    for (int64_t x = 0; x < 6; ++x) gk[x] += mine[4 * n + x];
  }
  if (!history) gs0_in->typed_data()[0] = 0;
  if (mode != kSmooth) ghist_in->typed_data()[0] = 0;
  return ffi::Error::Success();
}

// The attributes both derivative kernels take, after their arguments.
template <typename B>
auto with_attributes(B&& binding) {
  return std::move(binding)
      .template Attr<int64_t>("absolute")
      .template Attr<int64_t>("mode")
      .template Attr<int64_t>("contact")
      .template Attr<int64_t>("history")
      .template Attr<int64_t>("first_break")
      .template Attr<int64_t>("frozen");
}

template <ffi::DataType D>
auto tangent_binding() {
  auto args = bind_args<D>()
                  .template Arg<ffi::Buffer<D>>()   // tpos
                  .template Arg<ffi::Buffer<D>>()   // thist
                  .template Arg<ffi::Buffer<D>>()   // ts0
                  .template Arg<ffi::Buffer<D>>();  // tcoef
  return with_attributes(std::move(args))
      .template Ret<ffi::Buffer<D>>()
      .template Ret<ffi::Buffer<D>>()
      .template Ret<ffi::Buffer<D>>();
}

template <ffi::DataType D>
auto adjoint_binding() {
  auto args = bind_args<D>()
                  .template Arg<ffi::Buffer<D>>()   // gf
                  .template Arg<ffi::Buffer<D>>()   // ghist
                  .template Arg<ffi::Buffer<D>>();  // gs0
  return with_attributes(std::move(args))
      .template Ret<ffi::Buffer<D>>()
      .template Ret<ffi::Buffer<D>>()
      .template Ret<ffi::Buffer<D>>()
      .template Ret<ffi::Buffer<D>>();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(PdjaxBondTangentF64, tangent<ffi::F64>, tangent_binding<ffi::F64>());
XLA_FFI_DEFINE_HANDLER_SYMBOL(PdjaxBondTangentF32, tangent<ffi::F32>, tangent_binding<ffi::F32>());
XLA_FFI_DEFINE_HANDLER_SYMBOL(PdjaxBondAdjointF64, adjoint<ffi::F64>, adjoint_binding<ffi::F64>());
XLA_FFI_DEFINE_HANDLER_SYMBOL(PdjaxBondAdjointF32, adjoint<ffi::F32>, adjoint_binding<ffi::F32>());
