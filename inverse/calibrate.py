"""Calibrate parameters of a differentiable impact simulation against measured metrics.

    fwd = pdjax.forward.make_forward(sim, steps=316, alpha=True, gradient="frozen")
    targets = [Target({"speed": v}, perforation_radius=r) for v, r in zip(speeds, radii)]
    res = calibrate(fwd, targets, {"s00": 0.0044, "alpha": 0.175})            # Levenberg-Marquardt
    res = calibrate(fwd, targets, {"s00": 0.0044, "alpha": 0.175}, optax.adam(0.05), max_iter=60)
    res.params, res.stderr, res.history

Every iteration evaluates all targets in one compiled call: the forward is vmapped over the targets'
overrides and differentiated with ``jax.jacfwd`` (``jacobian="forward"``, default: one tangent per
calibrated parameter, no checkpointing needed) or ``jax.jacrev`` (``"reverse"``, one backward pass
per residual through the checkpointed scan: better with many parameters and few residuals).

The loss is 0.5 * sum of squared weighted residuals (predicted - measured) / sigma; its gradient
J^T r goes to the optax optimiser together with the loss value, the Jacobian and the residuals
(`inverse.optimizers`).  The result is the best point seen.  Its uncertainty is the Gauss-Newton
covariance (J^T J)^-1 in the optimiser's coordinates, carried to the parameters by the transform's
derivative and inflated by chi^2 / (m - n) when that exceeds 1 (the residuals are larger than the
sigmas say).  With ``gradient="frozen"`` forwards the Jacobian is approximate, and so is the estimate.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.flatten_util import ravel_pytree

from inverse import transforms
from inverse.optimizers import fit_trend, levenberg_marquardt
from inverse.targets import Target, check_consistent, sigmas
from pdjax.forward import PARAMETERS, Forward


class CalibrationError(RuntimeError):
    """A calibration cannot go on (the forward blew up at its starting point, ...)."""


@dataclass
class Iteration:
    """One evaluation: parameters, loss, gradient norm (w.r.t. the optimiser's coordinates), the
    predictions per residual row, whether the point improved on the best so far, wall time (s; the
    first evaluation of each kind includes compiling it, which ``note`` says), where its Jacobian came
    from."""

    iteration: int
    params: dict[str, float]
    loss: float
    grad_norm: float
    predictions: list[float]
    improved: bool
    wall_s: float
    note: str = ""
    jacobian: str = "automatic differentiation"  # or "fitted" (the trend through the points seen, no derivative run)


@dataclass
class Result:
    """The best point (``params``, its ``loss`` and ``predictions``), 1-sigma ``stderr`` and
    ``covariance`` (in the order of ``names``), the ``history`` of every iteration, why it stopped
    (``reason``), ``converged``, total ``wall_s``; ``rows`` describes the residuals
    (target index, metric, measured, sigma)."""

    names: list[str]
    params: dict[str, float]
    stderr: dict[str, float]
    covariance: np.ndarray
    loss: float
    predictions: list[float]
    rows: list[tuple]
    history: list[Iteration]
    converged: bool
    reason: str
    wall_s: float
    targets: list[Target] = field(default_factory=list)
    settings: dict = field(default_factory=dict)

    @property
    def iterations(self) -> int:
        return len(self.history) - 1

    def to_dict(self) -> dict:
        return {"names": self.names, "params": self.params, "stderr": self.stderr,
                "covariance": np.asarray(self.covariance).tolist(), "loss": self.loss, "predictions": self.predictions,
                "rows": [{"target": i, "metric": m, "measured": v, "sigma": s} for i, m, v, s in self.rows],
                "targets": [{"label": t.describe(), "overrides": dict(t.overrides)} for t in self.targets],
                "converged": self.converged, "reason": self.reason, "iterations": self.iterations,
                "wall_s": self.wall_s, "settings": self.settings,
                "history": [vars(h) for h in self.history]}

    def save(self, path: str | Path) -> Path:
        """Write the result and its full history as JSON."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(self.to_dict(), indent=1, default=float))
        tmp.replace(path)  # a reader never sees half a file
        return path


class Evaluation(NamedTuple):
    """What `Objective.evaluate` returns: weighted ``residuals`` [m], their ``jacobian`` [m, n] w.r.t. the
    flattened optimiser coordinates (None when not asked for), ``predictions`` [m] (metres), the
    ``outcome`` batched over targets (the reference's when there is one), ``finite`` and ``overflow``
    over every run made (the reference's and the differentiated one's), and ``top_speed``, the largest
    node speed in any of them (m/s: a run that breaks every bond ends finite but absurdly fast)."""

    residuals: jnp.ndarray
    jacobian: jnp.ndarray | None
    predictions: jnp.ndarray
    outcome: Any
    finite: jnp.ndarray
    overflow: jnp.ndarray
    top_speed: jnp.ndarray


class Objective:
    """Weighted residuals of all targets and their Jacobian, in one compiled call.

    ``evaluate(z)`` -> `Evaluation`; ``evaluate(z, jacobian=False)`` runs only the model that gives the
    residuals (no tangents: 3-5x cheaper).  ``z`` is a dict in the optimiser's coordinates
    (`inverse.transforms`).

    With a ``reference`` forward (typically the sharp model, whose semantics match LAMMPS), the
    residuals and predictions are the reference's and only the Jacobian comes from ``forward`` (the
    smooth model): the fitted model is then the reference itself, and the smooth relaxation is the
    source of derivatives, not of the predictions."""

    def __init__(self, forward: Forward, targets: Sequence[Target], names: Sequence[str],
                 bounds: Mapping[str, transforms.Bounds], jacobian: str = "forward",
                 reference: Forward | None = None):
        if jacobian not in ("forward", "reverse"):
            raise ValueError(f"jacobian = {jacobian!r}: must be 'forward' (jax.jacfwd) or 'reverse' (jax.jacrev)")
        self.names, self.bounds, self.targets, self.mode = list(names), dict(bounds), list(targets), jacobian
        self.keys = check_consistent(self.targets, self.names)
        self.rows = sigmas(self.targets, float(forward.model.spacing))
        self.forward, self.reference = forward, reference
        if reference is not None and reference.model.n != forward.model.n:
            raise ValueError(f"reference has {reference.model.n} nodes and forward {forward.model.n}: they must "
                             "discretise the same scene")
        self._batch = {k: jnp.stack([jnp.asarray(t.overrides[k] if k in t.overrides else forward.value(k),
                                                 jnp.float64) for t in self.targets]) for k in self.keys}
        self._compile()

    def _compile(self):
        idx = jnp.asarray([i for i, *_ in self.rows])
        is_r = jnp.asarray([m == "perforation_radius" for _, m, _, _ in self.rows])
        meas = jnp.asarray([v for *_, v, _ in self.rows])
        sig = jnp.asarray([s for *_, s in self.rows])
        bounds, mode = self.bounds, self.mode

        def residuals(zflat, unravel, fwd, batch):
            theta = transforms.to_physical(unravel(zflat), bounds)
            out = fwd.map(batch, theta)  # every target in one vmapped run
            pred = jnp.where(is_r, out.perforation_radius[idx], out.back_face_deflection[idx])
            return (pred - meas) / sig, (pred, out)

        def top_speed(out):
            return jnp.max(jnp.sqrt(jnp.sum(out.v ** 2, axis=-2)))

        def evaluate(zflat, fwd, batch, unravel, ref, with_jacobian):
            runs = []
            J = None
            if with_jacobian:
                jac = jax.jacfwd if mode == "forward" else jax.jacrev
                J, (pred, out) = jac(lambda zf: residuals(zf, unravel, fwd, batch), has_aux=True)(zflat)
                runs.append(out)
            if ref is not None or not with_jacobian:
                _, (pred, out) = residuals(zflat, unravel, fwd if ref is None else ref, batch)
                runs.append(out)
            r = (pred - meas) / sig
            finite = jnp.all(jnp.stack([jnp.all(o.finite) for o in runs]))
            overflow = jnp.any(jnp.stack([jnp.any(o.overflow) for o in runs]))
            speed = jnp.max(jnp.stack([top_speed(o) for o in runs]))
            return Evaluation(r, J, pred, out, finite, overflow, speed)

        z0 = {n: jnp.zeros(()) for n in self.names}
        _, self._unravel = ravel_pytree(z0)
        self._evaluate = jax.jit(evaluate, static_argnums=(3, 5))

    def thetas(self, theta: Mapping[str, float]) -> list[dict]:
        """The full parameter sets of all targets at ``theta`` (for sizing the contact list)."""
        return [{**{k: float(v) for k, v in theta.items()}, **dict(t.overrides)} for t in self.targets]

    def evaluate(self, z: Mapping[str, Any], jacobian: bool = True) -> Evaluation:
        zflat, _ = ravel_pytree({n: jnp.asarray(z[n], jnp.float64) for n in self.names})
        return self._evaluate(zflat, self.forward, self._batch, self._unravel, self.reference, bool(jacobian))

    def resize(self, theta: Mapping[str, float], again: bool = False):
        """Reallocate the contact lists for the targets at ``theta`` (recompiles); a forward sized for
        them already is kept, unless ``again`` (its run overflowed all the same)."""
        self.forward = self.forward.sized_for(self.thetas(theta), again=again)
        if self.reference is not None:
            self.reference = self.reference.sized_for(self.thetas(theta), again=again)


def calibrate(forward: Forward, targets: Sequence[Target], init: Mapping[str, float],
              optimizer: optax.GradientTransformation | None = None, *, bounds: Mapping[str, tuple] | None = None,
              max_iter: int = 20, tol: float = 1e-3, loss_tol: float = 0.0, jacobian: str = "forward",
              jacobian_every: int = 1, roughness: float = 0.02,
              callback: Callable[[Iteration], None] | None = None, size_contact: bool = True,
              reference: Forward | None = None) -> Result:
    """Fit the parameters named in ``init`` (starting there) to ``targets``.

    optimizer: an optax transformation (default `levenberg_marquardt()`); bounds: {name: (lower,
    upper)} (defaults: s00 > 0, 0 < alpha < 1); stops after ``max_iter`` updates, when an improving
    step changes every parameter by less than ``tol`` relative to its value, or when the loss drops
    below ``loss_tol``; ``callback(iteration)`` is called after every evaluation (progress output);
    size_contact: size the forward's contact list for the targets at ``init`` first (and again
    whenever it overflows); reference: a forward (e.g. the sharp model) whose predictions define the
    residuals, ``forward`` then only giving the Jacobian (see `Objective`).

    jacobian_every: differentiate the forward at the start and at every ``jacobian_every``-th
    iteration after it (1: every iteration, each step from the derivative at its point; 0: only at the
    start).  In between an iteration runs only the residual model (3-5x cheaper), and the steps use a
    linear trend r ~ c + J dz fitted to every point evaluated so far, weighted by
    exp(-|dz|^2 / (2 (3 roughness)^2)) around the best point, with the last derivative as the prior of
    J (it weighs like one point at distance ``roughness``): `fit_trend`.  ``roughness`` is the scale in
    the optimiser's coordinates below which the objective is rough rather than smooth; the sharp radius
    changes by whole symmetric groups of lattice columns within 1 % of s00 (benchmarks/noise_floor.py),
    so a derivative or a secant over one short step measures that roughness, while a fit through
    several points follows the trend.  The steps then aim at the trend's least-squares point, accepted
    or rejected on the loss actually computed, and the covariance is the trend's.
    roughness = 0 keeps the last derivative unchanged between derivative runs."""
    if not init:
        raise ValueError("init is empty: name the parameters to calibrate with their starting values, "
                         "e.g. {'s00': 0.0044, 'alpha': 0.175}")
    bad = sorted(set(init) - set(PARAMETERS))
    if bad:
        raise KeyError(f"cannot calibrate '{bad[0]}': not a parameter of pdjax.forward; allowed: {', '.join(PARAMETERS)}")
    if not (isinstance(max_iter, int) and max_iter >= 0):
        raise ValueError(f"max_iter = {max_iter!r}: must be an integer >= 0")
    if not (tol >= 0 and loss_tol >= 0):
        raise ValueError(f"tol = {tol!r}, loss_tol = {loss_tol!r}: must be >= 0")
    if not (isinstance(jacobian_every, int) and jacobian_every >= 0):
        raise ValueError(f"jacobian_every = {jacobian_every!r}: must be an integer >= 0 (1: a Jacobian every "
                         "iteration, k: every k-th, 0: only at the start)")
    if not roughness >= 0:
        raise ValueError(f"roughness = {roughness!r}: must be >= 0 (optimiser coordinates; 0: no trend fit)")
    names = sorted(init)
    bnd = transforms.bounds_for(names, bounds)
    z = transforms.to_unconstrained(init, bnd)
    optimizer = levenberg_marquardt() if optimizer is None else optimizer
    opt = optax.with_extra_args_support(optimizer)
    t_start = time.perf_counter()
    obj = Objective(forward, targets, names, bnd, jacobian, reference)
    if size_contact:
        obj.resize(init)
    state = opt.init(z)
    update = jax.jit(opt.update)
    runaway = 100.0 * (_wave_speed(forward) + max(_speeds(forward, targets)))
    history: list[Iteration] = []
    best = None  # (loss, z, J, r, pred, r_model): J and r_model are the Jacobian and residuals the steps use there
    points: list[tuple[np.ndarray, np.ndarray]] = []  # (z, r) of every finite evaluation
    fitted = jacobian_every != 1 and roughness > 0
    prior = None
    compiled: set[bool] = set()
    reason, converged = f"iteration limit ({max_iter})", False
    prev_best_theta = None
    for it in range(max_iter + 1):
        t0 = time.perf_counter()
        theta = {n: float(v) for n, v in transforms.to_physical(z, bnd).items()}
        fresh = best is None or (jacobian_every > 0 and it % jacobian_every == 0)
        ev = obj.evaluate(z, jacobian=fresh)
        if size_contact and bool(ev.overflow):
            obj.resize(theta, again=True)
            ev = obj.evaluate(z, jacobian=fresh)
        notes = [] if fresh in compiled else ["wall time includes compilation"]
        compiled.add(fresh)
        r, pred, vmax = np.asarray(ev.residuals), np.asarray(ev.predictions), float(ev.top_speed)
        zflat = np.asarray(ravel_pytree(z)[0])
        J = np.asarray(ev.jacobian) if fresh else prior
        finite = bool(ev.finite) and np.all(np.isfinite(r)) and np.all(np.isfinite(J))
        finite = finite and vmax < runaway  # an instability that breaks every bond ends finite but absurd
        if bool(ev.overflow):
            raise CalibrationError(f"iteration {it}: the contact list overflowed at {theta}; "
                                   "call calibrate(..., size_contact=True)")
        if not finite:
            if best is None:
                raise CalibrationError(f"the simulation blew up at the starting point {theta} (NaN/inf, or nodes "
                                       f"at {vmax:.3g} m/s, over {runaway:.3g} = 100 x (wave speed + indenter "
                                       "speed)): reduce run.dt or the indenter stiffness, or start elsewhere")
            loss = math.inf
            notes.append(f"run blew up (node speed {vmax:.3g} m/s): step rejected")
            r, J = np.zeros_like(r), best[2]
        else:
            loss = 0.5 * float(r @ r)
            points.append((zflat, r))
            prior = J  # only a finite run's derivative becomes the trend's prior
        improved = best is None or loss < best[0]
        if improved:
            best = (loss, dict(z), J, r, pred, r)
        if fitted:  # the trend through every point seen near the best one, the derivative run as its prior
            zb = np.asarray(ravel_pytree(best[1])[0])
            dz = np.stack([p - zb for p, _ in points])
            w = np.exp(-0.5 * np.sum(dz ** 2, axis=1) / (3.0 * roughness) ** 2)
            c, Jf = fit_trend(dz, np.stack([q for _, q in points]), w, prior, roughness ** 2)
            best = (best[0], best[1], Jf, best[3], best[4], c)
            J = Jf
            notes.append(f"trend through {int(np.sum(w > 0.01))} of {len(points)} points")
        g = J.T @ r
        h = Iteration(iteration=it, params=theta, loss=loss, grad_norm=float(np.linalg.norm(g)),
                      predictions=[float(p) for p in pred], improved=bool(improved),
                      wall_s=time.perf_counter() - t0, note="; ".join(notes),
                      jacobian="automatic differentiation" if fresh else "fitted")
        history.append(h)
        if callback is not None:
            callback(h)
        if loss <= loss_tol:
            reason, converged = f"loss {loss:.3g} <= loss_tol {loss_tol:g}", True
            break
        if improved and prev_best_theta is not None:
            change = max(abs(theta[n] - prev_best_theta[n]) / max(abs(prev_best_theta[n]), 1e-300) for n in names)
            if change < tol:
                reason, converged = f"relative parameter change {change:.2g} < tol {tol:g}", True
                break
        if improved:
            prev_best_theta = theta
        if it == max_iter:
            break
        grads = obj._unravel(jnp.asarray(g))
        rr = best[5] if improved else r  # with a fitted trend: its value at the (new) best point
        upd, state = update(grads, state, z, value=jnp.asarray(loss), jacobian=jnp.asarray(J), residuals=jnp.asarray(rr),
                            best_jacobian=jnp.asarray(best[2]), best_residuals=jnp.asarray(best[5]))
        z = optax.apply_updates(z, upd)
    loss, zb, J, r, pred, _ = best
    theta = {n: float(v) for n, v in transforms.to_physical(zb, bnd).items()}
    cov = _covariance(J, r, zb, bnd, names)
    stderr = {n: float(math.sqrt(cov[i, i])) if np.isfinite(cov[i, i]) and cov[i, i] >= 0 else math.inf
              for i, n in enumerate(names)}
    return Result(names=names, params=theta, stderr=stderr, covariance=cov, loss=loss,
                  predictions=[float(p) for p in pred], rows=obj.rows, history=history, converged=converged,
                  reason=reason, wall_s=time.perf_counter() - t_start, targets=list(targets),
                  settings={"steps": obj.forward.steps,
                            "residual_steps": (obj.forward if obj.reference is None else obj.reference).steps,
                            "damage": obj.forward.config.damage,
                            "residuals": "smooth" if reference is None else reference.config.damage,
                            "gradient": obj.forward.config.damage_gradient, "jacobian": jacobian,
                            "jacobian_every": jacobian_every, "roughness": roughness,
                            "covariance_jacobian": "fitted trend" if fitted else "automatic differentiation",
                            "width": float(obj.forward.params.damage_width),
                            "bounds": {n: list(b) for n, b in bnd.items()}})


def _wave_speed(fwd: Forward) -> float:
    """sqrt(K / rho) with K = c pi delta^4 / 18 (the PMB bulk modulus), m/s."""
    c = float(np.max(np.asarray(fwd.params.micromodulus)))
    return math.sqrt(c * math.pi * fwd.model.horizon**4 / 18.0 / float(np.min(np.asarray(fwd.params.density))))


def _speeds(fwd: Forward, targets: Sequence[Target]) -> list[float]:
    scene = float(np.linalg.norm(np.asarray(fwd.params.indenter_velocity)))
    return [abs(float(t.overrides.get("speed", scene))) for t in targets] or [scene]


def _covariance(J, r, z, bnd, names) -> np.ndarray:
    m, n = J.shape
    jtj = J.T @ J
    try:
        cz = np.linalg.inv(jtj) if np.linalg.cond(jtj) < 1e14 else np.full((n, n), np.inf)
    except np.linalg.LinAlgError:
        cz = np.full((n, n), np.inf)
    if m > n:
        cz = cz * max(1.0, float(r @ r) / (m - n))
    d = transforms.jacobian_diag(z, bnd)
    D = np.diag([float(d[k]) for k in names])
    return D @ cz @ D
