"""Stability on stiff and extreme cases (issue 13, part 2): the guard's verdict on the corners of the
scan, and the failure modes the full scan found (studies/stability-scan/stability_scan.py,
studies/stability-scan/README.md),
each on a small case.

The corners (reduced plate, 985 nodes, float64, alpha 0.25): indenter stiffness 1e17 and 1e22 x
300 and 3000 m/s x the time step at 0.65 (the scenes' 1e-7 s) and 2 times the sharp limit, forward
with sharp damage through `pdjax run`'s guard, and the smooth forward's gradient at 1e22 and 3000 m/s.
"""

import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest

import pdjax
from pdjax.forward import ForwardError, make_forward
from pdjax.stability import step_limits, suggested_dt
from scenes import SMALL_PLATE

pytestmark = pytest.mark.slow  # minutes: the whole module runs the full plate or a calibration

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
REDUCED = SMALL_PLATE + ["material.alpha=0.25"]


@pytest.fixture(scope="module")
def corners(tmp_path_factory):
    out = tmp_path_factory.mktemp("scan") / "scan.json"
    script = os.path.join(ROOT, "studies", "stability-scan", "stability_scan.py")
    p = subprocess.run([sys.executable, script, "--corners", "--json", str(out)], capture_output=True, text=True,
                       timeout=1200)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(out.read_text())


def test_no_corner_fails_silently_and_every_stop_has_a_working_fix(corners):
    rows = corners["rows"]
    fwd = [r for r in rows if r["kind"] == "forward"]
    assert len(fwd) == 8
    for r in fwd:
        assert r["status"] in ("ok", "stopped, fix works", "warned"), r
        if r["status"] == "warned":  # wrong but announced: the set-up named the penalty's step
            assert any("indenter's penalty" in w for w in r["warnings"]), r
        assert np.isfinite(r.get("rerun", r)["energy_excess_end"])  # no silent NaN
        if r["status"] != "ok":  # the message names the step, the quantity and a time step that then runs
            assert r["stopped_at"] >= 1 and "total energy" in r["message"] and r["suggested_dt"] < r["dt"]
            assert r["rerun"]["status"] == "ok" and r["rerun"]["energy_excess_max"] <= 1.0
    by = {(r["stiffness"], r["speed"], r["dt_factor"]): r["status"] for r in fwd}
    assert all(by[(k, v, 2.0)] == "stopped, fix works" for k in (1e17, 1e22) for v in (300.0, 3000.0))
    # the soft indenter at the scenes' time step runs; the 1e22 penalty is past its own limit there
    assert by[(1e17, 300.0, 0.65)] == by[(1e17, 3000.0, 0.65)] == "ok"
    assert by[(1e22, 300.0, 0.65)] == "stopped, fix works"
    # at 3000 m/s the 1e22 penalty runs past its limit in its 21 steps without tripping the guard;
    # the set-up warned that the step exceeds what the penalty needs at its expected penetration
    deep = next(r for r in fwd if (r["stiffness"], r["speed"], r["dt_factor"]) == (1e22, 3000.0, 0.65))
    if deep["status"] != "stopped, fix works":
        assert "deep" in deep["flags"] and any("indenter's penalty" in w for w in deep["warnings"]), deep


def test_the_gradient_corners_are_finite_or_refused_with_a_reason(corners):
    grads = {r["dt_factor"]: r for r in corners["rows"] if r["kind"] == "gradient"}
    assert set(grads) == {0.65, 2.0}
    assert grads[2.0]["status"] == "refused" and "unstable" in grads[2.0]["message"], grads[2.0]
    assert grads[0.65]["status"] in ("ok", "refused"), grads[0.65]
    if grads[0.65]["status"] == "ok":
        assert all(np.isfinite(v) for v in grads[0.65]["grad"].values())


def test_the_forward_refuses_a_blow_up_that_is_still_finite():
    """Found by the scan: at twice the sharp limit the differentiable forward blew up (kinetic energy
    7e9 J) within 7 steps yet stayed finite, gradient included, and `Forward.check` passed it.  It now
    checks the guard's energy balance and suggests a step that then passes."""
    sets = REDUCED + ["damage.model=smooth", "terms.contact=false"]
    base = pdjax.setup(pdjax.load_scene("plate-impact", sets))
    sharp = step_limits(base.model, base.params, False).sharp
    forward = lambda dt: make_forward(pdjax.setup(pdjax.load_scene("plate-impact", sets + [f"run.dt={dt!r}"])),  # noqa: E731
                                      steps=12, devices=None)
    fwd = forward(2.0 * sharp)
    out = fwd({})
    assert bool(out.finite) and float(out.energy_excess) > float(out.energy_budget)
    with pytest.raises(ForwardError, match=r"unstable: after 12 steps its energy exceeds") as err:
        fwd.check(out)
    suggested = float(re.search(r"try ([0-9.eE+-]+) s", str(err.value)).group(1))
    assert suggested == pytest.approx(suggested_dt(2.0 * sharp, sharp), rel=1e-2) and suggested <= 0.5 * sharp
    calm = forward(suggested)
    ok = calm.check(calm({}))
    assert float(ok.energy_excess) <= float(ok.energy_budget)


def test_the_guard_suggests_half_the_sharp_limit_at_most():
    assert suggested_dt(2e-7, 1e-7) == 5e-8  # 0.9 of the limit was stopped again (scan, k = 1e17)
    assert suggested_dt(1e-7, 1.5e-7) == 5e-8
    assert suggested_dt(1e-7, None) == 5e-8
