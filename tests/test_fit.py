"""`inverse.fit`, the library's calibration entry point: every field of a calibration file reaches the fit
(`inverse.calibrate` is replaced by a recorder, so no simulation runs), the models are built once and
reused, outputs are checked before the fit.  The end-to-end runs are in tests/test_inverse.py."""

import sys
from types import SimpleNamespace

import pytest

import inverse
from pdjax.paths import PathError

FILE = """
scene = "plate-impact"
set = ["target.radius=0.004", "clamp.0.radius=0.003"]
steps = 70
residual_steps = 90
jacobian = "reverse"
impact_points = 3

[parameters]
s00 = { init = 0.0044, lower = 0.001, upper = 0.02 }
alpha = { init = 0.175, upper = 0.9 }

[optimizer]
max_iter = 7
tol = 2e-3
loss_tol = 0.5
jacobian_every = 2
roughness = 0.07
min_step = 0.03
damping = 0.01
max_step = 0.4
rank = "loss"
uncertainty = "linear"

[output]
history = "out/h.json"
plot = "out/p.png"

[truth]
s00 = 0.005

[[target]]
speed = 300.0
perforation_radius = 2.3e-3
"""


@pytest.fixture
def spec(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # [output] paths are relative to where the command runs
    p = tmp_path / "fit.toml"
    p.write_text(FILE)
    (tmp_path / "out").mkdir()
    return inverse.load_spec(p)


def _models():
    fwd = SimpleNamespace(steps=70, model=SimpleNamespace(n=985))
    ref = SimpleNamespace(steps=90)
    return inverse.Models(fwd, ref)


OBJECTIVE = SimpleNamespace(rows=[()] * 3)  # what the recorder's Objective returns: 3 residual rows


@pytest.fixture
def recorded(monkeypatch):
    """The keyword arguments `inverse.fit` gives `inverse.calibrate`, with a result it returns."""
    seen = {}

    def fake(forward, targets, init, optimizer, **kw):
        seen.update(forward=forward, targets=targets, init=init, optimizer=optimizer, **kw)
        return SimpleNamespace(settings={}, loss=seen.get("loss", 0.5), names=sorted(init), rows=[()] * 3)

    def objective(*args):
        seen["objective_args"] = args
        return OBJECTIVE

    monkeypatch.setattr(sys.modules["inverse.calibrate"], "calibrate", fake)  # the module, not inverse.calibrate
    monkeypatch.setattr(sys.modules["inverse.calibrate"], "Objective", objective)
    return seen


def test_every_field_reaches_the_fit(spec, recorded):
    models = _models()
    lines = []
    optimizer = object()
    spec.make_optimizer = lambda: optimizer  # the file's method, damping, max_step and min_step
    res = inverse.fit(spec, models=models, log=lines.append)
    assert recorded["forward"] is models.jacobian and recorded["reference"] is models.residuals
    assert recorded["init"] == {"s00": 0.0044, "alpha": 0.175}
    assert recorded["bounds"] == {"s00": (0.001, 0.02), "alpha": (0.0, 0.9)}
    expected = dict(max_iter=7, tol=2e-3, loss_tol=0.5, jacobian="reverse", jacobian_every=2, roughness=0.07,
                    rank="loss", impact_points=3, uncertainty="linear")
    assert {k: recorded[k] for k in expected} == expected
    assert [t.perforation_radius for t in recorded["targets"]] == [2.3e-3]
    assert recorded["optimizer"] is optimizer
    assert res.settings == {"scene": "plate-impact", "file": str(spec.path), "truth": {"s00": 0.005},
                            "residual_rule": 90, "global_stage": "not needed: the local fit's loss 0.5 is within the "
                            "95 % range of chi^2 (survey = \"auto\")"}
    assert recorded["objective"] is OBJECTIVE
    assert recorded["objective_args"] == (models.jacobian, recorded["targets"], ["alpha", "s00"],
                                          inverse.transforms.bounds_for(["alpha", "s00"], recorded["bounds"]),
                                          "reverse", models.residuals, 3)
    assert lines == [inverse.describe(spec, models)]
    assert "over 90 steps, Jacobian of the smooth one over 70" in lines[0] and "mean over 3 impact points" in lines[0]


def test_arguments_replace_the_files(spec, recorded):
    other = [inverse.Target({"speed": 250.0}, perforation_radius=1e-3)]
    inverse.fit(spec, models=_models(), targets=other, max_iter=2)
    assert recorded["targets"] == other and recorded["max_iter"] == 2


def test_settling_only_for_settled_residuals(spec, monkeypatch):
    """residual_steps = "settled" runs the sharp model to settle (once: a settled Models is kept);
    any other rule leaves the models alone."""
    models = _models()
    assert inverse.settle(spec, models) is models  # residual_steps = 90
    calls = []
    settling = SimpleNamespace(settled=False, describe=lambda: "90 steps (...)")

    def settle(thetas, cap, earliest):
        calls.append((thetas, cap))
        return SimpleNamespace(steps=90), settling

    ref = SimpleNamespace(steps=400, settle=settle, impact_centers=lambda k: [(0.0, 0.0155, 0.0)])
    spec.residual_steps = "settled"
    lines = []
    settled = inverse.settle(spec, inverse.Models(models.jacobian, ref), log=lines.append)
    assert settled.residuals.steps == 90 and settled.settling is settling and len(calls) == 1
    assert calls[0][0] == [{"s00": 0.0044, "alpha": 0.175, "speed": 300.0, "indenter_center": (0.0, 0.0155, 0.0)}]
    assert lines[0].startswith("residual horizon: 90 steps") and lines[1].startswith("WARNING: a hole still changed")
    assert inverse.settle(spec, settled) is settled and len(calls) == 1
    with pytest.warns(inverse.SettlingWarning, match="raise run.steps"):
        inverse.settle(spec, inverse.Models(models.jacobian, ref))


def test_outputs_are_checked_and_cannot_replace_the_file(spec):
    h, p = inverse.check_outputs(spec)
    assert (h.name, p.name) == ("h.json", "p.png")
    with pytest.raises(PathError, match="is an input of this command"):
        inverse.check_outputs(spec, history=spec.path)
    with pytest.raises(PathError, match="--plot and --history are the same file"):
        inverse.check_outputs(spec, history=spec.path.parent / "x.json", plot=spec.path.parent / "x.json")


def test_progress_lines_bound_the_time_left(capsys):
    """After the first iteration (compiling, the Jacobian) each line bounds the time left at the pace of
    the iterations since: (max_iter - i) x their mean wall time."""
    from inverse.cli import progress_printer

    show = progress_printer(["s00"], max_iter=5)
    for i, wall in enumerate([60.0, 10.0, 20.0]):
        show(SimpleNamespace(iteration=i, params={"s00": 0.005}, loss=1.0, grad_norm=0.1, wall_s=wall,
                             jacobian="forward", improved=True, note=""))
    lines = capsys.readouterr().out.splitlines()
    assert "left" not in lines[0]
    assert lines[1].endswith("at most 40 s left)") and lines[2].endswith("at most 45 s left)"), lines


@pytest.mark.parametrize("loss, survey", [(1.9, False), (1.93, True), (float("nan"), True)])
def test_auto_runs_the_global_stage_only_after_a_misfit(spec, recorded, monkeypatch, loss, survey):
    """survey = "auto" (the default): one local fit; the global stage (24 points, through the same
    objective, the first fit one of its basins) only if that fit's loss is above the 95 % range of
    chi^2 with m - n degrees of freedom: 3 rows, 2 parameters, 0.5 x 3.84 = 1.92."""
    seen = {}

    def fake(forward, targets, init, optimizer, **kw):
        seen.update(kw)
        return SimpleNamespace(settings={})

    monkeypatch.setattr(sys.modules["inverse.survey"], "search", fake)
    recorded["loss"] = loss
    lines = []
    res = inverse.fit(spec, models=_models(), log=lines.append)
    assert bool(seen) == survey
    if survey:
        assert seen["points"] == 24 and seen["objective"] is OBJECTIVE and seen["first"].loss is loss
        assert seen["max_iter"] == 7 and seen["impact_points"] == 3
        assert "may sit in a false basin; the global stage follows" in lines[-1]
        assert res.settings["global_stage"].startswith(f"the local fit's loss {loss:.4g} is above 1.92, the 95 % "
                                                       "range of chi^2 with 1 degree of freedom")
    else:
        assert res.settings["global_stage"].startswith("not needed")
    assert recorded["map_below"] == pytest.approx(0.5 * 3.841, rel=1e-3)  # a first fit that misses maps only if kept


def test_a_survey_in_the_file_runs_the_global_stage(spec, monkeypatch):
    """survey = N: `inverse.search` with N points and the file's options first."""
    seen = {}

    def fake(forward, targets, init, optimizer, **kw):
        seen.update(kw)
        return SimpleNamespace(settings={})

    monkeypatch.setattr(sys.modules["inverse.survey"], "search", fake)
    spec.survey = 12
    inverse.fit(spec, models=_models())
    assert seen["points"] == 12 and seen["max_iter"] == 7 and seen["impact_points"] == 3
