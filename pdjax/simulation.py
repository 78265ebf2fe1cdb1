"""From a scene to a finished run: set-up, the chunk loop, output.

`setup(scene)` discretises the scene (lattice -> bond family -> model, parameters, static config).
`run(sim)` advances it in chunks of ``run.output_every`` steps through the run core
(`pdjax.runner.Runner`: each chunk one jit-compiled lax.scan, the contact list reallocated between
chunks); around it, this loop only writes output, updates the progress bar and checks stability.
"""

from __future__ import annotations

import dataclasses
import os
import time
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import jax.numpy as jnp
import numpy as np

from pdjax import deflection, interrupt, lattice, metrics, partition, sanity
from pdjax.bonds import Family, build_family
from pdjax.model import Config, Model, Params, State
from pdjax.output import dump as dump_io
from pdjax.output.checkpoint import Checkpoint, grown_fields
from pdjax.output.h5md import H5MDWriter, read_checkpoint, read_deflection_sums
from pdjax.runner import Runner
from pdjax.scene import Scene, SceneError
# the scene set-up helpers, re-exported: pdjax.simulation.node_types ... stay importable
from pdjax.scene_setup import (config_from_scene, initial_velocity, node_types, pair_tables,  # noqa: F401
                         params_from_scene, velocity_field)
from pdjax.stability import GuardContext, StepLimits, UnstableRunError, check_energy, energy_floor, step_limits


@dataclass
class Simulation:
    """A discretised scene: ``model`` (arrays), ``params`` (physical numbers), ``config`` (static)."""

    scene: Scene
    model: Model
    params: Params
    config: Config
    clamped: np.ndarray
    reference_positions: np.ndarray  # [N, 3] float64, as in files and LAMMPS runs (model.x0 is [3, N])
    v0: np.ndarray | None = None  # [N, 3] initial velocities (None: at rest)
    node_types: np.ndarray | None = None  # [N] each node's type (`pdjax.scene_setup.node_types`), derived once here

    @property
    def n_nodes(self) -> int:
        return len(self.reference_positions)

    @property
    def n_bond_ends(self) -> int:
        return int(np.asarray(self.model.family.mask).sum())

    @property
    def initial_velocities(self):
        """``v0`` as the time stepping takes it: [3, N] in the model's dtype (padded and placed for a
        split plate, `pdjax.partition`), or None at rest."""
        if self.v0 is None:
            return None
        return partition.pad_velocity(jnp.asarray(self.v0.T, self.model.x0.dtype), self.config.parallel.nodes)


def setup(scene: Scene) -> Simulation:
    """Discretise ``scene``: nodes, bonds, clamped nodes, parameters and static configuration.

    SceneError when JAX is in 32-bit mode and the scene needs 64-bit mode: float64, or contact (see
    `pdjax.enable_x64`)."""
    sanity.before_setup(scene)
    a = scene.lattice.spacing
    horizon = scene.material.horizon
    try:
        x0 = lattice.fill(scene.target, a)
    except ValueError as e:
        raise SceneError(f"scene field 'target': {e}") from None
    vol = np.full(len(x0), scene.node_volume)
    types = node_types(scene, x0)
    tables = pair_tables(scene, np.unique(types))
    if tables is None:
        family = build_family(x0, vol, horizon, a)
    else:
        horizon = float(tables["horizon"][np.ix_(np.unique(types), np.unique(types))].max())
        family = build_family(x0, vol, horizon, a, types, tables["horizon"])
    by_region = [lattice.select(x0, [r], a) for r in scene.clamps]
    sanity.errors(scene, x0, by_region)
    clamped = np.logical_or.reduce(by_region) if by_region else np.zeros(len(x0), bool)
    dtype = jnp.dtype(scene.run.dtype)
    cast = lambda arr: arr.astype(dtype) if arr is not None and jnp.issubdtype(arr.dtype, jnp.floating) else arr
    typed = {}
    if tables is not None:  # contact stiffness 15 c / horizon: a horizon-0 pair gets none (see pdjax.material)
        h = tables["horizon"].ravel()
        typed = dict(types=jnp.asarray(types, jnp.int32),
                     contact_horizon=jnp.asarray(np.where(h > 0, h, np.inf), dtype),
                     type_slots=int(tables["horizon"].shape[0]))
    model = Model(x0=jnp.asarray(x0.T, dtype), volume=jnp.asarray(vol, dtype),
                  family=Family(*[cast(f) for f in family]), free=jnp.asarray(~clamped, dtype),
                  spacing=float(a), horizon=float(horizon), **typed)
    return Simulation(scene=scene, model=model, params=params_from_scene(scene, dtype, tables),
                      config=config_from_scene(scene, bool(clamped.any()), len(x0), tables), clamped=clamped,
                      reference_positions=x0, v0=initial_velocity(scene, x0, clamped), node_types=types)


