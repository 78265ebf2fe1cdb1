"""Smooth damage (`pdjax.terms.smooth_breakage`): the properties issue 4 asks for, checked on the
three-node bar of test_breakage (bonds 0-1 and 1-2) and on a small plate impact.

- mu = g(h / w) is 1 below the band, 0 above it, 1/2 at critical, monotone and C1;
- irreversible: mu never increases, even when the stretch comes back;
- no leak: a bond held at a constant stretch (below critical, or inside the band) keeps its mu and
  its force for any number of steps;
- the smooth Eq. 8 is exact for a uniform stretch and tends to the sharp one as w -> 0;
- as w -> 0 a whole impact run reproduces the sharp model's damage field.
"""


import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pdjax
from pdjax import integrator
from pdjax.model import Config, Params
from pdjax.terms import breakage, smooth_breakage

from test_breakage import C, S00, VOL, _model, _u  # the three-node bar of the sharp tests
from scenes import SMALL_PLATE


def _params(alpha, width):
    z = jnp.zeros(())
    return Params(micromodulus=jnp.asarray(C), density=jnp.asarray(1000.0), s00=jnp.asarray(S00),
                  alpha=jnp.asarray(alpha), dt=jnp.asarray(1e-8), indenter_stiffness=z, indenter_radius=z,
                  indenter_center=jnp.zeros(3), indenter_velocity=jnp.zeros(3), damage_width=jnp.asarray(width))


def _forces(history):
    """forces(model, u, h, s0, clist, step, p) -> (f, h, s0) of one force call."""
    cfg = Config(bonds=True, breakage=True, s0_history=history, contact=False, indenter=False, damage="smooth")
    forces = jax.jit(integrator.make_forces(cfg))

    def call(model, u, h, s0, clist, step, p):
        out = forces(model, u, smooth_breakage.SmoothBonds(history=h, s0=s0), clist, step, p)
        return out.f, out.bonds.history, out.bonds.s0

    return call


def _mu(h, p, fam):
    return np.asarray(smooth_breakage.intactness(h, p.damage_width, fam.mask))


def test_intactness_shape():
    w = 0.2
    mask = jnp.ones(7, bool)
    h = jnp.asarray([-1.0, -w, -0.5 * w, 0.0, 0.5 * w, w, 3.0])
    mu = np.asarray(smooth_breakage.intactness(h, w, mask))
    assert mu[0] == 1.0 and mu[1] == 1.0 and mu[-2] == 0.0 and mu[-1] == 0.0
    assert mu[3] == pytest.approx(0.5, abs=1e-15)
    assert mu[2] == pytest.approx(1.0 - 0.25**3 * (10 - 15 * 0.25 + 6 * 0.25**2), rel=1e-15)  # 1 - S(1/4)
    hh = jnp.linspace(-2 * w, 2 * w, 2001)
    m = np.asarray(smooth_breakage.intactness(hh, w, jnp.ones(hh.shape, bool)))
    assert np.all(np.diff(m) <= 0.0)
    d = np.asarray(jax.vmap(jax.grad(lambda x: smooth_breakage.intactness(x, w, jnp.asarray(True))))(hh))
    assert np.all(np.isfinite(d)) and abs(d[0]) < 1e-12 and abs(d[-1]) < 1e-12  # C1 at the band's ends
    assert d.min() == pytest.approx(-15.0 / 16.0 / w, rel=1e-3)  # S'(1/2) = 15/8, times 1/(2w)
    assert float(smooth_breakage.intactness(jnp.asarray(0.0), w, jnp.asarray(False))) == 0.0  # padding


def test_no_leak_at_constant_stretch():
    """Held at a constant stretch for 2000 force calls, a bond keeps its mu and its force, below
    critical (mu = 1) and inside the band (0 < mu < 1)."""
    model, fam = _model(), _model().family
    p = _params(0.0, 0.2)
    forces = _forces(False)
    for s01 in (0.5 * S00, 0.95 * S00):
        u = _u(s01, 0.0)
        h = smooth_breakage.initial_history(fam.mask, jnp.float64)
        f1, h, _ = forces(model, u, h, None, None, jnp.asarray(2), p)  # from step 2 (none breaks at step 1)
        mu1 = _mu(h, p, fam)
        f2, h2, _ = forces(model, u, h, None, None, jnp.asarray(3), p)

        def body(carry, _):
            f, hh, _ = forces(model, u, carry, None, None, jnp.asarray(4), p)
            return hh, f

        h_end, f_all = jax.lax.scan(body, h2, None, length=2000)
        np.testing.assert_array_equal(_mu(h_end, p, fam), mu1)
        np.testing.assert_array_equal(np.asarray(f_all[-1]), np.asarray(f2))
        if s01 < 0.8 * S00:
            assert np.all(mu1[np.asarray(fam.mask)] == 1.0)
        else:  # inside the band: partly broken, and it stays exactly so
            assert 0.0 < mu1[0][np.asarray(fam.mask)[0]].min() < 1.0


