"""The compiled contact search (`pdjax.terms.contact_kernel`, pdjax/native/contact.cc) against a
brute-force sum over every pair and against the JAX Verlet list it replaces (`pdjax.terms.contact`).

- random clouds: the kernel's force, pairs and count are the O(N^2) sum's, with mobile and resting
  nodes, family pairs excluded and a node at NaN ignored;
- the plate with one half pushed into the other (hundreds of pairs outside the family, the state the
  list's build, fast rows and capacities exist for): force and energy as the list's to round-off,
  a few steps of both kernels to round-off, derivatives (jvp, grad in positions and the
  micromodulus) as the list's, vmap equal to separate calls, too many pairs for the record giving NaN
  tangents;
- a whole calibration run is the list's to round-off, and a run resumed with the other kernel goes on
  as one run with that kernel.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pdjax
from pdjax import integrator, native, neighbor
from pdjax.runner import Runner
from pdjax.terms import contact, contact_kernel
from scenes import SMALL_PLATE

REDUCED = SMALL_PLATE
CALIBRATION = ["material.alpha=0.25", "indenter.velocity=[0,-200,0]"]

pytestmark = pytest.mark.skipif(not native.available(), reason=f"compiled kernel not built: {native.load()}")


def _brute(x, x0, vol, coef):
    """The force [3, N] and the set of pairs (i < j) in contact outside the family, over every pair."""
    k, rc, exclude, mobile = coef
    n = x.shape[1]
    ok = np.all(np.isfinite(x), axis=0)
    is_mobile = (np.sum((x - x0) ** 2, axis=0) > mobile ** 2) & ok
    f, pairs = np.zeros((3, n)), set()
    for i in range(n):
        for j in range(i + 1, n):
            if not (ok[i] and ok[j] and (is_mobile[i] or is_mobile[j])):
                continue
            d = x[:, j] - x[:, i]
            r = np.sqrt(np.sum(d * d))
            if r < rc and np.sum((x0[:, j] - x0[:, i]) ** 2) > exclude ** 2:
                w = k * (r - rc) / r
                f[:, i] += w * vol[j] * d
                f[:, j] -= w * vol[i] * d
                pairs.add((i, j))
    return f, pairs


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_clouds_match_the_sum_over_every_pair(seed):
    rng = np.random.default_rng(seed)
    n = 300
    x0 = rng.uniform(0.0, 0.02, (3, n))  # far apart at the start: most pairs outside the family
    x = rng.uniform(0.0, 0.004, (3, n))  # crowded now: many within r_c
    rest = rng.random(n) < 0.3
    x[:, rest] = x0[:, rest]  # resting nodes: only a mobile partner can reach them
    x[:, 7] = np.nan  # a blown-up node is neither searched nor found
    vol = rng.uniform(1e-10, 2e-10, n)
    coef = np.array([3e20, 6.75e-4, 1.5e-3, 4.1e-4])
    f, pairs, count = jax.jit(contact_kernel.search)(jnp.asarray(x), jnp.asarray(x0), jnp.asarray(vol),
                                                     jnp.asarray(coef))
    ref, ref_pairs = _brute(x, x0, vol, coef)
    count = int(count)
    assert count == len(ref_pairs) > 20
    got = {tuple(sorted(p)) for p in np.asarray(pairs)[:, :count].T}
    assert got == ref_pairs
    np.testing.assert_allclose(np.asarray(f), ref, rtol=1e-12, atol=1e-12 * np.max(np.abs(ref)))
    assert np.all(np.asarray(f)[:, 7] == 0)


@pytest.fixture(scope="module")
def pushed():
    """(model, params, config, u): the reduced calibration plate with its upper half pushed six lattice
    spacings sideways into the lower half, and a JAX contact list freshly built there with room."""
    sim = pdjax.setup(pdjax.load_scene("plate-impact", REDUCED + CALIBRATION + ["run.contact_kernel=jax"]))
    model = sim.model
    x0 = np.asarray(model.x0)
    mid = np.median(x0[1])
    u = np.zeros_like(x0)
    upper = x0[1] > mid
    u[0, upper] = 6 * model.spacing
    u[1, upper] = -0.8 * model.spacing  # into the lower half's top layer
    u += 0.05 * model.spacing * np.random.default_rng(0).standard_normal(u.shape)
    return model, sim.params, sim.config, jnp.asarray(u)


def _fresh_list(model, u):
    x = model.x0 + u
    cut, _, mobile = contact.reach(model.spacing, model.horizon, 0.3)
    n = model.n
    lst = neighbor.build(x, model.x0, cut, model.horizon, mobile, n, 96, 512)
    assert not bool(lst.overflow)
    return lst


def test_pushed_plate_force_and_energy_are_the_lists(pushed):
    model, p, _, u = pushed
    x = model.x0 + u
    lst = _fresh_list(model, u)
    ref = np.asarray(jax.jit(lambda x: contact.list_contact_force(model, p, x, lst))(x))
    got = np.asarray(jax.jit(lambda x: contact_kernel.force(model, p, x))(x))
    coef = contact_kernel.coefficients(model, p, x.dtype)
    count = int(contact_kernel.search(x, model.x0, model.volume, coef)[2])
    assert count > 500  # the state the list's capacities and fast rows are for (measured 779 pairs)
    scale = np.max(np.abs(ref))
    assert scale > 0
    assert np.max(np.abs(got - ref)) <= 1e-12 * scale
    e_ref, w_ref = contact.list_energy_virial(x, lst.rows, model.volume, p.micromodulus, model.horizon, model.spacing)
    e, w = contact_kernel.energy_virial(model, p, x)
    np.testing.assert_allclose([float(e), float(w)], [float(e_ref), float(w_ref)], rtol=1e-12)


def test_pushed_plate_steps_are_the_lists(pushed):
    model, p, cfg, u = pushed
    runs = {}
    for kernel in ("jax", "compiled"):
        c = cfg.replace(contact_kernel=kernel, contact_rows=model.n, contact_active=model.n, contact_capacity=96,
                        cell_capacity=512)
        state = integrator.initial_state(model, c, p)
        state = state._replace(u=u, contact=_fresh_list(model, u))
        out = integrator.make_chunk(c, 10)(state, model, p)
        assert not bool(out.contact.overflow)
        runs[kernel] = np.asarray(out.u)
    moved = np.max(np.abs(runs["jax"] - np.asarray(u)))
    assert moved > 0
    assert np.max(np.abs(runs["compiled"] - runs["jax"])) <= 1e-9 * moved


def _scalar(force_of, weights):
    return lambda x, c: jnp.sum(weights * force_of(x, c)) * 1e-12


def test_derivatives_are_the_lists(pushed):
    model, p, _, u = pushed
    x = model.x0 + u
    lst = _fresh_list(model, u)
    weights = jax.random.normal(jax.random.PRNGKey(1), x.shape)
    ref = _scalar(lambda x, c: contact.list_contact_force(model, p._replace(micromodulus=c), x, lst), weights)
    fast = _scalar(lambda x, c: contact_kernel.force(model, p._replace(micromodulus=c), x), weights)
    c = jnp.asarray(p.micromodulus)
    g_ref = jax.jit(jax.grad(ref, argnums=(0, 1)))(x, c)
    g = jax.jit(jax.grad(fast, argnums=(0, 1)))(x, c)
    for a, b in zip(g_ref, g):
        a, b = np.asarray(a), np.asarray(b)
        assert np.max(np.abs(a)) > 0
        np.testing.assert_allclose(b, a, rtol=1e-10, atol=1e-10 * np.max(np.abs(a)))
    dx = 1e-3 * model.spacing * jax.random.normal(jax.random.PRNGKey(2), x.shape)
    t_ref = jax.jvp(lambda x: contact.list_contact_force(model, p, x, lst), (x,), (dx,))[1]
    t = jax.jvp(lambda x: contact_kernel.force(model, p, x), (x,), (dx,))[1]
    t_ref, t = np.asarray(t_ref), np.asarray(t)
    assert np.max(np.abs(t_ref - t)) <= 1e-10 * np.max(np.abs(t_ref))


def test_too_many_pairs_for_the_record_give_nan_tangents(pushed, monkeypatch):
    model, p, _, u = pushed
    x = model.x0 + u
    monkeypatch.setattr(contact_kernel, "PAIRS_PER_NODE", 0)  # room for 64 pairs
    f, df = jax.jvp(lambda x: contact_kernel.force(model, p, x), (x,), (jnp.ones_like(x),))
    assert np.all(np.isfinite(np.asarray(f))) and np.all(np.isnan(np.asarray(df)))


def test_vmap_equals_separate_calls(pushed):
    model, p, _, u = pushed
    shifts = jnp.asarray([0.0, 0.1, 0.2]) * model.spacing
    call = lambda s: contact_kernel.force(model, p, model.x0 + u + s)  # noqa: E731
    batched = np.asarray(jax.jit(jax.vmap(call))(shifts))
    for k in range(3):
        np.testing.assert_array_equal(np.asarray(jax.jit(call)(shifts[k])), batched[k])


def test_auto_takes_the_compiled_kernel_and_none_without_contact():
    sim = pdjax.setup(pdjax.load_scene("plate-impact", REDUCED))
    assert sim.scene.run.contact_kernel == "auto" and sim.config.contact_kernel == "compiled"
    off = pdjax.setup(pdjax.load_scene("plate-impact", REDUCED + ["terms.contact=false"]))
    assert off.config.contact_kernel == "jax"  # no contact: nothing to choose, nothing compiled in


def _run(sets, steps, kernel, state=None):
    sim = pdjax.setup(pdjax.load_scene("plate-impact", sets + [f"run.contact_kernel={kernel}"]))
    runner = Runner(sim.model, sim.config, sim.params, sim.initial_velocities, n_nodes=sim.n_nodes)
    return sim, runner.advance(runner.start() if state is None else state, steps)


@pytest.mark.slow
def test_a_calibration_run_is_the_lists():
    sims, ends = {}, {}
    for kernel in ("jax", "compiled"):
        sims[kernel], ends[kernel] = _run(CALIBRATION, 800, kernel)
    a, b = np.asarray(ends["jax"].u), np.asarray(ends["compiled"].u)
    assert int(ends["jax"].contact.builds) > 0 and int(ends["compiled"].contact.builds) == 0
    assert np.max(np.abs(a - b)) <= 1e-6 * np.max(np.abs(a))  # round-off, grown over 800 steps of fracture
    np.testing.assert_array_equal(np.asarray(ends["jax"].bonds.intact), np.asarray(ends["compiled"].bonds.intact))


def test_a_run_resumed_with_the_other_kernel_goes_on_as_with_it():
    """The compiled kernel leaves the state's list as it was built; resumed with the list, it rebuilds
    at the first step, and the run is the list's from there (to round-off)."""
    sets = REDUCED + CALIBRATION
    _, mid = _run(sets, 200, "compiled")
    assert int(mid.contact.builds) == 0
    _, on_list = _run(sets, 100, "jax", mid)
    _, on_kernel = _run(sets, 100, "compiled", mid)
    assert int(on_list.contact.builds) > 0
    a, b = np.asarray(on_list.u), np.asarray(on_kernel.u)
    assert np.max(np.abs(a - b)) <= 1e-9 * np.max(np.abs(a))