@dataclass
class RunResult:
    """What a run produced: the output file, timings, the last frame's observables and metrics."""

    path: Path | None
    steps: int
    wall_s: float
    compile_s: float
    step_s: float
    observables: dict[str, Any]
    metrics: dict[str, float]
    limits: StepLimits | None
    state: State = field(repr=False)
    contact_builds: int = 0
    reallocations: int = 0
    first_step_at: float | None = None  # time.perf_counter() when the first chunk started stepping

    @property
    def ms_per_step(self) -> float:
        """Time stepping alone (compiled chunks, redone chunks included), per step."""
        return 1e3 * self.step_s / max(self.steps, 1)


def _frame(sim: Simulation, state: State, obs: dict) -> tuple[dict, dict]:
    n = sim.n_nodes  # a split plate's state has padding nodes after these (pdjax.partition)
    u = np.asarray(state.u, np.float64)[:, :n].T
    parts = {"position": sim.reference_positions + u, "velocity": np.asarray(state.v, np.float64)[:, :n].T,
             "damage": np.asarray(obs["damage"], np.float64)}
    if state.deflection is not None:
        parts["peak_deflection"] = np.asarray(state.deflection.peak, np.float64)[:n]
        parts["deflection_sum"] = np.asarray(state.deflection.total, np.float64)[:n]
    scalars = {k: np.asarray(v) for k, v in obs.items() if k not in ("damage", "finite")}
    return parts, scalars


def frame_metrics(sim: Simulation, position: np.ndarray, damage: np.ndarray, peak: np.ndarray | None = None,
                  mean: np.ndarray | None = None) -> dict[str, float]:
    """`pdjax.metrics.compute` of a frame of ``sim`` (with the nodes' peak and mean deflections, when followed)."""
    s = sim.scene
    return metrics.compute(sim.reference_positions, position, damage, s.lattice.spacing, s.thickness, s.impact_axis,
                           peak, mean)


def run(sim: Simulation, *, output: str | Path | None = None, dump: str | Path | None = None,
        progress: bool = True, check_stability: bool | None = None, limits: bool = True,
        log: Callable[[str], None] | None = print,
        on_frame: Callable[[int, float, dict], None] | None = None, resume: Checkpoint | None = None) -> RunResult:
    """Run the scene to the end (from ``resume``, a state read by `read_checkpoint` from ``output``,
    when given: see `resume`).  Writes H5MD to ``output`` (None: no file) and a text dump if asked.
    ``on_frame(step, time, scalars)`` receives every output frame's scalar observables (NumPy), the
    first at step 0: a history without a file.

    Raises UnstableRunError (after closing the output, which stays readable) when the run blows up,
    `pdjax.interrupt.Interrupted` (a KeyboardInterrupt) on Ctrl-C, with the output complete up to its
    last frame and resumable,
    `pdjax.paths.PathError` before any work when ``output`` or ``dump`` cannot be written, is being
    written by another process (`pdjax.output.lock.OutputBusy`) or, resuming, when the run's own dump
    no longer ends where the resume state says (`dump_error`), and
    SceneError when the stability limits come out NaN or zero (`pdjax.sanity`), or before any work when
    ``resume`` does not fit ``sim`` (`resume_error`).
    """
    from pdjax.output.lock import writing
    from pdjax.paths import output_file

    if resume is not None:  # a state of another scene, or of capacities it never needs: before any file is touched
        why = resume_error(sim, resume)
        if why is not None:
            raise SceneError(f"--resume: {output}: its resume state {why}; the file was edited or damaged: rerun its "
                             "scene (pdjax run without --resume)")
    if output is not None:  # PathError (a ValueError) now, not after compiling
        output_file(output, "output")
    if dump is not None:
        output_file(dump, "dump", others=[("output", output)])
    locks = ExitStack()  # one writer at a time (OutputBusy, a PathError); the caller may hold them already
    try:
        locks.enter_context(writing(output, "output"))
        locks.enter_context(writing(dump, "dump"))
    except BaseException:
        locks.close()
        raise
    with locks:
        return _run(sim, output, dump, progress, check_stability, limits, log, on_frame, resume)


