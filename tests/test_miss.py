"""Miss tests: INTERACTION thresholds (lateral, speed-dependent longitudinal) and the 2 m radius."""

from __future__ import annotations

import numpy as np
import pytest

from thomas_env.metrics.miss import (
    MISS_TESTS,
    interaction_miss,
    longitudinal_threshold,
    miss,
    radius_miss,
)


def test_longitudinal_threshold_formula():
    v = np.array([0.0, 1.0, 1.4, 6.2, 11.0, 20.0])
    np.testing.assert_allclose(longitudinal_threshold(v), [1.0, 1.0, 1.0, 1.5, 2.0, 2.0])
    # the (v - 1.4) / (11 - 1.4) formula, not the README's (v - 11) denominator
    v = 8.6
    assert longitudinal_threshold(v) == pytest.approx(1.0 + 7.2 / 9.6)
    assert longitudinal_threshold(v) != pytest.approx(1.0 + (v - 1.4) / (v - 11.0))


@pytest.mark.parametrize("yaw", [0.0, np.pi / 3, -2.5])
@pytest.mark.parametrize(
    ("lon", "lat", "speed", "expected"),
    [
        (0.0, 0.999, 5.0, False),  # lateral just inside
        (0.0, 1.001, 5.0, True),  # lateral just outside
        (0.0, -1.001, 5.0, True),
        (0.999, 0.0, 0.5, False),  # slow: longitudinal 1 m
        (1.001, 0.0, 0.5, True),
        (-1.001, 0.0, 1.39, True),
        (1.49, 0.0, 6.2, False),  # 6.2 m/s: longitudinal 1.5 m
        (1.51, 0.0, 6.2, True),
        (-1.51, 0.0, 6.2, True),
        (1.99, 0.0, 15.0, False),  # fast: longitudinal 2 m
        (2.01, 0.0, 15.0, True),
        (1.4, 0.9, 6.2, False),  # both components inside
    ],
)
def test_interaction_miss_in_final_heading_frame(yaw, lon, lat, speed, expected):
    gt = np.array([105.0, -40.0])
    c, s = np.cos(yaw), np.sin(yaw)
    pred = gt + lon * np.array([c, s]) + lat * np.array([-s, c])
    assert bool(interaction_miss(pred, gt, yaw, speed)) is expected
    assert bool(miss("interaction", pred, gt, yaw, speed)) is expected


def test_interaction_miss_is_not_radius():
    # 1.2 m longitudinal at 11 m/s is a hit; 1.2 m laterally is a miss; same radius
    gt = np.zeros(2)
    assert not interaction_miss(np.array([1.2, 0.0]), gt, 0.0, 11.0)
    assert interaction_miss(np.array([0.0, 1.2]), gt, 0.0, 11.0)
    assert not radius_miss(np.array([0.0, 1.2]), gt)


def test_radius_miss_threshold_and_batching():
    gt = np.zeros((3, 2))
    pred = np.array([[1.999, 0.0], [0.0, -2.001], [1.5, 1.5]])
    np.testing.assert_array_equal(radius_miss(pred, gt), [False, True, True])
    np.testing.assert_array_equal(miss("radius2", pred, gt, np.zeros(3), np.zeros(3)),
                                  [False, True, True])


def test_vectorised_broadcast():
    rng = np.random.default_rng(0)
    pred = rng.normal(size=(4, 6, 5, 2))
    gt = rng.normal(size=(4, 1, 5, 2))
    yaw = rng.uniform(-np.pi, np.pi, size=(4, 1, 5))
    v = rng.uniform(0, 15, size=(4, 1, 5))
    m = interaction_miss(pred, gt, yaw, v)
    assert m.shape == (4, 6, 5)
    i, k, n = 2, 3, 1
    assert m[i, k, n] == interaction_miss(pred[i, k, n], gt[i, 0, n], yaw[i, 0, n], v[i, 0, n])


def test_unknown_miss_test():
    assert set(MISS_TESTS) == {"interaction", "radius2"}
    with pytest.raises(ValueError, match="unknown miss test"):
        miss("radius3", np.zeros(2), np.zeros(2), 0.0, 0.0)
