"""LAMMPS scripts as LAMMPS users write them (issue 15, item 7): the commands that change no physics, dump
columns, several runs, loops, include, group velocities, set group type and displace_atoms.

Two parts:

* parse-only tests (no LAMMPS, no run): every new command's notice or refusal, by its text;
* ``tests/data/lammps_corpus/in.*``: each script run by LAMMPS itself (skipped without the lammps module)
  and by ``pdjax run``, each in its own copy of the corpus folder, and the two dump files compared frame by
  frame, atom by atom (ids, types, mass exactly; positions, velocities, forces, damage to the tolerances
  below).  Measured with LAMMPS 22 Jul 2025 (``python -m pytest -q tests/test_lammps_corpus.py -k corpus``,
  the numbers in CORPUS_MEASURED): positions agree to <= 2e-17 m (round-off of mm-sized coordinates),
  velocities to <= 6e-12 and forces to <= 1e-10 of their frame's largest value, damage to <= 2e-15; the
  test's bounds are 1e-15 m, 1e-9 relative and 1e-12.  Scripts of several runs are compared as written:
  LAMMPS's set-up at each later run is repeated (run.setup_at).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from pdjax import cli
from pdjax.lammps import (IGNORED_COMMANDS, LammpsInputError, deck_to_scene_dict, load_lammps_script,
                          parse_lammps_script, parse_lammps_text)
from pdjax.validation.lammps_run import lammps_available
from pdjax.output import dump as dump_io
from pdjax.scene import SceneError, scene_from_dict

CORPUS = Path(__file__).parent / "data" / "lammps_corpus"
SCRIPTS = sorted(p.name for p in CORPUS.glob("in.*"))

HEAD = """units si
boundary s s s
atom_style peri
atom_modify map array
lattice sc 0.0005
region block block -4 4 -3 0 -4 4
create_box 2 block
create_atoms 1 region block
pair_style peri/pmb
pair_coeff * * 7.8092e22 0.0015001 0.00627 0.0
set group all density 2700
set group all volume 1.25e-10
"""
TAIL = """fix 1 all nve
compute dmg all damage/atom
timestep 1e-7
thermo 10
"""
BLOCK = HEAD + TAIL + "run 20\n"


def _deck(text: str, source: str = "in.t", folder=None):
    return parse_lammps_text(text, source, folder=folder)


def _scene_dict(text: str, source: str = "in.t", folder=None) -> dict:
    return deck_to_scene_dict(_deck(text, source, folder))


def _line(text: str, start: str) -> int:
    return next(i for i, line in enumerate(text.splitlines(), 1) if line.startswith(start))


# --------------------------------------------------------------------------------------------------
# commands accepted with a notice
# --------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("command", ["log out.log", "echo screen", "info system", "timer off", "write_data x.data",
                                     "write_restart x.restart", "write_dump all custom x.dump id x y z",
                                     "processors * * 1", "package omp 2", "suffix omp", "newton on",
                                     "comm_modify cutoff 0.003", "thermo_modify norm no flush yes",
                                     "thermo_style custom step ke pe", "shell mkdir out", "restart 100 a.r b.r"])
def test_ignored_commands_give_one_notice_naming_command_and_line(command):
    text = BLOCK.replace("fix 1 all nve\n", f"fix 1 all nve\n{command}\n")
    d = _deck(text)
    deck_to_scene_dict(d)
    line = _line(text, command)
    name = command.split()[0]
    hits = [n for n in d.notices if n.startswith(f"line {line} ({command})")]
    assert len(hits) == 1 and f"{name} ignored: " in hits[0], d.notices
    assert name in IGNORED_COMMANDS


def test_clear_is_refused_naming_the_line():
    text = BLOCK + "clear\n"
    with pytest.raises(LammpsInputError) as e:
        _deck(text, "in.two")
    assert f"in.two line {_line(text, 'clear')} (clear)" in str(e.value) and "split the script" in str(e.value)


def test_print_substitutes_variables_with_the_step_of_its_place():
    text = BLOCK.replace("run 20\n", 'variable r equal 2.5\nprint "r = ${r}, twice $(2*v_r:%.2f)"\nrun 20\n'
                                     'print "done at step $(step)" screen yes\nprint "quiet" screen no\n'
                                     'print "to file" file out.txt\n')
    d = _deck(text)
    assert d.printed == [(0, "r = 2.5, twice 5.00"), (1, "done at step 20"), (1, "to file")]
    after = [n for n in d.notices if "printed when the script is read" in n]
    assert len(after) == 3 and f"after the run at line {_line(text, 'run 20')}" in after[0]
    assert any("print file out.txt ignored" in n for n in d.notices)


def test_cli_prints_notices_and_print_text(capsys):
    assert cli.main(["run", str(CORPUS / "in.plate_impact"), "--print-scene"]) == 0
    out = capsys.readouterr().out
    assert "  notice: line 4 (log plate_impact.log): log ignored" in out
    assert "plate: projectile of radius 1.20 mm at y = 0.00145 m, moving at 250 m/s" in out
    assert "first stage done at step 60" in out and "note: 2 run commands run as one run of 120 steps" in out


# --------------------------------------------------------------------------------------------------
# include, loops, if
# --------------------------------------------------------------------------------------------------

def test_include_reads_the_file_next_to_the_script(tmp_path):
    """Nested includes are read relative to the script's folder (as LAMMPS does when run from there)."""
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "mat.in").write_text("pair_style peri/pmb\npair_coeff * * 7.8092e22 0.0015001 0.00627 0.0\n"
                                             "include sub/more.in\n")
    (tmp_path / "sub" / "more.in").write_text("set group all density 2700\nset group all volume 1.25e-10\n")
    script = tmp_path / "in.main"
    script.write_text(HEAD.split("pair_style")[0] + "include sub/mat.in\n" + TAIL + "run 20\n")
    cwd = os.getcwd()
    os.chdir("/")
    try:
        s = load_lammps_script(script)
    finally:
        os.chdir(cwd)
    assert s.material.density == 2700.0 and s.node_volume == 1.25e-10


