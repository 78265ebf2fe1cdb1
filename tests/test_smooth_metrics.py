"""pdjax.smooth_metrics against the sharp pdjax.metrics, closed-form soft values and finite differences.

Plate: a 9 x 5 x 9 simple-cubic block (x, y, z), spacing a = 1 mm, y from 0 down to -4 a, thickness 4 a.
"""

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from pdjax import metrics  # noqa: E402
from pdjax.smooth_metrics import Temperatures, make_metrics  # noqa: E402

A = 1e-3
T = 4 * A
SHARP = Temperatures(0.0, 0.0, 0.0)


def _plate():
    i, j, k = np.meshgrid(np.arange(9), np.arange(5), np.arange(9), indexing="ij")
    return np.stack([i.ravel(), -j.ravel(), k.ravel()], axis=1) * A


X0 = _plate()
N = len(X0)
RHO = np.hypot(X0[:, 0] - 4 * A, X0[:, 2] - 4 * A)
COL = np.rint(X0[:, 0] / A).astype(int) * 9 + np.rint(X0[:, 2] / A).astype(int)
BOTTOM = np.isclose(X0[:, 1], -4 * A)
TOP = X0[:, 1] == 0.0


def _fields(rng, radius, n_ejected=3, margin=True):
    """Damage 1-ish in a disc, a deflection bowl, a few ejected columns; thresholds avoided if margin."""
    inside = RHO < radius
    if margin:  # damage stays 0.2 away from 0.5, |dy| at least 2 mm away from the thickness
        damage = np.where(inside, rng.uniform(0.7, 1.0, N), rng.uniform(0.0, 0.3, N))
    else:
        damage = np.where(inside, 1.0, rng.uniform(0.0, 1.0, N))
        damage[rng.choice(N, 20, replace=False)] = 0.5  # exactly on the threshold: not retained
    u = np.zeros((3, N))
    u[0], u[2] = rng.normal(0, 2e-5, (2, N))
    u[1] = -5e-4 * np.exp(-(RHO / (3 * A)) ** 2) * (1 + 0.1 * rng.uniform(size=N))
    outside_cols = np.unique(COL[RHO > radius + A])
    for c in rng.choice(outside_cols, n_ejected, replace=False):
        u[1, COL == c] -= 1.5 * T
    if not margin:  # top-layer nodes moved by exactly the thickness: not retained (strict <)
        u[1, np.nonzero(TOP)[0][rng.choice(TOP.sum(), 10, replace=False)]] = -T
    return u, damage


def _sharp(u, damage):
    x = X0 + u.T
    return (metrics.perforation_radius(X0, x, damage, A, T, 1), metrics.back_face_deflection(X0, x, damage, A, T, 1))


def _temps(t):
    """All three temperatures scaled together: t for damage, t * a for the two lengths."""
    return Temperatures(t, t * A, t * A)


def test_zero_temperature_is_the_sharp_metric():
    f = make_metrics(X0, A, T, 1, SHARP)
    rng = np.random.default_rng(1)
    for radius in (0.0, 1.5 * A, 2.5 * A, 3.2 * A):
        for margin in (True, False):
            u, damage = _fields(rng, radius, margin=margin)
            m = f(u, damage)
            r, d = _sharp(u, damage)
            assert float(m["perforation_radius"]) == r
            assert float(m["back_face_deflection"]) == d
            assert float(m["open_columns"]) == pytest.approx(np.pi * r**2 / A**2, abs=1e-9)
            x = X0 + u.T
            np.testing.assert_array_equal(np.asarray(m["retained"]), metrics.retained(X0, x, damage, T, 1))
            # the other observables a target can give, with top-layer nodes at exactly the thickness
            sharp = metrics.compute(X0, x, damage, A, T, 1)
            assert float(m["ejected_fraction"]) == sharp["ejected_fraction"]
            assert float(m["mean_damage"]) == pytest.approx(sharp["mean_damage"], rel=1e-15)
            assert sharp["ejected_fraction"] >= 3 * 5 / N  # the three ejected columns of _fields
    # intact plate: both metrics 0, and a plate whose bottom layer is all gone: deflection 0
    zero = f(np.zeros((3, N)), np.zeros(N))
    assert float(zero["perforation_radius"]) == 0.0 and float(zero["back_face_deflection"]) == 0.0
    u, damage = _fields(rng, 2.0 * A)
    damage[BOTTOM] = 1.0
    assert _sharp(u, damage)[1] == 0.0 and float(f(u, damage)["back_face_deflection"]) == 0.0


