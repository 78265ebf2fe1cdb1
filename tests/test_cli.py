"""The command line (`pdjax.cli.main`): scenes, run, metrics, exit codes."""

import json

import h5py
import numpy as np
import pytest

from pdjax import cli, metrics
from pdjax.scene import dumps_toml, load_scene
from scenes import A, disc

SCENE = disc("cli-small", run={"dt": 5e-8, "steps": 20, "output_every": 10})  # the scene's own bond kernel


@pytest.fixture(scope="module")
def ran(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    toml = d / "small.toml"
    toml.write_text(dumps_toml(SCENE))
    return d, toml


def test_scenes(capsys):
    assert cli.main(["scenes"]) == 0
    out = capsys.readouterr().out.splitlines()
    names = [line.split()[0] for line in out]
    assert sorted(names) == ["lammps-example", "paper-table1", "plate-impact"]
    assert any("calibration" in line for line in out if line.startswith("plate-impact"))


def test_no_command_prints_help(capsys):
    assert cli.main([]) == 2  # bad input, as every usage error
    err = capsys.readouterr().err
    assert "usage" in err and err.rstrip().splitlines()[-1].startswith("pdjax: error: give a command")


@pytest.mark.slow
def test_run_and_metrics(ran, capsys):
    d, toml = ran
    out = d / "tmp.h5"
    assert cli.main(["run", str(toml), "-o", str(out), "--no-progress", "--set", "material.alpha=0.25"]) == 0
    text = capsys.readouterr().out
    assert "perforation radius" in text and "scene cli-small: 147 nodes" in text
    assert "s0-history" in text and "contact" not in text.split("terms:")[1].splitlines()[0]
    with h5py.File(out, "r") as f:
        np.testing.assert_array_equal(f["particles/target/position/step"][()], [0, 10, 20])
        x0 = f["particles/target/reference_position"][()]
        x = f["particles/target/position/value"][-1]
        dmg = f["particles/target/damage/value"][-1]
        assert "alpha = 0.25" in f["parameters/pdjax"].attrs["scene_toml"]

    assert cli.main(["metrics", str(out), "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["step"] == 20 and m["time"] == pytest.approx(1e-6)
    want = metrics.compute(x0, x, dmg, A, 1e-3, 1)
    for k, v in want.items():
        assert m[k] == pytest.approx(v, rel=1e-12)
    assert m["back_face_deflection"] > 0  # the indenter pushed the disc down

    assert cli.main(["metrics", str(out), "--frame", "0", "--json"]) == 0
    m0 = json.loads(capsys.readouterr().out)
    assert m0["step"] == 0 and m0["back_face_deflection"] == 0.0 and m0["perforation_radius"] == 0.0

    assert cli.main(["metrics", str(out)]) == 0
    text = capsys.readouterr().out
    assert "perforation radius" in text and "step 20" in text


def test_metrics_of_a_missing_frame_or_file(ran, tmp_path, capsys):
    assert cli.main(["metrics", str(tmp_path / "none.h5")]) == 2
    assert "none.h5" in capsys.readouterr().err


def test_run_bad_override_exits_2(capsys):
    assert cli.main(["run", "--set", "material.density=-1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "material.density" in err and "-1" in err


def test_run_bad_file_exits_2(tmp_path, capsys):
    assert cli.main(["run", str(tmp_path / "missing.toml")]) == 2
    assert "missing.toml" in capsys.readouterr().err


def test_print_scene_round_trips(ran, capsys):
    _, toml = ran
    assert cli.main(["run", str(toml), "--print-scene", "--set", "run.steps=7"]) == 0
    text = capsys.readouterr().out
    path = toml.parent / "printed.toml"
    path.write_text(text)
    s = load_scene(path)
    assert s.run.steps == 7 and s == load_scene(toml, ["run.steps=7"])


def test_unstable_run_exits_3(ran, capsys):
    d, toml = ran
    out = d / "unstable.h5"
    code = cli.main(["run", str(toml), "-o", str(out), "--no-progress", "--set", "run.dt=5e-7",
                     "--set", "terms.breakage=false", "--set", "run.steps=100", "--set", "run.output_every=5"])
    assert code == 3
    err = capsys.readouterr().err
    assert "step" in err and "run.dt" in err
    with h5py.File(out, "r") as f:
        assert f["particles/target/position/step"].shape[0] >= 2


@pytest.mark.slow
def test_output_into_a_closed_pipe_is_no_traceback(ran):
    """`pdjax metrics F.h5 | head -1`: the reader may leave before pdjax writes; pdjax then stops quietly
    with 141 (128 + SIGPIPE). `true` leaves at once, long before pdjax has imported JAX."""
    import subprocess
    import sys

    d, toml = ran
    out = d / "pipe.h5"
    assert cli.main(["run", str(toml), "-o", str(out), "--no-progress"]) == 0
    p = subprocess.run(["bash", "-o", "pipefail", "-c", f"'{sys.executable}' -m pdjax.cli metrics '{out}' | true"],
                       capture_output=True, text=True, timeout=120)
    assert "Traceback" not in p.stderr and "BrokenPipe" not in p.stderr, p.stderr
    assert p.returncode == 141


@pytest.mark.parametrize("argv, option", [
    (["run", "-o", ""], "-o/--output"), (["run", "--dump", " "], "--dump"), (["run", ""], "the scene argument"),
    (["metrics", ""], "the file argument"), (["plot", "x.h5", "-o", ""], "-o/--output"),
    (["calibrate", "c.toml", "--history", ""], "--history"), (["run", "--resume", ""], "--resume")])
def test_an_empty_path_is_refused_not_taken_for_the_default(argv, option, tmp_path, monkeypatch, capsys):
    """'' (an unset shell variable) must not fall back to the default name, as an option left out does."""
    monkeypatch.chdir(tmp_path)
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"pdjax: error: {option}") and "the path is empty" in err and "\n" not in err, err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name, words", [(".", "'.' is a directory"), ("new/", "'new/' names a folder"),
                                         ("/proc/x.png", "cannot be written")])
def test_a_picture_named_as_a_folder_or_where_nothing_can_be_written_is_refused_first(ran, name, words, capsys):
    """`plot -o .` (was: ValueError text), `-o new/` (was: wrote new.png), `-o /proc/x.png` (root passes
    every permission test: a file is created and removed to find out): one line, before the frame is read."""
    d, _ = ran
    assert cli.main(["plot", str(d / "missing.h5"), "-o", name]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err and "missing.h5" not in err, err
    assert not (d / "new.png").exists()


def test_the_first_ctrl_c_is_the_only_one():
    """A terminal's Ctrl-C signals the whole process group, and `timeout` passes on another SIGINT: the
    second must not interrupt the handling of the first (it printed 'interrupted before the run wrote
    anything' after frames were written)."""
    import os
    import signal
    import time

    from pdjax.interrupt import once

    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        handled = False
        with once():
            try:
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(1)  # the handler runs now
                raise AssertionError("SIGINT did not interrupt")
            except KeyboardInterrupt:
                os.kill(os.getpid(), signal.SIGINT)  # ignored now
                handled = True
        assert handled and signal.getsignal(signal.SIGINT) is signal.default_int_handler
        with pytest.raises(KeyboardInterrupt):  # outside the block, Ctrl-C works as before
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1)
    finally:
        signal.signal(signal.SIGINT, old)
