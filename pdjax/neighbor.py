"""Verlet list for the contact force between nodes that were never bonded.

Such a pair starts more than a horizon apart, so it can only come within the contact range
r_c = 1.35 a after its two nodes moved by more than (horizon - r_c) together.  Nodes that have moved
less than half of that (minus half the skin) cannot touch each other before the next rebuild, so only
*mobile* nodes own rows: each row lists the partners of one mobile node within r_c + skin, every pair
once (a pair of two mobile nodes sits in the row of the lower index), and the force goes to both ends.
Early in an impact nothing is mobile and the list costs nothing; later its size follows the debris.

Fast debris.  A Verlet list is rebuilt when any node has moved skin/2, so a few fragments flying at
six times the indenter speed would rebuild it at every step (measured: 508 builds in 600 steps of the
calibration scene, each costing four plain steps).  At every build the ``fast`` nodes, those that moved
most since the previous one, leave the list and its rebuild test: their pairs are searched at every
step instead, in the cell grid of the last build (every other node is within skin/2 of where that grid
holds it, and a cell is r_c + skin wide, so the 27 cells around a fast node's current cell hold all its
partners), and among themselves by a dense test.  That search costs a small fixed amount per step;
the list then rebuilds only when the slow majority has moved.  Every pair is in exactly one of the
two, so the force is the same as with a plain list.

Cells are keyed by unbounded integer coordinates (sorted keys + binary search), so a node anywhere in
space is found: debris that leaves any box is never lost, and a thin plate needs no box.

Capacities are static (array shapes): ``rows`` mobile nodes searched at a build, ``active`` rows that
found a partner (most mobile nodes touch nothing, and only these rows are kept), ``capacity``
partners per row, ``cell_capacity`` nodes per row of three cells, ``fast`` nodes searched at every
step and ``fast_active`` of them with a partner.  A build (or a
fast search) that finds more sets the sticky ``overflow`` flag and records what it needed; the driver
reallocates and redoes the chunk, so no interaction is ever dropped silently.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pdjax.space import norm2


class Rows(NamedTuple):
    """Pairs in rows: row r pairs node owner[r] with idx[r, k] where valid[r, k]; each pair once."""

    owner: jnp.ndarray
    idx: jnp.ndarray
    valid: jnp.ndarray


class ContactNeed(NamedTuple):
    """What a contact list needed at its fullest build or step so far (int32 scalars), each field
    named after the `pdjax.model.Config` capacity it sizes: the largest row (partners per row), the
    largest cell-row count, the mobile nodes, the rows with a partner, the fast rows with a partner."""

    contact_capacity: jnp.ndarray
    cell_capacity: jnp.ndarray
    contact_rows: jnp.ndarray
    contact_active: jnp.ndarray
    contact_fast_active: jnp.ndarray


def max_need(a: ContactNeed, b: ContactNeed) -> ContactNeed:
    """The larger of two needs, field by field."""
    return ContactNeed(*[jnp.maximum(x, y) for x, y in zip(a, b)])


class ContactList(NamedTuple):
    """The rows that have a partner: owner [A] (the node of each row), idx [A, K] partners, valid
    [A, K]; x_ref [3, N] positions at the last build; overflow (sticky); need (`ContactNeed`);
    builds (number of builds).

    The fast nodes: fast [F] their indices, is_fast [N], fast_pairs [F, F] which pairs of them can
    touch; fast_owner [A'], fast_idx, fast_valid [A', K] the rows of those with a partner at the
    current step (`fast_rows`).  The grid of the last build: skey [N]
    sorted cell keys (fast nodes last, never matched), order [N] the nodes in that order, origin [3]
    and dim [3] of the key map."""

    owner: jnp.ndarray
    idx: jnp.ndarray
    valid: jnp.ndarray
    x_ref: jnp.ndarray
    overflow: jnp.ndarray
    need: ContactNeed
    builds: jnp.ndarray
    fast: jnp.ndarray
    is_fast: jnp.ndarray
    skey: jnp.ndarray
    order: jnp.ndarray
    origin: jnp.ndarray
    dim: jnp.ndarray
    fast_pairs: jnp.ndarray
    fast_owner: jnp.ndarray
    fast_idx: jnp.ndarray
    fast_valid: jnp.ndarray

    @property
    def rows(self) -> Rows:
        """The pairs of the Verlet list."""
        return Rows(self.owner, self.idx, self.valid)

    @property
    def fast_rows(self) -> Rows:
        """The pairs of the fast nodes at the current step."""
        return Rows(self.fast_owner, self.fast_idx, self.fast_valid)

    @property
    def parts(self) -> tuple[Rows, ...]:
        """Every pair, each in exactly one part: the list's rows, then the fast nodes' (if any)."""
        return (self.rows, self.fast_rows) if self.fast.shape[0] else (self.rows,)


# numpy, not jnp: importing pdjax must not start a JAX backend (jax.distributed.initialize comes first)
_ROWS = np.array([(dy, dz) for dy in (-1, 0, 1) for dz in (-1, 0, 1)], dtype=np.int64)
_NO_CELL = jnp.iinfo(jnp.int64).max  # key of a fast node: sorts last, no cell row reaches it


def mobile_threshold(horizon: float, contact_range: float, skin: float) -> float:
    """Nodes displaced less than this at a build cannot meet another such node before the next one."""
    return max(0.5 * (horizon - contact_range) - 0.5 * skin, 0.0)


def _cell_rows(skey, lo_x, hi_x, cy, cz, dim):
    """(start, count) in the sorted keys of the 9 rows of three cells x in [lo_x, hi_x] around (cy, cz)."""
    y = cy[None] + _ROWS[:, :1]
    z = cz[None] + _ROWS[:, 1:]
    inside = (y >= 0) & (y < dim[1]) & (z >= 0) & (z < dim[2]) & (hi_x >= lo_x)[None]
    base = dim[0] * (jnp.clip(y, 0, dim[1] - 1) + dim[1] * jnp.clip(z, 0, dim[2] - 1))
    start = jnp.searchsorted(skey, base + lo_x[None], side="left")
    count = jnp.searchsorted(skey, base + hi_x[None], side="right") - start
    return start, jnp.where(inside, count, 0)  # [9, P]


def _candidates(order, start, count, cell_capacity, n):
    """[P, 9 C] candidate nodes and their validity from the (start, count) of `_cell_rows`."""
    slot = jnp.arange(cell_capacity)
    cand = order[jnp.minimum(start[..., None] + slot, n - 1)]  # [9, P, C]
    ok = slot < count[..., None]
    rows = start.shape[1]
    return (jnp.transpose(cand, (1, 0, 2)).reshape(rows, -1), jnp.transpose(ok, (1, 0, 2)).reshape(rows, -1))


def _pair_vectors(x, i, j):
    return jnp.stack([x[k][j] - x[k][i] for k in range(3)])


def build(x: jnp.ndarray, x0: jnp.ndarray, reach: float, exclude: float, mobile: float, rows: int,
          capacity: int, cell_capacity: int, fast: int = 0, x_prev: jnp.ndarray | None = None,
          active: int | None = None, fast_active: int | None = None) -> ContactList:
    """Pairs closer than ``reach`` whose reference distance exceeds ``exclude`` (the horizon: closer
    pairs belong to the bond family), for the nodes displaced more than ``mobile``; the ``fast`` nodes
    that moved most since ``x_prev`` (the previous build's positions) are left to `fast_rows`.
    x, x0: [3, N]."""
    n = x.shape[1]
    active = rows if active is None else active
    fast_active = fast if fast_active is None else min(fast_active, fast)
    moved = norm2(x - (x if x_prev is None else x_prev))
    fast_idx = jax.lax.top_k(moved, fast)[1].astype(jnp.int32) if fast else jnp.zeros((0,), jnp.int32)
    is_fast = jnp.zeros(n, bool).at[fast_idx].set(True)
    is_mobile = (norm2(x - x0) > mobile * mobile) & ~is_fast
    n_mobile = jnp.sum(is_mobile)
    owner = jnp.nonzero(is_mobile, size=rows, fill_value=0)[0].astype(jnp.int32)
    row_ok = jnp.arange(rows) < n_mobile
    cell = jnp.floor(x / reach).astype(jnp.int64)
    origin = jnp.min(jnp.where(is_fast[None], _NO_CELL, cell), axis=1) - 1
    cell = cell - origin[:, None]
    dim = jnp.max(jnp.where(is_fast[None], 0, cell), axis=1) + 2
    key = jnp.where(is_fast, _NO_CELL, cell[0] + dim[0] * (cell[1] + dim[1] * cell[2]))
    order = jnp.argsort(key)
    skey = key[order]
    co = cell[:, owner]
    start, count = _cell_rows(skey, co[0] - 1, co[0] + 1, co[1], co[2], dim)
    count = jnp.where(row_ok[None], count, 0)
    cand, ok = _candidates(order, start, count, cell_capacity, n)
    me = owner[:, None]
    once = ~is_mobile[cand] | (me < cand)
    ok &= (norm2(_pair_vectors(x, me, cand)) < reach * reach) & (norm2(_pair_vectors(x0, me, cand)) > exclude * exclude) & once
    # most mobile nodes touch nothing: pack only the rows that found a partner
    found = jnp.sum(ok, axis=1)
    n_active = jnp.sum(found > 0)
    act = jnp.nonzero(found > 0, size=active, fill_value=0)[0]
    idx, valid = _pack(ok[act], cand[act], owner[act], capacity)
    valid &= (jnp.arange(active) < n_active)[:, None]
    i32 = lambda a: jnp.asarray(a).astype(jnp.int32)  # noqa: E731
    need = ContactNeed(contact_capacity=i32(jnp.max(found, initial=0)), cell_capacity=i32(jnp.max(count, initial=0)),
                       contact_rows=i32(n_mobile), contact_active=i32(n_active), contact_fast_active=i32(0))
    overflow = ((need.contact_capacity > capacity) | (need.cell_capacity > cell_capacity) | (need.contact_rows > rows)
                | (need.contact_active > active))
    lst = ContactList(owner=owner[act], idx=idx, valid=valid, x_ref=x, overflow=overflow, need=need,
                      builds=jnp.asarray(1, jnp.int32), fast=fast_idx, is_fast=is_fast, skey=skey, order=order,
                      origin=origin, dim=dim, fast_pairs=_fast_pairs(x0, fast_idx, exclude),
                      fast_owner=jnp.zeros((fast_active,), jnp.int32),
                      fast_idx=jnp.zeros((fast_active, capacity), jnp.int32),
                      fast_valid=jnp.zeros((fast_active, capacity), bool))
    return with_fast_rows(x, x0, lst, reach, exclude, cell_capacity)


def _fast_pairs(x0, fast, exclude):
    """[F, F]: the pairs of fast nodes a < b outside the bond family (each pair once)."""
    a = jnp.arange(fast.shape[0])
    d = jnp.stack([x0[k][fast][None, :] - x0[k][fast][:, None] for k in range(3)])
    return (a[:, None] < a[None, :]) & (norm2(d) > exclude * exclude)


def _pack(ok, cand, owner, capacity):
    """Each row's candidates where ok, moved to the front of ``capacity`` slots (idx, valid); padding
    slots point at the row's owner."""
    rows = ok.shape[0]
    at = jnp.where(ok, jnp.cumsum(ok, axis=1) - 1, capacity)
    idx = jnp.broadcast_to(owner[:, None], (rows, capacity)).astype(jnp.int32)
    idx = idx.at[jnp.arange(rows)[:, None], at].set(cand.astype(jnp.int32), mode="drop")
    valid = jnp.arange(capacity)[None, :] < jnp.minimum(jnp.sum(ok, axis=1), capacity)[:, None]
    return idx, valid


def with_fast_rows(x: jnp.ndarray, x0: jnp.ndarray, lst: ContactList, reach: float, exclude: float,
                   cell_capacity: int) -> ContactList:
    """``lst`` with the partners of its fast nodes at positions ``x``: the nodes of the last build's
    grid in the 27 cells around each fast node's current cell, and the other fast nodes (each pair of
    two fast nodes once).  A cell row or a row fuller than its capacity sets the overflow flag."""
    f = lst.fast.shape[0]
    if f == 0:
        return lst
    n = x.shape[1]
    c = jnp.floor(x[:, lst.fast] / reach).astype(jnp.int64) - lst.origin[:, None]  # [3, F]
    lo_x = jnp.maximum(c[0] - 1, 0)
    hi_x = jnp.minimum(c[0] + 1, lst.dim[0] - 1)
    start, count = _cell_rows(lst.skey, lo_x, hi_x, c[1], c[2], lst.dim)
    cand, ok = _candidates(lst.order, start, count, cell_capacity, n)
    me = lst.fast[:, None]
    ok &= norm2(_pair_vectors(x0, me, cand)) > exclude * exclude
    cand = jnp.concatenate([cand, jnp.broadcast_to(lst.fast[None, :], (f, f))], axis=1)
    ok = jnp.concatenate([ok, lst.fast_pairs], axis=1)
    ok &= norm2(_pair_vectors(x, me, cand)) < reach * reach  # r_c would do; the margin costs nothing
    active, capacity = lst.fast_idx.shape
    found = jnp.sum(ok, axis=1)
    n_active = jnp.sum(found > 0)
    act = jnp.nonzero(found > 0, size=active, fill_value=0)[0]
    idx, valid = _pack(ok[act], cand[act], lst.fast[act], capacity)
    valid &= (jnp.arange(active) < n_active)[:, None]
    crowded = jnp.max(count, initial=0).astype(jnp.int32)
    most = jnp.max(found).astype(jnp.int32)
    need = lst.need._replace(contact_capacity=jnp.maximum(lst.need.contact_capacity, most),
                             cell_capacity=jnp.maximum(lst.need.cell_capacity, crowded),
                             contact_fast_active=jnp.maximum(lst.need.contact_fast_active, n_active.astype(jnp.int32)))
    return lst._replace(fast_owner=lst.fast[act], fast_idx=idx, fast_valid=valid, need=need,
                        overflow=lst.overflow | (crowded > cell_capacity) | (most > capacity) | (n_active > active))


def update(x: jnp.ndarray, x0: jnp.ndarray, lst: ContactList, reach: float, skin: float, exclude: float,
           mobile: float, rows: int, cell_capacity: int, axis_name: str | None = None) -> ContactList:
    """Rebuild ``lst`` if any node other than the fast ones moved more than skin/2 since the last
    build (keeping the sticky flags), then search the fast nodes' partners at ``x``.

    axis_name: a vmap axis over which the decision is shared (all rebuild when one must).  Under vmap a
    per-member predicate turns lax.cond into a select that builds the list at every step; a shared one
    keeps it a branch.  Rebuilding early is exact: the list is then just fresher."""
    moved = jnp.max(jnp.where(lst.is_fast, 0.0, norm2(x - lst.x_ref)))
    due = moved > (0.5 * skin) ** 2
    if axis_name is not None:
        due = jax.lax.psum(due.astype(jnp.int32), axis_name) > 0

    def rebuild(_):
        new = build(x, x0, reach, exclude, mobile, rows, lst.idx.shape[1], cell_capacity, lst.fast.shape[0],
                    lst.x_ref, lst.owner.shape[0], lst.fast_owner.shape[0])
        return new._replace(overflow=new.overflow | lst.overflow, need=max_need(new.need, lst.need),
                            builds=lst.builds + 1)

    return jax.lax.cond(due, rebuild, lambda _: with_fast_rows(x, x0, lst, reach, exclude, cell_capacity), None)
