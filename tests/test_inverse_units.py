"""The pieces of `inverse` that need no impact simulation: transforms, targets, the calibration file,
and Levenberg-Marquardt as an optax transformation on analytic least-squares problems."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from inverse import transforms
from inverse.calibrate import Result
from inverse.report import summary
from inverse.optimizers import fit_trend, levenberg_marquardt, local_trends
from inverse.spec import SpecError, default_steps, load_spec, residual_horizon
from inverse.targets import Target, history_bounds, last_history_step, row_names, sigmas
from inverse.uncertainty import (MAP_RISE, directions, ensemble_covariance, misfit_scale, posterior_map, precision_from_sigmas,
                                 probe_long_axis, wider)


def test_transforms_round_trip_and_stay_inside_bounds():
    b = transforms.bounds_for(["s00", "alpha", "indenter_stiffness"], {"indenter_stiffness": (1e17, 1e21)})
    theta = {"s00": 0.00627, "alpha": 0.25, "indenter_stiffness": 3e19}
    z = transforms.to_unconstrained(theta, b)
    back = transforms.to_physical(z, b)
    for k in theta:
        np.testing.assert_allclose(float(back[k]), theta[k], rtol=1e-12)
    far = transforms.to_physical({"s00": jnp.asarray(-50.0), "alpha": jnp.asarray(40.0),
                                  "indenter_stiffness": jnp.asarray(-40.0)}, b)
    assert 0 < float(far["s00"]) and 0 <= float(far["alpha"]) <= 1 and 1e17 <= float(far["indenter_stiffness"]) <= 1e21
    d = transforms.jacobian_diag(z, b)
    np.testing.assert_allclose(float(d["s00"]), 0.00627, rtol=1e-12)  # d exp(z)/dz
    np.testing.assert_allclose(float(d["alpha"]), 0.25 * 0.75, rtol=1e-12)  # sigmoid'


@pytest.mark.parametrize("bounds, init, match", [
    ({"alpha": (0.5, 0.2)}, {"alpha": 0.3}, "lower < upper"),
    ({"s00": (-math.inf, 1.0)}, {"s00": 0.1}, "finite lower"),
    ({"k": (0, 1)}, {"s00": 0.1}, "not calibrated"),
    (None, {"alpha": 0.0}, "strictly inside"),
    (None, {"s00": -0.001}, "strictly inside"),
])
def test_transform_errors_name_the_parameter(bounds, init, match):
    with pytest.raises((ValueError, KeyError), match=match):
        b = transforms.bounds_for(sorted(init), bounds)
        transforms.to_unconstrained(init, b)


def test_target_checks_and_default_sigmas():
    with pytest.raises(KeyError, match="'velocity' is not a parameter"):
        Target({"velocity": 200.0}, perforation_radius=1e-3)
    with pytest.raises(ValueError, match="give perforation_radius"):
        Target({"speed": 200.0})
    with pytest.raises(ValueError, match="radius_sigma = -1"):
        Target({"speed": 200.0}, perforation_radius=1e-3, radius_sigma=-1)
    with pytest.raises(ValueError, match="perforation_radius = nan"):
        Target({"speed": 200.0}, perforation_radius=float("nan"))
    t = [Target({"speed": 200.0}, perforation_radius=2e-3, back_face_deflection=1e-4),
         Target({"speed": 300.0}, perforation_radius=3e-3, radius_sigma=1e-5)]
    rows = sigmas(t, 5e-4)
    assert [(i, m) for i, m, _, _ in rows] == [(0, "perforation_radius"), (1, "perforation_radius"),
                                               (0, "back_face_deflection")]
    # one lattice column more changes r = sqrt(n a^2 / pi) by about a^2 / (2 pi r)
    n = math.pi * 2e-3**2 / 5e-4**2
    np.testing.assert_allclose(rows[0][3], math.sqrt((n + 1) * 5e-4**2 / math.pi) - 2e-3, rtol=0.02)
    assert rows[1][3] == 1e-5 and rows[2][3] == pytest.approx(5e-6)
    # fractions: rows after the lengths, default sigma one node in N
    t = [Target({"speed": 200.0}, ejected_fraction=0.02, mean_damage=0.1, damage_sigma=1e-3),
         Target({"speed": 300.0}, perforation_radius=2e-3)]
    rows = sigmas(t, 5e-4, nodes=4000)
    assert [(i, m, s) for i, m, _, s in rows][1:] == [(0, "ejected_fraction", 1 / 4000), (0, "mean_damage", 1e-3)]
    with pytest.raises(ValueError, match="ejected_fraction without ejected_sigma needs the node count"):
        sigmas(t, 5e-4)
    with pytest.raises(ValueError, match=r"ejected_fraction = 1.5: must be >= 0 and <= 1 \(a fraction\)"):
        Target({"speed": 200.0}, ejected_fraction=1.5)
    with pytest.raises(ValueError, match="damage_sigma = 0"):
        Target({"speed": 200.0}, mean_damage=0.1, damage_sigma=0)
    # energies (J): rows last, default sigma 5 % of the value, not bounded by 1
    t = [Target({"speed": 200.0}, perforation_radius=2e-3, absorbed_energy=12.0),
         Target({"speed": 300.0}, absorbed_energy=20.0, energy_sigma=0.5)]
    rows = sigmas(t, 5e-4)
    assert [(i, m, s) for i, m, _, s in rows][1:] == [(0, "absorbed_energy", pytest.approx(0.6)),
                                                      (1, "absorbed_energy", 0.5)]
    with pytest.raises(ValueError, match=r"absorbed_energy = -1.0: must be >= 0 \(joules\)"):
        Target({"speed": 200.0}, absorbed_energy=-1.0)
    with pytest.raises(ValueError, match="absorbed_energy = 0.0 without energy_sigma: give energy_sigma"):
        sigmas([Target({"speed": 200.0}, absorbed_energy=0.0)], 5e-4)


def test_an_energy_history_gives_one_row_per_window():
    h = Target({"speed": 200.0}, absorbed_energy_history=[0.2, 2.2, 6.4], history_steps=[28, 56, 84], label="h")
    t = [h, Target({"speed": 300.0}, perforation_radius=2e-3),
         Target({"speed": 400.0}, absorbed_energy_history=[1.0, -0.5], history_steps=[10, 30], history_sigma=[0.1, 0.2])]
    rows = sigmas(t, 5e-4)
    # after every other metric, target by target; the work done in each window (from step 0), default
    # sigma 0.1 % of the series' largest |value|, given sigmas window by window
    assert [(i, m) for i, m, _, _ in rows] == [(1, "perforation_radius")] + [(0, "absorbed_energy_history")] * 3 + [
        (2, "absorbed_energy_history")] * 2
    np.testing.assert_allclose([v for _, _, v, _ in rows[1:]], [0.2, 2.0, 4.2, 1.0, -1.5], rtol=1e-12)
    np.testing.assert_allclose([s for *_, s in rows[1:]], [6.4e-3] * 3 + [0.1, 0.2], rtol=1e-12)
    assert h.windows() == [(0, 28), (28, 56), (56, 84)] and h.history_steps == (28, 56, 84)
    assert row_names(t, rows) == ["perforation_radius", "work, steps 0-28", "work, steps 28-56", "work, steps 56-84",
                                  "work, steps 0-10", "work, steps 10-30"]
    assert history_bounds(t) == [(0, 28), (28, 56), (56, 84), (0, 10), (10, 30)] and last_history_step(t) == 84
    one = sigmas([Target({"speed": 200.0}, absorbed_energy_history=[1.0, 3.0], history_steps=[5, 9],
                         history_sigma=0.05)], 5e-4)
    assert [s for *_, s in one] == [0.05, 0.05]


def test_the_summary_names_each_history_window():
    t = [Target({"speed": 200.0}, perforation_radius=2e-3, absorbed_energy_history=[0.2, 2.2], history_steps=[28, 56],
                label="200 m/s")]
    rows = sigmas(t, 5e-4)
    res = Result(names=["s00"], params={"s00": 0.006}, stderr={"s00": 1e-4}, covariance=np.eye(1), loss=1.0,
                 predictions=[2.1e-3, 0.25, 1.9], rows=rows, history=[], converged=True, reason="test", wall_s=1.0,
                 targets=t)
    lines = summary(res).splitlines()[-3:]
    assert lines[0].split()[:3] == ["200", "m/s", "perforation_radius"]
    assert lines[1].split()[2:] == ["work,", "steps", "0-28", "0.2", "J", "0.25", "J", f"{0.05 / 2.2e-3:+.2f}"]
    assert lines[2].split()[2:] == ["work,", "steps", "28-56", "2", "J", "1.9", "J", f"{-0.1 / 2.2e-3:+.2f}"]


def test_the_summary_says_what_the_map_found():
    """With uncertainty = "map": the sigmas before and after, whether the map closed, and the span of
    the mapped points within the 95 % region (loss within 3 of the lowest, a point below the estimate's
    included)."""
    t = [Target({"speed": 200.0}, perforation_radius=2e-3)]
    pts = [{"sigmas": 0.0, "params": {"alpha": 0.3, "s00": 0.006}, "rise": 0.0},
           {"sigmas": 2.0, "params": {"alpha": 0.2, "s00": 0.007}, "rise": 1.0},
           {"sigmas": 4.0, "params": {"alpha": 0.01, "s00": 0.009}, "rise": -0.5},
           {"sigmas": 2.0, "params": {"alpha": 0.4, "s00": 0.005}, "rise": 2.6}]
    unc = {"rule": "map", "linear_stderr": {"alpha": 0.03, "s00": 1e-4}, "stderr": {"alpha": 0.4, "s00": 1e-3},
           "closed": False, "points": pts}
    res = Result(names=["alpha", "s00"], params={"alpha": 0.3, "s00": 0.006}, stderr=unc["stderr"],
                 covariance=np.eye(2), loss=1.0, predictions=[2.1e-3], rows=sigmas(t, 5e-4), history=[],
                 converged=True, reason="test", wall_s=1.0, targets=t, settings={"uncertainty": unc})
    text = summary(res)
    assert "the loss mapped at 3 points around the estimate gives the posterior's sigmas (alpha 0.03 -> 0.4, " \
           "s00 0.0001 -> 0.001); the loss has not risen by 4.5" in text
    assert "2 of the 3 mapped points are within the 95 % region (loss within 3 of the lowest); with the " \
           "estimate, they span alpha 0.01-0.3, s00 0.006-0.009" in text
    pts[2]["rise"] = -3.5  # the estimate is now outside the region
    assert "1 of the 3 mapped points are within the 95 % region" not in summary(res)
    pts[1]["rise"] = -3.0
    assert "2 of the 3 mapped points are within the 95 % region (loss within 3 of the lowest); they span " \
           "alpha 0.01-0.2, s00 0.007-0.009" in summary(res)


@pytest.mark.parametrize("fields, match", [
    ({"absorbed_energy_history": [1.0, 2.0]}, "absorbed_energy_history needs history_steps"),
    ({"history_steps": [5]}, "history_steps = \\[5\\] without absorbed_energy_history"),
    ({"absorbed_energy_history": [1.0, 2.0], "history_steps": [5]},
     "history_steps = \\[5\\]: must be a list of 2 steps"),
    ({"absorbed_energy_history": [1.0, 2.0], "history_steps": [5, 5]}, "history_steps\\[1\\] = 5: must be larger"),
    ({"absorbed_energy_history": [1.0, 2.0], "history_steps": [0, 5]}, "history_steps\\[0\\] = 0: must be a positive"),
    ({"absorbed_energy_history": [1.0, 2.0], "history_steps": [5, 7.5]}, "history_steps\\[1\\] = 7.5"),
    ({"absorbed_energy_history": "1 2", "history_steps": [5, 7]}, "absorbed_energy_history = '1 2': must be a list"),
    ({"absorbed_energy_history": [], "history_steps": []}, "absorbed_energy_history = \\[\\]: must be a list"),
    ({"absorbed_energy_history": [1.0, math.inf], "history_steps": [5, 7]}, "absorbed_energy_history\\[1\\] = inf"),
    ({"absorbed_energy_history": [1.0, 2.0], "history_steps": [5, 7], "history_sigma": [0.1]},
     "history_sigma = \\[0.1\\]: must be one number .* or a list of 2"),
    ({"absorbed_energy_history": [1.0, 2.0], "history_steps": [5, 7], "history_sigma": [0.1, 0.0]},
     "history_sigma\\[1\\] = 0.0: must be > 0"),
    ({"absorbed_energy_history": [1.0, 2.0], "history_steps": [5, 7], "history_sigma": -1.0}, "history_sigma = -1.0"),
])
def test_energy_history_errors_name_the_field(fields, match):
    with pytest.raises(ValueError, match="target 'x': " + match):
        Target({"speed": 200.0}, label="x", **fields)


def _lm_loop(residual, z, opt, iters):
    state = opt.init(z)
    jac = jax.jacfwd(residual)
    losses = []
    for _ in range(iters):
        r, J = residual(z), jac(z)
        loss = 0.5 * float(r @ r)
        losses.append(loss)
        upd, state = opt.update(J.T @ r, state, z, value=jnp.asarray(loss), jacobian=J, residuals=r)
        z = optax.apply_updates(z, upd)
    return z, losses, state


def test_levenberg_marquardt_solves_rosenbrock():
    # residuals (1 - x, 10 (y - x^2)): minimum 0 at (1, 1), a curved valley a gradient method crawls along
    res = lambda z: jnp.stack([1 - z[0], 10 * (z[1] - z[0] ** 2)])
    z, losses, _ = _lm_loop(res, jnp.array([-1.2, 1.0]), levenberg_marquardt(), 40)
    np.testing.assert_allclose(np.asarray(z), [1.0, 1.0], atol=1e-8)
    best = np.minimum.accumulate(losses)
    assert best[-1] < 1e-16
    z_adam, adam_losses, _ = _lm_loop(res, jnp.array([-1.2, 1.0]), optax.with_extra_args_support(optax.adam(0.05)), 40)
    assert min(adam_losses) > 1e3 * best[-1]  # the Gauss-Newton model is what makes few iterations enough


def test_levenberg_marquardt_returns_to_the_best_point_after_a_bad_step():
    # exact linear model: one undamped step lands on the solution
    A = jnp.array([[2.0, 0.0], [0.0, 0.5], [1.0, 1.0]])
    b = jnp.array([1.0, 2.0, 0.0])
    res = lambda z: A @ z - b
    opt = levenberg_marquardt(damping=0.0, max_step=10.0)
    z0 = jnp.zeros(2)
    state = opt.init(z0)
    r, J = res(z0), A
    upd, state = opt.update(J.T @ r, state, z0, value=0.5 * r @ r, jacobian=J, residuals=r)
    z1 = z0 + upd
    np.testing.assert_allclose(np.asarray(z1), np.linalg.lstsq(np.asarray(A), np.asarray(b), rcond=None)[0], rtol=1e-10)
    # pretend z1 was worse (e.g. the run blew up): the next step starts again from z0, more damped
    upd, state2 = opt.update(J.T @ r, state, z1, value=jnp.inf, jacobian=J * 0, residuals=r * 0)
    z2 = z1 + upd
    assert not bool(state2.accepted) and float(state2.damping) > float(state.damping)
    np.testing.assert_allclose(np.asarray(state2.best_params), np.asarray(z0))
    # the trust radius shrinks to a quarter of the rejected step
    np.testing.assert_allclose(float(jnp.linalg.norm(z2 - z0)), 0.25 * float(jnp.linalg.norm(z1 - z0)), rtol=1e-12)


def test_fit_trend_is_the_prior_alone_then_the_regression():
    rng = np.random.default_rng(3)
    A, c0 = rng.standard_normal((3, 2)), rng.standard_normal(3)
    prior = rng.standard_normal((3, 2))
    # one point at the reference: its residuals and the prior
    c, J = fit_trend(np.zeros((1, 2)), c0[None], np.ones(1), prior, 0.01)
    np.testing.assert_allclose(c, c0, rtol=1e-12)
    np.testing.assert_allclose(J, prior, rtol=1e-12)
    # exact linear data at many points: the map itself, whatever the (weak) prior
    dz = rng.standard_normal((12, 2))
    R = c0 + dz @ A.T
    c, J = fit_trend(dz, R, np.ones(12), prior, 1e-12)
    np.testing.assert_allclose(J, A, rtol=1e-8)
    np.testing.assert_allclose(c, c0, rtol=1e-8)
    # rough data (the trend plus jumps of +-0.3): the fitted slope stays within the jumps' size of the trend
    noisy = R + 0.3 * rng.choice([-1.0, 1.0], size=R.shape)
    _, Jn = fit_trend(dz, noisy, np.ones(12), prior, 1e-12)
    assert np.abs(Jn - A).max() < 0.3, Jn - A
    # a strong prior wins
    _, Jp = fit_trend(dz, R, np.ones(12), prior, 1e8)
    np.testing.assert_allclose(Jp, prior, atol=1e-5)
    with pytest.raises(ValueError, match="shapes"):
        fit_trend(dz, R[:3], np.ones(12), prior, 0.1)
    with pytest.raises(ValueError, match="weights"):
        fit_trend(dz, R, np.zeros(12), prior, 0.1)


def test_levenberg_marquardt_steps_back_with_the_revised_best_jacobian():
    """After a rejected step the caller's revised Jacobian at the best point sets the next step."""
    A = jnp.array([[2.0, 0.0], [0.0, 0.5], [1.0, 1.0]])
    b = jnp.array([1.0, 2.0, 0.0])
    opt = levenberg_marquardt(damping=0.0, max_step=100.0)
    z0 = jnp.zeros(2)
    r0 = A @ z0 - b
    wrong = jnp.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])  # a poor model of A
    state = opt.init(z0)
    upd, state = opt.update(wrong.T @ r0, state, z0, value=0.5 * r0 @ r0, jacobian=wrong, residuals=r0)
    z1 = z0 + upd
    r1 = A @ z1 - b
    assert 0.5 * float(r1 @ r1) > 0.5 * float(r0 @ r0)  # the poor model's step is rejected
    upd, s_kept = opt.update(None, state, z1, value=0.5 * r1 @ r1, jacobian=wrong, residuals=r1)
    upd2, s_rev = opt.update(None, state, z1, value=0.5 * r1 @ r1, jacobian=wrong, residuals=r1,
                             best_jacobian=A, best_residuals=r0)
    np.testing.assert_allclose(np.asarray(s_kept.jtj), np.asarray(wrong.T @ wrong))
    np.testing.assert_allclose(np.asarray(s_rev.jtj), np.asarray(A.T @ A))
    # both go back to z0; the revised one heads for the true least-squares solution
    sol = np.linalg.lstsq(np.asarray(A), np.asarray(b), rcond=None)[0]
    step = np.asarray(z1 + upd2 - z0)
    cos = step @ sol / (np.linalg.norm(step) * np.linalg.norm(sol))
    assert cos > 0.999, cos


