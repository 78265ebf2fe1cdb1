"""pdjax.metrics on synthetic plates with known answers.

A 10 x 10 plate of lattice columns (x, z), 4 layers along the impact axis y, spacing a, thickness 3 a.
"""

import numpy as np
import pytest

from pdjax import metrics

A = 5e-4
T = 3 * A


def _plate(nx=10, nz=10, ny=4, axis=1):
    i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    x0 = np.stack([i.ravel(), -j.ravel(), k.ravel()], axis=1) * A  # y from 0 down to -(ny-1) a
    if axis != 1:
        x0 = x0[:, [1, 0, 2]] if axis == 0 else x0[:, [0, 2, 1]]
    return x0


def test_intact_plate():
    x0 = _plate()
    m = metrics.compute(x0, x0.copy(), np.zeros(len(x0)), A, T, 1)
    assert m == {"perforation_radius": 0.0, "back_face_deflection": 0.0, "ejected_fraction": 0.0, "mean_damage": 0.0}


def test_open_columns_give_hole_radius():
    x0 = _plate()
    rng = np.random.default_rng(0)
    cols = rng.choice(100, size=13, replace=False)
    col_of = np.rint(x0[:, 0] / A).astype(int) * 10 + np.rint(x0[:, 2] / A).astype(int)
    damage = np.where(np.isin(col_of, cols), 1.0, 0.0)
    # partly damaged columns stay closed: one retained node (damage < 0.5) is enough
    partial = np.isin(col_of, [c for c in range(100) if c not in cols][:5])
    damage[partial & (x0[:, 1] < -A / 2)] = 1.0
    damage[partial & (x0[:, 1] > -A / 2)] = 0.49
    m = metrics.compute(x0, x0.copy(), damage, A, T, 1)
    assert m["perforation_radius"] == pytest.approx(np.sqrt(13 * A**2 / np.pi), rel=1e-14)
    assert m["mean_damage"] == pytest.approx(damage.mean(), rel=1e-14)
    assert m["ejected_fraction"] == 0.0


def test_damage_threshold_is_one_half():
    x0 = _plate(nx=2, nz=1, ny=2)
    col0 = np.rint(x0[:, 0] / A) == 0
    for d, open_ in ((0.5, True), (0.4999, False)):
        damage = np.where(col0, d, 0.0)
        r = metrics.perforation_radius(x0, x0, damage, A, T, 1)
        assert r == pytest.approx(np.sqrt(A**2 / np.pi) if open_ else 0.0)


def test_ejected_node_is_not_retained():
    x0 = _plate()
    x = x0.copy()
    col = (np.rint(x0[:, 0] / A) == 4) & (np.rint(x0[:, 2] / A) == 5)
    x[col, 1] -= 1.01 * T  # the whole column punched out by more than the thickness, undamaged
    one = np.nonzero((np.rint(x0[:, 0] / A) == 0) & (np.rint(x0[:, 2] / A) == 0))[0][0]
    x[one, 1] += 0.99 * T  # moved by less than the thickness: still retained
    m = metrics.compute(x0, x, np.zeros(len(x0)), A, T, 1)
    assert m["perforation_radius"] == pytest.approx(np.sqrt(A**2 / np.pi))
    assert m["ejected_fraction"] == pytest.approx(4 / 400)
    # exactly the thickness counts as ejected (|y - y0| >= thickness)
    x2 = x0.copy()
    x2[one, 1] -= T
    assert metrics.ejected_fraction(x0, x2, T, 1) == pytest.approx(1 / 400)
    assert not metrics.retained(x0, x2, np.zeros(len(x0)), T, 1)[one]


def test_damage_of_exactly_one_half_is_not_retained_whatever_the_rounding():
    # the same set of broken bonds summed in another order gives 0.49999999999999944 instead of 0.5:
    # both are damage 0.5 and must not count as retained; the next damage value down (a bond less of
    # ~120) must
    x0 = _plate()
    for d, kept in ((0.5, False), (0.49999999999999944, False), (np.float32(0.5) - np.float32(3e-8), False),
                    (0.5 - 1 / 240, True), (0.0, True), (1.0, False)):
        damage = np.full(len(x0), d)
        assert bool(metrics.retained(x0, x0, damage, T, 1)[0]) is kept, d


