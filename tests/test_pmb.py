"""PMB bond force and contact force against automatic differentiation of their energies.

The force densities of `pdjax.terms.pmb` and of the bond-family contact in `pdjax.terms.contact` must be
conservative: f_i = -(1/V_i) dE/du_i with E the energy function of the same module, differentiated by
jax.grad.  Both are pair forces along the bond, so the nodal forces V_i f_i sum to zero and so do their
torques.  Unequal node volumes and a symmetric set of broken bonds make the check sharper than a
uniform lattice would.
"""

import numpy as np
import jax
import jax.numpy as jnp
import pytest

from pdjax.bonds import build_family
from pdjax.terms import contact, pmb

A = 5e-4
HORIZON = 3.0001 * A
C = 7.8092e22


def _body(seed=0, shape=(6, 5, 4)):
    rng = np.random.default_rng(seed)
    ijk = np.stack(np.meshgrid(*(np.arange(n) for n in shape), indexing="ij"), -1).reshape(-1, 3)
    x0 = ijk * A
    vol = A**3 * rng.uniform(0.5, 1.5, len(x0))
    fam = build_family(x0, vol, HORIZON, A)
    return x0, jnp.asarray(vol), fam, rng


def _symmetric_breaks(fam, rng, fraction=0.2):
    """A random live mask [N, M] in which a broken bond is broken at both ends."""
    nbr, mask = np.asarray(fam.nbr), np.asarray(fam.mask)
    n = len(nbr)
    keep = rng.uniform(size=(n, n)) > fraction
    keep = np.triu(keep) | np.triu(keep, 1).T
    return jnp.asarray(mask & keep[np.arange(n)[:, None], nbr])


def _torque(x0, u, f, vol):
    x = np.asarray(x0).T + np.asarray(u)  # [3, N]
    F = np.asarray(f) * np.asarray(vol)
    return np.cross(x.T, F.T).sum(axis=0), np.sum(np.linalg.norm(np.cross(x.T, F.T), axis=1))


@pytest.mark.parametrize("broken", [False, True])
def test_pmb_force_is_minus_energy_gradient(broken):
    x0, vol, fam, rng = _body()
    live = _symmetric_breaks(fam, rng) if broken else fam.mask
    if broken:
        assert int(jnp.sum(fam.mask & ~live)) > 0
    u = jnp.asarray(rng.normal(scale=2e-3 * A, size=(3, len(x0))))

    def energy(u):
        geom = pmb.geometry(u, fam)
        return pmb.energy(pmb.stretch(geom, fam), fam, live, vol, C)

    geom = pmb.geometry(u, fam)
    f = pmb.force(geom, pmb.stretch(geom, fam), fam, live, C)
    g = -jax.grad(energy)(u) / vol
    rel = float(jnp.linalg.norm(f - g) / jnp.linalg.norm(f))
    assert rel < 1e-10, rel

    F = f * vol  # nodal forces (N)
    scale = float(jnp.sum(jnp.abs(F)))
    assert float(jnp.max(jnp.abs(jnp.sum(F, axis=1)))) < 1e-12 * scale
    torque, tscale = _torque(x0, u, f, vol)
    assert np.max(np.abs(torque)) < 1e-12 * tscale


def test_pmb_energy_of_a_single_bond():
    """Two nodes a apart, stretched by s: E = 1/2 c s^2 r0 V_i V_j (lam = 1 at r0 = a < delta - a/2)."""
    x0 = np.array([[0.0, 0.0, 0.0], [A, 0.0, 0.0]])
    vol = jnp.asarray([1.0e-10, 2.0e-10])
    fam = build_family(x0, np.asarray(vol), 1.5 * A, A)
    s = 3e-3
    u = jnp.asarray([[0.0, s * A], [0.0, 0.0], [0.0, 0.0]])
    geom = pmb.geometry(u, fam)
    st = pmb.stretch(geom, fam)
    e = float(pmb.energy(st, fam, fam.mask, vol, C))
    assert e == pytest.approx(0.5 * C * s**2 * A * 1e-10 * 2e-10, rel=1e-10)
    f = np.asarray(pmb.force(geom, st, fam, fam.mask, C))
    # node 0 is pulled towards +x by c V_1 s, node 1 towards -x by c V_0 s
    np.testing.assert_allclose(f[0], [C * 2e-10 * s, -C * 1e-10 * s], rtol=1e-10)
    np.testing.assert_allclose(f[1:], 0.0, atol=1e-30)


