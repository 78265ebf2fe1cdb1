"""H5MD 1.1 output, appended and flushed every frame so an interrupted run leaves a readable file.

Layout: /h5md (version, creator, author); /particles/target/{box, position, velocity, damage} with
step/time/value each, plus the time-independent reference_position and clamped; /observables/<name>
with step/time/value; /parameters/pdjax holds the scene as TOML and the run's settings; /resume the
full state of the last complete frame (`pdjax.output.checkpoint`) with its SHA-256, in two slots
written in turn so that a run killed while writing one still has the other.

The file is made anew (in a temporary file moved over it) before the first frame and with it, and
appended to in SWMR write mode from then on: killed at any moment, a run leaves a file that readers
open and `--resume` continues (from the start when it has no frame).  One process writes it at a
time (`pdjax.output.lock`).  Readers refuse, in one line, a file shorter than its HDF5 header
records (a truncated copy, which HDF5 in SWMR mode can read for ever), an HDF5 file of another
program, and a pdjax file that lacks what they need.

From its first frame on the file is written in HDF5's single-writer/multiple-reader mode: it can be
read while the run goes on (`read_frame`, `pdjax metrics`), by h5py with ``h5py.File(path, "r",
swmr=True)``.  A reader may see a frame whose series are not all written yet; `read_frame` counts
only the frames every particle series holds.
"""

from __future__ import annotations

import os
from itertools import islice
from pathlib import Path
from time import sleep
from typing import Any, Callable

import h5py
import numpy as np

from pdjax.output.checkpoint import Checkpoint, digest, pack, unpack

GROUP = "target"
_SLOTS = ("a", "b")


def _version() -> str:
    from pdjax import __version__

    return __version__


def _head(f: h5py.File, reference_position: np.ndarray, clamped: np.ndarray, scene_toml: str,
          attrs: dict[str, Any]) -> None:
    """What a run's file holds before its first frame: H5MD's header, the nodes, the scene and settings."""
    h = f.create_group("h5md")
    h.attrs["version"] = np.array([1, 1], dtype=np.int32)
    h.create_group("creator").attrs.update({"name": "pdjax", "version": _version()})
    h.create_group("author").attrs["name"] = "pdjax user"
    p = f.create_group(f"particles/{GROUP}")
    box = p.create_group("box")
    box.attrs["dimension"] = np.int32(3)
    box.attrs["boundary"] = np.array([b"none"] * 3)
    p.create_dataset("reference_position", data=np.asarray(reference_position, dtype=np.float64))
    p.create_dataset("clamped", data=np.asarray(clamped, dtype=bool))
    par = f.create_group("parameters/pdjax")
    par.attrs["scene_toml"] = scene_toml
    for k, v in attrs.items():
        par.attrs[k] = v
    f.create_group("observables")


def _tmp(path: Path, why: str) -> Path:
    """The temporary file beside ``path``, named with this process's id so as to clash with no file of
    the user's (a killed run leaves it behind, hidden)."""
    return path.with_name(f".{path.name}.{why}.{os.getpid()}")


def _rewrite(path: Path, edit: Callable[[h5py.File], None]) -> None:
    """``path`` copied to a temporary file, changed there by ``edit``, closed and moved over ``path``:
    a kill at any moment leaves the old file or the new one, each closed and readable.  (Opening the
    file itself to change it would mark it as open for writing, unreadable if killed then, and a run
    that was killed leaves its file marked as open for SWMR writing, which only SWMR readers open.)"""
    tmp = _tmp(path, "rewriting")
    with h5py.File(path, "r", swmr=True) as src, h5py.File(tmp, "w", libver="latest") as dst:
        dst.attrs.update(src.attrs)
        for name in src:
            src.copy(src[name], dst, name=name)
        edit(dst)
    os.replace(tmp, path)