def test_back_face_deflection():
    x0 = _plate()
    x = x0.copy()
    bottom = x0[:, 1] < -(3 - 0.5) * A
    assert bottom.sum() == 100
    rng = np.random.default_rng(1)
    dy = rng.uniform(0, 0.4 * A, bottom.sum())
    x[bottom, 1] -= dy
    x[~bottom, 1] -= 0.9 * A  # upper layers move more: they are not the back face
    ignored = np.nonzero(bottom)[0][np.argsort(dy)[-3:]]  # the three deepest, but damaged
    damage = np.zeros(len(x0))
    damage[ignored] = 0.8
    m = metrics.compute(x0, x, damage, A, T, 1)
    assert m["back_face_deflection"] == pytest.approx(np.sort(dy)[-4], rel=1e-12)
    assert m["mean_damage"] == pytest.approx(3 * 0.8 / 400)
    # a bottom node ejected (moved >= thickness) no longer counts
    x[ignored[0], 1] = x0[ignored[0], 1] - 2 * T
    damage[ignored[0]] = 0.0
    assert metrics.back_face_deflection(x0, x, damage, A, T, 1) == pytest.approx(np.sort(dy)[-4], rel=1e-12)
    # upward motion is a negative deflection; nothing retained gives 0
    assert metrics.back_face_deflection(x0, x0 + [0.0, A, 0.0], np.zeros(len(x0)), A, T, 1) == pytest.approx(-A)
    assert metrics.back_face_deflection(x0, x0, np.ones(len(x0)), A, T, 1) == 0.0


@pytest.mark.parametrize("axis", [0, 2])
def test_other_impact_axes(axis):
    x0 = _plate(axis=axis)
    across = [d for d in range(3) if d != axis]
    ij = np.rint(x0[:, across] / A).astype(int)
    open_cols = {(1, 2), (3, 3), (9, 0)}
    damage = np.array([1.0 if tuple(c) in open_cols else 0.0 for c in ij])
    x = x0.copy()
    bottom = x0[:, axis] < x0[:, axis].min() + 0.5 * A
    x[bottom, axis] -= 0.3 * A
    m = metrics.compute(x0, x, damage, A, T, axis)
    assert m["perforation_radius"] == pytest.approx(np.sqrt(3 * A**2 / np.pi))
    assert m["back_face_deflection"] == pytest.approx(0.3 * A)


def test_columns_need_not_start_at_the_origin():
    """Columns are keyed on the in-plane lattice index; a plate centred on the axis works the same."""
    x0 = _plate() - np.array([4.5 * A, 0.0, 4.5 * A]) + np.array([0.5 * A, 0.0, 0.5 * A])
    damage = np.zeros(len(x0))
    damage[np.isclose(x0[:, 0], 0.0) & np.isclose(x0[:, 2], 0.0)] = 1.0
    assert metrics.perforation_radius(x0, x0, damage, A, T, 1) == pytest.approx(np.sqrt(A**2 / np.pi))


def test_debris_reach_and_spread():
    x0 = _plate()
    assert metrics.debris(x0, x0.copy(), T) == {"count": 0, "reach": 0.0, "spread": 0.0}
    x = x0.copy()
    centre = x0[:, [0, 2]].mean(axis=0)
    # ten nodes thrown 2, 4, ..., 20 mm below the back face (y0 min = -3 a), each 1 mm from the axis
    thrown = np.arange(10)
    depth = 2e-3 * (thrown + 1)
    x[thrown, 1] = x0[:, 1].min() - depth
    x[thrown, 0], x[thrown, 2] = centre[0] + 1e-3, centre[1]
    x[10, 1] += 1.5 * T  # one thrown back up, off the axis by 3 mm: ejected, reach 0
    x[10, 0], x[10, 2] = centre[0], centre[1] + 3e-3
    d = metrics.debris(x0, x, T, quantile=0.5)
    assert d["count"] == 11
    assert d["reach"] == pytest.approx(np.quantile(np.r_[depth, 0.0], 0.5), rel=1e-12)
    assert d["spread"] == pytest.approx(1e-3, rel=1e-9)
    assert metrics.debris(x0, x, T, quantile=1.0)["spread"] == pytest.approx(3e-3, rel=1e-9)
    assert metrics.debris(x0, x, T, quantile=1.0)["reach"] == pytest.approx(20e-3, rel=1e-12)