def test_local_trends_rank_by_the_trend_not_the_luckiest_point():
    """A rough objective: two residual rows linear in z (least-squares point z* = (0.3, -0.2)) plus
    jumps of +-1.5 (the radius opening a whole group of columns).  The raw loss is lowest at a point
    whose jump happened to cancel its residuals; the trend's loss is lowest next to z*."""
    A = np.array([[4.0, 1.0], [-1.0, 3.0]])
    zs = np.array([0.3, -0.2])
    rng = np.random.default_rng(7)
    Z = zs + rng.uniform(-0.4, 0.4, size=(25, 2))
    R = (Z - zs) @ A.T + 1.5 * rng.choice([-1.0, 1.0], size=(25, 2))
    lucky = np.argmax(np.linalg.norm(Z - zs, axis=1))  # the point farthest from z*: make it look perfect
    R[lucky] = 0.0
    C, J = local_trends(Z, R, np.zeros((2, 2)), 0.1)
    assert C.shape == (25, 2) and J.shape == (25, 2, 2)
    raw, trend = 0.5 * np.sum(R ** 2, axis=1), 0.5 * np.sum(C ** 2, axis=1)
    assert np.argmin(raw) == lucky
    b = np.argmin(trend)
    assert np.linalg.norm(Z[b] - zs) < 0.15, (Z[b], zs)
    assert trend[lucky] > 1.0  # the neighbours' residuals revise the lucky point's value
    assert np.linalg.norm(J[b] - A) < 0.8 * np.linalg.norm(A)  # the data, not the (zero) prior, set the slope
    # a point without neighbours inside the kernel keeps its own residuals
    Zf = np.vstack([Z, [5.0, 5.0]])
    Rf = np.vstack([R, [0.7, -0.1]])
    C2, _ = local_trends(Zf, Rf, np.zeros((2, 2)), 0.1)
    np.testing.assert_allclose(C2[-1], [0.7, -0.1], atol=1e-9)


