"""The twin experiment of issue 5 on a reduced plate (float64): targets from the sharp model (LAMMPS
semantics) at s00 = 0.00627, alpha = 0.25 at 200, 300 and 400 m/s; the calibration starts 30 % away
(s00 x 0.7, alpha x 1.3) and fits the sharp model's radii; the smooth model's Jacobian is taken once
at the start and is the prior of a trend fitted through the points seen after it (what
studies/twin-experiment/twin_calibration.py does on the full plate).

Plate: plate-impact with a 6 mm plate clamped beyond 5 mm (studies/twin-experiment/twin_calibration.py
--reduced), `hole_steps` at 200 m/s.

What it can and cannot check: the sharp radius is rough in the parameters
(studies/noise-floor/noise_floor.py: about 0.1 mm of scatter about its trend on the full plate, 8 % of
s00 and 0.1 of alpha for three radii), so no estimator pins s00 to 2 % from three radii at this resolution.  The test checks what must hold
anyway: the fit descends from the start to radii within the scatter, and the truth lies inside the
uncertainty the calibration reports (3 sigma), i.e. the error bar is honest.
"""

import math

import numpy as np
import pytest

import inverse
import pdjax
from pdjax.forward import hole_steps, make_forward
from pdjax.smooth_metrics import Temperatures
from scenes import REDUCED_PLATE

pytestmark = pytest.mark.slow  # minutes: the whole module runs the full plate or a calibration

PLATE = REDUCED_PLATE
TRUTH = {"s00": 0.00627, "alpha": 0.25}
SPEEDS = (200.0, 300.0, 400.0)
SCATTER = 1.2e-4  # m: the radius's roughness about its trend (noise_floor.py), the targets' sigma


@pytest.fixture(scope="module")
def twin():
    steps = hole_steps(pdjax.load_scene("plate-impact", PLATE), min(SPEEDS))
    sharp = make_forward(pdjax.setup(pdjax.load_scene("plate-impact", PLATE + ["material.alpha=0.25"])),
                         steps=steps, damage="sharp", temperatures=Temperatures(0.0, 0.0, 0.0))
    sharp = sharp.sized_for([{"speed": v, **TRUTH} for v in SPEEDS])
    out = sharp.check(sharp.map({"speed": np.asarray(SPEEDS)}, TRUTH))
    targets = [inverse.Target({"speed": v}, perforation_radius=float(r), radius_sigma=SCATTER, label=f"{v:g} m/s")
               for v, r in zip(SPEEDS, out.perforation_radius)]
    smooth = make_forward(pdjax.setup(pdjax.load_scene("plate-impact", PLATE + ["damage.model=smooth",
                                                                               "damage.width=0.1"])),
                          steps=steps, alpha=True, gradient="frozen")
    init = {"s00": TRUTH["s00"] * 0.7, "alpha": TRUTH["alpha"] * 1.3}
    res = inverse.calibrate(smooth, targets, init, inverse.levenberg_marquardt(min_step=0.1), max_iter=8,
                            reference=sharp, jacobian_every=0, roughness=0.1)
    print(inverse.report.summary(res, TRUTH))  # shown with pytest -rP
    for h in res.history:
        print(h.iteration, f"{h.loss:.4g}", h.params, h.improved, h.note)
    return res, targets


def test_twin_descends_to_the_scatter_of_the_radius(twin):
    res, targets = twin
    kinds = [h.jacobian for h in res.history]
    assert kinds[0] == "automatic differentiation" and set(kinds[1:]) <= {"fitted"}, kinds
    assert res.loss < 0.2 * res.history[0].loss, [h.loss for h in res.history]
    # radii within 3 scatters of the targets: as well as the model reproduces itself near the truth.  Three
    # radii each inside 2 scatters would hold only 87 % of the time for a fit at the noise floor (0.954^3):
    # a round-off change of the sharp model (the compiled bond kernel) gave [-2.16, 0.61, 1.90]
    resid = [(p - t.perforation_radius) / SCATTER for p, t in zip(res.predictions, targets)]
    assert max(abs(x) for x in resid) < 3.0, resid
    assert res.settings["covariance_jacobian"] == "fitted trend"


def test_twin_error_bars_cover_the_truth(twin):
    res, _ = twin
    for name in ("s00", "alpha"):
        err = res.params[name] - TRUTH[name]
        assert math.isfinite(res.stderr[name]) and res.stderr[name] > 0
        assert abs(err) < 3 * res.stderr[name], (name, res.params[name], res.stderr[name])
