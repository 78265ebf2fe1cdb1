"""`inverse.survey`, the global stage: where it looks, which points it fits from, and when several basins
fit within the noise (pure functions; the survey's batched runs are checked in tests/test_inverse.py)."""

import math

import numpy as np
import pytest

from inverse.survey import Survey, default_box, fits_within_noise, halton, starts, survey_points


def test_the_box_around_the_start():
    assert default_box("alpha", 0.325, (0.0, 1.0)) == (0.0, 0.5)
    assert default_box("s00", 0.004, (0.0, math.inf)) == (0.002, 0.008)
    assert default_box("damage_width", 0.1, (0.0, 1.0)) == (0.0, 1.0)  # bounded on both sides: its bounds
    assert default_box("s00", 0.004, (0.003, math.inf)) == (0.003, 0.008)  # within its bounds


def test_halton_points_fill_the_box_and_the_start_comes_first():
    assert [halton(i, 2) for i in range(1, 5)] == [0.5, 0.25, 0.75, 0.125]
    box = {"alpha": (0.0, 0.5), "s00": (0.002, 0.008)}
    pts, unit = survey_points(["alpha", "s00"], box, {"alpha": 0.325, "s00": 0.004}, 24)
    assert len(pts) == 25 and unit.shape == (25, 2)
    assert pts[0] == {"alpha": 0.325, "s00": 0.004}
    np.testing.assert_allclose(unit[0], [0.65, 0.5])  # s00 on a log scale: 0.004 is the middle of 0.002-0.008
    assert all(0.0 <= p["alpha"] <= 0.5 and 0.002 <= p["s00"] <= 0.008 for p in pts)
    np.testing.assert_allclose(pts[1]["s00"], 0.002 * 4 ** (1 / 3))  # base 3, index 1: a third of the log range
    # every quarter of the box holds points
    quarters = {(u[0] > 0.5, u[1] > 0.5) for u in unit[1:]}
    assert len(quarters) == 4


def _survey(losses, unit):
    pts = [{"s00": float(u[0]), "alpha": float(u[1])} for u in unit]
    return Survey(["alpha", "s00"], {"alpha": (0, 1), "s00": (0, 1)}, pts, np.asarray(unit, float),
                  np.asarray(losses, float), 0.0)


def test_starts_take_the_best_of_each_basin_near_the_best_loss():
    unit = [[0.1, 0.1], [0.12, 0.1], [0.8, 0.8], [0.5, 0.5], [0.9, 0.1]]
    losses = [1.0, 1.1, 4.0, 50.0, math.inf]
    # the second point lies in the first's basin; the third is another basin within 2 x 1 + 3.0; the fourth is too high
    assert starts(_survey(losses, unit)) == [0, 2]
    assert starts(_survey(losses, unit), max_basins=1) == [0]
    # after a first fit from the start (point 0): its neighbour in the same basin is a start of its own
    assert starts(_survey(losses, unit), max_basins=2, exclude=[0]) == [1, 2]
    with pytest.raises(ValueError, match="every survey point blew up"):
        starts(_survey([math.inf] * 5, unit))


def _basin(s00, alpha, loss, sigma=0.01):
    return {"params": {"s00": s00, "alpha": alpha}, "stderr": {"s00": sigma, "alpha": sigma}, "loss": loss}


def test_basins_within_the_noise_are_those_as_good_and_apart():
    basins = [_basin(1.0, 0.2, 2.0), _basin(1.0, 0.5, 3.5), _basin(1.0, 0.205, 1.0), _basin(2.0, 0.2, 9.0)]
    # best: basin 2; basin 0 is within 3.0 of its loss but not 2 sigma apart; basin 1 is both; basin 3 fits worse
    assert fits_within_noise(basins, 2) == [2, 1]
    assert fits_within_noise(basins[:1], 2) == [0]