def test_levenberg_marquardt_follows_the_callers_ranking():
    """With best_params the caller decides which point is best: naming the new point accepts it; naming
    an older one steps from there, more damped, with the Jacobian the caller gives for it."""
    A = jnp.array([[2.0, 0.0], [0.0, 0.5], [1.0, 1.0]])
    b = jnp.array([1.0, 2.0, 0.0])
    opt = levenberg_marquardt(damping=1e-2, max_step=100.0)
    z0 = jnp.zeros(2)
    r0 = A @ z0 - b
    state = opt.init(z0)
    upd, state = opt.update(None, state, z0, value=0.5 * r0 @ r0, jacobian=A, residuals=r0, best_params=z0)
    assert bool(state.accepted)
    z1 = z0 + upd
    r1 = A @ z1 - b
    # a lower loss at z1, but the caller still ranks z0 best: the state returns to z0, damping grows
    upd, s_old = opt.update(None, state, z1, value=0.0 * r1 @ r1, jacobian=A, residuals=r1,
                            best_jacobian=A, best_residuals=r0, best_params=z0)
    assert not bool(s_old.accepted) and float(s_old.damping) > float(state.damping)
    np.testing.assert_allclose(np.asarray(s_old.best_params), np.asarray(z0))
    # the caller ranks z1 best: accepted, the next step starts there
    upd, s_new = opt.update(None, state, z1, value=0.5 * r1 @ r1, jacobian=A, residuals=r1, best_params=z1)
    assert bool(s_new.accepted) and float(s_new.damping) < float(state.damping)
    np.testing.assert_allclose(np.asarray(s_new.best_params), np.asarray(z1))