def test_soft_values_approach_the_sharp_ones():
    u, damage = _fields(np.random.default_rng(2), 2.5 * A)
    r, d = _sharp(u, damage)
    assert r > 0 and d > 0
    err_r, err_d = [], []
    for t in (0.1, 0.03, 0.01, 1e-3, 1e-4):
        m = make_metrics(X0, A, T, 1, _temps(t))(u, damage)
        err_r.append(abs(float(m["perforation_radius"]) - r))
        err_d.append(abs(float(m["back_face_deflection"]) - d))
    for err, sharp in ((err_r, r), (err_d, d)):
        assert err[0] > 1e-3 * sharp  # the coarsest temperature visibly smooths
        assert all(e1 < e0 or e1 == e0 == 0.0 for e0, e1 in zip(err, err[1:])), err
    assert err_r[-1] < 1e-12 * r and err_d[-1] < 1e-6 * d


def test_soft_values_in_closed_form():
    # 7 columns at damage exactly 0.5: r = 1/2, each open with (1 - 1/2)^5; the others are intact
    t = Temperatures(0.05, 1e-4, 1e-5)
    damage = np.where(np.isin(COL, [0, 5, 13, 40, 41, 62, 80]), 0.5, 0.0)
    m = make_metrics(X0, A, T, 1, t)(np.zeros((3, N)), damage)
    assert float(m["open_columns"]) == pytest.approx(7 / 32, rel=1e-12)
    assert float(m["perforation_radius"]) == pytest.approx(np.sqrt(7 / 32 * A**2 / np.pi), rel=1e-12)
    # two retained bottom nodes at d = 1e-5 and 2e-5, the rest of the bottom layer fully damaged
    t = Temperatures(1e-3, 1e-3 * A, 1e-5)
    damage, u = np.where(BOTTOM, 1.0, 0.0), np.zeros((3, N))
    i, j = np.nonzero(BOTTOM)[0][[3, 50]]
    damage[[i, j]] = 0.0
    u[1, i], u[1, j] = -1e-5, -2e-5
    e1, e2 = np.exp(1.0), np.exp(2.0)
    expected = (1e-5 * e1 + 2e-5 * e2) / (e1 + e2)
    m = make_metrics(X0, A, T, 1, t)(u, damage)
    assert float(m["back_face_deflection"]) == pytest.approx(expected, rel=1e-12)


def _fd(f, s=1.0, h=1e-6):
    return (f(s + h) - f(s - h)) / (2 * h)


@pytest.mark.slow
def test_gradients_match_finite_differences():
    u, damage = _fields(np.random.default_rng(3), 2.5 * A, margin=False)
    damage = np.where(RHO < 2.5 * A, damage, np.random.default_rng(4).uniform(0.3, 0.7, N))  # near 0.5
    f = make_metrics(X0, A, T, 1, Temperatures(0.05, 0.1 * A, 0.1 * A))
    cases = {
        "radius/damage": lambda s: f(u, s * damage)["perforation_radius"],
        "deflection/damage": lambda s: f(u, s * damage)["back_face_deflection"],
        "radius/u": lambda s: f(s * u, damage)["perforation_radius"],
        "deflection/u": lambda s: f(s * u, damage)["back_face_deflection"],
        "ejected/u": lambda s: f(s * u, damage)["ejected_fraction"],
        "mean damage/damage": lambda s: f(u, s * damage)["mean_damage"],
    }
    for name, g in cases.items():
        g = jax.jit(g)
        ad, fd = float(jax.grad(g)(1.0)), float(_fd(g))
        assert abs(fd) > 1e-9, name  # a non-trivial derivative
        assert ad == pytest.approx(fd, rel=1e-6), name


