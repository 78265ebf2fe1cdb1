"""`inverse` on impact simulations (float64): the objective's residuals and Jacobian, the calibration
loop, and ``pdjax calibrate`` end to end.

Scene: the reduced plate of tests/test_forward.py (plate-impact with a 4 mm plate clamped beyond 3 mm,
985 nodes), alpha 0.25, smooth damage w = 0.3, 80 steps: perforated at 300 m/s and inside the horizon
where the exact gradient describes the function.
"""

import json
import re

import jax.numpy as jnp
import numpy as np
import pytest

import inverse
import pdjax
from inverse import transforms
from pdjax.cli import main
from pdjax.forward import make_forward
from pdjax.smooth_metrics import Temperatures
from scenes import SMALL_PLATE

pytestmark = pytest.mark.slow  # minutes: the whole module runs the full plate or a calibration

REDUCED = SMALL_PLATE + ["material.alpha=0.25", "damage.model=smooth",
           "damage.width=0.3"]
S00, ALPHA = 0.00627, 0.25
SPEEDS = (300.0, 320.0)


@pytest.fixture(scope="module")
def fwd():
    sim = pdjax.setup(pdjax.load_scene("plate-impact", REDUCED))
    return make_forward(sim, steps=80, chunk=10).sized_for([{"speed": v} for v in SPEEDS])


@pytest.fixture(scope="module")
def truth(fwd):
    out = fwd.map({"speed": jnp.asarray(SPEEDS)}, {"s00": S00, "alpha": ALPHA})
    return [float(r) for r in out.perforation_radius], [float(d) for d in out.back_face_deflection]


def _objective(fwd, truth, mode="forward"):
    radii, defl = truth
    targets = [inverse.Target({"speed": v}, perforation_radius=r * 1.02, back_face_deflection=d + 1e-5)
               for v, r, d in zip(SPEEDS, radii, defl)]
    b = transforms.bounds_for(["alpha", "s00"])
    return inverse.Objective(fwd, targets, ["alpha", "s00"], b, jacobian=mode), b


def test_objective_residuals_and_jacobian(fwd, truth):
    obj, b = _objective(fwd, truth)
    z = transforms.to_unconstrained({"s00": S00 * 1.05, "alpha": ALPHA * 0.95}, b)
    r, J, pred = obj.evaluate(z)[:3]
    assert r.shape == (4,) and J.shape == (4, 2)  # 2 radii + 2 deflections; columns alpha, s00 (sorted)
    # residuals are the separate runs' metrics, weighted by the targets' sigmas
    for i, v in enumerate(SPEEDS):
        o = fwd({"speed": v, "s00": S00 * 1.05, "alpha": ALPHA * 0.95})
        np.testing.assert_allclose(float(pred[i]), float(o.perforation_radius), rtol=1e-7)
        np.testing.assert_allclose(float(pred[2 + i]), float(o.back_face_deflection), rtol=1e-7, atol=1e-12)
    meas = np.array([row[2] for row in obj.rows])
    sig = np.array([row[3] for row in obj.rows])
    np.testing.assert_allclose(np.asarray(r), (np.asarray(pred) - meas) / sig, rtol=1e-12)
    # forward- and reverse-mode Jacobians agree, and match central differences in z
    Jr = _objective(fwd, truth, "reverse")[0].evaluate(z).jacobian
    np.testing.assert_allclose(np.asarray(J), np.asarray(Jr), rtol=1e-8, atol=1e-8 * float(jnp.max(jnp.abs(J))))
    h = 1e-5
    for k, name in enumerate(["alpha", "s00"]):
        zp = dict(z, **{name: z[name] + h})
        zm = dict(z, **{name: z[name] - h})
        fd = (np.asarray(obj.evaluate(zp)[0]) - np.asarray(obj.evaluate(zm)[0])) / (2 * h)
        # the radius rows; 5e-3: this checks the assembly (column order, transform, weights), which would
        # be off by O(1); the forward's own derivative is checked to 1e-4 in test_forward.py.  Central
        # differences of the compiled kernel's radius are 2e-3 off its exact derivative in alpha here (those of
        # the JAX kernel 1.4e-4; both kernels' Jacobians agree to 1e-9): the smooth radius has round-off kinks
        np.testing.assert_allclose(np.asarray(J[:2, k]), fd[:2], rtol=5e-3)
    assert np.all(np.abs(np.asarray(J[:2])) > 0)


