"""Readers of pdjax's output files facing damaged or edited contents (issue 32): `read_frame`,
`read_checkpoint` and the commands on them answer in one line (a ValueError; exit 2 on the command
line), never a traceback, a hang, or numbers made of a value no run writes; a resume through a
symbolic link updates the file it points to and keeps the link."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from pdjax.cli import main
from pdjax.output.h5md import read_checkpoint, read_frame
from pdjax.scene import dumps_toml
from scenes import A, disc

SCENE = disc("hostile")
P = "particles/target"


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    """A finished run (frames at steps 0, 10, 20); tests copy it before changing it."""
    d = tmp_path_factory.mktemp("hostile")
    (d / "s.toml").write_text(dumps_toml(SCENE))
    assert main(["run", str(d / "s.toml"), "-o", str(d / "run.h5"), "--no-progress"]) == 0
    return d / "run.h5"


def _copy(done: Path, tmp_path: Path, edit=None) -> Path:
    out = tmp_path / "run.h5"
    shutil.copyfile(done, out)
    if edit is not None:
        with h5py.File(out, "r+") as f:
            edit(f)
    return out


def _refused(reader, path: Path, *words: str) -> str:
    with pytest.raises(ValueError) as e:
        reader(path)
    text = str(e.value)
    assert "\n" not in text
    for w in words:
        assert w in text, f"{w!r} not in: {text}"
    return text


def _recreate(name: str, make):
    def edit(f):
        data = make(f[name][()])
        del f[name]
        f[name] = data
    return edit


def _replace(name: str, data):
    def edit(f):
        del f[name]
        f[name] = data
    return edit


def _set(name: str, make):
    def edit(f):
        f[name][...] = make(f[name][()])
    return edit


def _attr(key: str, value):
    return lambda f: f["parameters/pdjax"].attrs.__setitem__(key, value)


# --- the stored parameters, and the shapes, types and values of the frames ---------------------------

@pytest.mark.parametrize("key, value, shown", [
    ("spacing", "half a millimetre", "'half a millimetre'"), ("spacing", 0.0, "0.0"), ("spacing", -5e-4, "-0.0005"),
    ("spacing", np.nan, "nan"), ("spacing", np.inf, "inf"), ("spacing", np.array([5e-4, 5e-4]), "[0.0005 0.0005]"),
    ("spacing", 1e300, "1e+300"), ("thickness", "2 mm", "'2 mm'"), ("thickness", 0.0, "0.0"),
    ("thickness", np.nan, "nan"), ("axis", 7, "7"), ("axis", -1, "-1"), ("axis", "y", "'y'"), ("axis", 1.5, "1.5"),
    ("axis", True, "True")])
def test_a_stored_parameter_no_run_writes_is_named_with_its_value(done, tmp_path, key, value, shown):
    out = _copy(done, tmp_path, _attr(key, value))
    _refused(read_frame, out, f"attribute {key!r} = {shown}: must be")


@pytest.mark.parametrize("edit, words", [
    (_recreate(f"{P}/reference_position", lambda a: a[:10]), ["position/value", "10 nodes", "reference_position"]),
    (_recreate(f"{P}/reference_position", lambda a: a.ravel()), ["reference_position", "[nodes, 3]"]),
    (_recreate(f"{P}/damage/value", lambda a: a[:, :10]), ["damage/value", "10 nodes a frame"]),
    (_recreate(f"{P}/position/value", lambda a: a[:, :, :2]), ["position/value", "[frames, 147, 3]"]),
    (_recreate(f"{P}/position/value", lambda a: a.reshape(len(a), -1)), ["position/value", "[frames, 147, 3]"]),
    (_recreate(f"{P}/position/value", lambda a: (a * 1e4).astype(np.int64)), ["position", "int64"]),
    (_recreate(f"{P}/position/value", lambda a: np.full(a.shape, b"x")), ["position", "S1"]),
    (_recreate(f"{P}/damage/value", lambda a: a.astype(np.complex128)), ["damage", "complex128"]),
    (_recreate(f"{P}/position/step", lambda a: a + 0.5), ["position", "'step'", "integers"]),
    (_replace(f"{P}/velocity", np.arange(3.0)), ["velocity", "not a series"]),
    (_replace("observables/kinetic_energy", np.arange(3.0)), ["observables/kinetic_energy", "not a series"]),
])
def test_a_frame_of_another_shape_or_type_is_named(done, tmp_path, edit, words):
    out = _copy(done, tmp_path, edit)
    _refused(read_frame, out, *words)


@pytest.mark.parametrize("edit, words", [
    (_set(f"{P}/reference_position", lambda a: np.full_like(a, np.nan)), ["reference_position", "NaN", "147 of 147"]),
    (_set(f"{P}/reference_position", lambda a: np.where(np.arange(len(a))[:, None] == 3, np.inf, a)),
     ["reference_position", "infinite", "1 of 147", "node 3"]),
    (_set(f"{P}/damage/value", lambda a: np.full_like(a, 5.0)), ["damage/value", "outside [0, 1]", "5"]),
    (_set(f"{P}/damage/value", lambda a: np.full_like(a, -3.0)), ["damage/value", "outside [0, 1]", "-3"]),
    (_set(f"{P}/position/time", lambda a: np.full_like(a, np.nan)), ["position/time", "NaN"]),
    (_set(f"{P}/position/step", lambda a: -a - 5), ["position/step", "-25"]),
])
def test_a_value_no_run_writes_is_refused_not_measured(done, tmp_path, capsys, edit, words):
    out = _copy(done, tmp_path, edit)
    _refused(read_frame, out, *words)
    for argv in (["metrics", str(out)], ["metrics", str(out), "--json"]):
        assert main(argv) == 2
        captured = capsys.readouterr()
        assert captured.out == "" and len(captured.err.strip().splitlines()) == 1, captured


def test_a_trace_of_an_observable_that_is_not_a_series_names_it(done, tmp_path):
    from pdjax import plot

    out = _copy(done, tmp_path, _replace("observables/kinetic_energy", np.arange(3.0)))
    _refused(lambda p: plot.series(p, "kinetic_energy"), out, "observables/kinetic_energy", "not a series")
    assert len(plot.series(done, "kinetic_energy")[0]) == 3


def test_non_finite_damage_is_still_a_frame_without_metrics(done, tmp_path, capsys):
    """NaN damage is a run gone unstable (exit 3, as for NaN positions), not a damaged file."""
    out = _copy(done, tmp_path, _set(f"{P}/damage/value", lambda a: np.full_like(a, np.nan)))
    assert main(["metrics", str(out)]) == 3
    assert "non-finite" in capsys.readouterr().err


def test_an_intact_file_still_reads_and_measures_as_before(done, capsys):
    """The checks read what they check, and change nothing of what a frame holds."""
    from pdjax import metrics

    fr = read_frame(done)
    with h5py.File(done, "r") as f:
        for k in ("position", "velocity", "damage"):
            assert np.array_equal(fr[k], f[f"{P}/{k}/value"][2])
        assert np.array_equal(fr["reference_position"], f[f"{P}/reference_position"][()])
        par = f["parameters/pdjax"].attrs
        expected = metrics.compute(fr["reference_position"], fr["position"], fr["damage"], par["spacing"],
                                   par["thickness"], par["axis"])
    assert (fr["frames"], fr["step"], fr["parameters"]["axis"]) == (3, 20, 1) and set(fr["observables"])
    assert main(["metrics", str(done), "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert all(got[k] == v for k, v in expected.items())


# --- damaged bytes: one line, at once ----------------------------------------------------------------

def _flip(data: bytes, seed: int = 32, count: int = 300) -> bytes:
    b = bytearray(data)
    for i in np.random.default_rng(seed).integers(64, len(b), count):
        b[i] ^= 0x5A
    return bytes(b)


_READ = """
import sys
from pdjax.output.h5md import read_frame
try:
    read_frame(sys.argv[1])
