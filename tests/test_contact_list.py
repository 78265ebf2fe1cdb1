"""Contact: the bond-family part plus the Verlet list equal a brute-force sum over all pairs, and a list
that overflows is reallocated and the chunk redone, without changing the result."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pdjax
from pdjax import integrator, neighbor, sizing
from pdjax.scene import VelocitySection
from pdjax.space import norm2
from pdjax.terms import contact, pmb
from scenes import SMALL_PLATE

A = 0.0005
HORIZON = 0.0015001
C = 1.0e22


def brute_force_contact(x0, x, vol):
    """Force density on every node from every other node closer than d_ij = min(0.9 r0, 1.35 a)."""
    dx = x[None, :, :] - x[:, None, :]  # x_j - x_i
    r = np.linalg.norm(dx, axis=-1)
    r0 = np.linalg.norm(x0[None, :, :] - x0[:, None, :], axis=-1)
    d = np.minimum(0.9 * r0, 1.35 * A)
    np.fill_diagonal(r, np.inf)
    gap = np.where(r < d, r - d, 0.0)
    w = 15.0 * C * vol[None, :] * gap / (HORIZON * r)
    return np.einsum("ij,ijk->ik", w, dx)


def scene(**over):
    raw = {
        "name": "debris",
        "material": {"density": 2700.0, "micromodulus": C, "horizon": HORIZON, "s00": 0.005},
        "lattice": {"spacing": A},
        "target": {"shape": "block", "bounds": [0, 0.004, 0, 0.002, 0, 0.004]},
        "run": {"dt": 1e-8, "steps": 40, "output_every": 20, "contact_kernel": "jax"},  # the list's tests
    }
    for k, v in over.items():
        sec, key = k.split(".")
        raw.setdefault(sec, {})[key] = v
    return pdjax.scene.scene_from_dict(raw)


@pytest.fixture(scope="module")
def sim():
    return pdjax.setup(scene())


def scrambled(sim, seed):
    """Displacements that throw a third of the nodes several spacings across the body."""
    rng = np.random.default_rng(seed)
    n = sim.n_nodes
    u = rng.normal(scale=0.05 * A, size=(n, 3))
    far = rng.random(n) < 0.33
    u[far] += rng.normal(scale=2.5 * A, size=(far.sum(), 3))
    return u


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_family_plus_list_equals_brute_force(sim, seed):
    u = scrambled(sim, seed)
    x = sim.reference_positions + u
    model = sim.model
    cfg = sim.config.replace(contact_rows=sim.n_nodes, contact_capacity=64, cell_capacity=96,
                              contact_active=sim.n_nodes, contact_fast=32, contact_fast_active=32)
    fam = model.family
    ut = jnp.asarray(u.T)
    geom = pmb.geometry(ut, fam)
    f = contact.family_force(geom, fam, contact.family_distance(fam, A), C, HORIZON)
    lst = integrator.build_contact_list(model, cfg, ut, model.x0)  # the fast nodes: those thrown farthest
    assert not bool(lst.overflow) and int(lst.need[4]) > 0  # the fast nodes have contacts of their own
    f = f + contact.list_contact_force(model, sim.params, jnp.asarray(x.T), lst)
    ref = brute_force_contact(sim.reference_positions, x, np.asarray(model.volume))
    assert np.abs(ref).max() > 0 and int(lst.need[2]) > 0  # contacts exist, mobile nodes own rows
    np.testing.assert_allclose(np.asarray(f).T, ref, rtol=1e-10, atol=1e-12 * np.abs(ref).max())
    # the list lists each pair once and only pairs outside the bond family
    listed = [(int(i), int(j)) for rows in lst.parts
              for i, row, ok in zip(np.asarray(rows.owner), np.asarray(rows.idx), np.asarray(rows.valid)) for j in row[ok]]
    pairs = set(listed)
    assert len(pairs) == len(listed) and all((j, i) not in pairs for i, j in pairs)
    assert all(np.linalg.norm(sim.reference_positions[i] - sim.reference_positions[j]) > HORIZON for i, j in pairs)


@pytest.mark.slow
def test_overflow_is_detected(sim):
    u = jnp.asarray(scrambled(sim, 0).T)
    model = sim.model
    reach, _, mobile = integrator.contact_reach(model, sim.config)
    tiny = neighbor.build(model.x0 + u, model.x0, reach, model.horizon, mobile, 8, 1, 1, 8, model.x0, 2, 2)
    assert bool(tiny.overflow)
    need = np.asarray(tiny.need)
    assert need[0] > 1 and need[1] > 1 and need[2] > 8 and need[3] > 2 and need[4] > 2


@pytest.mark.slow
def test_reallocation_redoes_the_chunk():
    """A run whose lists start far too small ends where a run with ample capacity ends."""
    over = {"indenter.radius": 0.0015, "indenter.stiffness": 1e20, "indenter.center": [0.002, 0.00351, 0.002],
            "indenter.velocity": [0.0, -800.0, 0.0], "run.dt": 5e-8, "run.steps": 60, "run.output_every": 20}
    big = pdjax.run(pdjax.setup(scene(**over, **{"contact.capacity": 64, "contact.cell_capacity": 96})),
                    progress=False, limits=False, log=None)
    logs = []
    small_sim = pdjax.setup(scene(**over, **{"contact.capacity": 1, "contact.cell_capacity": 1}))
    small = pdjax.run(small_sim, progress=False, limits=False, log=logs.append)
    assert small.reallocations > 0 and any("reallocated" in m for m in logs)
    assert int(big.state.contact.need[2]) > 0  # some nodes became mobile, so the list was used
    np.testing.assert_allclose(np.asarray(small.state.u), np.asarray(big.state.u), rtol=0, atol=1e-12 * A)


@pytest.mark.slow
def test_debris_run_never_misses_a_pair():
    """At every step of a run that shatters a block into fast debris, the Verlet list plus the fast
    nodes' search give the force of a brute-force sum over all never-bonded pairs in range."""
    over = {"indenter.radius": 0.0015, "indenter.stiffness": 1e20, "indenter.center": [0.002, 0.00351, 0.002],
            "indenter.velocity": [0.0, -800.0, 0.0], "run.dt": 5e-8, "run.steps": 120, "contact.fast": 24,
            "contact.capacity": 64, "contact.cell_capacity": 96}
    sc = scene(**over)
    # a shear of +-1000 m/s across the block tears it: its layers slide over each other, so nodes meet
    # nodes they were never bonded to, and torn-off fragments fly
    sc = dataclasses.replace(sc, velocities=(VelocitySection(kind="ramp", component="x", vlo=1000.0, vhi=-1000.0,
                                                             axis="y", lo=0.0, hi=0.002, sum=False),))
    sim = pdjax.setup(sc)
    model, p = sim.model, sim.params
    cfg = sim.config.replace(contact_rows=sim.n_nodes, contact_active=sim.n_nodes, contact_fast_active=24)
    step = integrator.make_step(cfg)
    x0 = model.x0
    d0 = jnp.sqrt(norm2(x0[:, :, None] - x0[:, None, :]))
    never = (d0 > model.horizon)  # pairs outside the bond family (the diagonal is 0)
    rc = contact.RANGE * A

    def brute(x):
        dx = x[:, None, :] - x[:, :, None]  # x_j - x_i
        r = jnp.sqrt(jnp.where(never, norm2(dx), 1.0))
        hit = never & (r < rc)
        w = jnp.where(hit, 15.0 * C * (r - rc) / (HORIZON * r), 0.0) * model.volume[None, :]
        return jnp.sum(w[None] * dx, axis=-1), jnp.sum(hit) // 2

    @jax.jit
    def run(state):
        def body(s, _):
            s = step(s, model, p)
            x = x0 + s.u
            f_list = contact.list_contact_force(model, p, x, s.contact)
            f_ref, pairs = brute(x)
            err = jnp.max(jnp.abs(f_list - f_ref)) / jnp.maximum(jnp.max(jnp.abs(f_ref)), 1e-300)
            return s, (err, pairs, jnp.sum(s.contact.fast_valid))
        return jax.lax.scan(body, state, None, length=120)

    state = integrator.initial_state(model, cfg, p, jnp.asarray(sim.v0.T))
    final, (err, pairs, fast_pairs) = run(state)
    err, pairs, fast_pairs = map(np.asarray, (err, pairs, fast_pairs))
    assert not bool(final.contact.overflow)
    assert (pairs > 0).sum() > 30 and fast_pairs.max() > 0  # contacts at many steps, some of fast nodes
    assert int(final.contact.builds) < 120  # the fast nodes' search spared rebuilds
    assert err[pairs > 0].max() < 1e-10 and np.all(err[pairs == 0] == 0)


