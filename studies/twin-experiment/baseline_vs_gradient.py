"""Parameter error against wall time: gradient calibration against a derivative-free baseline.

Same twin targets as twin_calibration.py (sharp radii at s00 = 0.00627, alpha = 0.25,
200/300/400 m/s, plate-impact, float64), same start 30 % away, same loss (weighted squared radius
residuals of the sharp model):
- gradient: `inverse.calibrate`, Levenberg-Marquardt, Jacobian of the smooth model (frozen gradient,
  jacfwd) at the start and a trend fitted through the points seen after it (``--jacobian-every 0``, default; 1: jacfwd at every
  iteration), residuals of the sharp model;
- baseline: Nelder-Mead on the sharp model in the same unconstrained coordinates (log s00, logit alpha),
  initial simplex steps of 0.1; each evaluation is one compiled call over the three targets.
Prints one table (cumulative wall time, loss, and the errors of the best point so far, per evaluation or
iteration) and saves a plot.  Wall times include compilation for both methods (what a user waits for),
not the targets' own runs.

    python studies/twin-experiment/baseline_vs_gradient.py --evals 30 --iters 12
    python studies/twin-experiment/baseline_vs_gradient.py --reduced --evals 6 --iters 2      # smoke test
"""

from __future__ import annotations

import argparse
import json
import math
import time

import jax.numpy as jnp
import numpy as np

import inverse
import pdjax
from inverse import transforms
from inverse.twin import sharp_forward
from pdjax.forward import hole_steps, make_forward
from twin_calibration import REDUCED, SPEEDS, TRUTH, sharp_radii

pdjax.enable_x64()  # float64 runs need 64-bit JAX, which importing pdjax leaves off


def nelder_mead(f, x0, step=0.1, max_evals=40, callback=None):
    """Minimise f from x0 (standard coefficients 1, 2, 0.5, 0.5) with at most ``max_evals`` evaluations;
    callback(x, fx) after every one (that is where the caller keeps the best point)."""
    n = len(x0)
    pts = [np.asarray(x0, float)] + [np.asarray(x0, float) + step * np.eye(n)[i] for i in range(n)]
    evals = 0

    class Budget(Exception):
        pass

    def ev(x):
        nonlocal evals
        if evals >= max_evals:
            raise Budget
        evals += 1
        v = f(x)
        if callback:
            callback(x, v)
        return v

    try:
        vals = [ev(p) for p in pts]
        _iterate(ev, pts, vals, n)
    except Budget:  # the budget is a hard limit, even inside a shrink
        pass


