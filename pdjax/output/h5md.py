"""H5MD 1.1 output, appended and flushed every frame so an interrupted run leaves a readable file.

Layout: /h5md (version, creator, author, modules/units); /particles/target/{box, position, velocity,
damage} with step/time/value each, plus the time-independent reference_position and clamped, every
time and value dataset with H5MD's ``unit`` attribute in SI (`UNITS`; the box has no edges, as H5MD
has a box whose boundaries are all "none"); /observables/<name>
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
only the frames every particle series holds.  pdjax's readers open a closed file outside SWMR mode,
where HDF5 says at once that a block is damaged (in SWMR mode it retries it for ever), and check what
they read: the stored parameters, the types and shapes of the series against reference_position, and
values no run writes (a damage outside [0, 1], a negative step); each problem is one ValueError line.
"""

from __future__ import annotations

import functools
import os
from contextlib import contextmanager
from itertools import islice
from pathlib import Path
from time import sleep
from typing import Any, Callable, Iterator

import h5py
import numpy as np

from pdjax.output.checkpoint import Checkpoint, digest, pack, unpack
from pdjax.version import __version__

GROUP = "target"
_SLOTS = ("a", "b")
# H5MD's unit strings (unit symbols with integer powers, separated by spaces) of what pdjax writes, SI
# throughout; a dimensionless quantity (damage, counts, flags) has none.  ``pressure`` has none either:
# LAMMPS's thermo press of atom_style peri adds an energy-density sum to a virial (`pdjax.observers`).
UNITS = {"position": "m", "velocity": "m s-1", "reference_position": "m", "kinetic_energy": "J",
         "bond_energy": "J", "contact_energy": "J", "indenter_energy": "J", "total_energy": "J",
         "indenter_work": "J", "indenter_force": "N", "indenter_penetration": "m", "ke_density": "J m-3",
         "virial": "J", "max_speed": "m s-1", "peak_deflection": "m", "deflection_sum": "m",
         "permanent_deflection": "m"}


def _version() -> str:
    return __version__


def _head(f: h5py.File, reference_position: np.ndarray, clamped: np.ndarray, scene_toml: str,
          attrs: dict[str, Any]) -> None:
    """What a run's file holds before its first frame: H5MD's header, the nodes, the scene and settings."""
    h = f.create_group("h5md")
    h.attrs["version"] = np.array([1, 1], dtype=np.int32)
    h.create_group("creator").attrs.update({"name": "pdjax", "version": _version()})
    h.create_group("author").attrs["name"] = "pdjax user"
    units = h.create_group("modules/units")  # H5MD's units module: every unit attribute is an SI one
    units.attrs["version"] = np.array([1, 0], dtype=np.int32)
    units.attrs["system"] = "SI"
    p = f.create_group(f"particles/{GROUP}")
    box = p.create_group("box")
    box.attrs["dimension"] = np.int32(3)
    box.attrs["boundary"] = np.array([b"none"] * 3)
    p.create_dataset("reference_position", data=np.asarray(reference_position, dtype=np.float64))
    p["reference_position"].attrs["unit"] = UNITS["reference_position"]
    p.create_dataset("clamped", data=np.asarray(clamped, dtype=bool))
    par = f.create_group("parameters/pdjax")
    par.attrs["scene_toml"] = scene_toml
    for k, v in attrs.items():
        par.attrs[k] = v
    f.create_group("observables")


def _real(path: str | Path) -> Path:
    """The file ``path`` names, symbolic links followed: a file made anew is moved over it, so that a
    link (run.h5 -> /data/run.h5) stays a link and the file it points to is the one updated."""
    return Path(os.path.realpath(path))


def _tmp(path: Path, why: str) -> Path:
    """The temporary file beside ``path``, named with this process's id so as to clash with no file of
    the user's (a killed run leaves it behind, hidden)."""
    return path.with_name(f".{path.name}.{why}.{os.getpid()}")