def test_reference_model_gives_the_residuals(fwd, truth):
    """With the sharp model as reference, predictions are the sharp metrics, the Jacobian the smooth one's."""
    sharp = make_forward(pdjax.setup(pdjax.load_scene("plate-impact", REDUCED)), steps=80, damage="sharp",
                         temperatures=Temperatures(0.0, 0.0, 0.0)).sized_for(
                             [{"speed": v} for v in SPEEDS])
    obj, b = _objective(fwd, truth)
    with_ref = inverse.Objective(fwd, obj.targets, obj.names, b, reference=sharp)
    z = transforms.to_unconstrained({"s00": S00, "alpha": ALPHA}, b)
    r, J, pred = obj.evaluate(z)[:3]
    r_s, J_s, pred_s = with_ref.evaluate(z)[:3]
    np.testing.assert_allclose(np.asarray(J_s), np.asarray(J), rtol=1e-12)  # same derivative, another program
    o = sharp.map({"speed": jnp.asarray(SPEEDS)}, {"s00": S00, "alpha": ALPHA})
    np.testing.assert_allclose(np.asarray(pred_s[:2]), np.asarray(o.perforation_radius), rtol=1e-12)
    assert np.any(np.asarray(pred_s) != np.asarray(pred))  # sharp and smooth metrics differ
    # the sharp radius is a whole number of open columns
    n_open = np.pi * np.asarray(pred_s[:2]) ** 2 / 5e-4**2
    np.testing.assert_allclose(n_open, np.round(n_open), atol=1e-9)
    # a fitted trend takes the smooth slope as its prior only for the radius rows (PRIOR_METRICS): the
    # deflections' rows start at 0 and are learned from the sharp points; smooth residuals keep every row
    radius_rows = [m == "perforation_radius" for _, m, _, _ in with_ref.rows]
    assert with_ref.prior_rows.tolist() == radius_rows == [True, True, False, False] and obj.prior_rows.all()
    res = inverse.calibrate(fwd, obj.targets, {"s00": S00, "alpha": ALPHA}, max_iter=0, reference=sharp,
                            jacobian_every=0, uncertainty="linear", objective=with_ref)
    prior = np.asarray(res.settings["jacobian_prior"])
    np.testing.assert_allclose(prior[:2], np.asarray(J_s)[:2], rtol=1e-9)  # the same point, the same derivative
    assert np.all(prior[2:] == 0.0) and np.any(np.asarray(J_s)[2:] != 0.0)


def test_many_points_in_one_call_match_one_by_one(fwd, truth):
    """`Objective.evaluate_many` (the survey's batched call) gives each point's residuals as `evaluate` does."""
    obj, b = _objective(fwd, truth)
    zs = [transforms.to_unconstrained({"s00": S00 * f, "alpha": ALPHA * g}, b) for f, g in ((1.05, 0.95), (0.9, 1.1))]
    r, ok = obj.evaluate_many(zs)
    assert r.shape == (2, 4) and ok.tolist() == [True, True]
    for k, z in enumerate(zs):
        np.testing.assert_allclose(r[k], np.asarray(obj.evaluate(z, jacobian=False).residuals), rtol=1e-9, atol=1e-9)
    assert not np.allclose(r[0], r[1])


