"""How the perforation radius grows over a run, and what each residual horizon would read (issue 11).

    python studies/settled-holes/hole_growth.py  # plate-impact, 200/300/400 m/s, alpha 0.25 and 0
    python studies/settled-holes/hole_growth.py --speeds 200 --alphas 0.25 --every 25 --cap 800

The sharp model (LAMMPS semantics, float64) runs through `Forward.settle` to the cap with the radius
(`pdjax.metrics`) read every ``--every`` steps.  Printed per case: the radius at every check, then the
radius that each horizon reads: `hole_steps` (the old calibration horizon: the sphere has cleared the
plate, margin 1.25), the stop of ``residual_steps = "settled"`` (the radius held for two 50-step
checks), and the cap (``"end"``, the default), with the last step at which the radius changed.
"""

from __future__ import annotations

import argparse
import sys
import time

import pdjax
from pdjax.forward import SETTLE_EVERY, SETTLE_WINDOW, hole_steps, make_forward, settled_at
from pdjax.smooth_metrics import Temperatures

pdjax.enable_x64()  # float64 runs need 64-bit JAX, which importing pdjax leaves off


def radius_at(steps: list[int], radii: list[float], step: int) -> float:
    """The radius at the last check at or before ``step``."""
    return radii[max(i for i, s in enumerate(steps) if s <= step)]


def settled_stop(steps: list[int], radii: list[float], earliest: int, every: int) -> int | None:
    """Where ``residual_steps = "settled"`` would stop: `pdjax.forward.settled_at` (the rule of
    `Forward.settle`) on the checks every SETTLE_EVERY steps among these every ``every`` steps."""
    stride = SETTLE_EVERY // every
    sub = [(s, r) for i, (s, r) in enumerate(zip(steps, radii)) if (i + 1) % stride == 0]
    at = settled_at([s for s, _ in sub], [r for _, r in sub], SETTLE_WINDOW, earliest)
    return None if at is None else at + SETTLE_WINDOW * SETTLE_EVERY


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="plate-impact")
    ap.add_argument("--set", action="append", default=[], dest="sets")
    ap.add_argument("--speeds", type=float, nargs="+", default=[200.0, 300.0, 400.0])
    ap.add_argument("--alphas", type=float, nargs="+", default=[0.25, 0.0])
    ap.add_argument("--every", type=int, default=25, help="steps between radius checks (divides 50)")
    ap.add_argument("--cap", type=int, default=None, help="last step (default the scene's run.steps)")
    args = ap.parse_args()
    if SETTLE_EVERY % args.every:
        raise SystemExit(f"--every {args.every}: must divide {SETTLE_EVERY}")
    for alpha in args.alphas:
        sim = pdjax.setup(pdjax.load_scene(args.scene, args.sets + [f"material.alpha={alpha}"]))
        cap = args.cap or sim.scene.run.steps
        fwd = make_forward(sim, steps=cap, damage="sharp", alpha=True, temperatures=Temperatures(0.0, 0.0, 0.0))
        for v in args.speeds:
            t0 = time.perf_counter()
            run = fwd.settle([{"speed": v}], every=args.every, window=10**6, cap=cap)[1].runs[0]
            steps, radii = run.steps, run.radii
            print(f"{args.scene} alpha {alpha:g} {v:g} m/s, radius (mm) every {args.every} steps "
                  f"[{time.perf_counter() - t0:.0f} s]: " + " ".join(f"{s}:{1e3 * r:.3f}" for s, r in zip(steps, radii)))
            old = hole_steps(sim.scene, v)
            stop = settled_stop(steps, radii, hole_steps(sim.scene, v, margin=1.0), args.every)
            changed = max((s for s, a, b in zip(steps[1:], radii, radii[1:]) if a != b), default=0)
            settled = f"{1e3 * radius_at(steps, radii, stop):.3f} mm at {stop}" if stop else "none before the cap"
            print(f"  hole_steps {old}: {1e3 * radius_at(steps, radii, old):.3f} mm; settled: {settled}; "
                  f"end {cap}: {1e3 * radii[-1]:.3f} mm; last change at step {changed}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
