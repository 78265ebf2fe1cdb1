"""Run LAMMPS (PERI package) through its Python module and collect reference data.

This module is the bridge used to validate pdjax against LAMMPS' peridynamics
(``atom_style peri``, ``pair_style peri/pmb`` ...).  LAMMPS is an *optional*
dependency: ``lammps`` is imported lazily inside the functions, so ``pdjax``
imports fine without it, and :func:`lammps_available` tells tests whether they
can run.

Public API
----------
:func:`lammps_available`
    ``True`` when the ``lammps`` module imports *and* an instance with the PERI
    pair style can be created (cached).
:func:`run_lammps`
    Execute an input script, then advance it in segments and sample the state.
:class:`LammpsRun`
    Frozen record of one sampled run.
:func:`strip_final_run`
    Remove the trailing ``run N`` command of a script.
:func:`open_lammps`, :func:`damage_compute_id`
    The instance and the damage compute :func:`run_lammps` uses, for drivers that run LAMMPS their own
    way (`pdjax.validation.deflection`: one continuous run with dumps).

How a run is driven
-------------------
1. The script (minus its final ``run`` command) is executed with
   ``-log none -screen none -nocite``; a ``compute ... damage/atom`` is looked
   up in it (or ``compute pdjax_dmg all damage/atom`` is added), and the thermo
   style is replaced by ``thermo_style custom step time ke pe press vol`` so the
   sampled keywords are always computed (output itself goes nowhere).
2. ``run 0`` performs the full set-up: bonds are built (fix ``PERI_NEIGH``),
   the step-0 forces are computed and thermo is evaluated at step 0.  The
   step-0 state is the first sample.
3. The run then advances with ``run K pre no post no`` segments of
   ``K = sample_every`` steps (the last one may be shorter) and is sampled after
   each segment.

   Caveat: even with ``pre no`` LAMMPS recomputes the forces at the current
   positions at the start of every ``run`` (``setup_minimal``).  For the PMB
   pair style that call re-applies the bond-breaking test and the ``s0``
   update at positions that were already processed.  On ``in.peri.pmb`` this
   is harmless: a 200-step run sampled every step is bit-for-bit identical to a
   single ``run 200`` (positions, velocities and damage; 176 damaged nodes),
   but it is not guaranteed for every model.

Sampled quantities (all per-atom arrays sorted by atom id)
----------------------------------------------------------
* ``x``, ``v``: positions and velocities at the end of the step (after the
  second velocity half-kick).
* ``damage``: the per-atom vector of ``compute damage/atom``
  (``1 - sum of intact partner volumes / initial sum``, no partial-volume factor).
* ``ke``, ``pe``, ``press``, ``volume``, ``time``: thermo keywords read with
  ``lmp.get_thermo(name)`` right after a segment (thermo output is always done
  on the last step of a run, so the values are current).  Their meaning for
  ``atom_style peri`` (``set density`` stores the density as the per-atom
  "mass"):

  - ``ke`` = ``0.5 * sum_i rho_i |v_i|^2`` -- a sum of kinetic energy
    *densities* (J/m^3); multiply by the nodal volume for joules.  It equals
    ``compute ke`` and the numpy sum to round-off.
  - ``pe`` = pair energy only (``fix indent`` energy is not added: its
    ``fix_modify energy`` default is off).
  - ``press`` = ``thermo_press`` (``compute pressure thermo_temp``):
    ``(2*ke + W) / (3*vol)`` with ``W`` the trace of the *pair* virial and
    ``vol`` the shrink-wrapped box volume (reset only on re-neighbouring).
    ``fix indent`` does not contribute (this LAMMPS rejects
    ``fix_modify <indent> virial yes``).  The kinetic term is built from energy
    densities while the virial is tallied with ``fbond * vfrac``, so the value
    is a diagnostic, not a physical pressure.

Bond counts
-----------
LAMMPS exposes no API for the partner lists of fix ``PERI_NEIGH``.  With
``with_bonds=True`` the counts are obtained in a *separate* LAMMPS instance
(so the sampled run is untouched): after ``run 0`` the pairs reported by
``compute property/local patom1 patom2`` (pairs of the pair style's neighbour
list within the pair cut-off, i.e. the horizon) are counted per atom.  The
total is cross-checked against the "total # of bonds" line that fix
``PERI_NEIGH`` writes to the log.  The only possible difference is for a pair at
*exactly* the horizon (fix ``PERI_NEIGH`` uses ``r^2 <= delta^2``,
``property/local`` uses ``r^2 < delta^2``); the cross-check would flag it.

Threads
-------
``threads > 1`` uses the OPENMP package via ``-sf omp -pk omp N``.  It is
checked that OPENMP is installed, that LAMMPS runs with ``N`` threads and that
the pair style received the ``/omp`` suffix; otherwise :class:`LammpsError` is
raised (no silent fallback to serial).

Timing
------
``ms_per_step`` is the wall time of the ``run K pre no post no`` commands only
(not ``run 0``, not sampling), divided by ``run_steps``.  Because every segment
starts with one extra force evaluation (see above), benchmark with
``sample_every == run_steps``.

Shared libraries
----------------
The ``lammps`` wheel links ``libmpi.so.12`` from the ``mpich`` wheel, which
sits in ``<venv>/lib`` and is usually not on the loader path.  Setting
``LD_LIBRARY_PATH`` from inside a running process has no effect, so when
creating an instance fails with "cannot open shared object file", the missing
library is searched for in ``sys.prefix/lib`` (and a few related folders) and
pre-loaded with ``RTLD_GLOBAL`` before retrying.

Only single-process runs are supported (threads, not MPI ranks).
"""

