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
import math
import sys
from dataclasses import dataclass
from typing import Any

import jax
import numpy as np

from pdjax.deflection import Deflection
from pdjax.model import Capacities, Config, State
from pdjax.neighbor import ContactList, ContactNeed
from pdjax.terms.breakage import SharpBonds
from pdjax.terms.smooth_breakage import SmoothBonds

_TYPES = {t.__name__: t for t in (State, ContactList, ContactNeed, SharpBonds, SmoothBonds, Deflection)}
# what the run core changes while it runs (pdjax.runner); the rest of Config comes from the scene
GROWN = tuple(f.name for f in dataclasses.fields(Capacities))
FORMAT = 2  # the stored layout (2: the bonds' breakage as one field of State); `unpack` refuses any other
_FIELDS = ("step", "frames", "tree", "offsets", "grown", "e0", "reallocations", "switched_at", "devices",
           "dump_bytes", "dump")  # dump_last: absent from files written before it was kept
_MOST = 2**31 - 1  # array sizes and step counts are int32 in the run core
_MAY_BE_ZERO = ("contact_fast", "contact_fast_active", "contact_fast_auto")  # no fast nodes; the rest size arrays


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


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _damaged(field: str, value: Any, allowed: str) -> ValueError:
    """The one error of a resume state that does not hold together: the field, its value, what is
    allowed.  A forger can recompute the SHA-256, so every field is checked on its own."""
    text = repr(value)
    text = text if len(text) <= 80 else text[:50] + "..." + text[-20:]
    return ValueError(f"its resume state is damaged: field {field!r} = {text}: {allowed}; the file was edited or "
                      "written by another program, so it cannot be resumed: rerun its scene (pdjax run without "
                      "--resume)")


def _leaf(spec: dict, blob: np.ndarray, offsets: list[int], where: str) -> np.ndarray:
    """One stored array, its number, dtype (a number's: no objects) and shape checked against the bytes."""
    i = spec.get("leaf")
    if not _is_int(i) or not 0 <= i < len(offsets) - 1:
        raise _damaged(f"{where}.leaf", i, f"must be an array number from 0 to {len(offsets) - 2}")
    name = spec.get("dtype")
    try:
        dt = np.dtype(name) if isinstance(name, str) else None
    except (TypeError, ValueError):
        dt = None
    if dt is None or dt.kind not in "biuf":
        raise _damaged(f"{where}.dtype", name, "must be a bool, integer or float dtype such as '<f8'")
    shape = spec.get("shape")
    if not isinstance(shape, list) or len(shape) > 4 or not all(_is_int(k) and k >= 0 for k in shape):
        raise _damaged(f"{where}.shape", shape, "must be a list of at most 4 sizes >= 0")
    have = offsets[i + 1] - offsets[i]
    if dt.itemsize * math.prod(shape) != have:
        raise _damaged(f"{where}.shape", shape, f"that many {dt} values take {dt.itemsize * math.prod(shape)} "
                       f"bytes, and the state holds {have} for array {i}")
    return np.frombuffer(blob[offsets[i]:offsets[i + 1]].tobytes(), dtype=dt).reshape(shape)


def _decode(spec: Any, blob: np.ndarray, offsets: list[int], where: str = "tree") -> Any:
    """The tree ``spec`` describes, of the known types only (`_TYPES`), each with its own fields."""
    if spec is None:
        return None
    if not isinstance(spec, dict):
        raise _damaged(where, spec, "must describe a type's fields or an array")
    if "type" not in spec:
        return _leaf(spec, blob, offsets, where)
    cls = _TYPES.get(spec["type"]) if isinstance(spec["type"], str) else None
    if cls is None:
        raise _damaged(f"{where}.type", spec["type"], f"allowed: {', '.join(_TYPES)}")
    fields = spec.get("fields")
    if isinstance(fields, dict):  # a field added since (a default of None: State.deflection) may be absent
        fields = {**{k: None for k in cls._field_defaults if cls._field_defaults[k] is None}, **fields}
    if not isinstance(fields, dict) or set(fields) != set(cls._fields):
        raise _damaged(f"{where}.fields", sorted(fields) if isinstance(fields, dict) else fields,
                       f"a {cls.__name__} has the fields {', '.join(cls._fields)}")
    return cls(**{k: _decode(fields[k], blob, offsets, f"{where}.{k}") for k in cls._fields})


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


