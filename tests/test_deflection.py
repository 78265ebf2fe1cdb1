"""The deflection followed at every step (`pdjax.deflection`): each node's peak and summed deflection,
and the peak and permanent back-face deflections made of them (`pdjax.metrics`), checked against the
same quantities computed by hand from a run that keeps a frame at every step (float64).

The scene is the calibration plate cut down (2,205 nodes, clamped beyond 5 mm) at 300 m/s for 300 steps:
perforated from step ~60 (a 2.2 mm hole), its retained plate then rings, so one frame's deflection is
not its peak (0.004 mm at step 300 against a peak of 0.040 mm)."""

import h5py
import numpy as np
import pytest

import pdjax
from pdjax import cli, deflection, metrics
from pdjax.output.h5md import read_frame
from pdjax.simulation import resume
from pdjax.smooth_metrics import Temperatures
from scenes import REDUCED_PLATE

pdjax.enable_x64()

SMALL = REDUCED_PLATE + ["run.steps=300"]
A, THICKNESS = 5e-4, 2e-3


def _run(path, every, extra=()):
    sim = pdjax.setup(pdjax.load_scene("plate-impact", SMALL + [f"run.output_every={every}", *extra]))
    return sim, pdjax.run(sim, output=path, progress=False, log=None)


@pytest.fixture(scope="module")
def every_step(tmp_path_factory):
    """(sim, result, path) of the run with a frame at every step: the reference."""
    path = tmp_path_factory.mktemp("every") / "every.h5"
    sim, res = _run(path, 1)
    return sim, res, path


@pytest.fixture(scope="module")
def every_ten(tmp_path_factory):
    path = tmp_path_factory.mktemp("ten") / "ten.h5"
    sim, res = _run(path, 10)
    return sim, res, path


def _by_hand(path):
    """(x0, final x, final damage, peak [N], mean over steps 151..300 [N]) from every frame's positions."""
    with h5py.File(path, "r") as f:
        x = f["particles/target/position/value"][()]
        steps = f["particles/target/position/step"][()]
        x0 = f["particles/target/reference_position"][()]
        damage = f["particles/target/damage/value"][-1]
    assert list(steps) == list(range(301))
    d = -(x[:, :, 1] - x0[None, :, 1])  # [frames, N]
    return x0, x[-1], damage, d.max(axis=0), d[151:].mean(axis=0)


def test_followed_values_are_each_nodes_largest_and_summed_deflection(every_step):
    _, res, path = every_step
    _, _, _, peak, _ = _by_hand(path)
    fr = read_frame(path)
    np.testing.assert_allclose(fr["peak_deflection"], peak, rtol=1e-12, atol=1e-18)
    with h5py.File(path, "r") as f:
        x = f["particles/target/position/value"][()]
        x0 = f["particles/target/reference_position"][()]
    total = (-(x[1:, :, 1] - x0[None, :, 1])).sum(axis=0)
    np.testing.assert_allclose(fr["deflection_sum"], total, rtol=1e-11, atol=1e-17)
    assert float(np.max(peak)) > 1e-4  # the plug goes by; it is not retained (below)


def test_peak_and_permanent_deflection_are_those_of_the_retained_back_face(every_step, every_ten):
    x0, x, damage, peak, mean = _by_hand(every_step[2])
    bottom = x0[:, 1] <= x0[:, 1].min() + 0.5 * A
    keep = bottom & metrics.retained(x0, x, damage, THICKNESS)
    want_peak, want_permanent = float(peak[keep].max()), float(mean[keep].max())
    assert 0.02e-3 < want_peak < THICKNESS and abs(want_permanent) < want_peak  # rings about less than its peak
    assert float(np.max(peak[bottom])) > 1.5 * want_peak  # the plug went further: left out
    for sim, res, path in (every_step, every_ten):  # the window starts at step 150 for both (deflection.window)
        m = metrics.of_frame(read_frame(path))
        for got in (res.metrics, m):
            assert got["peak_deflection"] == pytest.approx(want_peak, rel=1e-9)
            assert got["permanent_deflection"] == pytest.approx(want_permanent, rel=1e-9, abs=1e-15)
        obs = read_frame(path)["observables"]
        assert float(obs["peak_deflection"]) == pytest.approx(want_peak, rel=1e-9)
        assert float(obs["permanent_deflection"]) == pytest.approx(want_permanent, rel=1e-9, abs=1e-15)
    # one frame's deflection is an instant of the ringing: well away from the peak here
    assert res.metrics["back_face_deflection"] < 0.8 * want_peak


