"""Breaking semantics of LAMMPS peri/pmb, on a bar of three nodes with prescribed displacements.

Nodes 0, 1, 2 lie on the x axis, a apart, with a horizon of 1.5 a: bonds 0-1 and 1-2 (lam = 1).
In one force call (`integrator.make_forces`):
- the forces use the bonds intact at the start of the step, so a bond that breaks in this call still
  pulls with c V_j s;
- a bond breaks if s > min(s0_i, s0_j), with s0 from the previous call;
- then s0_i = s00 - alpha * min s over i's bonds intact at the start (one that just broke included);
  a node left without intact bonds gets DBL_MAX, as LAMMPS resets s0_new every step;
- damage/atom = 1 - intact partner volume / initial partner volume.
"""

import numpy as np
import jax.numpy as jnp
import pytest

from pdjax import integrator
from pdjax.bonds import build_family
from pdjax.model import Config, Model, Params
from pdjax.terms import breakage

A = 5e-4
C = 1.0e22
S00 = 0.01
VOL = np.array([1.0e-10, 2.0e-10, 4.0e-10])


def _model():
    x0 = np.array([[0.0, 0.0, 0.0], [A, 0.0, 0.0], [2 * A, 0.0, 0.0]])
    fam = build_family(x0, VOL, 1.5 * A, A)
    return Model(x0=jnp.asarray(x0.T), volume=jnp.asarray(VOL), family=fam, free=jnp.ones(3), spacing=A,
                 horizon=1.5 * A)


def _params(alpha):
    z = jnp.zeros(())
    return Params(micromodulus=jnp.asarray(C), density=jnp.asarray(1000.0), s00=jnp.asarray(S00),
                  alpha=jnp.asarray(alpha), dt=jnp.asarray(1e-8), indenter_stiffness=z, indenter_radius=z,
                  indenter_center=jnp.zeros(3), indenter_velocity=jnp.zeros(3))


def _u(s01, s12):
    """Displacements giving bond 0-1 stretch s01 and bond 1-2 stretch s12 (along x)."""
    ux = np.array([0.0, s01 * A, s01 * A + s12 * A])
    return jnp.asarray(np.stack([ux, np.zeros(3), np.zeros(3)]))


def _slot(fam, i, j):
    nbr, mask = np.asarray(fam.nbr), np.asarray(fam.mask)
    k = np.nonzero(mask[i] & (nbr[i] == j))[0]
    assert len(k) == 1
    return int(k[0])


def _forces(history):
    """forces(model, u, intact, s0, clist, step, p) -> (f, intact, s0) of one force call."""
    forces = integrator.make_forces(Config(bonds=True, breakage=True, s0_history=history, contact=False, indenter=False))

    def call(model, u, intact, s0, clist, step, p):
        out = forces(model, u, breakage.SharpBonds(intact=intact, s0=s0), clist, step, p)
        return out.f, out.bonds.intact, out.bonds.s0

    return call


def test_bond_breaks_but_still_pulls_in_the_step_it_breaks():
    model, p = _model(), _params(0.0)
    fam = model.family
    forces = _forces(False)
    s01, s12 = 1.5 * S00, 0.5 * S00
    f, intact, s0 = forces(model, _u(s01, s12), fam.mask, None, None, jnp.asarray(2), p)
    f = np.asarray(f)
    # still applied: node 0 pulled by bond 0-1 only
    assert f[0, 0] == pytest.approx(C * VOL[1] * s01, rel=1e-9)
    assert f[0, 2] == pytest.approx(-C * VOL[1] * s12, rel=1e-9)
    assert f[0, 1] == pytest.approx(C * VOL[2] * s12 - C * VOL[0] * s01, rel=1e-9)
    intact = np.asarray(intact)
    assert not intact[0, _slot(fam, 0, 1)] and not intact[1, _slot(fam, 1, 0)]
    assert intact[1, _slot(fam, 1, 2)] and intact[2, _slot(fam, 2, 1)]
    assert s0 is None
    # the next call (same positions) no longer sees bond 0-1
    f2, intact2, _ = forces(model, _u(s01, s12), jnp.asarray(intact), None, None, jnp.asarray(3), p)
    f2 = np.asarray(f2)
    assert f2[0, 0] == 0.0
    assert f2[0, 1] == pytest.approx(C * VOL[2] * s12, rel=1e-9)
    np.testing.assert_array_equal(np.asarray(intact2), intact)
    # damage/atom: 1 - intact partner volume / initial partner volume
    dmg = np.asarray(breakage.damage(jnp.asarray(intact), fam))
    np.testing.assert_allclose(dmg, [1.0, 1.0 - VOL[2] / (VOL[0] + VOL[2]), 0.0], rtol=1e-12)