except ValueError as e:
    print(e)
"""


def _read_elsewhere(path: Path, *prelude: str) -> str:
    """read_frame's message for ``path`` in another process (a hang fails the test there, not the run)."""
    code = "\n".join(prelude) + _READ
    r = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stderr == "", r.stderr
    return r.stdout.strip()


@pytest.mark.parametrize("damage, words", [
    (lambda d: d[:8], ["damaged"]),  # the signature alone
    (lambda d: d[:8] + bytes(255 - x for x in d[8:40]) + d[40:], ["damaged"]),  # the superblock
    (lambda d: d[:1024] + bytes(1024) + d[2048:], ["damaged"]),  # object headers near the start
])
def test_a_damaged_file_is_said_to_be_damaged(done, tmp_path, damage, words):
    out = tmp_path / "bad.h5"
    out.write_bytes(damage(done.read_bytes()))
    _refused(read_frame, out, "bad.h5", *words)
    _refused(read_checkpoint, out, "bad.h5", *words)


def test_bytes_flipped_all_over_a_closed_file_are_an_answer_not_a_hang(done, tmp_path):
    """HDF5 in SWMR mode retries a block whose checksum fails, sleeping twice as long each time; a
    closed file is read outside SWMR mode, where the first failure is the answer."""
    out = tmp_path / "flipped.h5"
    out.write_bytes(_flip(done.read_bytes()))
    assert "damaged" in _read_elsewhere(out)


