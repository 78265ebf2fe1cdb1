"""pdjax.plot and `pdjax plot`: each picture holds the data of the run it shows."""

import h5py
import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402

import pdjax  # noqa: E402
from pdjax import metrics, plot  # noqa: E402
from pdjax.cli import main  # noqa: E402
from pdjax.output.h5md import read_frame  # noqa: E402
from scenes import SMALL_PLATE

A = 5e-4


@pytest.fixture(scope="module")
def run_file(tmp_path_factory):
    """The 985-node plate perforated at 300 m/s: 120 steps, frames every 40."""
    path = tmp_path_factory.mktemp("plot") / "small.h5"
    over = SMALL_PLATE + ["run.steps=120", "run.output_every=40"]
    pdjax.run(pdjax.setup(pdjax.load_scene("plate-impact", over)), output=path, progress=False, log=None)
    return path


def test_damage_map_draws_every_node_where_it_is_coloured_by_its_damage(run_file):
    fr = read_frame(run_file)
    assert fr["damage"].max() > 0.5  # a hole: the colours are not all one value
    ax = plot.damage_map(fr)
    pts = ax.collections[0]
    order = np.argsort(fr["position"][:, 1])
    np.testing.assert_allclose(pts.get_offsets(), 1e3 * fr["position"][order][:, [0, 2]])
    np.testing.assert_array_equal(pts.get_array(), fr["damage"][order])
    assert ax.get_xlabel() == "x (mm)" and ax.get_ylabel() == "z (mm)"
    lo, hi = ax.get_xlim()
    assert lo < 1e3 * fr["reference_position"][:, 0].min() and hi > 1e3 * fr["reference_position"][:, 0].max()
    plt.close("all")


def test_side_view_is_the_slab_through_the_middle(run_file):
    fr = read_frame(run_file)
    ax = plot.side_view(fr)
    pts = ax.collections[0]
    sel = np.abs(fr["reference_position"][:, 2]) <= 1.5 * A
    assert len(pts.get_offsets()) == sel.sum() > 0
    np.testing.assert_allclose(pts.get_offsets(), 1e3 * fr["position"][sel][:, [0, 1]])
    np.testing.assert_array_equal(pts.get_array(), fr["damage"][sel])
    assert ax.get_ylabel() == "y (mm)"
    plt.close("all")


def test_side_view_reaches_the_lowest_node_when_asked(run_file):
    fr = read_frame(run_file)
    sel = np.abs(fr["reference_position"][:, 2]) <= 1.5 * A
    lowest = 1e3 * fr["position"][sel, 1].min()
    assert lowest < 1e3 * (-0.002 - 0.5 * 0.002)  # debris below half a thickness: the default view would cut some
    lo, _ = plot.side_view(fr, depth=None).get_ylim()
    assert lowest - 1e3 * A <= lo + 1e-9 and lo < lowest
    lo3, _ = plot.side_view(fr, depth=0.5).get_ylim()
    assert lo3 == pytest.approx(1e3 * (-0.002 - 0.001))
    plt.close("all")


def test_view3d_draws_the_far_half_in_3d(run_file):
    fr = read_frame(run_file)
    ax = plot.view3d(fr, depth=None)
    assert ax.name == "3d" and ax.get_zlabel() == "y (mm)"
    pts = ax.collections[0]
    x0, x = fr["reference_position"], fr["position"]
    far = x0[:, 2] <= 0.5 * A + 1e-12
    inside = (x[:, 0] >= x0[:, 0].min() - A) & (x[:, 0] <= x0[:, 0].max() + A) & \
             (x[:, 2] >= x0[:, 2].min() - A) & (x[:, 2] <= x0[:, 2].max() + A) & (x[:, 1] <= 0.002)
    sel = far & inside
    assert 0 < sel.sum() < len(x)
    np.testing.assert_array_equal(pts.get_array(), fr["damage"][sel])
    xs, ys, zs = pts._offsets3d
    np.testing.assert_allclose(np.c_[xs, ys, zs], 1e3 * x[sel][:, [0, 2, 1]])
    assert len(plot.view3d(fr, cut=False).collections[0].get_array()) > sel.sum()
    with pytest.raises(ValueError, match="3D Axes"):
        plot.view3d(fr, plt.figure().add_subplot())
    plt.close("all")


def test_trace_plots_the_stored_series(run_file):
    ax = plot.trace(run_file, "pressure", label="300 m/s")
    plot.trace(run_file, "indenter_force", ax, against="time")
    with h5py.File(run_file, "r") as f:
        p = f["observables/pressure/value"][()]
        force_y = f["observables/indenter_force/value"][:, 1]
        steps, times = f["observables/pressure/step"][()], f["observables/pressure/time"][()]
    (l1, l2) = ax.get_lines()
    np.testing.assert_array_equal(l1.get_xdata(), steps)
    np.testing.assert_array_equal(l1.get_ydata(), p)
    np.testing.assert_allclose(l2.get_xdata(), 1e6 * times)
    np.testing.assert_array_equal(l2.get_ydata(), force_y)
    assert force_y.max() > 0  # the component along the impact axis, not a norm of zeros
    with pytest.raises(ValueError, match="no observable 'presure'.*pressure"):
        plot.trace(run_file, "presure")
    with pytest.raises(ValueError, match="against = 'frame'"):
        plot.trace(run_file, "pressure", against="frame")
    plt.close("all")


def test_sweep_draws_one_line_per_label():
    ax = plot.sweep([200, 300, 400], {"alpha 0": [2.5, 2.4, 2.4], "alpha 0.25": [3.0, 2.3, 2.1]},
                    xlabel="speed (m/s)", ylabel="radius (mm)")
    assert [ln.get_label() for ln in ax.get_lines()] == ["alpha 0", "alpha 0.25"]
    np.testing.assert_array_equal(ax.get_lines()[1].get_ydata(), [3.0, 2.3, 2.1])
    plt.close("all")


def test_pdjax_plot_writes_the_frame_figure(run_file, tmp_path, capsys):
    out = tmp_path / "f1.png"
    assert main(["plot", str(run_file), "--frame", "1", "-o", str(out)]) == 0
    img = plt.imread(out)
    assert img.shape[1] == 11 * 120 and img.shape[0] > 400
    fig = plot.frame_figure(run_file, 1)
    fr = read_frame(run_file, 1)
    r = metrics.compute(fr["reference_position"], fr["position"], fr["damage"], A, 0.002)["perforation_radius"]
    assert f"perforation radius {1e3 * r:.3f} mm" in fig._suptitle.get_text()
    assert "frame 1 (of 0-3)" in fig._suptitle.get_text()
    assert len(fig.axes) == 4  # two pictures, two colour bars
    assert main(["plot", str(run_file)]) == 0 and (run_file.parent / "small-framelast.png").exists()
    assert main(["plot", str(tmp_path / "missing.h5")]) == 2
    assert "missing.h5" in capsys.readouterr().err
    plt.close("all")
