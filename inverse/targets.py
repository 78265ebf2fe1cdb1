"""What a calibration is fitted to: measured metrics, each at its own values of the varied parameters.

A `Target` is one experiment (or one trusted simulation): the parameters that differ between
experiments (``overrides``, for instance ``{"speed": 200.0}``: they must be parameters of
`pdjax.forward`, so that all targets run in one vmapped call), the measured perforation radius and/or
back-face deflection (metres), and their standard uncertainties.

Besides the radius and the deflection, a target can give the ejected fraction (of the plate's nodes,
or mass, moved out of its thickness: a weighed plate), the mean damage (`pdjax.metrics`) and the
absorbed energy (J: the indenter's work on the plate, `pdjax.forward.Outcome`; for a projectile, the
kinetic energy it lost); benchmarks/ensemble_floor.py measures what each adds (docs/calibration.md).

An omitted radius uncertainty defaults to the metric's resolution on the lattice: one lattice column
(area a^2) more or less open changes r = sqrt(n a^2 / pi) by a^2 / (2 pi r).  An omitted deflection
uncertainty defaults to 5 % of the measured value (so does an energy's), that of a fraction to one
node in N.  With an impact-point ensemble, an omitted sigma is at least the ensemble's standard error
(`inverse.calibrate.Objective.set_model_scatter`).  They weight the residuals (r_pred - r_meas) / sigma.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

from pdjax.forward import PARAMETERS

# what a target can measure, with the field of its sigma, in the order of the residual rows
SIGMA_FIELD = {"perforation_radius": "radius_sigma", "back_face_deflection": "deflection_sigma",
               "ejected_fraction": "ejected_sigma", "mean_damage": "damage_sigma",
               "absorbed_energy": "energy_sigma"}
METRICS = tuple(SIGMA_FIELD)
LENGTHS = ("perforation_radius", "back_face_deflection")  # metres
ENERGIES = ("absorbed_energy",)  # joules; the others are fractions


@dataclass(frozen=True)
class Target:
    """One measurement: ``overrides`` (parameter -> value for this experiment), any of the measured
    ``perforation_radius`` and ``back_face_deflection`` (m), ``ejected_fraction`` and ``mean_damage``
    (0..1), ``absorbed_energy`` (J), their uncertainties ``radius_sigma``, ``deflection_sigma`` (m),
    ``ejected_sigma``, ``damage_sigma`` and ``energy_sigma`` (J) (None: the defaults of the module
    doc) and a ``label`` for printing."""

    overrides: Mapping[str, float] = field(default_factory=dict)
    perforation_radius: float | None = None
    back_face_deflection: float | None = None
    radius_sigma: float | None = None
    deflection_sigma: float | None = None
    label: str = ""
    ejected_fraction: float | None = None
    mean_damage: float | None = None
    ejected_sigma: float | None = None
    damage_sigma: float | None = None
    absorbed_energy: float | None = None
    energy_sigma: float | None = None

    def __post_init__(self):
        where = f"target '{self.label}'" if self.label else "target"
        for k, v in self.overrides.items():
            if k not in PARAMETERS:
                raise KeyError(f"{where}: '{k}' is not a parameter pdjax can vary between targets; "
                               f"allowed: {', '.join(PARAMETERS)}")
            _number(f"{where}: {k}", v)
        if all(getattr(self, m) is None for m in METRICS):
            raise ValueError(f"{where}: give perforation_radius (metres) and/or any of {', '.join(METRICS[1:])}")
        for name in METRICS:
            v = getattr(self, name)
            unbounded = name in LENGTHS or name in ENERGIES
            unit = "metres" if name in LENGTHS else "joules" if name in ENERGIES else "a fraction"
            if v is not None and not (_number(f"{where}: {name}", v) >= 0 and (unbounded or v <= 1)):
                raise ValueError(f"{where}: {name} = {v!r}: must be >= 0" + ("" if unbounded else " and <= 1")
                                 + f" ({unit})")
        for name in ENERGIES:  # their default sigma is relative: it needs a value > 0
            sig = SIGMA_FIELD[name]
            if getattr(self, name) is not None and getattr(self, sig) is None and not getattr(self, name) > 0:
                raise ValueError(f"{where}: {name} = {getattr(self, name)!r} without {sig}: give {sig} (J); the "
                                 "default, 5 % of the value, needs a value > 0")
        for name in SIGMA_FIELD.values():
            v = getattr(self, name)
            if v is not None and not (_number(f"{where}: {name}", v) > 0):
                raise ValueError(f"{where}: {name} = {v!r}: must be > 0, or left out for the default")

    def describe(self) -> str:
        ov = ", ".join(f"{k} = {v:g}" for k, v in self.overrides.items())
        return self.label or ov or "scene values"


def _number(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise ValueError(f"{name} = {v!r}: must be a finite number")
    return float(v)


def sigmas(targets: Sequence[Target], spacing: float, nodes: int | None = None) -> list[tuple[int, str, float, float]]:
    """The residual rows: (target index, metric, measured value, sigma), metric by metric in the order
    of METRICS (radius rows first); ``nodes``, the plate's node count, sets a fraction's default sigma."""
    rows = []
    for metric, sig in SIGMA_FIELD.items():
        for i, t in enumerate(targets):
            value = getattr(t, metric)
            if value is None:
                continue
            s = getattr(t, sig)
            if s is None:
                if metric == "perforation_radius":
                    s = spacing**2 / (2 * math.pi * value) if value > 0 else spacing / math.sqrt(math.pi)
                elif metric == "back_face_deflection":
                    s = 0.05 * value if value > 0 else 0.01 * spacing
                elif metric in ENERGIES:  # > 0: Target checks it
                    s = 0.05 * value
                elif nodes is None:
                    raise ValueError(f"target {i + 1}: {metric} without {sig} needs the node count (nodes=) for "
                                     "its default sigma, one node in N")
                else:
                    s = 1.0 / nodes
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
