"""Velocity Verlet in LAMMPS's order, assembled from the terms a `Config` enables.

One step (LAMMPS fix nve + pair peri/pmb + fix indent + fix setforce):
  1. v += dt/2 f/rho; u += dt v; step += 1
  2. forces at the new positions: bonds (those intact at the start of the step), then breaking and the
     s0 update, contact, the indenter at its position of the new step; clamped nodes get no force
  3. v += dt/2 f/rho
Terms are chosen in Python while tracing, so a scene without contact (say) has no contact code at all.
"""

from __future__ import annotations

import dataclasses
import math
from functools import partial
from typing import Callable

import jax
import jax.numpy as jnp

from pdjax import material, neighbor
from pdjax.partition import constrain_state
from pdjax.model import Config, Model, Params, State
from pdjax.terms import breakage, contact, indenter, pmb, smooth_breakage


def contact_reach(model: Model, config: Config) -> tuple[float, float, float]:
    """(list cutoff + skin, skin, mobile threshold) of the contact Verlet list, in metres."""
    skin = config.contact_skin * model.spacing
    rc = contact.RANGE * model.spacing
    return rc + skin, skin, neighbor.mobile_threshold(model.horizon, rc, skin)


@partial(jax.jit, static_argnames="config")  # drivers call it between chunks: eagerly it compiles op by op
def build_contact_list(model: Model, config: Config, u, x_prev=None) -> neighbor.ContactList:
    """A fresh contact list at displacements u; its fast nodes moved most since ``x_prev`` (positions)."""
    reach, _, mobile = contact_reach(model, config)
    return neighbor.build(model.x0 + u, model.x0, reach, model.horizon, mobile, config.contact_rows,
                          config.contact_capacity, config.cell_capacity, config.contact_fast, x_prev,
                          config.contact_active, config.contact_fast_active)


def ladder(n: int) -> int:
    """The smallest of 1, 2, 3, 4, 6, 8, 12, 16, 24, ... (2^k and 3 x 2^k) that is >= n.

    Grown capacities take these values only, so runs of one scene (the members of an ensemble, a sweep,
    a notebook's reruns) that overflow at slightly different sizes ask for the same shapes, and find
    their compiled programs in the cache instead of compiling 3-4 s per size (8 compilations, 31 s of a
    47 s run at 0.5 mm before this).  A capacity only pads: the results are the same bits."""
    if n <= 2:
        return max(n, 1)
    p = 1 << (n - 1).bit_length()  # the power of 2 at or above n
    return 3 * p // 4 if 3 * p // 4 >= n else p


def grown_capacities(config: Config, need, n_nodes: int, margin: float = 1.5) -> Config:
    """``config`` with every contact-list capacity at least ``margin`` times what ``need`` (a list's
    `need`, or the largest over a batch) asks for, rounded up to the `ladder`; rows are capped at the
    node count.  The one rule every driver uses when a list overflowed or is sized beforehand."""
    need = [int(v) for v in need]
    grow = lambda have, want: max(have, ladder(int(math.ceil(want * margin)) + 1))  # noqa: E731
    return dataclasses.replace(config, contact_capacity=grow(config.contact_capacity, need[0]),
                               cell_capacity=grow(config.cell_capacity, need[1]),
                               contact_rows=min(grow(config.contact_rows, need[2]), n_nodes),
                               contact_active=min(grow(config.contact_active, need[3]), n_nodes),
                               contact_fast_active=min(grow(config.contact_fast_active, need[4]), config.contact_fast))


