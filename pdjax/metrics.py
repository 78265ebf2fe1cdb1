"""Impact metrics from (initial positions, current positions, damage), defined as follows.

With the plate's thickness along the impact axis (y by default):
- a node is *retained* if damage < 0.5 and |y - y0| < thickness;
- nodes are grouped into lattice columns by their initial in-plane coordinates; a column is *open* if
  none of its nodes is retained; r_hole = sqrt(open columns * a^2 / pi);
- back-face deflection: the largest -(y - y0) among retained nodes of the bottom lattice layer
  (0 when none is retained), at the frame's instant;
- peak deflection: the largest of those nodes' own peak deflections over the run so far, and permanent
  deflection: the largest of their mean deflections over the last half of the run so far, both followed
  at every step (`pdjax.deflection`): what a ringing plate's one frame cannot tell;
- ejected fraction: the fraction of nodes with |y - y0| >= thickness; mean damage;
- debris (`debris`, not part of `compute`): how far below the back face and how far from the target's
  axis the ejected nodes are.
Positions are [N, 3] NumPy arrays here (as stored in the output files).
"""

from __future__ import annotations

import numpy as np


# Damage takes discrete values (broken bond volume over family volume) and is exactly 0.5 for many nodes
# of a symmetric lattice; computed in another order it comes out 0.49999999999999944, and the strict
# test damage < 0.5 flips whole symmetric groups of columns (16 columns, 0.22 mm of radius, seen on
# plate-impact at 200 m/s).  Distinct damage values differ by at least V_j / sum V ~ 4e-3, so testing
# against 0.5 - DAMAGE_ROUNDOFF is the exact-arithmetic test, in float64 and float32 alike.
DAMAGE_ROUNDOFF = 1e-6


def retained(x0: np.ndarray, x: np.ndarray, damage: np.ndarray, thickness: float, axis: int = 1) -> np.ndarray:
    """damage < 0.5 (exactly: see DAMAGE_ROUNDOFF) and |y - y0| < thickness."""
    return (damage < 0.5 - DAMAGE_ROUNDOFF) & (np.abs(x[:, axis] - x0[:, axis]) < thickness)


def column_index(x0: np.ndarray, spacing: float, axis: int) -> np.ndarray:
    across = [d for d in range(3) if d != axis]
    ij = np.rint(x0[:, across] / spacing).astype(np.int64)
    _, col = np.unique(ij, axis=0, return_inverse=True)
    return col.ravel()


def perforation_radius(x0, x, damage, spacing: float, thickness: float, axis: int = 1) -> float:
    """Radius (m) of a disc with the area of the open lattice columns."""
    col = column_index(x0, spacing, axis)
    kept = np.bincount(col, weights=retained(x0, x, damage, thickness, axis).astype(float))
    n_open = int(np.sum(kept == 0))
    return float(np.sqrt(n_open * spacing**2 / np.pi))


def _largest_retained(x0, x, damage, value, spacing: float, thickness: float, axis: int) -> float:
    """Largest ``value`` [N] among retained nodes of the bottom layer (0 when none is retained)."""
    bottom = x0[:, axis] <= x0[:, axis].min() + 0.5 * spacing
    keep = bottom & retained(x0, x, damage, thickness, axis)
    if not np.any(keep):
        return 0.0
    return float(np.max(np.asarray(value, float)[keep])) + 0.0  # + 0.0: no "-0.0" for an untouched face


def back_face_deflection(x0, x, damage, spacing: float, thickness: float, axis: int = 1) -> float:
    """Largest -(y - y0) (m) among retained nodes of the bottom layer."""
    return _largest_retained(x0, x, damage, x0[:, axis] - x[:, axis], spacing, thickness, axis)


def peak_deflection(x0, x, damage, peak, spacing: float, thickness: float, axis: int = 1) -> float:
    """Largest peak deflection (m; ``peak`` [N], each node's largest -(y - y0) so far) among the nodes of
    the bottom layer this frame retains: the plug and the debris, which have left, do not count."""
    return _largest_retained(x0, x, damage, peak, spacing, thickness, axis)


