"""The fit's uncertainty checked against the loss itself: probes along the covariance's long axis.

A calibration's covariance is the Gauss-Newton one, (J^T J)^-1 from a trend fitted through the points the
optimiser visited.  Along a curved, flat valley (three radii pin one combination of s00 and alpha far
better than the other) that linearisation can be far too short: on the reduced plate, twins whose
truth lies 4-5 linearised sigmas away have as low a loss at the truth as at the estimate
(studies/twin-coverage/twin_coverage.py).  `probe_long_axis` asks the loss: it evaluates the model at the
estimate +- 2 sigma along the long axis, and where the loss has not risen by 2 (0.5 x 2^2, what a 2-sigma step
costs if the covariance is right) it doubles the step until it has or a cap is reached, then widens that
axis to the farther of the two crossings.  It only widens: a covariance the probes confirm is kept.

The Gauss-Newton covariance also assumes that the rows' noise is independent, each with its sigma.
The rows of an impact-point ensemble are not: a member (one impact point) whose lattice breaks early
has a larger hole at every speed and more work in one window of its energy history and less in the
next.  `ensemble_covariance` measures the noise from the members themselves, correlations included,
and gives the covariance of the least-squares point under it (the sandwich A J^T S J A, A = (J^T J)^-1);
`wider` keeps the wider of two covariances in every direction.

Probes along one axis miss a valley that the linearised covariance has turned the wrong way, or
misplaced.  `posterior_map` maps the loss itself around the estimate, in rings of directions whitened by
the covariance (2, 4, 8 ... sigmas, each ring one batched call, a direction leaving the map once its loss
has risen past 3 sigma).  Each direction's sigma is read where its loss crossed 3 sigma, and the
covariance that fits those sigmas, with the offset of any lower point, is the posterior's about the
estimate.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import numpy as np

UNCERTAINTIES = ("auto", "linear", "probe", "map")  # calibrate(uncertainty=...), optimizer.uncertainty in a file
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


MAP_RISE = 4.5  # 0.5 x 3^2: where a direction's loss has risen this far (3 sigmas) its map ends and its sigma is read
MAP_FIRST = 2.0  # the first ring, in sigmas of the covariance mapped
MAP_MAX = 16.0  # the last ring


class PosteriorMap(NamedTuple):
    """The posterior's covariance about the estimate ``cz`` (optimiser coordinates; at least the one
    mapped, in every direction), each map point's (ring in sigmas, z, loss rise over the estimate's),
    whether every direction's loss rose past MAP_RISE within the map (False: the posterior reaches past
    the last ring there, the covariance is a lower bound), and the lowest ring point's rise over the
    lowest loss seen (0: a ring point is lower than the estimate)."""
    cz: np.ndarray
    points: list
    closed: bool
    lowest_rise: float


def directions(n: int) -> np.ndarray:
    """[D, n] unit vectors to every point of {-1, 0, 1}^n but the origin: the axes and the diagonals
    (8 in two dimensions, 26 in three)."""
    grid = np.stack(np.meshgrid(*[[-1.0, 0.0, 1.0]] * n, indexing="ij"), -1).reshape(-1, n)
    grid = grid[np.any(grid != 0, axis=1)]
    return grid / np.linalg.norm(grid, axis=1, keepdims=True)


def misfit_scale(loss: float, m: int, n: int) -> float:
    """chi^2 / (m - n) (the Birge ratio, chi^2 = 2 loss) where the chi^2 test rejects the fit, its loss
    above the 95 % range of chi^2 with m - n degrees of freedom, else 1.  Such residuals are larger than
    their sigmas allow (sigmas too small, or rows correlated), so a loss rise means that much less; the
    linearised covariance takes the same ratio (whenever it exceeds 1).  Only a rejected fit: with one
    degree of freedom the ratio of a good fit is itself noise (above 2 in 16 % of fits)."""
    from scipy.stats import chi2

    if m <= n or not math.isfinite(loss):
        return 1.0
    c = 2.0 * loss
    return c / (m - n) if c > chi2.ppf(0.95, m - n) else 1.0


def posterior_map(losses: Callable[[np.ndarray], np.ndarray], z: np.ndarray, cz: np.ndarray, best_loss: float,
                  first: float = MAP_FIRST, last: float = MAP_MAX, scale: float = 1.0) -> PosteriorMap:
    """The covariance about the estimate ``z`` [n] of the posterior exp(-loss), the loss mapped in rings
    around it: z + rho B d for the `directions` d, B the square root of ``cz`` [n, n] (the covariance
    to check), rho = first, 2 first, ... up to ``last``.  ``losses`` maps points [P, n] to their losses
    [P] in one call (inf or nan where a run failed), one call per ring, each with the directions whose
    loss has not yet risen by MAP_RISE over the lowest seen.

    Each direction's sigma is a third of the distance at which its loss crossed MAP_RISE (3 sigmas),
    interpolated in sqrt(rise): exact for a quadratic.  An open direction counts twice its last ring (a
    lower bound); a failed run leaves its direction to the opposite one; each line through the estimate
    takes its farther side.  The precision that fits those sigmas by least squares
    (`precision_from_sigmas`) gives the posterior's covariance, plus the offset of a mapped point lower
    than the estimate.  The result is ``cz`` widened to it (`wider`), never narrowed.  ``scale`` (>= 1,
    `misfit_scale`) is the loss's unit: the posterior exp(-loss / scale), each crossing read at a rise of
    MAP_RISE x scale."""
    if not (math.isfinite(scale) and scale >= 1.0):
        raise ValueError(f"posterior_map: scale = {scale!r}: must be a finite number >= 1 (misfit_scale)")
    z, cz = np.asarray(z, float), np.asarray(cz, float)
    n = len(z)
    if not np.all(np.isfinite(cz)) or cz.shape != (n, n) or not math.isfinite(best_loss):
        return PosteriorMap(cz, [], False, math.nan)
    w, U = np.linalg.eigh(0.5 * (cz + cz.T))
    B = U @ np.diag(np.sqrt(np.maximum(w, 0.0)))
    dirs = directions(n)
    points = [(0.0, z, 0.0, -1)]  # (ring, z, loss rise over the estimate, direction)
    open_, rho, low = np.ones(len(dirs), bool), first, best_loss
    while open_.any() and rho <= last * (1 + 1e-12):
        idx = np.flatnonzero(open_)
        zs = z + rho * (dirs[idx] @ B.T)
        v = np.asarray(losses(zs), float)
        v = np.where(np.isfinite(v), v, np.inf)
        low = min(low, float(np.min(v)))
        points += [(rho, zi, vi - best_loss, int(j)) for j, zi, vi in zip(idx, zs, v)]
        open_[idx] = v - low < MAP_RISE * scale
        rho *= 2.0
    rise = np.array([p[2] for p in points]) + best_loss - low  # over the lowest seen
    post = _crossing_posterior(points, rise / scale, dirs, B, low < best_loss)
    pts = [(r, zi.tolist(), float(ri)) for r, zi, ri, _ in points]
    lowest = float(np.min(rise[1:])) if len(rise) > 1 else math.nan
    return PosteriorMap(cz if post is None else wider(cz, post), pts, not open_.any(), lowest)


def _crossing_posterior(points, rise, dirs, B, offset: bool) -> np.ndarray | None:
    """The posterior's covariance (optimiser coordinates) from each direction's crossing of MAP_RISE
    (`posterior_map`); None where too few directions give one to determine it."""
    k, qk = math.sqrt(2.0 * MAP_RISE), math.sqrt(MAP_RISE)  # the crossing: 3 sigmas, sqrt(rise) 3 / sqrt 2
    sig = np.full(len(dirs), np.nan)
    for j in range(len(dirs)):
        prev_r, prev_q = 0.0, math.sqrt(max(rise[0], 0.0))
        ray = [(r, ri) for (r, _, _, d), ri in zip(points, rise) if d == j]
        for r, ri in ray:
            if not math.isfinite(ri):  # a failed run: where this direction's posterior ends is unknown
                break
            q = math.sqrt(max(ri, 0.0))
            if q >= qk:
                sig[j] = (prev_r + (r - prev_r) * (qk - prev_q) / (q - prev_q) if q > prev_q else r) / k
                break
            prev_r, prev_q = r, q
        else:  # open: beyond its last ring
            sig[j] = 2.0 * prev_r / k if ray else np.nan
    opposite = np.argmin(np.linalg.norm(dirs[:, None, :] + dirs[None, :, :], axis=2), axis=1)
    sig = np.fmax(sig, sig[opposite])  # a line's farther crossing: a valley open on one side stays open
    P = precision_from_sigmas(dirs, sig, 2.0 * max(r for r, *_ in points) / k)
    if P is None:
        return None
    post = B @ np.linalg.inv(P) @ B.T
    if offset:  # the lowest mapped point is not the estimate: the posterior reaches it
        m = points[int(np.argmin(rise))][1] - points[0][1]
        post = post + np.outer(m, m)
    return post


def precision_from_sigmas(dirs: np.ndarray, sig: np.ndarray, widest: float) -> np.ndarray | None:
    """The symmetric P [n, n] with d.P.d = 1 / sig_d^2 along the unit directions ``dirs`` [D, n], by least
    squares over the directions whose sigma is finite and positive, no direction's sigma over ``widest``
    (a valley whose sides the directions do not agree on counts as open); None where the directions
    do not determine P."""
    ok = np.isfinite(sig) & (sig > 0)
    n = dirs.shape[1]
    pairs = [(a, b) for a in range(n) for b in range(a, n)]
    X = np.stack([dirs[ok, a] * dirs[ok, b] * (1.0 if a == b else 2.0) for a, b in pairs], axis=1)
    if len(X) < len(pairs) or np.linalg.matrix_rank(X) < len(pairs):
        return None
    p = np.linalg.lstsq(X, 1.0 / sig[ok] ** 2, rcond=None)[0]
    P = np.zeros((n, n))
    for (a, b), c in zip(pairs, p):
        P[a, b] = P[b, a] = c
    w, U = np.linalg.eigh(P)
    return U @ np.diag(np.maximum(w, 1.0 / widest ** 2)) @ U.T