def _reopen(path: Path) -> h5py.File:
    """``path`` opened to append in SWMR write mode from the start (h5py's File(path, "r+") then
    swmr_mode = True would leave a moment in which a kill marks the file as open for plain writing,
    which no reader opens).  Every object it will hold must exist already."""
    fapl = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
    fapl.set_libver_bounds(h5py.h5f.LIBVER_LATEST, h5py.h5f.LIBVER_LATEST)
    return h5py.File(h5py.h5f.open(os.fsencode(path), h5py.h5f.ACC_RDWR | h5py.h5f.ACC_SWMR_WRITE, fapl=fapl))


def _series(group: h5py.Group, name: str, value: np.ndarray, step: int, time: float) -> None:
    value = np.asarray(value)
    if name not in group:
        g = group.create_group(name)
        g.create_dataset("step", shape=(0,), maxshape=(None,), dtype=np.int64, chunks=(256,))
        g.create_dataset("time", shape=(0,), maxshape=(None,), dtype=np.float64, chunks=(256,))
        chunk = (1,) + value.shape if value.ndim else (256,)
        g.create_dataset("value", shape=(0,) + value.shape, maxshape=(None,) + value.shape,
                         dtype=value.dtype, chunks=chunk)
    g = group[name]
    k = g["step"].shape[0]
    for ds, v in (("step", step), ("time", time), ("value", value)):
        g[ds].resize(k + 1, axis=0)
        g[ds][k] = v


def _slots(f: h5py.File) -> None:
    """/resume's two slots and its index, as far as they do not exist yet (a file written before the
    checksum was kept gains its dataset here; a file shared with readers cannot gain objects later)."""
    r = f.require_group("resume")
    for s in _SLOTS:
        g = r.require_group(s)
        for name, chunk in (("state", 1 << 16), ("meta", 4096)):
            if name not in g:
                g.create_dataset(name, shape=(0,), maxshape=(None,), dtype=np.uint8, chunks=(chunk,))
        if "sha256" not in g:
            g.create_dataset("sha256", data=digest(g["state"][()], g["meta"][()]))
    if "latest" not in r:
        r.create_dataset("latest", data=np.array([-1, -1], np.int64))  # slot, step


def _keep(f: h5py.File, c: Checkpoint) -> None:
    """Write ``c`` and its checksum into the slot not named by /resume/latest, flush, then name it:
    the slot named is complete whenever the run stops."""
    blob, meta = pack(c)
    if "resume" not in f:
        _slots(f)
    r = f["resume"]
    slot = 1 if int(r["latest"][0]) == 0 else 0
    g = r[_SLOTS[slot]]
    for name, data in (("state", blob), ("meta", meta)):
        g[name].resize(len(data), axis=0)
        g[name][:] = data
    g["sha256"][...] = digest(blob, meta)
    f.flush()
    r["latest"][...] = [slot, c.step]


