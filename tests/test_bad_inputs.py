"""Bad input, one case at a time, as a new user would make it: every case stops with the exit code the
README promises (2: bad input), prints one message that names what is wrong, raises nothing (no
traceback), and writes nothing over an input. Each case runs the command line in-process."""

import pytest

from pdjax.cli import main

CAL = """scene = "plate-impact"
set = ["target.radius=0.004", "clamp.0.radius=0.003", "run.steps=20"]
[parameters]
{params}
[[target]]
speed = {speed}
perforation_radius = 1e-3
"""
GOOD_PARAMS = "s00 = { init = 0.006 }"
# calibration files with one bad setting each: name -> (top-level lines, [parameters] and the tables after
# it, lines of the [[target]])
BAD_CALS = {
    "steps-huge": ("steps = 1000000000000", GOOD_PARAMS, ""),
    "residual-steps-huge": ("residual_steps = 1000000000000", GOOD_PARAMS, ""),
    "survey-huge": ("survey = 1000000000", GOOD_PARAMS, ""),
    "survey-negative": ("survey = -1", GOOD_PARAMS, ""),
    "impact-points-zero": ("impact_points = 0", GOOD_PARAMS, ""),
    "s00-lower-negative": ("", "s00 = { init = 0.006, lower = -1.0, upper = 1.0 }", ""),
    "s00-upper-negative": ("", "s00 = { init = -0.5, lower = 0.0, upper = -0.1 }", ""),
    "alpha-upper-above-one": ("", "alpha = { init = 0.5, lower = 0.0, upper = 2.0 }", ""),
    "alpha-lower-negative": ("", "alpha = { init = 0.2, lower = -0.5, upper = 0.9 }", ""),
    "upper-without-lower": ("", "indenter_center = { init = 0.0, upper = 1.0 }", ""),
    "truth-not-calibrated": ("", GOOD_PARAMS + "\n[truth]\nalpha = 0.25", ""),
    "truth-negative": ("", GOOD_PARAMS + "\n[truth]\ns00 = -0.006", ""),
    "tol-inf": ("", GOOD_PARAMS + "\n[optimizer]\ntol = inf", ""),
    "loss-tol-nan": ("", GOOD_PARAMS + "\n[optimizer]\nloss_tol = nan", ""),
    "roughness-inf": ("", GOOD_PARAMS + "\n[optimizer]\nroughness = inf", ""),
    "learning-rate-inf": ("", GOOD_PARAMS + "\n[optimizer]\nmethod = 'adam'\nlearning_rate = inf", ""),
    "damping-negative": ("", GOOD_PARAMS + "\n[optimizer]\ndamping = -1.0", ""),
    "jacobian-every-negative": ("", GOOD_PARAMS + "\n[optimizer]\njacobian_every = -1", ""),
    "max-iter-negative": ("", GOOD_PARAMS + "\n[optimizer]\nmax_iter = -5", ""),
    "radius-sigma-inf": ("", GOOD_PARAMS, "radius_sigma = inf"),
    "radius-sigma-negative": ("", GOOD_PARAMS, "radius_sigma = -1e-4"),
    "target-sets-calibrated": ("", GOOD_PARAMS, "s00 = 0.005"),
    "target-density-negative": ("", GOOD_PARAMS, "density = -5.0"),
    "target-speed-inf": ("", GOOD_PARAMS, "speed = inf"),
    "target-crawls": ("", GOOD_PARAMS, "speed = 1e-6"),  # hole_steps, the default horizon: ~1e11 steps
    "target-label-number": ("", GOOD_PARAMS, "label = 3"),
    "history-steps-huge": ("", GOOD_PARAMS, "absorbed_energy_history = [0.1, 0.2]\nhistory_steps = [10, 100000000000]"),
    "speed-and-velocity": ("", GOOD_PARAMS, "indenter_velocity = -300.0"),
    # start values without default bounds get the same physical checks as bounds
    "density-init-negative": ("", "density = { init = -2700.0 }", ""),
    "dt-init-zero": ("", "dt = { init = 0.0 }", ""),
    "width-init-above-one": ("", "damage_width = { init = 1.5 }", ""),
}


