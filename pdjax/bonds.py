"""The bond family: every pair of nodes closer than the horizon in the reference configuration.

Built once, on the host, with a cell grid (memory O(N * bonds per node), never O(N^2)), and stored in a
padded *full* layout: row i lists every partner j of i, so each bond appears at both of its ends, as
LAMMPS's ``fix PERI_NEIGH`` stores it.  Per-node sums are then plain reductions along the row, with no
scatter, and the break test sees the same stretch at both ends, so the two copies of a bond stay in step.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from pdjax.space import norm2


class Family(NamedTuple):
    """Bond family of N nodes, padded to M slots per node (a pytree of arrays).

    nbr:  [N, M] int32 partner index; padding slots point at the node itself.
    mask: [N, M] bool, True for a real bond.  Every consumer masks (or uses the intact bonds, which
          lie inside the mask); the per-slot data below are not zeroed in padding.
    xi:   [3, N, M] reference bond vector x0_j - x0_i, or [3, 1, M] on a lattice (same for all rows);
          coordinate first, because the per-step kernel streams each coordinate separately.
          Padding has a nonzero length (a dummy 1 m bond, or the lattice offset with j = i), so
          lengths stay finite and a padding slot is never in contact.
    r0, inv_r0, lam: [N, M] or [1, M]: |xi|, 1/|xi|, LAMMPS peri/pmb's partial-volume factor.
    vol:  partner volume V_j, [N, M] or [1, M] when all volumes are equal; vlam = vol * lam.
    pair: [N, M] type-pair index of each slot when nodes have types (see `pdjax.material`); then
          ``mask`` holds the bonds (r0 <= that pair's horizon) among slots that reach every pair
          within the largest horizon, so contact still sees pairs of a horizon-0 type pair.
    """

    nbr: np.ndarray
    mask: np.ndarray
    xi: np.ndarray
    r0: np.ndarray
    lam: np.ndarray
    vol: np.ndarray
    vlam: np.ndarray
    inv_r0: np.ndarray
    pair: np.ndarray | None = None  # [N, M] index into per-type-pair tables (None: one material)
    r0_abs: np.ndarray | None = None  # [N, M] |x0_j - x0_i| from the positions, as LAMMPS computes r0

    def dense(self, name: str) -> np.ndarray:
        """Field ``name`` broadcast to its full [N, M] (or [3, N, M]) shape, as a NumPy array."""
        a = np.asarray(getattr(self, name))
        return np.broadcast_to(a, (a.shape[0],) + self.mask.shape if a.ndim == 3 else self.mask.shape)

    @property
    def n_bond_ends(self) -> int:
        return int(np.asarray(self.mask).sum())


def pairs_within(x: np.ndarray, cutoff: float) -> tuple[np.ndarray, np.ndarray]:
    """All ordered pairs (i, j), i != j, with |x_i - x_j|^2 <= cutoff^2, as two int arrays.

    A dense grid of cells of side cutoff/3 (about one lattice spacing for the usual horizon of three
    spacings) holds at most a few nodes each; pairs are found by visiting only the cell offsets that can
    hold a point within the cutoff.  Work and memory are O(N * neighbours).
    """
    n = len(x)
    cs = cutoff / 3.0
    cell = np.floor((x - x.min(axis=0)) / cs).astype(np.int64)
    dims = cell.max(axis=0) + 1
    key = cell[:, 0] + dims[0] * (cell[:, 1] + dims[1] * cell[:, 2])
    order = np.argsort(key, kind="stable")
    skey = key[order]
    occ = int(np.max(np.bincount(skey - skey.min()))) if n else 0
    reach = 4  # |offset| <= 3 cells of cutoff/3, +1 for points anywhere in their cells
    rng = np.arange(-reach, reach + 1)
    offs = np.stack(np.meshgrid(rng, rng, rng, indexing="ij"), axis=-1).reshape(-1, 3)
    gap = np.maximum(np.abs(offs) - 1, 0) * cs  # smallest distance between points of the two cells
    offs = offs[np.sum(gap**2, axis=1) <= cutoff**2 * (1 + 1e-12)]
    c2 = cutoff * cutoff
    out_i, out_j = [], []
    for off in offs:
        nc = cell + off
        ok = np.all((nc >= 0) & (nc < dims), axis=1)
        nkey = nc[:, 0] + dims[0] * (nc[:, 1] + dims[1] * nc[:, 2])
        lo = np.searchsorted(skey, nkey, side="left")
        hi = np.searchsorted(skey, nkey, side="right")
        for t in range(occ):
            sel = ok & (lo + t < hi)
            i = np.nonzero(sel)[0]
            j = order[lo[sel] + t]
            d = x[j] - x[i]
            keep = (np.einsum("ij,ij->i", d, d) <= c2) & (i != j)
            out_i.append(i[keep])
            out_j.append(j[keep])
    return np.concatenate(out_i), np.concatenate(out_j)


def lattice_table(x0: np.ndarray, cutoff: float, spacing: float) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Candidate partner table for a simple-cubic lattice: slot k of every row is lattice offset k.

    Each candidate offset is looked up in a dense grid of lattice sites, one vectorised pass per offset
    (no search, no sort, no compaction), so 340k nodes take about two seconds.  Returns None when ``x0``
    is not a lattice of that spacing (then the generic cell search is used).
    """
    n = len(x0)
    base = x0.min(axis=0)
    f = (x0 - base) / spacing
    ijk = np.rint(f).astype(np.int64)
    if np.max(np.abs(f - ijk), initial=0.0) > 1e-6:
        return None
    dims = ijk.max(axis=0) + 1
    if np.prod(dims) > 64 * n + 10**6:
        return None
    grid = np.full(dims, -1, dtype=np.int64)
    grid[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = np.arange(n)
    reach = int(np.floor(cutoff / spacing + 1e-6)) + 1
    rng = np.arange(-reach, reach + 1)
    offs = np.stack(np.meshgrid(rng, rng, rng, indexing="ij"), axis=-1).reshape(-1, 3)
    n2 = np.sum(offs**2, axis=1)
    offs = offs[(n2 > 0) & (n2 * spacing**2 <= cutoff**2 * (1 + 1e-6))]
    offs = offs[np.argsort(np.sum(offs**2, axis=1), kind="stable")]
    flat = grid.ravel()
    key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    nbr = np.empty((len(offs), n), dtype=np.int64)
    for k, off in enumerate(offs):
        ok = np.ones(n, dtype=bool)
        for d in range(3):
            c = ijk[:, d] + off[d]
            ok &= (c >= 0) & (c < dims[d])
        nkey = key + (off[0] * dims[1] + off[1]) * dims[2] + off[2]
        nbr[k] = np.where(ok, flat[np.where(ok, nkey, 0)], -1)
    nbr = np.ascontiguousarray(nbr.T)
    mask = nbr >= 0
    nbr = np.where(mask, nbr, np.arange(n)[:, None])
    return nbr, mask, offs


# Set-up runs in NumPy: the same IEEE arithmetic as XLA for these elementwise formulas, and no
# compilation (eager JAX would compile 21 small programs here, a second of every launch).
def _exact_mask(x0, nbr, mask, horizon):
    """The bond test r0^2 <= horizon^2 on the float positions themselves."""
    d = np.stack([x0[nbr, k] - x0[:, k][:, None] for k in range(3)])
    return mask & (norm2(d) <= horizon * horizon)


def _reference_length(x0, nbr):
    """r0 of every slot from the positions, in LAMMPS's arithmetic (1 in padding)."""
    d = [x0[nbr, k] - x0[:, k][:, None] for k in range(3)]
    r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
    return np.sqrt(np.where(r2 > 0, r2, 1.0))


def _slot_data(xi, vol, horizon, spacing) -> dict:
    """r0, lam, ... of every slot; ``horizon`` a scalar or, with node types, each slot's pair horizon."""
    r0 = np.sqrt(norm2(xi))  # padding slots have a nonzero dummy or lattice length
    half = 0.5 * spacing
    lam = np.where(np.abs(r0 - horizon) <= half, (horizon + half - r0) / spacing, 1.0)
    return dict(xi=xi, r0=r0, lam=lam, vol=vol, vlam=vol * lam, inv_r0=1.0 / r0)


def build_family(x0: np.ndarray, volume: np.ndarray, horizon: float, spacing: float,
                 types: np.ndarray | None = None, horizon_table: np.ndarray | None = None) -> Family:
    """Bond family (float64 JAX arrays) of reference positions ``x0`` [N, 3] with node volumes [N].

    A bond joins every pair with r0^2 <= horizon^2.  lam = (horizon + a/2 - r0)/a when
    |r0 - horizon| <= a/2, else 1 (LAMMPS peri/pmb's partial volume of partners near the horizon).

    On a lattice, slot k of every row is lattice offset k, so xi, r0, lam (and V_j when all volumes
    are equal) are the same for every node: they are stored once per slot, [.., 1, M], and broadcast.
    The time step is memory-bound, and this removes six of its eight per-bond streams.

    With node ``types`` [N] (1-based) and ``horizon_table`` [T+1, T+1], ``horizon`` is the largest
    entry: slots reach every pair within it, ``pair`` indexes the tables and a slot is a bond when
    r0 <= its pair's horizon; lam uses that horizon, as LAMMPS's cut[itype][jtype].
    """
    n = len(x0)
    x0 = np.asarray(x0, np.float64)
    volume = np.asarray(volume, np.float64)
    found = lattice_table(x0, horizon, spacing)
    if found is None:
        i, j = pairs_within(x0, horizon)
        order = np.argsort(i, kind="stable")
        i, j = i[order], j[order]
        counts = np.bincount(i, minlength=n)
        m = max(int(counts.max()) if len(i) else 1, 1)
        slot = np.arange(len(i)) - np.repeat(np.cumsum(counts) - counts, counts)
        nbr = np.repeat(np.arange(n, dtype=np.int64)[:, None], m, axis=1)
        nbr[i, slot] = j
        mask = np.zeros((n, m), dtype=bool)
        mask[i, slot] = True
        mask = _exact_mask(x0, nbr, mask, float(horizon))
        xi = np.stack([x0[nbr, d] - x0[:, d][:, None] for d in range(3)])
        # padding: a dummy 1 m bond along x, so lengths stay finite and the step needs no mask
        xi = np.where(mask, xi, np.array([1.0, 0.0, 0.0])[:, None, None])
        vol = volume[nbr]
    else:
        nbr, mask, offsets = found
        mask = _exact_mask(x0, nbr, mask, float(horizon))
        xi = np.asarray((offsets * spacing).T[:, None, :], np.float64)  # [3, 1, M]
        vol = np.full((1, nbr.shape[1]), volume[0]) if np.all(volume == volume[0]) else volume[nbr]
    nbr = nbr.astype(np.int32)
    r0_abs = _reference_length(x0, nbr)
    if types is None:
        return _on_device(Family(nbr=nbr, mask=mask, r0_abs=r0_abs, **_slot_data(xi, vol, horizon, spacing)))
    t1 = horizon_table.shape[0]
    t = np.asarray(types, np.int32)
    pair = t[:, None] * t1 + t[nbr]
    h = np.asarray(horizon_table, np.float64).ravel()[pair]
    bond = _exact_mask(x0, nbr, mask, h)
    data = _slot_data(xi, vol, h, spacing)
    data["vlam"] = np.broadcast_to(data["vlam"], bond.shape)
    return _on_device(Family(nbr=nbr, mask=bond, pair=pair, r0_abs=r0_abs, **data))


def _on_device(family: Family) -> Family:
    return Family(*(None if a is None else jnp.asarray(a) for a in family))
