"""Calibration of fracture parameters (s00, alpha) against measured metrics, with optax.

Pipeline: `Target` (a measurement and the parameters of its experiment) -> `Objective` (all targets in
one vmapped, differentiated forward call) -> an optax optimiser (`levenberg_marquardt` by default) ->
`Result` (best point, uncertainty, full history; `Result.save`, `plot_history`, `history_figure`).

A calibration file (docs/calibration-file.md), as ``pdjax calibrate`` runs it:

    spec = inverse.load_spec("examples/twin.toml")
    res = inverse.fit(spec, log=print)
    inverse.save(res, spec)

The same from Python objects:

    res = inverse.calibrate(fwd, targets, {"s00": 0.0044, "alpha": 0.175})

Twin experiments, whose targets the sharp model made at a known truth: `inverse.twin`.
"""

from inverse.calibrate import CalibrationError, Evaluation, Iteration, Objective, Result, calibrate, map_uncertainty
from inverse.fit import Models, SettlingWarning, build_models, check_outputs, describe, fit, save, settle
from inverse.optimizers import fit_trend, levenberg_marquardt
from inverse.report import history_figure, plot_history, summary
from inverse.spec import Spec, SpecError, load_spec
from inverse.survey import Survey, search, survey
from inverse.targets import Target
from inverse.transforms import DEFAULT_BOUNDS, to_physical, to_unconstrained

__all__ = ["load_spec", "Spec", "SpecError", "fit", "build_models", "Models", "settle", "describe", "save",
           "check_outputs", "SettlingWarning", "search", "survey", "Survey",
           "Target", "Objective", "Evaluation", "calibrate", "map_uncertainty", "Result", "Iteration",
           "CalibrationError", "levenberg_marquardt", "fit_trend",
           "summary", "plot_history", "history_figure", "DEFAULT_BOUNDS", "to_physical", "to_unconstrained"]
