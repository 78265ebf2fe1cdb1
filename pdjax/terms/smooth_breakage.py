"""Smooth bond breaking: a differentiable relaxation of `pdjax.terms.breakage` with one width w.

Each bond carries the history maximum of its overstretch, h = max over past steps of (s - s_crit)/s00
(s_crit = min(s0_i, s0_j) as in the sharp model), and its intactness mu = g(h / w) multiplies its force:

    g(z) = 1                                  for z <= -1
    g(z) = 1 - S((z + 1)/2), S(t) = 10t^3 - 15t^4 + 6t^5   in between (C2, g(0) = 1/2)
    g(z) = 0                                  for z >= +1

so a bond is at full stiffness until its stretch comes within w s00 of critical and carries nothing
once it has passed critical by w s00.  Why this form:
- irreversible: h is a running maximum, so mu never increases;
- no leak: a bond held at a constant stretch keeps a constant h, hence a constant mu, for any number of
  steps (a product of per-step sigmoids would decay step after step);
- w -> 0 gives mu = [h <= 0], the sharp rule "broken for good once s > s_crit" (ties aside);
- compact support: an unloaded bond has mu = 1 exactly (no softening of the elastic response) and a
  broken one mu = 0 exactly (debris carries no residual bond force).

Where the sharp model reads "intact" it reads mu (the value at the start of the step, as the sharp model
reads the bonds intact at the start of the step):
- the force weight is mu (instead of 0/1);
- Eq. 8, s0_i = s00 - alpha min over i's intact bonds of s, becomes a mu-weighted soft minimum:
  s0_i = s00 - alpha * softmin_i, softmin_i = -tau log(sum_j mu_ij exp(-s_ij/tau) / sum_j mu_ij)
  with tau = w s00, which lies between the min and the mu-weighted mean and tends to the min over the
  bonds with mu > 0 as w -> 0; a uniform stretch gives exactly s00 - alpha s;
- damage_i = 1 - sum_j mu_ij V_j / sum_j V_j (`breakage.damage` with mu for the intact bonds).
A node whose bonds all have mu = 0 gets s0 = NO_BONDS (finite, unlike the sharp DBL_MAX, so that no
inf * 0 reaches a gradient); as in the sharp model it is never read by a live bond.

With several node types, s00 and alpha are per-bond tables: each candidate s00_ij - alpha_ij s_ij enters
a soft maximum with the node's temperature w * max_j(alpha_ij s00_ij) (for one material exactly the
formula above).
"""

from __future__ import annotations

from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp

from pdjax.bonds import Family
from pdjax.terms.breakage import BreakageModel, threshold


START = -1.0  # history before the first step: -1 is an unloaded bond, and g(-1/w) = 1 for any w < 1
NO_BONDS = 1.0  # s0 of a node with no live bond (a stretch of 100 %: nothing ever reads it)


def intactness(h: jnp.ndarray, width, mask: jnp.ndarray) -> jnp.ndarray:
    """mu = g(h / w) in [0, 1] from the overstretch history h (units of s00); 0 in padding slots."""
    t = jnp.clip(0.5 * (h / width + 1.0), 0.0, 1.0)
    return jnp.where(mask, 1.0 - t * t * t * (10.0 + t * (-15.0 + 6.0 * t)), 0.0)


def update_history(h: jnp.ndarray, s: jnp.ndarray, crit, s00) -> jnp.ndarray:
    """h <- max(h, (s - s_crit)/s00): the running maximum of the overstretch [N, M]."""
    return jnp.maximum(h, (s - crit) / s00)


def initial_history(mask: jnp.ndarray, dtype) -> jnp.ndarray:
    return jnp.full(mask.shape, START, dtype)


def _node_s0(mu_row, s_row, s00_row, alpha_row, width):
    """One node: soft maximum of the candidates c_j = s00_j - alpha_j s_j weighted by mu_j."""
    c = s00_row - alpha_row * s_row
    temp = width * jnp.max(alpha_row * s00_row)
    live = mu_row > 0
    any_live = jnp.any(live)
    temp = jnp.where(temp > 0, temp, 1.0)  # alpha = 0 on the row: all candidates are s00, any temperature
    top = jax.lax.stop_gradient(jnp.max(jnp.where(live, c, -jnp.inf)))  # the shift cancels exactly
    top = jnp.where(any_live, top, 0.0)
    z = jnp.where(live, (c - top) / temp, 0.0)  # <= 0 on live bonds: exp cannot overflow
    e = jnp.where(live, jnp.exp(z), 0.0)
    total = jnp.sum(mu_row)
    soft = top + temp * jnp.log(jnp.where(any_live, jnp.sum(mu_row * e) / jnp.where(any_live, total, 1.0), 1.0))
    return jnp.where(any_live, soft, NO_BONDS)


_update_s0 = jax.vmap(_node_s0, in_axes=(0, 0, 0, 0, None))


def update_s0(mu: jnp.ndarray, s: jnp.ndarray, s00, alpha, width) -> jnp.ndarray:
    """Smooth Eq. 8, vmapped over nodes, with the intactness mu [N, M] at the start of the step."""
    return _update_s0(mu, s, jnp.broadcast_to(s00, s.shape), jnp.broadcast_to(alpha, s.shape), width)


class SmoothBonds(NamedTuple):
    """The smooth model's state: the overstretch history h [N, M] and s0 [N] (None without an s0
    history)."""

    history: jnp.ndarray
    s0: Optional[jnp.ndarray]


def smooth(s0_history: bool, first_break: int = 2, frozen_gradient: bool = False) -> BreakageModel:
    """The smooth rule, a `pdjax.terms.breakage.BreakageModel`.  ``frozen_gradient``: breaking reads
    the stretch without its derivative (``damage.gradient = "frozen"``, see `pdjax.forward`)."""

    def init(family: Family, dtype) -> SmoothBonds:
        n = family.mask.shape[0]
        s0 = jnp.full((n,), NO_BONDS, dtype) if s0_history else None  # finite, so no inf reaches a gradient
        return SmoothBonds(history=initial_history(family.mask, dtype), s0=s0)

    def live(state: SmoothBonds, family: Family, p) -> jnp.ndarray:
        return intactness(state.history, p.damage_width, family.mask)

    def update(state: SmoothBonds, live, s, family: Family, k, p, step) -> SmoothBonds:
        crit = threshold(state.s0 if s0_history else None, family, k.s00)
        if not s0_history:
            crit = jnp.where(step >= first_break, crit, NO_BONDS)
        sb = jax.lax.stop_gradient(s) if frozen_gradient else s
        history = update_history(state.history, sb, crit, k.s00)
        s0 = update_s0(live, sb, k.s00, k.alpha, p.damage_width) if s0_history else None
        return SmoothBonds(history=history, s0=s0)

    return BreakageModel(init=init, live=live, update=update)