def _iterate(ev, pts, vals, n):
    while True:
        order = np.argsort(vals)
        pts, vals = [pts[i] for i in order], [vals[i] for i in order]
        c = np.mean(pts[:-1], axis=0)
        xr = c + (c - pts[-1])
        fr = ev(xr)
        if fr < vals[0]:
            xe = c + 2 * (c - pts[-1])
            fe = ev(xe)
            pts[-1], vals[-1] = (xe, fe) if fe < fr else (xr, fr)
        elif fr < vals[-2]:
            pts[-1], vals[-1] = xr, fr
        else:
            xc = c + 0.5 * (pts[-1] - c) if fr >= vals[-1] else c + 0.5 * (xr - c)
            fc = ev(xc)
            if fc < min(fr, vals[-1]):
                pts[-1], vals[-1] = xc, fc
            else:
                for i in range(1, n + 1):
                    pts[i] = pts[0] + 0.5 * (pts[i] - pts[0])
                    vals[i] = ev(pts[i])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reduced", action="store_true")
    ap.add_argument("--evals", type=int, default=40, help="Nelder-Mead evaluations")
    ap.add_argument("--iters", type=int, default=10, help="Levenberg-Marquardt iterations")
    ap.add_argument("--jacobian-every", type=int, default=0)
    ap.add_argument("--roughness", type=float, default=0.1)
    ap.add_argument("--sigma", type=float, default=0.12, help="radius uncertainty (mm) of every target, as in "
                    "twin_calibration.py --sigma")
    ap.add_argument("--gradient-history", default=None,
                    help="take the gradient calibration from this JSON (twin_calibration.py --history, same "
                         "targets and start) instead of running it again")
    ap.add_argument("--plot", default="baseline_vs_gradient.png")
    args = ap.parse_args(argv)
    over = REDUCED if args.reduced else []
    scene = pdjax.load_scene("plate-impact", over)
    steps = hole_steps(scene, min(SPEEDS))
    radii, _ = sharp_radii(over, steps)
    targets = [inverse.Target({"speed": v}, perforation_radius=r, radius_sigma=1e-3 * args.sigma)
               for v, r in zip(SPEEDS, radii)]
    init = {"s00": TRUTH["s00"] * 0.7, "alpha": TRUTH["alpha"] * 1.3}
    names = sorted(init)
    bnd = transforms.bounds_for(names)
    err = lambda th: (100 * abs(th["s00"] / TRUTH["s00"] - 1), abs(th["alpha"] - TRUTH["alpha"]))

    # baseline: the sharp model's loss, one compiled call per evaluation
    sharp = sharp_forward(over, steps).sized_for([{"speed": v, **init} for v in SPEEDS] +
                                                 [{"speed": v, **TRUTH} for v in SPEEDS])
    obj = inverse.Objective(sharp, targets, names, bnd)
    meas = np.array([row[2] for row in obj.rows])
    z0 = np.array([float(transforms.to_unconstrained(init, bnd)[n]) for n in names])
    phys = lambda x: {n: float(v) for n, v in transforms.to_physical(dict(zip(names, map(jnp.asarray, x))), bnd).items()}
    rows_nm, best = [], [math.inf, None]
    t0 = time.perf_counter()

    def loss(x):  # the calibration's own residuals, without the derivative run
        r = np.asarray(obj.evaluate(dict(zip(names, map(jnp.asarray, x))), jacobian=False).residuals)
        return 0.5 * float(r @ r)

    def seen(x, v):
        if v < best[0]:
            best[:] = [v, phys(x)]
        rows_nm.append((time.perf_counter() - t0, v, *err(best[1])))

    nelder_mead(loss, z0, 0.1, args.evals, callback=seen)

    # gradient calibration
    if args.gradient_history:
        saved = json.loads(open(args.gradient_history).read())
        history = [inverse.Iteration(**h) for h in saved["history"]]
        t_setup = saved["wall_s"] - sum(h.wall_s for h in history)
        # the saved run's loss used its own sigmas: rescale to this script's (a common factor per row)
        scale = [(row[3] / s["sigma"]) ** 2 for row, s in zip(obj.rows, saved["rows"])]
        if len(set(round(x, 12) for x in scale)) > 1 or not np.allclose([r["measured"] for r in saved["rows"]],
                                                                        meas, rtol=1e-12, atol=0):
            raise SystemExit(f"{args.gradient_history}: other targets or non-uniform sigmas than this run")
    else:
        sim = pdjax.setup(pdjax.load_scene("plate-impact", over + ["damage.model=smooth", "damage.width=0.1"]))
        smooth = make_forward(sim, steps=steps, alpha=True, gradient="frozen")
        t1 = time.perf_counter()
        res = inverse.calibrate(smooth, targets, init, inverse.levenberg_marquardt(min_step=args.roughness),
                                max_iter=args.iters, reference=sharp,
                                jacobian_every=args.jacobian_every, roughness=args.roughness)
        history, scale = res.history, [1.0]
        t_setup = time.perf_counter() - t1 - sum(h.wall_s for h in history)  # objective build, contact sizing
    rows_lm, t, bl = [], t_setup, (math.inf, None)
    for h in history:
        t += h.wall_s
        bl = (h.loss, h.params) if h.loss < bl[0] else bl
        rows_lm.append((t, h.loss * scale[0], *err(bl[1])))
    print(f"plate-impact{' (reduced)' if args.reduced else ''}, float64, {steps} steps; start {init}; "
          f"wall times include compilation; gradient setup (contact sizing) {t_setup:.1f} s counted; "
          f"Jacobian every {args.jacobian_every or 'start only'}")
    _table(rows_nm, rows_lm)
    _plot(args.plot, rows_nm, rows_lm)
    print(f"plot: {args.plot}")


def _table(nm, lm):
    """The table of both methods' (wall s, loss, s00 error %, alpha error) rows, then one line each."""
    print("| method | evaluation | wall s | loss | s00 error % | alpha error |")
    print("|---|---|---|---|---|---|")
    for k, (t, v, es, ea) in enumerate(nm):
        print(f"| Nelder-Mead (sharp) | {k} | {t:.1f} | {v:.4g} | {es:.2f} | {ea:.4f} |")
    for k, (t, v, es, ea) in enumerate(lm):
        print(f"| Levenberg-Marquardt (smooth Jacobian) | {k} | {t:.1f} | {v:.4g} | {es:.2f} | {ea:.4f} |")
    for name, rows in (("Nelder-Mead", nm), ("Levenberg-Marquardt", lm)):
        t, _, es, ea = rows[-1]
        print(f"{name}: {len(rows)} evaluations, {t:.1f} s, best loss {min(r[1] for r in rows):.4g}, "
              f"s00 error {es:.2f} %, alpha error {ea:.4f}")


def _plot(path, nm, lm):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for rows, label in ((nm, "Nelder-Mead, sharp model"), (lm, "Levenberg-Marquardt, smooth Jacobian")):
        a = np.array(rows)
        for ax, col, name in zip(axes, (1, 2, 3), ("loss", "s00 error (%)", "alpha error")):
            ax.semilogy(a[:, 0], np.maximum(np.minimum.accumulate(a[:, col]) if col == 1 else a[:, col], 1e-6),
                        "o-", label=label, ms=3)  # best point so far
            ax.set(xlabel="wall time (s)", ylabel=name)
    axes[1].axhline(2.0, color="k", ls="--", lw=1)
    axes[2].axhline(0.02, color="k", ls="--", lw=1)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    main()
