"""The fit's uncertainty checked against the loss itself: probes along the covariance's long axis.

A calibration's covariance is the Gauss-Newton one, (J^T J)^-1 from a trend fitted through the points the
optimiser visited.  Along a curved, flat valley (three radii pin one combination of s00 and alpha far
better than the other) that linearisation can be far too short: on the reduced plate, twins whose
truth lies 4-5 linearised sigmas away have as low a loss at the truth as at the estimate
(benchmarks/twin_coverage.py).  `probe_long_axis` asks the loss: it evaluates the model at the estimate
+- 2 sigma along the long axis, and where the loss has not risen by 2 (0.5 x 2^2, what a 2-sigma step
costs if the covariance is right) it doubles the step until it has or a cap is reached, then widens that
axis to the farther of the two crossings.  It only widens: a covariance the probes confirm is kept.

The Gauss-Newton covariance also assumes that the rows' noise is independent, each with its sigma.
The rows of an impact-point ensemble are not: a member (one impact point) whose lattice breaks early
has a larger hole at every speed and more work in one window of its energy history and less in the
next.  `ensemble_covariance` measures the noise from the members themselves, correlations included,
and gives the covariance of the least-squares point under it (the sandwich A J^T S J A, A = (J^T J)^-1);
`wider` keeps the wider of two covariances in every direction.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import numpy as np

UNCERTAINTIES = ("auto", "linear", "probe")  # calibrate(uncertainty=...), optimizer.uncertainty in a file
RISE = 2.0  # the loss a 2-sigma step costs: 0.5 x 2^2
STEPS = 2.0  # the first probe, in sigmas along the long axis


class Probes(NamedTuple):
    """The widened covariance ``cz`` (the optimiser's coordinates), each probe's (step in sigmas, z,
    loss rise), the stretch of the long axis (>= 1) and whether each side's rise reached RISE within
    the cap (False: the valley is open there, the sigma is a lower bound)."""
    cz: np.ndarray
    probes: list
    stretch: float
    closed: tuple


def probe_long_axis(loss: Callable[[np.ndarray], float], z: np.ndarray, cz: np.ndarray, best_loss: float,
                    max_stretch: float = 8.0) -> Probes:
    """Widen covariance ``cz`` [n, n] of the estimate ``z`` [n] along its long axis where ``loss`` (a
    callable of z, one model run each; inf or nan for a run that failed) rises by less than RISE over
    ``best_loss`` at 2 sigma.

    On each side the step doubles (2, 4, 8 ... sigmas, up to 2 x ``max_stretch``) until the rise
    reaches RISE; the crossing is interpolated in sqrt(rise), which is linear in the step for a
    quadratic loss.  The axis's sigma becomes half the farther crossing (the 2-sigma point), never less
    than it was; a side that never reaches RISE gives 2 x max_stretch sigmas and ``closed`` False there.
    The other axes are kept.  A failed run counts as a steep rise (the model broke: outside the valley)."""
    z, cz = np.asarray(z, float), np.asarray(cz, float)
    if not np.all(np.isfinite(cz)) or cz.shape != (len(z), len(z)):
        return Probes(cz, [], 1.0, (False, False))
    w, U = np.linalg.eigh(cz)
    sd, u = math.sqrt(max(float(w[-1]), 0.0)), U[:, -1]
    if sd == 0.0:
        return Probes(cz, [], 1.0, (True, True))
    probes, reach, closed = [], [], []
    for sign in (1.0, -1.0):
        t_prev, rise_prev, t = 0.0, 0.0, STEPS
        while True:
            zt = z + sign * t * sd * u
            v = loss(zt)
            rise = math.inf if not math.isfinite(v) else v - best_loss
            probes.append((sign * t, zt.tolist(), rise))
            if rise >= RISE * (1.0 - 1e-9):  # roundoff of an exact 2-sigma rise counts as reached
                a, b = math.sqrt(max(rise_prev, 0.0)), math.sqrt(rise) if math.isfinite(rise) else math.inf
                frac = 1.0 if not math.isfinite(b) or b == a else (math.sqrt(RISE) - a) / (b - a)
                reach.append(t_prev + min(max(frac, 0.0), 1.0) * (t - t_prev))
                closed.append(True)
                break
            if t >= 2.0 * max_stretch:
                reach.append(t)
                closed.append(False)
                break
            t_prev, rise_prev, t = t, max(rise, 0.0), 2.0 * t
    stretch = max(1.0, max(reach) / STEPS)
    w = w.copy()
    w[-1] = (stretch * sd) ** 2
    return Probes(U @ np.diag(w) @ U.T, probes, stretch, tuple(closed))


def ensemble_covariance(J: np.ndarray, deviations: np.ndarray, k: int, own: np.ndarray,
                        measured: np.ndarray) -> np.ndarray | None:
    """The covariance (the optimiser's coordinates) of the least-squares point of weighted residuals
    with Jacobian ``J`` [m, n] under the noise the ensemble shows: A (J^T S J) A with A = (J^T J)^-1.

    deviations [p, m, K]: at p points near the estimate, each member's value minus the members' mean,
    divided by the row's sigma (the noise of one member, alike at nearby points: p (K - 1) degrees of
    freedom); k: the members in the model's mean.  S, the weighted residuals' noise covariance, is the
    model's k-member mean (the members' covariance / k, correlations between rows kept), plus the
    measurement's: for a row whose sigma was not given (``own`` True) the same again, the measurement
    being taken as one more k-member realisation (as `inverse.calibrate.Objective.set_model_scatter`
    sets its sigma), for the others ``measured`` [m], their given sigma^2 over the row's sigma^2
    (independent).  None when no member deviates (one impact point) or J^T J is singular."""
    J, d = np.asarray(J, float), np.asarray(deviations, float)
    own = np.asarray(own, bool)
    if d.ndim != 3 or d.shape[0] == 0 or d.shape[2] < 2:
        return None
    jtj = J.T @ J
    if not np.all(np.isfinite(jtj)) or np.linalg.cond(jtj) > 1e14:
        return None
    A = np.linalg.inv(jtj)
    dof = d.shape[0] * (d.shape[2] - 1)
    g = np.einsum("mn,pmk->pkn", J, d)  # each member's deviation seen through the fit
    g_own = np.einsum("mn,pmk->pkn", J * own[:, None], d)
    middle = (np.einsum("pkn,pkl->nl", g, g) + np.einsum("pkn,pkl->nl", g_own, g_own)) / (dof * k)
    middle += J.T @ (np.where(own, 0.0, np.asarray(measured, float))[:, None] * J)
    return A @ middle @ A


def wider(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest covariance of the form a + P (P positive semidefinite) that is at least b in every
    direction: a plus the positive part of b - a.  Its ellipse holds both."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        return a
    w, U = np.linalg.eigh(0.5 * ((b - a) + (b - a).T))
    return a + U @ np.diag(np.maximum(w, 0.0)) @ U.T
