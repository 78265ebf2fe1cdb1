"""Parameter error against wall time: gradient calibration against a derivative-free baseline.

Same twin targets as benchmarks/twin_calibration.py (sharp radii at s00 = 0.00627, alpha = 0.25,
200/300/400 m/s, plate-impact, float64), same start 30 % away, same loss (weighted squared radius
residuals of the sharp model):
- gradient: `inverse.calibrate`, Levenberg-Marquardt, Jacobian of the smooth model (frozen gradient,
  jacfwd), residuals of the sharp model;
- baseline: Nelder-Mead on the sharp model in the same unconstrained coordinates (log s00, logit alpha),
  initial simplex steps of 0.1; each evaluation is one compiled call over the three targets.
Prints one table (cumulative wall time, loss, s00 error %, alpha error per evaluation or iteration) and
saves a plot.  Wall times exclude compilation (both methods are warmed up on the first point).

    python benchmarks/baseline_vs_gradient.py --evals 40 --iters 10
    python benchmarks/baseline_vs_gradient.py --reduced --evals 6 --iters 2      # smoke test
"""

from __future__ import annotations

import argparse
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

import inverse
import pdjax
from inverse import transforms
from pdjax.forward import hole_steps, make_forward
from twin_calibration import REDUCED, SPEEDS, TRUTH, sharp_forward, sharp_radii


def nelder_mead(f, x0, step=0.1, max_evals=40, callback=None):
    """Minimise f from x0 (standard coefficients 1, 2, 0.5, 0.5); callback(x, fx) after every evaluation."""
    n = len(x0)
    pts = [np.asarray(x0, float)] + [np.asarray(x0, float) + step * np.eye(n)[i] for i in range(n)]
    vals = []
    evals = 0

    def ev(x):
        nonlocal evals
        evals += 1
        v = f(x)
        if callback:
            callback(x, v)
        return v

    vals = [ev(p) for p in pts]
    while evals < max_evals:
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
    i = int(np.argmin(vals))
    return pts[i], vals[i]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reduced", action="store_true")
    ap.add_argument("--evals", type=int, default=40, help="Nelder-Mead evaluations")
    ap.add_argument("--iters", type=int, default=10, help="Levenberg-Marquardt iterations")
    ap.add_argument("--plot", default="baseline_vs_gradient.png")
    args = ap.parse_args(argv)
    over = REDUCED if args.reduced else []
    scene = pdjax.load_scene("plate-impact", over)
    steps = hole_steps(scene, min(SPEEDS))
    radii, _ = sharp_radii(over, steps)
    targets = [inverse.Target({"speed": v}, perforation_radius=r) for v, r in zip(SPEEDS, radii)]
    init = {"s00": TRUTH["s00"] * 0.7, "alpha": TRUTH["alpha"] * 1.3}
    names = sorted(init)
    bnd = transforms.bounds_for(names)
    err = lambda th: (100 * abs(th["s00"] / TRUTH["s00"] - 1), abs(th["alpha"] - TRUTH["alpha"]))

    # baseline: the sharp model's loss, one compiled call per evaluation
    sharp = sharp_forward(over, steps).sized_for([{"speed": v, **init} for v in SPEEDS] +
                                                 [{"speed": v, **TRUTH} for v in SPEEDS])
    obj = inverse.Objective(sharp, targets, names, bnd)
    sig = np.array([row[3] for row in obj.rows])
    meas = np.array([row[2] for row in obj.rows])
    batch = {"speed": jnp.asarray(SPEEDS)}
    radius = jax.jit(lambda th: sharp.map(batch, th).perforation_radius)
    z0 = np.array([float(transforms.to_unconstrained(init, bnd)[n]) for n in names])
    phys = lambda x: {n: float(v) for n, v in transforms.to_physical(dict(zip(names, map(jnp.asarray, x))), bnd).items()}
    radius(phys(z0)).block_until_ready()  # compile
    rows_nm = []
    t0 = time.perf_counter()

    def loss(x):
        r = np.asarray(radius(phys(x)))
        return 0.5 * float(np.sum(((r - meas) / sig) ** 2))

    nelder_mead(loss, z0, 0.1, args.evals,
                callback=lambda x, v: rows_nm.append((time.perf_counter() - t0, v, *err(phys(x)))))

    # gradient calibration
    sim = pdjax.setup(pdjax.load_scene("plate-impact", over + ["damage.model=smooth", "damage.width=0.1"]))
    smooth = make_forward(sim, steps=steps, alpha=True, gradient="frozen")
    res = inverse.calibrate(smooth, targets, init, max_iter=args.iters, reference=sharp)
    t_first = res.history[0].wall_s  # includes compilation: count from the end of the first evaluation
    rows_lm, t = [], 0.0
    for h in res.history:
        t += h.wall_s if h.iteration else 0.0
        rows_lm.append((t, h.loss, *err(h.params)))
    print(f"plate-impact{' (reduced)' if args.reduced else ''}, float64, {steps} steps; start {init}; "
          f"gradient first evaluation (with compilation) {t_first:.1f} s not counted")
    print("| method | evaluation | wall s | loss | s00 error % | alpha error |")
    print("|---|---|---|---|---|---|")
    best = math.inf
    for k, (t, v, es, ea) in enumerate(rows_nm):
        best = min(best, v)
        print(f"| Nelder-Mead (sharp) | {k} | {t:.1f} | {v:.4g} | {es:.2f} | {ea:.4f} |")
    for k, (t, v, es, ea) in enumerate(rows_lm):
        print(f"| Levenberg-Marquardt (smooth Jacobian) | {k} | {t:.1f} | {v:.4g} | {es:.2f} | {ea:.4f} |")
    _plot(args.plot, rows_nm, rows_lm)
    print(f"plot: {args.plot}")


def _plot(path, nm, lm):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for rows, label in ((nm, "Nelder-Mead, sharp model"), (lm, "Levenberg-Marquardt, smooth Jacobian")):
        a = np.array(rows)
        for ax, col, name in zip(axes, (1, 2, 3), ("loss", "s00 error (%)", "alpha error")):
            ax.semilogy(a[:, 0], np.maximum(np.minimum.accumulate(a[:, col]) if col == 1 else a[:, col], 1e-6),
                        "o-", label=label, ms=3)
            ax.set(xlabel="wall time (s)", ylabel=name)
    axes[1].axhline(2.0, color="k", ls="--", lw=1)
    axes[2].axhline(0.02, color="k", ls="--", lw=1)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    main()