def test_include_errors_name_the_file_and_line(tmp_path):
    (tmp_path / "a.in").write_text("variable x equal 1\ninclude b.in\n")
    (tmp_path / "b.in").write_text("include a.in\n")
    script = tmp_path / "in.cyc"
    script.write_text("units si\ninclude a.in\n")
    with pytest.raises(LammpsInputError) as e:
        parse_lammps_script(script)
    assert "b.in line 1 (include a.in)" in str(e.value) and "include cycle" in str(e.value)
    assert "in.cyc -> a.in -> b.in -> a.in" in str(e.value)
    (tmp_path / "b.in").write_text("lattice sc -1\n")
    with pytest.raises(LammpsInputError, match=r"b.in line 1 \(lattice sc -1\): lattice constant must be > 0"):
        parse_lammps_script(script)
    script.write_text("units si\ninclude nothere.in\n")
    with pytest.raises(LammpsInputError, match=r"in.cyc line 2 \(include nothere.in\): include nothere.in: no such file"):
        parse_lammps_script(script)


def test_loop_with_label_next_jump_and_if():
    text = BLOCK.replace("run 20\n", """variable i loop 3
label again
run 10
if "${i} == 2" then "print 'second'" elif "${i} > 2" "print 'last'" else "print 'first'"
next i
jump SELF again
print "after the loop"
variable w index a b
label words
print "word ${w}"
next w
jump SELF words
run 35 upto
""")
    d = _deck(text)
    assert [r.steps for r in d.runs] == [10, 10, 10, 5]
    assert [t for _, t in d.printed] == ["first", "second", "last", "after the loop", "word a", "word b"]
    s = deck_to_scene_dict(d)
    assert s["run"]["steps"] == 35 and s["run"]["output_every"] == 10


