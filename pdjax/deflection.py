"""The deflection of every node along the impact axis, followed at every step, and the time window it is
averaged over.

An output frame is one instant, and a struck plate rings: the clamped plate of ``plate-impact`` swings
through +-0.13 mm of back-face deflection about its rest shape every ~31 us once it is perforated, so the
deflection of one frame says as much about the phase as about the plate.  The time step therefore
carries, per node, the largest deflection d = -(y - y0) so far (``peak``) and the sum of d over the steps
so far (``total``); `pdjax.metrics` turns them into

- the *peak* back-face deflection: the largest ``peak`` among the bottom-layer nodes the frame retains,
  so that the plug and the debris, which leave, do not count;
- the *permanent* deflection: the largest time mean of d over the `window` (the last half of the run so
  far) among those nodes, the shape the intact plate rings about.

Two values per node and step, one pass over the nodes: nothing beside the bond family's ~100 values per
node.  A scene without it (``metrics.track_deflection = false``) carries neither (`pdjax.model.Config`).
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import jax.numpy as jnp
import numpy as np


class Deflection(NamedTuple):
    """Per node [N]: the largest deflection -(u along the impact axis) so far (m, from 0 at step 0), and
    the sum of the deflection over steps 1..n (m; its differences over a window are a time mean)."""

    peak: jnp.ndarray
    total: jnp.ndarray


def init(n: int, dtype) -> Deflection:
    """At step 0: no deflection yet."""
    zero = jnp.zeros((n,), dtype)
    return Deflection(peak=zero, total=zero)


def update(d: Deflection, u: jnp.ndarray, axis: int) -> Deflection:
    """After a step to displacements ``u`` [3, N]."""
    down = -u[axis]
    return Deflection(peak=jnp.maximum(d.peak, down), total=d.total + down)


def window(steps: Sequence[int], at: int) -> int:
    """The step the permanent deflection's window starts at, for a read-out at step ``at``: the last of
    the frames' ``steps`` at or before at / 2, so that the window is the last half of the run so far (or
    a little more, to the frame before).  The same rule reads a file and a run in progress."""
    before = [int(s) for s in steps if 2 * int(s) <= at]
    return max(before) if before else 0


def mean(total_at: np.ndarray, total_start: np.ndarray, at: int, start: int, current: np.ndarray) -> np.ndarray:
    """Each node's mean deflection over steps start+1 .. at, from the sums at both ends; ``current``
    (the deflection at ``at``) for an empty window (at step 0)."""
    if at <= start:
        return np.asarray(current, float)
    return (np.asarray(total_at, float) - np.asarray(total_start, float)) / (at - start)


class History:
    """The sums ``total`` of the frames a later read-out's `window` may still start at: frames before the
    current window's start are dropped, so a run keeps about half of its frames' sums, not all."""

    def __init__(self):
        self.steps: list[int] = []
        self.totals: list[np.ndarray] = []

    def add(self, step: int, total: np.ndarray) -> tuple[int, np.ndarray]:
        """Record frame ``step`` (again: replaced); returns the window's start step and its sum, for a
        read-out at it."""
        if self.steps and self.steps[-1] == int(step):
            del self.steps[-1], self.totals[-1]
        self.steps.append(int(step))
        self.totals.append(np.asarray(total, float))
        start = window(self.steps, int(step))
        k = self.steps.index(start) if start in self.steps else None
        if k is None:  # no frame at or before step / 2 (the first frame): the window starts at step 0
            return 0, np.zeros_like(self.totals[-1])
        del self.steps[:k], self.totals[:k]  # a later read-out's window starts here or later
        return start, self.totals[0]
