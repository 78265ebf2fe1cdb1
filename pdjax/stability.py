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

# The indenter pushes a node while the node lies inside it; moving more than this many lattice spacings
# per step, it meets a node for fewer than 1 / FAST_FRACTION = 2 steps, so the penalty acts as a few
# kicks rather than a force the integrator follows, and the sphere can pass through a thin plate.
FAST_FRACTION = 0.5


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
    indenter_hold_stiffness: float | None = None  # a soft sphere (it would stop a node only beyond its radius): the stiffness that stops it at half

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
        if self.indenter_hold_stiffness is not None:
            out.append("the indenter is soft for its speed: its penalty would stop a free node only deeper than the "
                       "sphere's radius, so nodes can pass through it (and the energy guard may stop the run); "
                       f"indenter.stiffness = {self.indenter_hold_stiffness:.2g} stops them at half the radius")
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
    # is three gathers per iteration; autodiff of the energy (jvp of grad) needs a scatter and is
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
    pmax = pen = ind_dt = hold = None
    if with_indenter:
        rho, k = float(p.density), float(p.indenter_stiffness)
        q = 2.0 / dt  # q * q, not 4 / dt**2: a dt of 1e-170 or 1e300 gives inf or 0, not an exception
        pmax = max((q * q - om**2) * rho / (2.0 * k), 0.0)
        speed, radius = float(np.linalg.norm(np.asarray(p.indenter_velocity))), float(p.indenter_radius)
        pen = expected_penetration(rho, k, speed, radius)
        ind_dt = penalty_dt(k, om, rho, speed, radius)
        if radius > 0 and expected_penetration(rho, k, speed) > radius:
            hold = stiffness_to_hold(speed, rho, HOLD_FRACTION * radius)
    return StepLimits(silling_askari=silling_askari_dt(model, p), sharp=2.0 / om, omega_max=om,
                      indenter_penetration_max=pmax, indenter_penetration=pen, indenter_dt=ind_dt,
                      indenter_hold_stiffness=hold)


def expected_penetration(density: float, stiffness: float, speed: float, radius: float = 0.0) -> float:
    """How deep the indenter's penalty (energy k p^3 / 3 per volume) lets a node in at ``speed``:
    twice the depth at which it stops a free node, (3 rho v^2 / 2k)^(1/3), capped at the sphere's
    radius (0: a plane, no cap).  Twice, since the plate behind the node holds it: measured on the
    reduced plate at k = 1e22, 300 m/s, 7.0e-5 m against 3.3e-5
    (studies/stability-scan/stability_scan.py)."""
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
    is not enough (studies/stability-scan/stability_scan.py): Verlet's energy error at omega dt = 1.8
    exceeds the small budget of a light impact, so a run started at 2x the limit and rerun at 0.9 of
    it is stopped again; and at k = 1e22 half the sharp limit alone leaves the penalty at its own
    limit, energy 46 % off, unstopped."""
    out = 0.5 * dt if sharp is None else min(0.5 * dt, 0.5 * sharp)
    return out if indenter_dt is None else min(out, 0.8 * indenter_dt)


@dataclass(frozen=True)
class GuardContext:
    """What the guard's advice is worked out from: the step, the limits, the lattice spacing, the
    indenter's speed, radius (0: a plane) and stiffness, the density and the target's thickness."""

    dt: float
    limits: StepLimits | None
    spacing: float
    speed: float = 0.0
    radius: float = 0.0
    stiffness: float = 0.0
    density: float = 0.0
    thickness: float = 0.0


HOLD_FRACTION = 0.5  # of the sphere's radius (or the thickness): the depth a stiff enough indenter stops nodes at


def stiffness_to_hold(speed: float, density: float, depth: float) -> float:
    """The indenter stiffness whose expected penetration at ``speed`` is ``depth`` (the inverse of
    `expected_penetration`, uncapped)."""
    return 1.5 * density * speed**2 / (0.5 * depth) ** 3


def penalty_dt(stiffness: float, omega: float, density: float, speed: float, radius: float) -> float:
    """The step the bonds and the indenter's penalty need together at the expected penetration."""
    pen = expected_penetration(density, stiffness, speed, radius)
    return 2.0 / math.sqrt(omega**2 + 2.0 * stiffness * pen / density)


def stiffness_for_dt(dt: float, omega: float, density: float, speed: float, radius: float) -> float | None:
    """The largest indenter stiffness whose penalty keeps 0.8 of its step above ``dt`` (the margin
    `suggested_dt` keeps), or None when the bonds alone need a smaller step."""
    if 0.8 * 2.0 / omega <= dt:
        return None
    lo, hi = 0.0, 40.0  # log10 of the stiffness; penalty_dt falls as the stiffness grows
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if 0.8 * penalty_dt(10.0**mid, omega, density, speed, radius) > dt:
            lo = mid
        else:
            hi = mid
    return 10.0**lo


