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

from pdjax.integrator import enabled_terms, frame
from pdjax.model import Config, Model, Params, State
from pdjax.terms import breakage

SHRINK_PAD = 1e-4  # LAMMPS pads a shrink-wrapped box by this fraction of its length on each side
ENERGY = {"bond": "bond_energy", "contact": "contact_energy", "indenter": "indenter_energy"}  # by term name


def make_observer(config: Config) -> Callable[[State, Model, Params], dict]:
    """``observe(state, model, params) -> dict`` of scalar/vector observables and per-node damage."""

    terms = enabled_terms(config)
    # a split plate (pdjax.partition): its padding nodes have no volume, so only extents need them left out
    real = (lambda a: a) if config.parallel.nodes is None else config.parallel.nodes.real

    @jax.jit
    def observe(state: State, model: Model, p: Params) -> dict:
        fr = frame(config, model, p, state.u, state.bonds, state.step, real)
        x, vol = fr.x, model.volume
        v2 = state.v[0] ** 2 + state.v[1] ** 2 + state.v[2] ** 2
        ke = 0.5 * p.density * jnp.sum(vol * v2)
        ke_density = 0.5 * p.density * jnp.sum(v2)
        zero = jnp.zeros((), x.dtype)
        energies = dict.fromkeys(ENERGY.values(), zero)
        extra = {"indenter_penetration": zero, "broken_bonds": jnp.zeros((), jnp.int32)}
        virial = zero
        for t in terms:
            e, parts, more = t.energy(fr, getattr(state, t.field))
            energies[ENERGY[t.name]] = e
            for w in parts:
                virial = virial + w
            extra.update(more)
        ext = jnp.max(real(x), axis=1) - jnp.min(real(x), axis=1)
        box = jnp.prod(ext * (1.0 + 2.0 * SHRINK_PAD))
        pressure = (2.0 * ke_density + virial) / (3.0 * box)
        total = ke + energies["bond_energy"] + energies["contact_energy"] + energies["indenter_energy"]
        return {
            "kinetic_energy": ke,
            **energies,
            "total_energy": total,
            "indenter_work": state.indenter_work,
            "indenter_force": 0.0 - state.indenter_force,  # force on the indenter (N); 0.0 - : no -0.0
            "indenter_penetration": extra["indenter_penetration"],
            "broken_bonds": extra["broken_bonds"],
            "ke_density": ke_density,
            "pressure": pressure,
            "virial": virial,
            "max_speed": jnp.sqrt(jnp.max(v2)),
            "finite": jnp.all(jnp.isfinite(state.u)) & jnp.all(jnp.isfinite(state.v)),
            "damage": real(breakage.damage(fr.live, model.family)),
        }

    return observe