def test_window_is_the_last_half_of_the_frames_so_far():
    assert deflection.window([0, 10, 20, 30, 40], 40) == 20
    assert deflection.window([0, 10, 20, 30], 30) == 10  # the frame at or before 15
    assert deflection.window([0, 100, 150, 200], 300) == 150  # a set-up frame counts as any frame
    assert deflection.window([0], 0) == 0 and deflection.window([], 7) == 0
    h = deflection.History()
    for s in range(0, 101, 10):
        start, total = h.add(s, np.full(2, float(s)))
        assert start == deflection.window(range(0, s + 1, 10), s) and total[0] == start
    assert h.steps[0] == 50  # frames before the last window's start are gone


def test_resumed_run_follows_the_deflection_as_an_uninterrupted_one(tmp_path, every_ten):
    half = tmp_path / "half.h5"
    _run(half, 10, ["run.steps=140"])
    res = resume(half, ["run.steps=300"], progress=False, log=None)
    want = every_ten[1].metrics
    assert res.metrics["peak_deflection"] == want["peak_deflection"]
    assert res.metrics["permanent_deflection"] == want["permanent_deflection"]  # window from frame 150, kept
    np.testing.assert_array_equal(read_frame(half)["deflection_sum"], read_frame(every_ten[2])["deflection_sum"])


def test_a_scene_that_does_not_track_carries_nothing(tmp_path):
    path = tmp_path / "off.h5"
    sim, res = _run(path, 10, ["metrics.track_deflection=false", "run.steps=40"])
    assert sim.config.deflection_axis is None and res.state.deflection is None
    assert "peak_deflection" not in res.metrics and "permanent_deflection" not in res.metrics
    fr = read_frame(path)
    assert "peak_deflection" not in fr and "peak_deflection" not in fr["observables"]
    assert set(metrics.of_frame(fr)) == {"perforation_radius", "back_face_deflection", "ejected_fraction",
                                         "mean_damage"}
    # a file of a run that did not follow it resumes as it was, whatever the default now is
    res = resume(path, ["run.steps=60"], progress=False, log=None)
    assert res.state.deflection is None and int(res.state.step) == 60


def test_cli_prints_peak_and_permanent(every_ten, capsys):
    assert cli.main(["metrics", str(every_ten[2])]) == 0
    out = capsys.readouterr().out
    m = every_ten[1].metrics
    assert f"peak deflection       {m['peak_deflection'] * 1e3:.5f} mm (steps 0-300, every step)" in out
    assert f"permanent deflection  {m['permanent_deflection'] * 1e3:.5f} mm (mean over steps 150-300)" in out


def test_forged_deflection_is_refused(every_ten):
    from pdjax.simulation import resume_error

    sim = pdjax.setup(pdjax.load_scene("plate-impact", SMALL + ["run.output_every=10"]))
    from pdjax.output.h5md import read_checkpoint

    _, ck = read_checkpoint(every_ten[2])
    assert resume_error(sim, ck) is None
    for field, value in (("peak", -1e-3), ("total", np.nan)):
        d = ck.state.deflection
        bad = np.array(getattr(d, field))
        bad[3] = value
        forged = ck.__class__(**{**ck.__dict__, "state": ck.state._replace(deflection=d._replace(**{field: bad}))})
        why = resume_error(sim, forged)
        assert why is not None and f"tree.deflection.{field}" in why


def test_sharp_forward_gives_the_runs_deflections(every_ten):
    from pdjax.forward import make_forward

    sim, res, _ = every_ten
    out = make_forward(sim, damage="sharp", temperatures=Temperatures(0.0, 0.0, 0.0), deflection=True)({})
    assert float(out.peak_deflection) == pytest.approx(res.metrics["peak_deflection"], rel=1e-9)
    assert float(out.permanent_deflection) == pytest.approx(res.metrics["permanent_deflection"], rel=1e-9, abs=1e-15)
    plain = make_forward(sim, damage="sharp", temperatures=Temperatures(0.0, 0.0, 0.0))({})
    assert np.isnan(float(plain.peak_deflection))  # not followed: nothing carried
    assert float(plain.perforation_radius) == float(out.perforation_radius)


