"""H5MD 1.1 output, appended and flushed every frame so an interrupted run leaves a readable file.

Layout: /h5md (version, creator, author); /particles/target/{box, position, velocity, damage} with
step/time/value each, plus the time-independent reference_position and clamped; /observables/<name>
with step/time/value; /parameters/pdjax holds the scene as TOML and the run's settings.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import h5py
import numpy as np

GROUP = "target"


def _version() -> str:
    from pdjax import __version__

    return __version__


class H5MDWriter:
    """Writes one run.  Use as a context manager; call `append` once per output frame."""

    def __init__(self, path: str | Path, *, reference_position: np.ndarray, clamped: np.ndarray,
                 scene_toml: str, attrs: dict[str, Any]):
        self.path = Path(path)
        self.f = h5py.File(self.path, "w")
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

    def append(self, step: int, time: float, particles: dict[str, np.ndarray], observables: dict[str, Any]) -> None:
        p = self.f[f"particles/{GROUP}"]
        for name, value in particles.items():
            self._series(p, name, value, step, time)
        o = self.f["observables"]
        for name, value in observables.items():
            self._series(o, name, np.asarray(value), step, time)
        self.n_frames += 1
        self.f.flush()

    def set_attr(self, key: str, value: Any) -> None:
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


def read_frame(path: str | Path, frame: int = -1) -> dict[str, Any]:
    """One frame of a pdjax H5MD file: reference_position, position, velocity, damage, step, time,
    the observables at that frame, and the stored parameters (scene_toml, spacing, thickness, axis)."""
    _check_readable(path)
    with h5py.File(path, "r") as f:
        p = f[f"particles/{GROUP}"]
        n = p["position/step"].shape[0]
        if n == 0:
            raise ValueError(f"{path}: holds no frame yet")
        if not -n <= frame < n:
            raise ValueError(f"{path}: frame {frame} does not exist; it has {n} frames (0..{n - 1}, or -1 for the last)")
        out: dict[str, Any] = {
            "reference_position": p["reference_position"][()],
            "position": p["position/value"][frame],
            "velocity": p["velocity/value"][frame],
            "damage": p["damage/value"][frame] if "damage" in p else np.zeros(p["position/value"].shape[1]),
            "step": int(p["position/step"][frame]),
            "time": float(p["position/time"][frame]),
            "frames": n,
            "parameters": dict(f["parameters/pdjax"].attrs),
            "observables": {},
        }
        for name, g in f["observables"].items():
            if g["value"].shape[0] == n:
                out["observables"][name] = g["value"][frame]
        return out