def permanent_deflection(x0, x, damage, mean, spacing: float, thickness: float, axis: int = 1) -> float:
    """Largest mean deflection (m; ``mean`` [N], each node's -(y - y0) averaged over the window of
    `pdjax.deflection.window`) among the bottom-layer nodes this frame retains: the shape the intact
    plate rings about."""
    return _largest_retained(x0, x, damage, mean, spacing, thickness, axis)


def ejected_fraction(x0, x, thickness: float, axis: int = 1) -> float:
    return float(np.mean(np.abs(x[:, axis] - x0[:, axis]) >= thickness))


def debris(x0, x, thickness: float, axis: int = 1, quantile: float = 0.9) -> dict[str, float]:
    """Where the ejected nodes (|y - y0| >= thickness) are: ``count``; ``reach`` (m), the ``quantile`` of
    their distance below the target's initial back face (0 above it); ``spread`` (m), the ``quantile``
    of their distance from the target's axis (the mean of the initial in-plane coordinates). A
    quantile, not the extreme, so that one stray node does not set the number; zeros without debris."""
    x0, x = np.asarray(x0, float), np.asarray(x, float)
    out = np.abs(x[:, axis] - x0[:, axis]) >= thickness
    if not np.any(out):
        return {"count": 0, "reach": 0.0, "spread": 0.0}
    across = [d for d in range(3) if d != axis]
    below = np.maximum(x0[:, axis].min() - x[out, axis], 0.0)
    off = np.linalg.norm(x[out][:, across] - x0[:, across].mean(axis=0), axis=1)
    return {"count": int(out.sum()), "reach": float(np.quantile(below, quantile)),
            "spread": float(np.quantile(off, quantile))}


def compute(x0, x, damage, spacing: float, thickness: float, axis: int = 1, peak=None, mean=None) -> dict[str, float]:
    """All metrics of one frame as a dict (metres, fractions); with each node's ``peak`` and ``mean``
    deflection [N] (`pdjax.deflection`), the peak and permanent deflections too."""
    x0, x, damage = np.asarray(x0, float), np.asarray(x, float), np.asarray(damage, float)
    out = {
        "perforation_radius": perforation_radius(x0, x, damage, spacing, thickness, axis),
        "back_face_deflection": back_face_deflection(x0, x, damage, spacing, thickness, axis),
        "ejected_fraction": ejected_fraction(x0, x, thickness, axis),
        "mean_damage": float(np.mean(damage)),
    }
    if peak is not None:
        out["peak_deflection"] = peak_deflection(x0, x, damage, peak, spacing, thickness, axis)
    if mean is not None:
        out["permanent_deflection"] = permanent_deflection(x0, x, damage, mean, spacing, thickness, axis)
    return out


class NonFinite(ValueError):
    """A frame whose positions or damage are not all finite: its metrics would be numbers that mean
    nothing (all-NaN positions leave every column open, a "perforation" of the whole plate)."""


def nonfinite(**quantities) -> str | None:
    """What is not finite among ``quantities`` (name=[N, ...] array per node), e.g. "positions of 12 of
    2400 nodes", or None when every value is finite."""
    bad = []
    for name, a in quantities.items():
        a = np.asarray(a, float)
        wrong = ~np.isfinite(a.reshape(len(a), -1)).all(axis=1)
        if wrong.any():
            bad.append(f"{name} of {int(wrong.sum())} of {len(a)} nodes")
    return " and ".join(bad) or None


def of_frame(frame: dict) -> dict[str, float]:
    """`compute` for a frame as `pdjax.output.h5md.read_frame` returns it (its stored spacing, thickness,
    axis); `NonFinite` when its positions or damage hold NaN or infinity."""
    extra = {k: frame[k] for k in ("peak_deflection", "deflection_mean") if k in frame}
    why = nonfinite(positions=frame["position"], damage=frame["damage"], **extra)
    if why is not None:
        raise NonFinite(f"the frame at step {frame['step']} has non-finite (NaN or infinite) {why}: the run went "
                        "unstable by then, and this frame has no metrics; read an earlier frame (--frame K), or "
                        "rerun with a smaller run.dt and output.stability_check = true")
    par = frame["parameters"]
    return compute(frame["reference_position"], frame["position"], frame["damage"], float(par["spacing"]),
                   float(par["thickness"]), int(par["axis"]), frame.get("peak_deflection"), frame.get("deflection_mean"))