@pytest.mark.slow
def test_gradient_of_the_peak_deflection_matches_finite_differences():
    """d(peak, permanent)/d(s00) of the smooth model as the plate breaks through (80 steps).  Strongly
    curved there: central differences reach the derivative only with small steps (at h = 1e-3 s00 they
    are 8 % off the peak's, at 1e-5 s00 3e-4; the derivative is 3.79e-3 m per unit of s00)."""
    import jax

    from pdjax.forward import make_forward

    sim = pdjax.setup(pdjax.load_scene("plate-impact", SMALL + ["run.steps=80", "damage.model=smooth"]))
    fwd = make_forward(sim, deflection=True)
    s00 = float(sim.params.s00)

    def f(s):
        o = fwd({"s00": s})
        return o.peak_deflection, o.permanent_deflection

    grads = jax.jacfwd(f)(s00)
    h = 1e-5 * s00
    hi, lo = f(s00 + h), f(s00 - h)
    for g, a, b in zip(grads, hi, lo):
        fd = (float(a) - float(b)) / (2 * h)
        assert abs(fd) > 1e-6  # breaking near the sphere moves the face
        assert float(g) == pytest.approx(fd, rel=2e-3)


def test_targets_take_the_followed_deflections():
    from inverse.targets import FOLLOWED, METRICS, Target, sigmas

    t = Target(overrides={"speed": 300.0}, peak_deflection=2e-4, permanent_deflection=1e-5)
    rows = sigmas([t], A)
    assert [(m, s) for _, m, _, s in rows] == [("peak_deflection", pytest.approx(1e-5)),
                                               ("permanent_deflection", pytest.approx(5e-7))]
    assert set(FOLLOWED) <= set(METRICS)
    with pytest.raises(ValueError, match="peak_deflection"):
        Target(peak_deflection=-1e-4)


PEAK_FILE = """
scene = "plate-impact"
set = ["target.radius=0.006", "clamp.0.radius=0.005"]
steps = 300
residual_steps = 300
impact_points = "scene"

[parameters]
s00 = { init = 0.0055, lower = 0.003, upper = 0.012 }

[truth]
s00 = 0.00627

[[target]]
speed = 250.0
"""


def test_a_file_measuring_only_deflections_needs_a_radius_to_steer_sharp_residuals(tmp_path):
    import inverse
    from inverse.spec import SpecError

    p = tmp_path / "peak.toml"
    p.write_text(PEAK_FILE + "peak_deflection = 3.95e-5\n")
    with pytest.raises(SpecError, match="no target gives perforation_radius.*residuals = 'smooth'"):
        inverse.load_spec(p)
    p.write_text(PEAK_FILE.replace('impact_points = "scene"', 'impact_points = "scene"\nresiduals = "smooth"')
                 .replace("residual_steps = 300\n", "") + "peak_deflection = 3.95e-5\n")
    assert inverse.load_spec(p).targets[0].peak_deflection == 3.95e-5


@pytest.mark.slow
def test_calibration_fits_a_radius_and_a_peak_deflection(tmp_path, monkeypatch):
    """A twin at s00 = 0.00627 (radius 2.3433 mm and peak 0.0395 mm, sharp model, 250 m/s): the fit meets
    both within their sigmas, from s00 = 0.0055.  The reduced plate's peak is flat in s00 between 0.006
    and 0.0065 (0.0390-0.0395 mm), so the estimate lands in that plateau: 0.00598, -4.7 %, measured."""
    import inverse

    monkeypatch.chdir(tmp_path)
    p = tmp_path / "peak.toml"
    p.write_text(PEAK_FILE + "perforation_radius = 2.34326e-3\npeak_deflection = 3.950e-5\n")
    spec = inverse.load_spec(p)
    res = inverse.fit(spec, log=None)
    assert abs(res.params["s00"] / 0.00627 - 1) < 0.06
    assert [m for _, m, _, _ in res.rows] == ["perforation_radius", "peak_deflection"]
    for (_, metric, measured, sigma), predicted in zip(res.rows, res.predictions):
        assert abs(predicted - measured) < sigma, metric
