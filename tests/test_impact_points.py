"""The impact-point ensemble (issue 11): the offsets, the ensemble-mean objective and its sigma, the file key,
and the energy-history rows (the ensemble's mean work per window).

Scene: the reduced plate of tests/test_inverse.py (985 nodes, alpha 0.25, smooth damage w = 0.3, 80
steps), float64.
"""

from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import inverse
import pdjax
from inverse import transforms
from inverse.spec import DEFAULT_IMPACT_POINTS, SpecError, load_spec
from pdjax import impact_points
from pdjax.forward import make_forward
from pdjax.smooth_metrics import Temperatures
from scenes import SMALL_PLATE

pytestmark = pytest.mark.slow  # minutes: the whole module runs the full plate or a calibration

REDUCED = SMALL_PLATE + ["material.alpha=0.25", "damage.model=smooth",
           "damage.width=0.3"]
S00, ALPHA = 0.00627, 0.25
SPEEDS = (300.0, 320.0)
K = 3


def test_offsets_are_the_folded_halton_points():
    o = impact_points.offsets(4)
    # by hand: Halton (1/2, 1/3), (1/4, 2/3), (3/4, 1/9), (1/8, 4/9), folded onto 0 <= dv <= du and halved
    np.testing.assert_allclose(o, [[1 / 4, 1 / 6], [1 / 3, 1 / 8], [3 / 8, 1 / 18], [2 / 9, 1 / 16]], rtol=1e-15)
    big = impact_points.offsets(64)
    np.testing.assert_array_equal(big[:4], o)  # a larger ensemble extends a smaller one
    assert np.all((0 <= big[:, 1]) & (big[:, 1] <= big[:, 0]) & (big[:, 0] <= 0.5))
    assert len(np.unique(big, axis=0)) == 64
    # it covers the triangle: each of its four congruent quarters holds 16 +- 4 points
    u, v = big[:, 0], big[:, 1]
    quarter = np.where(u < 0.25, 0, np.where(v > 0.25, 1, np.where(u - v < 0.25, 2, 3)))
    counts = np.bincount(quarter, minlength=4)
    assert np.all(np.abs(counts - 16) <= 4), counts
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="impact_points"):
            impact_points.offsets(bad)


def test_centers_start_from_the_nearest_column_across_the_impact_axis():
    c = impact_points.centers((1.2e-4, 1.55e-3, -2.6e-4), 5e-4, axis=1, k=2)
    o = impact_points.offsets(2)
    np.testing.assert_allclose(c[:, 1], 1.55e-3)  # along the axis: unchanged
    np.testing.assert_allclose(c[:, 0], 0.0 + 5e-4 * o[:, 0], atol=1e-18)
    np.testing.assert_allclose(c[:, 2], -5e-4 + 5e-4 * o[:, 1], atol=1e-18)


@pytest.fixture(scope="module")
def fwd():
    sim = pdjax.setup(pdjax.load_scene("plate-impact", REDUCED))
    f = make_forward(sim, steps=80, chunk=10)
    centers = f.impact_centers(K)
    return f.sized_for([{"speed": v, "indenter_center": tuple(c)} for v in SPEEDS for c in centers], margin=2.0)


def _targets(radii):
    return [inverse.Target({"speed": v}, perforation_radius=r) for v, r in zip(SPEEDS, radii)]


def test_the_prediction_is_the_mean_over_the_impact_points(fwd):
    b = transforms.bounds_for(["s00"])
    obj = inverse.Objective(fwd, _targets([1e-3, 1.1e-3]), ["s00"], b, impact_points=K)
    z = transforms.to_unconstrained({"s00": S00}, b)
    ev = obj.evaluate(z)
    assert np.asarray(ev.members).shape == (2, K) and obj.k == K
    centers = fwd.impact_centers(K)
    for i, v in enumerate(SPEEDS):
        each = [float(fwd({"speed": v, "s00": S00, "indenter_center": c}).perforation_radius) for c in centers]
        np.testing.assert_allclose(np.asarray(ev.members[i]), each, rtol=1e-9)
        np.testing.assert_allclose(float(ev.predictions[i]), np.mean(each), rtol=1e-9)
    # the members differ: the offsets move where the sphere hits the lattice
    assert np.ptp(np.asarray(ev.members)) > 0
    # without a reference the smooth model gives the residuals, and the Jacobian is the mean's derivative
    h = 1e-5
    fd = (np.asarray(obj.evaluate({"s00": z["s00"] + h}, jacobian=False).residuals)
          - np.asarray(obj.evaluate({"s00": z["s00"] - h}, jacobian=False).residuals)) / (2 * h)
    np.testing.assert_allclose(np.asarray(ev.jacobian[:, 0]), fd, rtol=1e-3)
    # the scene's own impact point is a different, single run
    scene = inverse.Objective(fwd, obj.targets, ["s00"], b).evaluate(z)
    o = fwd.map({"speed": jnp.asarray(SPEEDS)}, {"s00": S00})
    np.testing.assert_allclose(np.asarray(scene.predictions), np.asarray(o.perforation_radius), rtol=1e-9)
    assert np.asarray(scene.members).shape == (2, 1)


