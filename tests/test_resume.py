"""Stopping and continuing a run: Ctrl-C, a kill, `pdjax run --resume`, and reading a run's file while
it runs.  The continued run's frames must equal an uninterrupted run's bit for bit (float64)."""

import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

import pdjax
from pdjax.output.h5md import read_checkpoint, read_frame
from pdjax.simulation import resume
from scenes import SMALL_PLATE

SMALL = SMALL_PLATE
SERIES = ["particles/target/position", "particles/target/velocity", "particles/target/damage",
          "observables/total_energy", "observables/broken_bonds", "observables/indenter_force"]


def _same_frames(a, b):
    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        for s in SERIES:
            np.testing.assert_array_equal(fa[s + "/step"][()], fb[s + "/step"][()], err_msg=s)
            va, vb = fa[s + "/value"][()], fb[s + "/value"][()]
            assert va.dtype == vb.dtype and va.shape == vb.shape, s
            assert np.array_equal(va, vb), f"{s}: largest difference {np.abs(va - vb).max()}"


def _run(overrides, path, **kw):
    return pdjax.run(pdjax.setup(pdjax.load_scene("plate-impact", SMALL + overrides)), output=path,
                     progress=False, log=None, **kw)


@pytest.mark.slow
@pytest.mark.parametrize("extra", [["material.alpha=0.25"], ["damage.model=smooth", "material.alpha=0.25"],
                                   ["run.setup_at=[100, 150]"]],
                         ids=["sharp, s0 history", "smooth", "LAMMPS set-up at the resumed frame"])
def test_resumed_run_equals_an_uninterrupted_one(tmp_path, extra):
    whole, half = tmp_path / "whole.h5", tmp_path / "half.h5"
    _run(extra + ["run.steps=300"], whole)
    _run(extra + ["run.steps=100"], half)
    _, ck = read_checkpoint(half)
    assert ck.step == 100 and ck.frames == 2
    assert (ck.state.bonds.history if "damage.model=smooth" in extra else ck.state.bonds.intact) is not None
    res = resume(half, ["run.steps=300"], progress=False, log=None)
    assert res.steps == 300 and int(res.state.step) == 300
    _same_frames(whole, half)
    assert "\nsteps = 300\n" in h5py.File(half, "r")["parameters/pdjax"].attrs["scene_toml"]


def test_resume_truncates_what_came_after_the_last_complete_frame(tmp_path):
    """A run killed between its frame's series and its resume state: the resumed file has each
    series once per frame, and the text dump is cut back to the same frame."""
    whole, cut = tmp_path / "whole.h5", tmp_path / "cut.h5"
    _run(["run.steps=300"], whole, dump=tmp_path / "whole.dump")
    _run(["run.steps=300"], cut, dump=tmp_path / "cut.dump")
    with h5py.File(cut, "r+") as f:  # back to the state of step 200, as if killed after writing frame 3's series
        r = f["resume"]
        old = "a" if int(r["latest"][0]) == 1 else "b"
        meta = bytes(r[old]["meta"][()])
        assert b'"step": 200' in meta
        r["latest"][...] = [0 if old == "a" else 1, 200]
        g = f["particles/target/position"]
        for k in ("step", "time", "value"):  # and one series half appended
            g[k].resize(g[k].shape[0] + 1, axis=0)
    with open(tmp_path / "cut.dump", "a") as fh:
        fh.write("ITEM: TIMESTEP\n400\nITEM: NUMBER OF")
    assert read_frame(cut)["step"] == 300  # readers count only complete frames
    resume(cut, progress=False, log=None, dump=tmp_path / "cut.dump")
    _same_frames(whole, cut)
    assert (tmp_path / "cut.dump").read_bytes() == (tmp_path / "whole.dump").read_bytes()


# pdjax as a terminal would start it: SIGINT handled, although a shell's background job (which may have
# started this test run) ignores it and a child inherits that.  Set in the child itself: a preexec_fn
# would fork this multithreaded process.
_CLI = ("import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
        "from pdjax.cli import main; sys.exit(main(sys.argv[1:]))")


