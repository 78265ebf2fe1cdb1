"""The smooth model's derivative of the radius against the sharp ensemble's trend: is the smooth Jacobian
the slope that the calibration's covariance needs?

The calibration's one derivative run is the smooth model's Jacobian (width w, frozen gradient) at the
first impact point of each target (`inverse.Objective`); it is the prior of the trend through the sharp
points.  This prints it at the truth (s00 0.00627, alpha 0.25; dr/d ln s00 and dr/d alpha, mm), next to
the slopes of the plane that `ensemble_floor.py` (next to this script) fitted through the sharp model's
4-member means at the truth and +-5 % in s00, +-0.04 in alpha (read from its JSON, no new sharp runs), with that
plane's noise (1 sigma: the 4-member mean's standard error through the plane's design).

    python studies/impact-point-ensemble/smooth_slopes.py                # full plate (examples/twin.toml)
    python studies/impact-point-ensemble/smooth_slopes.py --set target.radius=0.006 --set clamp.0.radius=0.005 \\
        --set run.steps=400 --floor studies/impact-point-ensemble/ensemble_floor_reduced.json   # the reduced plate
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from ensemble_floor import ALPHA, MEMBERS_SIDE, S00, SIDE, key, plane  # first: it turns 64-bit JAX on

import inverse
import pdjax
from inverse import build_models, transforms
from inverse.spec import load_spec

pdjax.enable_x64()  # float64 runs need 64-bit JAX, which importing pdjax leaves off


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--file", default=str(Path(__file__).resolve().parents[2] / "examples" / "twin.toml"))
    ap.add_argument("--set", action="append", default=[], help="scene override, as pdjax calibrate --set")
    ap.add_argument("--floor", type=Path, default=Path(__file__).with_name("ensemble_floor.json"))
    args = ap.parse_args(argv)
    spec = load_spec(args.file, args.set)
    fwd, ref = build_models(spec)
    names = ["alpha", "s00"]
    bnd = transforms.bounds_for(names, None)
    truth = {"s00": S00, "alpha": ALPHA}
    targets = [inverse.Target(t.overrides, perforation_radius=1e-3, label=t.label) for t in spec.targets]
    obj = inverse.Objective(fwd, targets, names, bnd, reference=ref, impact_points=spec.impact_points)
    obj.sigma, obj.model_sigma = np.ones(len(targets)), np.zeros(len(targets))  # unweighted: metres
    obj.resize(truth)
    t0 = time.perf_counter()
    z = transforms.to_unconstrained(truth, bnd)
    ev = obj.evaluate(z, jacobian=True)
    d = transforms.jacobian_diag(z, bnd)
    J = np.asarray(ev.jacobian) / np.array([float(d[n]) for n in names])  # per unit alpha, per unit s00
    smooth = np.c_[J[:, 1] * S00, J[:, 0]] * 1e3  # [speeds, (d ln s00, d alpha)] mm
    wall = time.perf_counter() - t0
    data = json.loads(args.floor.read_text())
    pts = [(S00, ALPHA)] + list(SIDE)
    speeds = [float(t.overrides["speed"]) for t in spec.targets]
    means = np.array([[np.mean(data["runs"][key(s, a, v)]["offsets"][:MEMBERS_SIDE]) for v in speeds] for s, a in pts])
    B = plane(pts, means)[0] * 1e3
    sd = np.array([np.std(data["runs"][key(S00, ALPHA, v)]["offsets"], ddof=1) for v in speeds]) * 1e3
    X = np.c_[np.ones(len(pts)), np.log(np.array(pts)[:, 0] / S00), np.array(pts)[:, 1] - ALPHA]
    V = np.sqrt(np.diag(np.linalg.inv(X.T @ X))[1:])
    print(f"{spec.scene.name} {' '.join(args.set)}: smooth Jacobian at the truth in {wall:.0f} s (float64, this "
          f"machine); sharp planes from {args.floor.name}")
    print("| speed | smooth dr/d ln s00 | sharp trend | smooth dr/d alpha | sharp trend | sharp / smooth |")
    print("|---|---|---|---|---|---|")
    for i, v in enumerate(speeds):
        noise = sd[i] / np.sqrt(MEMBERS_SIDE) * V
        print(f"| {v:g} m/s | {smooth[i, 0]:+.3f} mm | {B[i, 0]:+.2f} +- {noise[0]:.2f} mm | {smooth[i, 1]:+.3f} mm | "
              f"{B[i, 1]:+.2f} +- {noise[1]:.2f} mm | {B[i, 0] / smooth[i, 0]:.1f}, {B[i, 1] / smooth[i, 1]:.1f} |")


if __name__ == "__main__":
    main()
