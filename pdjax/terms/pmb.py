"""Prototype microelastic brittle (PMB) bond force, LAMMPS ``pair_style peri/pmb``.

Force density on node i from its bond to j: c V_j lam s (x_j - x_i)/|x_j - x_i|, with the stretch
s = (|x_j - x_i| - r0)/r0 and lam the partial-volume factor.  The bond energy (joules) is
sum over bonds of 0.5 c lam s^2 r0 V_i V_j, so that force density = -(1/V_i) dE/dx_i.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from pdjax.bonds import Family
from pdjax.space import norm2
from pdjax.terms.term import Frame, Term


NEAR_ZERO = 2.2204e-16  # LAMMPS peri/pmb: |r - r0| below this counts as zero


class BondGeometry(NamedTuple):
    """Current bond vectors dx = x_j - x_i [3, N, M], lengths r and 1/r [N, M]."""

    dx: jnp.ndarray
    r: jnp.ndarray
    inv_r: jnp.ndarray


def partners(a: jnp.ndarray, family: Family, gather: str = "coordinates") -> jnp.ndarray:
    """a_j [3, N, M] of every bond slot from a [3, N].  The same values either way; the static
    ``gather`` picks the memory access: "coordinates", one flat gather per coordinate (faster on CPU
    than gathering the [3, N] array at once), or "rows", one gather of each partner's three values
    from the [N, 3] transpose (one contiguous read per partner, which accelerators may favour; on
    this CPU the two cost the same, and benchmarks/device.py times both on a device)."""
    if gather == "rows":
        return jnp.moveaxis(a.T[family.nbr], -1, 0)
    return jnp.stack([a[d][family.nbr] for d in range(3)])


def geometry(u: jnp.ndarray, family: Family, gather: str = "coordinates") -> BondGeometry:
    """Bond vectors from displacements u [3, N]: dx = xi + u_j - u_i (exact in float32 too)."""
    uj = partners(u, family, gather)
    dx = jnp.stack([family.xi[d] + uj[d] - u[d][:, None] for d in range(3)])
    r2 = norm2(dx)  # padding slots hold a dummy 1 m bond (see Family), never zero
    # sqrt and a division, not lax.rsqrt: XLA:CPU leaves float32 rsqrt unfused and scalar, 2.7 of a
    # 5.6 ms step on lammps-example (float64 expands it; measured with jax.profiler)
    r = jnp.sqrt(r2)
    return BondGeometry(dx=dx, r=r, inv_r=1.0 / r)


def geometry_absolute(x: jnp.ndarray, family: Family, gather: str = "coordinates") -> BondGeometry:
    """Bond vectors from absolute positions x [3, N], in LAMMPS's arithmetic (float64 runs).

    Early in an impact the displacements are ~1e-11 m while LAMMPS's positions carry ~1e-18 m of
    round-off: computing the stretch as LAMMPS does makes the two codes agree to 1e-9 from the first
    steps instead of 1e-7.  Padding slots (j = i) get their reference length.
    """
    xj = partners(x, family, gather)
    dx = jnp.stack([xj[d] - x[d][:, None] for d in range(3)])
    r2 = dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2]
    r = jnp.sqrt(jnp.where(r2 > 0, r2, family.r0_abs * family.r0_abs))
    return BondGeometry(dx=dx, r=r, inv_r=1.0 / r)


def stretch_absolute(geom: BondGeometry, family: Family) -> jnp.ndarray:
    """s = (r - r0)/r0 as LAMMPS computes it, r - r0 set to 0 below 2.2204e-16.

    The dead band changes values by less than 2.2e-16 m but would make the derivative 0 at the wave
    front, where a bond first moves; it is differentiated as the identity (the value is exactly
    LAMMPS's: dr + (0 - dr) is 0 and dr + (dr - dr) is dr in floating point)."""
    dr = geom.r - family.r0_abs
    band = jnp.where(jnp.abs(dr) < NEAR_ZERO, 0.0, dr)
    return (dr + jax.lax.stop_gradient(band - dr)) / family.r0_abs


def stretch(geom: BondGeometry, family: Family) -> jnp.ndarray:
    """Bond stretch s = (r - r0)/r0 [N, M] (zero in padding)."""
    return geom.r * family.inv_r0 - 1.0


def _bond_weight(s, inv_r, vlam, live, c):
    """One bond: the central-force weight c V_j lam s / r (times its intactness)."""
    return c * vlam * s * live * inv_r


# vmapped over nodes and slots; per-slot data of shape [1, M] broadcast over the nodes
bond_weight = jnp.vectorize(_bond_weight)


def weight(geom: BondGeometry, s: jnp.ndarray, family: Family, live: jnp.ndarray, c) -> jnp.ndarray:
    """Central-force weight w [N, M] of the live bonds (``live`` bool, or a weight in [0, 1]):
    the force density on i is sum_m w dx."""
    return bond_weight(s, geom.inv_r, family.vlam, live, c)


def pair_force(w: jnp.ndarray, geom: BondGeometry) -> jnp.ndarray:
    """Force density [3, N] of central pair weights w [N, M] on the bond geometry.  Terms acting on
    the bond family add their weights first, so the step reduces along the rows once."""
    return jnp.stack([jnp.sum(w * geom.dx[d], axis=-1) for d in range(3)])


def force(geom: BondGeometry, s: jnp.ndarray, family: Family, live: jnp.ndarray, c) -> jnp.ndarray:
    """Force density [3, N] of the live bonds."""
    return pair_force(weight(geom, s, family, live, c), geom)


def energy(s: jnp.ndarray, family: Family, live: jnp.ndarray, volume: jnp.ndarray, c) -> jnp.ndarray:
    """Bond strain energy in joules; each bond is stored at both ends, hence the 1/4."""
    e = 0.25 * c * family.vlam * s * s * family.r0 * live
    return jnp.sum(volume * jnp.sum(e, axis=-1))


def virial(geom: BondGeometry, s: jnp.ndarray, family: Family, live: jnp.ndarray, volume, c) -> jnp.ndarray:
    """Trace of the pair virial sum r . F (joules), with forces F = V_i f_i as LAMMPS tallies them."""
    return jnp.sum(volume * jnp.sum(-0.5 * c * family.vlam * s * geom.r * live, axis=-1))


def term(breaking, breaks: bool) -> Term:
    """The bond term, which owns the bonds' breakage state: ``breaking`` is a
    `pdjax.terms.breakage.BreakageModel` (``breaks`` False: `breakage.unbreakable`, no state)."""

    def bond_weight(fr: Frame, bonds):
        return weight(fr.geom, fr.s, fr.family, fr.live, fr.k.c)

    def apply(fr: Frame, bonds):  # bonds broken after the force, which used those live at the start
        return None, breaking.update(bonds, fr.live, fr.s, fr.family, fr.k, fr.p, fr.step)

    def bond_energy(fr: Frame, bonds):
        vol = fr.model.volume
        extra = {"broken_bonds": jnp.sum(fr.family.mask & (fr.live < 0.5)) // 2} if breaks else {}  # smooth: mu < 1/2
        return (energy(fr.s, fr.family, fr.live, vol, fr.k.c),
                (virial(fr.geom, fr.s, fr.family, fr.live, vol, fr.k.c),), extra)

    return Term(name="bond", field="bonds", weight=bond_weight, apply=apply, energy=bond_energy)