def test_search_surveys_then_fits_each_basin(fwd, truth):
    """`inverse.search`: the survey's points (the start first) in one call, a local fit from each start it
    picks, every basin reported and the best returned; the summary lists the basins."""
    radii, _ = truth
    targets = [inverse.Target({"speed": v}, perforation_radius=r) for v, r in zip(SPEEDS, radii)]
    lines = []
    res = inverse.search(fwd, targets, {"s00": S00 * 1.2, "alpha": 0.2}, points=6, max_iter=2, log=lines.append)
    sv = res.settings["survey"]
    assert len(sv["points"]) == 7 and sv["points"][0] == {"s00": S00 * 1.2, "alpha": 0.2}
    assert lines[0].startswith("survey: 7 points over alpha 0-0.5; s00 ")
    basins = res.settings["basins"]
    assert 1 <= len(basins) <= 3 and res.loss == min(b["loss"] for b in basins)
    assert basins[res.settings["best_basin"]]["params"] == res.params
    assert all(b["start"] in sv["points"] for b in basins)
    assert res.settings["within_noise"][0] == res.settings["best_basin"]
    assert "survey of 7 points" in inverse.summary(res)


def test_search_after_a_first_fit_keeps_it_as_a_basin(fwd, truth):
    """`inverse.search(first=...)` (survey = "auto" after a misfit): the first fit is basin 1 with the
    start as its start, it counts towards max_basins, and no other basin starts from the start."""

    radii, _ = truth
    targets = [inverse.Target({"speed": v}, perforation_radius=r) for v, r in zip(SPEEDS, radii)]
    init, names = {"s00": S00 * 1.2, "alpha": 0.2}, ["alpha", "s00"]
    obj = inverse.Objective(fwd, targets, names, transforms.bounds_for(names, None))
    first = inverse.calibrate(fwd, targets, init, max_iter=2, objective=obj)
    res = inverse.search(fwd, targets, init, points=6, max_iter=2, objective=obj, first=first, max_basins=2)
    basins = res.settings["basins"]
    assert basins[0]["params"] == first.params and basins[0]["start"] == init and 1 <= len(basins) <= 2
    assert all(b["start"] != init and b["start"] in res.settings["survey"]["points"] for b in basins[1:])
    assert res.loss == min(b["loss"] for b in basins) and obj.scatter_fixed


@pytest.mark.parametrize("scale", [(1.0, 1.0), (1.3, 0.7)], ids=["fits: tol stops", "misfits: tol stalls"])
def test_tol_stops_a_trend_ranked_fit_only_where_the_trend_fits(fwd, truth, scale):
    """With a trend ranking the points, an improving step shorter than tol ends the fit only where the
    trend's chi^2 is inside its 95 % range: the radii of 300 and 320 m/s scaled by 1.3 and 0.7 fit no
    s00, and one small step there may be a plateau of the trend, not a minimum.  STALL small improving
    steps in a row end it as stalled, not converged."""
    radii, _ = truth
    targets = [inverse.Target({"speed": v, "alpha": ALPHA}, perforation_radius=r * f)
               for v, r, f in zip(SPEEDS, radii, scale)]
    res = inverse.calibrate(fwd, targets, {"s00": S00 * 1.02}, max_iter=4, tol=10.0, jacobian_every=0,
                            roughness=0.1, rank="trend", uncertainty="linear")
    if scale == (1.0, 1.0):
        assert res.converged and res.reason.startswith("relative parameter change"), res.reason
    else:
        assert not res.converged and res.reason.startswith("stalled: 3 improving steps"), res.reason
        assert res.iterations >= 3 and all(h.improved for h in res.history[-3:])  # not at the first small step
        assert 2 * res.settings["trend_loss"] > 3.84  # the trend misfits: chi^2 above its 95 % range