def _rewrite(path: Path, edit: Callable[[h5py.File], None]) -> None:
    """``path`` copied to a temporary file, changed there by ``edit``, closed and moved over ``path``
    (over the file it links to, for a symbolic link): a kill at any moment leaves the old file or the
    new one, each closed and readable.  (Opening the file itself to change it would mark it as open
    for writing, unreadable if killed then, and a run that was killed leaves its file marked as open
    for SWMR writing, which only SWMR readers open.)"""
    real = _real(path)
    tmp = _tmp(real, "rewriting")
    with _open_read(real) as src, h5py.File(tmp, "w", libver="latest") as dst:
        dst.attrs.update(src.attrs)
        for name in src:
            src.copy(src[name], dst, name=name)
        edit(dst)
    os.replace(tmp, real)


LOCK_WAIT_S = 10.0  # a reader holds HDF5's lock of a closed file only while it opens it


def _unlocked(open_: Callable[[], h5py.File]) -> h5py.File:
    """``open_()``, tried again while HDF5 finds the file locked by another process opening it at the
    same moment (a `pdjax metrics` as a resume starts: HDF5 refuses at once rather than wait)."""
    waited = 0.0
    while True:
        try:
            return open_()
        except OSError as e:
            if "unable to lock file" not in str(e) or waited >= LOCK_WAIT_S:
                raise
        sleep(0.02)
        waited += 0.02


def _reopen(path: Path) -> h5py.File:
    """``path`` opened to append in SWMR write mode from the start (h5py's File(path, "r+") then
    swmr_mode = True would leave a moment in which a kill marks the file as open for plain writing,
    which no reader opens).  Every object it will hold must exist already."""
    fapl = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
    fapl.set_libver_bounds(h5py.h5f.LIBVER_LATEST, h5py.h5f.LIBVER_LATEST)
    flags = h5py.h5f.ACC_RDWR | h5py.h5f.ACC_SWMR_WRITE
    return _unlocked(lambda: h5py.File(h5py.h5f.open(os.fsencode(path), flags, fapl=fapl)))