@pytest.mark.slow
@pytest.mark.skipif(not pdjax.native.available(), reason="compiled kernels not built")
def test_debris_run_compiled_search_never_misses_a_pair():
    """The same shattering run stepped with the compiled search (`pdjax.terms.contact_kernel`): at every
    step its force is the brute-force sum over all never-bonded pairs in range."""
    from pdjax.terms import contact_kernel

    over = {"indenter.radius": 0.0015, "indenter.stiffness": 1e20, "indenter.center": [0.002, 0.00351, 0.002],
            "indenter.velocity": [0.0, -800.0, 0.0], "run.dt": 5e-8, "run.steps": 120,
            "run.contact_kernel": "compiled"}
    sc = dataclasses.replace(scene(**over), velocities=(VelocitySection(
        kind="ramp", component="x", vlo=1000.0, vhi=-1000.0, axis="y", lo=0.0, hi=0.002, sum=False),))
    sim = pdjax.setup(sc)
    model, p = sim.model, sim.params
    assert sim.config.contact_kernel == "compiled"
    step = integrator.make_step(sim.config)
    x0 = model.x0
    never = jnp.sqrt(norm2(x0[:, :, None] - x0[:, None, :])) > model.horizon
    rc = contact.RANGE * A

    @jax.jit
    def run(state):
        def body(s, _):
            s = step(s, model, p)
            x = x0 + s.u
            dx = x[:, None, :] - x[:, :, None]
            r = jnp.sqrt(jnp.where(never, norm2(dx), 1.0))
            hit = never & (r < rc)
            w = jnp.where(hit, 15.0 * C * (r - rc) / (HORIZON * r), 0.0) * model.volume[None, :]
            f_ref = jnp.sum(w[None] * dx, axis=-1)
            f = contact_kernel.force(model, p, x)
            err = jnp.max(jnp.abs(f - f_ref)) / jnp.maximum(jnp.max(jnp.abs(f_ref)), 1e-300)
            return s, (err, jnp.sum(hit) // 2)
        return jax.lax.scan(body, state, None, length=120)

    _, (err, pairs) = run(integrator.initial_state(model, sim.config, p, jnp.asarray(sim.v0.T)))
    err, pairs = np.asarray(err), np.asarray(pairs)
    assert (pairs > 0).sum() > 30  # contacts at many steps
    assert err[pairs > 0].max() < 1e-10 and np.all(err[pairs == 0] == 0)


def test_grown_capacities_take_ladder_values_so_nearby_needs_share_programs():
    """Members of an ensemble overflow at slightly different sizes (681 and 678 rows were seen); on the
    ladder they ask for the same shapes, so the second finds its programs compiled."""
    assert [sizing.ladder(n) for n in range(1, 14)] == [1, 2, 3, 4, 6, 6, 8, 8, 12, 12, 12, 12, 16]
    for n in range(1, 5000):
        m = sizing.ladder(n)
        assert n <= m < 1.5 * n + 1 and m == sizing.ladder(m)
    sim = pdjax.setup(pdjax.load_scene("plate-impact", SMALL_PLATE))
    grown = [sizing.grown_capacities(sim.config, [10, 20, need, 30, 5], 10**6) for need in (678 // 1.5, 681 // 1.5)]
    assert grown[0] == grown[1] and grown[0].capacities.contact_rows == sizing.ladder(grown[0].capacities.contact_rows)
