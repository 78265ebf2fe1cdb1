"""The peak and permanent back-face deflections of a LAMMPS run, computed exactly as pdjax computes them.

pdjax follows every node's deflection d = -(y - y0) at every step (`pdjax.deflection`) and reads the
peak and permanent deflections off it (`pdjax.metrics`).  LAMMPS keeps no such history, so
:func:`lammps_deflections` has it write one: a dump of the impact-axis coordinate of the bottom-layer
nodes at every step, and a dump of every node (positions and damage) at step 0 and the last step.  From
those it computes, with the same functions pdjax uses, the back-face deflection of the last step, the
peak deflection (each node's running maximum of d over steps 0..k) and the permanent deflection (each
node's mean of d over steps start+1..k, ``start`` = :func:`pdjax.deflection.window` of the frame steps
0, ``frames_every``, ...), both the largest among the bottom-layer nodes the last step retains.

The steps are ONE ``run N``: LAMMPS's set-up at the start of every ``run`` (``pre no`` included)
re-applies PMB's bond-breaking test and its ``s0`` update, which changes the trajectory when alpha > 0,
so the segmented sampling of :func:`pdjax.validation.lammps_run.run_lammps` would not give the plain run's history.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from pdjax import deflection, metrics
from pdjax.validation.lammps_run import (
    LammpsError,
    close_lammps,
    lammps_available,
    lammps_command,
    open_lammps,
    start_script,
)

# LAMMPS's OpenMP threads busy-wait by default, which slows a 2-thread run on a loaded 2-core machine
# several times (pdjax.validation.compare sets the same); only effective before libgomp is loaded.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__all__ = ["lammps_deflections", "bottom_layer", "read_dump"]

# IDs of the group and dumps this module adds to a script.
_GROUP, _DUMP_BOTTOM, _DUMP_ALL = "pdjax_bottom", "pdjax_bottom_dump", "pdjax_all_dump"


def bottom_layer(x0: NDArray[np.float64], spacing: float, axis: int) -> NDArray[np.bool_]:
    """The bottom lattice layer along ``axis``, by `pdjax.metrics`'s rule: x0[:, axis] <= min + a / 2."""
    return x0[:, axis] <= x0[:, axis].min() + 0.5 * spacing


def _id_ranges(ids: Sequence[int]) -> str:
    """Sorted atom ids as the ``group ID id`` arguments, runs of consecutive ids as ``lo:hi`` (shorter)."""
    ids = np.sort(np.asarray(ids, np.int64))
    cut = np.nonzero(np.diff(ids) != 1)[0] + 1
    runs = np.split(ids, cut)
    return " ".join(f"{r[0]}" if len(r) == 1 else f"{r[0]}:{r[-1]}" for r in runs)


def read_dump(path: Path, columns: int, n_atoms: int) -> NDArray[np.float64]:
    """A headerless dump (``dump_modify header no``) of ``columns`` numbers per atom line, ``n_atoms``
    lines per frame, as an array [frames, n_atoms, columns].  ``np.fromstring`` parses in C: the bottom
    layer of a 6285-node plate over 2001 steps (2.6 M lines) takes about a second."""
    values = np.fromstring(path.read_text(), sep=" ")
    per_frame = columns * n_atoms
    if per_frame == 0 or values.size % per_frame:
        raise LammpsError(f"{path.name}: {values.size} numbers are not whole frames of {n_atoms} atoms x {columns}")
    return values.reshape(-1, n_atoms, columns)


def _run(script: str, steps: int, spacing: float, axis: int, threads: int, folder: Path) -> dict[str, Any]:
    """Run the script for ``steps`` steps with the two dumps in ``folder``; the bottom-layer ids and timing."""
    lmp = open_lammps(threads)
    try:
        damage_id = start_script(lmp, script, threads)
        n = int(lmp.extract_setting("nlocal"))
        if n != int(lmp.get_natoms()):
            raise LammpsError("atoms on several MPI ranks: lammps_deflections runs one process")
        if int(lmp.extract_global("ntimestep")) != 0:  # the dump of every node must fall on steps 0 and `steps`
            raise LammpsError("the script runs steps before its last run command, which is not supported")
        ids = np.array(lmp.numpy.extract_atom("id")[:n], np.int64)
        x0 = np.array(lmp.numpy.extract_atom("x")[:n], np.float64)  # the positions before any step
        bottom = np.sort(ids[bottom_layer(x0, spacing, axis)])
        coord = "xyz"[axis]
        for cmd in (f"group {_GROUP} id {_id_ranges(bottom)}",
                    f"dump {_DUMP_BOTTOM} {_GROUP} custom 1 {folder / 'bottom.dump'} id {coord}",
                    f"dump {_DUMP_ALL} all custom {steps} {folder / 'all.dump'} id x y z c_{damage_id}"):
            lammps_command(lmp, cmd)
        for dump in (_DUMP_BOTTOM, _DUMP_ALL):  # sorted by id, round-trip precision, numbers only
            lammps_command(lmp, f"dump_modify {dump} sort id format float %.17g header no")
        t0 = time.perf_counter()
        lammps_command(lmp, f"run {steps}")  # one run: see the module docstring
        elapsed = time.perf_counter() - t0
        version, nthreads = int(lmp.version()), int(lmp.extract_setting("nthreads"))
    finally:
        close_lammps(lmp)
    return {"bottom": bottom, "n_atoms": n, "ms_per_step": elapsed / steps * 1e3, "threads": nthreads,
            "lammps_version": version}