def test_irreversible_when_the_stretch_comes_back():
    model, fam = _model(), _model().family
    p = _params(0.0, 0.2)
    forces = _forces(False)
    h = smooth_breakage.initial_history(fam.mask, jnp.float64)
    mus = []
    for s01 in (0.5, 0.9, 1.0, 1.1, 0.9, 0.0, -0.5, 1.05, 1.3, 0.0):
        _, h, _ = forces(model, _u(s01 * S00, 0.0), h, None, None, jnp.asarray(2), p)
        mus.append(_mu(h, p, fam)[0][np.asarray(fam.mask)[0]].min())
    mus = np.array(mus)
    assert np.all(np.diff(mus) <= 0.0)
    assert mus[0] == 1.0 and mus[-1] == 0.0 and 0.0 < mus[3] < 0.5  # 1.1 s00: past critical, inside the band
    assert mus[4] == mus[3] and mus[5] == mus[3]  # unloading does not heal


def test_forces_use_mu_of_the_start_of_the_step():
    """Like the sharp model: the step that pushes a bond past critical still pulls with full force."""
    model, fam = _model(), _model().family
    p = _params(0.0, 0.1)
    forces = _forces(False)
    h = smooth_breakage.initial_history(fam.mask, jnp.float64)
    u = _u(2.0 * S00, 0.0)
    f1, h, _ = forces(model, u, h, None, None, jnp.asarray(2), p)
    f2, _, _ = forces(model, u, h, None, None, jnp.asarray(2), p)
    assert float(f1[0, 0]) == pytest.approx(C * VOL[1] * 2.0 * S00, rel=1e-10)  # node 0 pulled towards 1
    assert float(f2[0, 0]) == 0.0  # broken for good: mu = 0 exactly


def test_smooth_eq8_uniform_stretch_and_sharp_limit():
    rng = np.random.default_rng(0)
    s = jnp.asarray(rng.normal(0.0, 0.004, (5, 12)))
    live = jnp.asarray(rng.random((5, 12)) > 0.3)
    alpha = 0.25
    uniform = smooth_breakage.update_s0(live.astype(float), jnp.full((5, 12), 0.003), S00, alpha, 0.3)
    np.testing.assert_allclose(np.asarray(uniform), S00 - alpha * 0.003, rtol=1e-14)
    sharp = np.asarray(breakage.update_s0(live, s, S00, alpha))
    errs = []
    for w in (0.3, 0.1, 0.03, 0.01, 1e-4):
        soft = np.asarray(smooth_breakage.update_s0(live.astype(float), s, S00, alpha, w))
        assert np.all(soft <= sharp + 1e-15)  # a soft min lies above the min: s0 below the sharp one
        # and below min + tau log(live bonds), tau = w s00: the error is linear in w
        bound = alpha * w * S00 * np.log(np.asarray(live).sum(axis=1))
        assert np.all(sharp - soft <= bound * (1 + 1e-12))
        errs.append(np.max(np.abs(soft - sharp)))
    assert np.all(np.diff(errs) < 0) and errs[-1] < 1e-6
    # a bond with mu = 0 is out of the minimum, whatever its stretch
    s2 = s.at[:, 0].set(-0.5)
    mu = live.astype(float).at[:, 0].set(0.0)
    np.testing.assert_allclose(np.asarray(smooth_breakage.update_s0(mu, s2, S00, alpha, 1e-4)),
                               np.asarray(breakage.update_s0(mu > 0, s2, S00, alpha)), rtol=0, atol=alpha * 1e-4 * S00 * np.log(12))
    # a node with no live bond gets the finite NO_BONDS, with finite gradients
    dead = jnp.zeros((1, 12))
    assert float(smooth_breakage.update_s0(dead, s[:1], S00, alpha, 0.1)[0]) == smooth_breakage.NO_BONDS
    g = jax.grad(lambda q: jnp.sum(smooth_breakage.update_s0(dead.at[0, 3].set(q), s[:1], S00, alpha, 0.1)))(0.0)
    assert np.isfinite(float(g))


REDUCED = SMALL_PLATE + ["run.steps=100", "material.alpha=0.25"]


def _damage_after(scene_over, steps=100):
    sim = pdjax.setup(pdjax.load_scene("plate-impact", REDUCED + scene_over))
    cfg = sim.config.replace(absolute_positions=False, contact_rows=sim.n_nodes, contact_capacity=48)
    st = integrator.initial_state(sim.model, cfg, sim.params)
    chunk = integrator.make_chunk(cfg, 20)
    mus = []
    for _ in range(steps // 20):
        st = chunk(st, sim.model, sim.params)
        live = integrator.live_bonds(cfg, st, sim.model, sim.params)
        mus.append(np.asarray(live, np.float64))
    assert not bool(st.contact.overflow)
    return np.asarray(breakage.damage(jnp.asarray(mus[-1]), sim.model.family)), mus


@pytest.mark.slow
def test_impact_converges_to_sharp_and_mu_never_increases():
    sharp, _ = _damage_after([])
    tiny, mus = _damage_after(["damage.model=smooth", "damage.width=1e-9"])
    wide, wide_mus = _damage_after(["damage.model=smooth", "damage.width=0.3"])
    for m in (mus, wide_mus):
        for a, b in zip(m, m[1:]):
            assert np.all(b <= a)
    assert sharp.max() > 0.5  # the plate is perforated by step 100
    err_tiny, err_wide = np.abs(tiny - sharp).max(), np.abs(wide - sharp).max()
    assert err_tiny < 1e-6 < err_wide
