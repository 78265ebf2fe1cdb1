"""Contact outside the bond family, searched afresh at every force call by a compiled kernel.

The JAX contact term (`pdjax.terms.contact`) finds the pairs outside the bond family through a Verlet
list (`pdjax.neighbor`): rebuilt whenever a node moved half a skin, fast debris searched at every step,
capacities that a driver grows when they overflow.  The compiled kernel (pdjax/native/contact.cc)
needs none of that: at every call its mobile nodes (those that moved more than half of horizon - r_c,
the only ones that can touch a node outside their family) look for partners in a hash grid of every
node, and the force goes to both ends of each pair found.  The force is the list's, to round-off.

The state's contact list is then the one built at the start and left alone: a run resumed with the
JAX kernel rebuilds it at its first step, as every node has moved since (rebuilding early is exact).

Derivatives: `outside_force` is a `jax.custom_jvp` whose tangent is JAX's derivative of the force of
the pairs the kernel found (`pair_force`, gathers and segment sums), so `jax.jvp`, `jax.jacfwd` and
`jax.grad` (which transposes that tangent) all apply, as to the JAX kernel.  The kernel records up to
``PAIRS_PER_NODE`` pairs per node (a node touches a few nodes outside its family); a call that found
more gives NaN tangents, never wrong ones.  Under `jax.vmap` the members run one after another.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from pdjax import material, native
from pdjax.space import norm2
from pdjax.terms import contact

PAIRS_PER_NODE = 2
MOBILE_MARGIN = 0.99  # searches a little more than the bound needs: round-off in |x - x0| cannot hide a pair


def choose(requested: str, *, used: bool, one_material: bool) -> str:
    """The kernel a scene's ``run.contact_kernel`` (auto, compiled or jax) gets (`pdjax.native.choose`)."""
    return native.choose("contact_kernel", requested, used=used, one_material=one_material)


def coefficients(model, p, dtype) -> jnp.ndarray:
    """The kernel's [4] coefficients: 15 c / horizon, r_c, the family's reach (the horizon) and the
    mobile threshold, the list's numbers for pairs outside the family (`pdjax.terms.contact`)."""
    c, horizon = material.pair_coefficients(model, p, 0, 0)
    rc = contact.RANGE * model.spacing
    mobile = MOBILE_MARGIN * max(0.5 * (model.horizon - rc), 0.0)
    return jnp.stack([jnp.asarray(v, dtype) for v in (contact.SCALE * c / horizon, rc, model.horizon, mobile)])


def search(x, x0, vol, coef):
    """The compiled kernel: (force density [3, N], pairs [2, P] (owner, partner), count [1]) of the
    pairs outside the bond family in contact at positions x; P = PAIRS_PER_NODE N + 64."""
    n, dt = x.shape[1], x.dtype
    shapes = [jax.ShapeDtypeStruct((3, n), dt), jax.ShapeDtypeStruct((2, PAIRS_PER_NODE * n + 64), jnp.int32),
              jax.ShapeDtypeStruct((1,), jnp.int32)]
    kernel = jax.ffi.ffi_call(native.target("contact", jnp.dtype(dt).name), shapes, vmap_method="sequential")
    f, pairs, count = kernel(x, x0, vol, coef)
    return f, pairs, count[0]


def _pair_gap(x, coef, pairs, count):
    """(dx partner - owner [3, P], r, gap r - r_c where in contact, else 0) of the recorded pairs."""
    i, j = pairs[0], pairs[1]
    valid = jnp.arange(pairs.shape[1]) < count
    dx = jnp.stack([x[d][j] - x[d][i] for d in range(3)])
    r = jnp.sqrt(jnp.where(valid, norm2(dx), 1.0))
    gap = jnp.where(valid & (r < coef[1]), r - coef[1], 0.0)
    return dx, r, gap


def pair_force(x, vol, coef, pairs, count) -> jnp.ndarray:
    """The force density [3, N] of the recorded pairs, in JAX (what the kernel computed, to round-off)."""
    dx, r, gap = _pair_gap(x, coef, pairs, count)
    w = coef[0] * gap / r
    i, j = pairs[0], pairs[1]
    n = x.shape[1]
    on_owner = [jax.ops.segment_sum(w * vol[j] * dx[d], i, num_segments=n) for d in range(3)]
    on_partner = [jax.ops.segment_sum(-w * vol[i] * dx[d], j, num_segments=n) for d in range(3)]
    return jnp.stack([a + b for a, b in zip(on_owner, on_partner)])


def pair_energy_virial(x, vol, coef, pairs, count):
    """(energy in joules, virial trace sum r . F in joules) of the recorded pairs (each pair once)."""
    _, r, gap = _pair_gap(x, coef, pairs, count)
    vv = vol[pairs[0]] * vol[pairs[1]]
    return jnp.sum(0.5 * coef[0] * vv * gap * gap), jnp.sum(-coef[0] * vv * gap * r)


@jax.custom_jvp
def outside_force(x, vol, coef, x0) -> jnp.ndarray:
    """Contact force density [3, N] of the pairs outside the bond family at positions x [3, N]
    (reference positions x0 [3, N], nodal volumes vol [N], `coefficients`)."""
    return search(x, x0, vol, coef)[0]


@outside_force.defjvp
def _outside_force_jvp(primals, tangents):
    x, vol, coef, x0 = primals
    dx, dvol, dcoef, _ = tangents  # x0 only decides which pairs are outside the family
    f, pairs, count = search(x, x0, vol, coef)
    _, df = jax.jvp(lambda a, b, c: pair_force(a, b, c, pairs, count), (x, vol, coef), (dx, dvol, dcoef))
    return f, jnp.where(count > pairs.shape[1], jnp.nan, df)  # pairs past the record: no tangent for them


def force(model, p, x) -> jnp.ndarray:
    """The contact force density [3, N] outside the bond family at positions x."""
    return outside_force(x, model.volume, coefficients(model, p, x.dtype), model.x0)


def energy_virial(model, p, x):
    """(energy in joules, virial trace) of the contacts outside the bond family at positions x,
    differentiable: the kernel only picks the pairs (no derivative reaches it), JAX sums over them."""
    coef = coefficients(model, p, x.dtype)
    _, pairs, count = search(*jax.lax.stop_gradient((x, model.x0, model.volume, coef)))
    return pair_energy_virial(x, model.volume, coef, pairs, count)