@pytest.mark.slow
@pytest.mark.parametrize("t", [Temperatures(0.05), Temperatures(1e-3), Temperatures(0.0, None, None),
                               Temperatures(0.05, 0.0, None)])
def test_gradients_finite_when_nothing_open_or_no_bottom_node_retained(t):
    f = make_metrics(X0, A, T, 1, t)
    loss = jax.jit(lambda u, d: f(u, d)["perforation_radius"] + f(u, d)["back_face_deflection"])
    u = np.zeros((3, N))
    u[1] = -1e-4 * np.exp(-(RHO / (3 * A)) ** 2)
    for damage in (np.zeros(N), np.where(BOTTOM, 1.0, 0.0)):  # intact; bottom layer all broken
        gu, gd = jax.grad(loss, argnums=(0, 1))(u, damage)
        assert np.all(np.isfinite(gu)) and np.all(np.isfinite(gd))
        assert np.isfinite(float(loss(u, damage)))
    # the soft deflection goes to 0 with the temperature when no bottom node is retained
    bottom_gone = float(make_metrics(X0, A, T, 1, Temperatures(0.01))(u, np.where(BOTTOM, 1.0, 0.0))
                        ["back_face_deflection"])
    assert 0.0 <= bottom_gone < 1e-15
    # exactly nothing open at a small temperature: radius exactly 0, not sqrt(eps)
    assert float(make_metrics(X0, A, T, 1, Temperatures(1e-3))(u, np.zeros(N))["perforation_radius"]) == 0.0


def test_jit_and_vmap_over_damage_fields():
    rng = np.random.default_rng(5)
    batch = [_fields(rng, r, margin=False) for r in (0.0, 1.5 * A, 2.5 * A)]
    u = batch[1][0]
    damages = np.stack([d for _, d in batch])
    sharp = jax.jit(jax.vmap(make_metrics(X0, A, T, 1, SHARP), in_axes=(None, 0)))(u, damages)
    for k, damage in enumerate(damages):
        r, d = _sharp(u, damage)
        assert float(sharp["perforation_radius"][k]) == r and float(sharp["back_face_deflection"][k]) == d
    f = make_metrics(X0, A, T, 1, Temperatures(0.05))
    soft = jax.jit(jax.vmap(f, in_axes=(None, 0)))(u, damages)
    assert soft["retained"].shape == (3, N)
    for k, damage in enumerate(damages):
        one = f(u, damage)
        assert float(soft["perforation_radius"][k]) == pytest.approx(float(one["perforation_radius"]), rel=1e-12)
        assert float(soft["back_face_deflection"][k]) == pytest.approx(float(one["back_face_deflection"]),
                                                                       rel=1e-12)


@pytest.mark.parametrize("field, value", [("damage", -0.1), ("length", -1e-6), ("deflection", float("nan"))])
def test_bad_temperature_is_rejected(field, value):
    with pytest.raises(ValueError, match=rf"Temperatures\.{field}.*>= 0.*{value}"):
        make_metrics(X0, A, T, 1, Temperatures()._replace(**{field: value}))


def test_bad_inputs_are_rejected():
    with pytest.raises(ValueError, match="x0"):
        make_metrics(X0[:, :2], A, T)
    with pytest.raises(ValueError, match="spacing"):
        make_metrics(X0, 0.0, T)
    with pytest.raises(ValueError, match=r"u \[3, 405\]"):
        make_metrics(X0, A, T)(np.zeros((N, 3)), np.zeros(N))