from __future__ import annotations

import ctypes
import dataclasses
import datetime
import functools
import math
import os
import re
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Iterator, Optional, Sequence

import numpy as np
from numpy.typing import NDArray

from pdjax.lammps.script import line_spans, strip_comment

__all__ = [
    "LammpsError",
    "LammpsRun",
    "close_lammps",
    "damage_compute_id",
    "lammps_available",
    "lammps_command",
    "lammps_input",
    "open_lammps",
    "run_lammps",
    "start_script",
    "strip_final_run",
]

#: Command-line arguments that keep LAMMPS quiet.
QUIET_ARGS: tuple[str, ...] = ("-log", "none", "-screen", "none", "-nocite")

#: Thermo style installed by :func:`run_lammps` (output is discarded anyway).
THERMO_STYLE = "thermo_style custom step time ke pe press vol"

#: ID of the damage compute added when the script defines none.
DEFAULT_DAMAGE_ID = "pdjax_dmg"

# Constants of the LAMMPS library interface (lammps.constants); repeated here so
# that this module does not import lammps at import time.
_LMP_STYLE_ATOM = 1
_LMP_STYLE_LOCAL = 2
_LMP_TYPE_VECTOR = 1
_LMP_TYPE_ARRAY = 2


class LammpsError(RuntimeError):
    """LAMMPS could not be started, or a command/run failed."""


