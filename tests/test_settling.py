"""`pdjax.forward.Forward.settle` (issue 11): the residual model run until the radius holds.

Reduced plate (plate-impact with a 6 mm plate clamped beyond 5 mm, as tests/test_inverse_twin.py),
sharp damage, alpha 0.25, float64.  What is tested is the mechanism: the stop rule, that the radii it
reads are those of the run and of the pure forward over the horizon it returns, the sizing it does.
Whether a hole that held for a while is final is a property of the scene, not of the rule: on the
full plate it is not (studies/settled-holes/README.md), so calibrations default to the scene's end.
"""

import pytest

import pdjax
from pdjax.forward import hole_steps, make_forward
from pdjax.smooth_metrics import Temperatures
from scenes import REDUCED_PLATE

pytestmark = pytest.mark.slow  # minutes: the whole module runs the full plate or a calibration

PLATE = REDUCED_PLATE + ["material.alpha=0.25"]
CAP = 600
SPEED = 200.0


@pytest.fixture(scope="module")
def sharp():
    sim = pdjax.setup(pdjax.load_scene("plate-impact", PLATE))
    return sim, make_forward(sim, steps=CAP, damage="sharp", temperatures=Temperatures(0.0, 0.0, 0.0))


@pytest.fixture(scope="module")
def settled(sharp):
    sim, fwd = sharp
    return fwd.settle([{"speed": SPEED}], earliest=hole_steps(sim.scene, SPEED, margin=1.0))


def test_settle_stops_once_the_radius_held_for_its_window(sharp, settled):
    sim, fwd = sharp
    short, st = settled
    run = st.runs[0]
    assert st.settled and run.settled_at is not None, st.describe()
    assert run.settled_at >= hole_steps(sim.scene, SPEED, margin=1.0)
    assert short.steps == run.stop == run.settled_at + st.window * st.every < CAP, st.describe()
    # the same run to the cap reads the same radii; the settled step is the first check from which the
    # radius (not 0) held for the window, at or after the earliest step
    whole = fwd.settle([{"speed": SPEED}], window=10**6)[1].runs[0]
    assert whole.stop == CAP and whole.settled_at is None and whole.radii[:len(run.radii)] == run.radii
    w, earliest = st.window, hole_steps(sim.scene, SPEED, margin=1.0)
    first = next(s for i, s in enumerate(whole.steps) if s >= earliest and whole.radii[i] > 0
                 and len(set(whole.radii[i:i + w + 1])) == 1 and i + w < len(whole.radii))
    assert run.settled_at == first, (whole.steps, whole.radii)
    assert float(short.check(short({"speed": SPEED})).perforation_radius) == pytest.approx(run.radii[-1], rel=1e-12)


def test_settle_sizes_the_contact_list_for_its_horizon(settled):
    short, _ = settled
    out = short({"speed": SPEED})
    assert not bool(out.overflow) and bool(out.finite)
    assert short.sized_for([{"speed": SPEED}]) is short  # sized by settle already: no second run


def test_an_unperforated_plate_runs_to_the_cap(sharp):
    _, fwd = sharp
    short, st = fwd.settle([{"speed": 20.0}], cap=150)
    run = st.runs[0]
    assert not st.settled and run.settled_at is None and run.stop == short.steps == 150
    assert set(run.radii) == {0.0}
    assert "still changing at the cap" in st.describe()


def test_settle_rejects_bad_settings(sharp):
    _, fwd = sharp
    with pytest.raises(ValueError, match="every = 0"):
        fwd.settle([{}], every=0)
    with pytest.raises(ValueError, match="cap = 10: must be an integer >= every = 50"):
        fwd.settle([{}], cap=10)
    with pytest.raises(ValueError, match="earliest has 2 steps for 1 thetas"):
        fwd.settle([{}], earliest=[1, 2])


def test_the_stop_rule():
    """settled_at: the first check from `earliest` whose nonzero radius the next `window` checks repeat."""
    from pdjax.forward import settled_at

    steps = [50, 100, 150, 200, 250, 300]
    assert settled_at(steps, [0, 0, 0, 1, 1, 1], window=2) == 200
    assert settled_at(steps, [0, 0, 0, 1, 1, 2], window=2) is None  # held for one check only
    assert settled_at(steps, [1, 1, 1, 2, 2, 2], window=2, earliest=100) == 200  # 50 is before earliest
    assert settled_at(steps, [1, 1, 1, 2, 2, 2], window=2, earliest=50) == 50
    assert settled_at(steps, [0, 0, 0, 0, 0, 0], window=2) is None  # no hole is no settled hole
    assert settled_at(steps[:2], [1, 1], window=2) is None
