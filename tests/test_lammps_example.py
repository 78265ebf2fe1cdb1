"""The LAMMPS example: node/bond counts and the first 50 steps against a LAMMPS reference.

tests/data/lammps_example_ref.npz was produced by LAMMPS 22 Jul 2025 running pdjax/validation/scripts/in.lammps-example
(the unchanged examples/peri/in.peri.pmb) serially; tests/data/make_lammps_reference.py regenerates it.
"""

import numpy as np
import pytest

import pdjax
from pdjax import integrator

REF = "tests/data/lammps_example_ref.npz"


@pytest.fixture(scope="module")
def sim():
    return pdjax.setup(pdjax.load_scene("lammps-example"))


@pytest.fixture(scope="module")
def ref():
    return np.load(REF)


def _perm(x_pd, x_ref, a):
    key = {tuple(k): i for i, k in enumerate(np.rint(x_ref / a).astype(int))}
    return np.array([key[tuple(k)] for k in np.rint(x_pd / a).astype(int)])


def test_counts(sim, ref):
    assert sim.n_nodes == 3487
    assert sim.n_bond_ends == 335966
    perm = _perm(sim.reference_positions, ref["x0"], 0.0005)
    np.testing.assert_array_equal(np.asarray(sim.model.family.mask).sum(axis=1), ref["bond_count"][perm])


def test_first_50_steps_match_lammps(sim, ref):
    """Displacements and velocities every 10 steps to step 50 (before any bond breaks, at step 93).

    Reached (float64, absolute-position arithmetic as LAMMPS): 1.9e-9 / 1.3e-9 at step 10 and
    5.2e-11 / 3.3e-10 at step 50 (displacement / velocity, relative).  With the displacement form
    instead, LAMMPS's own round-off on absolute positions (1e-18 m against displacements of 1e-11 m)
    limits step 10 to 1e-7.
    """
    perm = _perm(sim.reference_positions, ref["x0"], 0.0005)
    chunk = integrator.make_chunk(sim.config, 10)
    state = integrator.initial_state(sim.model, sim.config, sim.params)
    for k in range(1, 6):
        state = chunk(state, sim.model, sim.params)
        assert int(state.step) == ref["steps"][k]
        u_ref = (ref["x"][k] - ref["x0"])[perm]
        v_ref = ref["v"][k][perm]
        du = np.linalg.norm(np.asarray(state.u).T - u_ref) / np.linalg.norm(u_ref)
        dv = np.linalg.norm(np.asarray(state.v).T - v_ref) / np.linalg.norm(v_ref)
        assert du < 1e-8 and dv < 1e-8, (k, du, dv)
    assert not np.any(np.asarray(sim.model.family.mask & ~state.bonds.intact))