@dataclasses.dataclass(frozen=True, eq=False)
class LammpsRun:
    """Sampled LAMMPS run.  ``S`` samples (step 0 first), ``N`` atoms sorted by id.

    Attributes:
        steps: (S,) int64 timestep numbers of the samples.
        time: (S,) simulated time (thermo ``time``, seconds in ``units si``).
        x: (S, N, 3) positions.
        v: (S, N, 3) velocities.
        damage: (S, N) ``compute damage/atom`` values.
        ke: (S,) thermo ``ke`` (sum of kinetic energy densities for peri).
        press: (S,) thermo ``press`` (see the module docstring for its content).
        pe: (S,) thermo ``pe`` (pair energy only).
        volume: (S,) thermo ``vol`` (box volume used in ``press``).
        ids: (N,) int64 atom ids, ascending.
        x0: (N, 3) positions at the first sample (step 0 of the sampled run).
        v0: (N, 3) velocities at the first sample.
        ms_per_step: wall milliseconds per step of the stepping (NaN if no steps).
        threads: OpenMP threads LAMMPS ran with.
        lammps_version: e.g. ``"22 Jul 2025 (20250722)"``.
        dt: timestep size.
        damage_compute: ID of the damage/atom compute that was sampled.
        bond_count: (N,) int64 partners per atom at set-up, or ``None`` unless
            requested with ``with_bonds=True``.
    """

    steps: NDArray[np.int64]
    time: NDArray[np.float64]
    x: NDArray[np.float64]
    v: NDArray[np.float64]
    damage: NDArray[np.float64]
    ke: NDArray[np.float64]
    press: NDArray[np.float64]
    pe: NDArray[np.float64]
    volume: NDArray[np.float64]
    ids: NDArray[np.int64]
    x0: NDArray[np.float64]
    v0: NDArray[np.float64]
    ms_per_step: float
    threads: int
    lammps_version: str
    dt: float
    damage_compute: str
    bond_count: Optional[NDArray[np.int64]] = None

    @property
    def n_atoms(self) -> int:
        """Number of atoms (nodes)."""
        return int(self.ids.shape[0])

    @property
    def n_samples(self) -> int:
        """Number of samples, step 0 included."""
        return int(self.steps.shape[0])


# --------------------------------------------------------------------------
# starting LAMMPS
# --------------------------------------------------------------------------

_MISSING_LIB = re.compile(r"([^\s:'\"]+\.so[\w.]*): cannot open shared object file")


def _library_dirs() -> Iterator[Path]:
    """Folders searched for shared libraries the LAMMPS library cannot find."""
    seen: set[Path] = set()
    candidates: list[Path] = [Path(sys.prefix) / "lib", Path(sys.exec_prefix) / "lib"]
    try:
        import lammps as _lmp_pkg  # noqa: PLC0415 - lazy by design

        pkg = Path(_lmp_pkg.__file__).resolve().parent
        candidates += [pkg, pkg.parent / "lammps.libs", pkg.parents[2]]
    except Exception:  # pragma: no cover - only used after lammps imported
        pass
    for entry in os.environ.get("LD_LIBRARY_PATH", "").split(os.pathsep):
        if entry:
            candidates.append(Path(entry))
    for cand in candidates:
        if cand not in seen and cand.is_dir():
            seen.add(cand)
            yield cand


def _preload(libname: str) -> bool:
    """Load ``libname`` globally from one of :func:`_library_dirs`; True on success."""
    for folder in _library_dirs():
        path = folder / libname
        if path.exists():
            try:
                ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)
            except OSError:
                continue
            return True
    return False


def _open_lammps(cmdargs: Sequence[str]) -> Any:
    """Create a ``lammps.lammps`` instance, pre-loading missing shared libraries."""
    try:
        from lammps import lammps  # noqa: PLC0415 - optional dependency
    except ImportError as exc:
        raise LammpsError(f"the lammps Python module is not importable: {exc}") from exc
    tried: set[str] = set()
    while True:
        try:
            return lammps(cmdargs=list(cmdargs))
        except OSError as exc:
            match = _MISSING_LIB.search(str(exc))
            if match is None or match.group(1) in tried or not _preload(match.group(1)):
                raise LammpsError(
                    f"cannot load the LAMMPS shared library ({exc}); "
                    f"try export LD_LIBRARY_PATH={Path(sys.prefix) / 'lib'}"
                ) from exc
            tried.add(match.group(1))
        except Exception as exc:  # LAMMPS raises plain Exception on errors
            raise LammpsError(f"cannot create a LAMMPS instance: {exc}") from exc


def close_lammps(lmp: Any) -> None:
    """Close an instance, never raising (MPI is left initialised for reuse)."""
    try:
        lmp.close()
    except Exception:
        pass