@pytest.mark.parametrize("alpha", [0.0, 0.25])
def test_no_bond_breaks_at_step_1(alpha):
    """LAMMPS's set-up call runs before fix peri/neigh builds the bonds, so s0 stays DBL_MAX and nothing
    breaks at step 1, whatever the stretch; from step 2 on the usual test applies.  Measured in LAMMPS
    22 Jul 2025: a block whose top half starts at 200 m/s has no damage at step 1 and 305.328 at step 2
    (alpha 0 and 0.25 alike; tests/data/lammps_corpus/in.two_layers checks a run of it against LAMMPS)."""
    model, p = _model(), _params(alpha)
    fam = model.family
    cfg = Config(bonds=True, breakage=True, s0_history=alpha > 0, contact=False, indenter=False)
    state = integrator.initial_state(model, cfg, p)
    if alpha > 0:
        assert (np.asarray(state.bonds.s0) == np.finfo(np.float64).max).all()
    forces = _forces(alpha > 0)
    u = _u(3.0 * S00, 3.0 * S00)
    _, intact1, s0 = forces(model, u, state.bonds.intact, state.bonds.s0, None, jnp.asarray(1), p)
    np.testing.assert_array_equal(np.asarray(intact1), np.asarray(fam.mask))
    _, intact2, _ = forces(model, u, intact1, s0, None, jnp.asarray(2), p)
    assert not np.asarray(intact2).any()


def test_stretch_equal_to_threshold_does_not_break():
    model, p = _model(), _params(0.0)
    fam = model.family
    s = jnp.asarray(np.where(np.asarray(fam.mask), S00, 0.0))
    kept = breakage.break_bonds(fam.mask, s, S00)
    np.testing.assert_array_equal(np.asarray(kept), np.asarray(fam.mask))
    kept = breakage.break_bonds(fam.mask, s * (1 + 1e-12), S00)
    assert not np.asarray(kept).any()


def test_s0_history_uses_bonds_intact_at_the_start():
    alpha = 0.25
    model, p = _model(), _params(alpha)
    fam = model.family
    forces = _forces(True)
    # a call at rest: s0 goes from DBL_MAX to s00 - alpha * 0 = s00 (initial_state then puts DBL_MAX back,
    # as LAMMPS's set-up call finds no bonds: test_no_bond_breaks_at_step_1)
    s0_init = breakage.initial_s0(3, jnp.float64)
    _, intact, s0 = forces(model, jnp.zeros((3, 3)), fam.mask, s0_init, None, jnp.asarray(0), p)
    np.testing.assert_allclose(np.asarray(s0), S00, rtol=1e-15)

    s01, s12 = 1.2 * S00, 0.4 * S00
    f, intact, s0 = forces(model, _u(s01, s12), intact, s0, None, jnp.asarray(2), p)
    intact = np.asarray(intact)
    assert not intact[0, _slot(fam, 0, 1)] and intact[1, _slot(fam, 1, 2)]
    # node 0's only bond broke in this call but was intact at its start: it still sets s0_0
    np.testing.assert_allclose(np.asarray(s0), [S00 - alpha * s01, S00 - alpha * s12, S00 - alpha * s12], rtol=1e-12)
    assert np.asarray(f)[0, 0] == pytest.approx(C * VOL[1] * s01, rel=1e-9)

    # next call: node 0 has no intact bond, so its s0 becomes DBL_MAX; a stretch of 0.95 s00 on bond 1-2 now
    # exceeds min(s0_1, s0_2) = s00 - alpha * 0.4 s00 = 0.9 s00, so it breaks although s < s00
    s0_prev = np.asarray(s0)
    s12b = 0.95 * S00
    _, intact2, s0b = forces(model, _u(s01, s12b), jnp.asarray(intact), s0, None, jnp.asarray(3), p)
    assert not np.asarray(intact2).any()
    assert s0_prev[0] < 1.0 and float(s0b[0]) == np.finfo(np.float64).max
    np.testing.assert_allclose(np.asarray(s0b)[1:], [S00 - alpha * s12b, S00 - alpha * s12b], rtol=1e-12)
    assert float(np.asarray(breakage.damage(intact2, fam)).min()) == 1.0


def test_threshold_is_the_smaller_s0_of_the_two_ends():
    model = _model()
    fam = model.family
    s0 = jnp.asarray([0.002, 0.02, 0.03])
    crit = np.asarray(breakage.threshold(s0, fam, S00))
    assert crit[0, _slot(fam, 0, 1)] == 0.002 and crit[1, _slot(fam, 1, 0)] == 0.002
    assert crit[1, _slot(fam, 1, 2)] == 0.02 and crit[2, _slot(fam, 2, 1)] == 0.02
    # a stretch of 0.005 on both bonds breaks only 0-1 (node 0's low s0), not 1-2
    f = _forces(True)
    _, intact, _ = f(model, _u(0.005, 0.005), fam.mask, s0, None, jnp.asarray(2), _params(0.25))
    intact = np.asarray(intact)
    assert not intact[0, _slot(fam, 0, 1)] and intact[1, _slot(fam, 1, 2)]


def test_compression_never_breaks():
    model, p = _model(), _params(0.0)
    fam = model.family
    _, intact, _ = _forces(False)(model, _u(-0.5, -0.3), fam.mask, None, None, jnp.asarray(1), p)
    np.testing.assert_array_equal(np.asarray(intact), np.asarray(fam.mask))
