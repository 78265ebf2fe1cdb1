"""The stability boundary of the paper's aluminium on the LAMMPS puck: LAMMPS runs dt = 1.45e-7 s and
blows up at 1.5e-7 s (measured with LAMMPS 22 Jul 2025); pdjax's sharp limit lies between the two and
its guard agrees with LAMMPS on both."""

import pytest

import pdjax


def _run(dt):
    scene = pdjax.load_scene("paper-table1", [f"run.dt={dt}", "run.steps=400", "run.output_every=100"])
    return pdjax.run(pdjax.setup(scene), progress=False, log=None)


@pytest.mark.slow
def test_sharp_limit_between_lammps_stable_and_unstable():
    res = _run(1.45e-7)
    assert 1.45e-7 < res.limits.sharp < 1.5e-7
    assert res.limits.silling_askari == pytest.approx(6.97e-8, rel=2e-3)


def test_guard_stops_at_lammps_unstable_step():
    with pytest.raises(pdjax.UnstableRunError, match=r"step \d+: total energy .* Lower run.dt"):
        _run(1.5e-7)
