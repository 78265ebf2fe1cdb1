"""Smooth damage against sharp damage as the width w goes to 0 (issue 4, section 2).

The plate-impact scene run to its end (800 steps, float64) with the sharp model and with the smooth
model at each width.  Fracture with alpha > 0 is chaotic: a perturbation at round-off level changes
which bonds break and so the final pattern.  So every model is run ``--seeds`` times, each run with
its initial velocities jittered by a normal field of 1e-9 m/s (seed 0 is the unperturbed run), and
the table gives, per model:
- the perforation radius (the sharp metric of `pdjax.metrics` on the run's damage field): mean and
  spread (max - min) over the seeds, and the difference of the mean from the sharp model's;
- the damage field against the unperturbed sharp run: largest and mean absolute difference per node,
  and the nodes on the other side of damage 0.5, averaged over the seeds (for the sharp row, over
  the jittered seeds: the round-off floor every other row should be read against);
- the time per step;
- last, the sharp model in float32: how far round-off alone moves the result.

    python studies/smooth-gradients/smooth_convergence.py  # alpha 0 and 0.25, 300 m/s, 3 seeds
    python studies/smooth-gradients/smooth_convergence.py --alpha 0.25 --widths 0.1 0.01 1e-4 1e-6
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

import pdjax

pdjax.enable_x64()  # float64 runs need 64-bit JAX, which importing pdjax leaves off

JITTER = 1e-9  # m/s


def run(over: list[str], seed: int):
    sim = pdjax.setup(pdjax.load_scene("plate-impact", over))
    if seed:
        v0 = np.random.default_rng(seed).normal(0.0, JITTER, sim.reference_positions.shape)
        v0[sim.clamped] = 0.0
        sim = dataclasses.replace(sim, v0=v0)
    res = pdjax.run(sim, progress=False, log=None)
    return res.metrics["perforation_radius"], np.asarray(res.observables["damage"], np.float64), res.ms_per_step


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--alpha", type=float, nargs="+", default=[0.0, 0.25])
    ap.add_argument("--speed", type=float, default=300.0)
    ap.add_argument("--widths", type=float, nargs="+", default=[0.3, 0.1, 0.03, 0.01, 1e-4, 1e-6])
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args()
    print(f"plate-impact, 800 steps, float64, {args.speed:g} m/s; {args.seeds} runs per model, initial velocities "
          f"jittered by {JITTER:g} m/s (seed 0 unperturbed)")
    print(f"{'alpha':>5s} {'model':>12s} {'r mean mm':>9s} {'spread':>7s} {'|dr| mm':>8s} {'max|dD|':>8s} "
          f"{'mean|dD|':>9s} {'flipped':>7s} {'ms/step':>7s}")
    for alpha in args.alpha:
        base = [f"material.alpha={alpha}", f"indenter.velocity=[0.0, {-args.speed}, 0.0]"]
        models = ([("sharp", [])] + [(f"smooth {w:g}", ["damage.model=smooth", f"damage.width={w}"]) for w in args.widths]
                  + [("sharp f32", ["run.dtype=float32"])])  # another round-off floor: the same model in float32
        d_ref = r_ref = None
        for name, over in models:
            rs, diffs, ms = [], [], []
            for seed in range(args.seeds):
                r, d, t = run(base + over, seed)
                if d_ref is None:
                    d_ref = d
                rs.append(r)
                ms.append(t)
                if name != "sharp" or seed > 0:
                    diffs.append((np.max(np.abs(d - d_ref)), np.mean(np.abs(d - d_ref)),
                                  np.sum((d < 0.5) != (d_ref < 0.5))))
            rs = np.array(rs)
            r_ref = rs.mean() if r_ref is None else r_ref
            dd = np.mean(np.array(diffs), axis=0) if diffs else (np.nan, np.nan, np.nan)
            print(f"{alpha:5g} {name:>12s} {1e3 * rs.mean():9.4f} {1e3 * np.ptp(rs):7.4f} "
                  f"{1e3 * abs(rs.mean() - r_ref):8.4f} {dd[0]:8.4f} {dd[1]:9.5f} {dd[2]:7.1f} {np.mean(ms):7.2f}",
                  flush=True)


if __name__ == "__main__":
    main()
