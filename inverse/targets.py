"""What a calibration is fitted to: measured metrics, each at its own values of the varied parameters.

A `Target` is one experiment (or one trusted simulation): the parameters that differ between
experiments (``overrides``, for instance ``{"speed": 200.0}``: they must be parameters of
`pdjax.forward`, so that all targets run in one vmapped call), the measured perforation radius and/or
back-face deflection (metres), and their standard uncertainties.

The deflection can be the back face's at the read-out (``back_face_deflection``), its peak over the run
(``peak_deflection``, what a high-speed camera or a witness plate records) or its permanent deflection
(``permanent_deflection``, the mean over the run's last half: the shape a ringing plate rings about);
the last two follow every node at every step (`pdjax.deflection`).  Besides the radius and the
deflections, a target can give the ejected fraction (of the plate's nodes,
or mass, moved out of its thickness: a weighed plate), the mean damage (`pdjax.metrics`) and the
absorbed energy (J: the indenter's work on the plate, `pdjax.forward.Outcome`; for a projectile, the
kinetic energy it lost); studies/impact-point-ensemble/ensemble_floor.py measures what each adds (its
README.md).

A target can also give the absorbed energy as a series, ``absorbed_energy_history`` (J, the indenter's
work so far at each of ``history_steps``, time steps of the scene's dt: t / dt for a record in
seconds), what an instrumented projectile's velocity or a load cell's force record integrates to.  Its
residual rows are the work done in each window between consecutive steps (the first from step 0): the
increments carry the history's information once each, where the running totals would repeat the early
windows' error in every later row.  The windows are chosen by whoever gives the series; the work is
done while the sphere goes through the plate (`pdjax.forward.hole_steps`), and windows after it hold
little but noise.

An omitted radius uncertainty defaults to the metric's resolution on the lattice: one lattice column
(area a^2) more or less open changes r = sqrt(n a^2 / pi) by a^2 / (2 pi r).  An omitted deflection
uncertainty defaults to 5 % of the measured value (so does an energy's), that of a fraction to one
node in N, that of a window of the energy history to 0.1 % of the series' largest value (the members
of an ensemble agree to 2e-5 of it on the elastic loading, and their spread, which joins it, is
0.3-1.5 % of it in the windows of breaking: studies/impact-point-ensemble/ensemble_floor.json).  With an
impact-point ensemble, an omitted sigma is at least the ensemble's standard error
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
               "absorbed_energy": "energy_sigma", "absorbed_energy_history": "history_sigma",
               "peak_deflection": "peak_sigma", "permanent_deflection": "permanent_sigma"}
METRICS = tuple(SIGMA_FIELD)
FOLLOWED = ("peak_deflection", "permanent_deflection")  # need the deflection followed at every step (pdjax.deflection)
DEFLECTIONS = ("back_face_deflection",) + FOLLOWED
LENGTHS = ("perforation_radius",) + DEFLECTIONS  # metres
ENERGIES = ("absorbed_energy",)  # joules; the others are fractions
SERIES = ("absorbed_energy_history",)  # joules, one residual row per window of history_steps
# with sharp residuals, the metrics whose smooth slope steers a fitted trend: the radius's follows the sharp one's
# sign (docs/differentiable.md, studies/smooth-gradients/README.md); the ejected fraction's is 12-140x too steep
# with the other sign at 300-400 m/s (studies/second-observable/README.md); the peak deflection's is 1.5-160x too
# flat and of the other sign at s00 = 0.007 (studies/deflection/peak_slopes.py, 250 m/s on the reduced plate); the
# others are unmeasured
PRIOR_METRICS = ("perforation_radius",)
HISTORY_SIGMA = 1e-3  # default sigma of a history window, relative to the series' largest |value|


@dataclass(frozen=True)
class Target:
    """One measurement: ``overrides`` (parameter -> value for this experiment), any of the measured
    ``perforation_radius`` and ``back_face_deflection`` (m), ``ejected_fraction`` and ``mean_damage``
    (0..1), ``absorbed_energy`` (J), their uncertainties ``radius_sigma``, ``deflection_sigma`` (m),
    ``ejected_sigma``, ``damage_sigma`` and ``energy_sigma`` (J) (None: the defaults of the module
    doc) and a ``label`` for printing; ``absorbed_energy_history`` (J) at ``history_steps`` with
    ``history_sigma`` (J, one for every window or one per window) is the series of the module doc;
    ``peak_deflection`` and ``permanent_deflection`` (m, `pdjax.metrics`: the back face's largest
    deflection over the run, and its mean over the run's last half) with ``peak_sigma`` and
    ``permanent_sigma`` (m)."""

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
    absorbed_energy_history: Sequence[float] | None = None
    history_steps: Sequence[int] | None = None
    history_sigma: float | Sequence[float] | None = None
    peak_deflection: float | None = None
    permanent_deflection: float | None = None
    peak_sigma: float | None = None
    permanent_sigma: float | None = None

    def __post_init__(self):
        where = f"target '{self.label}'" if self.label else "target"
        _check_history(self, where)
        for k, v in self.overrides.items():
            if k not in PARAMETERS:
                raise KeyError(f"{where}: '{k}' is not a parameter pdjax can vary between targets; "
                               f"allowed: {', '.join(PARAMETERS)}")
            _number(f"{where}: {k}", v)
        if all(getattr(self, m) is None for m in METRICS):
            raise ValueError(f"{where}: give perforation_radius (metres) and/or any of {', '.join(METRICS[1:])}")
        for name in METRICS:
            if name in SERIES:  # _check_history
                continue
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
            if name == "history_sigma":  # _check_history
                continue
            if v is not None and not (_number(f"{where}: {name}", v) > 0):
                raise ValueError(f"{where}: {name} = {v!r}: must be > 0, or left out for the default")

    def describe(self) -> str:
        ov = ", ".join(f"{k} = {v:g}" for k, v in self.overrides.items())
        return self.label or ov or "scene values"


    def windows(self) -> list[tuple[int, int]]:
        """The energy history's windows (step before, step after): the residual rows it gives, in order."""
        if self.history_steps is None:
            return []
        steps = [0, *self.history_steps]
        return list(zip(steps[:-1], steps[1:]))


def _check_history(t: Target, where: str) -> None:
    """Validate the energy history's three fields and store them as tuples (a frozen Target holds no lists)."""
    series, steps, sigma = t.absorbed_energy_history, t.history_steps, t.history_sigma
    if series is None:
        for name, v in (("history_steps", steps), ("history_sigma", sigma)):
            if v is not None:
                raise ValueError(f"{where}: {name} = {v!r} without absorbed_energy_history: give the series "
                                 "(J, the indenter's work at each of history_steps) or leave it out")
        return
    allowed = "a list of numbers, the indenter's work (J) at each of history_steps"
    if isinstance(series, (str, bytes)) or not isinstance(series, Sequence) or not series:
        raise ValueError(f"{where}: absorbed_energy_history = {series!r}: must be {allowed}")
    series = tuple(_number(f"{where}: absorbed_energy_history[{k}]", v) for k, v in enumerate(series))
    if steps is None:
        raise ValueError(f"{where}: absorbed_energy_history needs history_steps: the time step (of the scene's dt) "
                         "at which each value is taken, e.g. history_steps = [28, 56, 84]")
    if isinstance(steps, (str, bytes)) or not isinstance(steps, Sequence) or len(steps) != len(series):
        raise ValueError(f"{where}: history_steps = {steps!r}: must be a list of {len(series)} steps, one per value "
                         "of absorbed_energy_history")
    for k, s in enumerate(steps):
        if isinstance(s, bool) or not isinstance(s, int) or s < 1:
            raise ValueError(f"{where}: history_steps[{k}] = {s!r}: must be a positive integer (a time step)")
        if k and s <= steps[k - 1]:
            raise ValueError(f"{where}: history_steps[{k}] = {s!r}: must be larger than history_steps[{k - 1}] = "
                             f"{steps[k - 1]!r} (the steps increase)")
    if sigma is not None:
        many = isinstance(sigma, Sequence) and not isinstance(sigma, (str, bytes))
        if many and len(sigma) != len(series):
            raise ValueError(f"{where}: history_sigma = {sigma!r}: must be one number (J, every window) or a list of "
                             f"{len(series)}, one per window")
        sigma = tuple(sigma) if many else sigma
        for k, v in enumerate(sigma if many else (sigma,)):
            name = f"history_sigma[{k}]" if many else "history_sigma"
            if not _number(f"{where}: {name}", v) > 0:
                raise ValueError(f"{where}: {name} = {v!r}: must be > 0 (J), or left out for the default")
    object.__setattr__(t, "absorbed_energy_history", series)
    object.__setattr__(t, "history_steps", tuple(int(s) for s in steps))
    object.__setattr__(t, "history_sigma", sigma)


def _number(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise ValueError(f"{name} = {v!r}: must be a finite number")
    return float(v)


def sigmas(targets: Sequence[Target], spacing: float, nodes: int | None = None) -> list[tuple[int, str, float, float]]:
    """The residual rows: (target index, metric, measured value, sigma), metric by metric in the order
    of METRICS (radius rows first), an energy history's windows in the order of `Target.windows`;
    ``nodes``, the plate's node count, sets a fraction's default sigma."""
    rows = []
    for metric, sig in SIGMA_FIELD.items():
        for i, t in enumerate(targets):
            value = getattr(t, metric)
            if value is None:
                continue
            if metric in SERIES:
                rows += _history_rows(i, t)
                continue
            s = getattr(t, sig)
            if s is None:
                if metric == "perforation_radius":
                    s = spacing**2 / (2 * math.pi * value) if value > 0 else spacing / math.sqrt(math.pi)
                elif metric in DEFLECTIONS:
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


def _history_rows(i: int, t: Target) -> list[tuple[int, str, float, float]]:
    """One row per window: the work done in it (J) and its sigma."""
    w = (0.0, *t.absorbed_energy_history)
    sig = t.history_sigma
    if sig is None:
        sig = HISTORY_SIGMA * max(abs(v) for v in w) or HISTORY_SIGMA
    sig = sig if isinstance(sig, tuple) else (sig,) * (len(w) - 1)
    return [(i, "absorbed_energy_history", float(b - a), float(s)) for a, b, s in zip(w[:-1], w[1:], sig)]


def row_names(targets: Sequence[Target], rows) -> list[str]:
    """What each residual row measures, for printing: the metric, a history window with its steps."""
    windows = iter(history_bounds(targets))  # the history rows' windows, in row order
    return [f"work, steps {'-'.join(map(str, next(windows)))}" if m in SERIES else m for _, m, *_ in rows]


def history_bounds(targets: Sequence[Target]) -> list[tuple[int, int]]:
    """(step before, step after) of every history row, in the order of `sigmas`."""
    return [w for t in targets for w in t.windows()]


def last_history_step(targets: Sequence[Target]) -> int:
    """The latest step any target's energy history needs (0: none has one)."""
    return max((t.history_steps[-1] for t in targets if t.history_steps), default=0)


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
