"""Velocity Verlet in LAMMPS's order, assembled from the terms a `Config` enables.

One step (LAMMPS fix nve + pair peri/pmb + fix indent + fix setforce):
  1. v += dt/2 f/rho; u += dt v; step += 1
  2. forces at the new positions: bonds (those intact at the start of the step), then breaking and the
     s0 update, contact, the indenter at its position of the new step; clamped nodes get no force
  3. v += dt/2 f/rho
Terms are chosen in Python while tracing, so a scene without contact (say) has no contact code at all.
"""

from __future__ import annotations

from functools import partial
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from pdjax import deflection, material, neighbor
from pdjax.partition import constrain_state
from pdjax.model import Config, Model, Params, State
from pdjax.terms import bond_kernel, breakage, contact, contact_kernel, indenter, pmb, smooth_breakage
from pdjax.terms.term import Frame, Term


def contact_reach(model: Model, config: Config) -> tuple[float, float, float]:
    """(list cutoff + skin, skin, mobile threshold) of the contact Verlet list, in metres."""
    return contact.reach(model.spacing, model.horizon, config.contact_skin)


@partial(jax.jit, static_argnames="config")  # drivers call it between chunks: eagerly it compiles op by op
def build_contact_list(model: Model, config: Config, u, x_prev=None) -> neighbor.ContactList:
    """A fresh contact list at displacements u; its fast nodes moved most since ``x_prev`` (positions)."""
    reach, _, mobile = contact_reach(model, config)
    return neighbor.build(model.x0 + u, model.x0, reach, model.horizon, mobile, config.capacities.contact_rows,
                          config.capacities.contact_capacity, config.capacities.cell_capacity, config.capacities.contact_fast, x_prev,
                          config.capacities.contact_active, config.capacities.contact_fast_active)


def bond_state(config: Config, x, u, fam):
    """(bond geometry, stretch): LAMMPS's absolute-position arithmetic in float64, the displacement
    form (exact in float32 too) otherwise."""
    if config.absolute_positions:
        geom = pmb.geometry_absolute(x, fam, config.bond_gather)
        return geom, pmb.stretch_absolute(geom, fam)
    geom = pmb.geometry(u, fam, config.bond_gather)
    return geom, pmb.stretch(geom, fam)


def breakage_model(config: Config) -> breakage.BreakageModel:
    """The scene's breakage rule: sharp, smooth, or none (no breakage, or no bonds to break)."""
    if not (config.bonds and config.breakage):
        return breakage.unbreakable()
    if config.damage == "smooth":
        return smooth_breakage.smooth(config.s0_history, config.first_break, config.damage_gradient == "frozen")
    return breakage.sharp(config.s0_history, config.first_break)


def enabled_terms(config: Config) -> tuple[Term, ...]:
    """The force terms a scene enables, in the order their forces are summed."""
    terms = []
    if config.bonds:
        terms.append(pmb.term(breakage_model(config), breaks=config.breakage))
    if config.contact:
        outside = contact_kernel if config.contact_kernel == "compiled" else None
        terms.append(contact.term(config.contact_skin, config.capacities.contact_rows, config.capacities.cell_capacity,
                                  config.parallel.rebuild_axis, outside))
    if config.indenter:
        terms.append(indenter.term(config.indenter_shape, config.indenter_axis, config.indenter_side))
    return tuple(terms)


def frame(config: Config, model: Model, p: Params, u, bonds, step, real=lambda a: a, geometry: bool = True) -> Frame:
    """The `Frame` the terms of one force call share: positions, bond geometry and stretch (when a
    term acts on the bond family, unless ``geometry`` is False), live bonds, bond coefficients."""
    x = model.x0 + u
    fam = model.family
    geom = s = None
    if geometry and (config.bonds or config.contact):
        geom, s = bond_state(config, x, u, fam)
    live = breakage_model(config).live(bonds, fam, p)
    return Frame(model=model, p=p, u=u, x=x, geom=geom, s=s, live=live, k=material.bond_coefficients(model, p),
                 step=step, real=real)


def live_bonds(config: Config, state: State, model: Model, p: Params):
    """What multiplies each bond's force in ``state``: intact (sharp), mu (smooth), or every bond of
    the family without breakage."""
    return breakage_model(config).live(state.bonds, model.family, p)


class Forces(NamedTuple):
    """One force call: force density f [3, N], and the terms' states after it (the bonds' breakage,
    the contact list, the indenter's force on the nodes in newtons [3])."""

    f: jnp.ndarray
    bonds: Any
    contact: Any
    indenter_force: jnp.ndarray


def reference_family(config: Config) -> Callable:
    """``family(model, p, u, bonds, step) -> (f [3, N], bonds)`` in JAX: the force density of the
    terms acting on the bond family (their weights added, then reduced along the rows once) and the
    bonds' breakage state after this force call."""
    terms = [t for t in enabled_terms(config) if t.weight is not None]
    bond = [t for t in terms if t.field == "bonds"]

    def family(model: Model, p: Params, u, bonds, step):
        fr = frame(config, model, p, u, bonds, step)
        if fr.geom is None:
            return jnp.zeros_like(u), bonds
        w = 0.0
        for t in terms:
            w = w + t.weight(fr, bonds if t.field == "bonds" else None)
        f = jnp.zeros_like(u) + pmb.pair_force(w, fr.geom)
        for t in bond:  # bonds broken after the force, which used those live at the start
            _, bonds = t.apply(fr, bonds)
        return f, bonds

    return family


