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

With ``impact_points=K`` each target runs at K sphere centres at sub-lattice offsets
(`pdjax.impact_points`) in the same call, and its prediction is their mean (`Objective`).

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
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.flatten_util import ravel_pytree

from inverse import transforms
from inverse.optimizers import fit_trend, levenberg_marquardt, local_trends
from inverse.targets import METRICS, PRIOR_METRICS, SERIES, SIGMA_FIELD, Target, check_consistent, history_bounds, \
    last_history_step, sigmas
from inverse.targets import thetas as target_thetas
from inverse.uncertainty import UNCERTAINTIES, ensemble_covariance, misfit_scale, posterior_map, probe_long_axis, \
    wider
from pdjax.forward import PARAMETERS, Forward


class CalibrationError(RuntimeError):
    """A calibration cannot go on (the forward blew up at its starting point, ...)."""


@dataclass
class Iteration:
    """One evaluation: parameters, loss, gradient norm (w.r.t. the optimiser's coordinates), the
    predictions per residual row, whether the point improved on the best so far, wall time (s; the
    first evaluation of each kind includes compiling it, which ``note`` says), where its Jacobian came
    from, and the best point after it (``best_params``: with a fitted trend the best-ranked point, which
    a later evaluation can move to an earlier point)."""

    iteration: int
    params: dict[str, float]
    loss: float
    grad_norm: float
    predictions: list[float]
    improved: bool
    wall_s: float
    note: str = ""
    jacobian: str = "automatic differentiation"  # or "fitted" (the trend through the points seen, no derivative
    # run), "probe" or "map" (`calibrate`'s uncertainty probes or map, reported to the callback only)
    best_params: dict[str, float] = field(default_factory=dict)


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
        import os
        import tempfile

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        # a fresh name beside it (never a file of the user's), moved over it: a reader never sees half a file
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "w") as fh:
                fh.write(json.dumps(self.to_dict(), indent=1, default=float))
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return path


