"""Peak and permanent back-face deflection, pdjax against LAMMPS, on the paper's Fig. 8 case.

    python studies/deflection/run.py            # every case, about 7 minutes on 2 cores
    python studies/deflection/run.py --cases plate-impact/0 --no-spread

Cases: pdjax's calibration scene ``plate-impact`` (clamped plate r 10 mm, 2 mm, 6285 nodes) hit at 300
m/s by the sphere with the paper's indenter stiffness k = 1e20, alpha 0 and 0.25; and ``paper-table1``
(the unsupported 5 mm puck of LAMMPS's example) with k = 1e20, alpha 0 and 0.25.  2000 steps, frames every
20 steps, float64 (pdjax's LAMMPS arithmetic).  pdjax runs the scene (`pdjax.run`); LAMMPS runs the same
scene written as a LAMMPS input (plate: `pdjax.validation.lammps_plate.plate_script`; puck:
``pdjax/validation/scripts/in.lammps-example`` with Table 1's numbers), checked to be the same scene by reading it back
with pdjax's LAMMPS reader; its deflections come from `pdjax.validation.deflection.lammps_deflections`,
computed as pdjax computes them.  With the spread runs (default) LAMMPS also runs with 2 OpenMP threads
and with every atom displaced by <= 1e-18 m: how far round-off alone moves each number.

Prints a table and writes ``results.json`` beside this file.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before LAMMPS loads OpenMP (see pdjax.validation.compare)

ROOT = Path(__file__).resolve().parents[2]

import numpy as np  # noqa: E402

import pdjax  # noqa: E402
from pdjax import metrics  # noqa: E402
from pdjax.lammps import parse_lammps_text, scene_from_deck  # noqa: E402
from pdjax.validation.lammps_run import strip_final_run  # noqa: E402
from pdjax.output import h5md  # noqa: E402
from pdjax.validation.compare import JITTER  # noqa: E402
from pdjax.validation.deflection import lammps_deflections  # noqa: E402
from pdjax.validation.lammps_plate import plate_script  # noqa: E402

STIFFNESS, SPEED, STEPS, EVERY = 1e20, 300.0, 2000, 20
CASES = ["plate-impact/0", "plate-impact/0.25", "paper-table1/0", "paper-table1/0.25"]
QUANTITIES = ["back_face_deflection", "peak_deflection", "permanent_deflection", "perforation_radius"]
EXAMPLE = ROOT / "pdjax/validation/scripts/in.lammps-example"
OUT = Path(__file__).with_name("results.json")


def _replace_once(text: str, pattern: str, new: str) -> str:
    """``text`` with the one match of ``pattern`` replaced (ValueError if it matches 0 or 2+ times)."""
    out, n = re.subn(pattern, new, text, flags=re.MULTILINE)
    if n != 1:
        raise ValueError(f"{pattern!r} matched {n} times in the LAMMPS input")
    return out


def lammps_script(scene: str, alpha: float) -> str:
    """The LAMMPS input of a case, without a run command."""
    if scene == "plate-impact":  # plate_script writes k = 1e19, the scene's own value: the paper's is 1e20
        return _replace_once(plate_script(SPEED, alpha), r"indent 1e19 sphere", f"indent {STIFFNESS:g} sphere")
    text = strip_final_run(EXAMPLE.read_text())  # LAMMPS's example with paper-table1's material and impact
    for pattern, new in ((r"^pair_coeff\s.*$", f"pair_coeff * * 7.8092e22 0.0015001 0.00627 {alpha!r}"),
                         (r"density 2200$", "density 2700"), (r"vy equal -100$", f"vy equal -{SPEED!r}"),
                         (r"indent 1e17 sphere", f"indent {STIFFNESS:g} sphere")):
        text = _replace_once(text, pattern, new)
    return text


def pdjax_scene(scene: str, alpha: float) -> pdjax.Scene:
    return pdjax.load_scene(scene, [f"indenter.stiffness={STIFFNESS!r}", f"material.alpha={alpha!r}",
                                    f"indenter.velocity=[0.0, {-SPEED!r}, 0.0]", f"run.steps={STEPS}",
                                    f"run.output_every={EVERY}", "run.dtype=float64"])


def check_same(sim: pdjax.Simulation, script: str) -> None:
    """The LAMMPS input, read back by pdjax, is the scene pdjax runs: same physics, nodes and clamped nodes."""
    other = pdjax.setup(scene_from_deck(parse_lammps_text(script + f"run {STEPS}\n")))
    a, b = sim.scene, other.scene
    for name in ("material", "target", "indenter", "velocities", "pairs", "terms", "node_volume", "thickness"):
        if getattr(a, name) != getattr(b, name):
            raise SystemExit(f"{a.name}: the LAMMPS input differs in {name}: {getattr(b, name)} != {getattr(a, name)}")
    if a.run.dt != b.run.dt or not np.array_equal(sim.reference_positions, other.reference_positions) \
            or not np.array_equal(np.asarray(sim.clamped), np.asarray(other.clamped)):
        raise SystemExit(f"{a.name}: the LAMMPS input has another time step, other nodes or other clamped nodes")


def _unclamped_means(sim: pdjax.Simulation, frame: dict) -> list[float] | None:
    """[largest, smallest] window-mean deflection (m) of the retained bottom nodes that are not clamped
    (the clamped ones sit at 0 and floor the permanent deflection at 0); None when there are none."""
    x0 = frame["reference_position"]
    s = sim.scene
    keep = (x0[:, 1] <= x0[:, 1].min() + 0.5 * s.lattice.spacing) & ~np.asarray(sim.clamped, bool)
    keep &= metrics.retained(x0, frame["position"], frame["damage"], s.thickness, s.impact_axis)
    mean = frame["deflection_mean"][keep]
    return [float(mean.max()), float(mean.min())] if mean.size else None


def run_pdjax(sim: pdjax.Simulation) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="pdjax_study_") as tmp:
        res = pdjax.run(sim, output=Path(tmp) / "out.h5", progress=False, log=None)
        frame = h5md.read_frame(Path(tmp) / "out.h5", -1)
    if frame["step"] != STEPS:
        raise SystemExit(f"pdjax stopped at step {frame['step']}")
    return {**res.metrics, "ms_per_step": res.ms_per_step, "wall_s": res.wall_s,
            "unclamped_mean_range": _unclamped_means(sim, frame)}


def run_case(case: str, spread: bool) -> dict[str, Any]:
    name, alpha = case.split("/")
    alpha = float(alpha)
    sim = pdjax.setup(pdjax_scene(name, alpha))
    script = lammps_script(name, alpha)
    check_same(sim, script)
    kw = dict(steps=STEPS, spacing=sim.scene.lattice.spacing, thickness=sim.scene.thickness,
              axis=sim.scene.impact_axis, frames_every=sim.scene.run.output_every)
    out: dict[str, Any] = {"scene": name, "alpha": alpha, "stiffness": STIFFNESS, "speed": SPEED, "steps": STEPS,
                           "output_every": EVERY, "nodes": sim.n_nodes, "pdjax": run_pdjax(sim)}
    runs = {"lammps": script}
    if spread:
        runs["lammps_2threads"] = script
        runs["lammps_jitter"] = script + f"displace_atoms all random {JITTER!r} {JITTER!r} {JITTER!r} 48271 units box\n"
    for label, text in runs.items():
        t0 = time.perf_counter()
        out[label] = lammps_deflections(text, threads=2 if label == "lammps_2threads" else 1, **kw)
        out[label]["wall_s"] = time.perf_counter() - t0
    ref = out["lammps"]
    out["ratio"] = {q: (out["pdjax"][q] / ref[q] if ref[q] else None) for q in QUANTITIES}
    out["difference"] = {q: out["pdjax"][q] - ref[q] for q in QUANTITIES}
    if spread:
        out["spread"] = {q: max(abs(out[k][q] - ref[q]) for k in ("lammps_2threads", "lammps_jitter"))
                         for q in QUANTITIES}
    return out


def _mm(x: float | None) -> str:
    return "-" if x is None else f"{1e3 * x:.5f}"


def table(results: list[dict[str, Any]]) -> str:
    """Every case and quantity: pdjax, LAMMPS (mm), pdjax / LAMMPS, pdjax - LAMMPS, LAMMPS's round-off spread."""
    head = f"{'case':<20}{'quantity':<23}{'pdjax mm':>11}{'LAMMPS mm':>11}{'ratio':>10}{'diff mm':>12}{'spread mm':>11}"
    lines = [head, "-" * len(head)]
    for r in results:
        for q in QUANTITIES:
            ratio = "-" if r["ratio"][q] is None else f"{r['ratio'][q]:.6f}"
            spread = f"{1e3 * r['spread'][q]:.2e}" if "spread" in r else "-"
            lines.append(f"{r['scene'] + ' a=' + str(r['alpha']):<20}{q:<23}{_mm(r['pdjax'][q]):>11}"
                         f"{_mm(r['lammps'][q]):>11}{ratio:>10}{1e3 * r['difference'][q]:>12.2e}{spread:>11}")
    for r in results:
        span = r["pdjax"]["unclamped_mean_range"]
        span = "none retained" if span is None else f"{_mm(span[1])} .. {_mm(span[0])} mm"
        lines.append(f"{r['scene']} a={r['alpha']}: ms/step pdjax {r['pdjax']['ms_per_step']:.2f}, LAMMPS 1 thread "
                     f"{r['lammps']['ms_per_step']:.2f}; window means of the unclamped retained bottom nodes "
                     f"(pdjax): {span}")
    return "\n".join(lines)


