"""Output files of a short run: H5MD 1.1 layout, stored scene, observables, LAMMPS text dump.

A 3-layer cylinder (radius 2 mm, 147 nodes) hit at 100 m/s by a sphere that starts touching it; 20 steps
with a frame every 10 steps (frames at steps 0, 10, 20).
"""

import tomllib

import h5py
import numpy as np
import pytest

import pdjax
from pdjax.output.h5md import read_frame
from pdjax.scene import scene_from_dict

A = 5e-4
RAW = {
    "name": "small",
    "description": "147-node disc for the output tests",
    "material": {"density": 2700.0, "micromodulus": 7.8092e22, "horizon": 3.0001 * A, "s00": 0.00627, "alpha": 0.25},
    "lattice": {"spacing": A},
    "target": {"shape": "cylinder", "axis": "y", "center": [0.0, 0.0], "radius": 2e-3, "lo": -1e-3, "hi": 0.0},
    "clamp": [{"shape": "cylinder", "side": "out", "axis": "y", "center": [0.0, 0.0], "radius": 1.6e-3,
               "lo": -1.0, "hi": 1.0}],
    "indenter": {"radius": 1e-3, "stiffness": 1e19, "center": [0.0, 0.95e-3, 0.0], "velocity": [0.0, -100.0, 0.0]},
    "run": {"dt": 5e-8, "steps": 20, "output_every": 10},
}


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    d = tmp_path_factory.mktemp("out")
    scene = scene_from_dict(RAW)
    sim = pdjax.setup(scene)
    frames = []
    res = pdjax.run(sim, output=d / "small.h5", dump=d / "small.dump", progress=False, log=None,
                    on_frame=lambda step, t, scalars: frames.append((step, t, scalars)))
    res.frames = frames  # what on_frame received
    return sim, res, d / "small.h5", d / "small.dump"


def test_h5md_layout(result):
    sim, res, h5, _ = result
    n = sim.n_nodes
    assert n == 147 and res.path == h5
    with h5py.File(h5, "r") as f:
        assert list(f["h5md"].attrs["version"]) == [1, 1]
        assert f["h5md/creator"].attrs["name"] == "pdjax"
        assert f["h5md/creator"].attrs["version"] == pdjax.__version__
        t = f["particles/target"]
        for name, shape in (("position", (3, n, 3)), ("velocity", (3, n, 3)), ("damage", (3, n))):
            np.testing.assert_array_equal(t[f"{name}/step"][()], [0, 10, 20])
            np.testing.assert_allclose(t[f"{name}/time"][()], [0.0, 10 * 5e-8, 20 * 5e-8], rtol=1e-15)
            assert t[f"{name}/value"].shape == shape
        np.testing.assert_array_equal(t["reference_position"][()], sim.reference_positions)
        np.testing.assert_array_equal(t["position/value"][0], sim.reference_positions)
        np.testing.assert_array_equal(t["clamped"][()], sim.clamped)
        assert 0 < sim.clamped.sum() < n
        # the last frame is the final state
        np.testing.assert_allclose(t["position/value"][-1], sim.reference_positions + np.asarray(res.state.u).T, rtol=0, atol=1e-18)
        np.testing.assert_array_equal(t["velocity/value"][-1], np.asarray(res.state.v).T)
        # clamped nodes do not move
        assert np.all(t["velocity/value"][-1][sim.clamped] == 0.0)
        assert np.abs(t["velocity/value"][-1][~sim.clamped]).max() > 0.1
        par = f["parameters/pdjax"].attrs
        assert par["spacing"] == A and par["thickness"] == pytest.approx(1e-3) and par["axis"] == 1
        assert par["nodes"] == n and par["bond_ends"] == sim.n_bond_ends and par["dt"] == 5e-8


def test_observables(result):
    sim, res, h5, _ = result
    rho, vol = 2700.0, A**3
    with h5py.File(h5, "r") as f:
        o = f["observables"]
        for name in ("kinetic_energy", "bond_energy", "contact_energy", "indenter_energy", "total_energy",
                     "indenter_work", "indenter_force", "indenter_penetration", "broken_bonds", "pressure",
                     "ke_density"):
            assert name in o, name
            np.testing.assert_array_equal(o[f"{name}/step"][()], [0, 10, 20])
        assert o["indenter_force/value"].shape == (3, 3)
        v = f["particles/target/velocity/value"][()]
        x = f["particles/target/position/value"][()]
        ke = 0.5 * rho * vol * np.sum(v**2, axis=(1, 2))
        np.testing.assert_allclose(o["kinetic_energy/value"][()], ke, rtol=1e-12)
        np.testing.assert_allclose(o["ke_density/value"][()], 0.5 * rho * np.sum(v**2, axis=(1, 2)), rtol=1e-12)
        parts = sum(o[f"{k}/value"][()] for k in ("kinetic_energy", "bond_energy", "contact_energy", "indenter_energy"))
        np.testing.assert_allclose(o["total_energy/value"][()], parts, rtol=1e-14)
        # force on the indenter from the stored positions: -sum V K (R - r)^2 (x - c)/r over nodes inside
        ind = RAW["indenter"]
        for k, step in enumerate((0, 10, 20)):
            c = np.asarray(ind["center"]) + step * 5e-8 * np.asarray(ind["velocity"])
            d = x[k] - c
            r = np.linalg.norm(d, axis=1)
            pen = np.maximum(ind["radius"] - r, 0.0)
            f_nodes = (vol * ind["stiffness"] * pen**2 / r)[:, None] * d
            want = -f_nodes.sum(axis=0)
            np.testing.assert_allclose(o["indenter_force/value"][k], want, rtol=1e-9, atol=1e-12 * np.abs(want).max())
            np.testing.assert_allclose(o["indenter_energy/value"][k], np.sum(vol * ind["stiffness"] * pen**3 / 3),
                                       rtol=1e-9)
            np.testing.assert_allclose(o["indenter_penetration/value"][k], pen.max(), rtol=1e-9)


