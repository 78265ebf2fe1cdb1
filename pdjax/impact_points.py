"""Impact points at sub-lattice offsets: the ensemble whose mean radius is the model's answer.

A sphere centred on a lattice column is a special case: the lattice around it is 8-fold symmetric,
columns open in symmetric groups of 8, and on plate-impact its radius sits 7-22 % above the mean over
impacts a fraction of a spacing away (studies/impact-point-ensemble/README.md).  Where the sphere hits
within one lattice cell is not a physical parameter, so the model's answer is the mean over where it
could hit.

The offsets are a fixed low-discrepancy set over the cell's fundamental domain: the square lattice
seen from a column is symmetric under reflections of both in-plane axes and their swap, so every
offset has an image in the triangle 0 <= dv <= du <= a/2 (u, v the in-plane axes in order, x and z
for a y-axis impact).  Member i (1, 2, ...) is the Halton point (h2(i), h3(i)) of the unit square
folded onto that triangle, du = a/2 max(h2, h3), dv = a/2 min(h2, h3): a uniform cover, so the first
K members of one fixed sequence are the K-member ensemble, and a larger K extends a smaller one.
Index 0 of the sequence (the column itself) is left out.

    offsets(4)                                   # [4, 2], in lattice spacings
    centers((0, 1.55e-3, 0), 5e-4, axis=1, k=4)  # [4, 3] sphere centres in metres
"""

from __future__ import annotations

import numpy as np


def halton(i: int, base: int) -> float:
    """Element i of the van der Corput sequence in ``base`` (the radical inverse of i)."""
    f, x = 1.0, 0.0
    while i > 0:
        f /= base
        x += f * (i % base)
        i //= base
    return x


def offsets(k: int) -> np.ndarray:
    """The first ``k`` in-plane offsets [k, 2], in lattice spacings (see the module doc)."""
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
        raise ValueError(f"impact_points = {k!r}: must be a positive integer (members of the ensemble)")
    h = np.array([[halton(i, 2), halton(i, 3)] for i in range(1, int(k) + 1)])
    return 0.5 * np.stack([h.max(axis=1), h.min(axis=1)], axis=1)


def centers(center, spacing: float, axis: int, k: int) -> np.ndarray:
    """Sphere centres [k, 3] (m): ``center`` moved in the plane across ``axis`` to the nearest lattice
    column (the lattice has its origin at 0, `pdjax.lattice`), then by each of the ``k`` offsets."""
    c = np.asarray(center, np.float64).copy()
    across = [d for d in range(3) if d != axis]
    c[across] = np.rint(c[across] / spacing) * spacing
    out = np.repeat(c[None, :], k, axis=0)
    out[:, across] += spacing * offsets(k)
    return out
