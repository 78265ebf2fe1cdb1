"""H5MD 1.1 output, appended and flushed every frame so an interrupted run leaves a readable file.

Layout: /h5md (version, creator, author); /particles/target/{box, position, velocity, damage} with
step/time/value each, plus the time-independent reference_position and clamped; /observables/<name>
with step/time/value; /parameters/pdjax holds the scene as TOML and the run's settings; /resume the
full state of the last complete frame (`pdjax.output.checkpoint`), in two slots written in turn so
that a run killed while writing one still has the other.

From its first frame on the file is written in HDF5's single-writer/multiple-reader mode: it can be
read while the run goes on (`read_frame`, `pdjax metrics`), by h5py with ``h5py.File(path, "r",
swmr=True)``.  A reader may see a frame whose series are not all written yet; `read_frame` counts
only the frames every particle series holds.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from pdjax.output.checkpoint import Checkpoint, pack, unpack

GROUP = "target"
_SLOTS = ("a", "b")


def _version() -> str:
    from pdjax import __version__

    return __version__


class H5MDWriter:
    """Writes one run.  Use as a context manager; call `append` once per output frame."""

    def __init__(self, path: str | Path, *, reference_position: np.ndarray, clamped: np.ndarray,
                 scene_toml: str, attrs: dict[str, Any]):
        self.path = Path(path)
        self.f = h5py.File(self.path, "w", libver="latest")  # "latest": the format SWMR needs
        f = self.f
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
        self.n_frames = 0
        f.flush()

    def _series(self, group: h5py.Group, name: str, value: np.ndarray, step: int, time: float) -> None:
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

    @classmethod
    def continued(cls, path: str | Path, step: int, frames: int, attrs: dict[str, Any] | None = None) -> "H5MDWriter":
        """The writer of a run resumed at ``step`` (its ``frames``-th frame): the file rewritten
        without what came after that frame, then reopened to append.  Rewritten (to a temporary file
        that replaces it) rather than opened for writing, since a run that was killed leaves its
        file marked as still open for writing, which only SWMR readers ignore.  ``attrs`` update
        the stored parameters; the file is shared with readers (SWMR) from here on."""
        path = Path(path)
        tmp = path.with_name(f".{path.name}.resuming")
        with h5py.File(path, "r", swmr=True) as src, h5py.File(tmp, "w", libver="latest") as dst:
            dst.attrs.update(src.attrs)
            for name in src:
                src.copy(src[name], dst, name=name)
            for group in (dst[f"particles/{GROUP}"], dst["observables"]):
                for series in group.values():
                    if isinstance(series, h5py.Group) and "step" in series:
                        _truncate(series, step)
        os.replace(tmp, path)
        w = cls.__new__(cls)
        w.path, w.n_frames = path, frames
        w.f = h5py.File(path, "r+", libver="latest")
        w.f["parameters/pdjax"].attrs.update(attrs or {})
        if f"particles/{GROUP}/position" in w.f and "resume" in w.f:  # every object exists: readers may come now
            w.f.flush()
            w.f.swmr_mode = True
        return w

    def append(self, step: int, time: float, particles: dict[str, np.ndarray], observables: dict[str, Any],
               checkpoint: Checkpoint | None = None) -> None:
        """One frame, and the state to resume from it; the file is readable while the run goes on
        from the first frame's end (SWMR), and every object it will hold exists by then."""
        p = self.f[f"particles/{GROUP}"]
        for name, value in particles.items():
            self._series(p, name, value, step, time)
        o = self.f["observables"]
        for name, value in observables.items():
            self._series(o, name, np.asarray(value), step, time)
        self.n_frames += 1
        if checkpoint is not None:
            self._keep(checkpoint)
        self.f.flush()
        if not self.f.swmr_mode:
            self.f.swmr_mode = True

    def _keep(self, c: Checkpoint) -> None:
        """Write ``c`` into the slot not named by /resume/latest, flush, then name it: the slot named
        is complete whenever the run stops."""
        blob, meta = pack(c)
        r = self.f.require_group("resume")
        if "latest" not in r:
            for s in _SLOTS:
                g = r.create_group(s)
                g.create_dataset("state", shape=(0,), maxshape=(None,), dtype=np.uint8, chunks=(1 << 16,))
                g.create_dataset("meta", shape=(0,), maxshape=(None,), dtype=np.uint8, chunks=(4096,))
            r.create_dataset("latest", data=np.array([-1, -1], np.int64))  # slot, step
        slot = 1 if int(r["latest"][0]) == 0 else 0
        g = r[_SLOTS[slot]]
        for name, data in (("state", blob), ("meta", meta)):
            g[name].resize(len(data), axis=0)
            g[name][:] = data
        self.f.flush()
        r["latest"][...] = [slot, c.step]

    def set_attr(self, key: str, value: Any) -> None:
        if self.f.swmr_mode:  # attributes are not to change under SWMR: reopen the file plainly
            self.f.close()
            self.f = h5py.File(self.path, "r+", libver="latest")
        self.f["parameters/pdjax"].attrs[key] = value
        self.f.flush()

    def close(self) -> None:
        if self.f.id.valid:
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