def test_on_frame_receives_every_frame_the_file_holds(result):
    _, res, h5, _ = result
    assert [(step, t) for step, t, _ in res.frames] == [(0, 0.0), (10, 10 * 5e-8), (20, 20 * 5e-8)]
    with h5py.File(h5, "r") as f:
        for name in f["observables"]:
            stored = f[f"observables/{name}/value"][()]
            np.testing.assert_array_equal(np.stack([np.asarray(o[name]) for _, _, o in res.frames]), stored, name)


def test_indenter_force_points_back_at_the_indenter(result):
    _, res, h5, _ = result
    with h5py.File(h5, "r") as f:
        fy = f["observables/indenter_force/value"][:, 1]
    assert np.all(fy > 0)  # the plate below pushes the indenter up


def test_scene_is_stored_and_reloadable(result):
    sim, _, h5, _ = result
    with h5py.File(h5, "r") as f:
        text = f["parameters/pdjax"].attrs["scene_toml"]
    again = scene_from_dict(tomllib.loads(text))
    assert again == sim.scene
    assert again.clamps[0].side == "out" and again.indenter.velocity == (0.0, -100.0, 0.0)
    np.testing.assert_array_equal(pdjax.setup(again).reference_positions, sim.reference_positions)


def test_read_frame(result):
    sim, res, h5, _ = result
    fr = read_frame(h5)
    assert fr["step"] == 20 and fr["frames"] == 3 and fr["time"] == pytest.approx(1e-6)
    fr1 = read_frame(h5, 1)
    assert fr1["step"] == 10
    with h5py.File(h5, "r") as f:
        np.testing.assert_array_equal(fr1["position"], f["particles/target/position/value"][1])
        assert fr1["observables"]["total_energy"] == f["observables/total_energy/value"][1]
    with pytest.raises(ValueError, match="frame 3"):
        read_frame(h5, 3)


def test_text_dump(result):
    sim, _, h5, dump = result
    n = sim.n_nodes
    lines = dump.read_text().splitlines()
    per = 9 + n
    assert len(lines) == 3 * per
    with h5py.File(h5, "r") as f:
        xs = f["particles/target/position/value"][()]
        ds = f["particles/target/damage/value"][()]
    for k, step in enumerate((0, 10, 20)):
        fr = lines[k * per:(k + 1) * per]
        assert fr[0] == "ITEM: TIMESTEP" and fr[1] == str(step)
        assert fr[2] == "ITEM: NUMBER OF ATOMS" and fr[3] == str(n)
        assert fr[4] == "ITEM: BOX BOUNDS ss ss ss"
        bounds = np.array([[float(v) for v in fr[5 + d].split()] for d in range(3)])
        np.testing.assert_allclose(bounds, np.stack([xs[k].min(0), xs[k].max(0)], 1), rtol=1e-9)
        assert fr[8] == "ITEM: ATOMS id type x y z c_damage"
        table = np.array([[float(v) for v in line.split()] for line in fr[9:]])
        assert table.shape == (n, 6)
        np.testing.assert_array_equal(table[:, 0], np.arange(1, n + 1))
        np.testing.assert_array_equal(table[:, 1], 1)
        np.testing.assert_allclose(table[:, 2:5], xs[k], rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(table[:, 5], ds[k], rtol=1e-7, atol=1e-12)


def test_metrics_of_the_run(result):
    sim, res, h5, _ = result
    fr = read_frame(h5)
    m = pdjax.metrics.compute(fr["reference_position"], fr["position"], fr["damage"], A, 1e-3, 1,
                              fr["peak_deflection"], fr["deflection_mean"])
    assert m == pytest.approx(res.metrics)
    assert set(m) == {"perforation_radius", "back_face_deflection", "ejected_fraction", "mean_damage",
                      "peak_deflection", "permanent_deflection"}
    bottom = sim.reference_positions[:, 1] < -1e-3 + 0.5 * A
    assert res.metrics["back_face_deflection"] == pytest.approx(np.max(-(fr["position"][bottom, 1] - sim.reference_positions[bottom, 1])))


def test_scene_with_multiline_description_round_trips():
    raw = dict(RAW, description="first line\nsecond line")
    scene = scene_from_dict(raw)
    assert scene_from_dict(tomllib.loads(scene.to_toml())).description == "first line\nsecond line"
