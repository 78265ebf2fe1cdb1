"""Global before local: the misfit over a box of the parameters in one batched call, then a local fit from
each basin of it that fits (issue 31).

The sharp radius moves by whole lattice columns, so its misfit has false minima, and a local walk stays in
the one it starts in.  `survey` runs the residual model at a space-filling set of points (Halton) over a
box around the start, all of them in one batched call; `starts` picks the best point and the best of each
other basin whose loss comes near it; `search` fits locally (`inverse.calibrate`) from each, and returns
the best fit with every basin's in ``settings["basins"]``, saying when more than one fits within the noise.

    res = inverse.search(smooth, targets, {"s00": 0.0044, "alpha": 0.325}, reference=sharp)
    res.settings["basins"]        # each basin's fit: start, parameters, sigmas, loss
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np

from inverse import transforms
from inverse.calibrate import Objective, Result, calibrate, map_uncertainty
from pdjax.impact_points import halton

DEFAULT_POINTS = 24  # with the start: 25 points, 75 runs of three targets
MAX_BASINS = 3
SEPARATION = 0.2  # two points closer than this in the box's unit coordinates lie in one basin
SCALE = 2.0  # an unbounded scale parameter (s00, ...) is surveyed from start / SCALE to start x SCALE
ALPHA_BOX = (0.0, 0.5)  # alpha beyond 0.5 makes s0 fall below zero at stretches under 2 s00


def default_box(name: str, start: float, bounds: tuple[float, float]) -> tuple[float, float]:
    """Where the survey looks for ``name``: alpha over ALPHA_BOX, a parameter bounded on both sides
    over its bounds, any other from start / SCALE to start x SCALE (within its bounds)."""
    lo, hi = bounds
    if name == "alpha":
        return max(lo, ALPHA_BOX[0]), min(hi, ALPHA_BOX[1])
    if math.isfinite(lo) and math.isfinite(hi):
        return lo, hi
    a, b = sorted((start / SCALE, start * SCALE)) if start != 0 else (-1.0, 1.0)
    return max(lo, a), min(hi, b)


PRIMES = (2, 3, 5, 7, 11, 13, 17, 19)


@dataclass
class Survey:
    """The misfit at ``points`` (physical parameters; the start first): their ``losses`` (inf where a run
    blew up), ``unit`` coordinates in the box (log-scaled for positive scale parameters)."""

    names: list[str]
    box: dict[str, tuple[float, float]]
    points: list[dict[str, float]]
    unit: np.ndarray
    losses: np.ndarray
    wall_s: float

    def to_dict(self) -> dict:
        return {"names": self.names, "box": {k: list(v) for k, v in self.box.items()}, "points": self.points,
                "losses": [float(x) for x in self.losses], "wall_s": self.wall_s}

    def describe(self) -> str:
        i = int(np.argmin(self.losses))
        where = ", ".join(f"{n} {self.points[i][n]:.5g}" for n in self.names)
        span = "; ".join(f"{n} {a:.4g}-{b:.4g}" for n, (a, b) in self.box.items())
        return (f"survey: {len(self.points)} points over {span} in one batched call [{self.wall_s:.1f} s]; "
                f"best loss {self.losses[i]:.4g} at {where}")


def _logscale(name: str, box: tuple[float, float]) -> bool:
    return name != "alpha" and box[0] > 0


def survey_points(names: Sequence[str], box: Mapping[str, tuple[float, float]], start: Mapping[str, float],
                  n: int) -> tuple[list[dict], np.ndarray]:
    """The start, then n Halton points (bases 2, 3, 5, ... from index 1) over the box: (physical points,
    unit coordinates [n + 1, d])."""
    if len(names) > len(PRIMES):
        raise ValueError(f"a survey of {len(names)} parameters: at most {len(PRIMES)}")

    def to_unit(name, x):
        a, b = box[name]
        if _logscale(name, box[name]):
            return (math.log(x) - math.log(a)) / (math.log(b) - math.log(a))
        return (x - a) / (b - a)

    def from_unit(name, u):
        a, b = box[name]
        return a * (b / a) ** u if _logscale(name, box[name]) else a + u * (b - a)

    unit = [[to_unit(k, float(start[k])) for k in names]]
    unit += [[halton(i, PRIMES[d]) for d in range(len(names))] for i in range(1, n + 1)]
    points = [{k: (float(start[k]) if j == 0 else from_unit(k, u[d])) for d, k in enumerate(names)}
              for j, u in enumerate(unit)]
    return points, np.asarray(unit)


def survey(objective: Objective, start: Mapping[str, float], box: Mapping[str, tuple[float, float]] | None = None,
           points: int = DEFAULT_POINTS) -> Survey:
    """The loss 0.5 |r|^2 of ``objective`` (its residual model, each target at its first impact point)
    at the start and ``points`` Halton points over ``box`` (default `default_box` per parameter), all
    in one batched call."""
    names, bnd = objective.names, objective.bounds
    box = {n: tuple(box[n]) if box and n in box else default_box(n, float(start[n]), (bnd[n].lower, bnd[n].upper))
           for n in names}
    for n, (a, b) in box.items():
        if not a < b:
            raise ValueError(f"survey box of {n}: ({a:g}, {b:g}) is empty; give lower < upper inside its bounds")
    pts, unit = survey_points(names, box, start, points)
    t0 = time.perf_counter()
    zs = [transforms.to_unconstrained(p, bnd) for p in pts]
    r, ok = objective.evaluate_many(zs)
    losses = np.where(ok & np.all(np.isfinite(r), axis=1), 0.5 * np.sum(r ** 2, axis=1), np.inf)
    return Survey(list(names), box, pts, unit, losses, time.perf_counter() - t0)


def starts(sv: Survey, max_basins: int = MAX_BASINS, separation: float = SEPARATION,
           exclude: Sequence[int] = ()) -> list[int]:
    """Indices of the points to fit from: the best, then, best first, each point farther than
    ``separation`` (unit coordinates) from every one picked, while its loss is at most twice the best's
    plus the 95 % chi^2 range of the parameters (what a basin's floor could still come down to).
    ``exclude``: points fitted from already (the start, after a first fit from it)."""
    from scipy.stats import chi2

    order = [int(i) for i in np.argsort(sv.losses) if np.isfinite(sv.losses[i])]
    if not order:
        raise ValueError("every survey point blew up: narrow the box or reduce run.dt")
    best = float(sv.losses[order[0]])
    cut = 2.0 * best + 0.5 * chi2.ppf(0.95, len(sv.names))
    picks: list[int] = []
    for i in order:
        if sv.losses[i] > cut or len(picks) == max_basins:
            break
        if i not in exclude and all(np.linalg.norm(sv.unit[i] - sv.unit[j]) > separation for j in picks):
            picks.append(i)
    return picks


def misfit_limit(m: int, n: int) -> float:
    """The largest loss of a fit within the noise: 0.5 x the 95 % quantile of chi^2 with m - n degrees of
    freedom (m residual rows, n parameters; m <= n: 0.02, an exact fit)."""
    from scipy.stats import chi2

    return 0.5 * float(chi2.ppf(0.95, m - n)) if m > n else 0.02


def misfit(result: Result) -> str | None:
    """Why a local fit's answer may be a false basin, or None: its loss above `misfit_limit` (an exact fit
    missed where m <= n), what `survey = "auto"` runs the global stage for."""
    m, n = len(result.rows), len(result.names)
    limit = misfit_limit(m, n)
    if np.isfinite(result.loss) and result.loss <= limit:
        return None
    within = (f"{limit:.3g}, the 95 % range of chi^2 with {m - n} degree{'s' * (m - n != 1)} of freedom" if m > n else
              f"{limit:.3g}: {m} rows for {n} parameters fit exactly")
    return f"the local fit's loss {result.loss:.4g} is above {within}; it may sit in a false basin"


def _basin(res: Result, start: Mapping[str, float], survey_loss: float) -> dict:
    return {"start": dict(start), "survey_loss": survey_loss, "params": dict(res.params), "stderr": dict(res.stderr),
            "loss": float(res.loss), "converged": bool(res.converged), "reason": res.reason,
            "iterations": res.iterations, "wall_s": res.wall_s}


def fits_within_noise(basins: Sequence[dict], n_params: int) -> list[int]:
    """The basins whose loss is within the 95 % chi^2 range of n parameters of the lowest (0.5 chi2:
    3.0 for two) and whose fit lies more than 2 sigma (its own or the best's) from the best's in some
    parameter: other answers the data cannot rule out.  The best basin first."""
    from scipy.stats import chi2

    order = sorted(range(len(basins)), key=lambda i: basins[i]["loss"])
    best = basins[order[0]]
    keep = [order[0]]
    for i in order[1:]:
        b = basins[i]
        if b["loss"] > best["loss"] + 0.5 * chi2.ppf(0.95, n_params):
            continue
        apart = any(abs(b["params"][n] - best["params"][n]) > 2 * max(b["stderr"][n], best["stderr"][n])
                    for n in best["params"])
        if apart and all(any(abs(b["params"][n] - basins[j]["params"][n]) > 2 * max(b["stderr"][n],
                                                                                      basins[j]["stderr"][n])
                             for n in b["params"]) for j in keep):
            keep.append(i)
    return keep


def search(forward, targets, init: Mapping[str, float], optimizer=None, *, bounds=None, box=None,
           points: int = DEFAULT_POINTS, max_basins: int = MAX_BASINS, jacobian: str = "forward",
           reference=None, impact_points="scene", callback: Callable | None = None,
           log: Callable[[str], None] | None = None, objective: Objective | None = None,
           first: Result | None = None, **options) -> Result:
    """`survey` the box around ``init``, then `inverse.calibrate` from each of its `starts` (``options``:
    calibrate's keywords), all through one `Objective` (compiled once; ``objective``: one built
    before).  Returns the fit with the lowest loss; its ``settings["survey"]`` holds the map,
    ``settings["basins"]`` every basin's fit, and ``settings["within_noise"]`` the basins (indices) that
    fit as well within the noise, best first: more than one means the data admit several answers
    (`inverse.report.summary` lists them), and the reported covariance then spans all of them
    (`spanning_covariance`; the best basin's own is kept in ``settings["basin_covariance"]``).  With
    ``uncertainty = "map"`` (or "auto" on a rough loss) only the basins reported, the best and those
    within the noise, are mapped (`map_uncertainty`); the others keep their linearised sigmas.

    first: a fit from ``init`` made before through ``objective`` (`survey = "auto"`: the local fit whose
    loss `misfit` questions); it is basin 1, it counts towards ``max_basins``, and the start is not fitted
    from again.  A survey point near its answer still is: from the corner s00 x 0.7, alpha 0.45 of
    examples/twin.toml the first fit stops at alpha 0.43, while a fit from the survey's best point
    nearby (alpha 0.41) reaches the truth (studies/calibration-survey/README.md)."""
    names = sorted(init)
    bnd = transforms.bounds_for(names, bounds)
    obj = objective if objective is not None else Objective(forward, targets, names, bnd, jacobian, reference,
                                                            impact_points)
    if options.get("size_contact", True) and objective is None:
        obj.resize(init)
    sv = survey(obj, init, box, points)
    done = [] if first is None else [0]  # point 0 is the start
    picks = starts(sv, max_basins - len(done), exclude=done)
    if log is not None:
        log(sv.describe() + f"; {len(picks)} {'more ' if first else ''}basin{'s' if len(picks) != 1 else ''} to fit")
    basins, results = [], []
    if first is not None:
        obj.scatter_fixed = True  # the new basins' losses in the first fit's sigmas
        results.append(first)
        basins.append(_basin(first, init, float(sv.losses[0])))
    for k, i in enumerate(picks):
        start = sv.points[i]
        if log is not None and len(picks) + len(done) > 1:
            log(f"basin {k + 1 + len(done)} of {len(picks) + len(done)}: from "
                + ", ".join(f"{n} {start[n]:.5g}" for n in names) + f" (survey loss {sv.losses[i]:.4g})")
        res = calibrate(forward, targets, start, optimizer, bounds=bounds, jacobian=jacobian, reference=reference,
                        impact_points=impact_points, callback=callback, objective=obj,
                        **dict(options, map_below=-math.inf))  # mapped below, if it is reported
        obj.scatter_fixed = True  # every later basin's loss in the sigmas of the first: comparable losses
        results.append(res)
        basins.append(_basin(res, start, float(sv.losses[i])))
    best = min(range(len(results)), key=lambda j: results[j].loss)
    near = fits_within_noise(basins, len(names))
    for k in sorted({best, *near}):  # the basins reported get their maps; the others keep linearised sigmas
        results[k] = map_uncertainty(results[k], obj, callback)
        basins[k]["stderr"] = dict(results[k].stderr)
    res = results[best]
    res.settings.update(survey=sv.to_dict(), basins=basins, best_basin=best, within_noise=near,
                        basin_covariance=np.asarray(res.covariance).tolist())
    if len(near) > 1:  # the data do not decide between them: the uncertainty spans every one
        res.covariance = spanning_covariance([results[k] for k in near], res.params, names)
        res.stderr = {n: float(math.sqrt(res.covariance[i, i])) for i, n in enumerate(names)}
    res.wall_s = sv.wall_s + sum(r.wall_s for r in results)
    return res


def spanning_covariance(fits: Sequence[Result], centre: Mapping[str, float], names: Sequence[str]) -> np.ndarray:
    """The covariance about ``centre`` of an equal mixture of the fits (each a Gaussian at its estimate
    with its covariance): the mean of C_b + d_b d_b^T with d_b the fit's offset from the centre.  Where
    several basins fit within the noise, the truth may lie in any of them, and this is what covers it."""
    total = np.zeros((len(names), len(names)))
    for f in fits:
        d = np.array([f.params[n] - centre[n] for n in names])
        total += np.asarray(f.covariance, float) + np.outer(d, d)
    return total / len(fits)