def _run(sim: Simulation, output, dump, progress, check_stability, limits, log, on_frame, resume) -> RunResult:
    """`run`, its files checked and locked."""
    scene, config = sim.scene, sim.config
    say = log or (lambda _msg: None)
    check = scene.output.stability_check if check_stability is None else check_stability
    lim = _announce(sim, limits, say)
    t_start = time.perf_counter()
    frames = bar = state = None
    try:  # from before the file exists: a Ctrl-C at any point after leaves a readable file and one line
        frames = _Frames(sim, output, dump, resume, on_frame)
        runner = Runner(sim.model, config, sim.params, sim.initial_velocities, n_nodes=sim.n_nodes, log=say)
        frames.runner = runner
        state, obs, parts = _start(runner, resume, frames, sim)
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=scene.run.steps, initial=int(state.step), unit="step", desc=scene.name,
                       dynamic_ncols=True)
        state, obs, parts = _loop(runner, (state, obs, parts), frames, check, lim, bar, sim)
    except UnstableRunError as e:
        writer = frames.writer if frames is not None else None
        if writer is not None:
            writer.set_attr("stopped", str(e))
            raise UnstableRunError(f"{e}\n(output up to step {frames.step} is in {writer.path})") from None
        raise
    except KeyboardInterrupt:
        step = frames.step if frames is not None else 0  # the last frame written: _loop's state is its own
        writer = frames.writer if frames is not None else None
        with interrupt.absorbed():  # a second press must not cut the closing short
            if frames is not None:
                frames.close()
        raise interrupt.Interrupted(step, writer.n_frames if writer else 0, str(writer.path) if writer else None,
                                    _dump_to_name(dump, output)) from None
    finally:
        if bar is not None:
            bar.close()
        if frames is not None:
            frames.close()
    wall = time.perf_counter() - t_start
    m = frame_metrics(sim, parts["position"], parts["damage"], parts.get("peak_deflection"), frames.mean)
    builds = int(state.contact.builds) if state.contact is not None else 0
    return RunResult(path=Path(output) if output is not None else None, steps=scene.run.steps, wall_s=wall,
                     compile_s=runner.compile_s, step_s=runner.step_s,
                     observables={k: np.asarray(v) for k, v in obs.items()}, metrics=m, limits=lim, state=state,
                     contact_builds=builds, reallocations=runner.reallocations, first_step_at=runner.first_step_at)


def _announce(sim: Simulation, limits: bool, say) -> StepLimits | None:
    """The stability limits (checked: `pdjax.sanity`) and the scene's warnings, said before the run."""
    scene, lim = sim.scene, None
    if limits and sim.config.bonds:
        lim = step_limits(sim.model, sim.params, sim.config.indenter)
        sanity.limits_errors(lim, scene)
        say(lim.report(scene.run.dt, sim.model.spacing))
        for w in lim.warnings(scene.run.dt, sim.model.spacing):
            say("WARNING: " + w)
    if scene.output.warnings:
        for w in sanity.warnings(scene, sim.reference_positions, np.unique(sim.node_types)):
            say("WARNING: " + w)
    return lim


