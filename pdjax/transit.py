"""How long the sphere indenter takes to pass through the plate: the run length at which the
perforation radius has settled, which calibrations and the differentiable forward take their metrics at.

    steps = hole_steps(pdjax.load_scene("plate-impact"), speed=200.0)    # the slowest of a batch
"""

from __future__ import annotations

import math

import numpy as np

from pdjax import lattice

__all__ = ["hole_steps"]


def hole_steps(scene, speed: float | None = None, margin: float = 1.25) -> int:
    """Steps for the sphere indenter to pass through the plate (its top clears the back face), times
    ``margin``: by then the perforation radius has (nearly) stopped changing.  ``speed`` defaults to
    the scene's; pass the slowest of a batch."""
    ind = scene.indenter
    if ind is None or ind.shape != "sphere":
        raise ValueError("hole_steps needs a scene with a sphere indenter")
    ax = scene.impact_axis
    v = np.asarray(ind.velocity, float)
    speed = float(np.linalg.norm(v)) if speed is None else float(speed)
    if speed <= 0:
        raise ValueError(f"speed = {speed!r}: must be > 0")
    lo, hi = _extent(scene, ax)
    top = ind.center[ax] + ind.radius
    travel = (top - lo) if v[ax] <= 0 else (hi - (ind.center[ax] - ind.radius))
    return int(math.ceil(margin * travel / (speed * scene.run.dt)))


def _extent(scene, ax: int) -> tuple[float, float]:
    """The plate's lattice extent along ``ax`` (m): its nodes, not its nominal shape."""
    x0 = lattice.fill(scene.target, scene.lattice.spacing)
    return float(x0[:, ax].min()), float(x0[:, ax].max())
