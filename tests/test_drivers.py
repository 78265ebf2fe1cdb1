"""One run core: `pdjax run` (`pdjax.simulation.run`), the pure forward (`pdjax.forward.make_forward`)
and the LAMMPS comparison driver (`pdjax.validation.compare.run_pdjax`) step the same scene with the
same `pdjax.integrator.make_step`, so they give the same trajectory for the same scene and arithmetic.

The scene is the LAMMPS cross-check plate (pdjax/validation/scripts/in.plate-alpha0: sphere at 300 m/s, perforating
by step ~100), run for 150 steps in float64, once with LAMMPS's arithmetic (the float64 default) and
once with the displacement form.
"""

from pathlib import Path

import numpy as np
import pytest

import pdjax
from pdjax.forward import make_forward
from pdjax.lammps import load_lammps_script
from pdjax.validation import compare
from pdjax.validation.report import SCRIPTS
from scenes import SMALL_PLATE

SCRIPT = SCRIPTS / "in.plate-alpha0"
STEPS = 150


@pytest.mark.slow
@pytest.mark.parametrize("arithmetic", ["lammps", "displacement"])
def test_every_driver_gives_the_same_trajectory(arithmetic):
    over = [f"run.arithmetic={arithmetic}", f"run.steps={STEPS}", "run.output_every=50"]
    sim = pdjax.setup(load_lammps_script(SCRIPT, over))
    assert sim.config.absolute_positions == (arithmetic == "lammps")
    res = pdjax.run(sim, output=None, progress=False, log=None)
    u_run = np.asarray(res.state.u).T
    assert int(res.observables["broken_bonds"]) > 1000  # the plate perforates: breakage and contact at work

    fwd = make_forward(sim, damage="sharp", steps=STEPS).sized_for([{}])
    assert fwd.config.absolute_positions == sim.config.absolute_positions
    out = fwd.check(fwd({}))
    u_fwd = np.asarray(out.u).T

    traj = compare.run_pdjax(SCRIPT, STEPS, 50, over)
    u_cmp = traj.u[-1]

    scale = np.abs(u_run).max()
    for other in (u_fwd, u_cmp):
        np.testing.assert_allclose(other, u_run, rtol=0, atol=1e-12 * scale)
    np.testing.assert_array_equal(np.asarray(out.damage), np.asarray(res.observables["damage"]))
    np.testing.assert_array_equal(traj.damage[-1], np.asarray(res.observables["damage"]))


def test_float32_cannot_take_lammps_arithmetic():
    with pytest.raises(pdjax.SceneError, match="run.arithmetic"):
        pdjax.load_scene("plate-impact", ["run.dtype=float32", "run.arithmetic=lammps"])
    assert pdjax.load_scene("plate-impact", ["run.dtype=float32"]).run.arithmetic == "displacement"
    assert pdjax.load_scene("plate-impact").run.arithmetic == "lammps"


@pytest.mark.slow
def test_reallocation_redoes_only_the_chunk_and_keeps_the_trajectory():
    """A run core started with a contact list far too small (one row of one partner) grows it and redoes
    the chunks that overflowed; it must end where a run with room from the start ends."""

    from pdjax.runner import Runner

    sim = pdjax.setup(load_lammps_script(SCRIPT, [f"run.steps={STEPS}"]))
    listed = sim.config.replace(contact_kernel="jax")  # the JAX list's capacities
    roomy = Runner(sim.model, listed, sim.params)
    tiny = Runner(sim.model, listed.replace(contact_rows=1, contact_active=1, contact_capacity=1, cell_capacity=1),
                  sim.params)
    states = []
    for r in (roomy, tiny):
        st = r.start()
        for _ in range(3):
            st = r.advance(st, 50)
        states.append(st)
    assert tiny.reallocations >= 2 and roomy.reallocations <= tiny.reallocations
    assert int(states[1].step) == STEPS
    scale = np.abs(np.asarray(states[0].u)).max()
    np.testing.assert_allclose(np.asarray(states[1].u), np.asarray(states[0].u), rtol=0, atol=1e-12 * scale)
    np.testing.assert_array_equal(np.asarray(states[1].bonds.intact), np.asarray(states[0].bonds.intact))


def _code_mappings() -> int:
    return sum(1 for _ in open("/proc/self/maps"))


@pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="counts the process's memory mappings (Linux)")
def test_a_second_run_of_a_scene_compiles_nothing_and_clear_caches_frees_the_programs():
    """Each compiled program holds XLA:CPU code mappings; a process that piles them up reaches
    vm.max_map_count and crashes inside XLA.  A second run of the same scene (a fresh set-up) reuses
    every program, and `pdjax.clear_caches` gives their mappings back."""
    from pdjax import runner

    over = SMALL_PLATE + ["run.steps=40", "run.output_every=20"]
    pdjax.clear_caches()
    before = _code_mappings()
    first = pdjax.run(pdjax.setup(pdjax.load_scene("plate-impact", over)), output=None, progress=False, log=None)
    grown = _code_mappings() - before
    held = len(runner.compiled_chunks())
    second = pdjax.run(pdjax.setup(pdjax.load_scene("plate-impact", over)), output=None, progress=False, log=None)
    assert len(runner.compiled_chunks()) == held >= 1
    assert _code_mappings() - before - grown < 0.1 * grown, (grown, _code_mappings() - before)
    np.testing.assert_array_equal(np.asarray(second.state.u), np.asarray(first.state.u))
    del first, second
    pdjax.clear_caches()
    assert len(runner.compiled_chunks()) == 0
    assert _code_mappings() - before < 0.7 * grown, (grown, _code_mappings() - before)
