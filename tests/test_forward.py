"""The simulation as a pure function of its parameters (`pdjax.forward`), on a reduced plate impact
(plate-impact with a 4 mm plate, clamped beyond 3 mm: 985 nodes), float64, smooth damage w = 0.3.

- reverse-mode gradients of the smooth perforation radius w.r.t. s00 and alpha match central finite
  differences of the same smooth model to 1e-4 (80 steps: the plate is perforated, r = 0.79 mm, and
  the horizon is inside the range where gradients describe the function, see
  studies/smooth-gradients/gradient_horizon.py);
- forward mode (jvp) agrees with reverse mode; the three checkpointing schemes give the same gradient;
- vmap over indenter speeds equals separate runs; jit of the forward equals the forward;
- the stiff indenter (k = 1e20) and 600 m/s give finite gradients;
- so do those of the absorbed energy (the indenter's work);
- the sharp forward is the integrator's own run, its absorbed energy the integrator's indenter work;
  overflow and bad parameters are reported.
"""


import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pdjax
from pdjax import integrator
from pdjax.forward import ForwardError, make_forward
from scenes import SMALL_PLATE

pytestmark = pytest.mark.slow  # minutes: the whole module runs the full plate or a calibration

REDUCED = SMALL_PLATE + ["material.alpha=0.25", "damage.model=smooth",
           "damage.width=0.3", "run.steps=80"]
S00, ALPHA = 0.00627, 0.25


@pytest.fixture(scope="module")
def sim():
    return pdjax.setup(pdjax.load_scene("plate-impact", REDUCED))


@pytest.fixture(scope="module")
def fwd(sim):
    return make_forward(sim, chunk=10).sized_for([{"speed": 300.0}, {"speed": 600.0}, {"indenter_stiffness": 1e20}])


def _radius(fwd):
    return jax.jit(lambda s00, a: fwd({"s00": s00, "alpha": a}).perforation_radius)


def test_gradient_matches_central_differences(fwd):
    f = _radius(fwd)
    s00, a = jnp.asarray(S00), jnp.asarray(ALPHA)
    r, (g_s, g_a) = jax.jit(jax.value_and_grad(f, argnums=(0, 1)))(s00, a)
    assert 5e-4 < float(r) < 1.5e-3  # perforated: the gradient is not of an empty metric
    hs, ha = 1e-5 * S00, 1e-5
    fd_s = (f(s00 + hs, a) - f(s00 - hs, a)) / (2 * hs)
    fd_a = (f(s00, a + ha) - f(s00, a - ha)) / (2 * ha)
    assert abs(float(g_s)) > 1e-3 and abs(float(g_a)) > 1e-4
    np.testing.assert_allclose(float(g_s), float(fd_s), rtol=1e-4)
    np.testing.assert_allclose(float(g_a), float(fd_a), rtol=1e-4)


def test_absorbed_energy_gradient_matches_central_differences(fwd):
    f = jax.jit(lambda s00, a: fwd({"s00": s00, "alpha": a}).absorbed_energy)
    s00, a = jnp.asarray(S00), jnp.asarray(ALPHA)
    e, (g_s, g_a) = jax.jit(jax.value_and_grad(f, argnums=(0, 1)))(s00, a)
    assert float(e) > 0
    hs, ha = 1e-5 * S00, 1e-5
    fd_s = (f(s00 + hs, a) - f(s00 - hs, a)) / (2 * hs)
    fd_a = (f(s00, a + ha) - f(s00, a - ha)) / (2 * ha)
    assert abs(float(g_s)) * S00 > 1e-3 * float(e)  # s00 moves the energy: the check is not of a flat function
    np.testing.assert_allclose(float(g_s), float(fd_s), rtol=1e-4)
    np.testing.assert_allclose(float(g_a), float(fd_a), rtol=1e-4, atol=1e-6 * float(e))


def test_forward_mode_agrees_with_reverse_mode(fwd):
    f = lambda th: fwd(th).perforation_radius
    th = {"s00": jnp.asarray(S00), "alpha": jnp.asarray(ALPHA)}
    tangent = {"s00": jnp.asarray(S00), "alpha": jnp.asarray(0.5)}  # relative directions of similar size
    _, jvp = jax.jit(lambda t: jax.jvp(f, (th,), (t,)))(tangent)
    g = jax.jit(jax.grad(f))(th)
    vjp = g["s00"] * tangent["s00"] + g["alpha"] * tangent["alpha"]
    np.testing.assert_allclose(float(jvp), float(vjp), rtol=1e-9)


