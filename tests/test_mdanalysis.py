"""H5MD as its readers take it (issue 33): SI unit attributes on every time and value dataset, and a run
opened with MDAnalysis (`pdjax.output.mdanalysis.universe`), whose positions, velocities, times and node
types are pdjax's own reader's (`read_frame`).  Skips without MDAnalysis (.ci/run installs it)."""

import h5py
import numpy as np
import pytest

from pdjax.cli import main
from pdjax.output.h5md import UNITS, read_frame
from pdjax.scene import dumps_toml
from scenes import disc

SCENE = disc("mda", clamp=[{"shape": "cylinder", "axis": "y", "center": [0.0, 0.0], "radius": 1.6e-3,  # a ring held
                             "lo": -1e-3, "hi": 0.0, "side": "out"}])


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("mda")
    (d / "s.toml").write_text(dumps_toml(SCENE))
    assert main(["run", str(d / "s.toml"), "-o", str(d / "run.h5"), "--no-progress"]) == 0
    return d / "run.h5"


def test_every_time_and_value_dataset_has_its_si_unit(run):
    """H5MD's unit attribute: 's' on each time dataset, the SI unit of each dimensioned value, none on a
    dimensionless one (damage, broken bonds); the units module declared."""
    with h5py.File(run, "r") as f:
        assert f["h5md/modules/units"].attrs["system"] == "SI"
        assert f["particles/target/reference_position"].attrs["unit"] == "m"
        groups = [f["particles/target"][k] for k in ("position", "velocity", "damage")]
        groups += [f["observables"][k] for k in f["observables"]]
        for g in groups:
            name = g.name.rsplit("/", 1)[-1]
            assert g["time"].attrs["unit"] == "s", g.name
            assert "unit" not in g["step"].attrs
            assert g["value"].attrs.get("unit") == UNITS.get(name), g.name
        assert f["particles/target/position/value"].attrs["unit"] == "m"
        assert f["observables/indenter_force/value"].attrs["unit"] == "N"
        assert "unit" not in f["particles/target/damage/value"].attrs


def test_mdanalysis_reads_the_run_as_pdjax_does(run):
    """Every frame: positions (MDAnalysis keeps float32: to 1e-6 relative), velocities, times in
    MDAnalysis's Angstrom, Angstrom/ps and ps; types from the clamp; observables in ts.data."""
    pytest.importorskip("MDAnalysis")
    from pdjax.output.mdanalysis import universe

    u = universe(run)
    first = read_frame(run, 0)
    assert u.atoms.n_atoms == first["position"].shape[0] and u.trajectory.n_frames == first["frames"] == 3
    with h5py.File(run, "r") as f:
        clamped = f["particles/target/clamped"][()]
    assert list(u.atoms.types) == ["clamped" if c else "free" for c in clamped] and 0 < clamped.sum() < len(clamped)
    with h5py.File(run, "r") as f:
        velocity = f["particles/target/velocity/value"][()]
    for ts in u.trajectory:
        fr = read_frame(run, ts.frame)
        np.testing.assert_allclose(ts.positions * 1e-10, fr["position"], rtol=1e-6, atol=1e-6 * 2e-3)
        np.testing.assert_allclose(ts.velocities * 100.0, velocity[ts.frame], rtol=1e-6, atol=1e-6 * 100.0)
        assert ts.time == pytest.approx(fr["time"] * 1e12, rel=1e-12)
        assert ts.data["kinetic_energy"] == pytest.approx(float(f_obs(run, "kinetic_energy")[ts.frame]))
    assert np.abs(velocity).max() > 1.0  # the indenter has set the disc moving: the check compares something


def test_without_conversion_the_units_are_the_files(run):
    pytest.importorskip("MDAnalysis")
    from pdjax.output.mdanalysis import universe

    u = universe(run, convert_units=False)
    u.trajectory[-1]
    np.testing.assert_allclose(u.atoms.positions, read_frame(run)["position"], rtol=1e-6, atol=1e-9)
    assert u.trajectory.ts.time == pytest.approx(read_frame(run)["time"])


def f_obs(run, name):
    with h5py.File(run, "r") as f:
        return f[f"observables/{name}/value"][()]
