"""pdjax's peak and permanent back-face deflections against LAMMPS's, computed the same way.

Scene ``pdjax/validation/scripts/in.plate-alpha0`` (clamped plate r 6 mm, 2 mm, 2205 nodes, sphere at 300 m/s,
alpha = 0, 600 steps).  pdjax runs the script itself (float64, its LAMMPS arithmetic, the scene's
output_every of 100 from ``thermo 100``); LAMMPS runs it through
:func:`pdjax.validation.deflection.lammps_deflections`, one ``run 600`` with the bottom layer dumped at
every step, and the same frame steps for the permanent deflection's window (steps 301..600).

Measured (LAMMPS 22 Jul 2025, 1 thread, against pdjax / LAMMPS 2 threads / LAMMPS with every atom
displaced by <= 1e-18 m, the round-off spread of pdjax.validation.compare):

- peak 4.0115e-05 m, reached at step 63 (before the run turns chaotic): relative differences 2.2e-14
  / 0 / 2.2e-14; tolerance 1e-8 (pdjax.validation.tolerances.EARLY_BOUND, the early-steps bound).
- permanent 1.7166e-07 m: 9.4e-4 / 1.5e-4 / 7.8e-3; tolerance 2e-2, 2.5 x the larger spread.  A
  window starting one step early or late changes it by 7 %, a window sum one step short by 2.5 %.

Runtime on 2 cores: 6 s with pdjax's compiled kernels and programs in its cache (LAMMPS ~5 s, pdjax
~1 s); 36 s in a fresh cache (as this file alone under conftest's per-session cache), ~20 s of which
is the one-time g++ build of pdjax's compiled kernels that the rest of the suite shares.
"""

from __future__ import annotations

import pytest

from pdjax.validation.deflection import lammps_deflections  # first: sets OMP_WAIT_POLICY before LAMMPS
from pdjax.validation.lammps_run import lammps_available
from pdjax.validation.report import SCRIPTS
from pdjax.validation.tolerances import EARLY_BOUND

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not lammps_available(),
                                 reason="LAMMPS (Python module with the PERI package) is not installed")]

SCRIPT = SCRIPTS / "in.plate-alpha0"
PEAK_RTOL = EARLY_BOUND  # 1e-8
PERMANENT_RTOL = 2e-2


@pytest.fixture(scope="module")
def both() -> tuple[dict, dict]:
    """(pdjax's final metrics, LAMMPS's) on the plate."""
    import pdjax
    from pdjax.lammps import load_lammps_script

    scene = load_lammps_script(SCRIPT)
    assert scene.run.dtype == "float64" and scene.run.arithmetic == "lammps"
    res = pdjax.run(pdjax.setup(scene), output=None, progress=False, log=None)
    lmp = lammps_deflections(SCRIPT.read_text(), steps=scene.run.steps, spacing=scene.lattice.spacing,
                             thickness=scene.thickness, axis=scene.impact_axis,
                             frames_every=scene.run.output_every)
    return res.metrics, lmp


def test_deflections_nonzero(both):
    """Both codes see a real deflection: peak ~4e-5 m, permanent ~1.7e-7 m (far above the permanent
    tolerance of ~3e-9 m), and the permanent one below the peak."""
    for m in both:
        assert m["peak_deflection"] > 1e-5
        assert 5e-8 < m["permanent_deflection"] < m["peak_deflection"]


def test_peak_deflection(both):
    pd, lmp = both
    assert pd["peak_deflection"] == pytest.approx(lmp["peak_deflection"], rel=PEAK_RTOL)


def test_permanent_deflection(both):
    pd, lmp = both
    assert pd["permanent_deflection"] == pytest.approx(lmp["permanent_deflection"], rel=PERMANENT_RTOL)
