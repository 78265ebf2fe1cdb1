"""A pdjax run as an MDAnalysis Universe: ``u = pdjax.output.mdanalysis.universe("run.h5")``.

pdjax's H5MD files carry SI unit attributes (`pdjax.output.h5md.UNITS`).  MDAnalysis (2.11) reads H5MD
with its own `H5MDReader`, whose unit table stops at the nanometre: a length in "m" is refused even
with ``convert_units=False``, and an H5MD file brings no topology, so ``mda.Universe("run.h5")`` does
not open it either.  `universe` adds the metre to MDAnalysis's tables (1 m = 1e10 Angstrom), builds a
topology of one atom per node (type "clamped" or "free", from the file) and loads the trajectory, so
positions come in MDAnalysis's Angstrom and times in ps, as every MDAnalysis analysis expects; pass
``convert_units=False`` to keep metres and seconds.  MDAnalysis is an optional dependency
(``pip install MDAnalysis``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

ANGSTROM_PER_METRE = 1e10


def register_si_lengths() -> None:
    """Teach MDAnalysis the metre as a length unit (its H5MD reader and its unit conversions)."""
    from MDAnalysis import units
    from MDAnalysis.coordinates.H5MD import H5MDReader

    units.lengthUnit_factor.setdefault("m", 1.0 / ANGSTROM_PER_METRE)
    units.unit_types.setdefault("m", "length")
    H5MDReader._unit_translation["length"].setdefault("m", "m")


def universe(path: str | Path, convert_units: bool = True):
    """The run written to ``path`` as an ``MDAnalysis.Universe``: one atom per node, in the file's
    order, typed "clamped" or "free"; every frame of the file, with positions and velocities (the
    observables in ``ts.data``).  ImportError naming the package when MDAnalysis is not installed."""
    try:
        import MDAnalysis as mda
    except ImportError:
        raise ImportError("pdjax.output.mdanalysis needs MDAnalysis: pip install MDAnalysis") from None
    from pdjax.output.h5md import GROUP, open_file

    with open_file(path) as f:
        clamped = np.asarray(f[f"particles/{GROUP}/clamped"][()], bool)
    register_si_lengths()
    u = mda.Universe.empty(len(clamped), trajectory=False)
    u.add_TopologyAttr("type", np.where(clamped, "clamped", "free"))
    u.load_new(str(path), format="H5MD", convert_units=convert_units)
    return u
