"""What a calibration is fitted to: measured metrics, each at its own values of the varied parameters.

A `Target` is one experiment (or one trusted simulation): the parameters that differ between
experiments (``overrides``, for instance ``{"speed": 200.0}``: they must be parameters of
`pdjax.forward`, so that all targets run in one vmapped call), the measured perforation radius and/or
back-face deflection (metres), and their standard uncertainties.

An omitted radius uncertainty defaults to the metric's resolution on the lattice: one lattice column
(area a^2) more or less open changes r = sqrt(n a^2 / pi) by a^2 / (2 pi r).  An omitted deflection
uncertainty defaults to 5 % of the measured value.  They weight the residuals (r_pred - r_meas) / sigma.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

from pdjax.forward import PARAMETERS

METRICS = ("perforation_radius", "back_face_deflection")


@dataclass(frozen=True)
class Target:
    """One measurement: ``overrides`` (parameter -> value for this experiment), the measured
    ``perforation_radius`` and/or ``back_face_deflection`` (m), their uncertainties ``radius_sigma`` and
    ``deflection_sigma`` (m; None: the defaults of the module doc) and a ``label`` for printing."""

    overrides: Mapping[str, float] = field(default_factory=dict)
    perforation_radius: float | None = None
    back_face_deflection: float | None = None
    radius_sigma: float | None = None
    deflection_sigma: float | None = None
    label: str = ""

    def __post_init__(self):
        where = f"target '{self.label}'" if self.label else "target"
        for k, v in self.overrides.items():
            if k not in PARAMETERS:
                raise KeyError(f"{where}: '{k}' is not a parameter pdjax can vary between targets; "
                               f"allowed: {', '.join(PARAMETERS)}")
            _number(f"{where}: {k}", v)
        if self.perforation_radius is None and self.back_face_deflection is None:
            raise ValueError(f"{where}: give perforation_radius and/or back_face_deflection (metres)")
        for name in ("perforation_radius", "back_face_deflection"):
            v = getattr(self, name)
            if v is not None and not (_number(f"{where}: {name}", v) >= 0):
                raise ValueError(f"{where}: {name} = {v!r}: must be >= 0 (metres)")
        for name in ("radius_sigma", "deflection_sigma"):
            v = getattr(self, name)
            if v is not None and not (_number(f"{where}: {name}", v) > 0):
                raise ValueError(f"{where}: {name} = {v!r}: must be > 0 (metres), or left out for the default")

    def describe(self) -> str:
        ov = ", ".join(f"{k} = {v:g}" for k, v in self.overrides.items())
        return self.label or ov or "scene values"


def _number(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise ValueError(f"{name} = {v!r}: must be a finite number")
    return float(v)


def sigmas(targets: Sequence[Target], spacing: float) -> list[tuple[int, str, float, float]]:
    """The residual rows: (target index, metric, measured value, sigma), radius rows first."""
    rows = []
    for metric, sig in (("perforation_radius", "radius_sigma"), ("back_face_deflection", "deflection_sigma")):
        for i, t in enumerate(targets):
            value = getattr(t, metric)
            if value is None:
                continue
            s = getattr(t, sig)
            if s is None:
                if metric == "perforation_radius":
                    s = spacing**2 / (2 * math.pi * value) if value > 0 else spacing / math.sqrt(math.pi)
                else:
                    s = 0.05 * value if value > 0 else 0.01 * spacing
            rows.append((i, metric, float(value), float(s)))
    return rows


def thetas(theta: Mapping[str, float], targets: Sequence[Target], centers=None) -> list[dict]:
    """The full parameter sets of the runs at ``theta``: one per target, target by target, and within a
    target one per impact point of ``centers`` ([K, 3] indenter centres; None: the scene's own)."""
    base = [{**{k: float(v) for k, v in theta.items()}, **dict(t.overrides)} for t in targets]
    if centers is None:
        return base
    return [{**b, "indenter_center": tuple(float(x) for x in c)} for b in base for c in centers]


def check_consistent(targets: Sequence[Target], calibrated: Sequence[str]) -> list[str]:
    """The override keys, which must not be calibrated; at least one target is needed."""
    if not targets:
        raise ValueError("no targets: give at least one measured perforation radius or deflection")
    keys = sorted(set().union(*(t.overrides for t in targets)))
    clash = sorted(set(keys) & set(calibrated))
    if clash:
        raise KeyError(f"'{clash[0]}' is both calibrated and set per target; a parameter is one or the other")
    return keys