def diagnose(ctx: GuardContext, kinetic: float, excess: float, deepest: float) -> str:
    """The cause of a stopped run and its fix, as a sentence with the values to rerun with: the time
    step (above the bond network's limit), the indenter's stiffness (its penalty needs a smaller step),
    the speed (the indenter crosses too much of a spacing per step), or an indenter too soft for its
    speed (the energy appears not as runaway motion, and the sphere went deep: nodes pass through it,
    which the energy balance cannot follow).  ``deepest`` is the largest penetration seen (m)."""
    lim, dt = ctx.limits, ctx.dt
    sharp = lim.sharp if lim else None
    ind_dt = lim.indenter_dt if lim else None
    try_dt = suggested_dt(dt, sharp, ind_dt)
    hold = HOLD_FRACTION * min([d for d in (ctx.radius, ctx.thickness) if d > 0] or [math.inf])
    runaway = not kinetic < 0.5 * excess  # NaN or inf: runaway
    if sharp is not None and dt > sharp:
        return (f"Cause: the time step: run.dt = {dt:.3g} s is above the bond network's stable limit "
                f"{sharp:.3g} s (2/omega_max). Lower run.dt (try {try_dt:.3g} s)")
    if lim is not None and ctx.stiffness > 0 and runaway and (
            (ind_dt is not None and dt > 0.8 * ind_dt)
            or (lim.indenter_penetration_max is not None and deepest > lim.indenter_penetration_max)):
        k_ok = stiffness_for_dt(dt, lim.omega_max, ctx.density, ctx.speed, ctx.radius)
        softer = (f", or lower indenter.stiffness from {ctx.stiffness:.3g} to {k_ok:.2g} or less to keep this run.dt"
                  if k_ok is not None and k_ok < ctx.stiffness else "")
        return (f"Cause: the indenter's stiffness: at indenter.stiffness = {ctx.stiffness:.3g} its penalty needs "
                f"dt < {ind_dt:.3g} s where it pushes in (run.dt = {dt:.3g} s). Lower run.dt (try {try_dt:.3g} s)"
                + softer)
    crossing = ctx.speed * dt / ctx.spacing if ctx.spacing > 0 else 0.0
    if crossing > FAST_FRACTION:
        fast_dt = min(try_dt, FAST_FRACTION * ctx.spacing / ctx.speed)
        return (f"Cause: the speed: the indenter moves {crossing:.2g} lattice spacings per step, so nodes meet it "
                f"for under 2 steps. Lower run.dt (try {fast_dt:.3g} s), which keeps it at {FAST_FRACTION}")
    if not runaway and ctx.stiffness > 0 and ctx.speed > 0 and deepest > hold:
        k_hold = stiffness_to_hold(ctx.speed, ctx.density, hold)
        then = ""
        if lim is not None:
            need = penalty_dt(k_hold, lim.omega_max, ctx.density, ctx.speed, ctx.radius)
            if dt > 0.8 * need:
                then = f" and run.dt = {suggested_dt(dt, sharp, need):.3g} s"
        return (f"Cause: the indenter is too soft for its speed: it went {deepest:.3g} m into the target (more than "
                f"{hold:.3g} m, half its radius or the thickness) and nodes pass through it instead of being "
                f"pushed; the kinetic energy ({kinetic:.3g} J) is not running away, so this is not an unstable "
                f"step but energy the balance cannot follow. Rerun with indenter.stiffness = {k_hold:.2g}{then}, "
                "or keep this indenter with output.stability_check = false")
    return f"Lower run.dt (try {try_dt:.3g} s)"


def check_energy(obs: dict, e0: float, step: int, dt: float, sharp: float | None, tolerance: float = 1.0,
                 floor: float = 0.0, indenter_dt: float | None = None, context: GuardContext | None = None,
                 deepest: float = 0.0) -> None:
    """Raise UnstableRunError if the state is not finite or the energy balance is violated:
    E - E0 - W > tolerance * (|E0| + |W|) + floor.  With ``context`` the message names the cause
    and its fix (`diagnose`; ``deepest`` the largest penetration so far), else a time step to try."""
    advice = lambda ke, excess: (diagnose(context, ke, excess, deepest) if context is not None  # noqa: E731
                                 else f"Lower run.dt (try {suggested_dt(dt, sharp, indenter_dt):.3g} s)")
    if not bool(obs["finite"]):
        raise UnstableRunError(f"step {step}: positions or velocities are no longer finite (NaN/inf); "
                               f"the run is unstable. {advice(math.inf, math.inf)}")
    e = float(obs["total_energy"])
    w = float(obs["indenter_work"])
    budget = abs(e0) + abs(w)
    excess = e - e0 - w
    if excess > tolerance * budget + floor:
        ke = float(obs["kinetic_energy"])
        raise UnstableRunError(
            f"step {step}: total energy {e:.4g} J exceeds the initial energy plus the indenter's work "
            f"({e0:.4g} + {w:.4g} J) by {excess:.3g} J: the integration is creating energy (kinetic "
            f"energy {ke:.4g} J). {advice(ke, excess)}")