@pytest.fixture
def files(tmp_path, monkeypatch):
    """A folder with a scene file, a plain file, a non-UTF-8 file, broken TOML, a small output file and
    calibration files; the commands run inside it."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "scene.toml").write_text('name = "mine"\n' + open(_builtin("paper-table1")).read().split("\n", 1)[1])
    (tmp_path / "plain").write_text("not a folder\n")
    (tmp_path / "latin1.toml").write_bytes('name = "d\xe9j\xe0"\n'.encode("latin-1"))
    (tmp_path / "broken.toml").write_text("[material\ndensity = \n")
    (tmp_path / "notes.h5").write_text("plain text, not HDF5\n")
    (tmp_path / "sub").mkdir()
    _started_run(tmp_path / "started.h5")
    import h5py

    with h5py.File(tmp_path / "other.h5", "w") as f:
        f["x"] = [1, 2, 3]
    (tmp_path / "cal.toml").write_text(CAL.format(params=GOOD_PARAMS, speed=300.0))
    (tmp_path / "cal-latin1.toml").write_bytes(CAL.format(params="# \xe9\n" + GOOD_PARAMS, speed=300.0).encode("latin-1"))
    for name, params in {"alpha15": "alpha = { init = 1.5 }", "s00neg": "s00 = { init = -0.001 }",
                         "swapped": "s00 = { init = 0.006, lower = 0.007, upper = 0.005 }",
                         "outside": "s00 = { init = 0.006, upper = 0.005 }",
                         "unknown": "stiffness = { init = 1e19 }", "notable": "s00 = 0.006\nalpha = [1, 2]"}.items():
        (tmp_path / f"cal-{name}.toml").write_text(CAL.format(params=params, speed=300.0))
    (tmp_path / "cal-negative-speed.toml").write_text(CAL.format(params=GOOD_PARAMS, speed=-200.0))
    (tmp_path / "cal-notargets.toml").write_text(CAL.split("[[target]]")[0].format(params=GOOD_PARAMS))
    (tmp_path / "cal-field.toml").write_text("colour = 'red'\n" + CAL.format(params=GOOD_PARAMS, speed=300.0))
    for name, (top, params, target) in BAD_CALS.items():
        text = top + "\n" + CAL.format(params=params, speed=300.0) + target + "\n"
        if target.startswith("speed"):  # the target's own speed instead of the template's
            text = text.replace("speed = 300.0\n", "")
        (tmp_path / f"cal-{name}.toml").write_text(text)
    (tmp_path / "deep.toml").write_text("x = " + "[" * 3000 + "]" * 3000 + "\n")  # tomllib recurses per level
    (tmp_path / "cal-own-scene.toml").write_text('scene = "scene.toml"\nset = ["run.steps=20"]\n[parameters]\n'
                                                 f"{GOOD_PARAMS}\n[[target]]\nperforation_radius = 1e-3\n")
    _lammps_files(tmp_path)
    return tmp_path


def _lammps_files(tmp_path):
    """LAMMPS scripts that are not text: binary bytes, Latin-1, and a script that includes the binary one."""
    (tmp_path / "binary.in").write_bytes(bytes(range(256)) * 4)
    (tmp_path / "latin1.in").write_bytes("units si\n# d\xe9j\xe0\n".encode("latin-1"))
    (tmp_path / "includes-binary.in").write_text("units si\ninclude binary.in\n")
    (tmp_path / "includes-folder.in").write_text("units si\ninclude sub\n")
    (tmp_path / "deep-formula.in").write_text("variable w equal " + "(" * 40 + "2" + ")" * 40 + "\nprint '${w}'\n")
    (tmp_path / "inf-timestep.in").write_text("units si\ntimestep 1e400\n")
    metres = 1000 * 0.0005  # 2001^3 lattice points in the block: about a terabyte to fill
    huge = LAMMPS_PLATE.replace("-8 8 -4 0 -8 8", f"-{metres} {metres} " * 3 + "units box")
    (tmp_path / "huge-block.in").write_text(huge)


# a small LAMMPS plate, 17 x 5 x 17 lattice points, for scripts with one bad setting
LAMMPS_PLATE = """units si
boundary s s s
atom_style peri
lattice sc 0.0005
region plate block -8 8 -4 0 -8 8
create_box 1 plate
create_atoms 1 region plate
pair_style peri/pmb
pair_coeff * * 7.8092e22 0.0015001 0.00627 0.25
set group all density 2700
set group all volume 1.25e-10
fix 1 all nve
compute d all damage/atom
timestep 1e-7
run 5
"""


def _started_run(path):
    """The file of a plate-impact run stopped before its first frame (as Ctrl-C during compilation leaves it)."""
    import numpy as np

    from pdjax.output.h5md import H5MDWriter
    from pdjax.scene import load_scene

    H5MDWriter(path, reference_position=np.zeros((1, 3)), clamped=np.zeros(1, bool),
               scene_toml=load_scene("plate-impact").to_toml(), attrs={}).close()


def _builtin(name):
    from importlib import resources

    return resources.files("pdjax.scenes").joinpath(f"{name}.toml")


ONE = ["--set", "run.steps=1", "--no-progress"]  # should a case slip through, its run is short
REDUCED = ["--set", "target.radius=0.004", "--set", "clamp.0.radius=0.003"]  # plate-impact's plate, 2,400 nodes

CASES = [
    # --- the scene to run ---
    ("empty scene path", ["run", ""], ["scene", "empty"]),
    ("scene is a folder", ["run", "sub"], ["'sub'", "directory"]),
    ("missing scene file", ["run", "nothere.toml"], ["'nothere.toml'", "does not exist"]),
    ("unknown built-in scene", ["run", "plate-impactt"], ["plate-impactt", "built-in scenes"]),
    ("scene not UTF-8", ["run", "latin1.toml"], ["latin1.toml", "UTF-8", "line 1"]),
    ("scene not TOML", ["run", "broken.toml"], ["broken.toml", "not valid TOML"]),
    # --- where the run writes ---
    ("output in a missing folder", ["run", "-o", "nowhere/x.h5", *ONE], ["-o/--output", "'nowhere'", "does not exist"]),
    ("output is a folder", ["run", "-o", "sub", *ONE], ["-o/--output", "directory"]),
    ("output under a plain file", ["run", "-o", "plain/x.h5", *ONE], ["-o/--output", "'plain'", "a file, not a folder"]),
    ("output is the scene file", ["run", "scene.toml", "-o", "scene.toml", *ONE], ["scene.toml", "input", "destroy"]),
    ("output and dump the same", ["run", "-o", "r.h5", "--dump", "r.h5", *ONE], ["--dump", "-o/--output", "same file"]),
    ("output and dump the same, spelt apart", ["run", "-o", "r.h5", "--dump", "./sub/../r.h5", *ONE], ["same file"]),
    ("dump in a missing folder", ["run", "--dump", "nowhere/d.txt", *ONE], ["--dump", "does not exist"]),
    ("dump is a folder", ["run", "--dump", "sub", *ONE], ["--dump", "directory"]),
    ("output.path in a missing folder", ["run", "--set", "output.path=nowhere/x.h5", *ONE], ["output.path", "does not exist"]),
    ("output.dump under a file", ["run", "--set", "output.dump=plain/d.txt", *ONE], ["output.dump", "not a folder"]),
    ("name that climbs out", ["run", "--set", "name=../escape", *ONE], ["'name'", "../escape", "plain name", "'/'"]),
    ("name with a folder", ["run", "--set", "name=runs/a", *ONE], ["'name'", "plain name"]),
    ("name '..'", ["run", "--set", "name=..", *ONE], ["'name'", "plain name"]),
    ("empty name", ["run", "--set", 'name=""', *ONE], ["'name'", "plain name"]),
    # --- overrides ---
    ("override below a value", ["run", "--set", "run.dt.x=1"], ["run.dt.x", "'run.dt' is a value", "not a table"]),
    ("override two below a value", ["run", "--set", "material.s00.a.b=1"], ["material.s00", "not a table"]),
    ("override without '='", ["run", "--set", "run.steps"], ["run.steps", "key=value"]),
    ("override index beyond the list", ["run", "--set", "clamp.5.radius=0.001"], ["clamp.5.radius", "not an index"]),
    ("override index not a number", ["run", "--set", "clamp.x.radius=0.001"], ["clamp.x.radius", "not an index"]),
    ("override of a list without index", ["run", "--set", "clamp.radius=0.001"], ["clamp.radius", "index"]),
    # --- problems too large for the machine ---
    ("spacing far too fine", ["run", "--set", "lattice.spacing=2e-5"], ["lattice.spacing", "2e-05", "GiB", "coarser"]),
    ("horizon far too wide", ["run", "--set", "lattice.spacing=1e-4", "--set", "material.horizon=0.01"],
     ["material.horizon", "GiB"]),
    # --- physics that makes a run meaningless (pdjax.sanity) ---
    ("clamp region selecting nothing", ["run", "--set", "clamp.0.radius=0.02"], ["'clamp.0'", "selects none"]),
    ("steps beyond run.max_steps", ["run", "--set", "run.steps=1000000000000"], ["run.steps", "run.max_steps"]),
    ("float32 time step below its range", ["run", "--set", "run.dtype=float32", "--set", "run.dt=1e-40"],
     ["run.dt", "1e-40", "float32", "float64"]),
    ("density whose limits are NaN", ["run", "--set", "material.density=1e308", *ONE],
     ["material.density", "1e+308", "stability limit comes out nan"]),
    # --- scene values ---
    ("density zero", ["run", "--set", "material.density=0"], ["material.density", "0"]),
    ("density negative", ["run", "--set", "material.density=-2700"], ["material.density", "-2700"]),
    ("density a word", ["run", "--set", "material.density=heavy"], ["material.density", "heavy"]),
    ("horizon zero", ["run", "--set", "material.horizon=0"], ["material.horizon"]),
    ("s00 negative", ["run", "--set", "material.s00=-0.006"], ["material.s00", "-0.006"]),
    ("alpha above one", ["run", "--set", "material.alpha=1.5"], ["material.alpha", "1.5"]),
    ("alpha negative", ["run", "--set", "material.alpha=-0.1"], ["material.alpha", "-0.1"]),
    ("spacing zero", ["run", "--set", "lattice.spacing=0"], ["lattice.spacing"]),
    ("dt zero", ["run", "--set", "run.dt=0"], ["run.dt"]),
    ("dt negative", ["run", "--set", "run.dt=-1e-7"], ["run.dt", "-1e-07"]),
    ("steps zero", ["run", "--set", "run.steps=0"], ["run.steps", "positive integer"]),
    ("steps fractional", ["run", "--set", "run.steps=1.5"], ["run.steps", "1.5"]),
    ("output_every zero", ["run", "--set", "run.output_every=0"], ["run.output_every"]),
    ("set-up at a negative step", ["run", "--set", "run.setup_at=[-5]"], ["run.setup_at", "[-5]", "integers >= 0"]),
    ("set-up steps not a list", ["run", "--set", "run.setup_at=25"], ["run.setup_at", "list of step numbers"]),
    ("dtype float16", ["run", "--set", "run.dtype=float16"], ["run.dtype", "float16", "float32"]),
    ("arithmetic unknown", ["run", "--set", "run.arithmetic=exact"], ["run.arithmetic", "exact"]),
    ("stiffness zero", ["run", "--set", "indenter.stiffness=0"], ["indenter.stiffness"]),
    ("indenter radius negative", ["run", "--set", "indenter.radius=-0.001"], ["indenter.radius"]),
    ("velocity of two components", ["run", "--set", "indenter.velocity=[0,-300]"], ["indenter.velocity"]),
    ("target shape unknown", ["run", "--set", "target.shape=cone"], ["target.shape", "cone"]),
    ("damage model unknown", ["run", "--set", "damage.model=soft"], ["damage.model", "soft"]),
    ("smooth width one", ["run", "--set", "damage.width=1.0"], ["damage.width", "0 < width < 1"]),
    ("unknown section", ["run", "--set", "materials.density=1"], ["materials"]),
    ("unknown field", ["run", "--set", "material.colour=1"], ["colour"]),
    # --- reading output files ---
    ("metrics of a missing file", ["metrics", "none.h5"], ["none.h5"]),
    ("metrics of a folder", ["metrics", "sub"], ["sub"]),
    ("metrics of a text file", ["metrics", "notes.h5"], ["notes.h5"]),
    ("plot of a missing file", ["plot", "none.h5"], ["none.h5"]),
    ("plot into a missing folder", ["plot", "notes.h5", "-o", "nowhere/p.png"], ["-o/--output", "does not exist"]),
    ("plot over its input", ["plot", "notes.h5", "-o", "notes.h5"], ["notes.h5", "input"]),
    # --- resuming a run ---
    ("resume a missing file", ["run", "--resume", "none.h5"], ["--resume", "none.h5", "does not exist"]),
    ("resume a text file", ["run", "--resume", "notes.h5"], ["notes.h5", "not an HDF5 file"]),
    ("resume an HDF5 file pdjax did not write", ["run", "--resume", "other.h5"], ["other.h5", "not a pdjax output"]),
    ("resume with a scene as well", ["run", "plate-impact", "--resume", "started.h5"], ["--resume", "no scene argument"]),
    ("resume into another output", ["run", "--resume", "started.h5", "-o", "x.h5"], ["--resume", "-o/--output"]),
    ("resume with other physics", ["run", "--resume", "started.h5", "--set", "material.alpha=0.1"],
     ["material.alpha", "keeps its scene", "run.steps"]),
    ("resume to fewer steps than done", ["run", "--resume", "started.h5", "--set", "run.steps=0"], ["run.steps"]),
    ("resume writing the dump over the run", ["run", "--resume", "started.h5", "--dump", "started.h5"],
     ["--dump", "--resume"]),
    # --- calibration files ---
    ("calibration file missing", ["calibrate", "none.toml"], ["none.toml"]),
    ("calibration file a folder", ["calibrate", "sub"], ["'sub'", "directory"]),
    ("calibration file not UTF-8", ["calibrate", "cal-latin1.toml"], ["cal-latin1.toml", "UTF-8"]),
    ("calibration file not TOML", ["calibrate", "broken.toml"], ["broken.toml", "TOML"]),
    ("alpha starts outside (0, 1)", ["calibrate", "cal-alpha15.toml"], ["parameters.alpha.init", "1.5"]),
    ("s00 starts negative", ["calibrate", "cal-s00neg.toml"], ["parameters.s00.init", "-0.001"]),
    ("lower above upper", ["calibrate", "cal-swapped.toml"], ["parameters.s00", "lower < upper"]),
    ("start above the upper bound", ["calibrate", "cal-outside.toml"], ["parameters.s00.init", "inside its bounds"]),
    ("parameter pdjax cannot vary", ["calibrate", "cal-unknown.toml"], ["parameters.stiffness", "allowed"]),
    ("parameter not a table", ["calibrate", "cal-notable.toml"], ["parameters.alpha"]),
    ("no targets", ["calibrate", "cal-notargets.toml"], ["[[target]]"]),
    ("unknown top-level field", ["calibrate", "cal-field.toml"], ["colour"]),
    ("a negative speed", ["calibrate", "cal-negative-speed.toml"], ["speed", "-200"]),
    ("history into a missing folder", ["calibrate", "cal.toml", "--history", "nowhere/h.json"],
     ["--history", "does not exist"]),
    ("history over the calibration file", ["calibrate", "cal.toml", "--history", "cal.toml"], ["--history", "input"]),
    ("plot and history the same", ["calibrate", "cal.toml", "--history", "h.json", "--plot", "h.json"],
     ["--plot", "--history", "same file"]),
    ("plot into a folder", ["calibrate", "cal.toml", "--plot", "sub"], ["--plot", "directory"]),
    # --- calibration settings out of range: refused by the checks, before any model is built ---
    ("calibration steps beyond run.max_steps", ["calibrate", "cal-steps-huge.toml"],
     ["steps = 1000000000000", "run.max_steps = 10000000"]),
    ("residual_steps beyond run.max_steps", ["calibrate", "cal-residual-steps-huge.toml"],
     ["residual_steps = 1000000000000", "run.max_steps"]),
    ("default horizon beyond run.max_steps", ["calibrate", "cal-target-crawls.toml"],
     ["steps (its default", "hole_steps", "run.max_steps"]),
    ("survey of a billion points", ["calibrate", "cal-survey-huge.toml"], ["survey = 1000000000", "0 to 1024"]),
    ("survey negative", ["calibrate", "cal-survey-negative.toml"], ["survey = -1", "0 to 1024"]),
    ("impact_points zero", ["calibrate", "cal-impact-points-zero.toml"], ["impact_points = 0", "1 to 64"]),
    ("s00 lower bound negative", ["calibrate", "cal-s00-lower-negative.toml"],
     ["parameters.s00.lower = -1.0", "[0, inf]"]),
    ("s00 upper bound negative", ["calibrate", "cal-s00-upper-negative.toml"],
     ["parameters.s00.upper = -0.1", "[0, inf]"]),
    ("alpha upper bound above one", ["calibrate", "cal-alpha-upper-above-one.toml"],
     ["parameters.alpha.upper = 2.0", "[0, 1]"]),
    ("alpha lower bound negative", ["calibrate", "cal-alpha-lower-negative.toml"],
     ["parameters.alpha.lower = -0.5", "[0, 1]"]),
    ("upper bound without a lower one", ["calibrate", "cal-upper-without-lower.toml"],
     ["parameters.indenter_center", "upper = 1.0", "finite lower"]),
    ("truth of a parameter not calibrated", ["calibrate", "cal-truth-not-calibrated.toml"],
     ["truth.alpha", "not calibrated", "s00"]),
    ("truth outside the parameter's range", ["calibrate", "cal-truth-negative.toml"], ["truth.s00 = -0.006", "> 0"]),
    ("tolerance infinite", ["calibrate", "cal-tol-inf.toml"], ["optimizer.tol = inf", "finite"]),
    ("loss tolerance NaN", ["calibrate", "cal-loss-tol-nan.toml"], ["optimizer.loss_tol = nan", "number"]),
    ("roughness infinite", ["calibrate", "cal-roughness-inf.toml"], ["optimizer.roughness = inf", "finite"]),
    ("learning rate infinite", ["calibrate", "cal-learning-rate-inf.toml"],
     ["optimizer.learning_rate = inf", "finite number > 0"]),
    ("damping negative", ["calibrate", "cal-damping-negative.toml"], ["optimizer.damping = -1.0", ">= 0"]),
    ("jacobian_every negative", ["calibrate", "cal-jacobian-every-negative.toml"],
     ["optimizer.jacobian_every = -1", ">= 0"]),
    ("max_iter negative in the file", ["calibrate", "cal-max-iter-negative.toml"], ["optimizer.max_iter = -5", ">= 0"]),
    ("--max-iter negative", ["calibrate", "cal.toml", "--max-iter", "-1"], ["--max-iter = -1", ">= 0"]),
    ("radius sigma infinite", ["calibrate", "cal-radius-sigma-inf.toml"], ["radius_sigma = inf", "finite"]),
    ("radius sigma negative", ["calibrate", "cal-radius-sigma-negative.toml"], ["radius_sigma = -0.0001", "> 0"]),
    ("target sets a calibrated parameter", ["calibrate", "cal-target-sets-calibrated.toml"],
     ["target 1", "s00 = 0.005", "calibrated", "not both"]),
    ("target density negative", ["calibrate", "cal-target-density-negative.toml"], ["density = -5.0", "> 0"]),
    ("target speed infinite", ["calibrate", "cal-target-speed-inf.toml"], ["speed = inf", "finite"]),
    ("target label a number", ["calibrate", "cal-target-label-number.toml"], ["label = 3", "string"]),
    ("energy history beyond run.max_steps", ["calibrate", "cal-history-steps-huge.toml"],
     ["history_steps reach step 100000000000", "run.max_steps"]),
    ("target with speed and velocity", ["calibrate", "cal-speed-and-velocity.toml"],
     ["speed and indenter_velocity", "give one"]),
    # --- where a calibration writes ---
    ("history over the calibration's scene file", ["calibrate", "cal-own-scene.toml", "--history", "scene.toml"],
     ["--history", "scene.toml", "input"]),
    ("plot over the calibration's scene file", ["calibrate", "cal-own-scene.toml", "--plot", "scene.toml"],
     ["--plot", "scene.toml", "input"]),
    ("history named .h5", ["calibrate", "cal.toml", "--history", "fit.h5"],
     ["--history", "'fit.h5'", "JSON", "fit.json"]),
    ("history into a folder", ["calibrate", "cal.toml", "--history", "sub"],
     ["--history", "directory", "sub/fit-history.json"]),
    ("plot named .h5", ["calibrate", "cal.toml", "--plot", "p.h5"], ["--plot", "'p.h5'", ".png", "p.png"]),
    # --- several processes (refused before JAX is asked to join) ---
    ("coordinator port out of range", ["calibrate", "cal.toml", "--coordinator", "localhost:99999",
                                       "--num-processes", "2", "--process-id", "0"],
     ["coordinator = 'localhost:99999'", "1 to 65535"]),
    ("coordinator port not a number", ["calibrate", "cal.toml", "--coordinator", "localhost:http",
                                       "--num-processes", "2", "--process-id", "0"],
     ["coordinator = 'localhost:http'", "1 to 65535"]),
    ("coordinator without a host", ["calibrate", "cal.toml", "--coordinator", ":12355",
                                    "--num-processes", "2", "--process-id", "0"],
     ["coordinator = ':12355'", "host:port"]),
    ("no processes", ["calibrate", "cal.toml", "--coordinator", "localhost:12355", "--num-processes", "0",
                      "--process-id", "0"], ["num_processes = 0", ">= 1"]),
    ("process id negative", ["calibrate", "cal.toml", "--coordinator", "localhost:12355", "--num-processes", "2",
                             "--process-id", "-1"], ["process_id = -1", "0..1"]),
    # --- LAMMPS scripts that are not text ---
    ("LAMMPS script of binary bytes", ["run", "binary.in"], ["binary.in", "not a text file"]),
    ("LAMMPS script not UTF-8", ["run", "latin1.in"], ["latin1.in", "UTF-8", "line 2"]),
    ("LAMMPS include of a binary file", ["run", "includes-binary.in"], ["include binary.in", "not a text file"]),
    # --- settings checked before any work, at a bounded cost ---
    ("target of zero thickness", ["run", "--set", "target.lo=-0.001", "--set", "target.hi=-0.001", *ONE],
     ["'target.lo' = -0.001", "'target.hi' = -0.001", "zero thickness"]),
    ("indenter faster than any impact", ["run", "--set", "indenter.velocity=[0,-3e7,0]", *ONE],
     ["indenter.velocity", "3e+07 m/s", "100000 m/s"]),
    ("initial velocity faster than any impact", ["run", "--set", 'velocity=[{kind="set",value=[2e5,0,0]}]', *ONE],
     ["velocity[0].value", "100000 m/s"]),
    ("node volume at the edge of floating point", ["run", "--set", "lattice.volume=1e290", *ONE],
     ["lattice.volume", "1e+290", "1e+30 times the lattice cell"]),
    ("time step far above the stability limit", ["run", *REDUCED, "--set", "run.dt=1e-3", *ONE],
     ["run.dt", "0.001", "1000 times the sharp stability limit", "use run.dt <="]),
    ("contact rows beyond memory", ["run", *REDUCED, "--set", "contact.capacity=100000000000", *ONE],
     ["contact.capacity", "GiB", "memory"]),
    ("contact cells beyond memory", ["run", *REDUCED, "--set", "contact.cell_capacity=100000000000", *ONE],
     ["contact.cell_capacity", "GiB", "memory"]),
    ("override index a superscript digit", ["run", "--set", "clamp.\u00b3.radius=0.001", *ONE],
     ["clamp.\u00b3.radius", "not an index"]),
    ("override index a fullwidth digit", ["run", "--set", "clamp.\uff10.radius=0.001", *ONE],
     ["clamp.\uff10.radius", "not an index"]),
    ("node type beyond the type tables", ["run", "--set", 'types=[{shape="sphere",center=[0,0,0],radius=0.001,'
                                                         'type=4000000}]'], ["types[0].type", "1 to 1000"]),
    ("pair type beyond the type tables",
     ["run", "--set", "pair=[{types=[1,9999999],micromodulus=7.8e22,horizon=0.0015,s00=0.006}]"],
     ["pair[0].types", "1 to 1000"]),
    ("scene file nested too deeply", ["run", "deep.toml"], ["deep.toml", "too deeply"]),
    ("override value nested too deeply", ["run", "--set", "x=" + "[" * 3000 + "]" * 3000],
     ["override x", "too deeply"]),
    ("calibration file nested too deeply", ["calibrate", "deep.toml"], ["deep.toml", "too deeply"]),
    ("density starts negative", ["calibrate", "cal-density-init-negative.toml"],
     ["parameters.density.init = -2700.0", "> 0"]),
    ("dt starts at zero", ["calibrate", "cal-dt-init-zero.toml"], ["parameters.dt.init = 0.0", "> 0"]),
    ("damage width starts above one", ["calibrate", "cal-width-init-above-one.toml"],
     ["parameters.damage_width.init = 1.5", "0 < x < 1"]),
    ("LAMMPS include of a folder", ["run", "includes-folder.in"], ["include sub", "a folder"]),
    ("LAMMPS formula nested too deeply", ["run", "deep-formula.in"], ["line 2", "variable 'w' (line 1)", "32 levels"]),
    ("LAMMPS timestep beyond double precision", ["run", "inf-timestep.in"], ["line 2", "timestep", "1e400", "finite"]),
    ("LAMMPS region too large to fill", ["run", "huge-block.in"], ["line 7", "create_atoms", "region plate", "GiB",
                                                                   "memory"]),
]


@pytest.mark.parametrize("argv,words", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_stops_with_a_message(files, capsys, argv, words):
    before = {p.name: p.read_bytes() for p in files.iterdir() if p.is_file()}
    rc = main(argv)  # an exception here is the traceback a user would see
    err = capsys.readouterr().err
    assert rc == 2, f"exit {rc}, stderr: {err}"
    assert "Traceback" not in err
    # the one-time note of a first build of the compiled kernels (each test worker has its own cache) is not an error
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("pdjax: building the compiled kernels")]
    assert len(lines) == 1 and lines[0].startswith("pdjax: error: "), err
    for w in words:
        assert w in lines[0], f"{w!r} not in: {lines[0]}"
    after = {p.name: p.read_bytes() for p in files.iterdir() if p.is_file()}
    assert after == before, "a bad input changed or created files"


def test_there_are_enough_cases():
    assert len(CASES) >= 60 and len({c[0] for c in CASES}) == len(CASES)


def _one_error(capsys) -> str:
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("pdjax: error: ") and "Traceback" not in err, err
    return lines[0]


@pytest.mark.parametrize("env, words", [
    ({"PDJAX_COORDINATOR": "localhost:12355", "PDJAX_NUM_PROCESSES": "two", "PDJAX_PROCESS_ID": "0"},
     ["PDJAX_NUM_PROCESSES = 'two'", "integer >= 1"]),
    ({"PDJAX_COORDINATOR": "localhost:12355", "PDJAX_NUM_PROCESSES": "2", "PDJAX_PROCESS_ID": "2"},
     ["PDJAX_PROCESS_ID = 2", "0..1"]),
    ({"PDJAX_DISTRIBUTED_TIMEOUT": "0"}, ["PDJAX_DISTRIBUTED_TIMEOUT = 0", "integer >= 1"]),
])
def test_distributed_settings_from_the_environment_are_checked(files, capsys, monkeypatch, env, words):
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    assert main(["calibrate", "cal.toml", "--distributed"]) == 2
    line = _one_error(capsys)
    assert all(w in line for w in words), line


def test_a_coordinator_that_never_answers_stops_in_time(files, capsys, monkeypatch):
    """Process 1 waits for process 0's port at most PDJAX_DISTRIBUTED_TIMEOUT seconds, then names the
    address and what to check (JAX itself would abort the process, or wait on), before JAX is asked."""
    import socket
    import time

    with socket.socket() as s:  # a port nothing listens on
        s.bind(("localhost", 0))
        port = s.getsockname()[1]
    monkeypatch.setenv("PDJAX_DISTRIBUTED_TIMEOUT", "1")
    t0 = time.monotonic()
    rc = main(["calibrate", "cal.toml", "--coordinator", f"localhost:{port}", "--num-processes", "2",
               "--process-id", "1"])
    assert rc == 2 and time.monotonic() - t0 < 10
    line = _one_error(capsys)
    for w in (f"coordinator localhost:{port}", "within 1 s", "process 0", "PDJAX_DISTRIBUTED_TIMEOUT"):
        assert w in line, line


def test_a_byte_order_mark_is_read_past(tmp_path):
    """Files saved by Windows editors start with a UTF-8 byte-order mark: a LAMMPS script and a calibration
    file read as without it (tomllib and the LAMMPS reader would take it for text)."""
    from pathlib import Path

    from inverse.spec import load_spec
    from pdjax.lammps import is_lammps_script, parse_lammps_script

    src = Path(__file__).parent / "data" / "lammps_corpus" / "in.ramp_loop"
    (tmp_path / "bom-script").write_bytes(b"\xef\xbb\xbf" + src.read_bytes())
    assert is_lammps_script(tmp_path / "bom-script")  # no .in suffix: told by its first command
    with_bom, plain = parse_lammps_script(tmp_path / "bom-script"), parse_lammps_script(src)
    assert [c.source for c in with_bom.commands] == [c.source for c in plain.commands]
    (tmp_path / "cal.toml").write_bytes(b"\xef\xbb\xbf" + CAL.format(params=GOOD_PARAMS, speed=300.0).encode())
    assert load_spec(tmp_path / "cal.toml").init == {"s00": 0.006}
    from pdjax.scene import load_scene

    scene = Path(_builtin("paper-table1")).read_text()
    (tmp_path / "scene.toml").write_bytes(b"\xef\xbb\xbf" + scene.encode())  # a scene file too (pdjax.paths.read_text)
    assert load_scene(str(tmp_path / "scene.toml")).to_toml() == load_scene(str(_builtin("paper-table1"))).to_toml()


def test_a_long_finite_loop_reads_and_an_endless_one_stops(monkeypatch):
    """A loop through next may run past the endless-loop window (it moves on), up to the total cap, whose
    message says why it is there; a loop with no next stops after the window.  Caps made small here."""
    from pdjax.lammps import LammpsInputError, parse_lammps_text
    from pdjax.lammps import reader

    monkeypatch.setattr(reader, "_MAX_WITHOUT_NEXT", 50)
    monkeypatch.setattr(reader, "_MAX_COMMANDS", 1000)
    loop = "variable i loop {n}\nlabel top\nprint 'pass ${{i}}'\nnext i\njump SELF top\n"
    deck = parse_lammps_text(loop.format(n=100))  # 300 commands: six windows' worth
    assert len(deck.printed) == 100
    with pytest.raises(LammpsInputError, match="more than 1000 commands executed.*fewer and longer"):
        parse_lammps_text(loop.format(n=400))
    with pytest.raises(LammpsInputError, match="50 commands executed with no next among them: an endless"):
        parse_lammps_text("label top\nprint 'again'\njump SELF top\n")


def test_a_pipe_or_a_name_too_long_is_one_line(tmp_path, capsys):
    """A scene 'file' that is a FIFO would block the read for ever; a 300-character name makes the system
    refuse every look at it (ENAMETOOLONG): both one line, exit 2 (found by a held-out corpus)."""
    import os

    fifo = tmp_path / "scene.toml"
    os.mkfifo(fifo)
    assert main(["run", str(fifo)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("pdjax: error: ") and "not a regular file" in err and "\n" not in err
    long = tmp_path / ("x" * 300 + ".h5")
    assert main(["run", "-o", str(long)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("pdjax: error: -o/--output") and "too long" in err and "\n" not in err
    assert main(["metrics", str(long)]) == 2
    assert "too long" in capsys.readouterr().err
    assert main(["run", "--resume", str(long)]) == 2
    assert "too long" in capsys.readouterr().err
    assert main(["run", "--resume", str(fifo)]) == 2
    assert "not a regular file" in capsys.readouterr().err


def test_a_loop_variable_makes_its_values_as_next_asks():
    """``variable i loop N`` holds its range, not N strings: a loop of millions of passes is read until the
    command budget stops it, not until memory runs out; the values next gives are LAMMPS's, padded too."""
    import tracemalloc

    from pdjax.lammps import parse_lammps_text

    tracemalloc.start()
    try:
        deck = parse_lammps_text("variable i loop 3000000\n")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert len(deck.variables["i"].rest) == 2999999 and peak < 5e6, peak  # 3e6 strings would take ~200 MB
    deck = parse_lammps_text("variable i loop 8 12 pad\nlabel top\nprint '${i}'\nnext i\njump SELF top\n")
    assert [text for _, text in deck.printed] == ["08", "09", "10", "11", "12"]