def _pdjax(*args, **kw):
    return subprocess.Popen([sys.executable, "-c", _CLI, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, **kw)


def _wait_frames(path, k, proc, timeout=240, pause=False):
    """Wait until the running ``proc`` has written ``k`` frames to ``path``, reading the file while it
    is being written (which HDF5 refuses unless the writer uses SWMR).  ``pause``: stop ``proc``
    (SIGSTOP) there, so that what the test does next cannot race the run to its end on a busy machine."""
    t0 = time.time()
    while time.time() - t0 < timeout:
        assert proc.poll() is None, proc.communicate()
        if path.exists():
            try:
                fr = read_frame(path)
                if fr["frames"] >= k:
                    if pause:
                        proc.send_signal(signal.SIGSTOP)
                    return fr
            except ValueError:  # no frame yet
                pass
        time.sleep(0.02)
    raise AssertionError(f"no {k} frames in {timeout} s")


@pytest.mark.slow
def test_ctrl_c_kill_and_resume_end_to_end(tmp_path):
    """The command line: a run read while it runs (`pdjax metrics`), stopped by SIGKILL, resumed,
    stopped by Ctrl-C (exit 130, one line, no traceback), resumed to the end: its frames and dump
    equal an uninterrupted run's."""
    scene = [a for o in SMALL + ["run.steps=2000", "run.output_every=50"] for a in ("--set", o)]
    ref = tmp_path / "ref.h5"
    done = subprocess.run([sys.executable, "-m", "pdjax.cli", "run", *scene, "-o", str(ref), "--dump",
                           str(tmp_path / "ref.dump"), "--no-progress"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    out = tmp_path / "r.h5"
    p = _pdjax("run", *scene, "-o", str(out), "--dump", str(tmp_path / "r.dump"), "--no-progress")
    _wait_frames(out, 3, p, pause=True)  # the file open for writing, its writer stopped mid-run
    live = subprocess.run([sys.executable, "-m", "pdjax.cli", "metrics", str(out), "--json"], capture_output=True,
                          text=True)
    assert live.returncode == 0 and "perforation_radius" in live.stdout, live.stderr
    p.kill()
    p.communicate()
    _, ck = read_checkpoint(out)
    assert ck is not None and 100 <= ck.step <= 1000

    p = _pdjax("run", "--resume", str(out), "--no-progress")
    _wait_frames(out, ck.frames + 3, p, pause=True)
    assert read_frame(out)["step"] < 2000, "the resumed run ended before the test could interrupt it"
    p.send_signal(signal.SIGINT)  # delivered when the run goes on
    t0 = time.time()
    p.send_signal(signal.SIGCONT)
    stdout, stderr = p.communicate(timeout=30)
    assert time.time() - t0 < 5, f"{time.time() - t0:.1f} s from Ctrl-C to exit"
    assert p.returncode == 130, stderr
    assert "Traceback" not in stderr
    line = [ln for ln in stderr.splitlines() if ln.startswith("pdjax:")]
    assert len(line) == 1 and "interrupted at step" in line[0] and f"pdjax run --resume {out}" in line[0], stderr
    stopped = read_frame(out)
    assert stopped["step"] > ck.step

    done = subprocess.run([sys.executable, "-m", "pdjax.cli", "run", "--resume", str(out), "--no-progress"],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert f"resuming {out} from step {stopped['step']}" in done.stdout
    _same_frames(ref, out)
    assert (tmp_path / "r.dump").read_bytes() == (tmp_path / "ref.dump").read_bytes()


@pytest.mark.slow
def test_ctrl_c_before_the_first_frame_leaves_a_file_that_resumes(tmp_path):
    """Ctrl-C while the run compiles (no disk cache, so compilation takes seconds): exit 130 at once,
    a valid file with the scene and no frame, which --resume runs from the start."""
    out = tmp_path / "early.h5"
    env = dict(os.environ, PDJAX_CACHE_DIR="off")
    p = _pdjax("run", *[a for o in SMALL + ["run.steps=100"] for a in ("--set", o)], "-o", str(out), "--no-progress",
               env=env)
    t0 = time.time()
    while not out.exists() and time.time() - t0 < 120:
        assert p.poll() is None, p.communicate()
        time.sleep(0.02)
    p.send_signal(signal.SIGINT)
    t0 = time.time()
    _, stderr = p.communicate(timeout=30)
    assert time.time() - t0 < 5 and p.returncode == 130, stderr
    assert "before the first frame" in stderr and "Traceback" not in stderr
    params, ck = read_checkpoint(out)
    assert ck is None and "\nsteps = 100\n" in params["scene_toml"]
    done = subprocess.run([sys.executable, "-m", "pdjax.cli", "run", "--resume", str(out), "--no-progress"],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert read_frame(out)["step"] == 100


def test_resuming_a_finished_run_says_so_and_changes_nothing(tmp_path, capsys):
    from pdjax.cli import main

    out = tmp_path / "done.h5"
    _run(["run.steps=100"], out)
    before = out.read_bytes()
    assert main(["run", "--resume", str(out), "--no-progress"]) == 0
    assert "already at step 100, its run.steps: nothing to do" in capsys.readouterr().out
    assert out.read_bytes() == before


def test_resume_refuses_another_device_count(tmp_path, monkeypatch):
    from pdjax.scene import SceneError

    out = tmp_path / "one.h5"
    _run(["run.steps=100"], out)
    params, ck = read_checkpoint(out)
    ck.devices = 2  # as if its nodes had been split over two devices
    monkeypatch.setattr(pdjax.simulation, "read_checkpoint", lambda path: (params, ck))
    with pytest.raises(SceneError, match=r"split over 2 device.*--devices 2"):
        resume(out, progress=False, log=None)