class Evaluation(NamedTuple):
    """What `Objective.evaluate` returns: weighted ``residuals`` [m], their ``jacobian`` [m, n] w.r.t. the
    flattened optimiser coordinates (None when not asked for), ``predictions`` [m] (metres: the mean over
    the impact points), ``members`` [m, K] (each impact point's prediction), the ``outcome`` batched over
    targets and impact points (the reference's when there is one), ``finite`` and ``overflow`` over every
    run made (the reference's and the differentiated one's), and ``top_speed``, the largest node speed in
    any of them (m/s: a run that breaks every bond ends finite but absurdly fast)."""

    residuals: jnp.ndarray
    jacobian: jnp.ndarray | None
    predictions: jnp.ndarray
    members: jnp.ndarray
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
    source of derivatives, not of the predictions.

    impact_points: "scene" (each target runs once, at the scene's indenter centre) or K, an ensemble of
    K sphere centres at the sub-lattice offsets of `pdjax.impact_points`; each target's prediction is
    then the mean over them, all K x targets in one batched call.  The Jacobian is the smooth model's
    at the first impact point of each target when a reference gives the residuals (the members differ
    in where the sphere hits within one lattice cell, which moves the rough part of the radius, not
    its trend; K times cheaper), and the derivative of the mean itself when ``forward`` gives them.
    ``model_sigma`` [m] (0 until `set_model_scatter`) is the standard error of the ensemble mean,
    added in quadrature to each row's measurement sigma."""

    def __init__(self, forward: Forward, targets: Sequence[Target], names: Sequence[str],
                 bounds: Mapping[str, transforms.Bounds], jacobian: str = "forward",
                 reference: Forward | None = None, impact_points: int | str = "scene"):
        if jacobian not in ("forward", "reverse"):
            raise ValueError(f"jacobian = {jacobian!r}: must be 'forward' (jax.jacfwd) or 'reverse' (jax.jacrev)")
        self.names, self.bounds, self.targets, self.mode = list(names), dict(bounds), list(targets), jacobian
        self.keys = check_consistent(self.targets, self.names)
        self.rows = sigmas(self.targets, float(forward.model.spacing), int(forward.model.n))
        self.forward, self.reference = forward, reference
        if reference is not None and reference.model.n != forward.model.n:
            raise ValueError(f"reference has {reference.model.n} nodes and forward {forward.model.n}: they must "
                             "discretise the same scene")
        last = last_history_step(self.targets)
        for model, what in ((forward, "forward"), (reference, "reference")):
            if model is not None and model.steps < last:
                raise ValueError(f"an energy history reaches step {last} (history_steps), past the {what}'s "
                                 f"{model.steps} steps: build it with steps >= {last} (a calibration file's "
                                 "`steps` and `residual_steps`), or give the history up to that step")
        self.centers = _impact_centers(forward, impact_points, self.names, self.keys)
        self.k = 1 if self.centers is None else len(self.centers)
        self.resolution = np.asarray([s for *_, s in self.rows])  # the measurement sigmas, given or default
        self.given = np.asarray([getattr(self.targets[i], SIGMA_FIELD[m]) is not None for i, m, _, _ in self.rows])
        # rows whose smooth slope may be the trend's prior: all for smooth residuals, else PRIOR_METRICS
        self.prior_rows = np.asarray([reference is None or m in PRIOR_METRICS for _, m, _, _ in self.rows])
        self.sigma = self.resolution.copy()
        self.model_sigma = np.zeros(len(self.rows))
        self.scatter_fixed = False  # True: a fit keeps the sigmas set before (`inverse.search`'s later basins)
        values = {k: [t.overrides[k] if k in t.overrides else forward.value(k) for t in self.targets]
                  for k in self.keys}
        self._members = self._batch_of(values, self.centers)
        self._first_point = self._batch_of(values, None if self.centers is None else self.centers[:1])
        self._first = self._members if reference is None else self._first_point
        self._compile()

    def _batch_of(self, values, centers):
        """The batch of runs, target by target and within a target impact point by impact point."""
        k = 1 if centers is None else len(centers)
        batch = {key: jnp.repeat(jnp.stack([jnp.asarray(v, jnp.float64) for v in vs]), k, axis=0)
                 for key, vs in values.items()}
        if centers is not None:
            batch["indenter_center"] = jnp.tile(jnp.asarray(centers, jnp.float64), (len(self.targets), 1))
        return batch

    def _compile(self):
        scalar = [(i, m) for i, m, _, _ in self.rows if m not in SERIES]  # the history's rows come last
        idx = jnp.asarray([i for i, _ in scalar], jnp.int32)
        used = sorted({m for _, m in scalar}, key=METRICS.index)  # only these are gathered
        which = jnp.asarray([used.index(m) for _, m in scalar], jnp.int32)
        hist_idx = jnp.asarray([i for i, m, _, _ in self.rows if m in SERIES], jnp.int32)
        windows = history_bounds(self.targets)  # (step before, step after) per history row
        lo = jnp.asarray([a for a, _ in windows], jnp.int32)
        hi = jnp.asarray([b for _, b in windows], jnp.int32)
        meas = jnp.asarray([v for *_, v, _ in self.rows])
        bounds, mode, n_targets = self.bounds, self.mode, len(self.targets)

        def predictions(out, steps):
            """[rows] predictions and [rows, K] members from one parameter set's runs (targets x K)."""
            members = []
            if used:
                per_target = jnp.stack([getattr(out, m).reshape(n_targets, -1) for m in used])  # [metrics, targets, K]
                members.append(per_target[which, idx])  # [rows, impact points]
            if windows:  # the work in each window: W(after) - W(before), with W(0) = 0
                w = out.energy_history.reshape(n_targets, -1, steps)
                w = jnp.concatenate([jnp.zeros_like(w[..., :1]), w], axis=-1)  # [targets, K, 1 + steps]: by step
                members.append(w[hist_idx, :, hi] - w[hist_idx, :, lo])
            members = jnp.concatenate(members)
            return jnp.mean(members, axis=1), members

        def errors(zflat, unravel, fwd, batch):
            theta = transforms.to_physical(unravel(zflat), bounds)
            out = fwd.map(batch, theta)  # every target and impact point in one batched run
            pred, members = predictions(out, fwd.steps)
            return pred - meas, (pred, members, out)

        def many(zs, unravel, fwd, batch):  # P parameter sets, every run of all of them in one batched call
            theta = jax.vmap(lambda zf: transforms.to_physical(unravel(zf), bounds))(zs)
            p, runs = zs.shape[0], next(iter(batch.values())).shape[0]
            big = {k: jnp.tile(v, (p,) + (1,) * (v.ndim - 1)) for k, v in batch.items()}
            big.update({n: jnp.repeat(jnp.asarray(theta[n]), runs, axis=0) for n in theta})
            out = jax.tree.map(lambda x: x.reshape((p, runs) + x.shape[1:]), fwd.map(big))
            pred, members = jax.vmap(lambda o: predictions(o, fwd.steps))(out)
            ok = jnp.all(out.finite.reshape(p, -1), axis=1) & ~jnp.any(out.overflow.reshape(p, -1), axis=1)
            return pred - meas, members, ok

        def top_speed(out):
            return jnp.max(jnp.sqrt(jnp.sum(out.v ** 2, axis=-2)))

        def evaluate(zflat, fwd, first, members_batch, unravel, ref, with_jacobian):
            runs = []
            J = None
            if with_jacobian:
                jac = jax.jacfwd if mode == "forward" else jax.jacrev
                J, (pred, members, out) = jac(lambda zf: errors(zf, unravel, fwd, first), has_aux=True)(zflat)
                runs.append(out)
            if ref is not None or not with_jacobian:
                _, (pred, members, out) = errors(zflat, unravel, fwd if ref is None else ref, members_batch)
                runs.append(out)
            finite = jnp.all(jnp.stack([jnp.all(o.finite) for o in runs]))
            overflow = jnp.any(jnp.stack([jnp.any(o.overflow) for o in runs]))
            speed = jnp.max(jnp.stack([top_speed(o) for o in runs]))
            return Evaluation(pred - meas, J, pred, members, out, finite, overflow, speed)

        z0 = {n: jnp.zeros(()) for n in self.names}
        _, self._unravel = ravel_pytree(z0)
        self._evaluate = jax.jit(evaluate, static_argnums=(4, 6))
        self._many = jax.jit(many, static_argnums=(1,))

    @property
    def sigmas(self) -> np.ndarray:
        """[m] the sigma of each row: measurement and ensemble standard error in quadrature (m)."""
        return np.sqrt(self.sigma ** 2 + self.model_sigma ** 2)

    def set_model_scatter(self, members) -> np.ndarray:
        """Set ``model_sigma`` from the members' predictions [m, K] (`Evaluation.members`): the standard
        error of a K-member mean, s / sqrt(K), with s^2 the members' variance pooled over the targets
        (per metric: K - 1 degrees of freedom per target are few, the scatter is alike across them), an
        energy history's row by row (its windows' scatter is not alike).
        One impact point has no spread to measure: 0.

        A row whose target gave no sigma takes the same standard error as its measurement sigma (at
        least the lattice-column default): a measured hole is one realisation of where the projectile
        hit the material, as uncertain as the model's own K-member estimate of it, and a twin's targets
        (a mean over other impact points) are exactly that."""
        members = np.asarray(members, np.float64)
        se = np.zeros(len(self.rows))
        if self.k > 1:
            for metric in {m for _, m, _, _ in self.rows}:
                rows = [i for i, (_, m, _, _) in enumerate(self.rows) if m == metric]
                var = np.var(members[rows], axis=1, ddof=1)
                # a history's windows differ in scatter by 1000x (elastic loading against breaking): row by row
                se[rows] = np.sqrt((var if metric in SERIES else np.mean(var)) / self.k)
        self.model_sigma = se
        self.sigma = np.where(self.given, self.resolution, np.maximum(self.resolution, se))
        return se

    def thetas(self, theta: Mapping[str, float], members: bool = False) -> list[dict]:
        """The full parameter sets of the runs at ``theta`` (for sizing the contact list): the first
        impact point of each target, or with ``members`` all of them."""
        centers = self.centers if members or self.centers is None else self.centers[:1]
        return target_thetas(theta, self.targets, centers)

    def evaluate(self, z: Mapping[str, Any], jacobian: bool = True) -> Evaluation:
        zflat, _ = ravel_pytree({n: jnp.asarray(z[n], jnp.float64) for n in self.names})
        ev = self._evaluate(zflat, self.forward, self._first, self._members, self._unravel, self.reference,
                            bool(jacobian))
        sig = jnp.asarray(self.sigmas)  # weighted outside the compiled call: set_model_scatter recompiles nothing
        return ev._replace(residuals=ev.residuals / sig,
                           jacobian=None if ev.jacobian is None else ev.jacobian / sig[:, None])

    def evaluate_many(self, zs: Sequence[Mapping[str, Any]], members: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """The weighted residuals [P, m] at P points (optimiser coordinates) and whether each point's runs
        stayed finite [P], from the residual model (the reference's, or the forward's), all P x targets
        runs in one batched call: each target at its first impact point, or with ``members`` at all K
        (`Evaluation.residuals` of the same point with K = 1 gives the same values)."""
        zs = jnp.stack([ravel_pytree({n: jnp.asarray(z[n], jnp.float64) for n in self.names})[0] for z in zs])
        model = self.forward if self.reference is None else self.reference
        batch = self._members if members else self._first_point
        d, _, ok = self._many(zs, self._unravel, model, batch)
        return np.asarray(d) / self.sigmas, np.asarray(ok)

    def resize(self, theta: Mapping[str, float], again: bool = False):
        """Reallocate the contact lists for the targets at ``theta`` (recompiles); a forward sized for
        them already is kept, unless ``again`` (its run overflowed all the same: then sized for every
        impact point, not only each target's first)."""
        self.forward = self.forward.sized_for(self.thetas(theta, members=again and self.reference is None),
                                              again=again)
        if self.reference is not None:
            self.reference = self.reference.sized_for(self.thetas(theta, members=again), again=again)


def _impact_centers(forward: Forward, impact_points, names, keys):
    """None for the scene's own impact point, else the [K, 3] centres of the ensemble."""
    if impact_points is None or impact_points == "scene":
        return None
    if isinstance(impact_points, bool) or not isinstance(impact_points, int) or impact_points < 1:
        raise ValueError(f"impact_points = {impact_points!r}: must be 'scene' (the scene's indenter centre) or a "
                         "positive integer (that many impact points at sub-lattice offsets)")
    if not (forward.config.indenter and forward.config.indenter_shape == "sphere"):
        raise ValueError(f"impact_points = {impact_points}: needs a sphere indenter, and this scene has none; use "
                         "impact_points = 'scene'")
    if "indenter_center" in names or "indenter_center" in keys:
        raise ValueError(f"impact_points = {impact_points} sets the indenter centre, which is also calibrated or set "
                         "per target; use impact_points = 'scene'")
    return forward.impact_centers(impact_points)


def calibrate(forward: Forward, targets: Sequence[Target], init: Mapping[str, float],
              optimizer: optax.GradientTransformation | None = None, *, bounds: Mapping[str, tuple] | None = None,
              max_iter: int = 20, tol: float = 1e-3, loss_tol: float = 0.0, jacobian: str = "forward",
              jacobian_every: int = 1, roughness: float = 0.02, rank: str = "auto",
              callback: Callable[[Iteration], None] | None = None, size_contact: bool = True,
              reference: Forward | None = None, impact_points: int | str = "scene",
              uncertainty: str = "auto", objective: Objective | None = None, map_below: float = math.inf) -> Result:
    """Fit the parameters named in ``init`` (starting there) to ``targets``.

    optimizer: an optax transformation (default `levenberg_marquardt()`); bounds: {name: (lower,
    upper)} (defaults: s00 > 0, 0 < alpha < 1); stops after ``max_iter`` updates, when an improving
    step changes every parameter by less than ``tol`` relative to its value (with a fitted trend ranking
    the points, only where the trend's chi^2 is inside its 95 % range, or after STALL such steps in a
    row: stalled), or when the loss drops below ``loss_tol``; ``callback(iteration)`` after every evaluation;
    size_contact: size the forward's contact list for the targets at ``init`` first (and again
    whenever it overflows); reference: a forward (e.g. the sharp model) whose predictions define the
    residuals, ``forward`` then only giving the Jacobian (see `Objective`); impact_points: "scene" or K,
    the model's prediction being the mean over K impact points at sub-lattice offsets (`Objective`):
    the standard error of that mean, measured at the start from the members' spread, joins each
    row's sigma in quadrature, so it weights the residuals and widens the uncertainty.
    jacobian_every: differentiate the forward at the start and at every ``jacobian_every``-th
    iteration after it (1: every iteration, each step from the derivative at its point; 0: only at the
    start).  In between an iteration runs only the residual model (3-5x cheaper), and the steps use a
    linear trend r ~ c + J dz fitted to every point evaluated so far, weighted by
    exp(-|dz|^2 / (2 (3 roughness)^2)) around the best point, with the last derivative as the prior of
    J (it weighs like one point at distance ``roughness``): `fit_trend`.  ``roughness`` is the scale in
    the optimiser's coordinates below which the objective is rough rather than smooth; the sharp radius
    changes by whole symmetric groups of lattice columns within 1 % of s00 (studies/noise-floor/noise_floor.py),
    so a derivative or a secant over one short step measures that roughness, while a fit through
    several points follows the trend.  With ``rank="trend"`` (``"auto"``, default: when the model is
    the mean over an impact-point ensemble) the points are ranked by the trend's loss, 0.5 |c|^2 with c
    the trend's residuals at the point (`local_trends`: one fit centred on each point), not by the loss
    computed there, so a lucky point (a jump of the radius in its favour) does not hold the fit; each
    new point revises the ranking.  The steps aim from the best-ranked point at the trend's
    least-squares point, and the fit converges once that point is reached where the trend fits
    (`_stop_reason`).  The result is the best-ranked point, its covariance the trend's there, its ``loss`` the loss
    computed there and ``settings["trend_loss"]`` the trend's.  ``rank="loss"`` (``"auto"`` with the
    scene's own impact point) ranks by the loss computed, as for a target measured at the very impact
    point the model runs (a centred LAMMPS run): the model then repeats the target's own lattice
    realisation, its jumps are not noise, and an exact zero of the loss is the answer.
    roughness = 0 keeps the last derivative unchanged between derivative runs and ranks by the loss.
    uncertainty: "linear" (the Gauss-Newton covariance above), "probe" (checked along its long axis),
    "map" (widened to the loss mapped around the estimate) or "auto" (default: "map" where a trend is
    fitted, else "linear"); `_uncertainty` says how each works, ``settings["uncertainty"]`` what it found.
    objective: an `Objective` of the same parameters and bounds built before (by `inverse.search`), whose
    compiled programs are then reused.  map_below: map only a fit whose loss ends at or below it, else
    ``settings["uncertainty"]["deferred"]`` says so, for `map_uncertainty` (`inverse.search` maps only
    the basins it reports)."""
    _check_arguments(init, max_iter, tol, loss_tol, jacobian_every, rank, uncertainty, roughness)
    names = sorted(init)
    bnd = transforms.bounds_for(names, bounds)
    z = transforms.to_unconstrained(init, bnd)
    opt = optax.with_extra_args_support(levenberg_marquardt() if optimizer is None else optimizer)
    t_start = time.perf_counter()
    obj = _objective_for(objective, forward, targets, names, bnd, jacobian, reference, impact_points)
    if size_contact:
        obj.resize(init)
    runaway = 100.0 * (_wave_speed(forward) + max(_speeds(forward, targets)))
    fitted = jacobian_every != 1 and roughness > 0
    by_trend = fitted and (rank == "trend" or (rank == "auto" and obj.k > 1))
    walk = _walk(obj, opt, z, bnd, names, max_iter=max_iter, tol=tol, loss_tol=loss_tol,
          jacobian_every=jacobian_every, roughness=roughness, fitted=fitted, by_trend=by_trend,
          size_contact=size_contact, runaway=runaway, callback=callback)
    best, prior = walk.best, walk.prior
    loss, zb, _, _, pred, _ = best
    theta = {n: float(v) for n, v in transforms.to_physical(zb, bnd).items()}
    rule = uncertainty if uncertainty != "auto" else "map" if fitted else "linear"  # fitted: a rough loss
    cov, probed = _uncertainty(obj, walk.points, best, by_trend, roughness, rule, bnd, names, size_contact,
                               callback, theta, map_below)
    settings = dict(_settings(obj, reference, jacobian, jacobian_every, roughness, bnd), uncertainty=probed,
                    rank="trend" if by_trend else "loss", trend_loss=walk.trend_loss,
                    jacobian_prior=None if prior is None else np.asarray(prior).tolist(),
                    covariance_jacobian="fitted trend" if fitted else "automatic differentiation",
                    impact_points=_ensemble_settings(obj, walk.members))
    return Result(names=names, params=theta, stderr=_stderr(cov, names), covariance=cov, loss=loss,
                  predictions=[float(p) for p in pred],
                  rows=[(i, m, v, float(sg)) for (i, m, v, _), sg in zip(obj.rows, obj.sigmas)],
                  history=walk.history, converged=walk.converged,
                  reason=walk.reason, wall_s=time.perf_counter() - t_start, targets=list(targets), settings=settings)


def map_uncertainty(result: Result, objective: Objective, callback: Callable[[Iteration], None] | None = None) -> Result:
    """``result`` (a fit through ``objective`` whose map `calibrate` deferred, ``map_below``) with its
    covariance mapped as ``uncertainty = "map"`` would have at its end: the same point, loss and
    linearised covariance, so the same map.  Any other result is returned as it is."""
    unc = result.settings.get("uncertainty", {})
    if "deferred" not in unc:
        return result
    names = result.names
    bnd = transforms.bounds_for(names, {n: tuple(b) for n, b in result.settings["bounds"].items()})
    zb = transforms.to_unconstrained(result.params, bnd)
    mapped = map_covariance(objective, zb, np.asarray(result.covariance), result.loss, bnd, names, callback,
                            result.params)
    cov = mapped.pop("covariance")
    kept = {k: unc[k] for k in ("linear_stderr", "ensemble") if k in unc}
    settings = dict(result.settings, uncertainty=dict(mapped, **kept))
    return replace(result, covariance=cov, stderr=_stderr(cov, names), settings=settings,
                   wall_s=result.wall_s + mapped["wall_s"])


class BestPoint(NamedTuple):
    """The best point of a walk: its loss computed, its optimiser coordinates ``z`` (a dict), the slope
    ``jacobian`` and the ``model_residuals`` the steps use there (the derivative run's or a fitted
    trend's), its computed ``residuals`` and ``predictions``."""

    loss: float
    z: dict
    jacobian: np.ndarray
    residuals: np.ndarray
    predictions: np.ndarray
    model_residuals: np.ndarray


class Point(NamedTuple):
    """A finite evaluation of a walk: ``flat`` (z as one vector), its residuals, z, predictions, the
    ensemble members' predictions and the loss."""

    flat: np.ndarray
    residuals: np.ndarray
    z: dict
    predictions: np.ndarray
    members: np.ndarray
    loss: float


@dataclass
class _Walk:
    """A local fit's walk so far (`_walk`)."""
    reason: str  # why it stopped
    converged: bool = False
    best: BestPoint | None = None
    points: list = field(default_factory=list)  # a Point per finite evaluation
    prior: np.ndarray | None = None  # the last finite derivative run's Jacobian: the trend's prior
    history: list = field(default_factory=list)  # an Iteration per evaluation
    trend_loss: float = math.nan  # the trend's loss at the best point (trend ranking)
    members: np.ndarray | None = None  # the best point's ensemble members


def _walk(obj: Objective, opt, z, bnd, names, *, max_iter, tol, loss_tol, jacobian_every, roughness, fitted,
          by_trend, size_contact, runaway, callback) -> _Walk:
    """The iterations of `calibrate`: evaluate, rank the points, report, stop or step."""
    walk = _Walk(reason=f"iteration limit ({max_iter})")
    state, update = opt.init(z), jax.jit(opt.update)
    compiled: set[bool] = set()
    prev_best_theta, small = None, 0  # small: improving steps in a row under tol
    for it in range(max_iter + 1):
        t0 = time.perf_counter()
        theta = {n: float(v) for n, v in transforms.to_physical(z, bnd).items()}
        fresh = walk.best is None or (jacobian_every > 0 and it % jacobian_every == 0)
        ev = _evaluate(obj, z, theta, it, fresh, size_contact)
        notes = [] if fresh in compiled else ["wall time includes compilation"]
        compiled.add(fresh)
        r, J, loss, finite = _take(walk, ev, z, fresh, runaway, theta, notes, obj.prior_rows if fitted else None)
        ranked = None
        if by_trend:  # rank every point seen by the trend through its neighbours, the derivative run as prior
            ranked = _rank_by_trend(walk.points, walk.prior, roughness, finite, len(names))
            improved, walk.best, walk.members, walk.trend_loss = (ranked.improved, ranked.best, ranked.members,
                                                                  ranked.trend_loss)
            J = ranked.newest_jacobian if finite else J
            notes.append(ranked.note)
        else:
            improved = walk.best is None or loss < walk.best.loss
            if improved:
                walk.best = BestPoint(loss, dict(z), J, r, np.asarray(ev.predictions), r)
                walk.members = np.asarray(ev.members)
        if fitted and not by_trend:  # the trend through every point seen near the best one, for the steps
            walk.best, note = _trend_at_best(walk.best, walk.points, walk.prior, roughness)
            J = walk.best.jacobian
            notes.append(note)
        best, g = walk.best, J.T @ r
        h = Iteration(iteration=it, params=theta, loss=loss, grad_norm=float(np.linalg.norm(g)),
                      predictions=[float(p) for p in np.asarray(ev.predictions)], improved=bool(improved),
                      wall_s=time.perf_counter() - t0, note="; ".join(notes),
                      jacobian="automatic differentiation" if fresh else "fitted",
                      best_params={n: float(v) for n, v in transforms.to_physical(best.z, bnd).items()})
        walk.history.append(h)
        if callback is not None:
            callback(h)
        change = None
        if improved and prev_best_theta is not None:
            change = max(abs(theta[n] - prev_best_theta[n]) / max(abs(prev_best_theta[n]), 1e-300) for n in names)
            small = small + 1 if change < tol else 0
        stop = _stop_reason(loss, loss_tol, change, tol, ranked, len(names), small)
        if stop is not None:
            walk.reason, walk.converged = stop, not stop.startswith("stalled")  # stalled at a misfit: not a minimum
            return walk
        if improved:
            prev_best_theta = theta
        if it == max_iter:
            return walk
        rr = best.model_residuals if improved else r  # with a fitted trend: its value at the (new) best point
        extra = {"best_params": best.z} if by_trend else {}
        upd, state = update(obj._unravel(jnp.asarray(g)), state, z,
                            value=jnp.asarray(ranked.value if by_trend and finite else loss),
                            jacobian=jnp.asarray(J), residuals=jnp.asarray(rr),
                            best_jacobian=jnp.asarray(best.jacobian),
                            best_residuals=jnp.asarray(best.model_residuals), **extra)
        z = optax.apply_updates(z, upd)


def _take(walk: _Walk, ev: Evaluation, z, fresh: bool, runaway: float, theta, notes: list,
          prior_rows: np.ndarray | None = None) -> tuple:
    """(residuals, Jacobian, loss, finite) of one evaluation; a finite one joins ``walk.points`` and its
    derivative becomes the prior, with the rows not in ``prior_rows`` (`Objective.prior_rows`, given
    where a trend is fitted) set to 0: the trend then learns their slopes from the points alone.  A run
    that blew up (NaN, inf, or nodes faster than ``runaway``) is rejected, or stops the fit where it is
    the first."""
    r, vmax = np.asarray(ev.residuals), float(ev.top_speed)
    J = np.asarray(ev.jacobian) if fresh else walk.prior
    if fresh and prior_rows is not None:
        J = J * prior_rows[:, None]
    finite = bool(ev.finite) and np.all(np.isfinite(r)) and np.all(np.isfinite(J))
    finite = finite and vmax < runaway  # an instability that breaks every bond ends finite but absurd
    if not finite:
        if walk.best is None:
            raise CalibrationError(f"the simulation blew up at the starting point {theta} (NaN/inf, or nodes "
                                   f"at {vmax:.3g} m/s, over {runaway:.3g} = 100 x (wave speed + indenter "
                                   "speed)): reduce run.dt or the indenter stiffness, or start elsewhere")
        notes.append(f"run blew up (node speed {vmax:.3g} m/s): step rejected")
        return np.zeros_like(r), walk.best.jacobian, math.inf, False
    loss = 0.5 * float(r @ r)
    walk.points.append(Point(np.asarray(ravel_pytree(z)[0]), r, dict(z), np.asarray(ev.predictions),
                             np.asarray(ev.members), loss))
    walk.prior = J  # only a finite run's derivative becomes the trend's prior
    return r, J, loss, True


def _evaluate(obj: Objective, z, theta, it: int, fresh: bool, size_contact: bool) -> Evaluation:
    """One evaluation at ``z`` (with the Jacobian if ``fresh``): run again with a resized contact list
    where it overflowed; at the first one with an ensemble, the model's own scatter at the start sets
    the sigmas that weight every later residual (one loss throughout), and this one is rescaled to them."""
    ev = obj.evaluate(z, jacobian=fresh)
    if size_contact and bool(ev.overflow):
        obj.resize(theta, again=True)
        ev = obj.evaluate(z, jacobian=fresh)
    if bool(ev.overflow):
        raise CalibrationError(f"iteration {it}: the contact list overflowed at {theta}; "
                               "call calibrate(..., size_contact=True)")
    if it == 0 and obj.k > 1 and bool(ev.finite) and not obj.scatter_fixed:
        before = obj.sigmas
        obj.set_model_scatter(ev.members)
        scale = before / obj.sigmas
        ev = ev._replace(residuals=ev.residuals * scale,
                         jacobian=None if ev.jacobian is None else ev.jacobian * scale[:, None])
    return ev


class _Ranked(NamedTuple):
    """The points ranked by their local trends (`_rank_by_trend`)."""
    improved: bool  # the newest point is the best-ranked
    best: BestPoint  # its loss computed, the trend's slope and residuals there
    members: np.ndarray  # the best point's ensemble members
    trend_loss: float  # the trend's loss at the best point
    value: float  # the trend's loss at the newest point
    newest_jacobian: np.ndarray  # the trend's slope at the newest point
    near: int  # points within 3 x roughness of the best
    remaining: float  # the trend's least-squares point, in sigmas from the best (`_step_sigmas`)
    fits: bool  # the trend's chi^2 at the best point is inside its 95 % range
    note: str


def _rank_by_trend(points, prior, roughness: float, finite: bool, n: int) -> _Ranked:
    """Every point seen ranked by the trend's loss there (`local_trends`, the derivative run as prior)."""
    Z = np.stack([q.flat for q in points])
    C, Js = local_trends(Z, np.stack([q.residuals for q in points]), prior, roughness)
    tl = 0.5 * np.sum(C ** 2, axis=1)
    b = int(np.argmin(tl))
    zb, rb, z_b, pb, mb, lb = points[b]  # a Point
    near = int(np.sum(np.sum((Z - zb) ** 2, axis=1) < (3.0 * roughness) ** 2))
    remaining, fits = _step_sigmas(Js[b], C[b]), _fits_the_sigmas(C[b], n)
    note = (f"trend loss {tl[-1]:.4g} here, best {float(tl[b]):.4g} at point {b} of {len(points)} ({near} within "
            f"3 x roughness), its least-squares point {remaining:.2g} sigma away")
    return _Ranked(finite and b == len(points) - 1, BestPoint(lb, z_b, Js[b], rb, pb, C[b]), mb, float(tl[b]),
                   float(tl[-1]), Js[-1], near, remaining, fits, note)


def _trend_at_best(best: BestPoint, points, prior, roughness: float) -> tuple[BestPoint, str]:
    """``best`` with the trend through every point seen near it (`fit_trend`) as its slope and residuals."""
    zb = np.asarray(ravel_pytree(best.z)[0])
    dz = np.stack([q.flat - zb for q in points])
    w = np.exp(-0.5 * np.sum(dz ** 2, axis=1) / (3.0 * roughness) ** 2)
    c, J = fit_trend(dz, np.stack([q.residuals for q in points]), w, prior, roughness ** 2)
    note = f"trend through {int(np.sum(w > 0.01))} of {len(points)} points"
    return best._replace(jacobian=J, model_residuals=c), note


STALL = 3  # improving steps in a row under tol that end a fit whose trend misfits


def _stop_reason(loss: float, loss_tol: float, change: float | None, tol: float, ranked: _Ranked | None,
                 n: int, small: int = 0) -> str | None:
    """Why the fit has converged, or None: the loss under ``loss_tol``; an improving step under ``tol``
    (``change``, relative; with a trend ranking the points only where the trend fits the sigmas: one
    small step where it still misfits may be its least-squares point on a plateau, which the next points
    revise; STALL of them in a row, ``small``, are a stalled walk, whose misfit the global stage of
    ``survey = "auto"`` then takes up); or the trend's least-squares point reached where it fits, with
    sharp points around the best one, not the smooth prior, setting the trend (and the covariance)."""
    if loss <= loss_tol:
        return f"loss {loss:.3g} <= loss_tol {loss_tol:g}"
    if change is not None and change < tol and (ranked is None or ranked.fits):
        return f"relative parameter change {change:.2g} < tol {tol:g}"
    if small >= STALL:
        return (f"stalled: {small} improving steps in a row each changed every parameter by less than tol {tol:g} "
                "(relative), where the trend's chi^2 is outside its 95 % range")
    if ranked is not None and ranked.remaining < 0.2 and ranked.fits and ranked.near >= 2 * n + 1:
        return (f"the trend's least-squares point is {ranked.remaining:.2g} sigma from the best point (< 0.2), its "
                f"chi^2 is within the sigmas' 95 % range, and {ranked.near} points within 3 x roughness support it "
                f"(>= {2 * n + 1})")
    return None


def _settings(obj: Objective, reference, jacobian: str, jacobian_every: int, roughness: float, bnd) -> dict:
    """The models and options of a fit, for its history file."""
    return {"steps": obj.forward.steps,
            "residual_steps": (obj.forward if obj.reference is None else obj.reference).steps,
            "damage": obj.forward.config.damage,
            "residuals": "smooth" if reference is None else reference.config.damage,
            "gradient": obj.forward.config.damage_gradient, "jacobian": jacobian,
            "jacobian_every": jacobian_every, "roughness": roughness,
            "width": float(obj.forward.params.damage_width),
            "prior_rows": obj.prior_rows.tolist(),
            "bounds": {n: list(b) for n, b in bnd.items()}}


def _check_arguments(init, max_iter, tol, loss_tol, jacobian_every, rank, uncertainty, roughness) -> None:
    """`calibrate`'s arguments, each refused with what is allowed."""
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
    if rank not in ("auto", "trend", "loss"):
        raise ValueError(f"rank = {rank!r}: must be 'auto', 'trend' (the fitted trend's loss) or 'loss' (the loss "
                         "computed at each point)")
    if uncertainty not in UNCERTAINTIES:
        raise ValueError(f"uncertainty = {uncertainty!r}: must be 'auto', 'linear' (the Gauss-Newton covariance), "
                         "'probe' (that covariance widened along its long axis where the loss says so) or 'map' "
                         "(widened to the posterior of the loss mapped around the estimate)")
    if not roughness >= 0:
        raise ValueError(f"roughness = {roughness!r}: must be >= 0 (optimiser coordinates; 0: no trend fit)")


def _objective_for(objective, forward, targets, names, bnd, jacobian, reference, impact_points) -> Objective:
    """A new `Objective`, or ``objective`` (built before: its compiled programs are reused) if it fits."""
    if objective is None:
        return Objective(forward, targets, names, bnd, jacobian, reference, impact_points)
    if objective.names != names or objective.bounds != bnd:
        raise ValueError(f"objective: built for {objective.names} within {objective.bounds}, not {names} within {bnd}")
    return objective


def _uncertainty(obj, points, best, by_trend, roughness, uncertainty, bnd, names, size_contact, callback,
                 theta, map_below: float = math.inf) -> tuple[np.ndarray, dict]:
    """The reported covariance at the best point and how it was found: the linearised one (the trend's
    with a trend), widened by the members' correlated noise, then mapped or probed as ``uncertainty``
    ("linear", "probe" or "map") says.

    ``uncertainty``: "linear" (the Gauss-Newton covariance above), "probe" (that covariance, then checked
    against the loss along its long axis by `inverse.uncertainty.probe_long_axis`: 2 or more extra
    residual-only runs, each as dear as an iteration, and the axis widened to where the loss has risen
    by 2), "map" (that covariance widened to what the loss mapped around the estimate says, by
    `inverse.uncertainty.posterior_map`: rings of 8 directions at 2, 4, 8, 16 sigmas, one batched call
    of every impact point a ring, each direction's sigma read where its loss has risen by 4.5; it finds
    valleys the probes miss, and other points that fit as well) or "auto" (default: "map" where a trend
    is fitted, i.e. on a rough loss such as the sharp model's, where the linearised covariance covered
    14-16 of 20 twins' truths and the map 18-20; studies/twin-coverage/twin_coverage.py; else "linear").
    ``settings["uncertainty"]`` records the probes or the map.  With an
    impact-point ensemble, the covariance is first widened wherever the members' own noise says the
    fit knows less (`inverse.uncertainty.ensemble_covariance`: the rows' noise with its correlations,
    measured from the members at the points within 3 x roughness of the best, or at the best alone),
    ``settings["uncertainty"]["ensemble"]`` its sigmas.  A map of a fit whose loss is above ``map_below``
    waits (``"deferred"``: `map_uncertainty`), the covariance staying the linearised one."""
    loss, zb, J, r, _, rm = best
    deferred = uncertainty == "map" and not loss <= map_below
    uncertainty = "linear" if deferred else uncertainty
    cov = gauss_newton_covariance(J, rm if by_trend else r, zb, bnd, names)
    linear = _stderr(cov, names)
    ens = _ensemble(obj, points, zb, J, roughness if by_trend else 0.0, bnd, names)
    if ens is not None:  # the members' correlated noise, where it says the fit knows less
        cov = wider(cov, ens["covariance"])
    probed = {"rule": "linear"}
    if uncertainty == "map":
        probed = map_covariance(obj, zb, cov, loss, bnd, names, callback, theta)
        cov = probed.pop("covariance")
    elif uncertainty == "probe":
        probed = probe_covariance(obj, zb, cov, loss, bnd, names, size_contact, callback, theta)
        cov = probed.pop("covariance")
    probed["linear_stderr"] = linear
    if deferred:
        probed["deferred"] = f"map: loss {loss:.4g} above map_below {map_below:.4g}"
    if ens is not None:
        probed["ensemble"] = {k: v for k, v in ens.items() if k != "covariance"}
    return cov, probed


def _ensemble_settings(obj: Objective, members) -> dict:
    """The impact points, their offsets and the sigmas they gave, for the history file."""
    if obj.centers is None:
        return {"members": 1, "centers": "scene"}
    return {"members": obj.k, "centers": np.asarray(obj.centers).tolist(),
            "measurement_sigma": obj.sigma.tolist(), "model_stderr": obj.model_sigma.tolist(),
            "members_at_best": np.asarray(members).tolist()}


def _stderr(cov, names) -> dict[str, float]:
    return {n: float(math.sqrt(cov[i, i])) if np.isfinite(cov[i, i]) and cov[i, i] >= 0 else math.inf
            for i, n in enumerate(names)}


def _ensemble(obj: Objective, points, zb, J, radius: float, bnd, names) -> dict | None:
    """`inverse.uncertainty.ensemble_covariance` at the best point ``zb`` (physical units), from the
    members of the points within ``radius`` of it in the optimiser's coordinates (the best alone with
    radius 0), with the sigmas the fit ended with; None with one impact point."""
    if obj.k < 2 or not points:
        return None
    zf = np.asarray(ravel_pytree(zb)[0])
    near = [q for q in points if np.sum((q.flat - zf) ** 2) <= radius ** 2 + 1e-30] or \
        [min(points, key=lambda q: np.sum((q.flat - zf) ** 2))]
    sig = obj.sigmas
    dev = np.stack([(q.members - q.members.mean(axis=1, keepdims=True)) / sig[:, None] for q in near])
    cz = ensemble_covariance(J, dev, obj.k, ~obj.given, (obj.sigma / sig) ** 2)
    if cz is None:
        return None
    d = transforms.jacobian_diag(zb, bnd)
    D = np.array([float(d[k]) for k in names])
    cov = np.outer(D, D) * cz
    return {"covariance": cov, "stderr": _stderr(cov, names), "points": len(near),
            "dof": len(near) * (obj.k - 1)}


def probe_covariance(obj: Objective, zb: Mapping[str, float], cov: np.ndarray, best_loss: float,
                     bnd: Mapping[str, tuple], names: Sequence[str], size_contact: bool,
                     callback: Callable[[Iteration], None] | None = None,
                     best_params: Mapping[str, float] | None = None) -> dict:
    """What ``uncertainty = "probe"`` does at the end of a fit: `inverse.uncertainty.probe_long_axis` on
    ``cov`` (physical units) at the best point ``zb`` (optimiser coordinates, within bounds ``bnd``, loss
    ``best_loss``), with the residual-only sharp runs of ``obj`` (its contact lists resized on an
    overflow with ``size_contact``).  Returns the covariance it gives (``"covariance"``) and what the
    probes saw.  Each probe is reported to ``callback`` as an `Iteration` with ``jacobian="probe"`` and
    iteration -1 (it is not one of the fit's iterations, and not in its history)."""
    d = transforms.jacobian_diag(zb, bnd)
    D = np.array([float(d[k]) for k in names])
    zf = np.array([float(zb[k]) for k in names])
    seen = []  # (parameters, predictions) of each probe

    def loss(z):
        t1 = time.perf_counter()
        zz = dict(zip(names, map(float, z)))
        th = {n: float(x) for n, x in transforms.to_physical(zz, bnd).items()}
        ev = obj.evaluate(zz, jacobian=False)
        if size_contact and bool(ev.overflow):
            obj.resize(th, again=True)
            ev = obj.evaluate(zz, jacobian=False)
        r = np.asarray(ev.residuals)
        ok = bool(ev.finite) and not bool(ev.overflow) and np.all(np.isfinite(r))
        seen.append((th, np.asarray(ev.predictions).tolist()))
        v = 0.5 * float(r @ r) if ok else math.inf
        if callback is not None:
            callback(Iteration(iteration=-1, params=th, loss=v, grad_norm=math.nan, predictions=seen[-1][1],
                               improved=False, wall_s=time.perf_counter() - t1, jacobian="probe",
                               best_params=best_params,
                               note=f"uncertainty probe {len(seen)} along the covariance's long axis: loss rise "
                                    f"{v - best_loss:.3g} (2 at 2 sigma if the linearised covariance held)"))
        return v

    t0 = time.perf_counter()
    pr = probe_long_axis(loss, zf, np.asarray(cov) / np.outer(D, D), best_loss)
    return {"rule": "probe", "covariance": np.outer(D, D) * pr.cz, "stretch": pr.stretch, "closed": list(pr.closed),
            "probes": [{"sigmas": s, "params": th, "rise": rise, "predictions": pred}
                       for (s, _, rise), (th, pred) in zip(pr.probes, seen)],
            "wall_s": time.perf_counter() - t0}


def map_covariance(obj: Objective, zb: Mapping[str, float], cov: np.ndarray, best_loss: float,
                   bnd: Mapping[str, tuple], names: Sequence[str], callback: Callable[[Iteration], None] | None = None,
                   best_params: Mapping[str, float] | None = None) -> dict:
    """What ``uncertainty = "map"`` does at the end of a fit: `inverse.uncertainty.posterior_map` of ``cov``
    (physical units) at the best point ``zb`` (optimiser coordinates, within bounds ``bnd``, loss
    ``best_loss``), the loss of ``obj``'s residual model (every impact point) in rings around it, one
    batched call a ring, each ring reported to ``callback`` as an `Iteration` with ``jacobian="map"`` and
    iteration -1.  A fit the chi^2 test rejects reads the loss in units of its misfit
    (`inverse.uncertainty.misfit_scale`).  Returns the covariance it gives (``"covariance"``), the one
    it started from and the points it mapped."""
    scale = misfit_scale(best_loss, len(obj.rows), len(names))
    d = transforms.jacobian_diag(zb, bnd)
    D = np.array([float(d[k]) for k in names])
    zf = np.array([float(zb[k]) for k in names])

    def losses(zs):
        t1 = time.perf_counter()
        r, ok = obj.evaluate_many([dict(zip(names, map(float, row))) for row in zs], members=True)
        v = np.where(ok & np.all(np.isfinite(r), axis=1), 0.5 * np.sum(r ** 2, axis=1), np.inf)
        if callback is not None:
            i = int(np.argmin(v))
            th = {n: float(x) for n, x in transforms.to_physical(dict(zip(names, map(float, zs[i]))), bnd).items()}
            callback(Iteration(iteration=-1, params=th, loss=float(v[i]), grad_norm=math.nan, predictions=[],
                               improved=False, wall_s=time.perf_counter() - t1, jacobian="map", best_params=best_params,
                               note=f"uncertainty map: {len(zs)} points in one call, loss rise "
                                    f"{np.min(v) - best_loss:.3g} to {np.max(v) - best_loss:.3g}"))
        return v

    t0 = time.perf_counter()
    pm = posterior_map(losses, zf, np.asarray(cov) / np.outer(D, D), best_loss, scale=scale)
    phys = [{n: float(x) for n, x in transforms.to_physical(dict(zip(names, map(float, zi))), bnd).items()}
            for _, zi, _ in pm.points]
    base, cov = cov, np.outer(D, D) * pm.cz
    return {"rule": "map", "covariance": cov, "mapped_covariance": np.asarray(base).tolist(),
            "stderr": _stderr(cov, names), "closed": pm.closed,
            "lowest_rise": pm.lowest_rise, "misfit_scale": scale,
            "points": [{"sigmas": r, "params": th, "rise": rise} for (r, _, rise), th in zip(pm.points, phys)],
            "wall_s": time.perf_counter() - t0}


def _wave_speed(fwd: Forward) -> float:
    """sqrt(K / rho) with K = c pi delta^4 / 18 (the PMB bulk modulus), m/s."""
    c = float(np.max(np.asarray(fwd.params.micromodulus)))
    return math.sqrt(c * math.pi * fwd.model.horizon**4 / 18.0 / float(np.min(np.asarray(fwd.params.density))))


def _speeds(fwd: Forward, targets: Sequence[Target]) -> list[float]:
    scene = float(np.linalg.norm(np.asarray(fwd.params.indenter_velocity)))
    return [abs(float(t.overrides.get("speed", scene))) for t in targets] or [scene]


def _step_sigmas(J, r) -> float:
    """The Gauss-Newton step's length from residuals r with Jacobian J, in standard deviations of the
    measurement-only covariance (J^T J)^-1: without the chi^2 / (m - n) inflation, so that a poor fit
    (a large chi^2) does not widen the sigma and call a long remaining step short."""
    proj = J @ np.linalg.lstsq(J, r, rcond=None)[0]
    return float(np.linalg.norm(proj))


def _fits_the_sigmas(r, n: int) -> bool:
    """|r|^2 within the 95 % quantile of chi^2 with m - n degrees of freedom (m = len(r); with m <= n,
    below 0.04: an exact fit).  A trend whose least-squares point still misfits (the sharp radius's
    plateaus can hold a linear trend at a stationary point) is not a reason to stop."""
    from scipy.stats import chi2

    m = len(r)
    return float(r @ r) <= (chi2.ppf(0.95, m - n) if m > n else 0.04)


def gauss_newton_covariance(J: np.ndarray, r: np.ndarray, z: Mapping[str, float], bnd: Mapping[str, tuple],
                            names: Sequence[str]) -> np.ndarray:
    """The Gauss-Newton covariance (J^T J)^-1 of weighted residuals ``r`` [m] with Jacobian ``J`` [m, n] in
    the optimiser's coordinates at ``z`` (within bounds ``bnd``), inflated by chi^2 / (m - n) when that
    exceeds 1, and carried to the physical parameters ``names`` by the transform's derivative.  Not
    finite (nan: its inf carried by the transform) where J^T J is singular (condition number 1e14 or more)."""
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
