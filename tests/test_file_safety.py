"""Output files, checkpoints, resumes and readers that defend themselves (issue 32): a damaged resume
state, two writers of one file, dumps of copied or overwritten runs, outputs over a script's include
files, a kill before the first frame, truncated and foreign files, pictures' names and formats, and
frames whose numbers are not finite.  Each is one line on stderr and exit 2 (3 for a frame without
numbers), never a traceback, a hang or a wrong result."""

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from pdjax.cli import main
from pdjax.output.h5md import read_checkpoint, read_frame
from pdjax.scene import dumps_toml
import kill_resume  # tests/kill_resume.py (tests/ is on sys.path under pytest, as for scenes)
from scenes import disc

SCENE = disc("safety")
ROOT = Path(__file__).resolve().parents[1]
CORPUS = ROOT / "tests" / "data" / "lammps_corpus"
_CLI = ("import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
        "from pdjax.cli import main; sys.exit(main(sys.argv[1:]))")


def _one_error(err: str, *words: str, prefix: str = "pdjax: error: ") -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(prefix) and "Traceback" not in err, err
    for w in words:
        assert w in lines[0], f"{w!r} not in: {lines[0]}"
    return lines[0]


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    path = tmp_path_factory.mktemp("scene") / "safety.toml"
    path.write_text(dumps_toml(SCENE))
    return path


@pytest.fixture(scope="module")
def done(scene, tmp_path_factory):
    """A finished run (frames at steps 0, 10, 20) with its dump; tests copy it before changing it."""
    d = tmp_path_factory.mktemp("done")
    assert main(["run", str(scene), "-o", str(d / "run.h5"), "--dump", str(d / "run.dump"), "--no-progress"]) == 0
    return d / "run.h5"


def _copy(done, folder: Path, name: str = "run") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(done, folder / f"{name}.h5")
    shutil.copyfile(done.with_suffix(".dump"), folder / f"{name}.dump")
    return folder / f"{name}.h5"


def _latest_slot(f: h5py.File) -> h5py.Group:
    return f["resume"]["ab"[int(f["resume/latest"][0])]]


# --- 1. the resume state carries a checksum ---------------------------------------------------------

def test_a_resume_state_damaged_on_disk_is_refused(done, tmp_path, capsys):
    out = _copy(done, tmp_path)
    with h5py.File(out, "r+") as f:  # a few bytes of the state flipped, as a bad disk block would
        g = _latest_slot(f)["state"]
        g[100:108] = 255 - g[100:108]
    before = out.read_bytes()
    assert main(["run", "--resume", str(out), "--set", "run.steps=40", "--no-progress"]) == 2
    captured = capsys.readouterr()
    _one_error(captured.err, str(out), "step 20", "frame 2", "SHA-256", "rerun")
    assert "done" not in captured.out and out.read_bytes() == before
    with pytest.raises(ValueError, match="SHA-256"):
        read_checkpoint(out)


def test_a_resume_state_written_before_checksums_still_resumes(done, tmp_path, capsys):
    out = _copy(done, tmp_path)
    with h5py.File(out, "r+") as f:
        for s in "ab":
            del f[f"resume/{s}/sha256"]
    assert read_checkpoint(out)[1].step == 20
    assert main(["run", "--resume", str(out), "--set", "run.steps=30", "--no-progress"]) == 0
    with h5py.File(out, "r") as f:  # and the resumed file keeps checksums from then on
        assert "sha256" in _latest_slot(f)
    assert read_checkpoint(out)[1].step == 30


# --- 2. one writer at a time --------------------------------------------------------------------------

