"""Energy conservation of the velocity-Verlet step, and its second order.

Elastic runs (no breakage, no indenter) of a 40 x 4 x 4 bar (640 nodes) started with the longest
longitudinal mode, v_x = V cos(pi x / L), through `integrator.initial_state(..., v0=...)` and
`integrator.make_chunk`, at dt = 0.5 * the sharp limit of `pdjax.stability.step_limits`, 400 steps,
total energy from `observers.make_observer` every 5 steps.

Verlet conserves a shadow energy, so the true energy oscillates by O(dt^2) without drifting.  Measured
(relative to E0):
- contact off, V = 1 m/s: max |E - E0| = 1.11e-3, secular drift (mean of the last quarter of the
  samples minus the first quarter) 4e-7; at dt/2 the max error is 2.72e-4 (ratio 4.09).
- contact on, V = 800 m/s (compressive strain ~13 %, so nearest neighbours come within 0.9 a: contact
  energy reaches 4.7 % of E0): max error 1.21e-3, drift 5e-5; at dt/2 2.72e-4 (ratio 4.46).
- indenter pushing into a 9 x 5 x 9 block at 100 m/s: |E - E0 - W_indenter| <= 7.5e-6 of W; at dt/2
  1.9e-6 (ratio 4.0).
"""

import numpy as np
import jax.numpy as jnp
import pytest

import pdjax
from pdjax import integrator, observers, stability
from pdjax.scene import scene_from_dict

A = 5e-4


def _block(n, indenter=None, contact_kernel="auto", **terms):
    raw = {"name": "block",
           "material": {"density": 2700.0, "micromodulus": 7.8092e22, "horizon": 3.0001 * A, "s00": 0.00627},
           "lattice": {"spacing": A},
           "target": {"shape": "block", "bounds": [0, (n[0] - 1) * A, 0, (n[1] - 1) * A, 0, (n[2] - 1) * A]},
           "run": {"dt": 1e-8, "steps": 10, "contact_kernel": contact_kernel}, "terms": terms}
    if indenter:
        raw["indenter"] = indenter
    return pdjax.setup(scene_from_dict(raw))


