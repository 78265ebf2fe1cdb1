"""Sharp bond breaking of the PMB material with the critical stretch of Eq. 8 (LAMMPS peri/pmb).

In a step the forces use the bonds intact at its start; then a bond breaks for good if
s > min(s0_i, s0_j), with s0 from the previous step; then s0_i = s00 - alpha * min s over the bonds of i
that were intact at the start of the step (one that just broke included).  A node with no such bond
gets DBL_MAX, as LAMMPS does.  With alpha = 0 the threshold is the constant s00 and no s0 is stored at all.
s0 starts at DBL_MAX and LAMMPS's set-up call leaves it there, so nothing breaks at step 1; without an
s0 history the threshold of step 1 is infinite instead.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp

from pdjax.bonds import Family

NEVER = float("inf")  # the threshold of step 1: LAMMPS breaks no bond before step 2 (see integrator.initial_state)


def threshold(s0: jnp.ndarray | None, family: Family, s00) -> jnp.ndarray:
    """Critical stretch of each bond slot: min(s0_i, s0_j), or s00 without an s0 history."""
    if s0 is None:
        return s00
    return jnp.minimum(s0[:, None], s0[family.nbr])


def _bond_survives(intact, s, crit):
    """One bond: intact after this step's test (broken bonds stay broken)."""
    return intact & ~(s > crit)


def _node_s0(intact_row, s_row, s00_row, alpha_row):
    """One node: Eq. 8 as LAMMPS evaluates it, the largest s00 - alpha s over the bonds of its row
    intact at the start of the step (= s00 - alpha min s for one material); a node without one gets
    DBL_MAX, as in LAMMPS (its s0 is then never read: all its bonds are broken at both ends)."""
    big = jnp.asarray(jnp.finfo(s_row.dtype).max, s_row.dtype)
    return jnp.where(jnp.any(intact_row), jnp.max(jnp.where(intact_row, s00_row - alpha_row * s_row, -big)), big)


break_bonds = jnp.vectorize(_bond_survives)  # vmapped over nodes and slots
break_bonds.__doc__ = "Bonds [N, M] still intact after this step's test s > crit."
_update_s0 = jax.vmap(_node_s0)


def update_s0(intact_start: jnp.ndarray, s: jnp.ndarray, s00, alpha) -> jnp.ndarray:
    """Eq. 8, vmapped over nodes: s0_i = max over i's bonds intact at the start of s00 - alpha s;
    s00 and alpha are scalars or per-bond [N, M] arrays (several node types)."""
    return _update_s0(intact_start, s, jnp.broadcast_to(s00, s.shape), jnp.broadcast_to(alpha, s.shape))


def initial_s0(n: int, dtype) -> jnp.ndarray:
    """s0 before the set-up force call: DBL_MAX (the largest float of ``dtype``), as in LAMMPS."""
    return jnp.full((n,), jnp.finfo(dtype).max, dtype)


def damage(live: jnp.ndarray, family: Family) -> jnp.ndarray:
    """LAMMPS ``compute damage/atom``: 1 - sum of intact partner volumes / initial sum (no lam)."""
    total = jnp.sum(family.vol * family.mask, axis=-1)
    kept = jnp.sum(family.vol * live, axis=-1)
    return jnp.where(total > 0, 1.0 - kept / jnp.where(total > 0, total, 1.0), 0.0)


class SharpBonds(NamedTuple):
    """The sharp model's state: the intact bonds [N, M] and s0 [N] (None without an s0 history)."""

    intact: jnp.ndarray
    s0: Optional[jnp.ndarray]


class BreakageModel(NamedTuple):
    """A rule for breaking bonds, in the init/apply style of jax-md: the sharp rule here and the
    smooth one of `pdjax.terms.smooth_breakage` implement it, each with its own state pytree.

    - ``init(family, dtype) -> state`` before LAMMPS's set-up call;
    - ``live(state, family, params) -> [N, M]``, what multiplies each bond's force (0/1, or mu);
    - ``update(state, live, s, family, coefficients, params, step) -> state`` after the forces of
      ``step``, from the stretches s [N, M] and the bonds live at its start;
    - ``s0(state)``: the critical stretches [N] (None without an s0 history)."""

    init: Callable[[Family, Any], Any]
    live: Callable[..., jnp.ndarray]
    update: Callable[..., Any]


def sharp(s0_history: bool, first_break: int = 2) -> BreakageModel:
    """The sharp rule.  Without an s0 history (alpha = 0) the threshold is s00 from step
    ``first_break`` on and infinite before (LAMMPS's DBL_MAX s0 does this with a history)."""

    def init(family: Family, dtype) -> SharpBonds:
        n = family.mask.shape[0]
        return SharpBonds(intact=family.mask, s0=initial_s0(n, dtype) if s0_history else None)

    def live(state: SharpBonds, family: Family, p) -> jnp.ndarray:
        return state.intact

    def update(state: SharpBonds, live, s, family: Family, k, p, step) -> SharpBonds:
        crit = threshold(state.s0 if s0_history else None, family, k.s00)
        if not s0_history:
            crit = jnp.where(step >= first_break, crit, NEVER)
        intact = break_bonds(state.intact, s, crit)
        s0 = update_s0(state.intact, s, k.s00, k.alpha) if s0_history else None
        return SharpBonds(intact=intact, s0=s0)

    return BreakageModel(init=init, live=live, update=update)


def unbreakable() -> BreakageModel:
    """No breakage: no state, every bond of the family at full strength."""
    return BreakageModel(init=lambda family, dtype: None, live=lambda state, family, p: family.mask,
                         update=lambda state, *args: state)