class H5MDWriter:
    """Writes one run.  Use as a context manager; call `append` once per output frame.

    The file is written whole before the first frame (closed: a run killed while compiling leaves a
    file that resumes from the start), again with its first frame, and from then on appended to in
    SWMR write mode, in which a killed run's file stays readable."""

    def __init__(self, path: str | Path, *, reference_position: np.ndarray, clamped: np.ndarray,
                 scene_toml: str, attrs: dict[str, Any]):
        self.path = Path(path)
        self.n_frames = 0
        self.f: h5py.File | None = None  # open from the first frame on
        self._head = dict(reference_position=reference_position, clamped=clamped, scene_toml=scene_toml,
                          attrs=attrs)
        self._new(lambda f: None)

    def _new(self, fill: Callable[[h5py.File], None]) -> None:
        """The file made anew (the run's head, then what ``fill`` writes) in a temporary file, closed and
        moved over ``path``: the file is whole or not there, whenever the run stops."""
        tmp = _tmp(self.path, "writing")
        with h5py.File(tmp, "w", libver="latest") as f:
            _head(f, **self._head)
            fill(f)
        os.replace(tmp, self.path)

    @classmethod
    def continued(cls, path: str | Path, step: int, frames: int, attrs: dict[str, Any] | None = None) -> "H5MDWriter":
        """The writer of a run resumed at ``step`` (its ``frames``-th frame): the file rewritten
        without what came after that frame (`_rewrite`), then reopened to append, shared with readers
        (SWMR).  ``attrs`` update the stored parameters."""
        path = Path(path)

        def cut(dst: h5py.File) -> None:
            for group in (dst[f"particles/{GROUP}"], dst["observables"]):
                for series in group.values():
                    if isinstance(series, h5py.Group) and "step" in series:
                        _truncate(series, step)
            dst["parameters/pdjax"].attrs.update(attrs or {})
            _slots(dst)

        _rewrite(path, cut)
        w = cls.__new__(cls)
        w.path, w.n_frames, w._head = path, frames, None
        w.f = _reopen(path)
        return w

    def append(self, step: int, time: float, particles: dict[str, np.ndarray], observables: dict[str, Any],
               checkpoint: Checkpoint | None = None) -> None:
        """One frame, and the state to resume from it; the file is readable while the run goes on
        from the first frame's end (SWMR), and every object it will hold exists by then."""

        def write(f: h5py.File) -> None:
            p = f[f"particles/{GROUP}"]
            for name, value in particles.items():
                _series(p, name, value, step, time)
            o = f["observables"]
            for name, value in observables.items():
                _series(o, name, np.asarray(value), step, time)
            if checkpoint is not None:
                _keep(f, checkpoint)
            f.flush()

        if self.f is None:  # the first frame: the file made anew with it, then shared
            self._new(write)
            self.f = _reopen(self.path)
        else:
            write(self.f)
        self.n_frames += 1

    def set_attr(self, key: str, value: Any) -> None:
        """Store a parameter once the run is over (why it stopped): the file is closed and rewritten
        with it (`_rewrite`), since a file shared with readers cannot change its attributes."""
        self.close()
        _rewrite(self.path, lambda dst: dst["parameters/pdjax"].attrs.__setitem__(key, value))

    def close(self) -> None:
        if self.f is not None and self.f.id.valid:
            self.f.close()

    def __enter__(self) -> "H5MDWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _check_readable(path: str | Path) -> None:
    """A clear ValueError for what h5py reports in several lines: a folder, a missing or a non-HDF5 file."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{path}: is a directory, not an output file")
    if not p.exists():
        raise ValueError(f"{path}: no such file")
    if not h5py.is_hdf5(p):
        raise ValueError(f"{path}: is not an HDF5 file (pdjax writes its runs as H5MD, .h5)")


def _truncate(series: h5py.Group, step: int) -> None:
    """``series`` without its entries after ``step`` (and without a last entry only partly written)."""
    n = min(series[k].shape[0] for k in ("step", "time", "value"))
    later = np.flatnonzero(series["step"][:n] > step)
    keep = int(later[0]) if len(later) else n
    for k in ("step", "time", "value"):
        series[k].resize(keep, axis=0)


_SIGNATURE = b"\x89HDF\r\n\x1a\n"
# the parameters a frame's metrics and pictures need (`pdjax.metrics.of_frame`, `pdjax.plot`)
FRAME_PARAMETERS = ("spacing", "thickness", "axis")
_MAX_OBSERVABLES = 1000  # a run has about a dozen: a damaged group is not read for ever


def _stored_eof(head: bytes) -> int | None:
    """The file length an HDF5 superblock at the file's start records (versions 0 to 3), or None."""
    if len(head) < 16 or head[:8] != _SIGNATURE:
        return None
    version = head[8]
    if version in (2, 3):
        size, at = head[9], 12 + 2 * head[9]
    elif version in (0, 1):
        size, at = head[13], 24 + 4 * version + 2 * head[13]
    else:
        return None
    if size not in (4, 8) or len(head) < at + size:
        return None
    eof = int.from_bytes(head[at:at + size], "little")
    return None if eof == (1 << 8 * size) - 1 else eof  # all ones: undefined


