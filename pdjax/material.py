"""PMB coefficients per bond: one material, or a table per pair of node types (LAMMPS pair_coeff I J).

With one material the coefficients are the scalars of `Params`.  With several node types, `Params`
holds flattened (T+1) x (T+1) tables (row and column 0 unused, types start at 1), each bond slot
knows its pair index ``family.pair`` and the tables are looked up per step, so they stay
differentiable.  A pair with horizon 0 has no bonds (LAMMPS's notched block uses that for a notch);
its contact stiffness 15 c / horizon would be infinite in LAMMPS, and is 0 here (such pairs never
touch in a notch that opens).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from pdjax.model import Model, Params


class BondCoefficients(NamedTuple):
    """c, s00, alpha and the contact horizon, each a scalar or an [N, M] array over bond slots."""

    c: jnp.ndarray
    s00: jnp.ndarray
    alpha: jnp.ndarray
    contact_horizon: jnp.ndarray


def bond_coefficients(model: Model, p: Params) -> BondCoefficients:
    pair = model.family.pair
    if pair is None:
        return BondCoefficients(p.micromodulus, p.s00, p.alpha, model.horizon)
    return BondCoefficients(p.micromodulus[pair], p.s00[pair], p.alpha[pair], model.contact_horizon[pair])


def pair_coefficients(model: Model, p: Params, i: jnp.ndarray, j: jnp.ndarray) -> tuple:
    """(c, contact horizon) of node pairs (i, j) of any shape (for the contact list)."""
    if model.types is None:
        return p.micromodulus, model.horizon
    k = model.types[i] * model.type_slots + model.types[j]
    return p.micromodulus[k], model.contact_horizon[k]


def largest(v) -> float:
    return float(jnp.max(jnp.asarray(v)))