class _Frames:
    """Where a run's frames go: the output file (its writer, with the resume state of every frame) and
    the text dump; ``emit`` writes one frame whole, ``close`` closes both."""

    def __init__(self, sim: Simulation, output, dump, resume: Checkpoint | None, on_frame):
        self.sim, self.output, self.dump, self.on_frame = sim, output, dump, on_frame
        self.writer = self.dump_fh = self.runner = None
        self.last = None  # the dump's last frame as `dump_io.frame_record` gives it, for the checkpoint
        self.e0, self.step = 0.0, 0  # step: the last frame emitted (or resumed from)
        self.history, self.mean = deflection.History(), None  # the sums the permanent deflection's window needs
        if resume is not None and output is not None and sim.config.deflection_axis is not None:
            for step, total in read_deflection_sums(output, resume.step):
                self.history.add(step, total)
        nodes = sim.config.parallel.nodes
        self.devices = nodes.devices if nodes is not None else 1
        if dump is not None:  # before the output is rewritten: a dump that cannot go on stops the resume here
            self.dump_fh, self.last = open_dump(dump, output, resume)
        try:
            with interrupt.deferred():  # the file is made whole (scene and attributes) or not at all
                self.writer = _writer(sim, output, dump, resume) if output is not None else None
        except BaseException:
            self.close()
            raise

    def follow(self, step: int, parts: dict) -> dict[str, float]:
        """The frame's peak and permanent deflection (none when not followed); ``mean``, its nodes' mean
        deflection over the window, kept for the run's summary."""
        if "deflection_sum" not in parts:
            return {}
        start, total0 = self.history.add(step, parts["deflection_sum"])
        self.mean = deflection.mean(parts["deflection_sum"], total0, step, start, np.zeros(len(total0)))
        s, frame = self.sim.scene, (self.sim.reference_positions, parts["position"], parts["damage"])
        shape = (s.lattice.spacing, s.thickness, s.impact_axis)
        return {"peak_deflection": np.asarray(metrics.peak_deflection(*frame, parts["peak_deflection"], *shape)),
                "permanent_deflection": np.asarray(metrics.permanent_deflection(*frame, self.mean, *shape))}

    def emit(self, state, obs) -> dict:
        parts, scalars = _frame(self.sim, state, obs)
        step, t = int(state.step), float(state.step) * self.sim.scene.run.dt
        scalars.update(self.follow(step, parts))
        self.step = step
        with interrupt.deferred():  # a frame is written whole, its resume state included
            if self.dump_fh is not None:
                at = self.dump_fh.tell()
                dump_io.write_state(self.dump_fh, self.sim, state, parts)  # the scene's columns, when the dump is due
                if self.dump_fh.tell() != at:
                    self.last = dump_io.frame_record(self.dump, at, self.dump_fh.tell())
            if self.writer is not None:
                r = self.runner
                keep = Checkpoint(step=step, frames=self.writer.n_frames + 1, state=state,
                                  grown=grown_fields(r.config), e0=self.e0, reallocations=r.reallocations,
                                  switched_at=r.switched_at, devices=self.devices,
                                  dump_bytes=self.dump_fh.tell() if self.dump_fh is not None else None,
                                  dump=_relative(self.dump, self.output), dump_last=self.last)
                self.writer.append(step, t, parts, scalars, checkpoint=keep)
        if self.on_frame is not None:
            self.on_frame(step, t, scalars)
        return parts

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
        if self.dump_fh is not None:
            self.dump_fh.close()


def _start(runner: Runner, resume: Checkpoint | None, frames: _Frames, sim: Simulation):
    """(state, observables, frame parts) at the first step: a new run's (its frame written, LAMMPS's
    set-up again first where run.setup_at has step 0) or the resumed one's."""
    if resume is None:
        state = runner.start()
        if 0 in sim.scene.run.setup_at:
            state = runner.setup_again(state)
        obs = runner.observe(state)
        frames.e0 = float(obs["total_energy"])
        return state, obs, frames.emit(state, obs)
    state = runner.restore(resume.state, resume.grown, resume.reallocations, resume.switched_at)
    obs = runner.observe(state)
    frames.e0, frames.step = resume.e0, int(state.step)
    parts = _frame(sim, state, obs)[0]
    frames.follow(frames.step, parts)
    return state, obs, parts