def _quadratic(cov_true, best=0.3):
    """A loss whose exact covariance is cov_true: best + 0.5 z^T cov_true^-1 z, and a record of its calls."""
    P = np.linalg.inv(cov_true)
    calls = []

    def loss(z):
        calls.append(np.asarray(z))
        return best + 0.5 * float(z @ P @ z)
    return loss, calls


def test_probes_keep_a_covariance_the_loss_confirms_and_never_narrow():
    cov = np.array([[0.04, 0.01], [0.01, 0.01]])
    loss, calls = _quadratic(cov)
    pr = probe_long_axis(loss, np.zeros(2), cov, 0.3)
    assert pr.stretch == 1.0 and pr.closed == (True, True) and len(calls) == 2  # rise 2 at +-2 sigma exactly
    assert np.allclose(pr.cz, cov)
    loss, calls = _quadratic(cov / 4)  # the loss is steeper than the covariance says: kept, not narrowed
    pr = probe_long_axis(loss, np.zeros(2), cov, 0.3)
    assert pr.stretch == 1.0 and np.allclose(pr.cz, cov) and len(calls) == 2


def test_probes_widen_the_long_axis_to_the_loss_and_keep_the_others():
    w, U = np.array([0.01, 0.04]), np.array([[1.0, 1.0], [-1.0, 1.0]]) / math.sqrt(2)
    cov = U @ np.diag(w) @ U.T
    true = U @ np.diag([0.01, 9 * 0.04]) @ U.T  # the long axis is 3x longer than the linearisation says
    loss, calls = _quadratic(true)
    pr = probe_long_axis(loss, np.zeros(2), cov, 0.3)
    # rises 0.22, 0.89, 3.6 at 2, 4, 8 sigma: sqrt(rise) is linear in the step, so the crossing is exact
    assert [abs(s) for s, _, _ in pr.probes] == [2, 4, 8, 2, 4, 8]
    assert pr.stretch == pytest.approx(3.0) and pr.closed == (True, True)
    assert np.allclose(pr.cz, true)
    # a one-sided valley: the farther crossing sets the axis
    loss1, _ = _quadratic(true)
    pr = probe_long_axis(lambda z: loss1(z) if z @ U[:, 1] > 0 else 0.3 + 50 * float(z @ z), np.zeros(2), cov, 0.3)
    assert pr.stretch == pytest.approx(3.0) and len(pr.probes) == 4