def _popen(*args, env=None):
    return subprocess.Popen([sys.executable, "-c", _CLI, *args, "--no-progress"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)


def test_a_second_writer_of_an_output_is_refused_and_a_killed_one_leaves_no_lock(done, tmp_path, capsys):
    out = _copy(done, tmp_path)
    lock = Path(os.path.realpath(out) + ".lock")
    p = _popen("run", "--resume", str(out), "--set", "run.steps=100000")
    t0 = time.time()
    while not (lock.exists() and lock.read_text().strip() == f"pdjax-lock {p.pid}"):
        assert p.poll() is None and time.time() - t0 < 60, p.communicate()
        time.sleep(0.01)
    p.send_signal(signal.SIGSTOP)  # holding the lock, going nowhere
    try:
        assert main(["run", "--resume", str(out), "--no-progress"]) == 2
        _one_error(capsys.readouterr().err, f"{out} is being written by another pdjax process (pid {p.pid})",
                   "wait for it")
        toml = tmp_path / "s.toml"
        toml.write_text(dumps_toml(SCENE))
        assert main(["run", str(toml), "-o", str(out), "--no-progress"]) == 2
        _one_error(capsys.readouterr().err, "is being written by another pdjax process", "choose another -o")
    finally:
        p.kill()  # SIGKILL: the operating system drops its lock
        p.communicate()
    assert lock.exists()  # what the killed run left ...
    assert main(["run", "--resume", str(out), "--set", "run.steps=30", "--no-progress"]) == 0  # ... does not block
    assert not lock.exists() and read_frame(out)["step"] == 30


def test_a_file_where_the_lock_goes_that_pdjax_did_not_write_is_never_touched(scene, tmp_path, capsys):
    """F.h5.lock holding something else, or a symbolic link there: refused in one line, nothing written
    (a lock file is made, overwritten and removed by pdjax only when it holds pdjax's mark)."""
    out, other = tmp_path / "run.h5", tmp_path / "notes.txt"
    other.write_text("my notes\n")
    lock = tmp_path / "run.h5.lock"
    lock.write_text("a file of the user's\n")
    assert main(["run", str(scene), "-o", str(out), "--no-progress"]) == 2
    _one_error(capsys.readouterr().err, str(lock), "not a pdjax lock file", "move that file away")
    assert lock.read_text() == "a file of the user's\n" and not out.exists()
    lock.unlink()
    lock.symlink_to(other)
    assert main(["run", str(scene), "-o", str(out), "--no-progress"]) == 2
    _one_error(capsys.readouterr().err, "symbolic link", "remove it")
    assert other.read_text() == "my notes\n" and lock.is_symlink() and not out.exists()


def test_two_resumes_of_one_file_started_together_run_once(done, tmp_path):
    out = _copy(done, tmp_path)
    ps = [_popen("run", "--resume", str(out), "--set", "run.steps=300") for _ in range(2)]
    results = [(p.wait(120), *p.communicate()) for p in ps]
    ran = [r for r in results if r[0] == 0 and "done:" in r[1]]
    assert len(ran) == 1, results
    rc, stdout, stderr = next(r for r in results if r is not ran[0])
    assert (rc == 2 and "is being written by another pdjax process" in stderr) or \
           (rc == 0 and "nothing to do" in stdout), (rc, stdout, stderr)
    assert read_frame(out)["step"] == 300


# --- 3. the dump: relative to the output, and checked before a resume appends ------------------------

def test_a_copied_output_resumes_its_own_copy_of_the_dump(done, tmp_path):
    original = _copy(done, tmp_path / "a")
    before = original.with_suffix(".dump").read_bytes()
    copy = tmp_path / "b" / "run.h5"
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    assert main(["run", "--resume", str(copy), "--set", "run.steps=30", "--no-progress"]) == 0
    assert original.with_suffix(".dump").read_bytes() == before
    grown = copy.with_suffix(".dump").read_bytes()
    assert grown.startswith(before) and b"ITEM: TIMESTEP\n30\n" in grown[len(before):]


def test_resume_refuses_a_dump_another_run_has_written_since(done, scene, tmp_path, capsys):
    out = _copy(done, tmp_path)
    dump = out.with_suffix(".dump")
    other = ["run", str(scene), "--set", "indenter.velocity=[0, -150, 0]", "--set", "run.steps=30", "--no-progress"]
    assert main(other + ["-o", str(tmp_path / "other.h5"), "--dump", str(dump)]) == 0
    capsys.readouterr()
    theirs = dump.read_bytes()
    assert main(["run", "--resume", str(out), "--set", "run.steps=40", "--no-progress"]) == 2
    _one_error(capsys.readouterr().err, str(dump), "another run has written it since", "--dump NEW.dump")
    assert dump.read_bytes() == theirs  # not cut back, nothing spliced
    assert main(["run", "--resume", str(out), "--set", "run.steps=40", "--dump", str(tmp_path / "new.dump"),
                 "--no-progress"]) == 0
    assert (tmp_path / "new.dump").read_bytes().startswith(b"ITEM: TIMESTEP\n30\n")


def test_resume_refuses_a_missing_dump(done, tmp_path, capsys):
    out = _copy(done, tmp_path)
    out.with_suffix(".dump").unlink()
    assert main(["run", "--resume", str(out), "--set", "run.steps=30", "--no-progress"]) == 2
    _one_error(capsys.readouterr().err, "run.dump", "does not exist", "--dump NEW.dump")


# --- 4. -o over a file the LAMMPS script includes ---------------------------------------------------

def test_output_over_an_included_file_is_refused(tmp_path, capsys):
    for name in ("in.plate_impact", "material.in"):
        shutil.copyfile(CORPUS / name, tmp_path / name)
    before = (tmp_path / "material.in").read_bytes()
    for option in ("-o", "--dump"):
        argv = ["run", str(tmp_path / "in.plate_impact"), option, str(tmp_path / "material.in"), "--no-progress"]
        assert main(argv) == 2
        _one_error(capsys.readouterr().err, "material.in", "is an input of this command")
    assert (tmp_path / "material.in").read_bytes() == before


# --- 5. killed before its first frame: the file resumes from the start -------------------------------

def test_a_run_killed_while_compiling_resumes_from_the_start(scene, done, tmp_path):
    """... with its text dump, which the file names although it holds no frame yet."""
    out = tmp_path / "early.h5"
    p = _popen("run", str(scene), "-o", str(out), "--dump", str(tmp_path / "early.dump"),
               env=dict(os.environ, PDJAX_CACHE_DIR="off"))
    t0 = time.time()
    while not out.exists():
        assert p.poll() is None and time.time() - t0 < 120, p.communicate()
        time.sleep(0.005)
    p.kill()
    p.communicate()
    params, ck = read_checkpoint(out)
    assert ck is None and "safety" in params["scene_toml"], "the kill came after the first frame"
    r = subprocess.run([sys.executable, "-c", _CLI, "run", "--resume", str(out), "--no-progress"],
                       capture_output=True, text=True)
    assert r.returncode == 0 and "from the start" in r.stdout, r.stderr
    assert read_frame(out)["step"] == 20
    assert (tmp_path / "early.dump").read_bytes() == done.with_suffix(".dump").read_bytes()


# --- 6. readers: truncated, foreign and partial files -------------------------------------------------

# each command's (exit status, stderr) in a child process, which the test can stop if it hangs
_READERS = """
import contextlib, io, json, sys
from pdjax.cli import main
out = []
for argv in json.loads(sys.argv[1]):
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        out.append((main(argv), err.getvalue()))
print(json.dumps(out))
"""


def test_a_truncated_file_is_one_line_not_a_hang(done, tmp_path):
    import json

    data = done.read_bytes()
    cmds = []
    for keep in (2000, len(data) // 2):  # HDF5 in SWMR mode read either for ever
        cut = tmp_path / f"cut{keep}.h5"
        cut.write_bytes(data[:keep])
        cmds += [["metrics", str(cut)], ["plot", str(cut), "-o", str(tmp_path / "p.png")],
                 ["run", "--resume", str(cut)]]
    r = subprocess.run([sys.executable, "-c", _READERS, json.dumps(cmds)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    for cmd, (rc, err) in zip(cmds, json.loads(r.stdout.splitlines()[-1])):
        assert rc == 2, (cmd, err)
        _one_error(err, "cut", "truncated", "copy it again")


def test_an_hdf5_file_of_another_program_is_one_line(tmp_path, capsys):
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["data"] = np.arange(3)
        f.create_group("parameters/pdjax")
    for cmd in (["metrics", str(other)], ["plot", str(other)]):
        assert main(cmd) == 2
        _one_error(capsys.readouterr().err, "other.h5", "not a pdjax output file")


def test_an_output_file_without_its_parameters_is_one_line(done, tmp_path, capsys):
    out = _copy(done, tmp_path)
    with h5py.File(out, "r+") as f:
        for k in ("spacing", "scene_toml"):
            del f["parameters/pdjax"].attrs[k]
    assert main(["metrics", str(out)]) == 2
    _one_error(capsys.readouterr().err, str(out), "lacks 'spacing'")
    assert main(["run", "--resume", str(out), "--no-progress"]) == 2
    _one_error(capsys.readouterr().err, str(out), "lacks 'scene_toml'")


# --- 7. pictures: format first, real names, negative frames, unwritable places ------------------------

def test_plot_checks_its_format_and_names_what_it_wrote(done, tmp_path, capsys, monkeypatch):
    from pdjax import plot

    drawn = []
    real = plot.frame_figure
    monkeypatch.setattr(plot, "frame_figure", lambda *a: drawn.append(a) or real(*a))
    assert main(["plot", str(done), "-o", str(tmp_path / "out.xyz")]) == 2
    _one_error(capsys.readouterr().err, "out.xyz", "'.xyz' is not a picture format", ".png")
    assert drawn == [] and not (tmp_path / "out.xyz").exists()
    assert main(["plot", str(done), "-o", str(tmp_path / "outnoext")]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {tmp_path / 'outnoext.png'}"
    assert (tmp_path / "outnoext.png").exists()
    assert main(["plot", str(done), "-o", "/proc/pdjax-picture.png"]) == 2
    _one_error(capsys.readouterr().err, "/proc/pdjax-picture.png", "cannot be written")


def test_plot_names_a_negative_frame_by_its_index(done, tmp_path, capsys):
    import matplotlib.pyplot as plt

    from pdjax import plot

    src = _copy(done, tmp_path)
    assert main(["plot", str(src), "--frame", "-3"]) == 0  # 3 frames: -3 is frame 0, as Python indexes
    assert capsys.readouterr().out.strip() == f"wrote {tmp_path / 'run-frame0.png'}"
    assert "frame 0 (of 0-2)" in plot.frame_figure(src, -3)._suptitle.get_text()
    assert main(["plot", str(src), "--frame", "-4"]) == 2
    _one_error(capsys.readouterr().err, "frame -4 does not exist")
    plt.close("all")


# --- 8. frames whose numbers are not finite -----------------------------------------------------------

def test_metrics_and_plot_of_non_finite_positions_say_so(done, tmp_path, capsys):
    out = _copy(done, tmp_path)
    with h5py.File(out, "r+") as f:
        v = f["particles/target/position/value"]
        x = v[2]
        x[:5] = np.nan
        v[2] = x
    for cmd in (["metrics", str(out)], ["metrics", str(out), "--json"], ["plot", str(out)]):
        assert main(cmd) == 3
        _one_error(capsys.readouterr().err, str(out), "step 20", "positions of 5 of 147 nodes", "NaN")
    assert main(["metrics", str(out), "--frame", "1"]) == 0  # the frames before are numbers
    capsys.readouterr()


def test_a_run_that_ends_with_non_finite_positions_exits_3(scene, tmp_path, capsys):
    argv = ["run", str(scene), "-o", str(tmp_path / "nan.h5"), "--no-progress",
            "--set", "run.dt=2e-5",  # 100 x the stability limit
            "--set", "run.steps=400", "--set", "run.output_every=200", "--set", "output.stability_check=false",
            "--set", "terms.breakage=false"]  # bonds that never break: the energy runs away to inf and NaN
    assert main(argv) == 3
    captured = capsys.readouterr()
    assert "perforation radius" not in captured.out
    line = [ln for ln in captured.err.splitlines() if ln.startswith("pdjax:")]
    assert len(line) == 1 and "NaN or infinite" in line[0] and "147 nodes" in line[0], captured.err


# --- the goal: killed at random, resumed bit for bit -------------------------------------------------

class _At:
    """A stand-in for random.Random whose uniform(lo, hi) gives lo + f (hi - lo) for the given fs in turn."""

    def __init__(self, *fs):
        self.fs = list(fs)

    def uniform(self, lo, hi):
        return lo + self.fs.pop(0) * (hi - lo)


@pytest.mark.slow
def test_killed_runs_resume_bit_for_bit(scene, tmp_path, capsys):
    """tests/kill_resume.py in its smallest form, three kills counted from the moment the killed
    run makes its file: SIGINT at once (while it compiles: the file must remember its dump), SIGTERM
    during the frames, SIGKILL while it compiles and then its resume half-way.  Each must resume bit
    for bit."""
    sets = ["run.steps=800", "run.output_every=100"]
    ref, made, wall = kill_resume.reference(tmp_path, str(scene), sets)
    assert ref is not None and made > 0
    at = _At(0.0, 0.3, 0.02, 0.5)
    verdicts = [kill_resume.trial(k, tmp_path, str(scene), sets, ref, (made, wall), at) for k in range(3)]
    out = capsys.readouterr().out
    assert verdicts[0] == verdicts[2] == "resumed" and verdicts[1] in ("resumed", "finished"), out  # a fast machine