def family_forces(config: Config) -> Callable:
    """The bond family's kernel the scene chose (``Config.bond_kernel``): the compiled one
    (`pdjax.terms.bond_kernel`, with compiled derivatives) or the JAX one."""
    reference = reference_family(config)
    if config.bond_kernel == "compiled" and config.bonds:
        return bond_kernel.compiled(config, reference)
    return reference


def make_forces(config: Config) -> Callable:
    """``forces(model, u, bonds, clist, step, params) -> Forces`` at displacements u, from the bonds'
    breakage state and the contact list of the state the step starts from."""
    family = family_forces(config)
    others = [t for t in enabled_terms(config) if t.field != "bonds"]

    def forces(model: Model, u, bonds, clist, step, p: Params) -> Forces:
        f, new_bonds = family(model, p, u, bonds, step)
        fr = frame(config, model, p, u, bonds, step, geometry=False)
        states = {"bonds": new_bonds, "contact": clist, "indenter_force": jnp.zeros(3, u.dtype)}
        for t in others:
            f_t, states[t.field] = t.apply(fr, states[t.field])
            if f_t is not None:
                f = f + f_t
        if config.clamp:
            f = f * model.free
        return Forces(f=f, **states)

    return forces


def make_step(config: Config) -> Callable[[State, Model, Params], State]:
    """One velocity-Verlet step, ``step(state, model, params) -> state``."""
    forces = make_forces(config)

    def step(state: State, model: Model, p: Params) -> State:
        half = 0.5 * p.dt / p.density
        v = state.v + half * state.f
        if config.absolute_positions:
            # round the drift as LAMMPS does on absolute positions: x0 + u is LAMMPS's x exactly (the
            # difference of two close floats is exact), so both codes keep the same positions
            u = ((model.x0 + state.u) + p.dt * v) - model.x0
        else:  # float32 keeps the displacement form: absolute positions would lose its digits
            u = state.u + p.dt * v
        n = state.step + 1
        out = forces(model, u, state.bonds, state.contact, n, p)
        v = v + half * out.f
        work = state.indenter_work
        if config.indenter:  # the moving penalty does work F . v_indenter on the body; trapezoid rule
            work = work + 0.5 * p.dt * jnp.dot(state.indenter_force + out.indenter_force, p.indenter_velocity)
        followed = state.deflection
        if config.deflection_axis is not None:
            followed = deflection.update(followed, u, config.deflection_axis)
        new = State(step=n, u=u, v=v, f=out.f, bonds=out.bonds, contact=out.contact,
                    indenter_force=out.indenter_force, indenter_work=work, deflection=followed)
        return constrain_state(new, config.parallel.nodes)  # a split plate: each step keeps the layout it started with

    return step


@partial(jax.jit, static_argnames="config")
def initial_state(model: Model, config: Config, p: Params, v0=None) -> State:
    """State at step 0 with the set-up force call of LAMMPS.  That call finds no bonds yet (fix
    peri/neigh builds them after it), so s0 keeps its start value (DBL_MAX) and no bond can break at
    step 1, with any alpha (LAMMPS 22 Jul 2025, a block whose top half starts at 200 m/s: no bond
    breaks at step 1 and 305.328 units of damage appear at step 2; tests/test_breakage.py)."""
    dtype = jnp.dtype(config.dtype)
    n = model.n
    u = jnp.zeros((3, n), dtype)
    v = jnp.zeros((3, n), dtype) if v0 is None else jnp.asarray(v0, dtype) * model.free
    bonds = breakage_model(config).init(model.family, dtype)
    clist = None
    if config.contact:
        clist = build_contact_list(model, config, u)._replace(builds=jnp.asarray(0, jnp.int32))
    out = make_forces(config)(model, u, bonds, clist, jnp.asarray(0, jnp.int32), p)
    if bonds is not None and bonds.s0 is not None:  # the set-up call tests bonds but leaves s0 alone
        out = out._replace(bonds=out.bonds._replace(s0=bonds.s0))
    state = State(step=jnp.asarray(0, jnp.int32), u=u, v=v, f=out.f, bonds=out.bonds, contact=out.contact,
                  indenter_force=out.indenter_force, indenter_work=jnp.zeros((), dtype),
                  deflection=None if config.deflection_axis is None else deflection.init(n, dtype))
    return constrain_state(state, config.parallel.nodes)


def make_setup(config: Config) -> Callable[[State, Model, Params], State]:
    """``setup(state, model, params)``: LAMMPS's set-up at a later run command of a script, at the same
    step and positions: the forces recomputed without the bonds broken in the last step, the bonds
    tested again and s0 updated from these stretches (LAMMPS 22 Jul 2025, `run 3` twice against `run 6`:
    equal damage sums to the printed digits with it, 393.681 against 393.396 at step 4 without)."""
    forces = make_forces(config)

    @jax.jit
    def setup(state: State, model: Model, p: Params) -> State:
        out = forces(model, state.u, state.bonds, state.contact, state.step, p)
        new = state._replace(f=out.f, bonds=out.bonds, contact=out.contact, indenter_force=out.indenter_force)
        return constrain_state(new, config.parallel.nodes)

    return setup


def make_chunk(config: Config, steps: int) -> Callable[[State, Model, Params], State]:
    """``chunk(state, model, params)``: ``steps`` steps under one lax.scan, jit-compiled."""
    step = make_step(config)

    @jax.jit
    def chunk(state: State, model: Model, p: Params) -> State:
        def body(s, _):
            return step(s, model, p), None

        out, _ = jax.lax.scan(body, state, None, length=steps)
        return out

    return chunk