def _series(group: h5py.Group, name: str, value: np.ndarray, step: int, time: float) -> None:
    value = np.asarray(value)
    if name not in group:
        g = group.create_group(name)
        g.create_dataset("step", shape=(0,), maxshape=(None,), dtype=np.int64, chunks=(256,))
        g.create_dataset("time", shape=(0,), maxshape=(None,), dtype=np.float64, chunks=(256,))
        chunk = (1,) + value.shape if value.ndim else (256,)
        g.create_dataset("value", shape=(0,) + value.shape, maxshape=(None,) + value.shape,
                         dtype=value.dtype, chunks=chunk)
        g["time"].attrs["unit"] = "s"
        if name in UNITS:
            g["value"].attrs["unit"] = UNITS[name]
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
        moved over ``path`` (over the file it links to, for a symbolic link): the file is whole or not
        there, whenever the run stops."""
        real = _real(self.path)
        tmp = _tmp(real, "writing")
        with h5py.File(tmp, "w", libver="latest") as f:
            _head(f, **self._head)
            fill(f)
        os.replace(tmp, real)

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
    """A clear ValueError for what h5py reports in several lines: an empty name, a folder, a missing or a
    non-HDF5 file.  A file that begins as HDF5 files do but that HDF5 cannot make sense of is left to
    `open_file`, which says that it is damaged."""
    if str(path).strip() == "":
        raise ValueError("the file name is empty (''); give the .h5 file that pdjax run wrote")
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{path}: is a directory, not an output file")
    if not p.exists():
        raise ValueError(f"{path}: no such file")
    if not h5py.is_hdf5(p) and not _signed(p):
        raise ValueError(f"{path}: is not an HDF5 file (pdjax writes its runs as H5MD, .h5)")


def _signed(path: Path) -> bool:
    """``path`` begins with HDF5's signature (h5py.is_hdf5 is False also for an HDF5 file it cannot open);
    never opened unless a regular file (a pipe would wait for a writer for ever)."""
    if not path.is_file():
        return False
    try:
        with open(path, "rb") as fh:
            return fh.read(len(_SIGNATURE)) == _SIGNATURE
    except OSError:
        return False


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
    if "unable to lock" in text.lower():  # not "superblock"
        return (f"{path}: is open for writing and not shared yet: a run shares its file from its first frame "
                "on (before that it compiles); try again in a moment")
    if "SWMR writing" in text or "already open for write" in text:
        return (f"{path}: HDF5 marks it as open for writing by a program that does not share it (no SWMR), and "
                "pdjax cannot read it: if no program writes it now, `h5clear -s` (HDF5's tools) clears the mark; "
                "else wait for that program to finish")
    why = text.split("(")[-1].rstrip(")")  # HDF5's reason, without its "Unable to synchronously open file"
    return f"{path}: HDF5 cannot open it: it is damaged ({why}); copy it again or rerun its scene"


# A SWMR reader retries a metadata block whose checksum fails, as a writer may be changing it, sleeping
# twice as long each time: HDF5's default of 100 tries sleeps 2^100 ns on a damaged file, for ever.  25
# tries wait 2^25 ns (0.03 s) at most, far longer than a writer takes to write one block.
_SWMR_READ_ATTEMPTS = 25


@functools.lru_cache(maxsize=1)
def _read_attempts_setter() -> Callable[[int, int], int] | None:
    """HDF5's H5Pset_metadata_read_attempts (which h5py does not offer) from the very library h5py
    loaded, or None where that library cannot be found (then HDF5's default holds)."""
    import ctypes

    try:
        with open("/proc/self/maps") as fh:
            libs = {ln.split()[-1] for ln in fh if "/libhdf5" in ln and "libhdf5_hl" not in ln}
    except OSError:
        return None
    libs = {lib for lib in libs if ".so" in lib and os.path.isfile(lib)}
    if len(libs) != 1:  # none, or several copies: the one h5py uses is not known
        return None
    try:
        fn = ctypes.CDLL(libs.pop()).H5Pset_metadata_read_attempts
    except (OSError, AttributeError):
        return None
    fn.argtypes, fn.restype = (ctypes.c_int64, ctypes.c_uint), ctypes.c_int
    return fn


def _open_swmr(path: str | Path) -> h5py.File:
    """``path`` opened for reading in SWMR mode, as a file a run is writing, with a bound on the retries
    of a damaged block (`_SWMR_READ_ATTEMPTS`)."""
    fapl = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
    setter = _read_attempts_setter()
    if setter is not None:
        setter(fapl.id, _SWMR_READ_ATTEMPTS)
    return h5py.File(h5py.h5f.open(os.fsencode(path), h5py.h5f.ACC_RDONLY | h5py.h5f.ACC_SWMR_READ, fapl=fapl))


def _open_read(path: str | Path) -> h5py.File:
    """``path`` opened for reading: as a closed file when it is one (HDF5 then checks its length and
    says at once when a block is damaged), else in SWMR mode: a run writes it, or a run that was killed
    left it marked as open for SWMR writing."""
    try:
        return _unlocked(lambda: h5py.File(path, "r"))
    except OSError as e:
        if "already open for write" not in str(e):
            raise
    return _unlocked(lambda: _open_swmr(path))


def _reason(e: BaseException) -> str:
    """HDF5's words in ``e`` (a KeyError's str is its key's repr, quoted)."""
    text = str(e.args[0]) if isinstance(e, KeyError) and e.args else str(e)
    return " ".join(text.split()) or type(e).__name__


def _damaged(path: str | Path, e: BaseException) -> str:
    why = _reason(e)
    return (f"{path}: is damaged (truncated or corrupted): HDF5 cannot read it ({why}); copy it again from where "
            "it was made, or rerun its scene")


@contextmanager
def reading(path: str | Path) -> Iterator[None]:
    """What HDF5 raises reading a damaged file (a block whose checksum fails, a link that loops, an
    object it cannot decode: OSError, RuntimeError, KeyError) as a ValueError of one line."""
    try:
        yield
    except (OSError, RuntimeError, KeyError) as e:
        raise ValueError(_damaged(path, e)) from None


def open_file(path: str | Path) -> h5py.File:
    """``path`` opened for reading, also while its run is still writing it (SWMR).  ValueError, with
    one line that says what the file is and what to do, for what pdjax cannot read."""
    _check_readable(path)
    _check_whole(path)
    try:
        return _open_read(path)
    except OSError as e:
        raise ValueError(_open_error(path, e)) from None
    except RuntimeError as e:  # a superblock HDF5 cannot decode
        raise ValueError(_damaged(path, e)) from None


def _child(g: h5py.Group, name: str) -> Any:
    """``g[name]``, or None where ``g`` has no such object (h5py's ``get`` is None also for an object
    that is there but damaged, which is to be said)."""
    return g[name] if name in g else None


def particles_group(f: h5py.File, path: str | Path) -> h5py.Group:
    """The particle group of a pdjax output file; ValueError for an HDF5 file of another program."""
    try:
        ok = all(isinstance(_child(f, k), h5py.Group) for k in ("parameters/pdjax", f"particles/{GROUP}"))
    except (OSError, RuntimeError, KeyError) as e:
        if "traversal" not in str(e):  # a block HDF5 cannot read, not a link that loops
            raise ValueError(_damaged(path, e)) from None
        raise ValueError(f"{path}: is not a pdjax output file that HDF5 can read: its /particles/{GROUP} or "
                         f"/parameters/pdjax cannot be opened ({_reason(e)}); give a file that pdjax run "
                         "wrote") from None
    if not ok:
        raise ValueError(f"{path}: is an HDF5 file but not a pdjax output file (no /particles/{GROUP} and "
                         "/parameters/pdjax); give a file that pdjax run wrote")
    return f[f"particles/{GROUP}"]


def _shown(v: Any) -> str:
    """An attribute's value as the message shows it: short, on one line."""
    if isinstance(v, np.generic):
        v = v.item()
    text = np.array2string(v, threshold=4) if isinstance(v, np.ndarray) else repr(v)
    text = " ".join(text.split())
    return text if len(text) <= 60 else text[:50] + "..."


_MAX_LENGTH = 1e6  # m: no lattice spacing or plate thickness is a thousand kilometres


def _real_scalar(v: Any, kinds: str) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_)) \
        and np.asarray(v).dtype.kind in kinds