def test_contact_force_is_minus_energy_gradient():
    """Positions scaled by 0.85 about the centre (plus noise): nearest neighbours (r0 = a, d = 0.9 a)
    and face diagonals (r0 = 1.41 a, d = 1.27 a) are in contact, pairs at r0 >= 2a are not."""
    x0, vol, fam, rng = _body(seed=1)
    xc = x0 - x0.mean(axis=0)
    u = jnp.asarray((-0.15 * xc).T + rng.normal(scale=0.01 * A, size=(3, len(x0))))
    d = contact.family_distance(fam, A)
    geom = pmb.geometry(u, fam)
    in_contact = np.asarray(fam.mask & (geom.r < d))
    r0 = fam.dense("r0")
    assert in_contact[np.isclose(r0, A) & np.asarray(fam.mask)].mean() == 1.0
    assert in_contact.sum() > 0 and not in_contact[np.asarray(fam.mask) & (r0 > 1.9 * A)].any()

    def energy(u):
        g = pmb.geometry(u, fam)
        return contact.family_energy_virial(g, fam, d, C, HORIZON, vol)[0]

    f = contact.family_force(geom, fam, d, C, HORIZON)
    g = -jax.grad(energy)(u) / vol
    rel = float(jnp.linalg.norm(f - g) / jnp.linalg.norm(f))
    assert rel < 1e-10, rel
    # repulsive: the contact energy is positive and the forces push the compressed body outwards
    assert float(energy(u)) > 0
    assert float(jnp.sum(f * jnp.asarray(xc.T))) > 0
    F = f * vol
    assert float(jnp.max(jnp.abs(jnp.sum(F, axis=1)))) < 1e-12 * float(jnp.sum(jnp.abs(F)))
    torque, tscale = _torque(x0, u, f, vol)
    assert np.max(np.abs(torque)) < 1e-12 * tscale


def test_contact_energy_of_one_pair():
    """One pair at r0 = a pushed to r = 0.8 a: E = V_i V_j 15 c (r - 0.9 a)^2 / (2 delta)."""
    x0 = np.array([[0.0, 0.0, 0.0], [A, 0.0, 0.0]])
    vol = jnp.asarray([1.0e-10, 3.0e-10])
    fam = build_family(x0, np.asarray(vol), HORIZON, A)
    u = jnp.asarray([[0.0, -0.2 * A], [0.0, 0.0], [0.0, 0.0]])
    geom = pmb.geometry(u, fam)
    d = contact.family_distance(fam, A)
    e, _ = contact.family_energy_virial(geom, fam, d, C, HORIZON, vol)
    gap = -0.1 * A
    assert float(e) == pytest.approx(1e-10 * 3e-10 * 15 * C * gap**2 / (2 * HORIZON), rel=1e-10)
    f = np.asarray(contact.family_force(geom, fam, d, C, HORIZON))
    # node 0 is pushed to -x with 15 c V_1 |gap| / delta
    assert f[0, 0] == pytest.approx(-15 * C * 3e-10 * 0.1 * A / HORIZON, rel=1e-10)
    assert f[0, 1] == pytest.approx(15 * C * 1e-10 * 0.1 * A / HORIZON, rel=1e-10)


@pytest.mark.slow
@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
def test_both_bond_gathers_give_the_same_bits(dtype):
    """run.gather = "rows" reads each partner's three values at once instead of one coordinate at a
    time (a memory layout, issue 12 item 5): geometry, its absolute-position form and the energy's
    gradient must be bit for bit those of the default."""
    x0, vol, fam, rng = _body(shape=(5, 4, 3))
    fam = type(fam)(*[None if a is None else (jnp.asarray(a, dtype) if np.issubdtype(np.asarray(a).dtype, np.floating)
                                              else jnp.asarray(a)) for a in fam])
    u = jnp.asarray(rng.normal(scale=2e-3 * A, size=(3, len(x0))), dtype)
    x = jnp.asarray(x0.T, dtype) + u
    for a, b in ((pmb.geometry(u, fam), pmb.geometry(u, fam, "rows")),
                 (pmb.geometry_absolute(x, fam), pmb.geometry_absolute(x, fam, "rows"))):
        for fa, fb in zip(a, b):
            assert fa.dtype == dtype and np.array_equal(np.asarray(fa), np.asarray(fb))
    grads = [jax.grad(lambda u, g=g: pmb.energy(pmb.stretch(pmb.geometry(u, fam, g), fam), fam, fam.mask,
                                                vol.astype(dtype), C))(u) for g in ("coordinates", "rows")]
    assert np.any(np.asarray(grads[0]) != 0) and np.array_equal(np.asarray(grads[0]), np.asarray(grads[1]))