def fast_if_due(config: Config, builds: int, steps: int, need) -> Config | None:
    """The config with the fast nodes' search switched on, when the scene leaves it to pdjax ("auto")
    and the last ``steps`` rebuilt the list ``builds`` times: more than one step in four, with more
    than 512 mobile rows (then a build costs about two plain steps or more, measured on plate-impact,
    while on lammps-example, 164 builds in 1000 steps of a few hundred rows, the search would cost
    more than it saves).  None when nothing changes."""
    if config.contact_fast or not config.contact_fast_auto or 4 * builds <= steps or int(need[2]) <= 512:
        return None
    k = config.contact_fast_auto
    return dataclasses.replace(config, contact_fast=k, contact_fast_active=max(config.contact_fast_active, k // 8))


def list_contact_force(model: Model, p: Params, x, clist: neighbor.ContactList):
    """Contact force density [3, N] of the pairs outside the bond family: the Verlet list's and the
    fast nodes'."""
    f = 0.0
    for rows in clist.parts:
        c_l, h_l = material.pair_coefficients(model, p, rows.owner[:, None], rows.idx)
        f = f + contact.list_force(x, rows, model.volume, c_l, h_l, model.spacing)
    return f


def bond_state(config: Config, x, u, fam):
    """(bond geometry, stretch): LAMMPS's absolute-position arithmetic in float64, the displacement
    form (exact in float32 too) otherwise."""
    if config.absolute_positions:
        geom = pmb.geometry_absolute(x, fam, config.bond_gather)
        return geom, pmb.stretch_absolute(geom, fam)
    geom = pmb.geometry(u, fam, config.bond_gather)
    return geom, pmb.stretch(geom, fam)


def make_forces(config: Config) -> Callable:
    """forces(model, u, bonds, s0, clist, step, params) -> (f, bonds, s0, clist, f_indenter_total).

    ``bonds`` is the breakage state: the intact bonds [N, M] (bool) of the sharp model, or the
    overstretch history h [N, M] of the smooth one (`pdjax.terms.smooth_breakage`)."""

    tool = indenter.make(config.indenter_shape, config.indenter_axis, config.indenter_side)

    def forces(model: Model, u, bonds, s0, clist, step, p: Params):
        fam = model.family
        reach, skin, mobile = contact_reach(model, config)
        f = jnp.zeros_like(u)
        x = model.x0 + u
        w = 0.0  # central-force weights of the terms acting on the bond family, reduced once
        k = material.bond_coefficients(model, p)
        if config.bonds or config.contact:
            geom, s = bond_state(config, x, u, fam)
        if config.bonds:
            live = live_bonds(config, bonds, fam, p)
            w = w + pmb.weight(geom, s, fam, live, k.c)
            if config.breakage:
                crit = breakage.threshold(s0 if config.s0_history else None, fam, k.s00)
                if not config.s0_history:  # the history's DBL_MAX does this at step 1 (see initial_state)
                    never = smooth_breakage.NO_BONDS if config.damage == "smooth" else breakage.NEVER  # smooth: finite
                    crit = jnp.where(step >= config.first_break, crit, never)
                if config.damage == "smooth":
                    # "frozen": breaking reads the stretch without its derivative (see pdjax.forward)
                    sb = jax.lax.stop_gradient(s) if config.damage_gradient == "frozen" else s
                    new_bonds = smooth_breakage.update_history(bonds, sb, crit, k.s00)
                    if config.s0_history:
                        s0 = smooth_breakage.update_s0(live, sb, k.s00, k.alpha, p.damage_width)
                else:
                    new_bonds = breakage.break_bonds(bonds, s, crit)
                    if config.s0_history:
                        s0 = breakage.update_s0(bonds, s, k.s00, k.alpha)
                bonds = new_bonds
        if config.contact:
            d_family = contact.family_distance(fam, model.spacing)
            w = w + contact.family_weight(geom, fam, d_family, k.c, k.contact_horizon)
        if config.bonds or config.contact:
            f = f + pmb.pair_force(w, geom)
        if config.contact:
            clist = neighbor.update(x, model.x0, clist, reach, skin, model.horizon, mobile, config.contact_rows,
                                    config.cell_capacity, config.rebuild_axis)
            f = f + list_contact_force(model, p, x, clist)
        f_ind = jnp.zeros(3, u.dtype)
        if config.indenter:
            ctr = indenter.center(step, p.dt, p.indenter_center, p.indenter_velocity)
            fi = tool.force(x, ctr, p)
            f_ind = jnp.sum(fi * model.volume, axis=1)
            f = f + fi
        if config.clamp:
            f = f * model.free
        return f, bonds, s0, clist, f_ind

    return forces


def live_bonds(config: Config, bonds, fam, p: Params):
    """What multiplies each bond's force: intact (sharp), mu (smooth), or every bond without breakage."""
    if not (config.bonds and config.breakage):
        return fam.mask
    if config.damage == "smooth":
        return smooth_breakage.intactness(bonds, p.damage_width, fam.mask)
    return bonds


def bonds_of(config: Config, state: State):
    """The breakage state a `State` carries (see `make_forces`)."""
    return state.history if config.damage == "smooth" else state.intact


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
        f, bonds, s0, clist, f_ind = forces(model, u, bonds_of(config, state), state.s0, state.contact, n, p)
        v = v + half * f
        work = state.indenter_work
        if config.indenter:  # the moving penalty does work F . v_indenter on the body; trapezoid rule
            work = work + 0.5 * p.dt * jnp.dot(state.indenter_force + f_ind, p.indenter_velocity)
        out = _with_bonds(config, State(step=n, u=u, v=v, f=f, intact=None, s0=s0, contact=clist,
                                        indenter_force=f_ind, indenter_work=work), bonds)
        return constrain_state(out, config.nodes)  # a split plate: each step keeps the layout it started with

    return step


@partial(jax.jit, static_argnames="config")
def initial_state(model: Model, config: Config, p: Params, v0=None) -> State:
    """State at step 0 with the set-up force call of LAMMPS.  That call finds no bonds yet (fix
    peri/neigh builds them after it), so s0 stays DBL_MAX and no bond can break at step 1, with any
    alpha: measured in LAMMPS 22 Jul 2025 on a block whose top half starts at 200 m/s, no bond breaks
    at step 1 and 305.328 units of damage appear at step 2, as pdjax now gives (tests/test_breakage.py)."""
    dtype = jnp.dtype(config.dtype)
    n = model.n
    u = jnp.zeros((3, n), dtype)
    v = jnp.zeros((3, n), dtype) if v0 is None else jnp.asarray(v0, dtype) * model.free
    bonds = s0 = None
    if config.breakage and config.bonds:
        smooth = config.damage == "smooth"
        bonds = smooth_breakage.initial_history(model.family.mask, dtype) if smooth else model.family.mask
        if config.s0_history:  # smooth: a finite start, so that no inf reaches a gradient
            s0 = jnp.full((n,), smooth_breakage.NO_BONDS, dtype) if smooth else breakage.initial_s0(n, dtype)
    clist = None
    if config.contact:
        clist = build_contact_list(model, config, u)._replace(builds=jnp.asarray(0, jnp.int32))
    s0_start = s0
    f, bonds, s0, clist, f_ind = make_forces(config)(model, u, bonds, s0, clist, jnp.asarray(0, jnp.int32), p)
    s0 = s0_start  # LAMMPS's set-up call runs before fix peri/neigh has built the bonds: s0 stays DBL_MAX
    state = _with_bonds(config, State(step=jnp.asarray(0, jnp.int32), u=u, v=v, f=f, intact=None, s0=s0,
                                      contact=clist, indenter_force=f_ind, indenter_work=jnp.zeros((), dtype)), bonds)
    return constrain_state(state, config.nodes)


def make_setup(config: Config) -> Callable[[State, Model, Params], State]:
    """``setup(state, model, params)``: LAMMPS's set-up at a later run command of a script, at the same
    step and positions: the forces recomputed without the bonds broken in the last step, the bonds
    tested again and s0 updated from these stretches (LAMMPS 22 Jul 2025, `run 3` twice against `run 6`:
    equal damage sums to the printed digits with it, 393.681 against 393.396 at step 4 without)."""
    forces = make_forces(config)

    @jax.jit
    def setup(state: State, model: Model, p: Params) -> State:
        f, bonds, s0, clist, f_ind = forces(model, state.u, bonds_of(config, state), state.s0, state.contact,
                                            state.step, p)
        out = _with_bonds(config, state._replace(f=f, s0=s0, contact=clist, indenter_force=f_ind), bonds)
        return constrain_state(out, config.nodes)

    return setup


def _with_bonds(config: Config, state: State, bonds) -> State:
    return state._replace(history=bonds) if config.damage == "smooth" else state._replace(intact=bonds)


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
