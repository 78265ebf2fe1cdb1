"""The tolerances of the pdjax-vs-LAMMPS comparison (:mod:`pdjax.validation.compare`): each full-run
quantity may differ from LAMMPS by ``max(K_SPREAD * spread, floor)`` (:func:`tolerance`, floors in
:data:`FLOORS`), the spread being measured between two LAMMPS runs that differ at round-off level
(see :mod:`pdjax.validation.compare`); before the first break the fields must agree to
:data:`EARLY_BOUND`."""

from __future__ import annotations

import math
from typing import Any

__all__ = ["EARLY_BOUND", "FLOORS", "K_SPREAD", "column_resolution", "tolerance"]

#: Multiple of the measured LAMMPS-vs-LAMMPS spread that a pdjax-vs-LAMMPS difference may reach.
K_SPREAD = 4.0

#: The required bound on relative u and v differences at every output step before the first break.
EARLY_BOUND = 1e-8


#: Floors of the tolerances, for quantities whose spread is smaller than their resolution (or 0).
#: ``"2/N"``, ``"1/N"`` and ``"column"`` are resolved per scene by :func:`tolerance`.
#:
#: * ``ke``, ``press_v``: 2e-8 relative.  Where the LAMMPS runs have not drifted apart yet their spread
#:   is ~0, and the finest requirement on the two codes there is the 1e-8 relative agreement of the
#:   fields (:data:`EARLY_BOUND`); ke is quadratic in v and press_v (2 ke + W)/3 is quadratic in u
#:   and v, so 2 x 1e-8.
#: * ``hist``: 2 / N: one node changing damage bin.
#: * ``perforation_radius``: one lattice column, sqrt((n+1) a^2/pi) - sqrt(n a^2/pi) at LAMMPS's
#:   radius (the metric counts whole columns).
#: * ``ejected_fraction``: 1 / N: one node.
FLOORS: dict[str, Any] = {
    "ke": 2e-8,
    "press_v": 2e-8,
    "hist": "2/N",
    "perforation_radius": "column",
    "ejected_fraction": "1/N",
}


def column_resolution(radius: float, spacing: float) -> float:
    """Change of the perforation radius when one more lattice column opens, at ``radius``."""
    n = round(math.pi * radius**2 / spacing**2)
    return math.sqrt((n + 1) * spacing**2 / math.pi) - math.sqrt(n * spacing**2 / math.pi)


def tolerance(quantity: str, spread: float, *, n_nodes: int, spacing: float = math.nan,
              radius: float = math.nan, k: float = K_SPREAD) -> float:
    """``max(k * spread, floor)`` with the floor of :data:`FLOORS` for ``quantity``."""
    floor = FLOORS[quantity]
    if floor == "2/N":
        floor = 2.0 / n_nodes
    elif floor == "1/N":
        floor = 1.0 / n_nodes
    elif floor == "column":
        floor = column_resolution(radius, spacing)
    return max(k * float(spread), float(floor))