def _loop(runner: Runner, first: tuple, frames: _Frames, check: bool, lim, bar, sim: Simulation):
    """From ``first`` (state, observables, frame parts: `_start`'s) the steps to run.steps, a frame every
    output_every (and at each set-up step), the energy guard after each: (state, observables, frame
    parts) at the end."""
    state, obs, parts = first
    scene, p = sim.scene, sim.params
    steps, every, dt, setups = scene.run.steps, scene.run.output_every, scene.run.dt, scene.run.setup_at
    floor = energy_floor(sim.model, p)
    ind = sim.config.indenter
    guard = GuardContext(dt=dt, limits=lim, spacing=sim.model.spacing,
                         speed=float(np.linalg.norm(np.asarray(p.indenter_velocity))) if ind else 0.0,
                         radius=float(p.indenter_radius), stiffness=float(p.indenter_stiffness) if ind else 0.0,
                         density=float(np.max(np.asarray(p.density))), thickness=scene.thickness)
    deepest, done = 0.0, int(state.step)
    while done < steps:
        if done in setups and done > 0:  # LAMMPS's set-up again: after the frame of that step
            state = runner.setup_again(state)
        n = min([every, steps - done] + [k - done for k in setups if k > done])
        state = runner.advance(state, n)
        done += n
        obs = runner.observe(state)
        parts = frames.emit(state, obs)
        deepest = max(deepest, float(obs["indenter_penetration"]))
        if check:
            check_energy(obs, frames.e0, int(state.step), dt, lim.sharp if lim else None, floor=floor,
                         indenter_dt=lim.indenter_dt if lim else None, context=guard, deepest=deepest)
        if bar is not None:
            bar.set_postfix(ke=f"{float(obs['kinetic_energy']):.3g}J", broken=int(obs["broken_bonds"]), refresh=False)
            bar.update(n)
    return state, obs, parts


def _writer(sim: Simulation, output: str | Path, dump: str | Path | None, resume: Checkpoint | None) -> H5MDWriter:
    """The output file's writer: a new file, or the resumed one cut back to ``resume``'s frame.  Both
    name the dump, so that a file with no frame yet resumes it too."""
    scene = sim.scene
    named = {"scene_toml": scene.to_toml(), "dump": _relative(dump, output) or ""}
    if resume is not None:  # its scene may have grown run.steps
        return H5MDWriter.continued(output, resume.step, resume.frames, named)
    return H5MDWriter(output, reference_position=sim.reference_positions, clamped=sim.clamped,
                      scene_toml=named["scene_toml"],
                      attrs={"spacing": sim.model.spacing, "thickness": scene.thickness, "axis": scene.impact_axis,
                             "dtype": sim.config.dtype, "dt": scene.run.dt, "nodes": sim.n_nodes,
                             "bond_ends": sim.n_bond_ends, "dump": named["dump"]})


def _relative(dump: str | Path | None, output: str | Path) -> str | None:
    """``dump`` relative to the output file's folder, as a checkpoint keeps it: a copied output (with
    its dump beside it) continues its own copy, not the original's."""
    if dump is None:
        return None
    return os.path.relpath(os.path.abspath(dump), os.path.dirname(os.path.abspath(output)))


def _dump_to_name(dump: str | Path | None, output: str | Path | None) -> str | None:
    """``dump`` where a resume of ``output`` must be given it with --dump (`_taken`): outside its folder."""
    if dump is None or output is None:
        return None
    return str(dump) if _outside(output, _relative(dump, output)) is not None else None


def recorded_dump(output: str | Path, ck: Checkpoint | None) -> str | None:
    """The text dump the run saved in ``ck`` wrote, as a path (files from before pdjax kept it relative
    hold it absolute), whether or not `resume_dump` would take it."""
    if ck is None or ck.dump is None:
        return None
    return os.path.join(os.path.dirname(os.path.abspath(output)), ck.dump)  # an absolute ck.dump stays itself


def _outside(output: str | Path, rel: str) -> str | None:
    """Where the dump ``rel`` (as ``output`` records it) really is, when that is not inside the folder of
    ``output``: absolute, through '..' or through a symbolic link that leads out; else None."""
    folder = os.path.realpath(os.path.dirname(os.path.abspath(output)))
    try:
        real = os.path.realpath(os.path.join(folder, rel))
    except ValueError:  # a NUL byte: no file of the folder
        return repr(rel)
    if os.path.isabs(rel) or ".." in Path(rel).parts or os.path.commonpath([folder, real]) != folder:
        return real
    return None


