"""The error-against-run-time study (`pdjax.validation.error_vs_time`): its measuring pieces, and a quick study."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from pdjax.validation import error_vs_time as evt


@pytest.mark.parametrize("factor", [0.25, 0.65, 1.0])
def test_time_grid_ends_at_t_end_inside_the_limit(factor):
    sharp, t_end = 1.525e-7, 3.16e-5
    dt, steps, every = evt.time_grid(t_end, sharp, factor)
    assert steps * dt == pytest.approx(t_end, rel=1e-14)
    assert dt <= factor * sharp < t_end / (steps - 1)  # the largest such step
    assert every * dt == pytest.approx(evt.FRAME, rel=0.5)
    # the scene's own 1e-7 s at the paper's lattice: exactly its 316 steps
    assert evt.time_grid(3.16e-5, sharp, 1e-7 / sharp)[1] == 316


def test_peak_is_the_vertex_of_a_sampled_parabola_and_an_end_otherwise():
    t = np.array([0.0, 0.3, 0.9, 1.4, 2.2, 3.0])
    f = 5.0 - 2.0 * (t - 1.2) ** 2
    assert evt.peak(t, f) == pytest.approx(5.0, rel=1e-12)  # not the top sample, 4.92
    tt = np.linspace(0.0, 10.0, 11)
    g = np.exp(-((tt - 4.3) ** 2) / 8.0)
    assert abs(evt.peak(tt, g) - 1.0) < 0.01 < 1.0 - g.max()
    assert evt.peak(tt, tt) == 10.0  # rising to the end: the last sample


def _disc_lattice(a: float, r_dmg: float, shift=(0.0, 0.0)):
    g = np.arange(-6e-3, 6e-3 + a / 2, a)
    x, z = np.meshgrid(g, g, indexing="ij")
    cols = np.stack([x.ravel(), z.ravel()], 1)
    x0 = np.concatenate([np.stack([cols[:, 0], np.full(len(cols), y), cols[:, 1]], 1) for y in (0.0, -a)])
    dmg = (np.hypot(x0[:, 0] - shift[0], x0[:, 2] - shift[1]) < r_dmg).astype(float)
    return x0, dmg


def test_damage_grid_is_the_same_field_on_any_lattice_and_l1_is_the_damaged_area():
    r_dmg, radius = 2e-3, 5e-3
    fields = {}
    for a in (5e-4, 2.5e-4, 5e-4 / 3):
        x0, dmg = _disc_lattice(a, r_dmg)
        fields[a] = evt.damage_grid(x0, dmg, a, np.zeros(3), radius)
        assert evt.damage_grid(x0, 0 * dmg, a, np.zeros(3), radius).max() == 0.0
    assert np.mean(np.abs(fields[5e-4] - fields[2.5e-4])) < 0.02
    assert np.mean(np.abs(fields[2.5e-4] - fields[5e-4 / 3])) < 0.02
    # against an undamaged plate: the damaged fraction of the grid's disc, (r_dmg / radius)^2
    assert np.mean(fields[2.5e-4]) == pytest.approx((r_dmg / radius) ** 2, rel=0.05)
    # measured from the impact point: a hole around an off-centre impact is the same field
    c = np.array([1.2e-4, 0.0, -0.7e-4])
    x0, dmg = _disc_lattice(2.5e-4, r_dmg, shift=(c[0], c[2]))
    assert np.mean(np.abs(evt.damage_grid(x0, dmg, 2.5e-4, c, radius) - fields[2.5e-4])) < 0.01


def test_the_m3_path_holds_the_fracture_energy_and_the_paper_micromodulus():
    import pdjax

    assert evt.micromodulus(evt.HORIZON) == pytest.approx(pdjax.load_scene("plate-impact").material.micromodulus,
                                                          rel=1e-4)
    horizons = (1.5e-3, 7.5e-4, 5e-4)  # the library's micromodulus: 18 K / (pi horizon^4), to the bit
    assert [evt.micromodulus(h) for h in horizons] == [18.0 * evt.BULK / (math.pi * h**4) for h in horizons]
    g0 = [9 / 5 * evt.BULK * h * evt.fixed_g0_s00(h) ** 2 for h in horizons]
    assert g0 == pytest.approx([g0[0]] * 3, rel=1e-12)
    sets = dict(s.split("=") for s in evt.lattice_sets(2.5e-4, 1.5e-3))
    assert float(sets["material.horizon"]) / 2.5e-4 == pytest.approx(6.0002)  # catches 6 whole spacings


def test_the_runs_are_kept_with_the_study():
    """Run from the repository, the study reads and writes its record in studies/error-vs-time."""
    study = Path(__file__).resolve().parents[1] / "studies" / "error-vs-time"
    assert evt.OUT == study / "error_vs_time.json"
    rows, fields = evt.load(evt.OUT)
    assert sorted(r["name"] for r in rows) == sorted(c.name for c in evt.cases(False)) and "base/15" in fields


def test_pareto_keeps_what_nothing_beats():
    pts = [(1.0, 5.0), (2.0, 1.0), (3.0, 2.0), (0.5, 9.0), (2.0, 1.0)]
    assert evt.pareto(pts) == [True, True, False, True, True]


@pytest.mark.slow
def test_quick_study(tmp_path):
    """Three cases on the 985-node plate through the command line: the reference compares to 0 with itself, the
    base case reads what `pdjax.run` gives for its first member, and a rerun redoes nothing."""
    import pdjax

    out = tmp_path / "q.json"
    assert evt.main(["--quick", "--out", str(out), "--markdown", str(tmp_path / "t.md")]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [r["name"] for r in rows] == ["base", "dt 0.5", "a 0.375 m4"]
    assert all(m["status"] == "ok" for r in rows for m in r["members_run"])
    fields = dict(np.load(out.with_suffix(".npz")))
    ans, ref, _, text = evt.analyse(rows, fields)
    assert ref["name"] == "a 0.375 m4"
    base = next(a for a in ans if a["name"] == "base")
    # the base case's errors are its distances from the reference, computed here from the rows and fields
    base_radius = np.mean([m["perforation_radius"] for m in rows[0]["members_run"]])
    ref_radius = np.mean([m["perforation_radius"] for m in rows[2]["members_run"]])
    assert base["perforation_radius_err"] == pytest.approx(abs(base_radius - ref_radius), abs=1e-15)
    base_field = np.mean([fields[f"base/{i}"] for i in range(base["K"])], axis=0)
    if len(base_field) == len(ref["field"]):
        assert base["damage_l1"] == pytest.approx(float(np.mean(np.abs(base_field - ref["field"]))))
    k1 = next(a for a in ans if a["name"] == "K 1")
    first = rows[0]["members_run"][0]
    assert k1["perforation_radius"] == first["perforation_radius"]
    assert base["perforation_radius"] == pytest.approx(np.mean([m["perforation_radius"] for m in rows[0]["members_run"]]))
    assert math.isfinite(base["damage_l1"]) and base["damage_l1"] > 0.0
    assert rows[0]["steps"] == 316 and rows[1]["dt"] <= 0.5 * rows[1]["sharp"]
    sets = (evt.base_sets(evt.REDUCED) + evt.lattice_sets(5e-4, evt.HORIZON)
            + [f"run.dt={rows[0]['dt']!r}", "run.steps=316", f"run.output_every={rows[0]['output_every']}",
               f"indenter.center={first['center']}"])
    direct = pdjax.run(pdjax.setup(pdjax.load_scene("plate-impact", sets)), progress=False, log=None)
    assert direct.metrics["perforation_radius"] == first["perforation_radius"]
    assert "| base | base | 985 |" in (tmp_path / "t.md").read_text() and text in (tmp_path / "t.md").read_text()
    before = out.read_text()
    assert evt.main(["--quick", "--out", str(out), "--plot", str(tmp_path / "p.png")]) == 0
    assert out.read_text() == before  # every case found: nothing run again
    assert (tmp_path / "p.png").stat().st_size > 10_000


def test_an_unknown_case_is_refused_by_name(tmp_path, capsys):
    """--only with a name no case has stops before any run, naming it and the cases there are."""
    with pytest.raises(SystemExit):
        evt.main(["--only", "bsae", "--out", str(tmp_path / "runs.json")])
    err = capsys.readouterr().err
    assert "--only 'bsae': no such case" in err and "base" in err
    assert not (tmp_path / "runs.json").exists()