def test_a_killed_runs_damaged_file_in_swmr_mode_is_an_answer_not_a_hang(done, tmp_path):
    """A run killed while writing leaves its file marked as open for SWMR writing, which only SWMR
    mode reads: there the retries are bounded."""
    out = tmp_path / "killed.h5"
    shutil.copyfile(done, out)
    mark = ("import h5py, os, sys; f = h5py.File(sys.argv[1], 'r+', libver='latest'); f.swmr_mode = True; "
            "f.flush(); os._exit(0)")
    subprocess.run([sys.executable, "-c", mark, str(out)], check=True, timeout=60)
    with pytest.raises(OSError, match="already open for write"):
        h5py.File(out, "r")
    out.write_bytes(_flip(out.read_bytes(), seed=1))
    assert "damaged" in _read_elsewhere(out)


def test_a_link_that_loops_is_one_line(tmp_path):
    out = tmp_path / "loop.h5"
    with h5py.File(out, "w") as f:
        f.create_group("parameters/pdjax").attrs.update({"spacing": A, "thickness": 1e-3, "axis": 1})
        f["particles"] = h5py.SoftLink("/particles")
    _refused(read_frame, out, "loop.h5", "not a pdjax output file", "link")


def test_a_pipe_is_not_read(tmp_path):
    fifo = tmp_path / "pipe.h5"
    os.mkfifo(fifo)
    assert "is not an HDF5 file" in _read_elsewhere(fifo)  # opening it would wait for a writer for ever


def test_an_empty_file_name_is_named():
    _refused(read_frame, "", "empty ('')")


# --- the resume state and the frames it continues ----------------------------------------------------

@pytest.mark.parametrize("edit, words", [
    (lambda f: f.__delitem__(f"{P}/position/value"), ["position", "'value'"]),
    (lambda f: f.__delitem__(f"{P}/reference_position"), ["reference_position"]),
    (_set(f"{P}/reference_position", lambda a: np.full_like(a, np.nan)), ["reference_position", "NaN"]),
    (lambda f: f["resume/latest"].__setitem__(Ellipsis, [-5, 20]), ["resume state", "slot -5"]),
    (lambda f: f["resume/latest"].__setitem__(Ellipsis, [-1, -1]), ["holds frames but no resume state"]),
    (_recreate("resume/latest", lambda a: a + 0.2), ["resume state", "/resume/latest", "float64"]),
    (lambda f: [f[f"{P}/{k}/{d}"].resize(2, axis=0) for k in ("position", "velocity", "damage")
                for d in ("step", "time", "value")], ["step 20", "no whole frame", "steps 0 to 10"]),
])
def test_a_resume_of_frames_no_run_wrote_is_refused(done, tmp_path, edit, words):
    out = _copy(done, tmp_path, edit)
    _refused(read_checkpoint, out, *words)


def test_a_resume_through_a_symbolic_link_keeps_the_link(done, tmp_path, capsys):
    real = tmp_path / "data" / "real.h5"
    real.parent.mkdir()
    shutil.copyfile(done, real)
    link = tmp_path / "run.h5"
    link.symlink_to(real)
    assert main(["run", "--resume", str(link), "--set", "run.steps=30", "--no-progress"]) == 0
    assert link.is_symlink() and os.path.samefile(link, real)
    assert read_frame(real)["step"] == 30
    assert sorted(p.name for p in real.parent.iterdir()) == ["real.h5"]  # no temporary or lock file left
    capsys.readouterr()


def test_a_reader_opening_the_file_as_a_resume_starts_does_not_stop_the_resume(done, tmp_path):
    """HDF5 locks a closed file while a reader opens it, and refuses a writer at once meanwhile ('unable
    to lock file', errno 11): a `pdjax metrics` polling the file made a resume exit 1 (found in CI).
    The writer now waits for the lock; here a reader holds it for a second."""
    import time

    from pdjax.output.h5md import _reopen

    out = _copy(done, tmp_path)
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time, h5py; f = h5py.File(sys.argv[1], 'r'); "
                               "print('open', flush=True); time.sleep(1.0); f.close()", str(out)],
                              stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "open"
    t0 = time.perf_counter()
    f = _reopen(out)
    try:
        assert f["particles/target/position/value"].shape[0] == 3
    finally:
        f.close()
    holder.wait(timeout=30)
    assert time.perf_counter() - t0 > 0.2  # it did wait for the reader