def _taken(output: str | Path, rel: str, where: str, step: int | None) -> str:
    """The path of the dump ``rel`` that ``output`` records in ``where``, as the resumed run writes it:
    only one inside the output's folder (a copied or edited file could name another run's dump), else a
    PathError that says how to go on."""
    from pdjax.paths import PathError

    path = os.path.normpath(os.path.join(os.path.dirname(str(output)), rel))
    real = _outside(output, rel)
    if real is not None:
        frames = f"the frames after step {step}" if step is not None else "its frames"
        raise PathError(f"{output}: {where} names the text dump {rel!r}, which is {real}, outside the folder of "
                        f"{output}; a resumed run goes on writing only a dump beside its output, since a copied or "
                        f"edited file could name another run's: pass --dump {path} to write to it all the same, or "
                        f"--dump NEW.dump to write {frames} to a new file")
    return path


def _stored_dump(output: str | Path) -> str | None:
    """The dump the run of ``output`` was started with (its parameter ``dump``, relative to the output's
    folder), for a file with no frame."""
    from pdjax.output.h5md import open_file

    try:
        with open_file(output) as f:
            rel = f["parameters/pdjax"].attrs.get("dump", "")
    except (OSError, ValueError, KeyError):
        return None
    rel = rel.decode("utf-8", "replace") if isinstance(rel, bytes) else rel
    if not isinstance(rel, str) or not rel:
        return None
    return _taken(output, rel, "its parameter 'dump'", None)