def test_probes_report_an_open_valley_and_take_failed_runs_as_steep():
    cov = np.diag([0.04, 0.01])
    pr = probe_long_axis(lambda z: 0.3, np.zeros(2), cov, 0.3, max_stretch=8.0)  # flat: never rises
    assert pr.closed == (False, False) and pr.stretch == 8.0 and len(pr.probes) == 8  # 2, 4, 8, 16 each side
    assert np.allclose(pr.cz, np.diag([0.04 * 64, 0.01]))
    pr = probe_long_axis(lambda z: math.nan, np.zeros(2), cov, 0.3)  # every run blew up: the valley ends there
    assert pr.stretch == 1.0 and pr.closed == (True, True) and np.allclose(pr.cz, cov)
    pr = probe_long_axis(lambda z: 0.3, np.zeros(2), np.full((2, 2), np.inf), 0.3)  # nothing to probe
    assert pr.probes == [] and pr.stretch == 1.0


def _batched_quadratic(cov, centre=(0.0, 0.0), floor=0.3):
    """A loss 0.5 (z - centre) cov^-1 (z - centre) + floor over points [P, 2], recording each call's size."""
    inv, c, calls = np.linalg.inv(cov), np.asarray(centre), []

    def losses(zs):
        calls.append(len(zs))
        d = np.asarray(zs) - c
        return floor + 0.5 * np.einsum("pi,ij,pj->p", d, inv, d)

    return losses, calls


def test_the_map_finds_a_valley_turned_away_from_the_covariance_and_its_offset():
    cov = np.diag([0.04, 0.0025])
    t = 0.3  # the valley is 17 degrees off the covariance's axes and 3x as long
    R = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
    true = R @ np.diag([9 * 0.04, 0.01]) @ R.T
    losses, calls = _batched_quadratic(true)
    pm = posterior_map(losses, np.zeros(2), cov, 0.3)
    np.testing.assert_allclose(pm.cz, true, rtol=1e-8)  # each crossing is exact for a quadratic
    assert calls[:2] == [8, 8] and all(a >= b for a, b in zip(calls, calls[1:]))  # rings, closing directions
    assert pm.closed and len(pm.points) == 1 + sum(calls) and pm.lowest_rise > 0
    m = np.array([0.3, 0.05])  # the same valley, its minimum set off from the estimate
    losses, _ = _batched_quadratic(true, centre=m)
    pm = posterior_map(losses, np.zeros(2), cov, float(losses(np.zeros((1, 2)))[0]))
    assert pm.lowest_rise == 0.0  # a ring point is lower than the estimate
    assert m @ np.linalg.solve(pm.cz, m) < 1.0  # the minimum is within 1 sigma of the estimate
    assert np.all(np.linalg.eigvalsh(pm.cz - true) >= 0)  # and the valley's own width is kept


def test_the_map_keeps_a_valley_open_on_one_side_open():
    """A loss that rises along one axis on one side only: that line takes its farther side, open, so its
    sigma is the map's lower bound (twice the last ring, over 3) and the report says it is open."""
    cov = np.diag([0.04, 0.0025])
    inv = np.linalg.inv(cov)

    def losses(zs):
        zs = np.asarray(zs)
        steep = 0.3 + 0.5 * np.einsum("pi,ij,pj->p", zs, inv, zs)
        return np.where(zs[:, 0] < -1e-12, 0.3 + 0.5 * zs[:, 1] ** 2 / 0.0025, steep)

    pm = posterior_map(losses, np.zeros(2), cov, 0.3)
    sd = np.sqrt(np.diag(pm.cz))
    assert sd[0] == pytest.approx(2 * 16 / 3 * 0.2, rel=1e-6) and 0.05 <= sd[1] < 0.0505  # the steep axis kept
    assert not pm.closed


