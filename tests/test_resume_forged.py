"""Resumes that refuse forged or copied resume states (issue 32): a description whose fields a run
never writes (its SHA-256 recomputed, so only the fields' own checks can tell), a stored scene that
is not TOML or does not fit the state, and a recorded text dump that is not the run's own: outside the
output's folder, or another file that the resume would cut, append to or write over.  Each is one
line on stderr and exit 2, and no file changes."""

import json
import os
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from pdjax.cli import main
from pdjax.output import dump as dump_io
from pdjax.output.checkpoint import digest
from pdjax.output.h5md import H5MDWriter, read_checkpoint
from pdjax.scene import SceneError, dumps_toml
from pdjax.simulation import resume_scene
from scenes import disc

SCENE = disc("forged")
PRECIOUS = b"my precious results\n"


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    """A finished run (frames at steps 0, 10, 20) with its dump; tests copy it before changing it."""
    d = tmp_path_factory.mktemp("done")
    (d / "s.toml").write_text(dumps_toml(SCENE))
    assert main(["run", str(d / "s.toml"), "-o", str(d / "run.h5"), "--dump", str(d / "run.dump"),
                 "--no-progress"]) == 0
    return d / "run.h5"


def _one_error(err: str, *words: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("pdjax: error: ") and "Traceback" not in err, err
    for w in words:
        assert w in lines[0], f"{w!r} not in: {lines[0]}"
    return lines[0]


def _forge(path: Path, change, checksum: bool = True) -> None:
    """Both resume slots' descriptions changed by ``change(meta)`` (or replaced by the bytes it returns),
    their SHA-256 recomputed as a forger would (or removed, as in a file from before checksums)."""
    with h5py.File(path, "r+") as f:
        for s in "ab":
            g = f["resume"][s]
            if g["meta"].shape[0] == 0:
                continue
            meta = json.loads(g["meta"][()].tobytes())
            raw = change(meta)
            b = np.frombuffer(raw if isinstance(raw, bytes) else json.dumps(meta).encode(), np.uint8)
            g["meta"].resize(len(b), axis=0)
            g["meta"][:] = b
            if checksum:
                g["sha256"][...] = digest(g["state"][()], g["meta"][()])
            else:
                del g["sha256"]


def _copy(done: Path, folder: Path, dump: bool = True) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(done, folder / "run.h5")
    if dump:
        shutil.copyfile(done.with_suffix(".dump"), folder / "run.dump")
    return folder / "run.h5"


def _resume(out: Path, *extra: str) -> int:
    return main(["run", "--resume", str(out), "--set", "run.steps=30", "--no-progress", *extra])


def _dtype_object(meta):
    meta["tree"]["fields"]["u"]["dtype"] = "|O"


def _set(key, value):
    return lambda meta: meta.__setitem__(key, value)


# --- 1. every field of the description, checked on its own ------------------------------------------

@pytest.mark.parametrize("change, words", [
    (_set("frames", -7), ["field 'frames' = -7", "from 1 to 21"]),
    (_set("frames", 99), ["field 'frames' = 99"]),
    (_set("e0", float("nan")), ["field 'e0' = nan", "finite"]),
    (_set("step", 10**30), ["field 'step'"]),
    (lambda m: m.update(step=10, dump_last=None), ["field 'step' = 10", "step counter says 20"]),
    (_set("devices", 0), ["field 'devices' = 0"]),
    (_set("switched_at", -1), ["field 'switched_at' = -1"]),
    (_set("dump_last", [0, 20]), ["field 'dump_last'"]),
    (lambda m: m["grown"].__setitem__("contact_rows", -4), ["field 'grown.contact_rows' = -4", "capacity"]),
    (lambda m: m["grown"].__setitem__("flux", 1), ["field 'grown'"]),
    (_dtype_object, ["field 'tree.u.dtype' = '|O'"]),
    (lambda m: m["tree"].__setitem__("type", "Exploit"), ["field 'tree.type' = 'Exploit'", "allowed: State"]),
    (lambda m: m["tree"]["fields"]["u"]["shape"].__setitem__(1, 5), ["field 'tree.u.shape' = [3, 5]", "bytes"]),
    (lambda m: b"{not json \xff\xfe", ["description", "cannot be read"]),
    (lambda m: b"[1, 2]", ["field 'meta'"]),
], ids=["frames<0", "frames>steps", "e0 NaN", "step huge", "step not the state's", "devices 0", "switched_at<0",
        "dump_last short", "grown<0", "grown unknown", "dtype object", "type unknown", "shape", "not UTF-8",
        "not an object"])
def test_a_forged_description_is_refused_naming_its_field(done, tmp_path, change, words):
    out = _copy(done, tmp_path, dump=False)
    _forge(out, change)
    with pytest.raises(ValueError) as e:
        read_checkpoint(out)
    for w in ["its resume state is damaged", *words]:
        assert w in str(e.value), str(e.value)


def test_a_forged_state_without_its_checksum_is_refused_by_the_command_and_left_as_it_is(done, tmp_path, capsys):
    out = _copy(done, tmp_path)
    _forge(out, _set("e0", float("nan")), checksum=False)
    before = out.read_bytes()
    assert _resume(out) == 2
    _one_error(capsys.readouterr().err, "--resume", str(out), "resume state is damaged", "field 'e0' = nan",
               "without --resume")
    assert out.read_bytes() == before


def test_capacities_larger_than_the_nodes_can_need_are_refused(done, tmp_path, capsys):
    """Within int32, so only the scene tells: a contact list of 147 nodes never needs 10^6 partners."""
    out = _copy(done, tmp_path)
    _forge(out, lambda m: m["grown"].__setitem__("contact_capacity", 10**6))
    before = out.read_bytes()
    assert _resume(out) == 2
    _one_error(capsys.readouterr().err, "field 'grown.contact_capacity' = 1000000", "147 nodes", "memory")
    assert out.read_bytes() == before


# --- 2. the stored scene: TOML text, and the scene of the state ------------------------------------

@pytest.mark.parametrize("value, words", [(42, ["int64 42", "not the scene's TOML text"]),
                                          ("[material\ndensity = ", ["not valid TOML"])], ids=["int", "bad TOML"])
def test_a_stored_scene_that_is_not_toml_text_is_refused(done, tmp_path, value, words):
    out = _copy(done, tmp_path, dump=False)
    with h5py.File(out, "r+") as f:
        f["parameters/pdjax"].attrs["scene_toml"] = value
    with pytest.raises(SceneError) as e:
        resume_scene(out)
    for w in [str(out), "stored scene", "scene_toml", "is damaged", *words]:
        assert w in str(e.value), str(e.value)


@pytest.mark.parametrize("edits, words", [
    ([("radius = 0.002\n", "radius = 0.0025\n")], ["field 'tree.u' is float64 of shape (3, 147)", "nodes"]),
    ([("contact = false\n", "contact = true\n"),
      ('bond_kernel = "jax"\n', 'bond_kernel = "jax"\ncontact_kernel = "jax"\n')],
     ["lacks tree.contact.", "147 nodes"]),
], ids=["another plate", "another term"])
def test_a_stored_scene_the_state_does_not_fit_is_refused_naming_both(done, tmp_path, capsys, edits, words):
    out = _copy(done, tmp_path)
    with h5py.File(out, "r+") as f:
        a = f["parameters/pdjax"].attrs
        for old, new in edits:
            assert old in a["scene_toml"]
            a["scene_toml"] = a["scene_toml"].replace(old, new)
    before = out.read_bytes()
    assert _resume(out) == 2
    _one_error(capsys.readouterr().err, str(out), "resume state does not fit its stored scene", *words)
    assert out.read_bytes() == before


# --- 3. the recorded dump: the run's own, beside its output, or nothing written ---------------------

def test_a_recorded_dump_outside_the_folder_is_never_written(done, tmp_path, capsys):
    out = _copy(done, tmp_path / "sub")
    victim = tmp_path / "victim.dump"
    victim.write_bytes(done.with_suffix(".dump").read_bytes())  # another run's dump, a frame at its start
    before = victim.read_bytes()
    for checksum in (True, False):
        _forge(out, _set("dump", "../victim.dump"), checksum=checksum)
        assert _resume(out) == 2
        _one_error(capsys.readouterr().err, "'../victim.dump'", "outside the folder", f"--dump {victim}",
                   "--dump NEW.dump")
    assert victim.read_bytes() == before


def test_a_recorded_dump_through_a_link_out_of_the_folder_is_never_written(done, tmp_path, capsys):
    out = _copy(done, tmp_path / "sub", dump=False)
    victim = tmp_path / "victim.dump"
    victim.write_bytes(done.with_suffix(".dump").read_bytes())
    (tmp_path / "sub" / "run.dump").symlink_to(victim)
    assert _resume(out) == 2
    _one_error(capsys.readouterr().err, "'run.dump'", os.path.realpath(victim), "outside the folder")
    assert victim.read_bytes() == done.with_suffix(".dump").read_bytes()


def test_a_record_without_the_last_frame_cuts_nothing(done, tmp_path, capsys):
    """A state from before pdjax kept the dump's last frame (or a forged one) that names another file
    of the folder: the file holds more than the record, and nothing tells whose the rest is."""
    out = _copy(done, tmp_path)
    victim = tmp_path / "victim.dump"
    victim.write_bytes(done.with_suffix(".dump").read_bytes())
    _forge(out, lambda m: m.update(dump="victim.dump", dump_bytes=0, dump_last=None), checksum=False)
    assert _resume(out) == 2
    _one_error(capsys.readouterr().err, str(victim), "records 0", "--dump NEW.dump")
    assert victim.read_bytes() == done.with_suffix(".dump").read_bytes()


def test_a_record_without_the_last_frame_still_appends_to_a_dump_that_ends_there(done, tmp_path):
    dump = tmp_path / "run.dump"
    dump.write_bytes(done.with_suffix(".dump").read_bytes())
    size = dump.stat().st_size
    assert dump_io.mismatch(dump, size, None) is None
    assert "records" in dump_io.mismatch(dump, size - 10, None)
    out = _copy(done, tmp_path, dump=False)
    _forge(out, lambda m: m.pop("dump_last"))
    assert _resume(out) == 0
    grown = dump.read_bytes()
    assert grown[:size] == done.with_suffix(".dump").read_bytes() and b"ITEM: TIMESTEP\n30\n" in grown[size:]


def _no_frame(path: Path, dump: str = "", scene_dump: str | None = None) -> Path:
    """A file as a run stopped before its first frame leaves it: its scene and its dump's name."""
    toml = dumps_toml(SCENE if scene_dump is None else {**SCENE, "output": {"dump": scene_dump}})
    H5MDWriter(path, reference_position=np.zeros((1, 3)), clamped=np.zeros(1, bool), scene_toml=toml,
               attrs={"dump": dump}).close()
    return path


@pytest.mark.parametrize("dump, scene_dump, victim, words", [
    ("victim.dump", None, "victim.dump", ["has no frame yet", "holds 20 bytes", "--dump victim.dump"]),
    ("../victim.dump", None, "../victim.dump", ["outside the folder"]),
    ("", "victim.dump", "victim.dump", ["has no frame yet", "move that file away"]),
], ids=["its parameter", "the folder above", "its scene's"])
def test_a_file_with_no_frame_never_writes_over_a_file_it_did_not_write(tmp_path, monkeypatch, capsys, dump,
                                                                        scene_dump, victim, words):
    (tmp_path / "sub").mkdir()
    monkeypatch.chdir(tmp_path / "sub")
    out = _no_frame(tmp_path / "sub" / "run.h5", dump, scene_dump)
    (tmp_path / "sub" / victim).write_bytes(PRECIOUS)
    assert main(["run", "--resume", "run.h5", "--no-progress"]) == 2
    _one_error(capsys.readouterr().err, victim, *words)
    assert (tmp_path / "sub" / victim).read_bytes() == PRECIOUS and read_checkpoint(out)[1] is None


def test_a_file_with_no_frame_makes_an_empty_dump_of_its_own_anew(tmp_path, monkeypatch):
    """As a run killed while compiling leaves it: the dump it opened, still empty."""
    monkeypatch.chdir(tmp_path)
    _no_frame(tmp_path / "run.h5", "run.dump")
    (tmp_path / "run.dump").write_bytes(b"")
    assert main(["run", "--resume", "run.h5", "--no-progress"]) == 0
    assert (tmp_path / "run.dump").read_bytes().startswith(b"ITEM: TIMESTEP\n0\n")


def test_the_users_own_dump_given_explicitly_is_written(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _no_frame(tmp_path / "run.h5", "victim.dump")
    (tmp_path / "victim.dump").write_bytes(PRECIOUS)
    assert main(["run", "--resume", "run.h5", "--dump", os.path.join(".", "victim.dump"), "--no-progress"]) == 0
    assert (tmp_path / "victim.dump").read_bytes().startswith(b"ITEM: TIMESTEP\n0\n")
