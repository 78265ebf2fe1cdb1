"""Short-range contact force of LAMMPS peri/pmb, between any two nodes (bonded, broken or never bonded).

Nodes i, j closer than d_ij = min(0.9 |x0_i - x0_j|, 1.35 a) repel with the force density
-(15 c V_j (r - d_ij)/delta) (x_i - x_j)/r on i; the potential is V_i V_j 15 c (r - d_ij)^2/(2 delta).

Pairs of the bond family are evaluated from the bond geometry the PMB term already computed (no extra
gathers).  All other pairs start at least one horizon apart, so they can only touch after large motion;
they come from a Verlet list (`pdjax.neighbor`) whose cutoff is 1.35 a, not the horizon.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from pdjax import material, neighbor
from pdjax.bonds import Family
from pdjax.neighbor import ContactList
from pdjax.terms import pmb
from pdjax.terms.pmb import BondGeometry
from pdjax.space import norm2
from pdjax.terms.term import Frame, Term

RANGE = 1.35  # contact range in lattice spacings
SCALE = 15.0


def family_distance(family: Family, spacing) -> jnp.ndarray:
    """d_ij of the bond-family pairs [N, M]."""
    return jnp.minimum(0.9 * family.r0, RANGE * spacing)


def family_weight(geom: BondGeometry, family: Family, d: jnp.ndarray, c, horizon) -> jnp.ndarray:
    """Central-force weight [N, M] of the contacts between bond-family pairs (see pmb.pair_force)."""
    gap = jnp.where(geom.r < d, geom.r - d, 0.0)  # padding: r = 1 m, never in contact
    return (SCALE * c / horizon) * family.vol * gap * geom.inv_r


def family_force(geom: BondGeometry, family: Family, d: jnp.ndarray, c, horizon) -> jnp.ndarray:
    """Contact force density [3, N] between bond-family pairs."""
    return pmb.pair_force(family_weight(geom, family, d, c, horizon), geom)


def family_energy_virial(geom: BondGeometry, family: Family, d, c, horizon, volume):
    """(energy in joules, LAMMPS-convention virial trace) of the bond-family contacts."""
    gap = jnp.where(geom.r < d, geom.r - d, 0.0)  # padding: r = 1 m, never in contact
    k = SCALE * c / horizon
    e = 0.25 * k * family.vol * gap * gap  # stored at both ends: half of V_i V_j k gap^2 / 2
    vir = -0.5 * k * family.vol * gap * geom.r
    return jnp.sum(volume * jnp.sum(e, axis=-1)), jnp.sum(volume * jnp.sum(vir, axis=-1))


def _list_gap(x, lst: ContactList, spacing):
    me = lst.owner[:, None]
    dx = jnp.stack([x[d][lst.idx] - x[d][me] for d in range(3)])
    r = jnp.sqrt(jnp.where(lst.valid, norm2(dx), 1.0))
    gap = jnp.where(lst.valid & (r < RANGE * spacing), r - RANGE * spacing, 0.0)
    return dx, r, gap


def list_force(x: jnp.ndarray, lst: ContactList, volume: jnp.ndarray, c, horizon, spacing) -> jnp.ndarray:
    """Contact force density [3, N] between pairs outside the bond family (d_ij = 1.35 a for them).

    Each pair is listed once, so its force goes to the row's owner (a reduction along the row) and,
    with the opposite sign, to the partner (a scatter-add)."""
    dx, r, gap = _list_gap(x, lst, spacing)
    w = (SCALE * c / horizon) * gap / r
    n = x.shape[1]
    on_owner = jnp.stack([jnp.sum(w * volume[lst.idx] * dx[d], axis=-1) for d in range(3)])
    wj = (w * volume[lst.owner][:, None]).ravel()
    j = lst.idx.ravel()
    on_partner = jnp.stack([jax.ops.segment_sum(-wj * dx[d].ravel(), j, num_segments=n) for d in range(3)])
    return on_partner.at[:, lst.owner].add(on_owner)


def list_energy_virial(x, lst: ContactList, volume, c, horizon, spacing):
    """(energy in joules, virial trace sum r . F in joules) of the listed contacts (each pair once)."""
    dx, r, gap = _list_gap(x, lst, spacing)
    k = SCALE * c / horizon
    vv = volume[lst.owner][:, None] * volume[lst.idx]
    return jnp.sum(0.5 * k * vv * gap * gap), jnp.sum(-k * vv * gap * r)


def reach(spacing: float, horizon: float, skin: float) -> tuple[float, float, float]:
    """(list cutoff + skin, skin, mobile threshold) of the contact Verlet list in metres, for a skin
    in lattice spacings."""
    skin = skin * spacing
    rc = RANGE * spacing
    return rc + skin, skin, neighbor.mobile_threshold(horizon, rc, skin)


def term(skin: float, rows: int, cell_capacity: int, rebuild_axis=None, outside: Any = None) -> Term:
    """The contact term.  Without ``outside`` it owns the Verlet list (`pdjax.neighbor`) of the pairs
    outside the bond family: its ``skin`` in lattice spacings, ``rows`` and ``cell_capacity`` its
    capacities, ``rebuild_axis`` the vmap or device axes sharing rebuilds.  With ``outside`` (the
    compiled search, `pdjax.terms.contact_kernel`: its ``force(model, p, x)`` and
    ``energy_virial(model, p, x)``) those pairs are searched at every force call and the list is left
    alone; the caller passes it, since that module builds on this one's constants."""

    def weight(fr: Frame, clist):
        d = family_distance(fr.family, fr.model.spacing)
        return family_weight(fr.geom, fr.family, d, fr.k.c, fr.k.contact_horizon)

    def apply(fr: Frame, clist):
        m = fr.model
        if outside is not None:
            return outside.force(m, fr.p, fr.x), clist
        cut, sk, mobile = reach(m.spacing, m.horizon, skin)
        clist = neighbor.update(fr.x, m.x0, clist, cut, sk, m.horizon, mobile, rows, cell_capacity, rebuild_axis)
        return list_contact_force(m, fr.p, fr.x, clist), clist

    def contact_energy(fr: Frame, clist):
        m = fr.model
        e1, w1 = family_energy_virial(fr.geom, fr.family, family_distance(fr.family, m.spacing), fr.k.c,
                                      fr.k.contact_horizon, m.volume)
        e, parts = jnp.zeros((), fr.x.dtype) + e1, [w1]
        if outside is not None:
            e2, w2 = outside.energy_virial(m, fr.p, fr.x)
            return e + e2, (w1, w2), {}
        for lst in clist.parts:
            c_l, h_l = material.pair_coefficients(m, fr.p, lst.owner[:, None], lst.idx)
            e2, w2 = list_energy_virial(fr.x, lst, m.volume, c_l, h_l, m.spacing)
            e, parts = e + e2, parts + [w2]
        return e, tuple(parts), {}

    return Term(name="contact", field="contact", weight=weight, apply=apply, energy=contact_energy)


def list_contact_force(model, p, x, clist: ContactList):
    """Contact force density [3, N] of the pairs outside the bond family: the Verlet list's and the
    fast nodes'."""
    f = 0.0
    for rows in clist.parts:
        c_l, h_l = material.pair_coefficients(model, p, rows.owner[:, None], rows.idx)
        f = f + list_force(x, rows, model.volume, c_l, h_l, model.spacing)
    return f