def test_with_a_reference_the_jacobian_is_the_first_impact_points(fwd):
    """Sharp residuals over all K impact points, the smooth Jacobian at each target's first one."""
    sharp = make_forward(pdjax.setup(pdjax.load_scene("plate-impact", REDUCED)), steps=80, damage="sharp",
                         temperatures=Temperatures(0.0, 0.0, 0.0))
    centers = fwd.impact_centers(K)
    sharp = sharp.sized_for([{"speed": v, "indenter_center": tuple(c)} for v in SPEEDS for c in centers], margin=2.0)
    b = transforms.bounds_for(["s00"])
    obj = inverse.Objective(fwd, _targets([1e-3, 1.1e-3]), ["s00"], b, reference=sharp, impact_points=K)
    z = transforms.to_unconstrained({"s00": S00}, b)
    ev = obj.evaluate(z)
    out = sharp.map({"speed": jnp.repeat(jnp.asarray(SPEEDS), K), "indenter_center": jnp.tile(centers, (2, 1))},
                    {"s00": S00})
    np.testing.assert_allclose(np.asarray(ev.members), np.asarray(out.perforation_radius).reshape(2, K), rtol=1e-12)
    one = inverse.Objective(fwd, obj.targets, ["s00"], b, impact_points=1).evaluate(z)
    np.testing.assert_allclose(np.asarray(ev.jacobian), np.asarray(one.jacobian), rtol=1e-12)
    # the sizing runs of a reference are each target's first impact point
    assert obj.thetas({"s00": S00})[0]["indenter_center"] == tuple(float(x) for x in centers[0])
    assert len(obj.thetas({"s00": S00})) == 2 and len(obj.thetas({"s00": S00}, members=True)) == 2 * K


def test_model_scatter_is_the_pooled_standard_error(fwd):
    b = transforms.bounds_for(["s00"])
    targets = [inverse.Target({"speed": v}, perforation_radius=1e-3, back_face_deflection=1e-4,
                              radius_sigma=1e-5, deflection_sigma=2e-6) for v in SPEEDS]
    obj = inverse.Objective(fwd, targets, ["s00"], b, impact_points=K)
    members = np.array([[1.0, 1.2, 1.1], [2.0, 2.4, 2.6], [0.1, 0.1, 0.1], [0.2, 0.4, 0.3]]) * 1e-3
    se = obj.set_model_scatter(members)
    s_r = np.sqrt(np.mean([np.var(members[0], ddof=1), np.var(members[1], ddof=1)]) / K)
    s_d = np.sqrt(np.mean([np.var(members[2], ddof=1), np.var(members[3], ddof=1)]) / K)
    np.testing.assert_allclose(se, [s_r, s_r, s_d, s_d], rtol=1e-12)
    np.testing.assert_allclose(obj.sigmas, np.sqrt(np.array([1e-5, 1e-5, 2e-6, 2e-6]) ** 2 + se ** 2), rtol=1e-12)
    z = transforms.to_unconstrained({"s00": S00}, b)
    ev = obj.evaluate(z, jacobian=False)
    meas = np.array([1e-3, 1e-3, 1e-4, 1e-4])
    np.testing.assert_allclose(np.asarray(ev.residuals), (np.asarray(ev.predictions) - meas) / obj.sigmas, rtol=1e-12)
    single = inverse.Objective(fwd, targets, ["s00"], b)
    np.testing.assert_array_equal(single.set_model_scatter(members[:, :1]), np.zeros(4))


