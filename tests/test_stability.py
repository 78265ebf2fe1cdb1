"""Time-step limits (`pdjax.stability.step_limits`) and the run's energy guard.

Independent expectations:
- Silling-Askari: dt = sqrt(2 rho / sum_j V c/|xi_j|), minimised over nodes, i.e. at the node with the
  most bonds.  An interior node has the 122 offsets |n|^2 <= 9: 6.9735e-8 s for the paper's aluminium.
  The 2 mm plate of `plate-impact` is only 5 layers thick, so no node has all 122 bonds: its best-bonded
  nodes (middle layer) lack the offsets (0, +-3, 0) and the limit is 7.0148e-8 s.
- Sharp: 2/omega_max.  On a small block it must match the largest eigenvalue of the mass-scaled dense
  Hessian of the bond energy (power iteration converges from below in omega, so the estimate may only
  be slightly above the exact limit; measured 4e-5 relative).  A finite body's Hessian is below the
  infinite lattice's (removing bonds removes positive semi-definite terms), so omega_max is at most the
  top of the lattice's dispersion relation rho omega^2 = max_k eig sum_n c V lam_n/|xi_n| e e^T (1 - cos k.xi_n):
  2/omega_inf = 1.4632e-7 s <= sharp (plate: 1.5247e-7 s).
"""

import functools
import re

import h5py
import numpy as np
import jax
import jax.numpy as jnp
import pytest
from scipy.optimize import minimize

import pdjax
from pdjax import stability
from pdjax.scene import scene_from_dict
from pdjax.terms import pmb

A = 5e-4
RHO, C, HOR = 2700.0, 7.8092e22, 3.0001


def _offsets(keep=lambda n: True):
    r = np.arange(-3, 4)
    n = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
    n2 = (n**2).sum(axis=1)
    n = n[(n2 > 0) & (n2 <= 9)]
    return n[np.array([keep(v) for v in n])]


def _silling_askari(offsets):
    return np.sqrt(2 * RHO / (C * A**3 / A * np.sum(1.0 / np.linalg.norm(offsets, axis=1))))


@functools.lru_cache(maxsize=None)
def _omega_lattice():
    n = _offsets()
    r0 = np.linalg.norm(n, axis=1)
    lam = np.where(np.abs(r0 - HOR) <= 0.5, HOR + 0.5 - r0, 1.0)
    e = n / r0[:, None]
    w = C * A**3 * lam / (r0 * A)

    def lmax(q):  # q = k a
        d = np.einsum("b,b,bi,bj->ij", 1 - np.cos(n @ q), w, e, e)
        return np.linalg.eigvalsh(d).max()

    g = np.linspace(0, np.pi, 17)
    grid = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    d = np.einsum("kb,b,bi,bj->kij", 1 - np.cos(grid @ n.T), w, e, e)
    vals = np.linalg.eigvalsh(d).max(axis=1)
    starts = grid[np.argsort(vals)[-3:]]
    best = max(-minimize(lambda q: -lmax(q), s, method="Nelder-Mead",
                         options={"xatol": 1e-9, "fatol": 1e-9 * vals.max()}).fun for s in starts)
    return np.sqrt(best / RHO)


def _block(n, indenter=None, dt=1e-8, steps=10, every=5):
    raw = {"name": "block",
           "material": {"density": RHO, "micromodulus": C, "horizon": HOR * A, "s00": 0.00627},
           "lattice": {"spacing": A},
           "target": {"shape": "block", "bounds": [0, (n[0] - 1) * A, 0, (n[1] - 1) * A, 0, (n[2] - 1) * A]},
           "run": {"dt": dt, "steps": steps, "output_every": every},
           "terms": {"breakage": False, "contact": False}}
    if indenter:
        raw["indenter"] = indenter
    return raw


def test_interior_silling_askari_value():
    assert len(_offsets()) == 122
    assert _silling_askari(_offsets()) == pytest.approx(6.9735e-8, rel=1e-4)
    sim = pdjax.setup(scene_from_dict(_block((7, 7, 7))))  # the centre node is interior
    assert stability.silling_askari_dt(sim.model, sim.params) == pytest.approx(_silling_askari(_offsets()), rel=1e-12)