def test_calibration_recovers_self_consistent_targets(fwd, truth):
    """Targets from the same smooth model at a known s00: from 15 % off, Levenberg-Marquardt recovers it
    to 0.5 % in a few iterations, and its uncertainty estimate is of the size of the error.  (Two
    speeds this close cannot also separate alpha from s00 on this small plate: see test_inverse_twin.)"""
    radii, _ = truth
    targets = [inverse.Target({"speed": v, "alpha": ALPHA}, perforation_radius=r, label=f"{v:g} m/s")
               for v, r in zip(SPEEDS, radii)]
    seen = []
    res = inverse.calibrate(fwd, targets, {"s00": S00 * 1.15}, max_iter=8, tol=1e-4, callback=seen.append)
    assert [h.iteration for h in seen] == list(range(len(res.history)))
    assert res.converged and res.iterations < 8, res.reason
    assert res.loss < 1e-3 * res.history[0].loss
    assert all(h.wall_s > 0 and np.isfinite(h.grad_norm) for h in res.history)
    assert res.history[np.argmin([h.loss for h in res.history])].params == res.params  # the best point is returned
    assert abs(res.params["s00"] / S00 - 1) < 5e-3, res.params
    assert 0 < res.stderr["s00"] < 0.05 * S00 and np.all(np.isfinite(res.covariance))
    fig = inverse.history_figure(res, {"s00": S00}, pyplot=False)  # what a notebook shows
    loss_ax, s00_ax = fig.axes
    np.testing.assert_array_equal(loss_ax.get_lines()[0].get_ydata(), [h.loss for h in res.history])
    np.testing.assert_array_equal(s00_ax.get_lines()[0].get_ydata(), [h.params["s00"] for h in res.history])
    assert s00_ax.get_lines()[-1].get_ydata()[0] == S00  # the truth's line


def test_trend_calibration_differentiates_only_at_the_start(fwd, truth):
    """jacobian_every=0: one jacfwd at the start, then residual-only runs whose steps use a trend fitted
    through the points seen; it recovers s00 as the fully differentiated fit does."""
    radii, _ = truth
    targets = [inverse.Target({"speed": v, "alpha": ALPHA}, perforation_radius=r) for v, r in zip(SPEEDS, radii)]
    res = inverse.calibrate(fwd, targets, {"s00": S00 * 1.15}, max_iter=10, tol=1e-4, jacobian_every=0,
                            roughness=0.01)
    kinds = [h.jacobian for h in res.history]
    assert kinds[0] == "automatic differentiation" and set(kinds[1:]) == {"fitted"}, kinds
    assert "compilation" in res.history[0].note and "compilation" in res.history[1].note
    assert res.converged, res.reason
    assert abs(res.params["s00"] / S00 - 1) < 5e-3, res.params
    assert res.settings["jacobian_every"] == 0
    with pytest.raises(ValueError, match="jacobian_every"):
        inverse.calibrate(fwd, targets, {"s00": S00}, jacobian_every=-1)


def test_the_uncertainty_map_confirms_a_smooth_fit(fwd, truth):
    """uncertainty = "map" on the smooth model, one target fitted exactly: the loss mapped around the
    estimate (rings of two directions for one parameter, each one batched call reported to the callback)
    rises at least as the Gauss-Newton covariance says (2 at 2 sigma; more where the radius bends), so
    the reported sigma stays the linearised one: the map widens only where the loss says so."""
    radii, _ = truth
    targets = [inverse.Target({"speed": SPEEDS[0], "alpha": ALPHA}, perforation_radius=radii[0])]
    seen = []
    res = inverse.calibrate(fwd, targets, {"s00": S00 * 1.05}, max_iter=8, tol=1e-4, uncertainty="map",
                            callback=seen.append)
    assert res.converged and abs(res.params["s00"] / S00 - 1) < 1e-4, (res.reason, res.params)
    unc = res.settings["uncertainty"]
    rings = [h for h in seen if h.jacobian == "map"]
    assert unc["rule"] == "map" and unc["closed"] and len(rings) >= 1 and all(h.iteration == -1 for h in rings)
    sizes = [int(h.note.split()[2]) for h in rings]  # "uncertainty map: N points in one call, ..."
    assert sizes[0] == 2 and len(unc["points"]) == 1 + sum(sizes)  # the estimate, then each ring's open directions
    assert [q["sigmas"] for q in unc["points"][1:3]] == [2.0, 2.0]
    rise = [q["rise"] for q in unc["points"][1:3]]
    assert all(1.5 < r < 20.0 for r in rise), rise
    assert res.stderr["s00"] == pytest.approx(unc["linear_stderr"]["s00"], rel=1e-9)
    assert "the loss mapped at" in inverse.summary(res)


