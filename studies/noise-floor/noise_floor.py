"""How precisely can three perforation radii pin s00 and alpha?  The roughness of the radius near the truth.

The twin experiment's targets are single runs of the sharp model.  Its perforation radius counts open
lattice columns, which open in symmetric groups (8 columns on this lattice), and which rim fragments stay
attached is decided by fracture at the rim; so near a point the radius is a trend plus a rough part that
changes with every 1 % of s00.  This runs the sharp model at s00 = 0.00627 x (0.90 ... 1.10), alpha 0.25,
and at alpha = 0.21 ... 0.29, s00 = 0.00627 (17 points, three speeds, one compiled call), fits a plane
r = c + b_s ln(s00) + b_a alpha per speed, and reports the scatter about it and what it implies: the
Gauss-Newton covariance sigma^2 (B^T B)^-1 of (ln s00, alpha) with sigma the scatter, the precision that
any estimator fitting these three radii can have (the truth's own radii carry the same scatter).

    python studies/noise-floor/noise_floor.py              # plate-impact, 6285 nodes, float64: 377 s of runs
                                                           # alone (906 s beside a test run), ~17 min with sizing
    python studies/noise-floor/noise_floor.py --reduced    # the smaller plate of twin_calibration.py --reduced
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

import pdjax
from inverse.twin import sharp_forward
from pdjax.forward import hole_steps

pdjax.enable_x64()  # float64 runs need 64-bit JAX, which importing pdjax leaves off

SPEEDS = (200.0, 300.0, 400.0)
S00, ALPHA = 0.00627, 0.25
FACTORS = (0.90, 0.94, 0.96, 0.98, 0.99, 1.0, 1.01, 1.02, 1.04, 1.06, 1.10)
ALPHAS = (0.21, 0.23, 0.24, 0.26, 0.27, 0.29)


def points():
    return [(S00 * f, ALPHA) for f in FACTORS] + [(S00, a) for a in ALPHAS]


def sharp_radii(overrides, pts):
    """[len(pts), 3] sharp perforation radii (m) after `hole_steps` at 200 m/s, one lax.map."""
    steps = hole_steps(pdjax.load_scene("plate-impact", overrides), min(SPEEDS))
    fwd = sharp_forward(overrides, steps).sized_for([{"speed": v, "s00": s, "alpha": a} for v in SPEEDS for s, a in pts])

    def one(sa):
        return fwd.map({"speed": jnp.asarray(SPEEDS)}, {"s00": sa[0], "alpha": sa[1]}, vectorize=False)

    out = jax.jit(lambda p: jax.lax.map(one, p))(jnp.asarray(pts))
    fwd.check(out)
    return np.asarray(out.perforation_radius), steps


def floor(pts, r):
    """Plane fit per speed; returns slopes B [3, 2] (m per unit ln s00, per unit alpha), scatter [3] (m),
    residual of the point (S00, ALPHA) [3] and the implied covariance of (ln s00, alpha)."""
    pts = np.asarray(pts)
    X = np.c_[np.ones(len(pts)), np.log(pts[:, 0] / S00), pts[:, 1] - ALPHA]
    coef, *_ = np.linalg.lstsq(X, r, rcond=None)
    e = r - X @ coef
    scatter = np.sqrt(np.sum(e ** 2, axis=0) / (len(pts) - 3))
    B = coef[1:].T
    W = B / scatter[:, None]
    cov = np.linalg.inv(W.T @ W)
    i0 = int(np.argmin(np.abs(pts[:, 0] - S00) + np.abs(pts[:, 1] - ALPHA)))
    return B, scatter, e[i0], cov


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reduced", action="store_true", help="target.radius 6 mm, clamped beyond 5 mm")
    args = ap.parse_args(argv)
    over = ["target.radius=0.006", "clamp.0.radius=0.005"] if args.reduced else []
    pts = points()
    t0 = time.perf_counter()
    r, steps = sharp_radii(over, pts)
    wall = time.perf_counter() - t0
    print(f"sharp model, plate-impact{' (reduced)' if args.reduced else ''}, float64, {steps} steps, "
          f"{len(pts)} points x {len(SPEEDS)} speeds in {wall:.1f} s; radii in mm")
    print("| s00 | alpha | " + " | ".join(f"{v:g} m/s" for v in SPEEDS) + " |")
    print("|---|---|" + "---|" * len(SPEEDS))
    for (s, a), row in zip(pts, r):
        print(f"| {s:.6f} (x {s / S00:.2f}) | {a:.2f} | " + " | ".join(f"{1e3 * x:.4f}" for x in row) + " |")
    B, scatter, e0, cov = floor(pts, r)
    for k, v in enumerate(SPEEDS):
        print(f"{v:g} m/s: dr/d ln s00 {1e3 * B[k, 0]:+.3f} mm, dr/d alpha {1e3 * B[k, 1]:+.3f} mm, scatter about "
              f"the plane {1e3 * scatter[k]:.4f} mm, the truth's radius {1e3 * e0[k]:+.4f} mm off it")
    sd = np.sqrt(np.diag(cov))
    print(f"implied 1-sigma precision of three radii: s00 {100 * sd[0]:.1f} %, alpha {sd[1]:.3f} "
          f"(correlation {cov[0, 1] / (sd[0] * sd[1]):+.2f})")
    return r, B, scatter, cov


if __name__ == "__main__":
    main()
