"""A run's full state at an output frame, as bytes and a JSON description, so that the run can go on.

The output file keeps the state of its last complete frame (`pdjax.output.h5md`), written at every
frame: displacements, velocities, forces, the bonds' breakage (intact bonds and s0, or the smooth
model's history), the contact list and the indenter's force and work, together with what the run
core changed while it ran (the contact list's capacities, the fast nodes' search) and the energy the
stability guard measures from.  `pdjax.simulation.resume` continues from it; in float64 the resumed
run's frames equal an uninterrupted run's bit for bit (tests/test_resume.py).

Trees are stored by field name, not pickled: a file from someone else cannot run code on loading.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from typing import Any

import jax
import numpy as np

from pdjax.model import Capacities, Config, State
from pdjax.neighbor import ContactList, ContactNeed
from pdjax.terms.breakage import SharpBonds
from pdjax.terms.smooth_breakage import SmoothBonds

_TYPES = {t.__name__: t for t in (State, ContactList, ContactNeed, SharpBonds, SmoothBonds)}
# what the run core changes while it runs (pdjax.runner); the rest of Config comes from the scene
GROWN = tuple(f.name for f in dataclasses.fields(Capacities))
FORMAT = 2  # the stored layout (2: the bonds' breakage as one field of State); `unpack` refuses any other


@dataclass
class Checkpoint:
    """The state at ``step`` (the ``frames``-th frame's), the run core's grown configuration fields,
    the energy at step 0 (the guard's reference), its counters, and the text dump: its path (relative
    to the output file's folder), its length then and its last frame then, [offset, step, CRC-32 of
    its bytes] (`pdjax.output.dump.mismatch` checks that the dump still ends so before appending)."""

    step: int
    frames: int
    state: State
    grown: dict[str, int]
    e0: float
    reallocations: int = 0
    switched_at: int | None = None
    devices: int = 1
    dump_bytes: int | None = None
    dump: str | None = None
    dump_last: list[int] | None = None

    def config(self, base: Config) -> Config:
        """``base`` (the scene's configuration) with the capacities this run had grown to."""
        return base.replace(**self.grown)


def _encode(tree: Any, arrays: list[np.ndarray]) -> Any:
    if tree is None:
        return None
    if isinstance(tree, tuple) and type(tree).__name__ in _TYPES:
        return {"type": type(tree).__name__, "fields": {k: _encode(getattr(tree, k), arrays) for k in tree._fields}}
    a = np.asarray(jax.device_get(tree))
    arrays.append(a)
    return {"leaf": len(arrays) - 1, "dtype": a.dtype.str, "shape": list(a.shape)}


def _decode(spec: Any, blob: np.ndarray, offsets: list[int]) -> Any:
    if spec is None:
        return None
    if "type" in spec:
        return _TYPES[spec["type"]](**{k: _decode(v, blob, offsets) for k, v in spec["fields"].items()})
    i = spec["leaf"]
    dt = np.dtype(spec["dtype"])
    raw = blob[offsets[i]:offsets[i + 1]]
    return np.frombuffer(raw.tobytes(), dtype=dt).reshape(spec["shape"])


def pack(c: Checkpoint) -> tuple[np.ndarray, np.ndarray]:
    """(state bytes, description bytes) as uint8 arrays, for two resizable HDF5 datasets."""
    arrays: list[np.ndarray] = []
    tree = _encode(c.state, arrays)
    sizes = [a.nbytes for a in arrays]
    meta = {"format": FORMAT, "step": c.step, "frames": c.frames, "tree": tree,
            "offsets": [int(x) for x in np.concatenate([[0], np.cumsum(sizes)])], "grown": c.grown, "e0": c.e0,
            "reallocations": c.reallocations, "switched_at": c.switched_at, "devices": c.devices,
            "dump_bytes": c.dump_bytes, "dump": c.dump, "dump_last": c.dump_last}
    blob = np.frombuffer(b"".join(np.ascontiguousarray(a).tobytes() for a in arrays), np.uint8)
    return blob, np.frombuffer(json.dumps(meta).encode(), np.uint8)


def unpack(blob: np.ndarray, meta_bytes: np.ndarray) -> Checkpoint:
    """The inverse of `pack`; a ValueError when the description is not one this version reads."""
    meta = json.loads(np.asarray(meta_bytes, np.uint8).tobytes().decode())
    if meta.get("format") != FORMAT:
        raise ValueError(f"its resume state has format {meta.get('format')!r}; this pdjax reads format {FORMAT}")
    blob = np.asarray(blob, np.uint8)
    if len(blob) != meta["offsets"][-1]:
        raise ValueError(f"its resume state holds {len(blob)} bytes where {meta['offsets'][-1]} are described")
    state = _decode(meta["tree"], blob, meta["offsets"])
    return Checkpoint(step=meta["step"], frames=meta["frames"], state=state, grown=meta["grown"], e0=meta["e0"],
                      reallocations=meta["reallocations"], switched_at=meta["switched_at"],
                      devices=meta["devices"], dump_bytes=meta["dump_bytes"], dump=meta["dump"],
                      dump_last=meta.get("dump_last"))  # absent from files written before it was kept


def digest(blob: np.ndarray, meta: np.ndarray) -> np.ndarray:
    """SHA-256 of a packed state and its description (32 bytes, uint8), stored beside them: a state
    damaged on disk is refused, not resumed into a wrong run."""
    h = hashlib.sha256(len(blob).to_bytes(8, "little"))  # the boundary, so bytes cannot move between the two
    h.update(np.ascontiguousarray(blob, np.uint8).tobytes())
    h.update(np.ascontiguousarray(meta, np.uint8).tobytes())
    return np.frombuffer(h.digest(), np.uint8)


def grown_fields(config: Config) -> dict[str, int]:
    return {k: int(getattr(config.capacities, k)) for k in GROWN}
