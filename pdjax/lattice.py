"""Regions and simple-cubic lattices: where the nodes of a scene are.

Nodes are placed the way LAMMPS's ``lattice sc a`` + ``create_atoms 1 region R`` places them: lattice
points are the integer multiples of the spacing ``a`` (origin at 0), and a point is a node when it lies
inside the region.  Points on a region's boundary count as inside (LAMMPS uses ``<=`` tests); to make
that robust against round-off the tests run in lattice units with a tolerance of 1e-9 spacings.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Literal, Sequence

import numpy as np

AXES = {"x": 0, "y": 1, "z": 2}
_TOL = 1e-9  # in lattice spacings
# `fill` builds every lattice point of the region's box: three int64 index grids, the int64 points, their
# float64 positions and the inside test's temporaries (measured peak: 105 bytes a point for a block, 128
# for a cylinder).
FILL_BYTES_PER_POINT = 128


class RegionTooLarge(ValueError):
    """A region holds more lattice points than this machine's memory can fill."""


def machine_memory() -> float | None:
    """This machine's physical memory in bytes; None where the system does not say."""
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None


@dataclass(frozen=True)
class Region:
    """A LAMMPS-style region.

    shape: "block" (bounds = xlo xhi ylo yhi zlo zhi), "sphere" (center, radius) or
    "cylinder" (axis, center = the two coordinates across the axis, radius, lo/hi along the axis).
    side: "in" selects points inside, "out" the points outside.  Lengths are in metres.
    """

    shape: Literal["block", "sphere", "cylinder"]
    side: Literal["in", "out"] = "in"
    bounds: tuple[float, ...] = ()
    center: tuple[float, ...] = ()
    radius: float = 0.0
    axis: str = "z"
    lo: float = 0.0
    hi: float = 0.0

    def inside(self, x: np.ndarray, scale: float) -> np.ndarray:
        """Boolean mask of the points ``x`` [n, 3] in the region; ``scale`` sets the tolerance's unit."""
        tol = _TOL * scale
        if self.shape == "block":
            b = np.asarray(self.bounds, dtype=float).reshape(3, 2)
            m = np.all((x >= b[:, 0] - tol) & (x <= b[:, 1] + tol), axis=1)
        elif self.shape == "sphere":
            c = np.asarray(self.center, dtype=float)
            m = np.sum((x - c) ** 2, axis=1) <= (self.radius + tol) ** 2
        else:
            ax = AXES[self.axis]
            across = [d for d in range(3) if d != ax]
            d1 = x[:, across[0]] - self.center[0]
            d2 = x[:, across[1]] - self.center[1]
            m = (d1 * d1 + d2 * d2 <= (self.radius + tol) ** 2) & (x[:, ax] >= self.lo - tol) & (x[:, ax] <= self.hi + tol)
        return m if self.side == "in" else ~m

    def bounding_box(self) -> np.ndarray:
        """[3, 2] box enclosing the region's inside (the whole lattice box for side = "out")."""
        if self.side == "out":
            raise ValueError("a region with side = 'out' has no finite bounding box; it cannot define a target")
        if self.shape == "block":
            return np.asarray(self.bounds, dtype=float).reshape(3, 2)
        if self.shape == "sphere":
            c = np.asarray(self.center, dtype=float)
            return np.stack([c - self.radius, c + self.radius], axis=1)
        ax = AXES[self.axis]
        across = [d for d in range(3) if d != ax]
        box = np.zeros((3, 2))
        box[ax] = (self.lo, self.hi)
        for k, d in enumerate(across):
            box[d] = (self.center[k] - self.radius, self.center[k] + self.radius)
        return box

    def extent(self, axis: int) -> float:
        """Length of the region along ``axis`` (the plate thickness when axis is the impact axis)."""
        box = self.bounding_box()
        return float(box[axis, 1] - box[axis, 0])


def fill(region: Region, spacing: float) -> np.ndarray:
    """Simple-cubic lattice points of spacing ``spacing`` inside ``region``, as an [n, 3] float64 array.

    Points are ordered like LAMMPS's ``create_atoms`` on one process: x fastest, then y, then z.
    """
    box = region.bounding_box() / spacing
    lo, hi = np.ceil(box[:, 0] - _TOL), np.floor(box[:, 1] + _TOL)  # floats: a box of 1e30 points has no int64
    if np.any(hi < lo):
        raise ValueError(f"target region {region} holds no lattice point of spacing {spacing}")
    _check_fill_size(region, spacing, float(np.prod(hi - lo + 1)))
    lo, hi = lo.astype(np.int64), hi.astype(np.int64)
    try:
        k, j, i = np.meshgrid(*(np.arange(lo[d], hi[d] + 1) for d in (2, 1, 0)), indexing="ij")
        ijk = np.stack([i.ravel(), j.ravel(), k.ravel()], axis=1)
        x = ijk * spacing
        x = x[region.inside(x, spacing)]
    except MemoryError:  # a memory limit below the machine's (ulimit -v)
        raise RegionTooLarge(_too_large(region, spacing, float(np.prod(hi - lo + 1)), None)) from None
    if len(x) == 0:
        raise ValueError(f"target region {region} holds no lattice point of spacing {spacing}")
    return x


def _check_fill_size(region: Region, spacing: float, points: float) -> None:
    """Raise RegionTooLarge before filling a box of ``points`` lattice points that memory cannot hold."""
    have = machine_memory()
    if have is not None and not points * FILL_BYTES_PER_POINT <= have:  # NaN or inf points too
        raise RegionTooLarge(_too_large(region, spacing, points, have))


def _too_large(region: Region, spacing: float, points: float, have: float | None) -> str:
    need = points * FILL_BYTES_PER_POINT
    limit = f"this machine's memory ({have / 2**30:.3g} GiB)" if have is not None else "the memory this process may use"
    return (f"a {region.shape} at lattice spacing {spacing!r}: its box holds {points:.3g} lattice points (nodes "
            f"to test), about {need / 2**30:.3g} GiB to fill, more than {limit}; use a coarser spacing or a smaller "
            "region")


def select(x: np.ndarray, regions: Sequence[Region], spacing: float) -> np.ndarray:
    """Mask of the points of ``x`` inside any of ``regions``."""
    mask = np.zeros(len(x), dtype=bool)
    for r in regions:
        mask |= r.inside(x, spacing)
    return mask