def _histories(bottom: NDArray[np.float64], steps: int,
               frames_every: int) -> tuple[NDArray[np.float64], NDArray[np.float64], int]:
    """Each bottom node's peak deflection at the last step and its mean deflection over the window, from
    its coordinate at every step [steps + 1, n, 2] (id, coordinate); the window's start step."""
    d = -(bottom[:, :, 1] - bottom[0, :, 1])  # d = 0 at step 0, as pdjax.deflection.init
    peak = d.max(axis=0)
    total = np.cumsum(d, axis=0)  # total[s]: the sum over steps 1..s (d[0] = 0), as Deflection.total
    frame_steps = sorted(set(range(0, steps + 1, frames_every)) | {steps})
    start = deflection.window(frame_steps, steps)
    mean = deflection.mean(total[steps], total[start], steps, start, d[steps])
    return peak, mean, start


def _final_state(path: Path, n_atoms: int) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64],
                                                      NDArray[np.float64]]:
    """(ids, x0, x, damage) from the all-nodes dump of step 0 and the last step (id x y z damage)."""
    frames = read_dump(path, 5, n_atoms)
    if len(frames) != 2:
        raise LammpsError(f"{path.name}: {len(frames)} frames, expected the first and the last step")
    ids = np.rint(frames[0, :, 0]).astype(np.int64)
    if not np.array_equal(ids, np.rint(frames[1, :, 0])):
        raise LammpsError("the set of atom ids changed during the run")
    return ids, frames[0, :, 1:4], frames[1, :, 1:4], frames[1, :, 4]


def lammps_deflections(script: str, *, steps: int, spacing: float, thickness: float, axis: int = 1,
                       frames_every: int, threads: int = 1) -> dict[str, Any]:
    """Run a LAMMPS PERI input for ``steps`` steps (one ``run``) and measure its deflections as pdjax does.

    Args:
        script: the input's text; its final ``run N`` is replaced by ``run steps``.
        steps: steps to run (>= 1).
        spacing: lattice spacing (m), for the bottom layer (x0[:, axis] <= min + spacing / 2).
        thickness: plate thickness (m), for the retained test |y - y0| < thickness.
        axis: impact axis (0, 1, 2 for x, y, z).
        frames_every: pdjax's ``run.output_every``: frames at steps 0, frames_every, ... and ``steps``
            decide where the permanent deflection's window starts (`pdjax.deflection.window`).
        threads: OpenMP threads (> 1: ``-sf omp``).

    Returns:
        `pdjax.metrics.compute` of the last step (``back_face_deflection``, ``peak_deflection``,
        ``permanent_deflection``, ``perforation_radius``, ... in metres and fractions), plus
        ``window_start`` (step), ``bottom_nodes``, ``ms_per_step`` (wall time of the ``run`` over its
        steps: set-up and the per-step dump included), ``threads`` and ``lammps_version`` (e.g. 20250722).

    Raises:
        LammpsError: LAMMPS (its Python module with the PERI package) is not available, or fails.
        ValueError: invalid arguments.
    """
    if steps < 1 or frames_every < 1 or threads < 1:
        raise ValueError("steps, frames_every and threads must be >= 1")
    if axis not in (0, 1, 2) or not (spacing > 0 and thickness > 0):
        raise ValueError("axis must be 0, 1 or 2, spacing and thickness positive")
    if not lammps_available():
        raise LammpsError("LAMMPS's Python module with the PERI package is not available "
                          "(pip install lammps mpich; export LD_LIBRARY_PATH=$VIRTUAL_ENV/lib)")
    with tempfile.TemporaryDirectory(prefix="pdjax_deflection_") as tmp:
        folder = Path(tmp)
        info = _run(script, steps, spacing, axis, threads, folder)
        bottom = read_dump(folder / "bottom.dump", 2, len(info["bottom"]))
        ids, x0, x, damage = _final_state(folder / "all.dump", info["n_atoms"])
    if len(bottom) != steps + 1 or not np.all(np.rint(bottom[:, :, 0]) == info["bottom"]):
        raise LammpsError(f"the bottom-layer dump has {len(bottom)} frames or other atoms: expected {steps + 1} "
                          f"frames of the {len(info['bottom'])} bottom-layer atoms")
    at = np.searchsorted(ids, info["bottom"])
    if not np.array_equal(np.nonzero(bottom_layer(x0, spacing, axis))[0], at):  # the same layer as pdjax.metrics'
        raise LammpsError("the dumped bottom layer is not the layer of the step-0 positions")
    peak_b, mean_b, start = _histories(bottom, steps, frames_every)
    peak, mean = np.full(len(ids), np.nan), np.full(len(ids), np.nan)  # NaN: nodes not followed (not bottom)
    peak[at], mean[at] = peak_b, mean_b
    out: dict[str, Any] = metrics.compute(x0, x, damage, spacing, thickness, axis, peak, mean)
    out.update(window_start=start, bottom_nodes=int(len(at)), ms_per_step=info["ms_per_step"],
               threads=info["threads"], lammps_version=info["lammps_version"])
    return out