def _check_whole(path: str | Path) -> None:
    """A ValueError for a file shorter than its HDF5 superblock says: HDF5 checks that only outside
    SWMR mode, and reading such a file in SWMR mode can loop for ever."""
    for _ in range(5):  # a writer extends the file and then records it: a moment's mismatch is looked at again
        with open(path, "rb") as fh:
            eof = _stored_eof(fh.read(64))
            size = os.fstat(fh.fileno()).st_size
        if eof is None or size >= eof:
            return
        sleep(0.02)
    raise ValueError(f"{path}: is truncated: it holds {size} of the {eof} bytes its HDF5 header records (a copy "
                     "or download cut short, or a full disk); copy it again or rerun its scene")


def _open_error(path: str | Path, e: OSError) -> str:
    text = str(e)
    if "lock" in text:
        return (f"{path}: is open for writing and not shared yet: a run shares its file from its first frame "
                "on (before that it compiles); try again in a moment")
    if "SWMR writing" in text or "already open for write" in text:
        return (f"{path}: HDF5 marks it as open for writing by a program that does not share it (no SWMR), and "
                "pdjax cannot read it: if no program writes it now, `h5clear -s` (HDF5's tools) clears the mark; "
                "else wait for that program to finish")
    why = text.split("(")[-1].rstrip(")")  # HDF5's reason, without its "Unable to synchronously open file"
    return f"{path}: HDF5 cannot open it: it is damaged ({why}); copy it again or rerun its scene"


def open_file(path: str | Path) -> h5py.File:
    """``path`` opened for reading, also while its run is still writing it (SWMR).  ValueError, with
    one line that says what the file is and what to do, for what pdjax cannot read."""
    _check_readable(path)
    _check_whole(path)
    try:
        return h5py.File(path, "r", swmr=True)
    except OSError as e:
        raise ValueError(_open_error(path, e)) from None


def particles_group(f: h5py.File, path: str | Path) -> h5py.Group:
    """The particle group of a pdjax output file; ValueError for an HDF5 file of another program."""
    if "parameters/pdjax" not in f or f"particles/{GROUP}" not in f:
        raise ValueError(f"{path}: is an HDF5 file but not a pdjax output file (no /particles/{GROUP} and "
                         "/parameters/pdjax); give a file that pdjax run wrote")
    return f[f"particles/{GROUP}"]


def _parameters(f: h5py.File, path: str | Path, need: tuple[str, ...]) -> dict[str, Any]:
    params = dict(f["parameters/pdjax"].attrs)
    missing = [k for k in need if k not in params]
    if missing:
        raise ValueError(f"{path}: its /parameters/pdjax lacks {', '.join(repr(k) for k in missing)}: it is not a "
                         "whole pdjax output file (written or edited by another program); rerun its scene")
    return params


def _complete_frames(p: h5py.Group, path: str | Path = "") -> int:
    names = [k for k in ("position", "velocity", "damage") if k in p]
    for k in names:
        for d in ("step", "time", "value"):
            if not isinstance(p[k].get(d), h5py.Dataset):
                raise ValueError(f"{path}: particles/{GROUP}/{k} has no {d!r} dataset: it is not a whole pdjax "
                                 "output file; rerun its scene")
    return min(min(p[k][d].shape[0] for d in ("step", "time", "value")) for k in names)


def _frame_of(p: h5py.Group, step: int) -> str:
    """``frame K`` of the frame at ``step``, as far as the file says."""
    try:
        k = np.flatnonzero(p["position/step"][()] == step)
    except (KeyError, OSError):
        return "frame ?"
    return f"frame {int(k[0])}" if len(k) else "frame ?"