def test_a_precision_from_sigmas_along_directions():
    P = np.array([[2.0, 0.7], [0.7, 1.0]])
    d = directions(2)
    sig = 1.0 / np.sqrt(np.einsum("di,ij,dj->d", d, P, d))
    np.testing.assert_allclose(precision_from_sigmas(d, sig, 100.0), P, rtol=1e-12)
    # sigmas no quadratic form fits (one side of a line far longer than the other, as on a twin of the
    # reduced plate): the least-squares form is not positive, its weak direction counts as open, at the
    # widest sigma allowed
    bad = np.array([0.556, 2.667, 10.667, 0.519, 1.735, 1.232, 2.112, 2.667])
    Q = precision_from_sigmas(d, bad, 20.0)
    assert np.linalg.eigvalsh(Q).min() == pytest.approx(1 / 20.0 ** 2)
    assert precision_from_sigmas(d, np.where(np.arange(8) < 6, np.nan, 1.0), 20.0) is None  # one line: too few


def test_the_map_never_narrows_and_leaves_failed_runs_out():
    cov = np.diag([0.04, 0.01])
    losses, calls = _batched_quadratic(cov / 4)  # the loss is steeper than the covariance says: kept
    pm = posterior_map(losses, np.zeros(2), cov, 0.3)
    assert np.allclose(pm.cz, cov) and calls == [8] and pm.closed  # rise 8 at 2 sigma: one ring
    losses, _ = _batched_quadratic(cov * 9)
    half = lambda zs: np.where(np.asarray(zs)[:, 0] > 1e-9, np.nan, losses(zs))  # one side blows up: no weight
    pm = posterior_map(half, np.zeros(2), cov, 0.3)
    assert np.all(np.linalg.eigvalsh(pm.cz - cov) >= -1e-12)  # still wider than the covariance mapped
    assert all(math.isinf(r) for _, zi, r in pm.points if zi[0] > 1e-9)


def test_a_rejected_fit_reads_its_map_in_units_of_its_misfit():
    """The posterior exp(-loss / scale): a quadratic's sigmas come out sqrt(scale) wider, which takes the
    next ring where the first no longer reaches the raised crossing; a fit the chi^2 test accepts keeps 1."""
    cov = np.diag([0.04, 0.01])
    losses, calls = _batched_quadratic(cov)  # rise 2 at 2 sigma
    pm = posterior_map(losses, np.zeros(2), cov / 4, 0.3, scale=4.0)
    np.testing.assert_allclose(pm.cz, 4.0 * cov, rtol=1e-8, atol=1e-15)  # not cov: exp(-loss / 4) is twice as wide
    assert calls == [8, 8, 8, 8] and pm.closed  # a rise of 18 (scale x 4.5): first reached at 16 of cov / 4's sigmas
    with pytest.raises(ValueError, match="scale"):
        posterior_map(losses, np.zeros(2), cov, 0.3, scale=0.5)
    assert misfit_scale(10.3, 6, 2) == pytest.approx(20.6 / 4)  # twin-ejected: chi^2 20.6 > 9.49 for 4 dof
    assert misfit_scale(1.889, 3, 2) == 1.0  # the default twin: chi^2 3.78 < 3.84, a good fit's noise
    assert misfit_scale(1.93, 3, 2) == pytest.approx(3.86) and misfit_scale(5.0, 2, 2) == 1.0  # m <= n: no dof


def test_the_map_says_when_the_valley_runs_past_its_last_ring():
    cov = np.diag([0.04, 0.01])
    pm = posterior_map(lambda zs: np.full(len(zs), 0.3), np.zeros(2), cov, 0.3)  # flat: never rises
    assert not pm.closed and len(pm.points) == 1 + 8 * 4  # rings at 2, 4, 8, 16 sigmas, every direction open
    np.testing.assert_allclose(pm.cz, (2 * 16 / 3) ** 2 * cov, rtol=1e-12)  # each sigma the lower bound
    pm = posterior_map(lambda zs: np.zeros(len(zs)), np.zeros(2), np.full((2, 2), np.inf), 0.3)
    assert pm.points == [] and not pm.closed  # nothing to map
    assert directions(2).shape == (8, 2) and directions(3).shape == (26, 3)
    assert np.allclose(np.linalg.norm(directions(3), axis=1), 1.0)
    assert MAP_RISE == pytest.approx(4.5)


