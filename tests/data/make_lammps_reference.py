"""Regenerate ``tests/data/lammps_example_ref.npz`` from LAMMPS.

README
------
``lammps_example_ref.npz`` is the LAMMPS reference for the example
``pdjax/validation/scripts/in.lammps-example`` (an exact copy of LAMMPS'
``examples/peri/in.peri.pmb``: PMB cylinder hit by a spherical indenter).
To regenerate it you need the ``lammps`` Python module with the PERI package
(e.g. the project's venv) and then run, from the repository root::

    python tests/data/make_lammps_reference.py

(``export LD_LIBRARY_PATH=<venv>/lib`` is not required: pdjax.validation.lammps_run
pre-loads ``libmpi`` itself.)  The script runs LAMMPS serially (1 thread):

* 50 steps sampled every 10 steps (steps 0, 10, ..., 50), storing
  ``ids``, ``x0``, ``steps``, ``time``, ``x``, ``v``, ``damage``, ``ke``,
  ``pe``, ``press``, ``volume``, ``dt``, ``bond_count`` and
  ``lammps_version``;
* a second run of 200 steps sampled every step, to find ``first_break_step``
  (first step >= 1 with any damage > 0; -1 if none within 200 steps) and the
  ids / damage values of the damaged nodes at that step
  (``first_break_ids``, ``first_break_damage``).

Per-atom arrays are sorted by atom id; the thermo quantities are documented in
``pdjax/validation/lammps_run.py`` (ke is a sum of kinetic energy densities; press
includes the kinetic term and the pair virial only, over the shrink-wrapped box
volume).  The result is deterministic: rerunning gives a bit-identical file
content with the same LAMMPS build.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
import pdjax.validation.lammps_run as lmpval  # noqa: E402

INPUT = HERE.parents[1] / "pdjax" / "validation" / "scripts" / "in.lammps-example"
OUTPUT = HERE / "lammps_example_ref.npz"
RUN_STEPS = 50
SAMPLE_EVERY = 10
BREAK_SEARCH_STEPS = 200


def main() -> int:
    if not lmpval.lammps_available():
        print("LAMMPS with the PERI package is not available", file=sys.stderr)
        return 1
    script = INPUT.read_text()

    ref = lmpval.run_lammps(
        script, run_steps=RUN_STEPS, sample_every=SAMPLE_EVERY, threads=1, with_bonds=True
    )

    search = lmpval.run_lammps(script, run_steps=BREAK_SEARCH_STEPS, sample_every=1, threads=1)
    if not np.array_equal(search.ids, ref.ids):
        raise RuntimeError("atom ids differ between the two runs")
    # consistency: the two runs share steps 0..50 and must agree exactly
    common = np.searchsorted(search.steps, ref.steps)
    if not (np.array_equal(search.x[common], ref.x) and np.array_equal(search.damage[common], ref.damage)):
        raise RuntimeError("the 1-step and 10-step sampled runs disagree")

    broken = np.flatnonzero((search.damage > 0).any(axis=1) & (search.steps >= 1))
    if broken.size:
        k = int(broken[0])
        first_break_step = int(search.steps[k])
        mask = search.damage[k] > 0
        break_ids = search.ids[mask]
        break_damage = search.damage[k][mask]
    else:
        first_break_step = -1
        break_ids = np.zeros(0, dtype=np.int64)
        break_damage = np.zeros(0)

    assert ref.bond_count is not None
    np.savez_compressed(
        OUTPUT,
        ids=ref.ids,
        x0=ref.x0,
        steps=ref.steps,
        time=ref.time,
        x=ref.x,
        v=ref.v,
        damage=ref.damage,
        ke=ref.ke,
        pe=ref.pe,
        press=ref.press,
        volume=ref.volume,
        dt=np.float64(ref.dt),
        bond_count=ref.bond_count.astype(np.int32),
        lammps_version=np.array(ref.lammps_version),
        first_break_step=np.int64(first_break_step),
        first_break_ids=break_ids,
        first_break_damage=break_damage,
    )

    disp = np.abs(ref.x[-1] - ref.x0).max()
    print(f"LAMMPS {ref.lammps_version}, {ref.n_atoms} nodes, {int(ref.bond_count.sum())} bond ends")
    print(f"steps {ref.steps.tolist()}")
    print(f"step {ref.steps[-1]}: max|x - x0| = {disp:.6e}  ke = {ref.ke[-1]:.17g}  press = {ref.press[-1]:.17g}")
    print(f"first_break_step = {first_break_step}  ({break_ids.size} damaged nodes)")
    if break_ids.size:
        for i, d in zip(break_ids.tolist(), break_damage.tolist()):
            print(f"  id {i}: damage {d:.17g}")
    print(f"wrote {OUTPUT} ({OUTPUT.stat().st_size} bytes)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