def test_an_omitted_sigma_is_at_least_the_ensemble_standard_error(fwd):
    b = transforms.bounds_for(["s00"])
    targets = [inverse.Target({"speed": SPEEDS[0]}, perforation_radius=1e-3, ejected_fraction=0.02),
               inverse.Target({"speed": SPEEDS[1]}, perforation_radius=1e-3, radius_sigma=1e-6,
                              mean_damage=0.1)]
    obj = inverse.Objective(fwd, targets, ["s00"], b, impact_points=K)
    assert [m for _, m, _, _ in obj.rows] == ["perforation_radius", "perforation_radius", "ejected_fraction",
                                              "mean_damage"]
    column = obj.resolution[0]  # the lattice-column default
    members = np.array([[1.0, 1.2, 1.1], [1.0, 1.2, 1.1], [0.02, 0.021, 0.02], [0.1, 0.1, 0.1]]) * [[1e-3], [1e-3], [1], [1]]
    se = obj.set_model_scatter(members)
    assert se[0] > column
    # omitted: the standard error (the measurement is as uncertain as the model's own K-member mean);
    # given: kept as given
    np.testing.assert_allclose(obj.sigma, [se[0], 1e-6, max(se[2], 1 / fwd.model.n), max(se[3], 1 / fwd.model.n)],
                               rtol=1e-12)
    np.testing.assert_allclose(obj.sigmas, np.hypot(obj.sigma, se), rtol=1e-12)
    # each row predicts its own observable, the ensemble mean of the forward's
    z = transforms.to_unconstrained({"s00": S00}, b)
    ev = obj.evaluate(z, jacobian=False)
    centers = fwd.impact_centers(K)
    out = fwd.map({"speed": jnp.repeat(jnp.asarray(SPEEDS), K), "indenter_center": jnp.tile(centers, (2, 1))},
                  {"s00": S00})
    expect = [np.mean(np.asarray(out.perforation_radius)[:K]), np.mean(np.asarray(out.perforation_radius)[K:]),
              np.mean(np.asarray(out.ejected_fraction)[:K]), np.mean(np.asarray(out.mean_damage)[K:])]
    np.testing.assert_allclose(np.asarray(ev.predictions), expect, rtol=1e-12)
    assert expect[2] > 0 and expect[3] > 0


def test_calibration_weighs_by_the_ensemble_and_records_it(fwd):
    b = transforms.bounds_for(["s00"])
    obj = inverse.Objective(fwd, _targets([1.0, 1.0]), ["s00"], b, impact_points=K)
    truth = np.asarray(obj.evaluate(transforms.to_unconstrained({"s00": S00}, b), jacobian=False).predictions)
    targets = _targets(truth)
    res = inverse.calibrate(fwd, targets, {"s00": S00 * 1.1}, impact_points=K, max_iter=3)
    ens = res.settings["impact_points"]
    assert ens["members"] == K and np.shape(ens["centers"]) == (K, 3)
    np.testing.assert_allclose(ens["centers"], fwd.impact_centers(K))
    assert all(e > 0 for e in ens["model_stderr"]) and np.shape(ens["members_at_best"]) == (2, K)
    # the rows carry the sigma the fit used: measurement and ensemble standard error in quadrature
    used = np.array([s for *_, s in res.rows])
    np.testing.assert_allclose(used, np.hypot(np.asarray(ens["measurement_sigma"]), ens["model_stderr"]), rtol=1e-12)
    assert abs(res.params["s00"] / S00 - 1) < 0.02, res.params
    assert "means over 3 impact points" in inverse.report.summary(res)
    # the members' own noise at the best point (K - 1 degrees of freedom) checks the linearised sigma,
    # which it can only widen
    unc = res.settings["uncertainty"]
    assert unc["ensemble"]["points"] == 1 and unc["ensemble"]["dof"] == K - 1, unc
    assert res.stderr["s00"] == pytest.approx(max(unc["linear_stderr"]["s00"], unc["ensemble"]["stderr"]["s00"]),
                                              rel=1e-12)


