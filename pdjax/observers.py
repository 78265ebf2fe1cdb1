"""Observables of a state: energies, indenter force, damage, broken bonds, LAMMPS thermo pressure.

Computed once per output frame (not inside the time step), so the step carries no energy bookkeeping.
Energies are in joules.  ``ke_density`` and ``pressure`` follow LAMMPS ``units si`` + atom_style peri
thermo, where per-node "mass" is the density: ke = sum 0.5 rho v^2 (an energy-density sum) and
press = (2 ke + W) / (3 V_box), W the pair virial sum r . F with forces F = V_i f_i (joules) and V_box
the shrink-wrapped box of the nodes (fix indent adds no virial).  Mixing an energy-density sum with a
virial in joules makes that pressure a diagnostic in LAMMPS's units; it is kept so runs can be compared
with the paper's Fig. 3 and with LAMMPS logs.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from pdjax import material
from pdjax.integrator import bond_state, bonds_of, live_bonds
from pdjax.model import Config, Model, Params, State
from pdjax.terms import breakage, contact, indenter, pmb

SHRINK_PAD = 1e-4  # LAMMPS pads a shrink-wrapped box by this fraction of its length on each side


def make_observer(config: Config) -> Callable[[State, Model, Params], dict]:
    """``observe(state, model, params) -> dict`` of scalar/vector observables and per-node damage."""

    tool = indenter.make(config.indenter_shape, config.indenter_axis, config.indenter_side)
    # a split plate (pdjax.partition): its padding nodes have no volume, so only extents need them left out
    real = (lambda a: a) if config.nodes is None else config.nodes.real

    @jax.jit
    def observe(state: State, model: Model, p: Params) -> dict:
        fam = model.family
        x = model.x0 + state.u
        vol = model.volume
        v2 = state.v[0] ** 2 + state.v[1] ** 2 + state.v[2] ** 2
        ke = 0.5 * p.density * jnp.sum(vol * v2)
        ke_density = 0.5 * p.density * jnp.sum(v2)
        zero = jnp.zeros((), x.dtype)
        e_bond = e_contact = e_ind = virial = zero
        live = live_bonds(config, bonds_of(config, state), fam, p)  # 0/1, or mu with smooth damage
        k = material.bond_coefficients(model, p)
        if config.bonds or config.contact:
            geom, s = bond_state(config, x, state.u, fam)
        if config.bonds:
            e_bond = pmb.energy(s, fam, live, vol, k.c)
            virial = virial + pmb.virial(geom, s, fam, live, vol, k.c)
        if config.contact:
            d = contact.family_distance(fam, model.spacing)
            e1, w1 = contact.family_energy_virial(geom, fam, d, k.c, k.contact_horizon, vol)
            e_contact, virial = e_contact + e1, virial + w1
            for rows in state.contact.parts:
                c_l, h_l = material.pair_coefficients(model, p, rows.owner[:, None], rows.idx)
                e2, w2 = contact.list_energy_virial(x, rows, vol, c_l, h_l, model.spacing)
                e_contact, virial = e_contact + e2, virial + w2
        penetration = zero
        if config.indenter:
            ctr = indenter.center(state.step, p.dt, p.indenter_center, p.indenter_velocity)
            pen = tool.depth(x, ctr, p)
            e_ind = indenter.energy(pen, p.indenter_stiffness, vol)
            penetration = jnp.max(real(pen))
        ext = jnp.max(real(x), axis=1) - jnp.min(real(x), axis=1)
        box = jnp.prod(ext * (1.0 + 2.0 * SHRINK_PAD))
        pressure = (2.0 * ke_density + virial) / (3.0 * box)
        broken = jnp.zeros((), jnp.int32)
        if config.bonds and config.breakage:  # smooth damage: bonds with mu < 1/2
            broken = jnp.sum(fam.mask & (live < 0.5)) // 2
        total = ke + e_bond + e_contact + e_ind
        return {
            "kinetic_energy": ke,
            "bond_energy": e_bond,
            "contact_energy": e_contact,
            "indenter_energy": e_ind,
            "total_energy": total,
            "indenter_work": state.indenter_work,
            "indenter_force": 0.0 - state.indenter_force,  # force on the indenter (N); 0.0 - : no -0.0
            "indenter_penetration": penetration,
            "broken_bonds": broken,
            "ke_density": ke_density,
            "pressure": pressure,
            "virial": virial,
            "max_speed": jnp.sqrt(jnp.max(v2)),
            "finite": jnp.all(jnp.isfinite(state.u)) & jnp.all(jnp.isfinite(state.v)),
            "damage": real(breakage.damage(live, fam)),
        }

    return observe