def test_endless_loop_and_jump_to_another_file_are_refused():
    with pytest.raises(LammpsInputError, match="endless label/jump loop"):
        _deck(BLOCK.replace("run 20\n", "label top\nvariable a equal 1\njump SELF top\n"))
    with pytest.raises(LammpsInputError, match=r"jump to another file \(other.in\) is not supported"):
        _deck(BLOCK.replace("run 20\n", "jump other.in\n"))
    with pytest.raises(LammpsInputError, match="there is no 'label nowhere'"):
        _deck(BLOCK.replace("run 20\n", "jump SELF nowhere\n"))


# --------------------------------------------------------------------------------------------------
# several runs
# --------------------------------------------------------------------------------------------------

def test_runs_add_up_with_upto_pre_post():
    s = _scene_dict(BLOCK.replace("run 20\n", "run 0\nrun 20 pre no post no\nrun 50 upto\nrun 10 post yes\n"))
    assert s["run"]["steps"] == 60


@pytest.mark.parametrize("between, words", [
    ("fix 2 all setforce 0 0 0", "fix between run commands"),
    ("velocity all set 1 0 0", "velocity between run commands"),
    ("timestep 2e-7", "timestep between run commands"),
    ("thermo 5", "thermo between run commands"),
    ("dump 9 all custom 10 x.dump id x y z", "dump between run commands"),
])
def test_physics_between_runs_is_refused_naming_the_line(between, words):
    text = BLOCK + between + "\nrun 20\n"
    with pytest.raises(LammpsInputError) as e:
        _scene_dict(text, "in.runs")
    msg = str(e.value)
    assert words in msg and f"line {_line(text, between)} ({between})" in msg and "not supported yet" in msg
    assert "variable, print" not in msg or "may stand between them" in msg


def test_harmless_commands_between_runs_and_after_the_last():
    text = BLOCK + 'variable q equal 3\nprint "half"\nthermo 10\nwrite_restart a.r\nrun 20\nunfix 1\n'
    d = _deck(text)
    s = deck_to_scene_dict(d)
    assert s["run"]["steps"] == 40
    assert any(n.startswith(f"line {_line(text, 'unfix 1')} (unfix 1): after the last run") for n in d.notices)


def test_run_keywords_and_indenter_variable_redefined_after_a_run():
    with pytest.raises(LammpsInputError, match="run keyword 'start' is not supported; supported: upto, pre, post"):
        _deck(BLOCK.replace("run 20", "run 20 start 0 stop 100"))
    with pytest.raises(LammpsInputError, match="already at step 20"):
        _deck(BLOCK + "run 10 upto\n")
    text = BLOCK.replace("fix 1 all nve\n", "fix 1 all nve\nvariable y equal 0.003-step*dt*100\n"
                         "fix 2 all indent 1e17 sphere 0 v_y 0 0.0015 units box\n") + "variable y equal 0.004\nrun 20\n"
    with pytest.raises(LammpsInputError, match="variable y, which fix 2 indent uses, is defined again at line"):
        _scene_dict(text)


# --------------------------------------------------------------------------------------------------
# dumps
# --------------------------------------------------------------------------------------------------

def test_dump_columns_any_order_and_dump_modify():
    text = BLOCK.replace("run 20", """dump 1 all custom 10 b.dump fx id c_dmg vz x type mass xu
dump_modify 1 format float %20.15g format 2 %5d sort id
dump_modify 1 every 20 flush yes pad 3 colname 1 f_x
run 40""")
    d = _deck(text)
    s = scene_from_dict(deck_to_scene_dict(d))
    out = s.output
    assert out.dump_columns == "fx id c_dmg vz x type mass xu" and out.dump_every == 20
    assert out.dump_format == "%20.15g %5d %20.15g %20.15g %20.15g %d %20.15g %20.15g"
    assert s.run.output_every == 10
    assert any("dump_modify flush, pad, colname ignored" in n for n in d.notices)


