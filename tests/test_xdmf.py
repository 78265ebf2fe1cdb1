"""ParaView's view of a run (issue 33): `pdjax export` writes an XDMF description that points into the
.h5 (no copy), and VTK's own XDMF reader (the `vtk` wheel, as ParaView reads it) gives back every
frame's positions, damage, velocity, displacement and clamped nodes as pdjax's reader has them.
Skips without vtk (.ci/run installs it)."""

import h5py
import numpy as np
import pytest

from pdjax.cli import main
from pdjax.output.h5md import read_frame
from pdjax.scene import dumps_toml
from test_mdanalysis import SCENE


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("xdmf")
    (d / "s.toml").write_text(dumps_toml({**SCENE, "name": "xdmf"}))
    assert main(["run", str(d / "s.toml"), "-o", str(d / "run.h5"), "--no-progress"]) == 0
    return d / "run.h5"


def _frames(xdmf):
    vtk = pytest.importorskip("vtk")
    from vtk.util.numpy_support import vtk_to_numpy

    r = vtk.vtkXdmfReader()
    r.SetFileName(str(xdmf))
    r.UpdateInformation()
    times = r.GetOutputInformation(0).Get(vtk.vtkStreamingDemandDrivenPipeline.TIME_STEPS())
    for t in times:
        r.UpdateTimeStep(t)
        g = r.GetOutputDataObject(0)
        pd = g.GetPointData()
        yield t, vtk_to_numpy(g.GetPoints().GetData()), {pd.GetArrayName(i): vtk_to_numpy(pd.GetArray(i))
                                                         for i in range(pd.GetNumberOfArrays())}


def test_paraviews_reader_sees_every_frame_as_pdjax_does(run, capsys):
    assert main(["export", str(run)]) == 0
    xdmf = run.with_suffix(".xdmf")
    assert f"wrote {xdmf}" in capsys.readouterr().out
    assert "run.h5:/particles/target/position/value" in xdmf.read_text()  # a reference, not a copy
    with h5py.File(run, "r") as f:
        clamped, velocity = f["particles/target/clamped"][()], f["particles/target/velocity/value"][()]
    seen = list(_frames(xdmf))
    assert len(seen) == read_frame(run)["frames"] == 3
    for k, (t, points, data) in enumerate(seen):
        fr = read_frame(run, k)
        assert t == pytest.approx(fr["time"], rel=1e-15)
        np.testing.assert_array_equal(points, fr["position"])
        np.testing.assert_array_equal(data["damage"], fr["damage"])
        np.testing.assert_array_equal(data["velocity"], velocity[k])
        np.testing.assert_allclose(data["displacement"], fr["position"] - fr["reference_position"], rtol=0, atol=1e-18)
        np.testing.assert_array_equal(data["clamped"], clamped.astype(np.int8))
        np.testing.assert_array_equal(data["peak_deflection"], fr["peak_deflection"])
    assert np.abs(seen[-1][2]["displacement"]).max() > 1e-7 and 0 < clamped.sum() < len(clamped)


def test_the_description_moves_with_its_file_and_refuses_what_paraview_cannot_open(run, tmp_path, capsys):
    """The .h5 is named relative to the .xdmf; -o must end .xdmf/.xmf; a missing file is one line."""
    out = run.parent / "views" / "run.xdmf"
    out.parent.mkdir()
    assert main(["export", str(run), "-o", str(out)]) == 0
    assert "../run.h5:/particles" in out.read_text()
    assert len(list(_frames(out))) == 3
    capsys.readouterr()
    assert main(["export", str(run), "-o", str(tmp_path / "run.vtk")]) == 2
    assert ".xdmf" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "none.h5")]) == 2
    assert "does not exist" in capsys.readouterr().err