def test_an_energy_history_predicts_the_work_in_each_window(fwd):
    """History rows: the ensemble mean of the indenter's work between the target's steps, their
    Jacobian the mean's derivative (central differences), their ensemble scatter row by row."""
    b = transforms.bounds_for(["s00"])
    targets = [inverse.Target({"speed": SPEEDS[0]}, perforation_radius=1e-3, absorbed_energy_history=[0.1, 0.5, 1.0],
                              history_steps=[15, 40, 77]),
               inverse.Target({"speed": SPEEDS[1]}, absorbed_energy_history=[1.0], history_steps=[80])]
    obj = inverse.Objective(fwd, targets, ["s00"], b, impact_points=K)
    z = transforms.to_unconstrained({"s00": S00}, b)
    ev = obj.evaluate(z)
    centers = fwd.impact_centers(K)
    out = fwd.map({"speed": jnp.repeat(jnp.asarray(SPEEDS), K), "indenter_center": jnp.tile(centers, (2, 1))},
                  {"s00": S00})
    w = np.asarray(out.energy_history)  # [2K, 80]: after steps 1..80
    a, c = w[:K], w[K:]
    expect = np.stack([np.asarray(out.perforation_radius)[:K], a[:, 14], a[:, 39] - a[:, 14], a[:, 76] - a[:, 39],
                       c[:, 79]])
    np.testing.assert_allclose(np.asarray(ev.members), expect, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(ev.predictions), expect.mean(axis=1), rtol=1e-12)
    assert np.all(expect[1:].mean(axis=1) > 0) and np.all(np.ptp(expect[2:], axis=1) > 0)
    h = 1e-5
    fd = (np.asarray(obj.evaluate({"s00": z["s00"] + h}, jacobian=False).residuals)
          - np.asarray(obj.evaluate({"s00": z["s00"] - h}, jacobian=False).residuals)) / (2 * h)
    np.testing.assert_allclose(np.asarray(ev.jacobian[:, 0]), fd, rtol=1e-3)
    assert np.all(np.abs(np.asarray(ev.jacobian[2:, 0])) > 0)  # breaking windows depend on s00
    se = obj.set_model_scatter(expect)
    np.testing.assert_allclose(se[1:], np.sqrt(np.var(expect[1:], axis=1, ddof=1) / K), rtol=1e-12)
    late = inverse.Target({"speed": SPEEDS[0]}, absorbed_energy_history=[1.0], history_steps=[81])
    with pytest.raises(ValueError, match="energy history reaches step 81 .* past the forward's 80 steps"):
        inverse.Objective(fwd, [late], ["s00"], b, impact_points=K)


def test_impact_points_errors(fwd):
    b = transforms.bounds_for(["s00"])
    t = _targets([1e-3, 1e-3])
    for bad in (0, 2.5, "centre", True):
        with pytest.raises(ValueError, match="impact_points = .*must be 'scene'"):
            inverse.Objective(fwd, t, ["s00"], b, impact_points=bad)
    with pytest.raises(ValueError, match="also calibrated or set per target"):
        inverse.Objective(fwd, t, ["indenter_center"], transforms.bounds_for(["indenter_center"]), impact_points=2)


SPEC = """
scene = "{scene}"
{line}
[parameters]
s00 = 0.005
[[target]]
speed = 300.0
perforation_radius = 2e-3
"""


@pytest.mark.parametrize("line, match", [
    ("impact_points = 0", "impact_points = 0: must be 'scene'"),
    ("impact_points = 65", "impact_points = 65: must be 'scene' .* from 1 to 64"),
    ("impact_points = 2.5", "impact_points = 2.5"),
    ('impact_points = "centre"', "impact_points = 'centre'"),
    ("impact_points = true", "impact_points = True"),
])
def test_spec_impact_points_errors(tmp_path, line, match):
    p = tmp_path / "fit.toml"
    p.write_text(SPEC.format(scene="plate-impact", line=line))
    with pytest.raises(SpecError, match=match):
        load_spec(p)


def test_spec_impact_points_default(tmp_path):
    p = tmp_path / "fit.toml"
    p.write_text(SPEC.format(scene="plate-impact", line=""))
    assert load_spec(p).impact_points == DEFAULT_IMPACT_POINTS
    p.write_text(SPEC.format(scene="plate-impact", line='impact_points = "scene"'))
    assert load_spec(p).impact_points == "scene"
    # a scene without a sphere indenter: the default is its own (absent) impact point, and K is refused
    src = (Path(pdjax.__file__).parent / "scenes" / "plate-impact.toml").read_text()
    (tmp_path / "plain.toml").write_text(src.split("[indenter]")[0] + "[run]" + src.split("[run]")[1])
    p.write_text(SPEC.format(scene="plain.toml", line=""))
    assert load_spec(p).impact_points == "scene"
    p.write_text(SPEC.format(scene="plain.toml", line="impact_points = 4"))
    with pytest.raises(SpecError, match="needs a sphere indenter"):
        load_spec(p)
