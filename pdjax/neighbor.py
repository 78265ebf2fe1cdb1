"""Verlet list for the contact force between nodes that were never bonded.

Such a pair starts more than a horizon apart, so it can only come within the contact range
r_c = 1.35 a after its two nodes moved by more than (horizon - r_c) together.  Nodes that have moved
less than half of that (minus half the skin) cannot touch each other before the next rebuild, so only
*mobile* nodes own rows: each row lists the partners of one mobile node within r_c + skin, every pair
once (a pair of two mobile nodes sits in the row of the lower index), and the force goes to both ends.
Early in an impact nothing is mobile and the list costs nothing; later its size follows the debris.

Cells are keyed by unbounded integer coordinates (sorted keys + binary search), so a node anywhere in
space is found: debris that leaves any box is never lost, and a thin plate needs no box.

Capacities are static (array shapes): ``rows`` mobile nodes, ``capacity`` partners per row,
``cell_capacity`` nodes per row of three cells.  A build that finds more sets the sticky ``overflow``
flag and records what it needed; the driver reallocates and redoes the chunk, so no interaction is
ever dropped silently.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from pdjax.space import norm2


class ContactList(NamedTuple):
    """owner [P] node of each row (0 in unused rows), idx [P, K] partners, valid [P, K], x_ref [3, N]
    positions at the last build, overflow (sticky), need [3] = (largest row, largest cell-row count,
    mobile nodes) seen at any build, builds (number of builds)."""

    owner: jnp.ndarray
    idx: jnp.ndarray
    valid: jnp.ndarray
    x_ref: jnp.ndarray
    overflow: jnp.ndarray
    need: jnp.ndarray
    builds: jnp.ndarray


_ROWS = jnp.array([(dy, dz) for dy in (-1, 0, 1) for dz in (-1, 0, 1)], dtype=jnp.int64)


def mobile_threshold(horizon: float, contact_range: float, skin: float) -> float:
    """Nodes displaced less than this at a build cannot meet another such node before the next one."""
    return max(0.5 * (horizon - contact_range) - 0.5 * skin, 0.0)


def build(x: jnp.ndarray, x0: jnp.ndarray, reach: float, exclude: float, mobile: float, rows: int,
          capacity: int, cell_capacity: int) -> ContactList:
    """Pairs closer than ``reach`` whose reference distance exceeds ``exclude`` (the horizon: closer
    pairs belong to the bond family), for the nodes displaced more than ``mobile``.  x, x0: [3, N]."""
    n = x.shape[1]
    is_mobile = norm2(x - x0) > mobile * mobile
    n_mobile = jnp.sum(is_mobile)
    owner = jnp.nonzero(is_mobile, size=rows, fill_value=0)[0].astype(jnp.int32)
    row_ok = jnp.arange(rows) < n_mobile
    cell = jnp.floor(x / reach).astype(jnp.int64)
    cell = cell - jnp.min(cell, axis=1, keepdims=True) + 1
    dim = jnp.max(cell, axis=1) + 2
    key = cell[0] + dim[0] * (cell[1] + dim[1] * cell[2])
    order = jnp.argsort(key)
    skey = key[order]
    co = cell[:, owner]
    lo = (co[0][None] - 1) + dim[0] * ((co[1][None] + _ROWS[:, :1]) + dim[1] * (co[2][None] + _ROWS[:, 1:]))
    start = jnp.searchsorted(skey, lo, side="left")
    count = jnp.searchsorted(skey, lo + 2, side="right") - start  # [9, P]
    count = jnp.where(row_ok[None], count, 0)
    slot = jnp.arange(cell_capacity)
    cand = order[jnp.minimum(start[..., None] + slot, n - 1)]  # [9, P, C]
    ok = slot < count[..., None]
    cand = jnp.transpose(cand, (1, 0, 2)).reshape(rows, -1)
    ok = jnp.transpose(ok, (1, 0, 2)).reshape(rows, -1)
    me = owner[:, None]
    d = jnp.stack([x[k][cand] - x[k][me] for k in range(3)])
    d0 = jnp.stack([x0[k][cand] - x0[k][me] for k in range(3)])
    once = ~is_mobile[cand] | (me < cand)
    ok &= (norm2(d) < reach * reach) & (norm2(d0) > exclude * exclude) & once
    found = jnp.sum(ok, axis=1)
    at = jnp.where(ok, jnp.cumsum(ok, axis=1) - 1, capacity)
    r = jnp.arange(rows)[:, None]
    idx = jnp.broadcast_to(me, (rows, capacity)).astype(jnp.int32)
    idx = idx.at[r, at].set(cand.astype(jnp.int32), mode="drop")
    valid = jnp.arange(capacity)[None, :] < jnp.minimum(found, capacity)[:, None]
    need = jnp.stack([jnp.max(found), jnp.max(count), n_mobile]).astype(jnp.int32)
    overflow = (need[0] > capacity) | (need[1] > cell_capacity) | (need[2] > rows)
    return ContactList(owner=owner, idx=idx, valid=valid, x_ref=x, overflow=overflow, need=need,
                       builds=jnp.asarray(1, jnp.int32))


def update(x: jnp.ndarray, x0: jnp.ndarray, lst: ContactList, reach: float, skin: float, exclude: float,
           mobile: float, cell_capacity: int, axis_name: str | None = None) -> ContactList:
    """Rebuild ``lst`` if any node moved more than skin/2 since the last build; keep the sticky flags.

    axis_name: a vmap axis over which the decision is shared (all rebuild when one must).  Under vmap a
    per-member predicate turns lax.cond into a select that builds the list at every step; a shared one
    keeps it a branch.  Rebuilding early is exact: the list is then just fresher."""
    moved = jnp.max(norm2(x - lst.x_ref))
    due = moved > (0.5 * skin) ** 2
    if axis_name is not None:
        due = jax.lax.psum(due.astype(jnp.int32), axis_name) > 0

    def rebuild(_):
        new = build(x, x0, reach, exclude, mobile, lst.idx.shape[0], lst.idx.shape[1], cell_capacity)
        return new._replace(overflow=new.overflow | lst.overflow, need=jnp.maximum(new.need, lst.need),
                            builds=lst.builds + 1)

    return jax.lax.cond(due, rebuild, lambda _: lst, None)