def test_a_deferred_map_is_the_map_the_fit_would_have_made(fwd, truth):
    """map_below: a fit whose loss ends above it keeps its linearised covariance and says the map is
    deferred; `inverse.map_uncertainty` then maps it at the same point, from the same covariance and loss,
    so it gives what uncertainty = "map" gives at the fit's end (the global stage maps only the basins it
    reports this way)."""
    radii, _ = truth
    targets = [inverse.Target({"speed": SPEEDS[0], "alpha": ALPHA}, perforation_radius=radii[0] * 1.01)]
    obj = inverse.Objective(fwd, targets, ["s00"], transforms.bounds_for(["s00"], None))
    kw = dict(max_iter=3, tol=1e-4, uncertainty="map", objective=obj)
    now = inverse.calibrate(fwd, targets, {"s00": S00 * 1.05}, **kw)
    later = inverse.calibrate(fwd, targets, {"s00": S00 * 1.05}, map_below=-np.inf, **kw)
    assert later.params == now.params and later.loss == now.loss  # the map changes no iteration
    unc = later.settings["uncertainty"]
    assert unc["rule"] == "linear" and unc["deferred"].startswith("map: loss")
    assert later.stderr["s00"] == pytest.approx(unc["linear_stderr"]["s00"], rel=1e-12)
    mapped = inverse.map_uncertainty(later, obj)
    np.testing.assert_allclose(mapped.covariance, now.covariance, rtol=1e-9)
    assert mapped.settings["uncertainty"]["rule"] == "map" and "deferred" not in mapped.settings["uncertainty"]
    assert [q["rise"] for q in mapped.settings["uncertainty"]["points"]] == pytest.approx(
        [q["rise"] for q in now.settings["uncertainty"]["points"]], rel=1e-9, abs=1e-9)
    assert mapped.wall_s > later.wall_s and inverse.map_uncertainty(mapped, obj) is mapped  # mapped once


def test_calibration_with_an_optax_optimizer(fwd, truth):
    import optax
    radii, _ = truth
    targets = [inverse.Target({"speed": v}, perforation_radius=r) for v, r in zip(SPEEDS, radii)]
    res = inverse.calibrate(fwd, targets, {"s00": S00 * 1.1}, optax.adam(0.05), max_iter=3)
    losses = [h.loss for h in res.history]
    assert len(losses) == 4 and res.loss == min(losses) < 0.5 * losses[0]  # adam moves downhill on s00 alone


def test_calibration_errors(fwd, truth):
    radii, _ = truth
    targets = [inverse.Target({"speed": 300.0}, perforation_radius=radii[0])]
    with pytest.raises(KeyError, match="cannot calibrate 'S00'"):
        inverse.calibrate(fwd, targets, {"S00": 0.006})
    with pytest.raises(KeyError, match="'speed' is both calibrated and set per target"):
        inverse.calibrate(fwd, targets, {"speed": 310.0})
    with pytest.raises(ValueError, match="init is empty"):
        inverse.calibrate(fwd, targets, {})
    unstable = fwd.replace(steps=60)  # dt 7x the stability limit: the plate explodes (finite, at 1e10 m/s)
    with pytest.raises(inverse.CalibrationError, match="blew up at the starting point"):
        inverse.calibrate(unstable, targets, {"dt": 1e-6}, bounds={"dt": (1e-9, 1e-4)}, max_iter=0)


TOML = """
scene = "plate-impact"
set = ["target.radius=0.004", "clamp.0.radius=0.003", "damage.width=0.3"]
steps = 60
gradient = "full"
residuals = "smooth"

[parameters]
s00 = {{ init = {s00} }}
alpha = {{ init = 0.2 }}

[optimizer]
max_iter = 1

[truth]
s00 = 0.00627
alpha = 0.25

[[target]]
speed = 300.0
perforation_radius = 7.0e-4
label = "300 m/s"

[[target]]
speed = 320.0
perforation_radius = 9.0e-4
"""


