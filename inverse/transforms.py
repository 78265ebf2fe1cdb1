"""Unconstrained coordinates for bounded parameters.

The optimiser moves ``z`` in R^n; the simulation sees ``theta = to_physical(z)``, which lies strictly
inside each parameter's bounds whatever z is:

- lower and upper finite: theta = lo + (hi - lo) * sigmoid(z)   (alpha in (0, 1) by default);
- lower only: theta = lo + exp(z)                              (s00 > 0 by default);
- neither: theta = z.

Working in z also puts the parameters on comparable scales (log s00, logit alpha), which is what a
gradient method with one step size, or a damped Gauss-Newton step, needs.
"""

from __future__ import annotations

import math
from typing import Mapping, NamedTuple

import jax
import jax.numpy as jnp

DEFAULT_BOUNDS = {"s00": (0.0, math.inf), "alpha": (0.0, 1.0)}


class Bounds(NamedTuple):
    lower: float = -math.inf
    upper: float = math.inf


def bounds_for(names, bounds: Mapping[str, tuple] | None = None) -> dict[str, Bounds]:
    """Bounds of every parameter in ``names``: ``bounds`` first, then `DEFAULT_BOUNDS`, else unbounded."""
    bounds = dict(bounds or {})
    unknown = sorted(set(bounds) - set(names))
    if unknown:
        raise KeyError(f"bounds given for '{unknown[0]}', which is not calibrated; calibrated: {', '.join(names)}")
    out = {}
    for n in names:
        lo, hi = bounds.get(n, DEFAULT_BOUNDS.get(n, (-math.inf, math.inf)))
        lo, hi = float(lo), float(hi)
        if math.isnan(lo) or math.isnan(hi) or not lo < hi or lo == math.inf or hi == -math.inf:
            raise ValueError(f"bounds of '{n}' = ({lo!r}, {hi!r}): need lower < upper")
        if lo == -math.inf and hi < math.inf:
            raise ValueError(f"bounds of '{n}' = ({lo!r}, {hi!r}): an upper bound needs a finite lower bound")
        out[n] = Bounds(lo, hi)
    return out


def to_physical(z: Mapping[str, jnp.ndarray], bounds: Mapping[str, Bounds]) -> dict[str, jnp.ndarray]:
    out = {}
    for n, zi in z.items():
        lo, hi = bounds[n]
        if hi < math.inf:
            out[n] = lo + (hi - lo) * jax.nn.sigmoid(zi)
        elif lo > -math.inf:
            out[n] = lo + jnp.exp(zi)
        else:
            out[n] = zi
    return out


def to_unconstrained(theta: Mapping[str, float], bounds: Mapping[str, Bounds]) -> dict[str, jnp.ndarray]:
    """The z with to_physical(z) = theta; theta must lie strictly inside its bounds."""
    out = {}
    for n, t in theta.items():
        lo, hi = bounds[n]
        t = float(t)
        if not (lo < t < hi) or not math.isfinite(t):
            raise ValueError(f"initial {n} = {t!r} is not strictly inside its bounds ({lo:g}, {hi:g}); "
                             f"start inside them (the transform maps the bounds to infinity)")
        if hi < math.inf:
            q = (t - lo) / (hi - lo)
            out[n] = jnp.asarray(math.log(q) - math.log1p(-q))
        elif lo > -math.inf:
            out[n] = jnp.asarray(math.log(t - lo))
        else:
            out[n] = jnp.asarray(t)
    return out


def jacobian_diag(z: Mapping[str, jnp.ndarray], bounds: Mapping[str, Bounds]) -> dict[str, jnp.ndarray]:
    """d theta / d z for each parameter (the transform is elementwise), to carry covariances to theta."""
    return {n: jax.grad(lambda x, n=n: to_physical({n: x}, bounds)[n])(jnp.asarray(v, jnp.float64))
            for n, v in z.items()}