def open_file(path: str | Path) -> h5py.File:
    """``path`` opened for reading, also while its run is still writing it (SWMR)."""
    _check_readable(path)
    try:
        return h5py.File(path, "r", swmr=True)
    except OSError as e:
        if "lock" not in str(e):
            raise
        raise ValueError(f"{path}: is open for writing and not shared yet: a run shares its file from its first frame "
                         "on (before that it compiles); try again in a moment") from None


def _complete_frames(p: h5py.Group) -> int:
    names = [k for k in ("position", "velocity", "damage") if k in p]
    return min(min(p[k][d].shape[0] for d in ("step", "time", "value")) for k in names)


def read_checkpoint(path: str | Path) -> tuple[dict[str, Any], Checkpoint | None]:
    """The stored parameters (scene_toml and the run's settings) and the state of the last complete
    frame, or None when the run stopped before its first frame.  ValueError for a file that is not
    a pdjax run, or whose resume state cannot be read."""
    with open_file(path) as f:
        if "parameters/pdjax" not in f or f"particles/{GROUP}" not in f:
            raise ValueError(f"{path}: is not a pdjax output file (no /parameters/pdjax)")
        params = dict(f["parameters/pdjax"].attrs)
        p = f[f"particles/{GROUP}"]
        if "resume" not in f:
            if "position" in p and _complete_frames(p):
                raise ValueError(f"{path}: holds frames but no resume state (written by a pdjax before resuming "
                                 "existed); run the scene again instead")
            return params, None
        r = f["resume"]
        slot, step = (int(v) for v in r["latest"][()])
        if slot < 0:
            return params, None
        g = r[_SLOTS[slot]]
        try:
            c = unpack(g["state"][()], g["meta"][()])
        except (ValueError, KeyError) as e:
            raise ValueError(f"{path}: {e}") from None
        if c.step != step:
            raise ValueError(f"{path}: its resume state is for step {c.step}, its index says {step}")
        return params, c


def read_frame(path: str | Path, frame: int = -1) -> dict[str, Any]:
    """One frame of a pdjax H5MD file: reference_position, position, velocity, damage, step, time,
    the observables at that frame, and the stored parameters (scene_toml, spacing, thickness, axis).
    Works on the file of a run in progress (its complete frames)."""
    with open_file(path) as f:
        p = f[f"particles/{GROUP}"]
        n = _complete_frames(p) if "position" in p else 0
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
            "parameters": dict(f["parameters/pdjax"].attrs),
            "observables": {},
        }
        for name, g in f["observables"].items():
            if g["value"].shape[0] > k and g["step"].shape[0] > k and int(g["step"][k]) == out["step"]:
                out["observables"][name] = g["value"][k]
        return out