def test_plate_impact_limits():
    sim = pdjax.setup(pdjax.load_scene("plate-impact"))
    assert sim.n_nodes == 6285
    lim = stability.step_limits(sim.model, sim.params, True)
    # 5 layers: the best-bonded nodes miss the two offsets (0, +-3, 0)
    mid = _offsets(lambda n: abs(n[1]) <= 2)
    assert len(mid) == 120
    assert lim.silling_askari == pytest.approx(_silling_askari(mid), rel=1e-12)
    assert lim.silling_askari == pytest.approx(6.97e-8, rel=0.01)
    assert lim.silling_askari > _silling_askari(_offsets())
    bound = 2.0 / _omega_lattice()
    assert bound == pytest.approx(1.4632e-7, rel=1e-4)
    assert bound <= lim.sharp < 1.1 * bound  # measured 1.5247e-7 (4 % above)
    assert lim.sharp > lim.silling_askari
    assert lim.omega_max == pytest.approx(2.0 / lim.sharp, rel=1e-14)
    # indenter: stable while omega^2 + 2 K p / rho < 4 / dt^2
    dt, k = 1e-7, 1e19
    assert lim.indenter_penetration_max == pytest.approx((4 / dt**2 - lim.omega_max**2) * RHO / (2 * k), rel=1e-12)


def test_sharp_limit_matches_dense_hessian():
    sim = pdjax.setup(scene_from_dict(_block((6, 5, 4))))
    m, p = sim.model, sim.params
    fam = m.family

    def energy(u):
        return pmb.energy(pmb.stretch(pmb.geometry(u, fam), fam), fam, fam.mask, m.volume, p.micromodulus)

    h = jax.jit(jax.hessian(energy))(jnp.zeros((3, m.n))).reshape(3 * m.n, 3 * m.n)
    mass = np.tile(float(p.density) * np.asarray(m.volume), 3)
    lam = np.linalg.eigvalsh(np.asarray(h) / np.sqrt(np.outer(mass, mass)))
    exact = 2.0 / np.sqrt(lam.max())
    sharp = stability.step_limits(m, p, False).sharp
    assert exact * (1 - 1e-9) <= sharp < exact * (1 + 1e-3), (sharp, exact)  # measured +4e-5
    assert sharp > 2.0 / _omega_lattice()


def _indented_block(tmp_path, dt_factor, steps=200):
    n = (9, 5, 9)
    top, cx, cz = (n[1] - 1) * A, (n[0] - 1) * A / 2, (n[2] - 1) * A / 2
    ind = {"radius": 1.5e-3, "stiffness": 1e19, "center": [cx, top + 1.5e-3 - 0.2 * A, cz],
           "velocity": [0.0, -100.0, 0.0]}
    raw = _block(n, ind, steps=steps, every=5)
    sim = pdjax.setup(scene_from_dict(raw))
    sharp = stability.step_limits(sim.model, sim.params, True).sharp
    raw["run"]["dt"] = dt_factor * sharp
    return pdjax.setup(scene_from_dict(raw)), sharp


def test_guard_stops_an_unstable_run(tmp_path):
    sim, sharp = _indented_block(tmp_path, 3.0)
    out = tmp_path / "unstable.h5"
    with pytest.raises(pdjax.UnstableRunError) as err:
        pdjax.run(sim, output=out, progress=False, log=None)
    msg = str(err.value)
    step = int(re.search(r"step (\d+)", msg).group(1))
    assert 0 < step < 200 and step % 5 == 0
    suggested = float(re.search(r"try ([0-9.eE+-]+) s", msg).group(1))
    assert suggested <= sharp  # the suggestion is a stable step
    assert "run.dt" in msg and str(out) in msg
    with h5py.File(out, "r") as f:
        steps = f["particles/target/position/step"][()]
        assert len(steps) > 0 and steps[0] == 0 and steps[-1] == step
        assert f["particles/target/position/value"].shape == (len(steps), sim.n_nodes, 3)
        assert "stopped" in f["parameters/pdjax"].attrs
        assert f["observables/total_energy/value"].shape == (len(steps),)


def test_stable_just_below_the_sharp_limit(tmp_path):
    """At 0.9 of the estimated sharp limit the same indentation runs through without tripping the guard."""
    sim, _ = _indented_block(tmp_path, 0.9, steps=200)
    res = pdjax.run(sim, output=None, progress=False, log=None)
    o = res.observables
    ind = sim.scene.indenter
    r = np.linalg.norm(sim.reference_positions - np.asarray(ind.center), axis=1)
    e0 = np.sum(ind.stiffness * np.maximum(ind.radius - r, 0) ** 3 / 3 * A**3)  # initial penalty energy
    assert e0 > 0
    w = float(o["indenter_work"])
    assert np.isfinite(float(o["total_energy"])) and w > 10 * e0
    assert abs(float(o["total_energy"]) - e0 - w) < 1e-3 * w
