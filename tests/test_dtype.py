"""run.dtype = "float32" runs every array in float32 and stays close to the float64 run.

The 147-node disc of tests/test_output.py, all terms on (breakage with alpha = 0.25, contact, indenter,
clamps), 60 steps.  Measured: max |u32 - u64| = 1.8e-5 of max |u64|; the same bonds intact.
"""

import copy

import jax.numpy as jnp
import pytest
import numpy as np

import pdjax
from pdjax.scene import scene_from_dict

A = 5e-4
RAW = {
    "name": "small",
    "description": "147-node disc for the output tests",
    "material": {"density": 2700.0, "micromodulus": 7.8092e22, "horizon": 3.0001 * A, "s00": 0.00627, "alpha": 0.25},
    "lattice": {"spacing": A},
    "target": {"shape": "cylinder", "axis": "y", "center": [0.0, 0.0], "radius": 2e-3, "lo": -1e-3, "hi": 0.0},
    "clamp": [{"shape": "cylinder", "side": "out", "axis": "y", "center": [0.0, 0.0], "radius": 1.6e-3,
               "lo": -1.0, "hi": 1.0}],
    "indenter": {"radius": 1e-3, "stiffness": 1e19, "center": [0.0, 0.95e-3, 0.0], "velocity": [0.0, -100.0, 0.0]},
    "run": {"dt": 5e-8, "steps": 20, "output_every": 10},
}


def _run(dtype):
    raw = copy.deepcopy(RAW)
    raw["run"].update(dtype=dtype, steps=60, output_every=20)
    sim = pdjax.setup(scene_from_dict(raw))
    return sim, pdjax.run(sim, output=None, progress=False, log=None)


@pytest.mark.slow
def test_float32_run_matches_float64():
    sim32, r32 = _run("float32")
    _, r64 = _run("float64")
    st = r32.state
    for name, a in (("u", st.u), ("v", st.v), ("f", st.f), ("s0", st.bonds.s0), ("indenter_force", st.indenter_force),
                    ("indenter_work", st.indenter_work)):
        assert a.dtype == jnp.float32, name
    assert sim32.model.x0.dtype == jnp.float32 and sim32.model.family.vlam.dtype == jnp.float32
    assert r64.state.u.dtype == jnp.float64
    u32, u64 = np.asarray(st.u, np.float64), np.asarray(r64.state.u)
    assert np.abs(u64).max() > 1e-6  # the indenter moved the disc
    assert np.abs(u32 - u64).max() < 2e-4 * np.abs(u64).max()
    np.testing.assert_array_equal(np.asarray(st.bonds.intact), np.asarray(r64.state.bonds.intact))
    e32, e64 = float(r32.observables["total_energy"]), float(r64.observables["total_energy"])
    assert abs(e32 - e64) < 1e-4 * abs(e64)