def alpha_effect(results: list[dict[str, Any]]) -> list[str]:
    """alpha 0.25 over alpha 0, per scene, code and quantity (the paper: more deflection with 0.25)."""
    out = []
    by = {(r["scene"], r["alpha"]): r for r in results}
    for scene in dict.fromkeys(r["scene"] for r in results):
        if (scene, 0.0) in by and (scene, 0.25) in by:
            for code in ("pdjax", "lammps"):
                a0, a1 = by[scene, 0.0][code], by[scene, 0.25][code]
                out.append(f"{scene} {code}: alpha 0.25 vs 0: " + ", ".join(
                    f"{q.replace('_deflection', '')} {_mm(a1[q])} vs {_mm(a0[q])} mm" for q in QUANTITIES))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=CASES, choices=CASES)
    ap.add_argument("--no-spread", action="store_true", help="skip the LAMMPS 2-thread and jitter runs")
    args = ap.parse_args(argv)
    pdjax.enable_x64()
    t0, results = time.perf_counter(), []
    for case in args.cases:
        results.append(run_case(case, not args.no_spread))
        print(f"{case}: done ({time.perf_counter() - t0:.0f} s)", flush=True)
    print(table(results))
    print("\n".join(alpha_effect(results)))
    OUT.write_text(json.dumps({
        "date": datetime.date.today().isoformat(), "machine": f"{platform.platform()}, {os.cpu_count()} cores",
        "pdjax": pdjax.__version__, "lammps_version": results[0]["lammps"]["lammps_version"],
        "wall_s": time.perf_counter() - t0, "cases": results}, indent=1))
    print(f"wrote {OUT.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
