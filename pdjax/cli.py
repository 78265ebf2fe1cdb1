"""Command line: ``pdjax run``, ``pdjax scenes``, ``pdjax metrics``, ``pdjax plot``, ``pdjax export``,
``pdjax calibrate``."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

_LAUNCH = time.perf_counter()  # the console script imports this module first: launch time, near enough

import numpy as np


def _cmd_scenes(args) -> int:
    from pdjax.scene import builtin_scenes

    for name, desc in builtin_scenes().items():
        print(f"{name:16s} {desc}")
    return 0


def _cmd_run(args) -> int:
    from contextlib import ExitStack

    from pdjax.lammps import is_lammps_script, parse_lammps_script, scene_from_deck
    from pdjax.output.lock import writing
    from pdjax.paths import PathError, output_file, script_inputs
    from pdjax.scene import SceneError, load_scene

    if args.resume is not None:
        return _cmd_resume(args)
    if args.scene is None:
        args.scene = "plate-impact"
    deck = None
    try:
        if is_lammps_script(args.scene):  # a LAMMPS input script (*.in, in.*, or starting with LAMMPS commands)
            deck = parse_lammps_script(args.scene)
            scene = scene_from_deck(deck, args.set)
            print(f"LAMMPS script {args.scene}: {len(deck.commands)} commands read as scene {scene.name}")
            for note in deck.notes:
                print(f"  note: {note}")
            for notice in deck.notices:  # commands read and not acted on, one line each
                print(f"  notice: {notice}")
            for _, text in deck.printed:  # the script's print commands, before the run
                print(text)
        else:
            scene = load_scene(args.scene, args.set)
    except SceneError as e:
        print(f"pdjax: error: {e}", file=sys.stderr)
        return 2
    if args.print_scene:
        print(scene.to_toml())
        return 0
    out = args.output or scene.output.path or f"{scene.name}.h5"
    dump = args.dump or scene.output.dump
    held = ExitStack()  # the output's lock (pdjax.output.lock), for the whole run
    try:  # before any work: a run that cannot write its output, or would write over its input, never starts
        # every file the scene is read from: a LAMMPS script's include files as well as the script
        inputs = (script_inputs(args.scene, deck) if deck is not None
                  else [args.scene] if Path(args.scene).is_file() else [])
        out_opt = "-o/--output" if args.output else "output.path" if scene.output.path else "output (<name>.h5)"
        output_file(out, out_opt, inputs=inputs)
        if dump:
            output_file(dump, "--dump" if args.dump else "output.dump", inputs=inputs, others=[(out_opt, out)])
        held.enter_context(writing(out, out_opt))
        held.enter_context(writing(dump, "--dump"))
    except PathError as e:
        held.close()
        print(f"pdjax: error: {e}", file=sys.stderr)
        return 2
    with held:
        return _run_scene(args, scene, out, dump)


def _cmd_resume(args) -> int:
    from contextlib import ExitStack

    from pdjax.output.lock import writing
    from pdjax.paths import PathError, output_file
    from pdjax.scene import SceneError
    from pdjax.paths import input_file
    from pdjax.simulation import dump_error, resume_dump, resume_scene

    for given, name in ((args.scene, "scene argument"), (args.output, "-o/--output"), (args.print_scene, "--print-scene")):
        if given:
            print(f"pdjax: error: --resume continues the scene stored in {args.resume} and writes to it, so it takes "
                  f"no {name}", file=sys.stderr)
            return 2
    held = ExitStack()
    try:
        input_file(args.resume, "--resume")  # one line for a missing file, a pipe, a name too long
        held.enter_context(writing(args.resume, "--resume"))  # before its resume state is read: a second one is refused
        scene, ck = resume_scene(args.resume, args.set)
        dump = resume_dump(args.resume, ck, args.dump, scene.output.dump)
        output_file(args.resume, "--resume")
        if dump:
            output_file(dump, "--dump" if args.dump else "the run's dump", others=[("--resume", args.resume)])
            held.enter_context(writing(dump, "--dump"))
            why = dump_error(dump, args.resume, ck)  # now, not after compiling
            if why is not None:
                raise PathError(why)
    except (SceneError, PathError) as e:
        held.close()
        print(f"pdjax: error: {e}", file=sys.stderr)
        return 2
    with held:
        if ck is not None and ck.step >= scene.run.steps:
            print(f"{args.resume} is already at step {ck.step}, its run.steps: nothing to do (--set run.steps=N runs it longer)")
            return 0
        where = f"step {ck.step} (frame {ck.frames - 1})" if ck is not None else "the start (it has no frame yet)"
        print(f"resuming {args.resume} from {where} to step {scene.run.steps}")
        return _run_scene(args, scene, args.resume, dump, ck)


def _run_scene(args, scene, out, dump, ck=None) -> int:
    import pdjax
    from pdjax.metrics import nonfinite
    from pdjax.paths import PathError
    from pdjax.scene import SceneError
    from pdjax.simulation import check_devices
    from pdjax.stability import UnstableRunError

    try:
        sim = pdjax.setup(scene)
    except SceneError as e:
        print(f"pdjax: error: {e}", file=sys.stderr)
        return 2
    if args.devices != "1":
        from pdjax import partition
        from pdjax.devices import pick

        try:
            chosen = pick(args.devices)
            if chosen:
                sim = partition.split(sim, chosen)
        except ValueError as e:
            print(f"pdjax: error: --devices: {e}", file=sys.stderr)
            return 2
    try:
        check_devices(ck, sim, out)
    except SceneError as e:
        print(f"pdjax: error: {e}", file=sys.stderr)
        return 2
    c = sim.config
    terms = [t for t, on in (("bonds", c.bonds), ("breakage", c.breakage), ("s0-history", c.s0_history),
                             ("contact", c.contact), ("indenter", c.indenter), ("clamp", c.clamp)) if on]
    if c.breakage and c.damage == "smooth":
        terms[terms.index("breakage")] = f"smooth breakage (w = {scene.damage.width:g})"
    print(f"scene {scene.name}: {sim.n_nodes} nodes, {sim.n_bond_ends} bond ends "
          f"({sim.n_bond_ends / sim.n_nodes:.2f} per node), {int(sim.clamped.sum())} clamped; "
          f"{scene.run.steps} steps of {scene.run.dt:g} s in {c.dtype}; terms: {', '.join(terms)}")
    if c.parallel.nodes is not None:
        dev = c.parallel.nodes.mesh.devices.flat[0].platform
        print(f"  nodes split over {c.parallel.nodes.devices} {dev} devices, {c.parallel.nodes.total // c.parallel.nodes.devices} each"
              + (f" ({c.parallel.nodes.total - c.parallel.nodes.n} inert padding nodes)" if c.parallel.nodes.total > c.parallel.nodes.n else ""))
    try:
        res = pdjax.run(sim, output=out, dump=dump, progress=not args.no_progress, resume=ck)
    except UnstableRunError as e:
        print(f"pdjax: run stopped: {e}", file=sys.stderr)
        return 3
    except (SceneError, PathError) as e:  # pdjax.sanity, once the stability limits are known; a dump that cannot go on
        print(f"pdjax: error: {e}", file=sys.stderr)
        return 2
    bad = nonfinite(positions=np.asarray(res.state.u, float)[:, :sim.n_nodes].T)
    if bad is not None:  # output.stability_check = false let it run on: no numbers to report
        print(f"pdjax: run stopped: at step {res.steps} the {bad} are NaN or infinite: the run went unstable, and its "
              f"metrics mean nothing (frames in {out}); rerun with a smaller run.dt and output.stability_check = true",
              file=sys.stderr)
        return 3
    o, m = res.observables, res.metrics
    listed = (f"{res.contact_builds} contact-list builds, {res.reallocations} reallocations" if c.contact_kernel == "jax"
              else "contact pairs searched at every step")
    print(f"done: {res.steps} steps in {res.wall_s:.1f} s ({res.ms_per_step:.2f} ms/step, compile {res.compile_s:.1f} s, "
          f"{listed})")
    if res.first_step_at is not None:
        print(f"  first step {res.first_step_at - _LAUNCH:.1f} s after launch")
    print(f"  kinetic energy {float(o['kinetic_energy']):.4g} J, bond energy {float(o['bond_energy']):.4g} J, "
          f"indenter work {float(o['indenter_work']):.4g} J, broken bonds {int(o['broken_bonds'])}")
    f = np.asarray(o["indenter_force"])
    print(f"  indenter force ({f[0]:.4g}, {f[1]:.4g}, {f[2]:.4g}) N; pressure (LAMMPS thermo) {float(o['pressure']):.4g}")
    print(f"  perforation radius {m['perforation_radius'] * 1e3:.3f} mm, ejected {m['ejected_fraction']:.4f}, "
          f"mean damage {m['mean_damage']:.4f}")
    print("  back-face deflection " + _deflections(m))
    print(f"  output: {out}" + (f", dump {dump}" if dump else ""))
    return 0


def _deflections(m: dict) -> str:
    """The deflections of a summary line: now, and (when followed at every step) peak and permanent."""
    now = f"{m['back_face_deflection'] * 1e3:.4f} mm now"
    if "peak_deflection" not in m:
        return now + " (metrics.track_deflection = false: no peak or permanent)"
    return (f"{now}, peak {m['peak_deflection'] * 1e3:.4f} mm, permanent {m['permanent_deflection'] * 1e3:.4f} mm "
            "(mean over the last half)")


def _file_error(path: str, e: Exception, code: int = 2) -> int:
    """An output file that cannot be read (exit 2), or a frame without numbers (`pdjax.metrics.NonFinite`,
    exit 3, as a run that went unstable): its name once (read_frame's messages already hold it)."""
    print(f"pdjax: error: {e if str(path) in str(e) else f'{path}: {e}'}", file=sys.stderr)
    return code


def _cmd_metrics(args) -> int:
    from pdjax import metrics
    from pdjax.output.h5md import read_frame

    try:
        fr = read_frame(args.file, args.frame)
        m = {"step": fr["step"], "time": fr["time"], **metrics.of_frame(fr)}
    except metrics.NonFinite as e:
        return _file_error(args.file, e, 3)
    except (OSError, ValueError, KeyError) as e:
        return _file_error(args.file, e)
    if args.json:
        print(json.dumps(m))
    else:
        print(f"{Path(args.file).name}, frame at step {m['step']} (t = {m['time']:.4g} s):")
        print(f"  perforation radius    {m['perforation_radius'] * 1e3:.4f} mm")
        print(f"  back-face deflection  {m['back_face_deflection'] * 1e3:.5f} mm (at this frame)")
        if "peak_deflection" in m:
            start, end = fr["deflection_window"]
            print(f"  peak deflection       {m['peak_deflection'] * 1e3:.5f} mm (steps 0-{end}, every step)")
            print(f"  permanent deflection  {m['permanent_deflection'] * 1e3:.5f} mm (mean over steps {start}-{end})")
        print(f"  ejected fraction      {m['ejected_fraction']:.5f}")
        print(f"  mean damage           {m['mean_damage']:.5f}")
    return 0


def _cmd_calibrate(args) -> int:
    from inverse.cli import run_calibration

    if args.distributed or args.coordinator or args.num_processes is not None or args.process_id is not None:
        from pdjax.distributed import DistributedError, initialize

        try:
            initialize(args.coordinator, args.num_processes, args.process_id)
        except DistributedError as e:
            print(f"pdjax: error: {e}", file=sys.stderr)
            return 2
    return run_calibration(args.targets, args.set, max_iter=args.max_iter, history=args.history, plot=args.plot)


def _cmd_plot(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.backend_bases import FigureCanvasBase

    from pdjax import metrics, plot
    from pdjax.output.h5md import read_frame
    from pdjax.paths import PathError, output_file

    def checked(name: str, option: str) -> Path:
        """``name`` with the .png savefig gives a name without a suffix; PathError before any work."""
        output_file(name, option, inputs=[args.file], example="frame.png")  # a folder ('.', 'new/'), before a suffix
        out = Path(name)
        out = out if out.suffix else out.with_name(out.name + ".png")
        output_file(out, option, inputs=[args.file])
        formats = FigureCanvasBase.get_supported_filetypes()
        if out.suffix[1:].lower() not in formats:
            allowed = ", ".join("." + k for k in sorted(formats))
            raise PathError(f"{option}: {str(out)!r}: {out.suffix!r} is not a picture format matplotlib writes; "
                            f"end the name with one of {allowed} (e.g. .png, .pdf, .svg)")
        return out

    try:
        out = checked(args.output, "-o/--output") if args.output is not None else None
        fr = read_frame(args.file, args.frame)  # -1 the last, -2 the one before ... as Python indexes
        if out is None:
            k = "last" if args.frame == -1 else fr["index"]
            out = checked(str(Path(args.file).with_name(f"{Path(args.file).stem}-frame{k}.png")),
                          "the picture (<file stem>-frame<K>.png)")
        fig = plot.frame_figure(args.file, fr["index"])  # the frame read, even if the run appends more meanwhile
    except PathError as e:
        print(f"pdjax: error: {e}", file=sys.stderr)
        return 2
    except metrics.NonFinite as e:
        return _file_error(args.file, e, 3)
    except (OSError, ValueError, KeyError) as e:
        return _file_error(args.file, e)
    try:
        fig.savefig(out, dpi=120)
    except OSError as e:  # a place output_file cannot foresee (/proc, a full disk)
        print(f"pdjax: error: {'-o/--output' if args.output else 'the picture'}: {str(out)!r} cannot be written "
              f"({e.strerror or e}); choose another place", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0


def _empty_option(args) -> str | None:
    """The option given as '' (a shell variable that was not set): it must not fall back to the default
    name as an option left out does."""
    for attr, option in (("file", "the file argument"), ("scene", "the scene argument (a name or a file)"), ("output", "-o/--output"),
                         ("dump", "--dump"), ("resume", "--resume"), ("targets", "the calibration file"),
                         ("history", "--history"), ("plot", "--plot")):
        value = getattr(args, attr, None)
        if isinstance(value, str) and not value.strip():
            return option
    return None


def _cmd_export(args) -> int:
    from pdjax.output.xdmf import write_xdmf
    from pdjax.paths import PathError, input_file, output_file

    try:
        input_file(args.file, "the file argument")
        out = args.output if args.output is not None else str(Path(args.file).with_suffix(".xdmf"))
        option = "-o/--output" if args.output is not None else "the description (<file stem>.xdmf)"
        output_file(out, option, inputs=[args.file], example="run.xdmf")
        if Path(out).suffix.lower() not in (".xdmf", ".xmf"):
            raise PathError(f"{option}: {out!r}: ParaView and VisIt open XDMF by its suffix; end the name with "
                            ".xdmf (or .xmf)")
        written = write_xdmf(args.file, out)
    except PathError as e:
        print(f"pdjax: error: {e}", file=sys.stderr)
        return 2
    except (OSError, ValueError) as e:
        return _file_error(args.file, e)
    print(f"wrote {written} (open it in ParaView; it reads the frames from {args.file}, which stays beside it)")
    return 0


def main(argv: list[str] | None = None) -> int:
    import pdjax

    pdjax.enable_x64()  # an application that runs float64 scenes: it asks for 64-bit JAX itself
    ap = argparse.ArgumentParser(prog="pdjax", description="Differentiable peridynamics impact simulations (JAX).")
    sub = ap.add_subparsers(dest="cmd")
    r = sub.add_parser("run", help="run a scene (default: plate-impact)")
    r.add_argument("scene", nargs="?", help="built-in scene name, a TOML file or a LAMMPS script (default plate-impact)")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scene field, e.g. --set material.alpha=0.25 --set indenter.velocity=[0,-200,0]")
    r.add_argument("-o", "--output", help="HDF5 (H5MD) output file; default <scene name>.h5")
    r.add_argument("--dump", help="also write a LAMMPS text dump (id type x y z c_damage)")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument("--resume", metavar="FILE.h5", help="continue the run written to FILE.h5 from its last complete frame "
                   "(after Ctrl-C, a crash or a kill); --set run.steps=N runs it longer")
    r.add_argument("--print-scene", action="store_true", help="print the scene (overrides applied) and exit")
    r.add_argument("--devices", default="1", metavar="N|all",
                   help="split the plate's nodes over the first N devices, or all (default 1); the same trajectory")
    sub.add_parser("scenes", help="list the built-in scenes")
    m = sub.add_parser("metrics", help="perforation radius, deflection, ejected fraction of an output file")
    m.add_argument("file")
    m.add_argument("--frame", type=int, default=-1, help="frame index (default: the last)")
    m.add_argument("--json", action="store_true")
    pl = sub.add_parser("plot", help="damage map and cross-section of one frame of an output file, as a PNG")
    pl.add_argument("file")
    pl.add_argument("--frame", type=int, default=-1, help="frame index (default: the last)")
    pl.add_argument("-o", "--output", help="PNG file; default <file stem>-frame<K>.png")
    ex = sub.add_parser("export", help="an XDMF description of an output file, for ParaView (no data copied)")
    ex.add_argument("file")
    ex.add_argument("-o", "--output", help="XDMF file; default <file stem>.xdmf beside it")
    c = sub.add_parser("calibrate", help="fit s00, alpha (or other parameters) to measured perforation radii")
    c.add_argument("targets", help="calibration TOML file (scene, parameters, [[target]] measurements)")
    c.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scene field")
    c.add_argument("--max-iter", type=int, help="iteration limit (overrides optimizer.max_iter)")
    c.add_argument("--history", help="history file (JSON); default <targets stem>-history.json")
    c.add_argument("--plot", help="plot of loss and parameters (PNG); default <targets stem>.png")
    c.add_argument("--distributed", action="store_true", help="one of several processes (jax.distributed): from "
                   "PDJAX_COORDINATOR, PDJAX_NUM_PROCESSES, PDJAX_PROCESS_ID, or a cluster JAX detects (SLURM); "
                   "the batch is split over every process's devices, the first process writes the output")
    c.add_argument("--coordinator", metavar="HOST:PORT", help="with --distributed: process 0's address")
    c.add_argument("--num-processes", type=int, help="with --distributed: how many processes")
    c.add_argument("--process-id", type=int, help="with --distributed: this process's id, 0..N-1")
    args = ap.parse_args(argv)
    if args.cmd is None:  # a usage error, as argparse's own: exit 2, the help on stderr
        ap.print_help(sys.stderr)
        print("pdjax: error: give a command: run, scenes, metrics, plot, export or calibrate", file=sys.stderr)
        return 2
    empty = _empty_option(args)
    if empty is not None:
        print(f"pdjax: error: {empty}: the path is empty; give a file name", file=sys.stderr)
        return 2
    cmd = {"run": _cmd_run, "scenes": _cmd_scenes, "metrics": _cmd_metrics, "plot": _cmd_plot,
           "export": _cmd_export, "calibrate": _cmd_calibrate}[args.cmd]
    from pdjax.interrupt import once

    with once():  # a second SIGINT (to the process group, from a wrapper) must not cut the first's handling
        try:
            return cmd(args)
        except KeyboardInterrupt as e:  # Ctrl-C: one line; a run's file is complete up to its last frame
            from pdjax.interrupt import Interrupted

            what = str(e) if isinstance(e, Interrupted) else "interrupted before the run wrote anything"
            print(f"pdjax: {what if args.cmd == 'run' or isinstance(e, Interrupted) else 'interrupted'}", file=sys.stderr)
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(130)  # 128 + SIGINT; now, without waiting for a compilation still going in its thread
        except BrokenPipeError:  # `pdjax metrics F.h5 | head -1`: the reader left; no traceback for that
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # Python flushes stdout at exit
            return 141  # 128 + SIGPIPE, what a shell reports for a command killed by it


if __name__ == "__main__":
    sys.exit(main())
