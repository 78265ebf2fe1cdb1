"""`inverse.twin`: the sharp model of a scene and the twin targets it makes for a calibration file.

Plate: plate-impact cut to 4 mm, clamped beyond 3 mm (985 nodes), 160 steps at 400 m/s (perforated), float64.
"""

import numpy as np
import pytest

from inverse.spec import load_spec
from inverse.twin import sharp_forward, twin_targets
from scenes import SMALL_PLATE

STEPS = 160  # hole_steps at 400 m/s on this plate: the sphere has cleared it
TRUTH = {"s00": 0.00627, "alpha": 0.25}
FILE = """scene = "plate-impact"
impact_points = {k}

[parameters]
s00 = {{ init = 0.0055 }}
alpha = {{ init = 0.3 }}

[truth]
s00 = 0.00627
alpha = 0.25

[[target]]
speed = 400.0
perforation_radius = 1.0e-3
radius_sigma = 1.5e-4
label = "the only target"
"""


@pytest.fixture(scope="module")
def sharp():
    return sharp_forward(SMALL_PLATE, STEPS)


def _spec(tmp_path, k):
    path = tmp_path / f"twin-{k}.toml"
    path.write_text(FILE.format(k=k if isinstance(k, int) else f'"{k}"'))
    return load_spec(path, SMALL_PLATE)


def _runs(fwd, centers):
    """Radii [len(centers)] and work histories [len(centers), steps] at the truth, 400 m/s."""
    batch = {"speed": np.full(len(centers), 400.0), "indenter_center": np.asarray(centers)}
    out = fwd.check(fwd.sized_for([{"speed": 400.0, **TRUTH}]).map(batch, TRUTH))
    return np.asarray(out.perforation_radius), np.asarray(out.energy_history, np.float64)


def test_sharp_forward_is_the_lammps_model(sharp):
    assert sharp.config.damage == "sharp" and sharp.config.s0_history  # alpha can vary
    assert tuple(sharp.temperatures) == (0.0, 0.0, 0.0) and sharp.steps == STEPS
    assert sharp.model.n == 985


def test_twin_targets_are_the_next_impact_points(sharp, tmp_path):
    """With impact_points = 1 the target is the run at the second impact point, not the model's own first,
    with its history where work is done; the file's overrides, label and radius sigma are kept."""
    spec = _spec(tmp_path, 1)
    (t,) = twin_targets(spec, sharp, history_every=10)
    radii, work = _runs(sharp, sharp.impact_centers(2))
    assert t.overrides == {"speed": 400.0} and t.label == "the only target" and t.radius_sigma == 1.5e-4
    assert t.perforation_radius == pytest.approx(radii[1], rel=1e-12) and t.perforation_radius > 0
    steps = np.asarray(t.history_steps)
    assert steps[0] == 10 and np.all(np.diff(steps) == 10) and steps[-1] <= STEPS
    np.testing.assert_allclose(t.absorbed_energy_history, work[1, steps - 1], rtol=1e-12)
    assert not np.allclose(work[0, steps - 1], work[1, steps - 1], rtol=1e-6)  # the first point is another run
    # it ends with the last 10-step window that does at least 1 % of the run's work
    every = np.arange(10, STEPS + 1, 10)
    share = np.diff(np.concatenate([[0.0], work[1, every - 1]])) / work[1, -1]
    assert share[len(steps) - 1] >= 0.01 and np.all(share[len(steps):] < 0.01)


def test_centred_twin_is_the_scene_impact_point(sharp, tmp_path):
    """impact_points = "scene": the radius at the scene's own centre at the truth, as the model computes it."""
    spec = _spec(tmp_path, "scene")
    other = {"s00": 0.006, "alpha": 0.3}  # not the file's [truth]: the truth given wins
    (t,) = twin_targets(spec, sharp, truth=other)
    fwd = sharp.sized_for([{"speed": 400.0, **other}])
    out = fwd.check(fwd.map({"speed": np.array([400.0])}, other))
    assert t.perforation_radius == pytest.approx(float(out.perforation_radius[0]), rel=1e-12)
    assert t.history_steps is None and t.radius_sigma == 1.5e-4
