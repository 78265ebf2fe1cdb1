"""The bond family in one compiled pass: PMB forces, the family's contact, breaking and Eq. 8.

`pdjax.native` builds the C++ kernel (pdjax/native/bond_family.cc).  Per force call it reads each
bond slot once and computes what `pdjax.terms.pmb`, the family part of `pdjax.terms.contact`,
`pdjax.terms.breakage` and `pdjax.terms.smooth_breakage` compute in separate [N, M] passes:
the force density [3, N] on the bond family and the breakage state after the step.

Derivatives: the kernel is a `jax.custom_jvp` whose rule is the JAX kernel's own JVP (``reference``),
so `jax.jvp`, `jax.jacfwd` and (by JAX's transposition of that rule) `jax.grad` see exactly the JAX
kernel, values included: a differentiated run costs what it did with the JAX kernel, and an undifferentiated
one takes the compiled pass.  Under `jax.vmap` the members are computed one after another
(``vmap_method="sequential"``), each a whole kernel call.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from pdjax import material, native
from pdjax.terms import contact
from pdjax.terms.breakage import SharpBonds
from pdjax.terms.smooth_breakage import SmoothBonds

MODES = {"unbreakable": 0, "sharp": 1, "smooth": 2}


def choose(requested: str, *, bonds: bool, one_material: bool) -> str:
    """The kernel a scene's ``run.bond_kernel`` (auto, compiled or jax) gets: "compiled" or "jax"
    (`pdjax.native.choose`)."""
    return native.choose("bond_kernel", requested, used=bonds, one_material=one_material)


def mode_of(config) -> str:
    """The breakage rule the kernel applies: unbreakable, sharp or smooth."""
    if not (config.bonds and config.breakage):
        return "unbreakable"
    return "smooth" if config.damage == "smooth" else "sharp"


def has_history(config) -> bool:
    """Whether the kernel carries Eq. 8's s0 (a breakage rule, and alpha != 0)."""
    return mode_of(config) != "unbreakable" and config.s0_history


def _inputs(config, model, p, u, bonds, step):
    """The kernel's arguments, in bond_family.cc's order (a 1-element stand-in where one is unused)."""
    fam, dt = model.family, u.dtype
    mode = mode_of(config)
    k = material.bond_coefficients(model, p)
    history = has_history(config)
    # a coefficient the scene's variant does not read is not an input (a 0 in its place): nothing of a
    # term that is off reaches the kernel, as nothing of it is in the JAX kernel's trace
    kc = contact.SCALE * k.c / k.contact_horizon if config.contact else 0.0  # contact.family_weight's order
    coef = jnp.stack([jnp.asarray(v, dt) for v in (
        k.c, k.s00 if mode != "unbreakable" else 0.0, k.alpha if history else 0.0, kc,
        p.damage_width if mode == "smooth" else 0.0, contact.RANGE * model.spacing)])
    pos = model.x0 + u if config.absolute_positions else u
    length = fam.r0_abs if config.absolute_positions else fam.inv_r0
    one = jnp.zeros((1,), dt)
    intact = bonds.intact if mode == "sharp" else fam.mask
    hist = bonds.history if mode == "smooth" else one
    s0 = bonds.s0 if history else one
    return (pos, fam.nbr, fam.xi, length, fam.vlam, fam.vol, fam.r0, fam.mask, intact, hist, s0, coef,
            jnp.asarray(step, jnp.int32))


def _call(config) -> Callable:
    """``call(model, p, u, bonds, step) -> (f, bonds)`` through the compiled kernel."""
    mode, history = mode_of(config), has_history(config)

    def call(model, p, u, bonds, step):
        n, m = model.family.nbr.shape
        dt = u.dtype
        shapes = [jax.ShapeDtypeStruct((3, n), dt),
                  jax.ShapeDtypeStruct((n, m) if mode == "sharp" else (1,), jnp.bool_),
                  jax.ShapeDtypeStruct((n, m) if mode == "smooth" else (1,), dt),
                  jax.ShapeDtypeStruct((n,) if history else (1,), dt)]
        kernel = jax.ffi.ffi_call(native.target("bond_family", jnp.dtype(dt).name), shapes, vmap_method="sequential")
        f, intact, hist, s0 = kernel(*_inputs(config, model, p, u, bonds, step),
                                     absolute=int(config.absolute_positions), mode=MODES[mode],
                                     contact=int(config.contact), history=int(history),
                                     first_break=int(config.first_break))
        s0 = s0 if history else None
        if mode == "sharp":
            return f, SharpBonds(intact=intact, s0=s0)
        if mode == "smooth":
            return f, SmoothBonds(history=hist, s0=s0)
        return f, bonds

    return call


def compiled(config, reference: Callable) -> Callable:
    """``family(model, p, u, bonds, step) -> (f [3, N], bonds)`` by the compiled kernel, with
    ``reference`` (the same function in JAX) for its derivatives."""
    why = native.load()
    if why is not None:
        raise RuntimeError(f"the compiled bond kernel is not available: {why}; set run.bond_kernel = \"jax\"")
    call = _call(config)

    @jax.custom_jvp
    def family(model, p, u, bonds, step):
        return call(model, p, u, bonds, step)

    @family.defjvp
    def family_jvp(primals, tangents):  # the JAX kernel's values and tangents, which it computes together
        return jax.jvp(reference, primals, tangents)

    return family