def test_ensemble_covariance_is_the_sandwich_of_the_members_noise():
    rng = np.random.default_rng(3)
    m, n, k, p = 6, 2, 4, 4000
    J = rng.normal(size=(m, n))
    A = np.linalg.inv(J.T @ J)
    # independent member noise whose k-member means, twice over (model and measurement), have unit
    # variance: the sigmas are right and the sandwich is (J^T J)^-1 itself
    d = rng.normal(scale=math.sqrt(k / 2), size=(p, m, k))
    d -= d.mean(axis=2, keepdims=True)
    own = np.ones(m, bool)
    np.testing.assert_allclose(ensemble_covariance(J, d, k, own, np.zeros(m)), A, rtol=0.05)
    # the same noise, perfectly correlated across rows 0-2: the sandwich sees it, (J^T J)^-1 does not
    c = d.copy()
    c[:, 1] = c[:, 2] = c[:, 0]
    v = np.zeros((m, m))
    v[np.ix_([0, 1, 2], [0, 1, 2])] = 1.0
    v[[3, 4, 5], [3, 4, 5]] = 1.0
    np.testing.assert_allclose(ensemble_covariance(J, c, k, own, np.zeros(m)), A @ J.T @ v @ J @ A, rtol=0.05)
    # a given sigma: its measured share is independent, the model's half stays correlated
    meas = np.where(own, 0.0, 0.5)
    half = ensemble_covariance(J, d, k, np.zeros(m, bool), np.full(m, 0.5))
    np.testing.assert_allclose(half, A, rtol=0.05)
    assert ensemble_covariance(J, d[:, :, :1], 1, own, meas) is None  # one member: no scatter to see
    # wider: the smallest widening of a that holds b
    a, b = np.diag([1.0, 4.0]), np.array([[3.0, 0.0], [0.0, 1.0]])
    np.testing.assert_allclose(wider(a, b), np.diag([3.0, 4.0]))
    np.testing.assert_allclose(wider(a, 0.5 * a), a)
    w = wider(a, np.array([[2.0, 1.5], [1.5, 2.0]]))
    assert np.all(np.linalg.eigvalsh(w - a) >= -1e-12)
    assert np.all(np.linalg.eigvalsh(w - np.array([[2.0, 1.5], [1.5, 2.0]])) >= -1e-12)


def test_levenberg_marquardt_clips_its_step():
    res = lambda z: jnp.stack([z[0] - 100.0, z[1]])
    opt = levenberg_marquardt(damping=0.0, max_step=0.5)
    z = jnp.zeros(2)
    state = opt.init(z)
    r, J = res(z), jax.jacfwd(res)(z)
    upd, _ = opt.update(J.T @ r, state, z, value=0.5 * r @ r, jacobian=J, residuals=r)
    np.testing.assert_allclose(float(jnp.linalg.norm(upd)), 0.5, rtol=1e-12)
    with pytest.raises(ValueError, match="max_step"):
        levenberg_marquardt(max_step=0.0)


GOOD = """
scene = "plate-impact"
set = ["target.radius=0.004", "clamp.0.radius=0.003"]
[parameters]
s00 = { init = 0.0044 }
alpha = { init = 0.175, upper = 0.9 }
[[target]]
speed = 300.0
perforation_radius = 2.3e-3
"""


def test_spec_reads_a_calibration_file(tmp_path):
    p = tmp_path / "fit.toml"
    p.write_text(GOOD)
    s = load_spec(p)
    assert s.init == {"s00": 0.0044, "alpha": 0.175} and s.bounds == {"alpha": (0.0, 0.9)}
    assert s.targets[0].overrides == {"speed": 300.0} and s.gradient == "frozen" and s.residual_steps == "end"
    assert s.history.name == "fit-history.json" and s.plot.name == "fit.png"
    assert s.scene.target.radius == 0.004


@pytest.mark.parametrize("change, match", [
    (("[[target]]", "[[targets]]"), "unknown field 'targets'"),
    (("speed = 300.0", "sped = 300.0"), "target 1: unknown field 'sped'"),
    (("perforation_radius = 2.3e-3", "perforation_radius = -1.0"), "perforation_radius = -1.0"),
    (("s00 = { init = 0.0044 }", "s0 = { init = 0.0044 }"), "parameters.s0: not a parameter"),
    (("s00 = { init = 0.0044 }", "s00 = { start = 0.0044 }"), "must be a table with init"),
    (('scene = "plate-impact"', 'scene = "no-such-scene"'), "scene"),
    (("[[target]]", "[optimizer]\nmethod = \"bfgs\"\n[[target]]"), "optimizer.method = 'bfgs'"),
    (("[[target]]", "[optimizer]\nmax_iter = -2\n[[target]]"), "optimizer.max_iter = -2"),
    (("[[target]]", "[optimizer]\njacobian_every = 0.5\n[[target]]"), "optimizer.jacobian_every = 0.5"),
    (("[[target]]", "[optimizer]\nroughness = -1\n[[target]]"), "optimizer.roughness = -1"),
    (("[[target]]", "[optimizer]\nrank = \"best\"\n[[target]]"), "optimizer.rank = 'best': must be one of auto, trend, loss"),
    (("[[target]]", "[optimizer]\nuncertainty = \"bootstrap\"\n[[target]]"),
     "optimizer.uncertainty = 'bootstrap': must be one of auto, linear, probe"),
    (("^", 'gradient = "exact"\n'), "gradient = 'exact'"),  # ^: put in front
    (("^", 'residuals = "lammps"\n'), "residuals = 'lammps'"),
    (("^", 'residual_steps = "final"\n'), "residual_steps = 'final': must be 'end'"),
    (("^", 'residual_steps = 0\n'), "residual_steps = 0"),
    (("^", 'residuals = "smooth"\nresidual_steps = 400\n'), "residual_steps = 400 needs residuals = 'sharp'"),
    (("perforation_radius = 2.3e-3", "absorbed_energy_history = [1.0]\nhistory_steps = [900]"),
     r"run.steps = 800: an energy history reaches step 900 .* set run.steps >= 900 \(--set run.steps=N\)"),
    (("perforation_radius = 2.3e-3", "absorbed_energy_history = [1.0]\nhistory_sted = [90]"),
     "target 1: unknown field 'history_sted'"),
    (("s00 = { init = 0.0044 }", "s00 = { init = -0.0044 }"),
     r"parameters.s00.init = -0.0044: must lie strictly inside its bounds \(0, inf\)"),
    (("s00 = { init = 0.0044 }", "s00 = { init = 0.0044, lower = 0.005, upper = 0.001 }"),
     "parameters.s00: lower = 0.005, upper = 0.001: need lower < upper"),
    # sections that are not tables, and their values: an error naming the field, not a traceback
    (("^", "truth = 1\n"), "truth = 1: must be a table"),
    (("^", "optimizer = 3\n"), "optimizer = 3: must be a table"),
    (("^", 'output = "x"\n'), "output = 'x': must be a table"),
    (("[[target]]", "[truth]\ns0 = 0.006\n[[target]]"), "truth.s0: not a parameter pdjax can calibrate"),
    (("[[target]]", "[output]\nhistory = 3\n[[target]]"), "output.history = 3: must be a file name"),
    (("[[target]]", "[optimizer]\nmin_step = 0.6\n[[target]]"), "optimizer.min_step = 0.6: must not exceed max_step"),
])
def test_spec_errors_name_the_field(tmp_path, change, match):
    p = tmp_path / "fit.toml"
    text = change[1] + GOOD if change[0] == "^" else GOOD.replace(*change)
    p.write_text(text)
    with pytest.raises(SpecError, match=match):
        load_spec(p)


