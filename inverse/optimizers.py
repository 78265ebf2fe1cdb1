"""Least-squares steps as optax transformations.

`levenberg_marquardt` is an ``optax.GradientTransformationExtraArgs``: besides the gradient it reads the
loss ``value``, the residual ``jacobian`` [m, n] (columns in ``jax.flatten_util.ravel_pytree`` order of
the parameters) and the ``residuals`` [m] that `inverse.calibrate` passes to every update.  Any plain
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
import optax
from jax.flatten_util import ravel_pytree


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
                        max_step: float = 0.5) -> optax.GradientTransformationExtraArgs:
    """Damped Gauss-Newton steps for loss = 0.5 |r|^2.

    step = -(J^T J + lambda diag(J^T J))^-1 J^T r from the best point seen; lambda starts at
    ``damping``, is multiplied by ``decrease`` after an improvement and by ``increase`` after a
    rejected step (at least 1e-3 then, so that an undamped start can back off).  The step's Euclidean
    norm is clipped to a trust radius (in the optimiser's coordinates: for log s00, 1.0 is a factor e):
    ``max_step`` at first, a quarter of the rejected step's length after a rejection, doubled (up to
    ``max_step``) after an improvement.  On a rough objective the radius is what stops a Gauss-Newton
    step from jumping back and forth across the valley."""
    for name, v, ok in (("damping", damping, damping >= 0), ("increase", increase, increase > 1),
                        ("decrease", decrease, 0 < decrease <= 1), ("max_step", max_step, max_step > 0)):
        if not ok:
            raise ValueError(f"levenberg_marquardt: {name} = {v!r} is out of range (damping >= 0, increase > 1, "
                             f"0 < decrease <= 1, max_step > 0)")

    def init(params):
        flat, _ = ravel_pytree(params)
        n = flat.shape[0]
        return LevenbergMarquardtState(damping=jnp.asarray(damping, flat.dtype), best_value=jnp.asarray(jnp.inf, flat.dtype),
                                       best_params=flat, jtj=jnp.zeros((n, n), flat.dtype),
                                       jtr=jnp.zeros(n, flat.dtype), accepted=jnp.asarray(False),
                                       radius=jnp.asarray(max_step, flat.dtype), last_step=jnp.zeros((), flat.dtype))

    def update(updates, state, params=None, *, value, jacobian, residuals, **extra):
        if params is None:
            raise ValueError("levenberg_marquardt needs params: call update(grads, state, params, value=..., ...)")
        flat, unravel = ravel_pytree(params)
        jac = jnp.asarray(jacobian, flat.dtype)
        res = jnp.asarray(residuals, flat.dtype)
        better = jnp.isfinite(value) & (value <= state.best_value)
        first = ~jnp.isfinite(state.best_value)
        jtj = jnp.where(better, jac.T @ jac, state.jtj)
        jtr = jnp.where(better, jac.T @ res, state.jtr)
        base = jnp.where(better, flat, state.best_params)
        lam = jnp.where(first, state.damping, jnp.where(better, state.damping * decrease,
                                                                   jnp.maximum(state.damping * increase, 1e-3)))
        d = jnp.diag(jtj)
        scale = jnp.where(d > 0, d, jnp.max(d) * 1e-12 + 1e-300)  # a dead column still gets damped
        step = -jnp.linalg.solve(jtj + jnp.diag(lam * scale + 1e-14 * jnp.max(d)), jtr)
        radius = jnp.where(first, state.radius, jnp.where(better, jnp.minimum(2 * state.radius, max_step),
                                                          0.25 * state.last_step))
        norm = jnp.linalg.norm(step)
        step = jnp.where(norm > radius, step * (radius / norm), step)
        new_state = LevenbergMarquardtState(damping=lam, best_value=jnp.where(better, value, state.best_value),
                                            best_params=base, jtj=jtj, jtr=jtr, accepted=better, radius=radius,
                                            last_step=jnp.minimum(norm, radius))
        return unravel(base + step - flat), new_state

    return optax.GradientTransformationExtraArgs(init, update)
