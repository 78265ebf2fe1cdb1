"""The compiled bond kernel's derivatives (`pdjax.terms.bond_tangent`, pdjax/native/bond_tangent.cc)
against JAX's derivatives of the JAX kernel, on the real scene mid-impact.

- one force call, every variant a scene can ask for: the tangent along random directions in every
  input at once (displacements, history, s0, s00, alpha, width, micromodulus) and the adjoint of random
  cotangents on every output, to round-off;
- the adjoint is the transpose of the tangent (the dot-product test), to round-off;
- ten steps of the impact: grad, jacfwd and jacrev in s00 and alpha are the JAX kernel's to 1e-10;
- a tangent on the lattice itself takes the JAX kernel's derivative.

Why not the position gradient of a whole run to 1e-10: the smooth history is a running maximum, and
bonds at rest sit exactly at its kink (over == h); which side a bond takes there depends on the last
bit of its stretch, and the two kernels (and XLA's own programs for one JAX function) round
differently.  JAX's own reverse mode then differs from its forward mode by 0.3 % on such a run.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pdjax
from pdjax import integrator, native
from pdjax.runner import Runner
from scenes import SMALL_PLATE

REDUCED = SMALL_PLATE
CALIBRATION = ["material.alpha=0.25", "indenter.velocity=[0,-200,0]"]
SMOOTH = ["damage.model=smooth", "damage.width=0.3"]

pytestmark = pytest.mark.skipif(not native.available(), reason=f"compiled kernel not built: {native.load()}")


def _mid_impact(sets, steps=60):
    """(config, model, params, state) after ``steps`` steps of the reduced plate-impact."""
    sim = pdjax.setup(pdjax.load_scene("plate-impact", REDUCED + CALIBRATION + sets + ["run.contact_kernel=jax"]))
    runner = Runner(sim.model, sim.config, sim.params, sim.initial_velocities, n_nodes=sim.n_nodes)
    return runner.config, sim.model, sim.params, runner.advance(runner.start(), steps)


def _kernels(cfg):
    return (integrator.reference_family(cfg.replace(bond_kernel="jax")),
            integrator.family_forces(cfg.replace(bond_kernel="compiled")))


PARAMS = ("s00", "alpha", "damage_width", "micromodulus")


def _call(family, model, p, step):
    """One force call as a function of (parameters, u, bonds)."""
    def f(q, u, bonds):
        return family(model, p._replace(**q), u, bonds, step)
    return f


def _random_like(tree, rng):
    def one(x):
        x = jnp.asarray(x)
        if not jnp.issubdtype(x.dtype, jnp.inexact):
            return np.zeros(x.shape, jax.dtypes.float0)
        spread = float(np.std(np.asarray(x))) or float(np.abs(np.asarray(x)).max()) or 1.0
        return jnp.asarray(rng.standard_normal(x.shape) * spread, x.dtype)
    return jax.tree.map(one, tree)


def _assert_close(a, b, rtol):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        x, y = np.asarray(x), np.asarray(y)
        if x.dtype == jax.dtypes.float0:
            continue
        if not np.issubdtype(x.dtype, np.floating):  # the bonds' intact flags: exactly the same
            np.testing.assert_array_equal(x, y)
            continue
        scale = np.max(np.abs(x))
        assert np.max(np.abs(x - y)) <= rtol * scale, (x.shape, np.max(np.abs(x - y)) / scale)


def _off_the_kinks(bonds, rng):
    """The breakage state moved by 1e-9 of itself at random: a bond whose stretch has not changed since
    the last step sits exactly on the kink of max(h, overstretch) (or of min(s0_i, s0_j)), and which
    side JAX takes there depends on whether XLA contracted a multiply-add in this program."""
    def nudge(x):
        x = jnp.asarray(x)
        if not jnp.issubdtype(x.dtype, jnp.floating) or x.ndim == 0:
            return x
        return x * (1 + 1e-9 * jnp.asarray(rng.standard_normal(x.shape), x.dtype))
    return jax.tree.map(nudge, bonds) if bonds is not None else None


VARIANTS = {
    "smooth": SMOOTH,
    "sharp": [],
    "sharp alpha 0": ["material.alpha=0"],
    "smooth alpha 0": SMOOTH + ["material.alpha=0"],
    "smooth displacement arithmetic": SMOOTH + ["run.arithmetic=displacement"],
    "smooth no contact": SMOOTH + ["terms.contact=false"],
    "no breakage": ["terms.breakage=false"],
    "float32 smooth": SMOOTH + ["run.dtype=float32"],
}
QUICK = ("smooth", "sharp", "smooth displacement arithmetic")


def _variant_params():
    return [pytest.param(v, marks=() if v in QUICK else pytest.mark.slow) for v in VARIANTS]


@pytest.mark.parametrize("variant", _variant_params())
def test_one_call_tangent_and_adjoint_are_the_jax_kernels(variant):
    cfg, model, p, state = _mid_impact(VARIANTS[variant])
    ref, fast = (_call(k, model, p, state.step + 1) for k in _kernels(cfg))
    q = {n: getattr(p, n) for n in PARAMS}
    rng = np.random.default_rng(0)
    primals = (q, state.u, _off_the_kinks(state.bonds, rng))
    tangents = _random_like(primals, rng)
    rtol = 1e-4 if cfg.dtype == "float32" else 1e-12
    jvp = lambda f: jax.jit(lambda t: jax.jvp(f, primals, t))(tangents)  # noqa: E731
    (out_a, tan_a), (out_b, tan_b) = jvp(ref), jvp(fast)
    _assert_close(out_a, out_b, rtol)
    _assert_close(tan_a, tan_b, rtol)
    cts = _random_like(out_a, rng)
    vjp = lambda f: jax.jit(lambda c: jax.vjp(f, *primals)[1](c))(cts)  # noqa: E731
    _assert_close(vjp(ref), vjp(fast), rtol)


def test_the_adjoint_is_the_transpose_of_the_tangent():
    cfg, model, p, state = _mid_impact(SMOOTH)
    _, fast = _kernels(cfg)
    f = _call(fast, model, p, state.step + 1)
    primals = ({n: getattr(p, n) for n in PARAMS}, state.u, state.bonds)
    rng = np.random.default_rng(1)
    v = _random_like(primals, rng)
    out, jv = jax.jit(lambda t: jax.jvp(f, primals, t))(v)
    w = _random_like(out, rng)
    jtw = jax.jit(lambda c: jax.vjp(f, *primals)[1](c))(w)

    def dot(a, b):
        pairs = [(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)) if np.asarray(x).dtype != jax.dtypes.float0]
        return sum(float(np.sum(np.asarray(x, np.float64) * np.asarray(y, np.float64))) for x, y in pairs)
    terms = [dot([x], [y]) for x, y in zip(jax.tree.leaves(v), jax.tree.leaves(jtw))
             if np.asarray(x).dtype != jax.dtypes.float0]
    assert abs(dot(jv, w) - dot(v, jtw)) <= 1e-12 * sum(abs(t) for t in terms)


def _ten_steps(kernel):
    """A function of (s00, alpha) through ten steps of the smooth impact: displacements, history and s0."""
    cfg, model, p, state = _mid_impact(SMOOTH, 40)
    step = integrator.make_step(cfg.replace(bond_kernel=kernel))

    def f(s00, alpha):
        q = p._replace(s00=s00, alpha=alpha)

        def one(st, _):  # a scan, not ten unrolled steps: the six programs below compile one step each
            st = step(st, model, q)
            return st, jnp.stack([1e10 * jnp.mean(st.u * st.u), jnp.mean(st.bonds.history), jnp.mean(st.bonds.s0)])

        return jnp.sum(jax.lax.scan(one, state, None, length=10)[1], axis=0)

    return f, (p.s00, p.alpha)


def test_ten_steps_gradients_in_s00_and_alpha_are_the_jax_kernels():
    results = {}
    for kernel in ("jax", "compiled"):
        f, args = _ten_steps(kernel)
        results[kernel] = [np.asarray(jax.jit(jax.jacfwd(f, argnums=(0, 1)))(*args)),
                           np.asarray(jax.jit(jax.jacrev(f, argnums=(0, 1)))(*args))]
        grad = np.asarray(jax.jit(jax.grad(lambda *a: jnp.sum(f(*a)), argnums=(0, 1)))(*args))
        np.testing.assert_allclose(grad, np.sum(results[kernel][1], axis=1), rtol=1e-12)
    for a, b in zip(results["jax"], results["compiled"]):
        assert np.all(np.abs(a) > 0)
        np.testing.assert_allclose(b, a, rtol=1e-10)


def test_a_tangent_on_the_lattice_takes_the_jax_kernels_derivative():
    cfg, model, p, state = _mid_impact(SMOOTH)
    ref, fast = _kernels(cfg)

    def f(family, vlam):
        m = dataclasses.replace(model, family=model.family._replace(vlam=vlam))
        return family(m, p, state.u, state.bonds, state.step + 1)[0]

    vlam = model.family.vlam
    t = jnp.ones_like(vlam)
    a = jax.jit(lambda: jax.jvp(lambda v: f(ref, v), (vlam,), (t,))[1])()
    b = jax.jit(lambda: jax.jvp(lambda v: f(fast, v), (vlam,), (t,))[1])()
    _assert_close(a, b, 1e-12)


def test_second_derivatives_say_to_take_the_jax_kernel():
    cfg, model, p, state = _mid_impact(SMOOTH, 5)
    _, fast = _kernels(cfg)

    def f(s00):
        return jnp.sum(fast(model, p._replace(s00=s00), state.u, state.bonds, state.step + 1)[1].history)

    with pytest.raises(NotImplementedError, match='second derivatives .* set run.bond_kernel = "jax"'):
        jax.hessian(f)(p.s00)
