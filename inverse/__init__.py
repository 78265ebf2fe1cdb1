"""Calibration of fracture parameters (s00, alpha) against measured metrics, with optax.

Pipeline: `Target` (a measurement and the parameters of its experiment) -> `Objective` (all targets in
one vmapped, differentiated forward call) -> an optax optimiser (`levenberg_marquardt` by default) ->
`Result` (best point, uncertainty, full history; `Result.save`, `plot_history`, `history_figure`).

    import inverse
    res = inverse.calibrate(fwd, targets, {"s00": 0.0044, "alpha": 0.175})
"""

from inverse.calibrate import CalibrationError, Evaluation, Iteration, Objective, Result, calibrate
from inverse.optimizers import fit_trend, levenberg_marquardt
from inverse.report import history_figure, plot_history
from inverse.targets import Target
from inverse.transforms import DEFAULT_BOUNDS, to_physical, to_unconstrained

__all__ = ["Target", "Objective", "Evaluation", "calibrate", "Result", "Iteration", "CalibrationError",
           "levenberg_marquardt", "fit_trend",
           "plot_history", "history_figure", "DEFAULT_BOUNDS", "to_physical", "to_unconstrained"]