def lammps_command(lmp: Any, cmd: str) -> None:
    """One LAMMPS command; its failure (LAMMPS raises plain Exception) as a `LammpsError` naming it."""
    try:
        lmp.command(cmd)
    except Exception as exc:
        raise LammpsError(f"LAMMPS command {cmd!r} failed: {exc}") from exc


def lammps_input(lmp: Any, text: str) -> None:
    """A block of LAMMPS input; its failure as a `LammpsError`."""
    try:
        lmp.commands_string(text)
    except Exception as exc:
        raise LammpsError(f"LAMMPS input failed: {exc}") from exc


def start_script(lmp: Any, script: str, threads: int) -> str:
    """Execute ``script`` without its final ``run``, add a damage/atom compute when it leaves none, and
    check that ``-sf omp`` applied when ``threads > 1`` (no silent serial run); the damage compute's ID."""
    body = strip_final_run(script)
    lammps_input(lmp, body)
    damage_id = _damage_compute(body)
    if damage_id is None:
        damage_id = DEFAULT_DAMAGE_ID
        lammps_command(lmp, f"compute {damage_id} all damage/atom")
    if threads > 1:
        style = str(lmp.extract_global("pair_style"))
        if not style.endswith("/omp"):
            raise LammpsError(f"-sf omp did not apply to pair style {style!r}")
    return damage_id


_PROBE = """\
units si
atom_style peri
atom_modify map array
lattice sc 1.0
region pdjax_probe block 0 1 0 1 0 1
create_box 1 pdjax_probe
pair_style peri/pmb
"""


@functools.lru_cache(maxsize=None)
def lammps_available() -> bool:
    """Whether LAMMPS with the PERI package can be used from this process.

    True when ``lammps`` imports, an instance can be created (after pre-loading
    a missing ``libmpi`` if needed) and ``atom_style peri`` /
    ``pair_style peri/pmb`` / ``compute damage/atom`` are accepted.  Any failure
    gives False.  The result is cached for the process.
    """
    try:
        import lammps  # noqa: F401, PLC0415
    except Exception:
        return False
    try:
        lmp = _open_lammps(QUIET_ARGS)
    except Exception:
        return False
    try:
        if not (lmp.has_style("pair", "peri/pmb") and lmp.has_style("compute", "damage/atom")):
            return False
        lmp.commands_string(_PROBE)
        return True
    except Exception:
        return False
    finally:
        close_lammps(lmp)


# --------------------------------------------------------------------------
# script handling
# --------------------------------------------------------------------------


def _logical_commands(script: str) -> list[tuple[int, int, str]]:
    """(first line, last line, command text) of each command, parsed as pdjax's reader parses a script."""
    out = []
    for first, last, text in line_spans(script):
        text = strip_comment(text).strip()
        if text:
            out.append((first, last, text))
    return out


def strip_final_run(script: str) -> str:
    """Return ``script`` without its last command if that command is ``run ...``."""
    cmds = _logical_commands(script)
    if not cmds or cmds[-1][2].split()[0] != "run":
        return script
    start, stop, _ = cmds[-1]
    lines = script.splitlines()
    return "\n".join(lines[:start] + lines[stop + 1 :]) + "\n"


def _damage_compute(script: str) -> Optional[str]:
    """ID of the last ``compute ID group damage/atom`` still defined, else None."""
    found: Optional[str] = None
    for _, _, text in _logical_commands(script):
        words = text.split()
        if len(words) >= 4 and words[0] == "compute" and words[3] == "damage/atom":
            found = words[1]
        elif len(words) >= 2 and words[0] == "uncompute" and words[1] == found:
            found = None
    return found


# --------------------------------------------------------------------------
# sampling
# --------------------------------------------------------------------------


def damage_compute_id(script: str) -> Optional[str]:
    """ID of the ``compute ID group damage/atom`` a script leaves defined (the last one), else None."""
    return _damage_compute(script)


