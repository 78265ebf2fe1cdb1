"""The energy guard's advice names the cause it found (time step, indenter stiffness, speed, an indenter
too soft for its speed) and a value that runs when the run is repeated with it."""

import math
import re

import pytest

from pdjax.cli import main
from pdjax.stability import GuardContext, StepLimits, diagnose, penalty_dt, stiffness_for_dt, stiffness_to_hold
from scenes import SMALL_PLATE

REDUCED = SMALL_PLATE


def _run(sets, tmp_path, capsys):
    argv = ["run", "-o", str(tmp_path / "g.h5"), "--no-progress"]
    for s in REDUCED + sets:
        argv += ["--set", s]
    rc = main(argv)
    return rc, capsys.readouterr().err


def _value(pattern, text):
    m = re.search(pattern, text)
    assert m, f"{pattern!r} not in: {text}"
    return float(m.group(1))


@pytest.mark.parametrize("sets,steps,cause", [
    (["run.dt=3e-7"], 60, "Cause: the time step: run.dt = 3e-07 s is above the bond network's"),
    (["indenter.stiffness=1e24"], 200, "Cause: the indenter's stiffness: at indenter.stiffness = 1e+24"),
], ids=["time step", "stiff indenter"])
@pytest.mark.slow
def test_a_runaway_names_its_cause_and_the_step_it_suggests_runs(tmp_path, capsys, sets, steps, cause):
    rc, err = _run(sets + [f"run.steps={steps}", "run.output_every=20"], tmp_path, capsys)
    assert rc == 3 and cause in err, err
    dt0 = _value(r"run\.dt = ([0-9.e+-]+) s", err)
    dt = _value(r"try ([0-9.eE+-]+) s", err)
    again = math.ceil(steps * dt0 / dt)  # the same simulated time
    rc, err = _run(sets + [f"run.dt={dt!r}", f"run.steps={again}", f"run.output_every={again // 4}"], tmp_path, capsys)
    assert rc == 0, err


@pytest.mark.slow
def test_a_stiff_indenter_can_instead_be_softened_to_the_stiffness_named(tmp_path, capsys):
    rc, err = _run(["indenter.stiffness=1e24", "run.steps=200"], tmp_path, capsys)
    k = _value(r"lower indenter\.stiffness from 1e\+24 to ([0-9.e+-]+) or less", err)
    assert 1e20 < k < 1e22
    rc, err = _run([f"indenter.stiffness={k!r}", "run.steps=200"], tmp_path, capsys)
    assert rc == 0, err


@pytest.mark.slow
def test_a_soft_indenter_is_not_called_unstable_and_the_stiffness_named_runs(tmp_path, capsys):
    """k = 1e17 at 400 m/s: the sphere passes through the plate's nodes; the energy the balance misses
    is not runaway motion, so the advice is a stiffer indenter (or no check), not a smaller step."""
    sets = ["indenter.stiffness=1e17", "indenter.velocity=[0,-400,0]", "run.steps=400"]
    rc, err = _run(sets, tmp_path, capsys)
    assert rc == 3 and "Cause: the indenter is too soft for its speed" in err and "not an unstable step" in err, err
    assert "try" not in err and "output.stability_check = false" in err
    k = _value(r"Rerun with indenter\.stiffness = ([0-9.e+-]+)", err)
    rc, err = _run(["indenter.stiffness=%r" % k] + sets[1:], tmp_path, capsys)
    assert rc == 0, err


LIM = StepLimits(silling_askari=7e-8, sharp=1.5e-7, omega_max=2 / 1.5e-7, indenter_penetration_max=3e-2,
                 indenter_penetration=6.6e-4, indenter_dt=1.4e-7)
CTX = dict(dt=1e-7, limits=LIM, spacing=5e-4, speed=300.0, radius=1.5e-3, stiffness=1e19, density=2700.0,
           thickness=2e-3)


def test_the_speed_is_named_when_the_indenter_crosses_more_than_half_a_spacing_per_step():
    msg = diagnose(GuardContext(**{**CTX, "speed": 5000.0}), kinetic=1.0, excess=1.0, deepest=1e-4)
    assert "Cause: the speed: the indenter moves 1 lattice spacings per step" in msg
    assert _value(r"try ([0-9.eE+-]+) s", msg) == pytest.approx(0.5 * 5e-4 / 5000.0)


def test_without_a_cause_it_suggests_a_smaller_step_and_a_nan_counts_as_runaway():
    msg = diagnose(GuardContext(**CTX), kinetic=1.0, excess=1.0, deepest=1e-4)
    assert msg == "Lower run.dt (try 5e-08 s)"
    shallow = diagnose(GuardContext(**CTX), kinetic=1e-5, excess=1.0, deepest=1e-4)  # not deep: not tunnelling
    assert shallow == msg
    assert "too soft" not in diagnose(GuardContext(**CTX), kinetic=math.inf, excess=math.inf, deepest=1.0)


def test_the_stiffness_helpers_invert_what_they_claim():
    from pdjax.stability import expected_penetration

    k = stiffness_to_hold(400.0, 2700.0, 7.5e-4)
    assert expected_penetration(2700.0, k, 400.0) == pytest.approx(7.5e-4)
    om = 2 / 1.5e-7
    k = stiffness_for_dt(1e-7, om, 2700.0, 300.0, 1.5e-3)
    assert 0.8 * penalty_dt(k, om, 2700.0, 300.0, 1.5e-3) == pytest.approx(1e-7, rel=1e-6)
    assert stiffness_for_dt(2e-7, om, 2700.0, 300.0, 1.5e-3) is None  # the bonds alone need less
