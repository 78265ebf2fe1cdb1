"""LAMMPS-style text dump (``dump custom ... id type x y z c_damage`` by default), which OVITO opens.

The columns are LAMMPS's names (``output.dump_columns``), in any order: ``id`` (1-based node number, the
order in which LAMMPS's create_atoms numbers the same lattice points), ``type``, ``mass`` (the density, as
LAMMPS's per-atom mass of atom_style peri), ``x y z`` (and ``xu yu zu``, the same: pdjax has no periodic
box), ``vx vy vz``, ``fx fy fz`` (force density, N/m^3, as LAMMPS's f for atom_style peri: bonds, contact
and indenter, zero on clamped nodes) and ``c_NAME``, the damage, written under that name (LAMMPS's
``c_ID`` of a compute damage/atom).
"""

from __future__ import annotations

import os
import zlib
from typing import Any, Sequence, TextIO

import numpy as np

from pdjax.output.dump_columns import COLUMNS, DEFAULT_COLUMNS, default_format, settings_error  # noqa: F401

__all__ = ["COLUMNS", "DEFAULT_COLUMNS", "frame_record", "mismatch", "settings_error", "write_frame", "write_state"]


def _header(fh: TextIO, step: int, x: np.ndarray, names: Sequence[str]) -> None:
    n = len(x)
    lo, hi = x.min(axis=0), x.max(axis=0)
    fh.write(f"ITEM: TIMESTEP\n{step}\nITEM: NUMBER OF ATOMS\n{n}\nITEM: BOX BOUNDS ss ss ss\n")
    for d in range(3):
        fh.write(f"{lo[d]:.10g} {hi[d]:.10g}\n")
    fh.write(f"ITEM: ATOMS {' '.join(names)}\n")


def write_frame(fh: TextIO, step: int, x: np.ndarray, damage: np.ndarray, *,
                columns: str = DEFAULT_COLUMNS, fmt: str | None = None, v: np.ndarray | None = None,
                f: np.ndarray | None = None, types: np.ndarray | None = None, mass: float | None = None) -> None:
    """Append one frame of ``columns`` (see the module docstring); x, v and f are [N, 3] (v and f needed
    only when a column asks for them), ``types`` [N] (default 1); ``fmt`` one C format per column."""
    n = len(x)
    names = columns.split()
    source: dict[str, Any] = {"id": lambda: np.arange(1, n + 1),
                              "type": lambda: np.ones(n, np.int64) if types is None else types,
                              "mass": lambda: np.full(n, np.nan if mass is None else mass)}
    for k, ax in enumerate("xyz"):
        source[ax] = source[ax + "u"] = (lambda k=k: x[:, k])
        source["v" + ax] = (lambda k=k: v[:, k])
        source["f" + ax] = (lambda k=k: f[:, k])
    for name in names:
        if name in ("vx", "vy", "vz") and v is None or name in ("fx", "fy", "fz") and f is None:
            raise ValueError(f"dump column {name}: no {'velocities' if name[0] == 'v' else 'forces'} given")
    table = np.column_stack([damage if c.startswith("c_") else source[c]() for c in names]).astype(np.float64)
    formats = fmt.split() if fmt else [default_format(c) for c in names]
    _header(fh, step, x, names)
    np.savetxt(fh, table, fmt=formats)
    fh.flush()


def write_state(fh: TextIO, sim, state, parts: dict) -> None:
    """Write the frame of a run's ``state`` if the scene's dump is due at its step (``output.dump_every``;
    default every output frame).  ``parts`` holds position, velocity and damage [N, ...] of the frame."""
    out, step = sim.scene.output, int(state.step)
    every = out.dump_every
    if every and step % every:
        return
    names = out.dump_columns or DEFAULT_COLUMNS
    cols = set(names.split())
    n = sim.n_nodes  # a split plate's state has padding nodes after these (pdjax.partition)
    f = np.asarray(state.f, np.float64)[:, :n].T if cols & {"fx", "fy", "fz"} else None
    types = sim.node_types if "type" in cols and sim.scene.types else None
    write_frame(fh, step, parts["position"], parts["damage"], columns=names, fmt=out.dump_format,
                v=parts["velocity"], f=f, types=types, mass=sim.scene.material.density)


_FRAME_START = b"ITEM: TIMESTEP\n"


def frame_record(path: str | os.PathLike, start: int, end: int) -> list[int]:
    """[start, step, CRC-32 of its bytes] of the dump frame ``path`` holds between byte offsets ``start``
    and ``end`` (step -1 when those bytes do not start a frame): what a checkpoint keeps of its dump."""
    with open(path, "rb") as fh:
        fh.seek(start)
        data = fh.read(end - start)
    head = data.split(b"\n", 2)
    step = int(head[1]) if data.startswith(_FRAME_START) and len(head) > 2 and head[1].isdigit() else -1
    return [start, step, zlib.crc32(data)]


def mismatch(path: str | os.PathLike, size: int | None, last: list[int] | None) -> str | None:
    """Why the dump ``path`` does not end as a checkpoint found it (``size`` bytes, its last frame
    ``last`` as `frame_record` gives it; None for a checkpoint written before pdjax kept it, or before
    the dump's first frame: then the file must hold ``size`` bytes exactly), so that cutting it back to
    ``size`` and appending would splice another run's frames into it; None if it does."""
    if not os.path.isfile(path):
        return "does not exist"
    have = os.path.getsize(path)
    size = size or 0
    if have < size:
        return f"holds {have} bytes, fewer than the {size} it had at that frame"
    if last is None and have != size:  # nothing to tell this run's bytes from another file's: none are cut
        return (f"holds {have} bytes where the resume state records {size}, and the state keeps no last frame "
                "to tell whether the rest is this run's (another run's file?)")
    if last is not None and frame_record(path, last[0], size)[2] != last[2]:
        return f"does not end with the frame at step {last[1]} that this run wrote (another run has written it since)"
    with open(path, "rb") as fh:  # what follows is this run's later frames (cut off now), or part of one
        fh.seek(size)
        after = fh.read(len(_FRAME_START))
    if after and not _FRAME_START.startswith(after):
        return (f"goes on after byte {size} with something other than a frame of this run (another run has "
                "written it since)")
    return None