@pytest.mark.parametrize("change, words", [
    ("dump 1 all custom 10 b.dump id x y z c_nope", "dump column c_nope; pdjax's dump columns are id, type"),
    ("dump 1 all custom 10 b.dump id x y z q", "dump column q"),
])
def test_dump_columns_refused_name_the_column_and_what_is_allowed(change, words):
    text = BLOCK.replace("run 20", change + "\nrun 20")
    with pytest.raises(LammpsInputError) as e:
        _scene_dict(text)
    assert words in str(e.value) and f"line {_line(text, 'dump 1')}" in str(e.value)
    assert "c_ID with ID a compute damage/atom (dmg)" in str(e.value)


@pytest.mark.parametrize("modify, words", [
    ("dump_modify 1 thresh c_dmg > 0.5", "dump_modify thresh is not supported"),
    ("dump_modify 1 format line \"%d %g\"", "format line has 2 formats for the 4 columns"),
    ("dump_modify 1 format float %s", "pdjax writes one C format per column"),
    ("dump_modify 1 sort x", "sort 'x' is not supported; supported: id, off"),
    ("dump_modify 2 sort id", "dump ID '2' is not defined"),
    ("dump_modify 1 bogus 1", "dump_modify keyword 'bogus' is not supported"),
])
def test_dump_modify_refusals(modify, words):
    text = BLOCK.replace("run 20", "dump 1 all custom 10 b.dump id x y z\n" + modify + "\nrun 20")
    with pytest.raises(LammpsInputError) as e:
        _deck(text)
    assert words in str(e.value) and f"line {_line(text, modify)} (" in str(e.value)


def test_scene_dump_settings_are_validated():
    base = _scene_dict(BLOCK.replace("run 20", "dump 1 all custom 10 b.dump id x y z c_dmg\nrun 20"))
    for out, words in (({"dump_columns": "id x q"}, "'output.dump_columns' = 'id x q': unknown column 'q'; allowed: id"),
                       ({"dump_columns": "id x", "dump_format": "%d"}, "'output.dump_format' = '%d': 1 formats for the 2"),
                       ({"dump_columns": "id x", "dump_format": "%d %s"}, "'%s' is not one C format"),
                       ({"dump_every": 15}, "'output.dump_every' = 15: must be a multiple of run.output_every = 10")):
        raw = {**base, "output": {**base["output"], **out}}
        with pytest.raises(SceneError) as e:
            scene_from_dict(raw)
        assert words in str(e.value), str(e.value)


def test_dump_writer_columns(tmp_path):
    x = np.array([[0.0, 1.0, 2.0], [3.0, 4.0, 5.0]])
    v, f = x + 10, x + 20
    with open(tmp_path / "d", "w") as fh:
        dump_io.write_frame(fh, 7, x, np.array([0.0, 0.5]), columns="fy id type vx c_1 zu mass", v=v, f=f,
                            types=np.array([1, 2]), mass=2200.0, fmt="%g %d %d %g %g %g %g")
    lines = (tmp_path / "d").read_text().splitlines()
    assert lines[1] == "7" and lines[8] == "ITEM: ATOMS fy id type vx c_1 zu mass"
    assert lines[9:] == ["21 1 1 10 0 2 2200", "24 2 2 13 0.5 5 2200"]


# --------------------------------------------------------------------------------------------------
# velocity on groups, set group type, displace_atoms
# --------------------------------------------------------------------------------------------------

def test_velocity_on_a_slab_group_and_null_components():
    import pdjax

    text = BLOCK.replace("fix 1 all nve", "region top block INF INF -1.5 INF INF INF\ngroup top region top\n"
                         "velocity top set 0 7 NULL units box\nvelocity all set 2 NULL NULL sum yes units box\nfix 1 all nve")
    sim = pdjax.setup(scene_from_dict(_scene_dict(text)))
    top = sim.reference_positions[:, 1] > -1.5 * 5e-4
    np.testing.assert_array_equal(sim.v0[:, 0], 2.0)
    np.testing.assert_array_equal(sim.v0[:, 1], np.where(top, 7.0, 0.0))
    assert not sim.v0[:, 2].any()


