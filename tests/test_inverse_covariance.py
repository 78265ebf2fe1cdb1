"""The covariance steps of `inverse.calibrate` that the studies call on saved fits: the Gauss-Newton
covariance, the probes along its long axis and the map of the loss around the estimate, on a loss that is
exactly quadratic in the optimiser's coordinates (no simulation: a stand-in for `inverse.Objective`)."""

from types import SimpleNamespace

import numpy as np
import pytest

from inverse import transforms
from inverse.calibrate import Iteration, gauss_newton_covariance, map_covariance, probe_covariance

NAMES = ["alpha", "s00"]
BOUNDS = transforms.bounds_for(NAMES)
BEST = transforms.to_unconstrained({"alpha": 0.25, "s00": 0.00627}, BOUNDS)


def _physical(cz: np.ndarray) -> np.ndarray:
    """A covariance in the optimiser's coordinates at BEST, carried to the parameters."""
    d = transforms.jacobian_diag(BEST, BOUNDS)
    D = np.diag([float(d[n]) for n in NAMES])
    return D @ cz @ D


class Quadratic:
    """Weighted residuals A (z - BEST) with an extra row that stays 0: loss 0.5 dz' A'A dz, whose
    posterior covariance in z is (A'A)^-1 = ``cz``."""

    def __init__(self, cz: np.ndarray):
        w, U = np.linalg.eigh(cz)
        self.A = np.vstack([np.diag(w ** -0.5) @ U.T, np.zeros((1, 2))])
        self.rows = [None] * len(self.A)
        self.zb = np.array([float(BEST[n]) for n in NAMES])

    def _r(self, z) -> np.ndarray:
        return self.A @ (np.array([float(z[n]) for n in NAMES]) - self.zb)

    def evaluate(self, z, jacobian=False):
        r = self._r(z)
        return SimpleNamespace(residuals=r, predictions=r, finite=True, overflow=False)

    def evaluate_many(self, zs, members=False):
        return np.stack([self._r(z) for z in zs]), np.ones(len(zs), bool)

    def resize(self, theta, again=False):
        raise AssertionError("no run overflows here")


def test_gauss_newton_covariance():
    J = np.array([[1.0, 0.2], [0.3, 2.0], [0.5, 0.5]])
    small, large = np.array([0.1, -0.2, 0.1]), np.array([2.0, -1.0, 3.0])
    exact = _physical(np.linalg.inv(J.T @ J))
    np.testing.assert_allclose(gauss_newton_covariance(J, small, BEST, BOUNDS, NAMES), exact, rtol=1e-12)
    # residuals beyond their sigmas widen it by chi^2 / (m - n)
    np.testing.assert_allclose(gauss_newton_covariance(J, large, BEST, BOUNDS, NAMES), exact * 14.0, rtol=1e-12)
    singular = np.array([[1.0, 2.0], [2.0, 4.0], [0.5, 1.0]])
    with np.errstate(invalid="ignore"):  # inf times the transform's zeros off the diagonal
        cov = gauss_newton_covariance(singular, small, BEST, BOUNDS, NAMES)
    assert not np.any(np.isfinite(cov))  # what the fit reports as an infinite stderr


def test_map_widens_a_short_covariance_to_the_loss():
    cz = np.array([[0.36, 0.05], [0.05, 0.01]])
    seen = []
    out = map_covariance(Quadratic(cz), BEST, _physical(cz / 4), 0.0, BOUNDS, NAMES, callback=seen.append)
    np.testing.assert_allclose(out["covariance"], _physical(cz), rtol=1e-6)
    assert out["rule"] == "map" and out["closed"]
    np.testing.assert_allclose(out["mapped_covariance"], _physical(cz / 4), rtol=1e-12)
    assert seen and all(isinstance(h, Iteration) and h.jacobian == "map" and h.iteration == -1 for h in seen)
    # a covariance the loss confirms is kept
    np.testing.assert_allclose(map_covariance(Quadratic(cz), BEST, _physical(cz), 0.0, BOUNDS, NAMES)["covariance"],
                               _physical(cz), rtol=1e-6)


def test_probes_stretch_the_long_axis_only():
    cz = np.diag([0.36, 0.0025])
    start = np.diag([0.04, 0.0025])  # the long axis a third too short
    out = probe_covariance(Quadratic(cz), BEST, _physical(start), 0.0, BOUNDS, NAMES, size_contact=True)
    np.testing.assert_allclose(out["covariance"], _physical(cz), rtol=1e-6)
    assert out["rule"] == "probe" and out["stretch"] == pytest.approx(3.0, rel=1e-6) and all(out["closed"])