def open_lammps(threads: int = 1) -> Any:
    """A quiet LAMMPS instance (:data:`QUIET_ARGS`) as :func:`run_lammps` opens it: ``threads > 1`` adds
    ``-sf omp -pk omp threads``, checked as in the module docstring.  The caller closes it."""
    cmdargs = list(QUIET_ARGS)
    if threads > 1:
        cmdargs += ["-sf", "omp", "-pk", "omp", str(threads)]
    lmp = _open_lammps(cmdargs)
    if threads > 1:
        try:
            _check_openmp(lmp, threads)
        except LammpsError:
            close_lammps(lmp)
            raise
    return lmp


def _version_string(lmp: Any) -> str:
    num = int(lmp.version())
    try:
        date = datetime.datetime.strptime(str(num), "%Y%m%d")
        return f"{date.day} {date:%b %Y} ({num})"
    except ValueError:
        return str(num)


def _sorted_ids(lmp: Any) -> tuple[NDArray[np.int64], NDArray[np.intp], int]:
    nlocal = int(lmp.extract_setting("nlocal"))
    natoms = int(lmp.get_natoms())
    if nlocal != natoms:
        raise LammpsError(
            f"{nlocal} local atoms but {natoms} in total: lost atoms or several MPI "
            "ranks, which run_lammps does not support"
        )
    ids = np.array(lmp.numpy.extract_atom("id")[:nlocal], dtype=np.int64)
    order = np.argsort(ids, kind="stable")
    return ids[order], order, nlocal


def _sample(lmp: Any, damage_id: str) -> dict[str, Any]:
    ids, order, n = _sorted_ids(lmp)
    x = np.array(lmp.numpy.extract_atom("x")[:n], dtype=np.float64)[order]
    v = np.array(lmp.numpy.extract_atom("v")[:n], dtype=np.float64)[order]
    dmg = lmp.numpy.extract_compute(damage_id, _LMP_STYLE_ATOM, _LMP_TYPE_VECTOR)
    if dmg is None:
        raise LammpsError(f"cannot extract per-atom compute {damage_id!r}")
    dmg = np.array(dmg[:n], dtype=np.float64)[order]
    step = int(lmp.extract_global("ntimestep"))
    if int(lmp.last_thermo_step) != step:
        raise LammpsError(f"thermo not evaluated on step {step}")
    thermo = {k: float(lmp.get_thermo(k)) for k in ("time", "ke", "pe", "press", "vol")}
    return {"ids": ids, "step": step, "x": x, "v": v, "damage": dmg, **thermo}


def _check_openmp(lmp: Any, threads: int) -> None:
    if not lmp.has_package("OPENMP"):
        raise LammpsError(f"threads={threads} needs the LAMMPS OPENMP package, not installed")
    got = int(lmp.extract_setting("nthreads"))
    if got != threads:
        raise LammpsError(f"asked for {threads} OpenMP threads, LAMMPS uses {got}")


def _bond_counts(body: str, cmdargs: Sequence[str]) -> NDArray[np.int64]:
    """Partners per atom (sorted by id) at set-up, from a separate instance."""
    with tempfile.TemporaryDirectory(prefix="pdjax_lmp_") as tmp:
        log = Path(tmp) / "log.lammps"
        args = list(cmdargs)
        args[args.index("-log") + 1] = str(log)
        lmp = _open_lammps(args)
        try:
            lammps_input(lmp, body)
            lammps_command(lmp, "compute pdjax_bond_pairs all property/local patom1 patom2")
            lammps_command(lmp, "run 0 post no")
            ids, _, _ = _sorted_ids(lmp)
            pairs = lmp.numpy.extract_compute("pdjax_bond_pairs", _LMP_STYLE_LOCAL, _LMP_TYPE_ARRAY)
            pairs = np.zeros((0, 2)) if pairs is None else np.array(pairs, dtype=np.float64)
        finally:
            close_lammps(lmp)
        text = log.read_text(errors="replace") if log.exists() else ""
    idx = np.searchsorted(ids, np.rint(pairs).astype(np.int64).ravel())
    counts = np.bincount(idx, minlength=ids.shape[0]).astype(np.int64)
    totals = re.findall(r"total # of bonds = (\d+)", text)
    if totals and int(totals[-1]) != int(counts.sum()):
        raise LammpsError(
            f"bond count mismatch: fix PERI_NEIGH reports {totals[-1]} bond ends, "
            f"property/local gives {int(counts.sum())} (a pair exactly at the horizon?)"
        )
    return counts