def _checked_parameter(path: str | Path, name: str, v: Any) -> Any:
    """Stored parameter ``name`` (spacing, thickness: a length; axis: 0, 1 or 2) as a Python number;
    ValueError naming it, its value and what it may be."""
    if name == "axis":
        if _real_scalar(v, "iu") and 0 <= v <= 2:
            return int(v)
        allowed = "the impact axis as an integer, 0, 1 or 2 (x, y, z)"
    else:
        if _real_scalar(v, "iuf") and 0 < v < _MAX_LENGTH:
            return float(v)
        allowed = f"a length in metres, a number > 0 and below {_MAX_LENGTH:g}"
    raise ValueError(f"{path}: its /parameters/pdjax attribute {name!r} = {_shown(v)}: must be {allowed}; the file "
                     "was written or edited by another program: rerun its scene")


def parameters(f: h5py.File, path: str | Path, need: tuple[str, ...],
               check: tuple[str, ...] = FRAME_PARAMETERS) -> dict[str, Any]:
    """The attributes of /parameters/pdjax, which must hold ``need``; those of ``check`` that it holds
    checked (`_checked_parameter`)."""
    params = dict(f["parameters/pdjax"].attrs)
    missing = [k for k in need if k not in params]
    if missing:
        raise ValueError(f"{path}: its /parameters/pdjax lacks {', '.join(repr(k) for k in missing)}: it is not a "
                         "whole pdjax output file (written or edited by another program); rerun its scene")
    for k in check:
        if k in params:
            params[k] = _checked_parameter(path, k, params[k])
    return params


def _described(d: h5py.Dataset) -> str:
    return f"{d.dtype} of shape {list(d.shape)}"


def series_problem(g: Any, value_kinds: str = "biuf") -> str | None:
    """What keeps ``g`` from being a series as pdjax writes one (a group of datasets step [frames]
    integers, time [frames] reals and value [frames, ...] numbers of ``value_kinds``), or None."""
    if not isinstance(g, h5py.Group):
        return "is not a series (a group of step, time and value datasets)"
    values = "floating-point numbers" if value_kinds == "f" else "numbers"
    for d, kinds, what in (("step", "iu", "integers"), ("time", "f", "floating-point numbers"),
                           ("value", value_kinds, values)):
        ds = _child(g, d)
        if not isinstance(ds, h5py.Dataset):
            return f"has no {d!r} dataset"
        if ds.ndim == 0 or (d != "value" and ds.ndim != 1) or ds.dtype.kind not in kinds:
            return f"has a {d!r} dataset of {_described(ds)}, not {what} with one entry a frame"
    return None


_SERIES = {"position": (3,), "velocity": (3,), "damage": ()}  # a frame's value: its shape after the nodes


