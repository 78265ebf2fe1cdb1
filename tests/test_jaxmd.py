"""pdjax's PMB material in jax-md (issue 33): `pdjax.jaxmd.bond_energy` stepped with jax-md's own
`simulate.nve` is pdjax's elastic run.  A 12 x 4 x 4 bar started in its longest longitudinal mode, no
breakage, contact or indenter, float64, 200 steps at half the sharp stability limit (rounded to a
float32 value: jax-md's Verlet rounds dt to float32): the same positions and velocities to round-off,
and jax-md's force -dE/dR is pdjax's force density times the volume.  Skips without jax-md (`pip install -e '.[jaxmd]'`; .ci/run installs it)."""

import numpy as np
import jax
import jax.numpy as jnp
import pytest

import pdjax
from pdjax import integrator, stability
from pdjax.scene import scene_from_dict

pytestmark = pytest.mark.slow  # importing jax-md (flax and its dependencies) took 34 s here, beside other jobs
jax_md = pytest.importorskip("jax_md")
from jax_md import quantity, simulate, space  # noqa: E402

from pdjax.jaxmd import bond_energy, masses, positions  # noqa: E402

A = 5e-4
N = (12, 4, 4)


@pytest.fixture(scope="module")
def bar():
    raw = {"name": "bar",
           "material": {"density": 2700.0, "micromodulus": 7.8092e22, "horizon": 3.0001 * A, "s00": 0.00627},
           "lattice": {"spacing": A},
           "target": {"shape": "block", "bounds": [0, (N[0] - 1) * A, 0, (N[1] - 1) * A, 0, (N[2] - 1) * A]},
           "run": {"dt": 1e-8, "steps": 10}, "terms": {"breakage": False, "contact": False}}
    sim = pdjax.setup(scene_from_dict(raw))
    x = np.asarray(sim.model.x0)
    v0 = np.zeros_like(x)
    v0[0] = 5.0 * np.cos(np.pi * x[0] / x[0].max())
    # jax-md's velocity_verlet rounds dt to float32 (f32(dt)): a step float32 holds exactly, for both
    dt = float(np.float32(0.5 * stability.step_limits(sim.model, sim.params, False).sharp))
    return sim, jnp.asarray(v0), dt


def test_the_force_is_pdjaxs_force_density_times_the_volume(bar):
    from pdjax.integrator import frame
    from pdjax.terms import pmb

    sim, _, _ = bar
    u = jnp.asarray(1e-6 * np.random.default_rng(0).standard_normal(np.shape(sim.model.x0)))
    st = integrator.initial_state(sim.model, sim.config, sim.params)
    fr = frame(sim.config, sim.model, sim.params, u, st.bonds, st.step)
    f = pmb.force(fr.geom, fr.s, fr.family, fr.live, fr.k.c)
    force = quantity.force(bond_energy(sim))(positions(sim) + u.T)
    assert float(jnp.abs(force).max()) > 0
    np.testing.assert_allclose(np.asarray(force), np.asarray(f * sim.model.volume).T, rtol=0,  # measured 2.1e-13
                               atol=1e-11 * float(jnp.abs(force).max()))


def test_jax_mds_nve_steps_pdjaxs_elastic_run(bar):
    sim, v0, dt = bar
    steps = 200
    p = sim.params._replace(dt=jnp.asarray(dt))
    st = integrator.make_chunk(sim.config, steps)(integrator.initial_state(sim.model, sim.config, p, v0=v0),
                                                  sim.model, p)
    _, shift = space.free()
    init, step = simulate.nve(bond_energy(sim), shift, dt)
    m = masses(sim)
    state = init(jax.random.PRNGKey(0), positions(sim), kT=0.0, mass=m, momenta=m[:, None] * v0.T)
    state = jax.lax.fori_loop(0, steps, lambda _, s: step(s), state)
    x_pd = np.asarray(sim.model.x0 + st.u).T
    moved = np.abs(np.asarray(st.u)).max()
    assert moved > 1e-9  # the bar has moved well beyond round-off
    # measured: 6.9e-18 m (1.3 ulp of the 5.5 mm coordinates) and 7.6e-12 of the top speed, the round-off
    # of stretches from absolute positions (pdjax takes them from displacements)
    np.testing.assert_allclose(np.asarray(state.position), x_pd, rtol=0, atol=1e-16)
    np.testing.assert_allclose(np.asarray(state.velocity), np.asarray(st.v).T, rtol=0, atol=1e-10 * 5.7)
