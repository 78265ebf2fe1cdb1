"""Twin experiment: recover s00 and alpha from perforation radii that the *sharp* model made.

Targets: the sharp model (LAMMPS semantics) on the plate-impact scene at s00 = 0.00627, alpha = 0.25,
speeds 200, 300 and 400 m/s, its sharp perforation radius after the steps the slowest indenter needs
to clear the plate (`pdjax.forward.hole_steps`).  The calibration starts 30 % away from both values,
with Levenberg-Marquardt; the Jacobian comes from the smooth model (width w, frozen gradient, forward
mode) and the residuals from the sharp model (``--residuals sharp``, default: the model that is fitted
is the LAMMPS one) or from the smooth model itself (``--residuals smooth``).

    python studies/twin-experiment/twin_calibration.py                     # full plate, 6285 nodes, float64
    python studies/twin-experiment/twin_calibration.py --reduced           # the CI test's plate
    python studies/twin-experiment/twin_calibration.py --start 1.3,0.7     # s00 * 1.3, alpha * 0.7

Prints the targets, one line per iteration, the recovered values, their errors, iterations and wall
time (targets excluded and included).
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp

import inverse
import pdjax
from inverse.report import plot_history, summary
from inverse.twin import sharp_forward
from pdjax.forward import hole_steps, make_forward

pdjax.enable_x64()  # float64 runs need 64-bit JAX, which importing pdjax leaves off

TRUTH = {"s00": 0.00627, "alpha": 0.25}
SPEEDS = (200.0, 300.0, 400.0)
REDUCED = ["target.radius=0.006", "clamp.0.radius=0.005"]


def sharp_radii(scene_overrides: list[str], steps: int, speeds=SPEEDS,
                truth=TRUTH) -> tuple[list[float], list[float]]:
    """Perforation radii and back-face deflections (m) of the sharp model (what LAMMPS computes) at ``truth``
    and ``speeds``, one compiled call."""
    fwd = sharp_forward(scene_overrides, steps)
    fwd = fwd.sized_for([{"speed": v, **truth} for v in speeds])
    out = fwd.check(jax.jit(lambda v: fwd.map({"speed": v}, truth))(jnp.asarray(speeds)))
    return [float(r) for r in out.perforation_radius], [float(d) for d in out.back_face_deflection]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reduced", action="store_true", help="the CI test's smaller plate")
    ap.add_argument("--width", type=float, default=0.1, help="smooth damage width w")
    ap.add_argument("--start", default="0.7,1.3", help="start factors for s00,alpha (default 0.7,1.3)")
    ap.add_argument("--max-iter", type=int, default=15)
    ap.add_argument("--gradient", default="frozen", choices=["frozen", "full"])
    ap.add_argument("--residuals", default="sharp", choices=["sharp", "smooth"])
    ap.add_argument("--jacobian-every", type=int, default=0,
                    help="differentiate the smooth model every k-th iteration (0, default: only at the start; "
                         "a fitted trend in between)")
    ap.add_argument("--roughness", type=float, default=0.1,
                    help="scale (log s00, logit alpha) below which the sharp radius is rough (default 0.1: "
                         "its jumps, ~0.1 mm, outweigh the trend over shorter steps, studies/noise-floor/noise_floor.py)")
    ap.add_argument("--min-step", type=float, default=0.1,
                    help="floor of Levenberg-Marquardt's trust radius (the same roughness scale)")
    ap.add_argument("--sigma", type=float, default=None,
                    help="radius uncertainty (mm) of every target; default one lattice column")
    ap.add_argument("--plot", default=None, help="PNG of the history")
    ap.add_argument("--history", default=None, help="JSON of the result and its history (Result.save), which "
                    "baseline_vs_gradient.py --gradient-history reads")
    args = ap.parse_args(argv)
    over = REDUCED if args.reduced else []
    scene = pdjax.load_scene("plate-impact", over)
    steps = hole_steps(scene, min(SPEEDS))
    t0 = time.perf_counter()
    radii, _ = sharp_radii(over, steps)
    t_targets = time.perf_counter() - t0
    print(f"plate-impact{' (reduced)' if args.reduced else ''}, float64, {steps} steps; sharp targets at "
          f"s00 = {TRUTH['s00']}, alpha = {TRUTH['alpha']}: " +
          ", ".join(f"{v:g} m/s -> {r * 1e3:.4f} mm" for v, r in zip(SPEEDS, radii)) + f"  ({t_targets:.1f} s)")
    sig = None if args.sigma is None else 1e-3 * args.sigma
    targets = [inverse.Target({"speed": v}, perforation_radius=r, radius_sigma=sig, label=f"{v:g} m/s")
               for v, r in zip(SPEEDS, radii)]
    sim = pdjax.setup(pdjax.load_scene("plate-impact", over + ["damage.model=smooth", f"damage.width={args.width}"]))
    fwd = make_forward(sim, steps=steps, alpha=True, gradient=args.gradient)
    fs, fa = (float(x) for x in args.start.split(","))
    init = {"s00": TRUTH["s00"] * fs, "alpha": TRUTH["alpha"] * fa}
    ref = sharp_forward(over, steps) if args.residuals == "sharp" else None
    print(f"Jacobian: smooth model w = {args.width}, {args.gradient} gradient; residuals: {args.residuals} model; "
          f"start s00 = {init['s00']:.6g}, alpha = {init['alpha']:.4g}")

    def progress(h):
        print(f"  iter {h.iteration:2d}  loss {h.loss:10.4g}  s00 {h.params['s00']:.6g}  alpha {h.params['alpha']:.5f}"
              f"  radii {' '.join(f'{p * 1e3:.4f}' for p in h.predictions)} mm  {h.wall_s:5.1f} s"
              + ("" if h.improved else "  (rejected)") + (f"  [{h.note}]" if h.note else ""), flush=True)

    res = inverse.calibrate(fwd, targets, init, inverse.levenberg_marquardt(min_step=args.min_step),
                            max_iter=args.max_iter, callback=progress, reference=ref,
                            jacobian_every=args.jacobian_every, roughness=args.roughness)
    print(summary(res, TRUTH))
    es = abs(res.params["s00"] / TRUTH["s00"] - 1)
    ea = abs(res.params["alpha"] - TRUTH["alpha"])
    print(f"recovered s00 = {res.params['s00']:.6g} (error {100 * es:.2f} %, goal < 2 %), alpha = "
          f"{res.params['alpha']:.4f} (error {ea:.4f}, goal < 0.02); {res.iterations} iterations, "
          f"calibration {res.wall_s:.1f} s, with targets {res.wall_s + t_targets:.1f} s")
    if args.plot:
        print(f"plot: {plot_history(res, args.plot, TRUTH)}")
    if args.history:
        res.settings.update(truth=TRUTH, start=init, reduced=args.reduced)
        print(f"history: {res.save(args.history)}")
    return res


if __name__ == "__main__":
    main()