def _same_file(a: str | Path, b: str | Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def _not_over(dump: str, output: str | Path, whose: str) -> str:
    """``dump``, which the resumed run makes anew, unless that would write over a file that is not empty
    (the output's own name is left to `pdjax.paths.output_file`): PathError then."""
    from pdjax.paths import PathError

    try:
        size = os.path.getsize(dump) if os.path.isfile(dump) else 0
    except (OSError, ValueError):  # what cannot be opened is output_file's to report
        size = 0
    if size > 0 and not _same_file(dump, output):
        raise PathError(f"{dump}: {output} {whose}, so the resumed run would write its text dump {dump} anew, "
                        f"but that file exists and holds {size} bytes that this run did not "
                        f"record (another run's?); pass --dump {dump} to write over it, or move that file away, "
                        "or give --dump NEW.dump")
    return dump


def resume_dump(output: str | Path, ck: Checkpoint | None, given: str | Path | None = None,
                scene_dump: str | None = None) -> str | None:
    """The text dump a resumed run writes: ``given`` (--dump), else the run's own (made anew when the
    run stopped before its first frame), else the scene's.  PathError for a recorded dump outside the
    output's folder, and for one to make anew over a file that is not empty: only --dump names those."""
    if given:
        return str(given)
    if ck is not None and ck.dump is not None:
        return _taken(output, ck.dump, "its resume state", ck.step)  # checked against its record: dump_error
    dump = _stored_dump(output) if ck is None else None
    whose = "has no frame yet" if ck is None else "records no text dump of its own"
    dump = dump or scene_dump
    return _not_over(str(dump), output, whose) if dump else None


def _is_own_dump(dump: str | Path, output: str | Path | None, ck: Checkpoint | None) -> bool:
    own = recorded_dump(output, ck) if output is not None else None
    if own is None:
        return False
    return os.path.abspath(own) == os.path.abspath(dump) or (
        os.path.exists(own) and os.path.exists(dump) and os.path.samefile(own, dump))


def dump_error(dump: str | Path, output: str | Path, ck: Checkpoint | None) -> str | None:
    """Why resuming ``output`` cannot go on writing its own text dump ``dump`` (it is missing, or
    another run has written it since the checkpoint), or None (also for any other dump: made anew)."""
    if not _is_own_dump(dump, output, ck):
        return None
    why = dump_io.mismatch(dump, ck.dump_bytes, ck.dump_last)
    if why is None:
        return None
    return (f"{dump}: the text dump of {output} {why}, so the resumed run cannot append to it; give --dump NEW.dump to "
            f"write the frames after step {ck.step} to a new file")


def open_dump(dump: str | Path, output: str | Path | None, ck: Checkpoint | None):
    """(file, its last frame's record): a resumed run's own dump cut back to the resumed frame, after
    checking that it still ends as that frame left it (PathError if not); any other dump made anew."""
    from pdjax.paths import PathError

    if output is None or not _is_own_dump(dump, output, ck):
        return open(dump, "w"), None
    why = dump_error(dump, output, ck)
    if why is not None:
        raise PathError(why)
    fh = open(dump, "r+")
    fh.truncate(ck.dump_bytes)  # the frames after the resumed one go
    fh.seek(ck.dump_bytes)
    return fh, ck.dump_last


RESUME_KEYS = ("run.steps", "run.max_steps", "output.stability_check", "output.warnings")


def resume_scene(path: str | Path, overrides: list[str] | dict | None = None) -> tuple[Scene, Any]:
    """The scene stored in the output file ``path`` (with ``overrides`` of the keys in `RESUME_KEYS`
    only: the rest would change the physics of a run half done) and the state of its last complete
    frame (None when it stopped before writing one).  SceneError when the file cannot be resumed."""
    from pdjax.scene import apply_overrides, parse_override, scene_from_dict

    try:
        params, ck = read_checkpoint(path)  # checks the path first
    except (OSError, ValueError) as e:
        raise SceneError(f"--resume: {e}" if str(path) in str(e) else f"--resume {path}: {e}") from None
    items = overrides or []
    keys = [".".join(parse_override(o)[0]) for o in items] if isinstance(items, list) else list(items)
    for k in keys:
        if k not in RESUME_KEYS:
            raise SceneError(f"override {k}: a resumed run keeps its scene; only {', '.join(RESUME_KEYS)} can change")
    raw = _stored_scene(path, params.get("scene_toml"))
    scene = scene_from_dict(apply_overrides(raw, items) if items else raw)
    if ck is not None and scene.run.steps < ck.step:
        raise SceneError(f"scene field 'run.steps' = {scene.run.steps}: {path} is already at step {ck.step}")
    return scene, ck


def _stored_scene(path: str | Path, text: Any) -> dict:
    """The scene table of the TOML text a file stores (its attribute scene_toml); SceneError when that
    is not TOML text."""
    import tomllib

    where = f"--resume: {path}: its stored scene (the attribute 'scene_toml' of /parameters/pdjax)"
    if isinstance(text, bytes):
        text = text.decode("utf-8", "replace")
    if not isinstance(text, str):
        shown = repr(text.tolist() if isinstance(text, np.generic | np.ndarray) else text)
        shown = shown if len(shown) <= 60 else shown[:60] + "..."
        raise SceneError(f"{where} is damaged: it holds the {type(text).__name__} {shown}, not the scene's TOML text; "
                         "rerun its scene (pdjax run without --resume)")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SceneError(f"{where} is damaged: it is not valid TOML ({e}); rerun its scene (pdjax run without "
                         "--resume)") from None


def _grown_error(sim: Simulation, ck: Checkpoint) -> str | None:
    """Why ``ck``'s contact-list capacities are more than ``sim``'s nodes can ever need, or None: the
    run core grows them only by `pdjax.sizing`'s rules, and a larger one only takes memory."""
    from pdjax import sizing

    nodes = int(sim.model.x0.shape[1])  # a split plate's padding nodes too
    most = sizing.largest(nodes)  # what a need of every node grows to
    for k, v in ck.grown.items():
        top = max(int(getattr(sim.config.capacities, k)), most)
        if v > top:
            return (f"is damaged: field 'grown.{k}' = {v}: the contact list of {nodes} nodes needs a capacity of at "
                    f"most {top}, and a larger one would only take memory")
    return None


def _shape_error(sim: Simulation, ck: Checkpoint) -> str | None:
    """Why the arrays of ``ck``'s state are not those of a state of ``sim`` (traced, not computed:
    `jax.eval_shape` of the state at step 0 under ``ck``'s capacities), or None."""
    import jax

    from pdjax.integrator import initial_state

    config = ck.config(sim.config)
    want = jax.eval_shape(lambda m, p, v: initial_state(m, config, p, v), sim.model, sim.params,
                          sim.initial_velocities)
    have, want = jax.tree_util.tree_flatten_with_path(ck.state), jax.tree_util.tree_flatten_with_path(want)
    scene = f"its stored scene's ({sim.n_nodes} nodes, {sim.n_bond_ends} bond ends)"
    if have[1] != want[1]:  # other terms: the bonds' breakage or the contact list there or not
        a, b = ({"tree" + jax.tree_util.keystr(k) for k, _ in t[0]} for t in (have, want))
        listed = lambda names: ", ".join(sorted(names)[:4]) + (", ..." if len(names) > 4 else "")  # noqa: E731
        parts = ([f"holds {listed(a - b)}, which a state of {scene} has not"] if a - b else []) + \
                ([f"lacks {listed(b - a)}, which a state of {scene} holds"] if b - a else [])
        return "does not fit its stored scene: it " + (" and ".join(parts) or f"is not a state of {scene}")
    for (key, a), (_, b) in zip(have[0], want[0]):
        if tuple(np.shape(a)) != tuple(b.shape) or np.asarray(a).dtype != b.dtype:
            return (f"does not fit its stored scene: field 'tree{jax.tree_util.keystr(key)}' is {np.asarray(a).dtype} "
                    f"of shape {tuple(np.shape(a))}, where a state of {scene} has {b.dtype} of shape {tuple(b.shape)}")
    return None


def resume_error(sim: Simulation, ck: Checkpoint) -> str | None:
    """Why the resume state ``ck`` cannot continue ``sim`` (the scene set up from the file it was read
    from), or None: its capacities within what the nodes can need, its arrays those of a state of
    ``sim``.  `pdjax.output.checkpoint.unpack` has checked each field on its own."""
    return _grown_error(sim, ck) or _shape_error(sim, ck) or _deflection_error(ck)


def _deflection_error(ck: Checkpoint) -> str | None:
    """Why ``ck``'s followed deflections cannot be a run's, or None: they are finite, and a node's peak,
    the largest of its deflections from 0 at step 0, is >= 0."""
    d = ck.state.deflection
    if d is None:
        return None
    for name, a in (("peak", d.peak), ("total", d.total)):
        a = np.asarray(a, float)
        if not np.all(np.isfinite(a)) or (name == "peak" and np.any(a < 0)):
            shown = "non-finite values" if not np.all(np.isfinite(a)) else f"a value of {float(a.min()):g}"
            return (f"is damaged: field 'tree.deflection.{name}' holds {shown}: each node's "
                    + ("peak deflection starts at 0 and only grows" if name == "peak" else "summed deflection is finite"))
    return None


def check_devices(ck: Any, sim: Simulation, path: str | Path) -> None:
    """SceneError unless ``sim`` is split over as many devices as the run saved in ``ck`` was."""
    have = sim.config.parallel.nodes.devices if sim.config.parallel.nodes is not None else 1
    if ck is not None and ck.devices != have:
        raise SceneError(f"--devices: {path} was run with its nodes split over {ck.devices} device(s); resume it "
                         f"with --devices {ck.devices} (this run would use {have})")


def resume(path: str | Path, overrides: list[str] | dict | None = None, *, devices=None, dump: str | Path | None = None,
           **kwargs) -> RunResult:
    """Continue the run whose output is ``path`` from its last complete frame, appending to the same
    file, to the scene's ``run.steps`` (``overrides=["run.steps=2000"]`` runs it longer).  In float64
    the frames equal an uninterrupted run's bit for bit.  ``devices`` (a count or a list, as
    `pdjax.devices.pick` takes) must be what the run was split over; the text dump goes on in the
    run's own (or to ``dump``); ``kwargs`` go to `run`.  A file with no frame yet (stopped during
    compilation) runs its scene from the start."""
    from pdjax.output.lock import writing

    # held from before the resume state is read to the end: a second resume of the file is refused at once
    with writing(path if Path(path).is_file() else None, "--resume"):
        scene, ck = resume_scene(path, overrides)
        return _resume(path, scene, ck, devices, resume_dump(path, ck, dump, scene.output.dump), kwargs)


def _resume(path, scene: Scene, ck, devices, dump, kwargs) -> RunResult:
    sim = setup(scene)
    if devices is not None and devices not in (1, "1"):
        from pdjax.devices import pick

        chosen = pick(str(devices))
        if chosen:
            sim = partition.split(sim, chosen)
    check_devices(ck, sim, path)
    if ck is not None and ck.state.deflection is None and sim.config.deflection_axis is not None:
        # a run that did not follow the deflection (metrics.track_deflection = false, or a pdjax from before
        # it) cannot start now: its peak so far is unknown; it goes on as it was
        sim = dataclasses.replace(sim, config=sim.config.replace(deflection_axis=None))
    return run(sim, output=path, dump=dump, resume=ck, **kwargs)