def run_lammps(
    script: str,
    *,
    run_steps: int,
    sample_every: int,
    threads: int = 1,
    with_bonds: bool = False,
) -> LammpsRun:
    """Run a LAMMPS PERI input and sample it every ``sample_every`` steps.

    Args:
        script: text of a LAMMPS input without its final ``run`` command (a
            trailing ``run N`` is stripped, so e.g. ``in.peri.pmb`` can be
            passed as is).
        run_steps: number of steps to advance after the step-0 set-up.
        sample_every: steps per segment; samples are taken at step 0, after
            every segment, and at the end (the last segment may be shorter).
        threads: OpenMP threads (> 1 uses ``-sf omp -pk omp threads``).
        with_bonds: also return per-atom bond counts (see module docstring).

    Returns:
        A :class:`LammpsRun`.

    Raises:
        LammpsError: LAMMPS cannot be started or a command fails.
        ValueError: invalid arguments.
    """
    if run_steps < 0:
        raise ValueError("run_steps must be >= 0")
    if sample_every < 1:
        raise ValueError("sample_every must be >= 1")
    if threads < 1:
        raise ValueError("threads must be >= 1")

    lmp = open_lammps(threads)
    try:
        damage_id = start_script(lmp, script, threads)
        lammps_command(lmp, THERMO_STYLE)
        dt = float(lmp.extract_global("dt"))
        samples, elapsed = _sampled_run(lmp, damage_id, run_steps, sample_every)
        version = _version_string(lmp)
        nthreads = int(lmp.extract_setting("nthreads"))
    finally:
        close_lammps(lmp)

    ids = samples[0]["ids"]
    if any(not np.array_equal(s["ids"], ids) for s in samples[1:]):
        raise LammpsError("the set of atom ids changed during the run")
    bond_count = _bond_counts(strip_final_run(script), QUIET_ARGS) if with_bonds else None

    def stack(key: str, dtype: Any = np.float64) -> NDArray[Any]:
        return np.stack([np.asarray(s[key], dtype=dtype) for s in samples])

    x, v = stack("x"), stack("v")
    return LammpsRun(steps=stack("step", np.int64), time=stack("time"), x=x, v=v, damage=stack("damage"),
                     ke=stack("ke"), press=stack("press"), pe=stack("pe"), volume=stack("vol"), ids=ids,
                     x0=x[0].copy(), v0=v[0].copy(),
                     ms_per_step=(elapsed / run_steps * 1e3) if run_steps else math.nan, threads=nthreads,
                     lammps_version=version, dt=dt, damage_compute=damage_id, bond_count=bond_count)


def _sampled_run(lmp: Any, damage_id: str, run_steps: int, sample_every: int) -> tuple[list[dict], float]:
    """The set-up (``run 0``: bonds, step-0 forces, thermo) and ``run K pre no post no`` segments, sampled
    at step 0 and after each: (samples, seconds spent stepping)."""
    lammps_command(lmp, "run 0")
    samples = [_sample(lmp, damage_id)]
    elapsed, done = 0.0, 0
    while done < run_steps:
        k = min(sample_every, run_steps - done)
        t0 = time.perf_counter()
        lammps_command(lmp, f"run {k} pre no post no")
        elapsed += time.perf_counter() - t0
        done += k
        samples.append(_sample(lmp, damage_id))
    return samples, elapsed