def test_velocity_on_a_group_of_no_planes_is_refused():
    text = BLOCK.replace("fix 1 all nve", "region ball sphere 0 -1 0 2\ngroup ball region ball\n"
                         "velocity ball set 0 -5 0 units box\nfix 1 all nve")
    with pytest.raises(LammpsInputError) as e:
        _scene_dict(text)
    assert f"line {_line(text, 'velocity ball')}" in str(e.value) and "velocity on group ball" in str(e.value)
    assert "depends on one coordinate" in str(e.value)


def test_set_group_type_and_set_type():
    import pdjax
    from pdjax.simulation import node_types

    text = BLOCK.replace("fix 1 all nve", "region top block INF INF -0.5 INF INF INF\ngroup top region top\n"
                         "set group top type 2\nfix 1 all nve")
    s = scene_from_dict(_scene_dict(text))
    x0 = pdjax.setup(s).reference_positions
    np.testing.assert_array_equal(node_types(s, x0), np.where(x0[:, 1] > -0.25e-3, 2, 1))
    # set type 2 type 1, then type 2 again on a sphere: not regions of the script any more, still exact
    text2 = text.replace("set group top type 2", "set group top type 2\nregion b sphere 0 0 0 2.5\nset region b type 1\n"
                         "set type 1 type 2\nset group top type 1")
    s2 = scene_from_dict(_scene_dict(text2))
    inside = np.linalg.norm(x0, axis=1) <= 2.5 * 5e-4 + 1e-12
    want = np.where(x0[:, 1] > -0.25e-3, 1, 2)
    np.testing.assert_array_equal(node_types(s2, x0), want)
    assert len(s2.types) > 1 and inside.any()


def test_displace_atoms():
    s = _scene_dict(BLOCK.replace("set group all density", "displace_atoms all move 2 0 -1\nset group all density"))
    assert s["target"]["bounds"] == pytest.approx([-1e-3, 3e-3, -1.5e-3, 0.0, -2.5e-3, 1.5e-3])
    for change, words in (("displace_atoms all move 0.5 0 0", "not a whole number of lattice spacings"),
                          ("region r block INF INF -1 INF INF INF\ngroup g region r\ndisplace_atoms g move 1 0 0",
                           "displace_atoms of group g"),
                          ("group g region block\ndisplace_atoms all move 1 0 0", "displace_atoms after group")):
        text = BLOCK.replace("set group all density", change + "\nset group all density")
        with pytest.raises(LammpsInputError) as e:
            _scene_dict(text)
        assert words in str(e.value) and f"line {_line(text, 'displace_atoms')}" in str(e.value)


# --------------------------------------------------------------------------------------------------
# the corpus, against LAMMPS
# --------------------------------------------------------------------------------------------------

def test_corpus_scripts_convert():
    for name in SCRIPTS:
        s = load_lammps_script(CORPUS / name)
        assert s.output.dump, name


def _read_dump(path: Path) -> list[tuple[int, list[str], np.ndarray]]:
    """(step, column names, rows sorted by id) of every frame of a LAMMPS text dump."""
    frames, lines, i = [], path.read_text().splitlines(), 0
    while i < len(lines):
        step, n, names = int(lines[i + 1]), int(lines[i + 3]), lines[i + 8].split()[2:]
        rows = np.array([[float(w) for w in ln.split()] for ln in lines[i + 9: i + 9 + n]])
        frames.append((step, names, rows[np.argsort(rows[:, names.index("id")])]))
        i += 9 + n
    return frames


def _lammps(folder: Path, script: str) -> None:
    from pdjax.validation.lammps_run import open_lammps

    cwd = os.getcwd()
    os.chdir(folder)  # LAMMPS opens include and dump files relative to its working folder
    lmp = open_lammps()
    try:
        lmp.file(script)
    finally:
        lmp.close()
        os.chdir(cwd)