def _description(meta_bytes: np.ndarray) -> dict:
    """The JSON description of a stored state, of this version's format."""
    try:
        meta = json.loads(np.asarray(meta_bytes, np.uint8).tobytes().decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as e:
        raise ValueError(f"its resume state is damaged: its description (the JSON beside the state) cannot be "
                         f"read ({e}); rerun its scene (pdjax run without --resume)") from None
    if not isinstance(meta, dict):
        raise _damaged("meta", meta, "must be a JSON object")
    if meta.get("format") != FORMAT:
        raise ValueError(f"its resume state has format {meta.get('format')!r}; this pdjax reads format {FORMAT}")
    missing = [k for k in _FIELDS if k not in meta]
    if missing:
        raise ValueError(f"its resume state is damaged: its description lacks the field(s) {', '.join(missing)}; "
                         "rerun its scene (pdjax run without --resume)")
    return meta


def _check_int(meta: dict, key: str, lo: int, hi: int = _MOST, none: bool = False) -> None:
    v = meta.get(key)
    if not ((none and v is None) or (_is_int(v) and lo <= v <= hi)):
        raise _damaged(key, v, f"must be {'null or ' if none else ''}an integer from {lo} to {hi}")


def _check_fields(meta: dict) -> None:
    """Every number of the description within what a run can write (the state's arrays: `_decode`)."""
    _check_int(meta, "step", 0)
    step = meta["step"]
    _check_int(meta, "frames", 1, step + 1)  # a frame at step 0, at most one a step after it
    e0 = meta["e0"]
    if not (isinstance(e0, (int, float)) and not isinstance(e0, bool) and abs(e0) <= sys.float_info.max):
        raise _damaged("e0", e0, "must be a finite number (the energy at step 0, in joules)")
    grown = meta["grown"]
    if not isinstance(grown, dict) or not set(grown) <= set(GROWN):
        raise _damaged("grown", grown, f"must map some of {', '.join(GROWN)} to contact-list capacities")
    for k, v in grown.items():
        least = 0 if k in _MAY_BE_ZERO else 1
        if not (_is_int(v) and least <= v <= _MOST):
            raise _damaged(f"grown.{k}", v, f"a contact-list capacity must be an integer from {least} to {_MOST}")
    _check_int(meta, "reallocations", 0)
    _check_int(meta, "switched_at", 0, step, none=True)
    _check_int(meta, "devices", 1, 1 << 16)
    _check_int(meta, "dump_bytes", 0, 1 << 62, none=True)
    dump = meta["dump"]
    if dump is not None and not (isinstance(dump, str) and dump and "\0" not in dump):
        raise _damaged("dump", dump, "must be null or the text dump's path")
    last = meta.get("dump_last")
    if last is not None and not (isinstance(last, list) and len(last) == 3 and all(_is_int(x) for x in last)
                                 and 0 <= last[0] <= (meta["dump_bytes"] or 0) and -1 <= last[1] <= step
                                 and 0 <= last[2] < 1 << 32):
        raise _damaged("dump_last", last, "must be null or [offset, step, CRC-32] of the dump's last frame")


def _check_offsets(offsets: Any, size: int) -> None:
    if not (isinstance(offsets, list) and offsets and offsets[0] == 0 and all(_is_int(x) for x in offsets)
            and all(a <= b for a, b in zip(offsets, offsets[1:]))):
        raise _damaged("offsets", offsets, "must be rising byte offsets from 0")
    if size != offsets[-1]:
        raise ValueError(f"its resume state holds {size} bytes where {offsets[-1]} are described")


def unpack(blob: np.ndarray, meta_bytes: np.ndarray) -> Checkpoint:
    """The inverse of `pack`; a ValueError, naming the field, when the description is not one this
    version reads or does not hold together (`pdjax.simulation` checks the state against its scene)."""
    meta = _description(meta_bytes)
    _check_fields(meta)
    blob = np.asarray(blob, np.uint8)
    _check_offsets(meta["offsets"], len(blob))
    try:
        state = _decode(meta["tree"], blob, meta["offsets"])
    except RecursionError:  # types nested in one another without end: no state is
        raise _damaged("tree", "...", "nests its types deeper than any state") from None
    if not isinstance(state, State):
        raise _damaged("tree.type", (meta["tree"] or {}).get("type"), "must be State")
    if np.shape(state.step) != () or int(state.step) != meta["step"]:
        raise _damaged("step", meta["step"], f"the state's own step counter says {state.step.tolist()}")
    return Checkpoint(step=meta["step"], frames=meta["frames"], state=state, grown=meta["grown"], e0=meta["e0"],
                      reallocations=meta["reallocations"], switched_at=meta["switched_at"],
                      devices=meta["devices"], dump_bytes=meta["dump_bytes"], dump=meta["dump"],
                      dump_last=meta.get("dump_last"))


def digest(blob: np.ndarray, meta: np.ndarray) -> np.ndarray:
    """SHA-256 of a packed state and its description (32 bytes, uint8), stored beside them: a state
    damaged on disk is refused, not resumed into a wrong run."""
    h = hashlib.sha256(len(blob).to_bytes(8, "little"))  # the boundary, so bytes cannot move between the two
    h.update(np.ascontiguousarray(blob, np.uint8).tobytes())
    h.update(np.ascontiguousarray(meta, np.uint8).tobytes())
    return np.frombuffer(h.digest(), np.uint8)


def grown_fields(config: Config) -> dict[str, int]:
    return {k: int(getattr(config.capacities, k)) for k in GROWN}