def test_checkpointing_schemes_give_the_same_gradient(fwd):
    short = fwd.replace(steps=30, chunk=7)  # 4 chunks and a rest of 2 steps
    grads = []
    for remat in ("nested", "chunk", "none"):
        f = lambda th, fw=short.replace(remat=remat): fw(th).kinetic_energy
        grads.append(jax.jit(jax.grad(f))({"s00": jnp.asarray(S00), "alpha": jnp.asarray(ALPHA),
                                           "indenter_stiffness": jnp.asarray(1e19)}))
    for k in grads[0]:
        assert float(grads[0][k]) != 0.0
        for g in grads[1:]:
            np.testing.assert_allclose(float(g[k]), float(grads[0][k]), rtol=1e-10)


def test_vmap_over_speeds_equals_separate_runs(fwd):
    speeds = jnp.asarray([300.0, 320.0])
    batch = jax.jit(jax.vmap(lambda v: fwd({"speed": v}).perforation_radius))(speeds)
    for v, r in zip(speeds, batch):
        np.testing.assert_allclose(float(r), float(fwd({"speed": v}).perforation_radius), rtol=1e-7)  # round-off, grown by fracture
    assert float(batch[0]) != float(batch[1])
    jitted = jax.jit(fwd)({"speed": 300.0})
    np.testing.assert_allclose(np.asarray(jitted.u), np.asarray(fwd({"speed": 300.0}).u), rtol=0, atol=1e-12)
    # Forward.map: side by side (shared contact-list rebuilds) and one after the other give the same runs
    for vectorize in (True, False):
        out = fwd.map({"speed": speeds}, {"alpha": 0.25}, vectorize=vectorize)
        np.testing.assert_allclose(np.asarray(out.perforation_radius), np.asarray(batch), rtol=1e-7)
        assert np.asarray(out.u).shape == (2, 3, fwd.model.n)
    with pytest.raises(KeyError, match="both batched and unbatched"):
        fwd.map({"speed": speeds}, {"speed": 300.0})


@pytest.mark.parametrize("theta", [{"indenter_stiffness": 1e20}, {"speed": 600.0}], ids=["k=1e20", "600 m/s"])
def test_extreme_cases_give_finite_gradients(fwd, theta):
    f = lambda s00, a: fwd({**theta, "s00": s00, "alpha": a}).perforation_radius
    out = fwd.check(fwd(theta))
    assert bool(out.finite)
    s00, a = jnp.asarray(S00), jnp.asarray(ALPHA)
    r, g = jax.jit(jax.value_and_grad(f, argnums=(0, 1)))(s00, a)
    assert np.isfinite(float(r)) and all(np.isfinite(float(x)) for x in g)
    # and right, not merely finite (a zero gradient is finite): central differences.  These runs are far
    # more curved than at 300 m/s: the differences reach the derivative only at h = 1e-7 (k = 1e20:
    # d/ds00 1.98368 against 1.98368, d/dalpha 0.0677 against 0.0674; at h = 1e-5 3.6 % and the other sign)
    hs, ha = 1e-7 * S00, 1e-7
    fd = ((f(s00 + hs, a) - f(s00 - hs, a)) / (2 * hs), (f(s00, a + ha) - f(s00, a - ha)) / (2 * ha))
    assert abs(float(g[0])) > 1e-3 and abs(float(g[1])) > 1e-3
    for got, want in zip(g, fd):
        np.testing.assert_allclose(float(got), float(want), rtol=1e-2)


def test_sharp_forward_is_the_integrator_run(sim):
    fwd = make_forward(sim, damage="sharp", steps=40, chunk=9).sized_for([{}])
    out = fwd({})
    cfg = fwd.config
    assert cfg.damage == "sharp" and cfg.absolute_positions == (sim.scene.run.arithmetic == "lammps")
    st = integrator.make_chunk(cfg, 40)(integrator.initial_state(sim.model, cfg, sim.params), sim.model, sim.params)
    np.testing.assert_allclose(np.asarray(out.u), np.asarray(st.u), rtol=0, atol=1e-15)
    live = np.asarray(st.bonds.intact)
    np.testing.assert_allclose(np.asarray(out.damage), np.asarray(pdjax.terms.breakage.damage(live, sim.model.family)))
    # the absorbed energy is the integrator's indenter work, after every step (inside the chunks of 9 and
    # in the last 4 steps, which are not a whole chunk) and at the end
    assert list(fwd.history_steps) == list(range(1, 41)) and out.energy_history.shape == (40,)
    for n in (1, 9, 13, 38):
        st_n = integrator.make_chunk(cfg, n)(integrator.initial_state(sim.model, cfg, sim.params), sim.model,
                                            sim.params)
        assert float(out.energy_history[n - 1]) == float(st_n.indenter_work)
    assert float(st.indenter_work) > 0
    assert float(out.absorbed_energy) == float(st.indenter_work) == float(out.energy_history[-1])
    assert np.all(np.diff(np.asarray(out.energy_history)) > 0)  # the plate resists the indenter all along


