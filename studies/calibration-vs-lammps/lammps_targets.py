"""LAMMPS perforation radii to calibrate against (issue 11, cross-code): centred and at the ensemble's offsets.

LAMMPS peri/pmb (through its Python module, 2 OpenMP threads) runs the calibration scene, plate-impact
(or with ``--reduced`` the tests' 6 mm plate clamped beyond 5 mm), for 800 steps at parameter sets that
pdjax's calibration is never tuned on, at 200, 300 and 400 m/s, with the sphere centred on a lattice
column and at the first ``--offsets`` sub-lattice offsets of `pdjax.impact_points` (the same centres
``impact_points = K`` gives pdjax).  The radius is `pdjax.metrics.perforation_radius` of LAMMPS's final
positions and damage.  Writes every radius to ``--out`` (JSON; runs found there are not redone) and
prints the [[target]] tables of two calibration files: centred radii (``impact_points = "scene"``)
and the offsets' means (``impact_points = K``).

    python studies/calibration-vs-lammps/lammps_targets.py          # 3 sets x 3 speeds x (1 + 4) runs, ~15 min
    python studies/calibration-vs-lammps/lammps_targets.py --reduced --steps 400 --threads 1 \\
        --out tests/data/lammps_targets_reduced.json                 # the cross-code test's data

The LAMMPS input is `pdjax.validation.lammps_plate.plate_script`; ``--out`` defaults to lammps_targets.json
next to this script, which examples/lammps-*.toml were made from.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from pdjax import impact_points
from pdjax.validation.lammps_plate import plate_script

# (s00, alpha): never used to tune pdjax's calibration; C is issue 31's held-out set (studies/calibration-vs-lammps)
SETS = {"A": (0.0058, 0.20), "B": (0.0068, 0.30), "C": (0.0045, 0.15)}
SPEEDS = (200.0, 300.0, 400.0)
SPACING, Y0 = 0.0005, 0.00155

CHILD = r"""
import json, sys
from pdjax.validation.lammps_run import run_lammps
from pdjax import metrics
script, steps, threads = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
r = run_lammps(open(script).read(), run_steps=steps, sample_every=steps, threads=threads)
print("RESULT " + json.dumps({"radius": metrics.perforation_radius(r.x0, r.x[-1], r.damage[-1], 0.0005, 0.002, 1),
                              "ms_per_step": r.ms_per_step}))
"""


def lammps_radius(s00, alpha, speed, center, *, radius, clamp, steps, threads) -> dict:
    text = plate_script(speed, alpha, s00=s00, radius=radius, clamp=clamp, cx=center[0], cz=center[2])
    with tempfile.NamedTemporaryFile("w", suffix=".in", prefix="pdjax-targets-", delete=False) as f:
        f.write(text)
    try:
        env = dict(os.environ, OMP_NUM_THREADS=str(threads))
        out = subprocess.run([sys.executable, "-c", CHILD, f.name, str(steps), str(threads)], capture_output=True,
                             text=True, env=env)
    finally:
        os.unlink(f.name)
    if out.returncode != 0:
        raise RuntimeError(f"LAMMPS failed at s00 {s00}, alpha {alpha}, {speed} m/s:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.split("RESULT ", 1)[1])


def centers(k: int) -> np.ndarray:
    """[1 + k, 3]: the centred sphere, then pdjax's ``impact_points = k`` centres."""
    c = np.array([0.0, Y0, 0.0])
    return np.concatenate([c[None], impact_points.centers(c, SPACING, 1, k)])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reduced", action="store_true", help="target.radius 6 mm, clamped beyond 5 mm")
    ap.add_argument("--offsets", type=int, default=4)
    ap.add_argument("--steps", type=int, default=800)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--sets", nargs="+", default=list(SETS), choices=list(SETS))
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("lammps_targets.json"))
    args = ap.parse_args(argv)
    radius, clamp = (0.006, 0.005) if args.reduced else (0.01, 0.0085)
    data = json.loads(args.out.read_text()) if args.out.exists() else {}
    data.update(plate="reduced" if args.reduced else "plate-impact", steps=args.steps)
    runs = data.setdefault("runs", {})
    cs = centers(args.offsets)
    for name in args.sets:
        s00, alpha = SETS[name]
        for v in SPEEDS:
            for j, c in enumerate(cs):
                key = f"{name},{v:g},{j}"
                if key in runs:
                    continue
                t0 = time.perf_counter()
                res = lammps_radius(s00, alpha, v, c, radius=radius, clamp=clamp, steps=args.steps,
                                    threads=args.threads)
                runs[key] = {"s00": s00, "alpha": alpha, "speed": v, "center": c.tolist(), **res,
                             "wall_s": time.perf_counter() - t0}
                args.out.parent.mkdir(parents=True, exist_ok=True)
                args.out.write_text(json.dumps(data, indent=1))
                print(f"set {name} (s00 {s00}, alpha {alpha}) {v:g} m/s, "
                      f"{'centred' if j == 0 else f'offset {j}'}: {1e3 * res['radius']:.4f} mm "
                      f"({time.perf_counter() - t0:.1f} s)", flush=True)
    for name in args.sets:
        s00, alpha = SETS[name]
        print(f"\n# set {name}: LAMMPS radii at s00 = {s00}, alpha = {alpha}, {data['plate']}, {args.steps} steps")
        for v in SPEEDS:
            r = [runs[f"{name},{v:g},{j}"]["radius"] for j in range(len(cs))]
            print(f"# {v:g} m/s: centred {1e3 * r[0]:.4f} mm; offsets {' '.join(f'{1e3 * x:.4f}' for x in r[1:])}; "
                  f"mean {1e3 * np.mean(r[1:]):.4f} mm, sd {1e3 * np.std(r[1:], ddof=1):.4f} mm")
        for label, pick in (('impact_points = "scene"', lambda r: r[0]),
                            (f"impact_points = {args.offsets}", lambda r: float(np.mean(r[1:])))):
            print(f"# {label}")
            for v in SPEEDS:
                r = [runs[f"{name},{v:g},{j}"]["radius"] for j in range(len(cs))]
                print(f'[[target]]\nspeed = {v:.1f}\nperforation_radius = {pick(r):.5e}\nlabel = "{v:g} m/s"')


if __name__ == "__main__":
    main()