# in.ramp_loop runs 4 x 25 steps: LAMMPS sets up again at steps 25, 50 and 75 (forces recomputed, bonds
# tested again), which changes its trajectory by 3.5e-7 m at step 50 against one run of 100 steps; pdjax
# repeats those set-ups (run.setup_at), so the script is compared as written.
CORPUS_MEASURED = {  # max |pdjax - LAMMPS| over the frames: positions (m); velocities, forces / their frame's max; damage
    "in.block_plane": "x 2e-17, f 4e-11, damage 2e-15", "in.plate_impact": "x 6e-18, v 3e-13, damage 0",
    "in.ramp_loop": "x 5e-18, v 5e-12, damage 1.3e-15 (as written: set-ups at 25, 50, 75)",
    "in.set_up_again": "x 1e-18, v 4e-13, f 4e-13, damage 1.3e-15 (set-ups at 0 and 6, none at 3)", "in.shifted_cylinder": "x 7e-18, damage 8e-16",
    "in.staged_output": "x 3e-18, v 6e-12, f 9e-11, damage 1.2e-15", "in.two_layers": "x 5e-18, v 1e-12, f 2e-12, damage identical (up to 0.62: the top layer starts at 40 m/s)",
}


def _compare(ref: list, got: list, name: str, upto: int | None = None) -> None:
    ref = [f for f in ref if upto is None or f[0] <= upto]
    got = [f for f in got if upto is None or f[0] <= upto]
    assert [f[0] for f in got] == [f[0] for f in ref], name
    for (step, names, a), (_, names_p, b) in zip(ref, got):
        assert names_p == names, (name, names_p, names)
        for k, c in enumerate(names):
            r, p = a[:, k], b[:, k]
            where = f"{name} step {step} column {c}"
            if c in ("id", "type", "mass"):
                np.testing.assert_array_equal(p, r, err_msg=where)
            elif c in ("x", "y", "z", "xu", "yu", "zu"):
                assert np.abs(p - r).max() <= 1e-15, where  # metres; mm-sized coordinates
            elif c.startswith("c_"):
                assert np.abs(p - r).max() <= 1e-12, where
            else:
                assert np.abs(p - r).max() <= 1e-9 * max(np.abs(r).max(), 1e-300), where


@pytest.mark.slow
@pytest.mark.skipif(not lammps_available(), reason="LAMMPS (Python module with the PERI package) is not installed")
@pytest.mark.parametrize("name", SCRIPTS)
def test_corpus_against_lammps(name, tmp_path, capsys):
    lam, pdj = tmp_path / "lammps", tmp_path / "pdjax"
    shutil.copytree(CORPUS, lam)
    shutil.copytree(CORPUS, pdj)
    dump = load_lammps_script(CORPUS / name).output.dump
    _lammps(lam, name)
    ref = _read_dump(lam / dump)
    cwd = os.getcwd()
    os.chdir(pdj)
    try:
        assert cli.main(["run", name, "-o", "out.h5", "--no-progress"]) == 0
    finally:
        os.chdir(cwd)
    out = capsys.readouterr().out
    assert f"LAMMPS script {name}" in out
    got = _read_dump(pdj / dump)
    _compare(ref, got, name)


def test_later_runs_set_up_again_unless_pre_no():
    """run.setup_at lists the steps where LAMMPS sets up again: each later run, not one with pre no; a
    set-up at step 0 after a run 0 (the bonds then exist, so bonds can break at step 1)."""
    text = BLOCK.replace("run 20\n", "run 0\nrun 10\nrun 5 pre no\nrun 5\n")
    scene = _scene_dict(text)
    assert scene["run"]["steps"] == 20 and scene["run"]["setup_at"] == [0, 15]
    assert "setup_at" not in _scene_dict(BLOCK)["run"]
    sim_cfg = __import__("pdjax").setup(scene_from_dict(scene)).config
    assert sim_cfg.first_break == 1