def _nodes(p: h5py.Group, path: str | Path) -> int:
    """How many nodes particles/target/reference_position holds, checked to be real numbers [N, 3]."""
    d = _child(p, "reference_position")
    where = f"particles/{GROUP}/reference_position"
    if not isinstance(d, h5py.Dataset):
        raise ValueError(f"{path}: {where} is not a dataset: it is not a whole pdjax output file; rerun its scene")
    if d.dtype.kind != "f" or d.ndim != 2 or d.shape[1] != 3 or d.shape[0] == 0:
        raise ValueError(f"{path}: {where} is {_described(d)}; it must be the nodes' initial positions, real numbers "
                         "of shape [nodes, 3]: the file was written or edited by another program; rerun its scene")
    return d.shape[0]


def _check_series(p: h5py.Group, name: str, nodes: int, path: str | Path) -> None:
    """particles/target/``name`` as pdjax writes it: a series whose values are real numbers
    [frames, nodes(, 3)], ``nodes`` as reference_position has."""
    where = f"particles/{GROUP}/{name}"
    why = series_problem(p[name], "f")
    if why is not None:
        raise ValueError(f"{path}: {where} {why}: it is not a whole pdjax output file; rerun its scene")
    v = p[name]["value"]
    shape = (nodes,) + _SERIES[name]
    if tuple(v.shape[1:]) != shape:
        raise ValueError(f"{path}: {where}/value is {_described(v)}, {v.shape[1] if v.ndim > 1 else 'no'} nodes a "
                         f"frame; it must be of shape [frames, {', '.join(map(str, shape))}], {nodes} nodes as "
                         f"particles/{GROUP}/reference_position has: the file was written or edited by another "
                         "program; rerun its scene")


def complete_frames(p: h5py.Group, path: str | Path = "") -> int:
    """How many frames every particle series holds whole (0 without positions), each series checked to
    be as pdjax writes it (`_check_series`)."""
    if "position" not in p:
        return 0
    if "velocity" not in p or "reference_position" not in p:
        raise ValueError(f"{path}: particles/{GROUP} lacks velocity or reference_position: it is not a whole pdjax "
                         "output file; rerun its scene")
    nodes = _nodes(p, path)
    names = [k for k in _SERIES if k in p]
    for k in names:
        _check_series(p, k, nodes, path)
    return min(min(p[k][d].shape[0] for d in ("step", "time", "value")) for k in names)


def _check_reference(p: h5py.Group, path: str | Path) -> np.ndarray:
    """particles/target/reference_position, which must be finite (a run's nodes start somewhere)."""
    x0 = p["reference_position"][()]
    bad = ~np.isfinite(x0).all(axis=1)
    if bad.any():
        raise ValueError(f"{path}: particles/{GROUP}/reference_position holds NaN or infinite coordinates for "
                         f"{int(bad.sum())} of {len(x0)} nodes (the first: node {int(np.argmax(bad))}); every "
                         "node starts at a finite position: the file is damaged or was edited; rerun its scene")
    return x0


def _frame_of(p: h5py.Group, step: int) -> str:
    """``frame K`` of the frame at ``step``, as far as the file says."""
    try:
        k = np.flatnonzero(p["position/step"][()] == step)
    except (KeyError, OSError, RuntimeError):
        return "frame ?"
    return f"frame {int(k[0])}" if len(k) else "frame ?"


def _latest(r: Any, path: str | Path) -> tuple[int, int]:
    """(slot, step) of /resume/latest, the slot 0 or 1, or -1 when no state was kept yet."""
    d = _child(r, "latest") if isinstance(r, h5py.Group) else None
    if not isinstance(d, h5py.Dataset) or d.dtype.kind not in "iu" or d.shape != (2,):
        what = _described(d) if isinstance(d, h5py.Dataset) else "missing"
        raise ValueError(f"{path}: its resume state cannot be read: /resume/latest is {what}, not the two integers "
                         "slot and step; it is damaged and cannot be resumed: rerun its scene")
    slot, step = (int(v) for v in d[()])
    if slot not in (-1, 0, 1):
        raise ValueError(f"{path}: its resume state cannot be read: /resume/latest names slot {slot}, and a file "
                         "has the slots 0 and 1 (-1: none kept yet); it is damaged and cannot be resumed: rerun "
                         "its scene")
    return slot, step