def test_spec_target_rows_must_be_tables(tmp_path):
    p = tmp_path / "fit.toml"
    p.write_text("target = [1]\n" + GOOD.split("[[target]]")[0])
    with pytest.raises(SpecError, match="target 1: the row = 1: must be a table"):
        load_spec(p)


def test_spec_runs_the_models_through_an_energy_history(tmp_path):
    p = tmp_path / "fit.toml"
    history = "perforation_radius = 2.3e-3\nabsorbed_energy_history = [0.2, 1.5]\nhistory_steps = [40, 90]"
    p.write_text(GOOD.replace("perforation_radius = 2.3e-3", history))
    s = load_spec(p)
    assert s.targets[0].history_steps == (40, 90) and s.targets[0].absorbed_energy_history == (0.2, 1.5)
    assert default_steps(s.scene, s.targets) >= 90 and residual_horizon(s)[1] == [max(90, residual_horizon(s)[1][0])]
    for line, name in (("steps = 50", "steps = 50"), ("residual_steps = 60", "residual_steps = 60")):
        p.write_text(line + "\n" + GOOD.replace("perforation_radius = 2.3e-3", history))
        with pytest.raises(SpecError, match=f"{name}: an energy history reaches step 90 .* set {name.split()[0]} >= 90"):
            load_spec(p)


def test_spec_needs_targets_and_parameters(tmp_path):
    p = tmp_path / "fit.toml"
    p.write_text('scene = "plate-impact"\n[parameters]\ns00 = 0.004\n')
    with pytest.raises(SpecError, match=r"no \[\[target\]\]"):
        load_spec(p)
    p.write_text('scene = "plate-impact"\n[[target]]\nspeed = 200.0\nperforation_radius = 1e-3\n')
    with pytest.raises(SpecError, match=r"\[parameters\] is missing"):
        load_spec(p)
    with pytest.raises(SpecError, match="calibration file: '.*missing.toml' does not exist"):
        load_spec(tmp_path / "missing.toml")


def test_the_example_calibration_file_loads():
    from pathlib import Path

    for name, points in (("twin.toml", 4), ("twin-centred.toml", "scene")):
        s = load_spec(Path(__file__).parent.parent / "examples" / name)
        assert [t.overrides["speed"] for t in s.targets] == [200.0, 300.0, 400.0]
        assert s.residuals == "sharp" and s.residual_steps == "end" and s.truth == {"s00": 0.00627, "alpha": 0.25}
        assert s.steps is None and default_steps(s.scene, s.targets) == 316
        assert s.optimizer["jacobian_every"] == 0 and s.optimizer["roughness"] == 0.1
        assert s.impact_points == points


def test_optimizer_defaults_follow_the_residual_model(tmp_path):
    body = 'scene = "plate-impact"\n{extra}\n[parameters]\ns00 = 0.005\n[[target]]\nspeed = 300.0\nperforation_radius = 2e-3\n'
    p = tmp_path / "t.toml"
    p.write_text(body.format(extra=""))
    assert {k: load_spec(p).optimizer[k] for k in ("jacobian_every", "roughness", "min_step")} == \
        {"jacobian_every": 0, "roughness": 0.1, "min_step": 0.1}
    p.write_text(body.format(extra='residuals = "smooth"'))
    assert {k: load_spec(p).optimizer[k] for k in ("jacobian_every", "roughness", "min_step")} == \
        {"jacobian_every": 1, "roughness": 0.02, "min_step": 0.0}
    p.write_text(body.format(extra="[optimizer]\njacobian_every = 2\nroughness = 0.05"))
    o = load_spec(p).optimizer
    assert (o["jacobian_every"], o["roughness"], o["min_step"]) == (2, 0.05, 0.1)
    p.write_text(body.format(extra='[optimizer]\nmethod = "adam"'))
    assert "min_step" not in load_spec(p).optimizer  # a trust radius is Levenberg-Marquardt's only
    smooth = 'residuals = "smooth"'  # without a radius, sharp residuals have no slope to steer by (below)
    p.write_text(body.replace("perforation_radius = 2e-3", "ejected_fraction = 0.03\nejected_sigma = 1e-3").format(extra=smooth))
    t = load_spec(p).targets[0]
    assert (t.ejected_fraction, t.ejected_sigma, t.perforation_radius) == (0.03, 1e-3, None)
    p.write_text(body.replace("perforation_radius = 2e-3", "absorbed_energy = 14.5\nenergy_sigma = 0.2").format(extra=smooth))
    t = load_spec(p).targets[0]
    assert (t.absorbed_energy, t.energy_sigma, t.perforation_radius) == (14.5, 0.2, None)
    # sharp residuals with no radius: their walk stopped after max_iter iterations at the start, in fit_trend
    p.write_text(body.replace("perforation_radius = 2e-3", "absorbed_energy = 14.5").format(extra=""))
    with pytest.raises(SpecError, match="no target gives perforation_radius"):
        load_spec(p)

