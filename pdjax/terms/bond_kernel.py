"""The bond family in one compiled pass: PMB forces, the family's contact, breaking and Eq. 8.

`pdjax.native` builds the C++ kernel (pdjax/native/bond_family.cc).  Per force call it reads each
bond slot once and computes what `pdjax.terms.pmb`, the family part of `pdjax.terms.contact`,
`pdjax.terms.breakage` and `pdjax.terms.smooth_breakage` compute in separate [N, M] passes:
the force density [3, N] on the bond family and the breakage state after the step.

Derivatives: the kernel is a `jax.custom_jvp` whose tangent is the compiled tangent kernel, and
JAX transposes that by the compiled adjoint kernel (`pdjax.terms.bond_tangent`): `jax.jvp`,
`jax.jacfwd`, `jax.grad` and `jax.jacrev` all run compiled passes, and keep no per-bond residuals.
Where the lattice itself carries a tangent the rule takes the JAX kernel's derivative
(``reference``).  Under `jax.vmap` the members are computed one after another
(``vmap_method="sequential"``), each a whole kernel call.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
from jax.custom_derivatives import SymbolicZero

from pdjax import material, native
from pdjax.terms import bond_tangent, contact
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


def _coefficients(config, model, p, dt):
    """The kernel's six coefficients [c, s00, alpha, contact stiffness, width, contact distance]: a
    coefficient the scene's variant does not read is 0 (nothing of a term that is off reaches the
    kernel, as nothing of it is in the JAX kernel's trace)."""
    mode = mode_of(config)
    k = material.bond_coefficients(model, p)
    kc = contact.SCALE * k.c / k.contact_horizon if config.contact else 0.0  # contact.family_weight's order
    return jnp.stack([jnp.asarray(v, dt) for v in (
        k.c, k.s00 if mode != "unbreakable" else 0.0, k.alpha if has_history(config) else 0.0, kc,
        p.damage_width if mode == "smooth" else 0.0, contact.RANGE * model.spacing)])


def _inputs(config, model, p, u, bonds, step, coef=None):
    """The kernel's arguments, in bond_family.cc's order (a 1-element stand-in where one is unused)."""
    fam, dt = model.family, u.dtype
    mode = mode_of(config)
    coef = _coefficients(config, model, p, dt) if coef is None else coef
    pos = model.x0 + u if config.absolute_positions else u
    length = fam.r0_abs if config.absolute_positions else fam.inv_r0
    one = jnp.zeros((1,), dt)
    intact = bonds.intact if mode == "sharp" else fam.mask
    hist = bonds.history if mode == "smooth" else one
    s0 = bonds.s0 if has_history(config) else one
    return (pos, fam.nbr, fam.xi, length, fam.vlam, fam.vol, fam.r0, fam.mask, intact, hist, s0, coef,
            jnp.asarray(step, jnp.int32))


def _attributes(config) -> dict:
    return dict(absolute=int(config.absolute_positions), mode=MODES[mode_of(config)], contact=int(config.contact),
                history=int(has_history(config)), first_break=int(config.first_break))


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
        f, intact, hist, s0 = kernel(*_inputs(config, model, p, u, bonds, step), **_attributes(config))
        s0 = s0 if history else None
        if mode == "sharp":
            return f, SharpBonds(intact=intact, s0=s0)
        if mode == "smooth":
            return f, SmoothBonds(history=hist, s0=s0)
        return f, bonds

    return call


def _is_zero(t) -> bool:
    return isinstance(t, SymbolicZero)


def _instantiate(tangents, primals):
    """Tangents with every symbolic zero made an array (float0 for bool and integer primals)."""
    return jax.tree.map(lambda t, x: bond_tangent.zero_tangent(x) if _is_zero(t) else t, tangents, primals,
                        is_leaf=_is_zero)


def _tangent_rule(config, call: Callable, reference: Callable) -> Callable:
    """The custom_jvp rule: the compiled kernel's value, and its tangent by the tangent kernel
    (`pdjax.terms.bond_tangent`), whose transpose is the adjoint kernel."""
    mode, history = mode_of(config), has_history(config)
    frozen = mode == "smooth" and config.damage_gradient == "frozen"

    def rule(primals, tangents):
        model, p, u, bonds, step = primals
        t_model, t_p, t_u, t_bonds, _ = tangents
        if not all(map(_is_zero, jax.tree.leaves(t_model, is_leaf=_is_zero))):  # the lattice itself moves
            return jax.jvp(reference, primals, _instantiate(tangents, primals))
        f, new = call(model, p, u, bonds, step)
        dt = u.dtype
        coef, t_coef = jax.jvp(lambda q: _coefficients(config, model, q, dt), (p,), (_instantiate(t_p, p),))
        one = jnp.zeros((1,), dt)
        t_hist = _instantiate(t_bonds.history, bonds.history) if mode == "smooth" else one
        t_s0 = _instantiate(t_bonds.s0, bonds.s0) if history else one
        lin = (_instantiate(t_u, u), t_hist, t_s0, t_coef)
        t_f, t_hist, t_s0 = bond_tangent.tangent(_inputs(config, model, p, u, bonds, step, coef), lin,
                                                 **_attributes(config), frozen=frozen)
        t_s0 = t_s0 if history else None
        if mode == "sharp":
            t_new = SharpBonds(intact=bond_tangent.zero_tangent(new.intact), s0=t_s0)
        elif mode == "smooth":
            t_new = SmoothBonds(history=t_hist, s0=t_s0)
        else:
            t_new = jax.tree.map(bond_tangent.zero_tangent, new)
        return (f, new), (t_f, t_new)

    return rule


def compiled(config, reference: Callable) -> Callable:
    """``family(model, p, u, bonds, step) -> (f [3, N], bonds)`` by the compiled kernel, differentiated
    by the compiled tangent and adjoint kernels (``reference``, the same function in JAX, where the
    lattice itself carries a tangent)."""
    why = native.load()
    if why is not None:
        raise RuntimeError(f"the compiled bond kernel is not available: {why}; set run.bond_kernel = \"jax\"")
    call = _call(config)

    @jax.custom_jvp
    def family(model, p, u, bonds, step):
        return call(model, p, u, bonds, step)

    # the rule's value through `family` itself, so that a second derivative reaches the tangent primitive
    # (and its message) instead of an undifferentiable FFI call
    family.defjvp(_tangent_rule(config, lambda *a: family(*a), reference), symbolic_zeros=True)
    return family
