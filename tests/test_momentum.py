"""Linear and angular momentum of a free body during a run with breaking bonds and contact.

An 8 x 8 x 8 block (512 nodes), no clamps, no indenter, s00 = 0.002, alpha = 0.25 (s0 history on),
contact on, started with a smooth random velocity field of 40 m/s peak whose linear and angular
momentum are projected out.  About 40 % of the bonds break in 400 steps.  Bond and contact forces are
central pair forces applied with opposite signs at both ends, and the break test sees the same stretch
and threshold at both ends, so velocity Verlet keeps P = sum m v and L = sum m x x v at zero up to
round-off (measured: 4e-16 and 7e-16 relative to sum |m v| and sum |x x m v|).
"""

import numpy as np

import pdjax
from pdjax import integrator, observers

A = 5e-4


def _velocity(x, peak, seed=0):
    rng = np.random.default_rng(seed)
    L = x.max(axis=0)
    v = np.zeros_like(x)
    for _ in range(3):
        k = rng.integers(1, 3, 3) * np.pi / L
        v += rng.normal(size=3) * np.prod(np.sin(k * x + rng.uniform(0, 2 * np.pi, 3)), axis=1)[:, None]
    v -= v.mean(axis=0)
    xc = x - x.mean(axis=0)
    inertia = np.eye(3) * np.sum(xc**2) - xc.T @ xc
    omega = np.linalg.solve(inertia, np.cross(xc, v).sum(axis=0))
    v -= np.cross(omega, xc)
    return v * (peak / np.abs(v).max())


def test_momentum_stays_zero_with_breakage():
    n = 8
    raw = {"material": {"density": 2700.0, "micromodulus": 7.8092e22, "horizon": 3.0001 * A, "s00": 0.002,
                        "alpha": 0.25},
           "lattice": {"spacing": A},
           "target": {"shape": "block", "bounds": [0, (n - 1) * A] * 3},
           "run": {"dt": 5e-8, "steps": 400}}
    sim = pdjax.setup(pdjax.scene.scene_from_dict(raw))
    cfg = sim.config
    assert cfg.breakage and cfg.s0_history and cfg.contact and not cfg.indenter and not cfg.clamp
    x0 = sim.reference_positions
    m = float(sim.params.density) * np.asarray(sim.model.volume)
    st = integrator.initial_state(sim.model, cfg, sim.params, v0=_velocity(x0, 40.0).T)
    chunk = integrator.make_chunk(cfg, 100)
    observe = observers.make_observer(cfg)
    broken = []
    for _ in range(4):
        st = chunk(st, sim.model, sim.params)
        x = x0 + np.asarray(st.u).T
        mv = m[:, None] * np.asarray(st.v).T
        P = mv.sum(axis=0)
        Lx = np.cross(x, mv)
        assert np.abs(P).max() < 1e-13 * np.abs(mv).sum(), P
        assert np.abs(Lx.sum(axis=0)).max() < 1e-13 * np.linalg.norm(Lx, axis=1).sum(), Lx.sum(axis=0)
        broken.append(int(observe(st, sim.model, sim.params)["broken_bonds"]))
    # bonds really broke, and kept breaking during the run (measured 7582 of 19492 by step 400)
    assert broken[0] > 0 and broken[-1] > broken[0]
    assert broken[-1] > 0.1 * sim.n_bond_ends / 2
    # the intact mask stays symmetric: a bond is broken at both of its ends
    intact, nbr = np.asarray(st.bonds.intact), np.asarray(sim.model.family.nbr)
    mask = np.asarray(sim.model.family.mask)
    i, k = np.nonzero(mask)
    pair = {(a, b): intact[a, kk] for a, b, kk in zip(i, nbr[i, k], k)}
    assert all(pair[(a, b)] == pair[(b, a)] for (a, b) in pair)