def _latest_state(f: h5py.File, path: str | Path) -> Checkpoint | None:
    """The state /resume/latest names, checked against its SHA-256; None when no frame was kept."""
    r = f["resume"]
    slot, step = _latest(r, path)
    if slot < 0:
        return None
    try:
        g = r[_SLOTS[slot]]
        blob, meta = g["state"][()], g["meta"][()]
        stored = g["sha256"][()] if "sha256" in g else None
    except (OSError, KeyError, ValueError, IndexError, TypeError, AttributeError) as e:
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


def _check_resumable(p: h5py.Group, path: str | Path, c: Checkpoint, frames: int) -> None:
    """The frames of the file go up to the resume state's: the resumed run keeps them up to its step."""
    steps = p["position/step"][:frames]
    if not np.any(steps == c.step):
        have = f"steps {int(steps[0])} to {int(steps[-1])}" if len(steps) else "no whole frame"
        raise ValueError(f"{path}: its resume state is for step {c.step}, but particles/{GROUP} has no whole frame "
                         f"at that step ({have}): the file is damaged or was edited and cannot be resumed; rerun "
                         "its scene")
    _check_reference(p, path)


def read_checkpoint(path: str | Path) -> tuple[dict[str, Any], Checkpoint | None]:
    """The stored parameters (scene_toml and the run's settings) and the state of the last complete
    frame, or None when the run stopped before its first frame.  ValueError for a file that is not
    a pdjax run, whose frames are not as pdjax writes them, or whose resume state cannot be read or
    fails its checksum."""
    with open_file(path) as f, reading(path):
        p = particles_group(f, path)
        params = parameters(f, path, ("scene_toml",), check=())
        n = complete_frames(p, path)
        c = _latest_state(f, path) if "resume" in f else None
        if c is None:
            if n:
                raise ValueError(f"{path}: holds frames but no resume state (written by a pdjax before resuming "
                                 "existed, or its /resume was damaged); run the scene again instead")
            return params, None
        _check_resumable(p, path, c, n)
        return params, c


def read_deflection_sums(path: str | Path, upto: int) -> list[tuple[int, np.ndarray]]:
    """(step, each node's summed deflection) of the frames up to step ``upto`` from which a later
    read-out's window (`pdjax.deflection.window`) may start: what a resumed run's history needs."""
    from pdjax import deflection

    with open_file(path) as f, reading(path):
        g = _child(particles_group(f, path), "deflection_sum")
        if g is None:
            return []
        steps = np.asarray(g["step"][:], np.int64)
        start = deflection.window(steps[steps <= upto], upto)
        keep = np.nonzero((steps >= start) & (steps <= upto))[0]
        return [(int(steps[k]), np.asarray(g["value"][k], float)) for k in keep]


def read_frame(path: str | Path, frame: int = -1) -> dict[str, Any]:
    """One frame of a pdjax H5MD file: reference_position, position, velocity, damage, step, time,
    the observables at that frame, the stored parameters (scene_toml, spacing, thickness, axis),
    ``frames`` (how many it has) and ``index`` (this one's, from 0: ``frame`` indexes as Python does).
    Works on the file of a run in progress (its complete frames).  ValueError, one line, for a file
    that is not a whole pdjax output file, holds what pdjax never writes (a wrong shape or type, a
    damage outside [0, 1], a negative step) or that HDF5 cannot read."""
    with open_file(path) as f, reading(path):
        return _read_frame(f, path, frame)


def _read_frame(f: h5py.File, path: str | Path, frame: int) -> dict[str, Any]:
    p = particles_group(f, path)
    params = parameters(f, path, FRAME_PARAMETERS)
    n = complete_frames(p, path)
    if n == 0:
        raise ValueError(f"{path}: holds no frame yet")
    if not -n <= frame < n:  # n: frames every particle series has complete
        raise ValueError(f"{path}: frame {frame} does not exist; it has {n} frames (0..{n - 1}, or -1 for the last)")
    k = frame % n
    out: dict[str, Any] = {
        "reference_position": _check_reference(p, path),
        "position": p["position/value"][k],
        "velocity": p["velocity/value"][k],
        "damage": _damage(p, path, k) if "damage" in p else np.zeros(p["position/value"].shape[1]),
        **_when(p, path, k),
        "frames": n,
        "index": k,
        "parameters": params,
    }
    out["observables"] = _observables(f, path, k, out["step"])
    if "peak_deflection" in p and "deflection_sum" in p:
        out.update(_deflection(p, path, k, out["step"], len(out["position"])))
    return out


