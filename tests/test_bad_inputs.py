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
    return tmp_path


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
    ("resume a missing file", ["run", "--resume", "none.h5"], ["--resume", "none.h5", "no such file"]),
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