def _latest_state(f: h5py.File, path: str | Path) -> Checkpoint | None:
    """The state /resume/latest names, checked against its SHA-256; None when no frame was kept."""
    r = f["resume"]
    try:
        slot, step = (int(v) for v in r["latest"][()])
        if slot < 0:
            return None
        g = r[_SLOTS[slot]]
        blob, meta = g["state"][()], g["meta"][()]
        stored = g["sha256"][()] if "sha256" in g else None
    except (OSError, KeyError, ValueError, IndexError) as e:
        raise ValueError(f"{path}: its resume state cannot be read ({e}); it is damaged and cannot be resumed: "
                         "rerun its scene") from None
    where = f"step {step}, {_frame_of(f[f'particles/{GROUP}'], step)}"
    # a file written before the checksum was kept (no sha256 beside the state) resumes unchecked, as it did
    if stored is not None and not np.array_equal(stored, digest(blob, meta)):
        raise ValueError(f"{path}: its resume state (the frame at {where}) fails its SHA-256 check: the file was "
                         "damaged on disk, and resuming it would give a wrong run; rerun its scene (pdjax run), "
                         "or resume an undamaged copy")
    try:
        c = unpack(blob, meta)
    except (ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{path}: {e}") from None
    if c.step != step:
        raise ValueError(f"{path}: its resume state is for step {c.step}, its index says {step}")
    return c


def read_checkpoint(path: str | Path) -> tuple[dict[str, Any], Checkpoint | None]:
    """The stored parameters (scene_toml and the run's settings) and the state of the last complete
    frame, or None when the run stopped before its first frame.  ValueError for a file that is not
    a pdjax run, or whose resume state cannot be read or fails its checksum."""
    with open_file(path) as f:
        p = particles_group(f, path)
        params = _parameters(f, path, ("scene_toml",))
        if "resume" not in f:
            if "position" in p and _complete_frames(p, path):
                raise ValueError(f"{path}: holds frames but no resume state (written by a pdjax before resuming "
                                 "existed); run the scene again instead")
            return params, None
        return params, _latest_state(f, path)


def read_frame(path: str | Path, frame: int = -1) -> dict[str, Any]:
    """One frame of a pdjax H5MD file: reference_position, position, velocity, damage, step, time,
    the observables at that frame, the stored parameters (scene_toml, spacing, thickness, axis),
    ``frames`` (how many it has) and ``index`` (this one's, from 0: ``frame`` indexes as Python does).
    Works on the file of a run in progress (its complete frames).  ValueError, one line, for a file
    that is not a whole pdjax output file or that HDF5 cannot read."""
    with open_file(path) as f:
        try:
            return _read_frame(f, path, frame)
        except OSError as e:
            raise ValueError(f"{path}: HDF5 cannot read frame {frame} ({e}); the file is damaged") from None


def _read_frame(f: h5py.File, path: str | Path, frame: int) -> dict[str, Any]:
    p = particles_group(f, path)
    params = _parameters(f, path, FRAME_PARAMETERS)
    n = _complete_frames(p, path) if "position" in p else 0
    if n and ("velocity" not in p or "reference_position" not in p):
        raise ValueError(f"{path}: particles/{GROUP} lacks velocity or reference_position: it is not a whole pdjax "
                         "output file; rerun its scene")
    if n == 0:
        raise ValueError(f"{path}: holds no frame yet")
    if not -n <= frame < n:  # n: frames every particle series has complete
        raise ValueError(f"{path}: frame {frame} does not exist; it has {n} frames (0..{n - 1}, or -1 for the last)")
    k = frame % n
    out: dict[str, Any] = {
        "reference_position": p["reference_position"][()],
        "position": p["position/value"][k],
        "velocity": p["velocity/value"][k],
        "damage": p["damage/value"][k] if "damage" in p else np.zeros(p["position/value"].shape[1]),
        "step": int(p["position/step"][k]),
        "time": float(p["position/time"][k]),
        "frames": n,
        "index": k,
        "parameters": params,
        "observables": {},
    }
    obs = f.get("observables", {})
    for name in islice(obs, _MAX_OBSERVABLES):
        g = obs[name]
        if g["value"].shape[0] > k and g["step"].shape[0] > k and int(g["step"][k]) == out["step"]:
            out["observables"][name] = g["value"][k]
    return out