def _energies(sim, dt, steps, every, v0=None):
    """Relative total-energy error and observables every ``every`` steps."""
    p = sim.params._replace(dt=jnp.asarray(dt))
    st = integrator.initial_state(sim.model, sim.config, p, v0=v0)
    obs = observers.make_observer(sim.config)
    chunk = integrator.make_chunk(sim.config, every)
    out = [obs(st, sim.model, p)]
    for _ in range(steps // every):
        st = chunk(st, sim.model, p)
        out.append(obs(st, sim.model, p))
    get = lambda k: np.array([float(o[k]) for o in out])
    return get, st


@pytest.fixture(scope="module")
def bar_off():
    return _block((40, 4, 4), breakage=False, contact=False)


@pytest.fixture(scope="module")
def bar_on():
    return _block((40, 4, 4), breakage=False, contact=True)


@pytest.fixture(scope="module")
def bar_on_list():
    return _block((40, 4, 4), contact_kernel="jax", breakage=False, contact=True)


def _mode(sim, amplitude):
    x = sim.reference_positions
    v = np.zeros_like(x)
    v[:, 0] = amplitude * np.cos(np.pi * x[:, 0] / x[:, 0].max())
    return v.T


_CACHE = {}
_SHARP = {}


def _sharp(sim):
    if id(sim) not in _SHARP:
        _SHARP[id(sim)] = stability.step_limits(sim.model, sim.params, False).sharp
    return _SHARP[id(sim)]


def _errors(sim, amplitude, factor, steps, every):
    key = (id(sim), amplitude, factor)
    if key not in _CACHE:
        _CACHE[key] = _run_errors(sim, amplitude, factor, steps, every)
    return _CACHE[key]


def _run_errors(sim, amplitude, factor, steps, every):
    sharp = _sharp(sim)
    get, st = _energies(sim, factor * sharp, steps, every, _mode(sim, amplitude))
    e = get("total_energy")
    # the start is pure kinetic energy 1/2 rho V sum v^2
    ke0 = 0.5 * float(sim.params.density) * float(jnp.sum(sim.model.volume * jnp.sum(_mode(sim, amplitude) ** 2, 0)))
    assert e[0] == pytest.approx(ke0, rel=1e-12)
    r = (e - e[0]) / e[0]
    q = len(r) // 4
    return np.abs(r).max(), abs(r[-q:].mean() - r[1:q + 1].mean()), get, st


def test_energy_conserved_contact_off(bar_off):
    err, drift, get, st = _errors(bar_off, 1.0, 0.5, 400, 5)
    assert st.contact is None and st.bonds is None
    assert err < 5e-3, err       # measured 1.11e-3
    assert drift < 5e-5, drift   # measured 4e-7 to 8e-6 depending on the sampling
    # energy really moves between kinetic and bond energy (the mode oscillates ~5 periods)
    be = get("bond_energy")
    assert be.max() > 0.4 * get("total_energy")[0]


def test_energy_error_is_second_order_contact_off(bar_off):
    e1, *_ = _errors(bar_off, 1.0, 0.5, 400, 5)
    e2, *_ = _errors(bar_off, 1.0, 0.25, 800, 10)
    assert 3.0 < e1 / e2 < 5.0, (e1, e2)  # measured 4.09


@pytest.mark.parametrize("bar", ["bar_on", "bar_on_list"])
def test_energy_conserved_contact_on(bar, request):
    """With either contact kernel: the compiled search (the default here) or the JAX Verlet list."""
    sim = request.getfixturevalue(bar)
    assert sim.config.contact_kernel == ("jax" if bar == "bar_on_list" or not pdjax.native.available() else "compiled")
    err, drift, get, st = _errors(sim, 800.0, 0.5, 400, 5)
    ce = get("contact_energy")
    e0 = get("total_energy")[0]
    assert ce.max() > 0.01 * e0  # contact is engaged (measured 4.7 %)
    assert (int(st.contact.builds) > 0) == (sim.config.contact_kernel == "jax")
    assert err < 6e-3, err      # measured 1.21e-3
    assert drift < 3e-4, drift  # measured 5e-5


def test_energy_error_is_second_order_contact_on(bar_on):
    e1, *_ = _errors(bar_on, 800.0, 0.5, 400, 5)
    e2, *_ = _errors(bar_on, 800.0, 0.25, 800, 10)
    assert 3.0 < e1 / e2 < 5.0, (e1, e2)  # measured 4.46


def test_small_amplitude_contact_on_equals_contact_off(bar_off, bar_on):
    """At 1 m/s no pair comes near contact: the two configurations give the same trajectory."""
    sharp = _sharp(bar_off)
    _, s1 = _energies(bar_off, 0.5 * sharp, 40, 20, _mode(bar_off, 1.0))
    get, s2 = _energies(bar_on, 0.5 * sharp, 40, 20, _mode(bar_on, 1.0))
    assert np.all(get("contact_energy") == 0.0)
    np.testing.assert_allclose(np.asarray(s2.u), np.asarray(s1.u), rtol=0, atol=1e-12 * float(jnp.max(jnp.abs(s1.u))))


@pytest.mark.slow
def test_indenter_energy_balance():
    """E(t) - E(0) equals the work of the moving indenter (trapezoid rule in the step)."""
    n = (9, 5, 9)
    top, cx, cz = (n[1] - 1) * A, (n[0] - 1) * A / 2, (n[2] - 1) * A / 2
    ind = {"radius": 1.5e-3, "stiffness": 1e19, "center": [cx, top + 1.5e-3 + 0.1 * A, cz],
           "velocity": [0.0, -100.0, 0.0]}
    sim = _block(n, ind, breakage=False, contact=False)
    sharp = stability.step_limits(sim.model, sim.params, True).sharp
    res = []
    for factor, steps, every in ((0.5, 400, 10), (0.25, 800, 20)):
        get, st = _energies(sim, factor * sharp, steps, every)
        e, w = get("total_energy"), get("indenter_work")
        assert get("indenter_penetration").max() > A  # it pushes more than a lattice spacing in
        assert w[-1] > 1.0  # joules; the indenter does work on the block
        assert abs(e[0]) < 1e-20  # at rest, not touching: only round-off in the bond energy
        res.append(np.abs(e - e[0] - w).max() / np.abs(w).max())
    assert res[0] < 5e-5, res  # measured 7.5e-6
    assert 3.0 < res[0] / res[1] < 5.0, res  # measured 4.0
