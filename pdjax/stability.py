"""Time-step limits before a run, and the energy guard during it.

Before the run:
- Silling & Askari (2005): dt < sqrt(2 rho / sum_j V_j c / |xi_j|), minimised over nodes.  Conservative.
- Sharp: 2 / omega_max of the linearised bond network, omega_max^2 the largest eigenvalue of
  M^-1/2 H M^-1/2 (H the Hessian of the bond energy, M = rho V), by power iteration on Hessian-vector
  products.  Clamped nodes are held fixed, so they are projected out.
- Indenter: its penalty adds a stiffness 2 K p per unit volume at penetration p, so with the bonds
  the step stays stable while omega_max^2 + 2 K p / rho < 4 / dt^2, i.e. p < p_max.  Before the
  run the penetration is estimated from the impact speed (`expected_penetration`), which gives the
  step the penalty needs there (`StepLimits.indenter_dt`).

During the run (`check_energy`): PMB instability shows first as runaway kinetic energy, long before
NaN.  Energy can only leave the body (broken bonds) or come in as the indenter's work, so
E(t) - E(0) - W_indenter(t) > 0 means the integration is making energy.  Verlet's energy error is
bounded but grows near the limit (a mode at omega dt = 1.9 shows its energy 10x off), so the guard
stops only when the excess exceeds the whole budget |E0| + |W| (tolerance 1): a runaway grows
exponentially and passes that within a few steps, while a stable run close to the limit does not
(aluminium puck: dt = 1.4e-7 s peaks at 45 %, 1.5e-7 s reaches 205 % by step 100).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from pdjax import cache, material
from pdjax.model import Model, Params


class UnstableRunError(RuntimeError):
    """The run blew up; the message names the step, the quantity and a suggested time step."""


@dataclass(frozen=True)
class StepLimits:
    silling_askari: float
    sharp: float
    omega_max: float
    indenter_penetration_max: float | None  # metres; None without an indenter
    indenter_penetration: float | None = None  # metres: what the indenter is expected to reach at its speed
    indenter_dt: float | None = None  # seconds: the step its penalty needs at that penetration

    def report(self, dt: float, spacing: float) -> str:
        lines = [
            f"time step {dt:.3g} s; limits: Silling-Askari {self.silling_askari:.3g} s (conservative), "
            f"sharp 2/omega_max {self.sharp:.3g} s",
        ]
        if self.indenter_penetration_max is not None:
            p = self.indenter_penetration_max
            lines.append(f"indenter stays stable while its penetration < {p:.3g} m ({p / spacing:.3g} lattice spacings)"
                         if p > 0 else "indenter: the bonds alone already exceed the limit at this dt")
        if self.indenter_dt is not None and self.indenter_dt < 0.9 * self.sharp:  # only where the penalty binds
            lines.append(f"at its speed the indenter should reach about {self.indenter_penetration:.3g} m, where its "
                         f"penalty needs dt < {self.indenter_dt:.3g} s")
        return "\n".join(lines)

    def warnings(self, dt: float, spacing: float) -> list[str]:
        out = []
        fix = suggested_dt(dt, self.sharp, self.indenter_dt)
        if dt > self.sharp:
            out.append(f"time step {dt:.3g} s exceeds the sharp stability limit {self.sharp:.3g} s of this bond "
                       f"network: expect runaway energy; use run.dt <= {fix:.3g}")
        elif self.indenter_dt is not None and dt > self.indenter_dt:
            out.append(f"time step {dt:.3g} s exceeds what the indenter's penalty needs at its expected penetration "
                       f"({self.indenter_penetration:.3g} m): expect runaway energy; use run.dt <= {fix:.3g} or a "
                       "lower indenter.stiffness")
        p = self.indenter_penetration_max
        if p is not None and p < 0.5 * spacing:
            out.append(f"the indenter penalty becomes unstable at a penetration of only {p:.3g} m "
                       f"(< a/2); lower indenter.stiffness or run.dt")
        return out


def silling_askari_dt(model: Model, p: Params) -> float:
    fam = model.family
    s = jnp.sum(fam.vol * material.bond_coefficients(model, p).c / fam.r0 * fam.mask, axis=-1)
    return float(jnp.min(jnp.where(s > 0, jnp.sqrt(2.0 * p.density / jnp.where(s > 0, s, 1.0)), jnp.inf)))  # no bonds: no limit


def omega_max(model: Model, p: Params, iterations: int = 150, seed: int = 0) -> float:
    """Largest angular frequency of the linearised bond network (rad/s), by power iteration.

    The iterations run in one compiled loop, and the result is kept in the on-disk cache
    (`pdjax.cache`) under a digest of everything it depends on, so a scene run again starts at once."""
    key = cache.digest("omega_max", iterations, seed, model.x0, model.volume, model.free, model.family.nbr,
                       model.family.mask, model.family.xi, model.family.vlam, p.density, p.micromodulus)
    hit = cache.load_value(key)
    if hit is not None:
        return hit
    om = float(_power_iteration(model, p, iterations, seed))
    cache.store_value(key, om)
    return om


@partial(jax.jit, static_argnames=("iterations", "seed"))
def _power_iteration(model: Model, p: Params, iterations: int, seed: int):
    fam = model.family
    # At the reference state every stretch is 0, so the Hessian is the bond stiffness alone:
    # force density F_i = sum_j k_ij (xi . (w_j - w_i)) xi with k = c V_j lam / r0^3.  Written out it
    # is three gathers per iteration; autodiff of the energy (jvp of grad) needs a scatter and was
    # 20x slower.  H = -V dF/du, so M^-1/2 H M^-1/2 w = -sqrt(V)/rho * F(w / sqrt(V)).
    k = material.bond_coefficients(model, p).c * fam.vlam * fam.inv_r0**3 * fam.mask
    root_v = jnp.sqrt(model.volume)
    into = jnp.where(root_v > 0, model.free / jnp.where(root_v > 0, root_v, 1.0), 0.0)  # volume 0: padding
    out = -model.free * root_v / p.density

    def apply(w):
        v = w * into
        t = sum(fam.xi[d] * (v[d][fam.nbr] - v[d][:, None]) for d in range(3)) * k
        return out * jnp.stack([jnp.sum(t * fam.xi[d], axis=-1) for d in range(3)])

    def body(_, carry):  # w <- (M^-1/2 H M^-1/2) w / |w|, restricted to free nodes
        w, _lam = carry
        w = w / jnp.linalg.norm(w)
        hw = apply(w)
        return hw, jnp.vdot(w, hw)

    w = jax.random.normal(jax.random.PRNGKey(seed), model.x0.shape, model.x0.dtype) * model.free
    _, lam = jax.lax.fori_loop(0, iterations, body, (w, jnp.zeros((), w.dtype)))
    return jnp.sqrt(jnp.maximum(lam, 0.0))


def step_limits(model: Model, p: Params, with_indenter: bool, iterations: int = 150) -> StepLimits:
    om = omega_max(model, p, iterations)
    dt = float(p.dt)
    pmax = pen = ind_dt = None
    if with_indenter:
        rho, k = float(p.density), float(p.indenter_stiffness)
        q = 2.0 / dt  # q * q, not 4 / dt**2: a dt of 1e-170 or 1e300 gives inf or 0, not an exception
        pmax = max((q * q - om**2) * rho / (2.0 * k), 0.0)
        pen = expected_penetration(rho, k, float(np.linalg.norm(np.asarray(p.indenter_velocity))),
                                   float(p.indenter_radius))
        ind_dt = 2.0 / math.sqrt(om**2 + 2.0 * k * pen / rho)
    return StepLimits(silling_askari=silling_askari_dt(model, p), sharp=2.0 / om, omega_max=om,
                      indenter_penetration_max=pmax, indenter_penetration=pen, indenter_dt=ind_dt)


def expected_penetration(density: float, stiffness: float, speed: float, radius: float = 0.0) -> float:
    """How deep the indenter's penalty (energy k p^3 / 3 per volume) lets a node in at ``speed``:
    twice the depth at which it stops a free node, (3 rho v^2 / 2k)^(1/3), capped at the sphere's
    radius (0: a plane, no cap).  Twice, since the plate behind the node holds it: measured on the
    reduced plate at k = 1e22, 300 m/s, 7.0e-5 m against 3.3e-5 (benchmarks/stability_scan.py)."""
    if stiffness <= 0 or speed <= 0:
        return 0.0
    p = 2.0 * (1.5 * density * speed**2 / stiffness) ** (1.0 / 3.0)
    return min(p, radius) if radius > 0 else p


def energy_floor(model: Model, p: Params) -> float:
    """An energy far below anything physical in the scene: 1e-6 of what breaking one bond takes.
    Excess energy below it is round-off (a body at rest holds ~1e-28 J of it), not instability."""
    a = model.spacing
    v = float(jnp.max(model.volume))
    return 1e-6 * 0.5 * material.largest(p.micromodulus) * material.largest(p.s00) ** 2 * a * v * v


def suggested_dt(dt: float, sharp: float | None, indenter_dt: float | None = None) -> float:
    """The time step an unstable run's message suggests: half the step, at most half the sharp limit
    and 0.8 of what the indenter's penalty needs (`StepLimits.indenter_dt`).  0.9 of the sharp limit
    was not enough (benchmarks/stability_scan.py): Verlet's energy error at omega dt = 1.8 exceeds the
    small budget of a light impact, so a run started at 2x the limit was stopped again there; and at
    k = 1e22 half the sharp limit left the penalty at its own limit, energy 46 % off, unstopped."""
    out = 0.5 * dt if sharp is None else min(0.5 * dt, 0.5 * sharp)
    return out if indenter_dt is None else min(out, 0.8 * indenter_dt)


def check_energy(obs: dict, e0: float, step: int, dt: float, sharp: float | None, tolerance: float = 1.0,
                 floor: float = 0.0, indenter_dt: float | None = None) -> None:
    """Raise UnstableRunError if the state is not finite or the energy balance is violated:
    E - E0 - W > tolerance * (|E0| + |W|) + floor."""
    suggest = f"{suggested_dt(dt, sharp, indenter_dt):.3g}"
    if not bool(obs["finite"]):
        raise UnstableRunError(f"step {step}: positions or velocities are no longer finite (NaN/inf); "
                               f"the run is unstable: lower run.dt (try {suggest} s)")
    e = float(obs["total_energy"])
    w = float(obs["indenter_work"])
    budget = abs(e0) + abs(w)
    excess = e - e0 - w
    if excess > tolerance * budget + floor:
        raise UnstableRunError(
            f"step {step}: total energy {e:.4g} J exceeds the initial energy plus the indenter's work "
            f"({e0:.4g} + {w:.4g} J) by {excess:.3g} J: the integration is creating energy (runaway kinetic "
            f"energy {float(obs['kinetic_energy']):.4g} J). Lower run.dt (try {suggest} s)")
