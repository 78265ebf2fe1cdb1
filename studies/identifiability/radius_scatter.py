"""How reproducible is one run's perforation radius?  The noise floor of any calibration against it.

Fracture at alpha = 0.25 is chaotic: a 1e-9 m/s perturbation of the initial velocities (10 orders of
magnitude below the impact speed) changes which bonds break at the rim.  This runs the sharp model on
plate-impact at s00 = 0.00627, alpha = 0.25 at 200, 300 and 400 m/s, unperturbed and with ``--seeds``
jittered initial velocities, float64, `hole_steps` at 200 m/s, and prints the radii, their spread, and
the sensitivity of the mean to s00 and alpha over the same runs at s00 * (1 +- 0.05) and alpha +- 0.05.

    python studies/identifiability/radius_scatter.py --seeds 4
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

import pdjax
from pdjax.forward import hole_steps, make_forward
from pdjax.smooth_metrics import Temperatures

pdjax.enable_x64()  # float64 runs need 64-bit JAX, which importing pdjax leaves off

SPEEDS = (200.0, 300.0, 400.0)


def radii(fwd, theta, v0s):
    """[len(v0s), len(SPEEDS)] sharp radii: every jitter and speed in one compiled lax.map."""
    def one(v0):
        f = dataclasses.replace(fwd, v0=v0)
        return f.map({"speed": jnp.asarray(SPEEDS)}, theta, vectorize=False).perforation_radius
    return np.asarray(jax.jit(lambda vs: jax.lax.map(one, vs))(v0s))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--jitter", type=float, default=1e-9, help="m/s, standard deviation per component")
    ap.add_argument("--reduced", action="store_true")
    ap.add_argument("--points", default="all", choices=["all", "truth"],
                    help="truth: only the scatter at the reference point (5x cheaper)")
    args = ap.parse_args(argv)
    over = ["target.radius=0.006", "clamp.0.radius=0.005"] if args.reduced else []
    sim = pdjax.setup(pdjax.load_scene("plate-impact", over + ["material.alpha=0.25"]))
    steps = hole_steps(sim.scene, min(SPEEDS))
    fwd = make_forward(sim, steps=steps, damage="sharp", temperatures=Temperatures(0.0, 0.0, 0.0))
    fwd = fwd.sized_for([{"speed": v, "s00": s, "alpha": a} for v in SPEEDS for s, a in
                         ((0.00627 * 0.95, 0.3), (0.00627 * 1.05, 0.2))])
    rng = np.random.default_rng(0)
    free = np.asarray(fwd.model.free)[None, :]
    v0s = [np.zeros((3, fwd.model.n))] + [args.jitter * rng.standard_normal((3, fwd.model.n)) * free
                                          for _ in range(args.seeds)]
    v0s = jnp.asarray(np.stack(v0s))
    print(f"sharp model, plate-impact{' (reduced)' if args.reduced else ''}, float64, {steps} steps, "
          f"{args.seeds} jitters of {args.jitter:g} m/s; radii in mm")
    rows = {}
    for label, theta in (("s00 0.00627, alpha 0.25", {"s00": 0.00627, "alpha": 0.25}),
                         ("s00 x 0.95", {"s00": 0.00627 * 0.95, "alpha": 0.25}),
                         ("s00 x 1.05", {"s00": 0.00627 * 1.05, "alpha": 0.25}),
                         ("alpha 0.20", {"s00": 0.00627, "alpha": 0.20}),
                         ("alpha 0.30", {"s00": 0.00627, "alpha": 0.30}))[:1 if args.points == "truth" else None]:
        t0 = time.perf_counter()
        r = 1e3 * radii(fwd, theta, v0s)
        rows[label] = r
        print(f"| {label} | " + " | ".join(f"{r[0, k]:.4f}, mean {r.mean(0)[k]:.4f} +- {r.std(0, ddof=1)[k]:.4f}"
                                          for k in range(len(SPEEDS))) + f" | {time.perf_counter() - t0:.0f} s |",
              flush=True)
    m = {k: v.mean(0) for k, v in rows.items()}
    sd = rows["s00 0.00627, alpha 0.25"].std(0, ddof=1)
    if args.points == "truth":
        print("scatter (mm): " + ", ".join(f"{v:g} m/s {sd[k]:.4f}" for k, v in enumerate(SPEEDS)))
        return
    ds = (m["s00 x 1.05"] - m["s00 x 0.95"]) / 0.10  # mm per unit relative change
    da = (m["alpha 0.30"] - m["alpha 0.20"]) / 0.10  # mm per unit alpha
    for k, v in enumerate(SPEEDS):
        print(f"{v:g} m/s: scatter {sd[k]:.4f} mm; s00 dr/ds00 {ds[k]:+.3f} mm, dr/dalpha {da[k]:+.3f} mm; "
              f"one scatter = {100 * sd[k] / max(abs(ds[k]), 1e-12):.1f} % of s00 or {sd[k] / max(abs(da[k]), 1e-12):.3f} in alpha")


if __name__ == "__main__":
    main()
