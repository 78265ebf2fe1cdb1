"""A calibration file, fitted: the one entry point that ``pdjax calibrate``, the notebooks and the
studies' scripts share, so that each of them honours every field of the file.

    spec = inverse.load_spec("examples/twin.toml")
    result = inverse.fit(spec, log=print)       # what `pdjax calibrate examples/twin.toml` runs
    inverse.save(result, spec)                  # to the file's output.history and output.plot

`build_models` gives the forwards the file asks for (the smooth model whose Jacobian steers the fit, the
sharp model whose radii are the residuals); `fit` builds them unless given, runs the sharp model until
the holes settle where ``residual_steps = "settled"``, and fits.  docs/calibration-file.md lists the fields.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from inverse.calibrate import Iteration, Result
from inverse.spec import Spec, default_steps, residual_horizon
from inverse.targets import FOLLOWED, Target
from inverse.targets import thetas as target_thetas


class SettlingWarning(UserWarning):
    """A target's hole still changed at the residual model's cap: its residual is read before it settles."""


@dataclass(frozen=True)
class Models:
    """The forwards of a calibration file (`pdjax.forward.Forward`s).

    jacobian: the smooth model, whose Jacobian steers the fit (and whose predictions are the residuals
    with ``residuals = "smooth"``); residuals: the sharp model (LAMMPS's semantics) with ``residuals =
    "sharp"``, else None; settling: where each target's hole settled (`pdjax.forward.Settling`) once the
    sharp model has been run to settle (``residual_steps = "settled"``), else None."""

    jacobian: object
    residuals: object | None = None
    settling: object | None = None

    def __iter__(self):  # ``fwd, ref = inverse.build_models(spec)``
        return iter((self.jacobian, self.residuals))


def build_models(spec: Spec) -> Models:
    """The smooth and (with ``residuals = "sharp"``) the sharp forward of a calibration file, over the
    file's horizons (``steps``, ``residual_steps``), gradient mode and calibrated parameters."""
    import pdjax
    from pdjax import smooth_metrics
    from pdjax.forward import make_forward

    sim = pdjax.setup(spec.scene)
    steps = spec.steps or default_steps(spec.scene, spec.targets)
    alpha = True if "alpha" in spec.init else None
    followed = any(getattr(t, m) is not None for t in spec.targets for m in FOLLOWED)  # else nothing carries them
    fwd = make_forward(sim, steps=steps, damage="smooth", alpha=alpha, gradient=spec.gradient, deflection=followed)
    ref = None
    if spec.residuals == "sharp":
        ref = make_forward(sim, steps=residual_horizon(spec)[0], damage="sharp", alpha=alpha,
                           temperatures=smooth_metrics.Temperatures(0.0, 0.0, 0.0), deflection=followed)
    return Models(fwd, ref)


def settle(spec: Spec, models: Models, targets: Sequence[Target] | None = None,
           log: Callable[[str], None] | None = None) -> Models:
    """``models`` with the sharp model's horizon where every target's hole has settled at the file's
    start (``residual_steps = "settled"``; `pdjax.forward.Forward.settle`, which also sizes its contact
    list); unchanged for any other ``residual_steps``, for smooth residuals, or once settled.  A hole
    still changing at the cap warns (`SettlingWarning`, or a "WARNING:" line to ``log``)."""
    if models.residuals is None or spec.residual_steps != "settled" or models.settling is not None:
        return models
    t0 = time.perf_counter()
    cap, earliest = residual_horizon(spec)
    ref = models.residuals
    first = None if spec.impact_points == "scene" else ref.impact_centers(1)  # each target's first impact point
    thetas = target_thetas(spec.init, list(spec.targets if targets is None else targets), first)
    ref, settling = ref.settle(thetas, cap=cap, earliest=earliest)
    _say(log, f"residual horizon: {settling.describe()} [{time.perf_counter() - t0:.1f} s]")
    if not settling.settled:
        message = (f"a hole still changed at step {cap} (the scene's run.steps): its residual is read before it "
                   "settles; raise run.steps with --set run.steps=N")
        if log is None:
            warnings.warn(message, SettlingWarning, stacklevel=2)
        else:
            log(f"WARNING: {message}")
    return Models(models.jacobian, ref, settling)


def describe(spec: Spec, models: Models, targets: Sequence[Target] | None = None) -> str:
    """One line: what is calibrated against what, by which models and optimiser."""
    fwd, ref = models
    steps = fwd.steps
    horizons = (f"residuals of the sharp model over {ref.steps} steps, Jacobian of the smooth one over {steps}"
                if ref is not None else f"residuals and Jacobian of the smooth model over {steps} steps")
    k = spec.impact_points
    points = ("the scene's impact point" if k == "scene" else
              f"the mean over {k} impact point{'s' if k > 1 else ''} at sub-lattice offsets (pdjax.impact_points)")
    n = len(spec.targets if targets is None else targets)
    return (f"calibrating {', '.join(sorted(spec.init))} of scene {spec.scene.name} ({fwd.model.n} nodes) against "
            f"{n} targets, each {points}: {horizons} (w = {spec.scene.damage.width:g}, {spec.gradient} gradient, "
            f"{spec.jacobian} mode); {spec.optimizer['method']}")


def fit(spec: Spec, *, models: Models | None = None, targets: Sequence[Target] | None = None,
        max_iter: int | None = None, callback: Callable[[Iteration], None] | None = None,
        log: Callable[[str], None] | None = None) -> Result:
    """Fit a calibration file (`inverse.load_spec`) as ``pdjax calibrate`` does: its parameters, start,
    bounds, models and horizons (``residual_steps = "settled"`` included), impact points, the global stage
    (``survey``: `inverse.search`), optimiser and its options.  ``models`` (default `build_models(spec)`) reuses forwards built before; ``targets``
    and ``max_iter`` replace the file's; ``callback(iteration)`` after every evaluation; ``log`` gets the
    lines ``pdjax calibrate`` prints before the first iteration (None: silent).  Returns the
    `inverse.Result`, whose ``settings`` also name the scene, the file, its truth and ``residual_steps``
    (``residual_rule``; ``residual_steps`` is the horizon it gave); raises
    `inverse.CalibrationError` or `pdjax.forward.ForwardError` if the fit stops."""
    from inverse.calibrate import calibrate
    from inverse.survey import search

    targets = list(spec.targets if targets is None else targets)
    models = settle(spec, build_models(spec) if models is None else models, targets, log)
    _say(log, describe(spec, models, targets))
    opt = spec.optimizer
    options = dict(bounds=spec.bounds or None, max_iter=opt["max_iter"] if max_iter is None else max_iter,
                   tol=opt.get("tol", 1e-3), loss_tol=opt.get("loss_tol", 0.0), jacobian=spec.jacobian,
                   jacobian_every=opt["jacobian_every"], roughness=opt.get("roughness", 0.02), rank=opt["rank"],
                   callback=callback, reference=models.residuals, impact_points=spec.impact_points,
                   uncertainty=opt["uncertainty"])
    if spec.survey == "auto":
        res = _local_then_global(spec, models, targets, options, log)
    elif spec.survey > 0:  # global before local
        res = search(models.jacobian, targets, spec.init, spec.make_optimizer(), points=spec.survey, log=log,
                     **options)
    else:
        res = calibrate(models.jacobian, targets, spec.init, spec.make_optimizer(), **options)
    res.settings.update(scene=spec.scene.name, file=str(spec.path), truth=dict(spec.truth),
                        residual_rule=spec.residual_steps)
    if models.settling is not None:
        res.settings["settling"] = models.settling.describe()
    return res


def _local_then_global(spec: Spec, models: Models, targets: Sequence[Target], options: dict, log) -> Result:
    """``survey = "auto"``: one local fit from the start; if its loss says it missed (`inverse.survey.misfit`),
    the global stage from there, through the same compiled objective, the first fit one of its basins."""
    from inverse import transforms
    from inverse.calibrate import Objective, calibrate
    from inverse.survey import DEFAULT_POINTS, misfit, misfit_limit, search

    names = sorted(spec.init)
    obj = Objective(models.jacobian, targets, names, transforms.bounds_for(names, options["bounds"]),
                    spec.jacobian, models.residuals, spec.impact_points)
    first = calibrate(models.jacobian, targets, spec.init, spec.make_optimizer(), objective=obj,
                      map_below=misfit_limit(len(obj.rows), len(names)), **options)  # a miss: mapped if kept
    why = misfit(first)
    if why is None:
        first.settings["global_stage"] = (f"not needed: the local fit's loss {first.loss:.4g} is within the 95 % range "
                                          "of chi^2 (survey = \"auto\")")
        return first
    _say(log, f"{why}; the global stage follows (survey = \"auto\": {DEFAULT_POINTS} points)")
    res = search(models.jacobian, targets, spec.init, spec.make_optimizer(), points=DEFAULT_POINTS, log=log,
                 objective=obj, first=first, **options)
    res.settings["global_stage"] = why
    return res


def check_outputs(spec: Spec, history: str | Path | None = None, plot: str | Path | None = None) -> tuple[Path, Path]:
    """(history, plot): the paths `save` will write (default the file's ``[output]``), checked before a
    fit so that a finished fit is not lost to a path that cannot be written or of the wrong kind (JSON
    into a .h5 name), nor overwrites a file the calibration reads: the file itself or its scene file
    (`pdjax.paths.PathError` names the field)."""
    from inverse.spec import check_output_name
    from pdjax.paths import output_file

    inputs = list(spec.inputs) or [spec.path]
    h_what = "output.history" if history is None else "--history"
    p_what = "output.plot" if plot is None else "--plot"
    h_path, p_path = spec.history if history is None else history, spec.plot if plot is None else plot
    for path, what, key in ((h_path, h_what, "history"), (p_path, p_what, "plot")):
        if str(path).strip() and Path(path).is_dir():  # first: output_file's example is a run's .h5 name
            check_output_name(path, what, key)
    h = output_file(h_path, h_what, inputs=inputs)
    p = output_file(p_path, p_what, inputs=inputs, others=[(h_what, h)])
    check_output_name(h, h_what, "history")
    check_output_name(p, p_what, "plot")
    return h, p


def save(result: Result, spec: Spec, history: str | Path | None = None,
         plot: str | Path | None = None) -> tuple[Path, Path]:
    """Write the result's history (JSON) and its plot (PNG) where the file's ``[output]`` says (or to
    ``history``, ``plot``); returns both paths."""
    from inverse.report import plot_history

    h, p = check_outputs(spec, history, plot)
    return result.save(h), plot_history(result, p, spec.truth)


def _say(log, line: str) -> None:
    if log is not None:
        log(line)
