"""Would a second-order trend shorten the walk?  Replays a calibration's history (no runs).

    pdjax calibrate examples/twin.toml --history twin-history.json
    python studies/calibration-time/walk_replay.py twin-history.json

For every iteration k it refits, from the points evaluated up to k, the step `inverse.calibrate` takes
(the linear trend `local_trends` at the best-ranked point, its least-squares point) and the step of a
quadratic trend r ~ c + J dz + dz'Q dz / 2 (weighted like the linear one within 3 x roughness, the
smooth Jacobian as J's prior, the curvature Q pulled to 0), each trend's minimum within the trust
radius (0.5), and prints where each would go next.  Where both land near the walk's next point the
walk is slow because the data say the minimum is near (a plateau of the sharp radius), not because
a linear trend misses the valley's curvature.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from scipy.optimize import minimize

from inverse import transforms
from inverse.optimizers import local_trends


def _points(d: dict):
    meas = np.array([r["measured"] for r in d["rows"]])
    sig = np.array([r["sigma"] for r in d["rows"]])
    names = d["names"]
    bnd = transforms.bounds_for(names, {n: tuple(b) for n, b in d["settings"]["bounds"].items()})
    hist = [h for h in d["history"] if h["iteration"] >= 0 and np.isfinite(h["loss"])]
    z = np.array([[float(transforms.to_unconstrained(h["params"], bnd)[n]) for n in names] for h in hist])
    r = np.array([(np.asarray(h["predictions"]) - meas) / sig for h in hist])
    return names, bnd, z, r


def quadratic_trend(dz, r, w, prior, prior_weight: float, curvature_weight: float):
    """(c, J, Q) of r ~ c + J dz + 0.5 dz'Q dz by weighted least squares, J pulled to ``prior`` and Q to 0."""
    p, n = dz.shape
    iu = np.triu_indices(n)
    half = np.where(iu[0] == iu[1], 0.5, 1.0)
    X = np.hstack([np.ones((p, 1)), dz, np.stack([np.outer(x, x)[iu] * half for x in dz])])
    q = len(iu[0])
    D = np.diag([0.0] + [prior_weight] * n + [curvature_weight] * q)
    T = np.vstack([np.zeros((1, r.shape[1])), prior.T, np.zeros((q, r.shape[1]))])
    sol = np.linalg.lstsq(X.T @ (w[:, None] * X) + D, X.T @ (w[:, None] * r) + D @ T, rcond=None)[0]
    return lambda x: sol[0] + x @ sol[1:1 + n] + (np.outer(x, x)[iu] * half) @ sol[1 + n:]


def _minimum(model, x0, radius: float):
    ball = {"type": "ineq", "fun": lambda x: radius ** 2 - x @ x}
    runs = [minimize(lambda x: 0.5 * np.sum(model(x) ** 2), s, constraints=[ball], method="SLSQP")
            for s in (x0, np.zeros_like(x0))]
    best = min(runs, key=lambda q: q.fun)
    return best.x, float(best.fun)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("history", help="a calibration's history file (JSON, `pdjax calibrate --history`)")
    ap.add_argument("--radius", type=float, default=0.5, help="trust radius (optimiser coordinates)")
    args = ap.parse_args(argv)
    d = json.load(open(args.history))
    names, bnd, z, r = _points(d)
    prior = np.asarray(d["settings"]["jacobian_prior"])
    rough = float(d["settings"]["roughness"])
    phys = lambda x: ", ".join(f"{n} {float(v):.4g}" for n, v in transforms.to_physical(dict(zip(names, x)), bnd).items())
    print(f"{args.history}: {len(z)} points; roughness {rough:g}; the walk's next point, then each trend's proposal")
    for k in range(1, len(z) - 1):
        C, Js = local_trends(z[:k + 1], r[:k + 1], prior, rough)
        b = int(np.argmin(0.5 * np.sum(C ** 2, axis=1)))
        step = -np.linalg.lstsq(Js[b], C[b], rcond=None)[0]
        dz = z[:k + 1] - z[b]
        w = np.exp(-0.5 * np.sum(dz ** 2, axis=1) / (3.0 * rough) ** 2)
        x, f = _minimum(quadratic_trend(dz, r[:k + 1], w, prior, rough ** 2, 1e-2), step, args.radius)
        print(f"after {k:2d}: next ({phys(z[k + 1])}) | linear ({phys(z[b] + step)}) | quadratic ({phys(z[b] + x)}, "
              f"its loss {f:.3g})")


if __name__ == "__main__":
    main()