def test_cli_calibrate_writes_history_and_plot(tmp_path, capsys):
    p = tmp_path / "fit.toml"
    p.write_text(TOML.format(s00=0.006))
    rc = main(["calibrate", str(p), "--history", str(tmp_path / "h.json"), "--plot", str(tmp_path / "h.png")])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "iter   0" in out and "iter   1" in out and "true 0.00627" in out, out
    assert re.search(r"s00 += [0-9.e-]+ \+- [0-9.e-]+", out), out
    h = json.loads((tmp_path / "h.json").read_text())
    assert len(h["history"]) == 2 and set(h["params"]) == {"s00", "alpha"} and h["settings"]["steps"] == 60
    # the default model: the mean over DEFAULT_IMPACT_POINTS sphere centres at sub-lattice offsets
    from inverse.spec import DEFAULT_IMPACT_POINTS
    assert f"each the mean over {DEFAULT_IMPACT_POINTS} impact points" in out, out
    assert h["settings"]["impact_points"]["members"] == DEFAULT_IMPACT_POINTS
    assert len(h["settings"]["impact_points"]["members_at_best"][0]) == DEFAULT_IMPACT_POINTS
    assert all(k in h["history"][0] for k in ("loss", "params", "grad_norm", "wall_s"))
    assert (tmp_path / "h.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_calibrate_reads_settled_sharp_residuals(tmp_path, capsys):
    """residuals = "sharp" (the default) with residual_steps = "settled": the sharp model runs until each
    target's radius held, capped at the scene's run.steps, and the header says over how many steps.
    The first target also gives an energy history: two more rows, one per window."""
    p = tmp_path / "fit.toml"
    text = TOML.format(s00=0.006).replace('residuals = "smooth"', 'residual_steps = "settled"')
    text = text.replace('label = "300 m/s"', 'label = "300 m/s"\nabsorbed_energy_history = [0.5, 2.0]\n'
                        'history_steps = [20, 50]')
    p.write_text(text.replace('"damage.width=0.3"]', '"damage.width=0.3", "run.steps=200"]'))
    rc = main(["calibrate", str(p), "--max-iter", "0", "--history", str(tmp_path / "h.json"),
               "--plot", str(tmp_path / "h.png")])
    out = capsys.readouterr().out
    assert rc == 0, out
    m = re.search(r"residual horizon: (\d+) steps .*cap 200\): [^;]*speed 300[^:;]*: (settled at step \d+|still changing)",
                  out)
    assert m, out
    h = json.loads((tmp_path / "h.json").read_text())
    assert h["settings"]["residual_steps"] == int(m.group(1)) <= 200 and h["settings"]["steps"] == 60
    assert h["settings"]["residuals"] == "sharp" and h["settings"]["residual_rule"] == "settled"
    assert h["settings"]["settling"].startswith(f"{m.group(1)} steps (the radius checked every")
    assert f"residuals of the sharp model over {m.group(1)} steps, Jacobian of the smooth one over 60" in out
    assert [r["metric"] for r in h["rows"]] == ["perforation_radius"] * 2 + ["absorbed_energy_history"] * 2
    assert [r["measured"] for r in h["rows"][2:]] == [0.5, 1.5]
    assert re.search(r"300 m/s +work, steps 0-20 +0\.5 J +[0-9.]+ J", out) and "work, steps 20-50" in out, out


def test_cli_calibrate_reports_bad_files(tmp_path, capsys):
    p = tmp_path / "fit.toml"
    p.write_text(TOML.format(s00=-0.006))
    assert main(["calibrate", str(p)]) == 2  # bad input: 2, and the field named
    assert "parameters.s00.init = -0.006: must lie strictly inside its bounds (0, inf)" in capsys.readouterr().err
    p.write_text(TOML.format(s00=0.006).replace("speed = 320.0", "speeed = 320.0"))
    assert main(["calibrate", str(p)]) == 2
    assert "target 2: unknown field 'speeed'" in capsys.readouterr().err