def test_overflow_is_reported(sim):
    small = make_forward(sim, steps=80, chunk=10)
    small = small.replace(config=small.config.replace(contact_kernel="jax", contact_rows=8, contact_capacity=1,
                                                      cell_capacity=1))  # the list's capacities
    out = small({})
    assert bool(out.overflow)
    with pytest.raises(ForwardError, match="sized_for"):
        small.check(out)


def test_bad_parameters_are_named(sim, fwd):
    with pytest.raises(KeyError, match="'s0'.*allowed: micromodulus"):
        fwd({"s0": 0.1})
    with pytest.raises(KeyError, match="'speed' or 'indenter_velocity'"):
        fwd({"speed": 1.0, "indenter_velocity": jnp.zeros(3)})
    no_alpha = pdjax.setup(pdjax.load_scene("plate-impact", REDUCED[:2] + ["run.steps=10"]))
    with pytest.raises(KeyError, match="alpha=True"):
        make_forward(no_alpha)({"alpha": 0.1})
    with pytest.raises(ValueError, match="remat"):
        make_forward(sim, remat="all")


def test_long_horizon_full_gradient_explodes_and_frozen_stays_bounded():
    """200 steps on the reduced plate (perforated at about 80): the exact gradient of the smooth model
    has grown by orders of magnitude (chaotic fracture), the frozen-stretch gradient has not, and it
    keeps the physical sign: a tougher bond (larger s00) makes a smaller hole."""
    sim = pdjax.setup(pdjax.load_scene("plate-impact", REDUCED[:3] + ["damage.model=smooth", "damage.width=0.1",
                                                                      "run.steps=200"]))
    norms = {}
    for mode in ("full", "frozen"):
        fwd = make_forward(sim, gradient=mode).sized_for([{}])
        g = jax.jit(jax.grad(lambda th: fwd(th).perforation_radius))({"s00": jnp.asarray(S00), "alpha": jnp.asarray(ALPHA)})
        rel = np.array([S00 * float(g["s00"]), float(g["alpha"])])  # metres per relative change
        assert np.all(np.isfinite(rel))
        norms[mode] = np.linalg.norm(rel)
        if mode == "frozen":
            assert rel[0] < 0.0
    assert norms["frozen"] < 1e-2  # under 10 mm of radius per unit relative change: bounded
    assert norms["full"] > 20.0 * norms["frozen"]


def test_hole_steps():
    from pdjax.forward import hole_steps

    scene = pdjax.load_scene("plate-impact")
    # sphere top at 1.55 + 1.5 mm, back face at -2 mm: 5.05 mm at 3e-5 m per step, x 1.25
    assert hole_steps(scene) == int(np.ceil(1.25 * 5.05e-3 / (300.0 * 1e-7)))
    assert hole_steps(scene, 200.0) > hole_steps(scene, 400.0)
    with pytest.raises(ValueError, match="speed"):
        hole_steps(scene, 0.0)


def test_checkpointed_gradient_memory_grows_with_chunks_not_steps(sim):
    """XLA's temporary buffers of the compiled gradient (compiled, not run): with the nested
    checkpoints, 4x the steps costs about 2x the memory (sqrt(steps) chunks of sqrt(steps) steps);
    without checkpoints it costs 4x."""
    def temp_bytes(steps, remat):
        fwd = make_forward(sim, steps=steps, remat=remat)
        g = jax.jit(jax.grad(lambda th: fwd(th).perforation_radius))
        return g.lower({"s00": jnp.asarray(S00)}).compile().memory_analysis().temp_size_in_bytes

    nested = temp_bytes(256, "nested") / temp_bytes(64, "nested")
    plain = temp_bytes(256, "none") / temp_bytes(64, "none")
    assert nested < 2.6 and plain > 3.5


def test_forward_is_a_pytree_argument(fwd):
    """Passed as an argument (not closed over), the model's arrays are inputs of the compiled program."""
    f = jax.jit(lambda fw, th: fw(th).perforation_radius)
    th = {"speed": jnp.asarray(300.0)}
    np.testing.assert_allclose(float(f(fwd, th)), float(fwd(th).perforation_radius), rtol=1e-9)
    leaves = jax.tree_util.tree_leaves(fwd)
    assert any(leaf is fwd.model.family.nbr for leaf in leaves)