def _deflection(p: h5py.Group, path: str | Path, k: int, step: int, n: int) -> dict[str, Any]:
    """Frame ``k``'s peak deflection per node and its mean over `pdjax.deflection.window` (from the sums
    at both ends), as `pdjax.metrics.of_frame` takes them."""
    from pdjax import deflection

    peak, sums = p["peak_deflection"], p["deflection_sum"]
    for name, g in (("peak_deflection", peak), ("deflection_sum", sums)):
        if g["value"].shape[0] <= k or g["value"].shape[1:] != (n,) or int(g["step"][k]) != step:
            raise ValueError(f"{path}: particles/{GROUP}/{name} does not hold frame {k} (step {step}) of "
                             f"{n} nodes: the file is damaged or was edited; rerun its scene")
    steps = np.asarray(sums["step"][:k + 1], np.int64)
    start = deflection.window(steps, step)
    total0 = sums["value"][int(np.nonzero(steps == start)[0][-1])] if start in steps else np.zeros(n)
    return {"peak_deflection": peak["value"][k], "deflection_sum": sums["value"][k],
            "deflection_mean": deflection.mean(sums["value"][k], total0, step, start, np.zeros(n)),
            "deflection_window": (start, step)}


def _when(p: h5py.Group, path: str | Path, k: int) -> dict[str, Any]:
    """The step (>= 0) and time (finite, >= 0) of frame ``k``."""
    step, time = int(p["position/step"][k]), float(p["position/time"][k])
    if step < 0:
        raise ValueError(f"{path}: particles/{GROUP}/position/step of frame {k} is {step}: a run counts its steps "
                         "from 0; the file is damaged or was edited: rerun its scene")
    if not (np.isfinite(time) and time >= 0):
        shown = "NaN" if np.isnan(time) else repr(time)
        raise ValueError(f"{path}: particles/{GROUP}/position/time of frame {k} is {shown}: it must be a finite "
                         "time >= 0 (s); the file is damaged or was edited: rerun its scene")
    return {"step": step, "time": time}


_DAMAGE_SLACK = 1e-4  # 1 - kept/total in float32 may come out a rounding below 0 or above 1


def _damage(p: h5py.Group, path: str | Path, k: int) -> np.ndarray:
    """Frame ``k``'s damage, a fraction from 0 to 1 where finite (NaN is left to `pdjax.metrics`, which
    says the run went unstable)."""
    d = p["damage/value"][k]
    wrong = np.isfinite(d) & ((d < -_DAMAGE_SLACK) | (d > 1 + _DAMAGE_SLACK))
    if wrong.any():
        raise ValueError(f"{path}: particles/{GROUP}/damage/value of frame {k} holds {int(wrong.sum())} of {len(d)} "
                         f"values outside [0, 1] (from {float(d[wrong].min()):g} to {float(d[wrong].max()):g}): "
                         "damage is the fraction of a node's bonds broken, from 0 to 1; the file is damaged or was "
                         "edited: rerun its scene")
    return d


def _observables(f: h5py.File, path: str | Path, k: int, step: int) -> dict[str, Any]:
    """The observables of frame ``k`` (at ``step``) that have it; ValueError for a group that is not
    a series (`series_problem`)."""
    out: dict[str, Any] = {}
    obs = _child(f, "observables")
    if obs is None:
        return out
    if not isinstance(obs, h5py.Group):
        raise ValueError(f"{path}: /observables is a dataset, not a group of series: it is not a whole pdjax output "
                         "file; rerun its scene")
    for name in islice(obs, _MAX_OBSERVABLES):
        g = obs[name]
        why = series_problem(g)
        if why is not None:
            raise ValueError(f"{path}: observables/{name if name.isprintable() else repr(name)} {why}: it is not a "
                             "whole pdjax output file; rerun its scene")
        if g["value"].shape[0] > k and g["step"].shape[0] > k and int(g["step"][k]) == step:
            out[name] = g["value"][k]
    return out
