"""Least-squares steps as optax transformations.

`levenberg_marquardt` is an ``optax.GradientTransformationExtraArgs``: besides the gradient it reads the
loss ``value``, the residual ``jacobian`` [m, n] (columns in ``jax.flatten_util.ravel_pytree`` order of
the parameters) and the ``residuals`` [m] that `inverse.calibrate` passes to every update, and
optionally ``best_jacobian`` and ``best_residuals``: the caller's current Jacobian (model) and residuals
at the best point, which a step back from a rejected point then uses instead of those kept in the state
(`calibrate` passes them; with a fitted trend a rejected point does revise them), and ``best_params``:
the point the caller ranks best, when it ranks by something else than the loss ``value`` (with a
fitted trend, `calibrate` ranks by the trend's loss, `local_trends`).  Any plain
optax optimiser works as well (``optax.adam(0.05)``): `calibrate` wraps it with
``optax.with_extra_args_support``, so it sees the gradient only.

Why Levenberg-Marquardt by default: a calibration has a handful of parameters and a few residuals,
each residual costs a whole impact simulation, and the Gauss-Newton model J^T J of the loss's curvature
comes free with the Jacobian, so a damped Gauss-Newton step converges in a few iterations where a
first-order method needs tens.  Rejected steps (the loss went up) are handled inside the
transformation: its state keeps the best point seen, with its J^T J and J^T r; the next update goes
back there and takes a more strongly damped step.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
import optax
from jax.flatten_util import ravel_pytree


def fit_trend(dz, residuals, weights, prior, prior_weight: float):
    """Weighted least-squares linear model r ~ c + J dz through evaluated points, J pulled towards a prior.

    dz [p, n]: the points relative to a reference; residuals [p, m]; weights [p] (>= 0); prior [m, n];
    minimises sum_i w_i |r_i - c - J dz_i|^2 + prior_weight |J - prior|_F^2 and returns (c [m], J [m, n]).
    With one point at dz = 0 that is (its residuals, the prior); with more points than unknowns and
    prior_weight -> 0, the ordinary regression, whose slope averages out a rough objective's jumps
    where a derivative or a one-step secant takes them at face value."""
    dz, R, w = np.asarray(dz, float), np.asarray(residuals, float), np.asarray(weights, float)
    P = np.asarray(prior, float)
    p, n = dz.shape
    if R.shape[0] != p or w.shape != (p,) or P.shape != (R.shape[1], n):
        raise ValueError(f"fit_trend: shapes dz {dz.shape}, residuals {R.shape}, weights {w.shape}, prior {P.shape} "
                         "do not match ([p, n], [p, m], [p], [m, n])")
    if not (np.all(w >= 0) and prior_weight >= 0 and np.sum(w) > 0):
        raise ValueError("fit_trend: weights must be >= 0 with a positive sum, prior_weight >= 0")
    X = np.hstack([np.ones((p, 1)), dz])
    D = np.diag([0.0] + [1.0] * n)
    A = X.T @ (w[:, None] * X) + prior_weight * D
    B = X.T @ (w[:, None] * R) + prior_weight * D @ np.vstack([np.zeros((1, R.shape[1])), P.T])
    sol = np.linalg.lstsq(A, B, rcond=None)[0]
    return sol[0], sol[1:].T


def local_trends(z, residuals, prior, roughness: float):
    """The trend's residuals and slope at every evaluated point: `fit_trend` centred on each point in turn,
    the others weighted exp(-|dz|^2 / (2 (3 roughness)^2)), the prior weighing roughness^2.

    z [p, n], residuals [p, m], prior [m, n]; returns (C [p, m], J [p, m, n]).  0.5 |C_i|^2 is the
    trend's loss at point i: on a rough objective (the sharp radius jumps by whole lattice columns) it
    ranks points by where the trend says the loss is low, not by which point was luckiest, and it revises
    a point's value as neighbours are evaluated.  A point with no neighbour within the kernel keeps its own
    residuals (C_i = r_i)."""
    Z, R = np.asarray(z, float), np.asarray(residuals, float)
    fits = [fit_trend(Z - Z[i], R, np.exp(-0.5 * np.sum((Z - Z[i]) ** 2, axis=1) / (3.0 * roughness) ** 2),
                      prior, roughness ** 2) for i in range(Z.shape[0])]
    return np.stack([c for c, _ in fits]), np.stack([j for _, j in fits])


class LevenbergMarquardtState(NamedTuple):
    damping: jnp.ndarray  # lambda of the current step, relative to diag(J^T J)
    best_value: jnp.ndarray  # lowest loss seen
    best_params: jnp.ndarray  # [n] flattened parameters there
    jtj: jnp.ndarray  # [n, n] J^T J there
    jtr: jnp.ndarray  # [n] J^T r there
    accepted: jnp.ndarray  # bool: was the last point evaluated an improvement
    radius: jnp.ndarray  # trust radius: the longest step allowed next
    last_step: jnp.ndarray  # length of the step that led to the point being evaluated


def levenberg_marquardt(damping: float = 1e-3, increase: float = 5.0, decrease: float = 0.3,
                        max_step: float = 0.5, min_step: float = 0.0) -> optax.GradientTransformationExtraArgs:
    """Damped Gauss-Newton steps for loss = 0.5 |r|^2.

    step = -(J^T J + lambda diag(J^T J))^-1 J^T r from the best point seen; lambda starts at
    ``damping``, is multiplied by ``decrease`` after an improvement and by ``increase`` after a
    rejected step (at least 1e-3 then, so that an undamped start can back off).  The step's Euclidean
    norm is clipped to a trust radius (in the optimiser's coordinates: for log s00, 1.0 is a factor e):
    ``max_step`` at first, a quarter of the rejected step's length after a rejection, doubled (up to
    ``max_step``) after an improvement, never below ``min_step``.  On a rough objective the radius is
    what stops a Gauss-Newton step from jumping back and forth across the valley; ``min_step`` (the
    scale below which the objective is roughness rather than trend) keeps the radius from shrinking
    onto a spurious local minimum of that roughness."""
    for name, v, ok in (("damping", damping, damping >= 0), ("increase", increase, increase > 1),
                        ("decrease", decrease, 0 < decrease <= 1), ("max_step", max_step, max_step > 0),
                        ("min_step", min_step, 0 <= min_step <= max_step)):
        if not ok:
            raise ValueError(f"levenberg_marquardt: {name} = {v!r} is out of range (damping >= 0, increase > 1, "
                             f"0 < decrease <= 1, max_step > 0, 0 <= min_step <= max_step)")

    def init(params):
        flat, _ = ravel_pytree(params)
        n = flat.shape[0]
        return LevenbergMarquardtState(damping=jnp.asarray(damping, flat.dtype), best_value=jnp.asarray(jnp.inf, flat.dtype),
                                       best_params=flat, jtj=jnp.zeros((n, n), flat.dtype),
                                       jtr=jnp.zeros(n, flat.dtype), accepted=jnp.asarray(False),
                                       radius=jnp.asarray(max_step, flat.dtype), last_step=jnp.zeros((), flat.dtype))

    def update(updates, state, params=None, *, value, jacobian, residuals, best_jacobian=None,
               best_residuals=None, best_params=None, **extra):
        if params is None:
            raise ValueError("levenberg_marquardt needs params: call update(grads, state, params, value=..., ...)")
        flat, unravel = ravel_pytree(params)
        jac = jnp.asarray(jacobian, flat.dtype)
        res = jnp.asarray(residuals, flat.dtype)
        first = ~jnp.isfinite(state.best_value)
        if best_params is None:
            better = jnp.isfinite(value) & (value <= state.best_value)
            chosen = jnp.where(better, flat, state.best_params)
        else:  # the caller ranks the points (by a trend's loss): an improvement is params becoming the best
            chosen = jnp.asarray(ravel_pytree(best_params)[0], flat.dtype)
            better = jnp.isfinite(value) & jnp.all(chosen == flat)
        if best_jacobian is None or best_residuals is None:
            kept_jtj, kept_jtr = state.jtj, state.jtr
        else:  # the caller revised the best point's model (a trend fit that includes the rejected point)
            jb = jnp.asarray(best_jacobian, flat.dtype)
            kept_jtj, kept_jtr = jb.T @ jb, jb.T @ jnp.asarray(best_residuals, flat.dtype)
        jtj = jnp.where(better, jac.T @ jac, kept_jtj)
        jtr = jnp.where(better, jac.T @ res, kept_jtr)
        base = chosen
        lam = jnp.where(first, state.damping, jnp.where(better, state.damping * decrease,
                                                                   jnp.maximum(state.damping * increase, 1e-3)))
        d = jnp.diag(jtj)
        scale = jnp.where(d > 0, d, jnp.max(d) * 1e-12 + 1e-300)  # a dead column still gets damped
        step = -jnp.linalg.solve(jtj + jnp.diag(lam * scale + 1e-14 * jnp.max(d)), jtr)
        radius = jnp.where(first, state.radius, jnp.where(better, jnp.minimum(2 * state.radius, max_step),
                                                          0.25 * state.last_step))
        radius = jnp.maximum(radius, min_step)
        norm = jnp.linalg.norm(step)
        step = jnp.where(norm > radius, step * (radius / norm), step)
        new_state = LevenbergMarquardtState(damping=lam, best_value=jnp.where(better, value, state.best_value),
                                            best_params=base, jtj=jtj, jtr=jtr, accepted=better, radius=radius,
                                            last_step=jnp.minimum(norm, radius))
        return unravel(base + step - flat), new_state

    return optax.GradientTransformationExtraArgs(init, update)
