"""Differentiable impact metrics: the sharp metrics of `pdjax.metrics` with their thresholds softened.

The sharp metrics (impact axis ``axis``, y by default; plate thickness ``thickness``; spacing ``a``):

- a node is *retained* if damage < 0.5 and |y - y0| < thickness;
- nodes are grouped into lattice columns by their rounded initial in-plane coordinates (x0 / a); a column
  is *open* if none of its nodes is retained; r_hole = sqrt(open columns * a^2 / pi);
- back-face deflection: the largest d = -(y - y0) over retained nodes of the bottom lattice layer
  (x0[axis] <= min + 0.5 a), 0 when none is retained.

Their thresholds make them piecewise constant, so their gradients are zero or undefined.  The smooth
versions replace each threshold by a logistic with a temperature (``Temperatures``):

- soft retained  r_i = sigmoid((0.5 - D_i) / T_damage) * sigmoid((thickness - |y_i - y0_i|) / T_length);
- soft open column = prod over the column's nodes of (1 - r_i);
  r_hole = sqrt(sum(open) * a^2 / pi), the sqrt guarded by a double ``where`` (value exactly 0 and
  gradient 0 when the open area is exactly 0, the exact sqrt and its derivative otherwise);
- soft deflection: the r-weighted soft maximum over bottom-layer nodes of the gated deflection
  e_i = r_i d_i + (1 - r_i) d_low (d_low = min over the bottom layer of d),
  sum_i r_i e_i exp(e_i / T_deflection) / sum_i r_i exp(e_i / T_deflection), evaluated in log space with
  a stop-gradient shift (so the weights cannot all underflow; a zero weight sum gives 0), times the soft
  "some bottom node is retained" g = 1 - prod_bottom(1 - r_i).
  Why e_i and not d_i in the exponent: an ejected node (|dy| = thickness + delta) has d ~ thickness and
  r ~ exp(-delta / T_length), so r exp(d / T_deflection) would outweigh every retained node unless
  T_length << T_deflection; gating the value as well makes its weight ~ r.  Why g: the ratio is
  unchanged when all r shrink together, so without g it would not go to 0 (the sharp value) when no
  bottom node is retained; g is 1 to round-off whenever one clearly is.

A temperature of exactly 0 selects the sharp threshold for that factor when the function is built
(a Python ``if``, nothing traced): ``Temperatures(0, 0, 0)`` reproduces `pdjax.metrics.perforation_radius`
and `pdjax.metrics.back_face_deflection` bit for bit (damage < 0.5 and |dy| < thickness strictly).  With
T_deflection = 0 the deflection is g * max{e_i : r_i > 0}, the T_deflection -> 0 limit of the soft form.

Displacements are [3, N] (coordinate first, as in the simulation state); positions are x = x0 + u.T.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pdjax.metrics import DAMAGE_ROUNDOFF, column_index

MetricsFn = Callable[[jnp.ndarray, jnp.ndarray], dict]


class Temperatures(NamedTuple):
    """Widths of the soft thresholds; 0 selects the sharp threshold for that factor."""

    damage: float = 0.05  # dimensionless, for damage < 0.5
    length: float | None = None  # m, for |y - y0| < thickness; None -> 0.1 * spacing
    deflection: float | None = None  # m, for the soft maximum; None -> 0.05 * spacing


def _check_temperature(name: str, value) -> float:
    """A temperature must be a finite real >= 0; say which field is wrong and why."""
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    if not ok or not math.isfinite(float(value)) or float(value) < 0:
        raise ValueError(f"Temperatures.{name} must be a finite number >= 0 (0 selects the sharp threshold), "
                         f"got {value!r}")
    return float(value)


def _check_positive(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = float("nan")
    if not math.isfinite(v) or v <= 0:
        raise ValueError(f"{name} must be a finite number > 0 (metres), got {value!r}")
    return v


def _column_table(col: np.ndarray) -> np.ndarray:
    """[n_columns, max_nodes] node indices of each column, padded with N (the dummy entry, factor 1)."""
    n = len(col)
    counts = np.bincount(col)
    order = np.argsort(col, kind="stable")
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    slot = np.arange(n) - start[col[order]]
    table = np.full((len(counts), int(counts.max())), n, dtype=np.int32)
    table[col[order], slot] = order
    return table


def _gate(margin: jnp.ndarray, sharp: jnp.ndarray, temperature: float):
    """(gate, log gate) of the test ``margin > 0``: a logistic of width T, or the boolean ``sharp`` at T = 0."""
    if temperature == 0.0:
        return sharp.astype(margin.dtype), jnp.where(sharp, 0.0, -jnp.inf).astype(margin.dtype)
    z = margin / temperature
    return jax.nn.sigmoid(z), jax.nn.log_sigmoid(z)


def _safe_sqrt(x: jnp.ndarray) -> jnp.ndarray:
    """sqrt with a finite gradient at 0 (double where: value 0 and gradient 0 there, exact elsewhere)."""
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def _soft_largest(value: jnp.ndarray, r: jnp.ndarray, log_r: jnp.ndarray, t_defl: float) -> jnp.ndarray:
    """The soft largest ``value`` of the bottom layer's retained nodes (soft retained ``r``, its log
    ``log_r``): the r-weighted soft max of the gated value e = r v + (1 - r) v_low (v exactly where
    r = 1), times g = soft "any bottom node retained" (the module doc)."""
    e = r * value + (1.0 - r) * jnp.min(value)
    anyone = 1.0 - jnp.prod(1.0 - r)
    if t_defl == 0.0:
        has = r > 0
        top = jnp.where(jnp.any(has), jnp.max(jnp.where(has, e, -jnp.inf)), 0.0)
    else:
        lw = log_r + e / t_defl  # log(r_i exp(e_i / T))
        shift = jax.lax.stop_gradient(jnp.max(lw))
        w = jnp.exp(lw - jnp.where(jnp.isfinite(shift), shift, 0.0))
        s = jnp.sum(w)
        top = jnp.where(s > 0, jnp.sum(w * e) / jnp.where(s > 0, s, 1.0), 0.0)
    return anyone * top + 0.0  # + 0.0: no "-0.0" for an untouched face


def make_metrics(x0: np.ndarray, spacing: float, thickness: float, axis: int = 1,
                 temperatures: Temperatures = Temperatures()) -> MetricsFn:
    """Build ``metrics(u, damage)`` for the plate with reference positions ``x0`` [N, 3].

    The column table, bottom layer and temperatures are fixed here on the host, so the returned pure
    function has only elementwise ops, gathers and reductions (jit/vmap/grad friendly).  It takes
    u [3, N] (displacement, m) and damage [N] and returns a dict of jnp arrays:
    ``perforation_radius`` (m), ``back_face_deflection`` (m), ``ejected_fraction`` (of the nodes, soft),
    ``mean_damage``, ``open_columns`` (soft count) and ``retained`` ([N], soft 0..1); given each node's
    ``peak`` and ``mean`` deflection [N] (`pdjax.deflection`), ``peak_deflection`` and
    ``permanent_deflection`` (m) too, the soft largest of those values as the deflection's.
    """
    x0 = np.asarray(x0, dtype=np.float64)
    if x0.ndim != 2 or x0.shape[1] != 3 or x0.shape[0] == 0:
        raise ValueError(f"x0 must be a non-empty [N, 3] array of reference positions, got shape {x0.shape}")
    if not np.all(np.isfinite(x0)):
        raise ValueError("x0 must be finite")
    if axis not in (0, 1, 2) or isinstance(axis, bool):
        raise ValueError(f"axis must be 0, 1 or 2, got {axis!r}")
    spacing = _check_positive("spacing", spacing)
    thickness = _check_positive("thickness", thickness)
    if not isinstance(temperatures, Temperatures):
        raise ValueError(f"temperatures must be a Temperatures, got {type(temperatures).__name__}")
    t_damage = _check_temperature("damage", temperatures.damage)
    t_length = 0.1 * spacing if temperatures.length is None else _check_temperature("length", temperatures.length)
    t_defl = (0.05 * spacing if temperatures.deflection is None
              else _check_temperature("deflection", temperatures.deflection))

    n = x0.shape[0]
    table = jnp.asarray(_column_table(column_index(x0, spacing, axis)))
    bottom = jnp.asarray(np.nonzero(x0[:, axis] <= x0[:, axis].min() + 0.5 * spacing)[0])
    y0 = jnp.asarray(x0[:, axis])
    cell = spacing**2

    def metrics(u: jnp.ndarray, damage: jnp.ndarray, peak: jnp.ndarray | None = None,
                mean: jnp.ndarray | None = None) -> dict:
        u, damage = jnp.asarray(u), jnp.asarray(damage)
        if u.shape != (3, n) or damage.shape != (n,):
            raise ValueError(f"expected u [3, {n}] and damage [{n}], got {u.shape} and {damage.shape}")
        dtype = jnp.result_type(u.dtype, damage.dtype, y0.dtype)
        y = y0 + u[axis]  # as x = x0 + u.T, so that T = 0 matches pdjax.metrics bit for bit
        dy = y - y0
        g_d, lg_d = _gate((0.5 - damage).astype(dtype), damage < 0.5 - DAMAGE_ROUNDOFF, t_damage)
        g_l, lg_l = _gate((thickness - jnp.abs(dy)).astype(dtype), jnp.abs(dy) < thickness, t_length)
        r = g_d * g_l

        # open columns: prod of (1 - r) over each column; the padding entry (index N) has factor 1
        factor = jnp.concatenate([1.0 - r, jnp.ones((1,), dtype)])
        open_columns = jnp.sum(jnp.prod(factor[table], axis=-1))
        radius = _safe_sqrt(open_columns * cell / np.pi)

        r_b, lg_b = r[bottom], (lg_d + lg_l)[bottom]
        largest = lambda value: _soft_largest(value[bottom], r_b, lg_b, t_defl)  # noqa: E731
        # ejected: out of the plate's thickness, the complement of the length gate (at T = 0 exactly
        # pdjax.metrics.ejected_fraction); mean damage needs no gate
        ejected = jnp.mean(1.0 - g_l)
        out = {"perforation_radius": radius, "back_face_deflection": largest(y0 - y),
               "ejected_fraction": ejected, "mean_damage": jnp.mean(damage.astype(dtype)),
               "open_columns": open_columns, "retained": r}
        for name, value in (("peak_deflection", peak), ("permanent_deflection", mean)):
            if value is not None:  # each node's peak or mean deflection (pdjax.deflection), gated the same way
                out[name] = largest(jnp.asarray(value))
        return out

    return metrics
