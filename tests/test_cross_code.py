"""Calibration against LAMMPS (issue 11, cross-code), on a reduced plate, float64.

tests/data/lammps_targets_reduced.json holds LAMMPS peri/pmb radii (`python
studies/calibration-vs-lammps/lammps_targets.py --reduced --steps 400 --threads 1 --out
tests/data/lammps_targets_reduced.json`): plate-impact with a
6 mm plate clamped beyond 5 mm, 400 steps, at two parameter sets pdjax's calibration was never tuned on
(A: s00 0.0058, alpha 0.20; B: s00 0.0068, alpha 0.30), 200, 300 and 400 m/s, the sphere centred on a
lattice column and at the first 4 impact points of `pdjax.impact_points`.

- pdjax's sharp model gives LAMMPS's radius at every one of those 30 runs (to the column: the same
  number of open columns);
- calibrated from the paper's values with the defaults of a calibration file (4 impact points, sharp
  residuals, one smooth Jacobian then a fitted trend), it recovers set A with the truth inside 2 sigma.
"""

import json
from pathlib import Path

import numpy as np
import pytest

import inverse
import pdjax
from inverse.spec import SHARP_DEFAULTS
from pdjax.forward import hole_steps, make_forward
from pdjax.smooth_metrics import Temperatures
from scenes import REDUCED_PLATE

pytestmark = pytest.mark.slow  # minutes: the whole module runs the full plate or a calibration

DATA = json.loads((Path(__file__).parent / "data" / "lammps_targets_reduced.json").read_text())
PLATE = REDUCED_PLATE
SPEEDS = (200.0, 300.0, 400.0)
SETS = {"A": {"s00": 0.0058, "alpha": 0.20}, "B": {"s00": 0.0068, "alpha": 0.30}}
K = 4


def lammps(name: str) -> np.ndarray:
    """[speeds, 1 + K] LAMMPS radii (m): centred, then the K offsets."""
    return np.array([[DATA["runs"][f"{name},{v:g},{j}"]["radius"] for j in range(1 + K)] for v in SPEEDS])


@pytest.fixture(scope="module")
def sharp():
    assert DATA["plate"] == "reduced"
    sim = pdjax.setup(pdjax.load_scene("plate-impact", PLATE + ["material.alpha=0.25"]))
    return make_forward(sim, steps=DATA["steps"], damage="sharp", temperatures=Temperatures(0.0, 0.0, 0.0))


def centers() -> np.ndarray:
    """[1 + K, 3] the sphere centres of LAMMPS's runs (the same at every speed and set)."""
    return np.array([DATA["runs"][f"A,200,{j}"]["center"] for j in range(1 + K)])


def test_pdjax_gives_lammps_radius_at_every_impact_point(sharp):
    c = centers()
    np.testing.assert_allclose(c[1:], sharp.impact_centers(K), atol=1e-15)  # the ensemble's own points
    runs = [{"speed": v, "indenter_center": tuple(x), **theta} for theta in SETS.values() for v in SPEEDS for x in c]
    fwd = sharp.sized_for(runs)
    out = fwd.check(fwd.map({k: np.asarray([r[k] for r in runs]) for k in runs[0]}))  # all 30 in one call
    ours = np.asarray(out.perforation_radius).reshape(len(SETS), 3, 1 + K)
    theirs = np.stack([lammps(name) for name in SETS])
    # one lattice column more or less open: r = sqrt(n a^2 / pi)
    columns = np.pi * (ours**2 - theirs**2) / float(fwd.model.spacing) ** 2
    assert np.all(np.abs(columns) < 0.5), np.round(columns, 2)


def test_calibration_recovers_lammps_set_a(sharp):
    targets = [inverse.Target({"speed": v}, perforation_radius=float(np.mean(r[1:])), label=f"{v:g} m/s")
               for v, r in zip(SPEEDS, lammps("A"))]
    init = {"s00": 0.00627, "alpha": 0.25}
    steps = min(DATA["steps"], hole_steps(pdjax.load_scene("plate-impact", PLATE), min(SPEEDS)))
    smooth = make_forward(pdjax.setup(pdjax.load_scene("plate-impact", PLATE + ["damage.model=smooth"])),
                          steps=steps, alpha=True, gradient="frozen")
    d = SHARP_DEFAULTS
    res = inverse.calibrate(smooth, targets, init, inverse.levenberg_marquardt(min_step=d["min_step"]),
                            max_iter=6, reference=sharp, jacobian_every=d["jacobian_every"],
                            roughness=d["roughness"], impact_points=K)
    print(inverse.report.summary(res, SETS["A"]))  # pytest -rP shows it: studies/calibration-vs-lammps
    assert res.loss < 0.2 * res.history[0].loss, [h.loss for h in res.history]
    for n, true in SETS["A"].items():
        assert abs(res.params[n] - true) < 2 * res.stderr[n], (n, res.params, res.stderr)
    # the default uncertainty on a rough loss: the linearised covariance widened by the loss mapped
    # around the estimate, a ring of 8 points at least, never narrower
    unc = res.settings["uncertainty"]
    assert unc["rule"] == "map" and len(unc["points"]) >= 9, unc
    assert {p["sigmas"] for p in unc["points"]} >= {0.0, 2.0}
    assert all(res.stderr[n] >= unc["linear_stderr"][n] * (1 - 1e-12) for n in res.names)
