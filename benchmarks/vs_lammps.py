"""pdjax against LAMMPS peri/pmb on the scenes users run, every code measured in this one run.

    python benchmarks/vs_lammps.py                        # every case (about 15 minutes on 2 cores)
    python benchmarks/vs_lammps.py --cases example 200/0.25 --steps 300
    python benchmarks/vs_lammps.py --skip-lammps          # pdjax only

Cases: ``example`` is LAMMPS's examples/peri/in.peri.pmb (3487 nodes, 1000 steps), pdjax's
``lammps-example`` scene; ``V/ALPHA`` is the calibration scene ``plate-impact`` (clamped plate, 6285
nodes, sphere k = 1e19) at V m/s and alpha = ALPHA, 600 steps, with the LAMMPS input written from the
same numbers (its ``neighbor 0.0010 bin`` is a 2a skin, as in the paper's scripts).

Each code runs as its own process, as a user starts it: LAMMPS (through its Python module) serial and
with 2 OpenMP threads (``-sf omp``), ``pdjax run`` in float64 and float32 with the scene's default
kernels (the compiled bond and contact kernels where they are built), and in float64 with the JAX
kernels (``run.bond_kernel = jax``, ``run.contact_kernel = jax``: the bond family in XLA's passes, the
contact pairs from a Verlet list).  Printed per case: ms per step of the stepping alone, the whole
process's wall time, pdjax's launch-to-first-step time and the JAX run's contact-list builds, the perforation radius of both codes, and the ratios LAMMPS / pdjax.  The machine
is small and shared: compare ratios from one run, not numbers across runs.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pdjax.validation.lammps_plate import plate_script

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "pdjax/validation/scripts/in.lammps-example"
CASES = ["example", "200/0", "300/0", "400/0", "200/0.25", "300/0.25", "400/0.25"]

# one LAMMPS process: run the script, print ms/step and the perforation radius as JSON
LAMMPS_CHILD = r"""
import json, sys, numpy as np
from pdjax.validation.lammps_run import run_lammps
from pdjax import metrics
script, steps, threads, thickness = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
r = run_lammps(open(script).read(), run_steps=steps, sample_every=steps, threads=threads)
m = metrics.compute(r.x0, r.x[-1], r.damage[-1], 0.0005, thickness, 1) if thickness > 0 else {}
print("RESULT " + json.dumps({"ms_per_step": r.ms_per_step, "radius": m.get("perforation_radius")}))
"""


def lammps_case(case: str, steps: int, threads: int) -> dict:
    if case == "example":
        script, thickness = EXAMPLE, 0.0
    else:
        speed, alpha = case.split("/")
        fd, name = tempfile.mkstemp(suffix=".in", prefix="pdjax-bench-")
        os.write(fd, plate_script(speed, alpha).encode())
        os.close(fd)
        script, thickness = Path(name), 0.002
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", LAMMPS_CHILD, str(script), str(steps), str(threads), str(thickness)],
                         capture_output=True, text=True, env=_env(threads))
    wall = time.perf_counter() - t0
    if out.returncode != 0:
        raise RuntimeError(f"LAMMPS run of {case} failed:\n{out.stderr[-2000:]}")
    res = json.loads(out.stdout.split("RESULT ", 1)[1])
    return {**res, "wall_s": wall}


def pdjax_case(case: str, steps: int, dtype: str, kernel: str = "auto") -> dict:
    if case == "example":
        args = ["lammps-example"]
    else:
        speed, alpha = case.split("/")
        args = ["plate-impact", "--set", f"material.alpha={alpha}", "--set", f"indenter.velocity=[0,-{speed},0]"]
    args += ["--set", f"run.steps={steps}", "--set", f"run.dtype={dtype}", "--set", f"run.bond_kernel={kernel}",
             "--set", f"run.contact_kernel={kernel}", "--no-progress"]
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        out = subprocess.run(["pdjax", "run", *args, "-o", str(Path(tmp) / "out.h5")], capture_output=True, text=True,
                             env=_env(None))
        wall = time.perf_counter() - t0
    if out.returncode != 0:
        raise RuntimeError(f"pdjax run of {case} failed:\n{out.stderr[-2000:]}")
    text = out.stdout
    ms = float(re.search(r"\(([\d.]+) ms/step", text).group(1))
    first = float(re.search(r"first step ([\d.]+) s after launch", text).group(1))
    listed = re.search(r"(\d+) contact-list builds", text)
    builds = int(listed.group(1)) if listed else None
    radius = re.search(r"perforation radius ([\d.]+) mm", text)
    return {"ms_per_step": ms, "wall_s": wall, "first_step_s": first, "builds": builds,
            "radius": float(radius.group(1)) * 1e-3 if radius else None}


def _builds(row: dict) -> str:
    """The contact-list builds of the float64 run that keeps a list (the JAX kernels'), or -."""
    for key in ("float64", "float64 jax"):
        if row.get(key, {}).get("builds") is not None:
            return str(row[key]["builds"])
    return "-"


def _env(threads: int | None) -> dict:
    env = dict(os.environ)
    if threads is not None:
        env["OMP_NUM_THREADS"] = str(threads)
    return env


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=CASES, help=f"among {' '.join(CASES)}")
    ap.add_argument("--steps", type=int, default=None, help="steps per case (default 1000 for example, 600 else)")
    ap.add_argument("--skip-lammps", action="store_true")
    ap.add_argument("--json", type=Path, help="also write every number to this file")
    ap.add_argument("--no-jax-kernel", action="store_true",
                    help="skip the float64 run with the JAX kernels (run.bond_kernel = jax, run.contact_kernel = "
                         "jax), the baseline of the compiled ones")
    args = ap.parse_args()
    bad = [c for c in args.cases if c != "example" and not re.fullmatch(r"\d+(\.\d+)?/\d+(\.\d+)?", c)]
    if bad:
        ap.error(f"case {bad[0]!r}: use 'example' or SPEED/ALPHA such as 300/0.25")
    lammps = not args.skip_lammps
    if lammps:
        from pdjax.validation.lammps_run import lammps_available
        if not lammps_available():
            print("LAMMPS not importable (pip install lammps mpich; export LD_LIBRARY_PATH=$VIRTUAL_ENV/lib): pdjax only")
            lammps = False
    results = {}
    for case in args.cases:
        steps = args.steps or (1000 if case == "example" else 600)
        row = {"steps": steps}
        if lammps:
            row["lammps1"] = lammps_case(case, steps, 1)
            row["lammps2"] = lammps_case(case, steps, 2)
        row["float64"] = pdjax_case(case, steps, "float64")
        row["float32"] = pdjax_case(case, steps, "float32")
        if not args.no_jax_kernel:
            row["float64 jax"] = pdjax_case(case, steps, "float64", "jax")
        results[case] = row
        report(case, row)
    print(f"\n{os.cpu_count()} cores; ms/step is the stepping alone, wall the whole process")
    print(f"{'case':10s} {'L1 ms':>7s} {'L2 ms':>7s} {'f64 ms':>7s} {'f32 ms':>7s} {'L2/f64':>7s} {'f64/f32':>7s} "
          f"{'L2 wall':>8s} {'f64 wall':>8s} {'wall x':>7s} {'1st step':>8s} {'builds':>6s} {'jax ms':>7s} {'jax/f64':>7s}")
    for case, r in results.items():
        l1, l2 = r.get("lammps1", {}), r.get("lammps2", {})
        f64, f32 = r["float64"], r["float32"]
        fmt = lambda v, w=7, d=2: f"{v:{w}.{d}f}" if isinstance(v, float) else " " * (w - 1) + "-"  # noqa: E731
        print(f"{case:10s} {fmt(l1.get('ms_per_step'))} {fmt(l2.get('ms_per_step'))} {fmt(f64['ms_per_step'])} "
              f"{fmt(f32['ms_per_step'])} {fmt(_ratio(l2.get('ms_per_step'), f64['ms_per_step']))} "
              f"{fmt(_ratio(f64['ms_per_step'], f32['ms_per_step']))} {fmt(l2.get('wall_s'), 8, 1)} "
              f"{fmt(f64['wall_s'], 8, 1)} {fmt(_ratio(l2.get('wall_s'), f64['wall_s']))} "
              f"{fmt(f64['first_step_s'], 8, 1)} {_builds(r):>6s} {fmt(r.get('float64 jax', {}).get('ms_per_step'))} "
              f"{fmt(_ratio(r.get('float64 jax', {}).get('ms_per_step'), f64['ms_per_step']))}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    return 0


def _ratio(a, b):
    return a / b if isinstance(a, float) and isinstance(b, float) and b > 0 else None


def report(case: str, r: dict) -> None:
    parts = [f"{k} {v['ms_per_step']:.2f} ms/step, {v['wall_s']:.1f} s" for k, v in r.items() if isinstance(v, dict)]
    radii = [f"{k} {v['radius'] * 1e3:.3f}" for k, v in r.items() if isinstance(v, dict) and v.get("radius") is not None]
    print(f"{case} ({r['steps']} steps): " + "; ".join(parts) + (f"; radius mm: {', '.join(radii)}" if radii else ""),
          flush=True)


if __name__ == "__main__":
    sys.exit(main())