def test_variables_chained_too_deeply_are_one_error():
    """Each formula is capped at 32 levels; a chain of variables referring to each other is caught where
    Python's recursion ends, and named."""
    from pdjax.lammps import LammpsInputError, parse_lammps_text

    chain = "".join(f"variable v{i} equal v_v{i + 1}+1\n" for i in range(400)) + "variable v400 equal 1\n"
    with pytest.raises(LammpsInputError, match=r"line 402 .*a chain of \d+ variables referring to each other "
                                               r"\(v0 -> v1 -> v2 -> \.\.\."):
        parse_lammps_text(chain + "print '${v0}'\n")
    assert parse_lammps_text(chain[-200:].split("\n", 1)[1] + "print '${v399}'\n").printed  # a short chain is fine


def test_an_include_of_dev_null_reads_as_empty(tmp_path):
    """/dev/null is no regular file, but it is the usual empty input: included, it adds no command."""
    import os

    from pdjax.lammps import parse_lammps_script

    if not os.path.exists("/dev/null"):
        pytest.skip("no /dev/null")
    (tmp_path / "with.in").write_text(LAMMPS_PLATE.replace("fix 1 all nve", "include /dev/null\nfix 1 all nve"))
    (tmp_path / "without.in").write_text(LAMMPS_PLATE)
    with_null, plain = parse_lammps_script(tmp_path / "with.in"), parse_lammps_script(tmp_path / "without.in")
    assert [c.source for c in with_null.commands if c.name != "include"] == [c.source for c in plain.commands]


def test_a_region_is_measured_before_it_is_filled(monkeypatch):
    """lattice.fill counts the points of a region's box first and refuses what memory cannot hold (here a
    machine of 1 MB and 1e6 points), before any array of that size exists."""
    from pdjax import lattice

    block = lattice.Region(shape="block", bounds=(0.0, 99.0, 0.0, 99.0, 0.0, 99.0))
    monkeypatch.setattr(lattice, "machine_memory", lambda: 2.0**20)
    with pytest.raises(lattice.RegionTooLarge, match=r"a block at lattice spacing 1.0: its box holds 1e\+06 lattice "
                                                     r"points .* 0.119 GiB to fill, more than this machine's memory"):
        lattice.fill(block, 1.0)
    monkeypatch.setattr(lattice, "machine_memory", lambda: 2.0**30)
    assert len(lattice.fill(block, 1.0)) == 100**3
