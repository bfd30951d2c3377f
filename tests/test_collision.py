"""Collision kernels: INTERPRET circles and oriented-box SAT, against oracles and known answers."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import shapely
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from thomas_env.geometry.collision import (
    SQRT_3_8,
    boxes_overlap,
    circle_centres,
    circles_collide,
    colliding_pairs,
    collision_matrix,
    reach,
)

# ------------------------------------------------------------------ oracles


def _loop_centres(x, y, yaw, length, width):
    """The INTERPRET rule written out: centres by length class."""
    h = (length - width) / 2.0
    if length < 4.0:
        offs = [h, -h]
    elif length < 8.0:
        offs = [0.0, h, -h]
    else:
        offs = [0.0, h, -h, h / 2.0, -h / 2.0]
    return [(x + o * math.cos(yaw), y + o * math.sin(yaw)) for o in offs]


def _loop_circles(a, b):
    th = (a[4] + b[4]) / math.sqrt(3.8)
    for p in _loop_centres(*a):
        for q in _loop_centres(*b):
            if math.hypot(p[0] - q[0], p[1] - q[1]) < th:
                return True
    return False


def _polygon(x, y, yaw, length, width):
    c, s = math.cos(yaw), math.sin(yaw)
    pts = []
    for sl, sw in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
        dx, dy = sl * length / 2, sw * width / 2
        pts.append((x + c * dx - s * dy, y + s * dx + c * dy))
    return shapely.Polygon(pts)


def _call(fn, a, b):
    return bool(fn(np.array(a[:2]), a[2], a[3], a[4], np.array(b[:2]), b[2], b[3], b[4]))


box = st.tuples(
    st.floats(-8, 8),
    st.floats(-8, 8),
    st.floats(-math.pi, math.pi),
    st.floats(0.3, 12.0),
    st.floats(0.3, 3.0),
)

# ------------------------------------------------------------------ circles


@pytest.mark.parametrize(("length", "count"), [(3.99, 2), (4.0, 3), (7.99, 3), (8.0, 5), (15, 5)])
def test_circle_centre_count(length, count):
    c, m = circle_centres(np.zeros(2), 0.3, length, 2.0)
    assert c.shape == (5, 2) and int(m.sum()) == count
    got = sorted(map(tuple, np.round(c[m], 9)))
    assert got == sorted(map(tuple, np.round(_loop_centres(0.0, 0.0, 0.3, length, 2.0), 9)))


@pytest.mark.parametrize("delta", [-1e-6, 1e-6])
def test_circle_threshold_just_inside_and_outside(delta):
    w1, w2 = 1.8, 2.0
    th = (w1 + w2) / SQRT_3_8
    d = th + delta  # side by side, parallel: centre rows are aligned
    hit = circles_collide(np.zeros(2), 0.0, 4.5, w1, np.array([0.0, d]), 0.0, 4.5, w2)
    assert bool(hit) is (delta < 0)
    # strict: exactly at the threshold is not a collision
    w = SQRT_3_8 / 2.0  # threshold exactly 1 m
    assert not circles_collide(np.zeros(2), 0.0, 4.5, w, np.array([0.0, 1.0]), 0.0, 4.5, w)
    assert circles_collide(np.zeros(2), 0.0, 4.5, w, np.array([0.0, 0.999999]), 0.0, 4.5, w)


def test_circles_end_to_end_long_vehicle():
    # a 12 m bus: its rear centre is at -(12 - 2.5)/2 = -4.75 m along its heading
    w = 2.5
    rear = np.array([-4.75, 0.0])
    th = (w + 1.8) / SQRT_3_8
    car_at = rear + np.array([-(th - 1e-3) - 1.3, 0.0])  # car (l=4.4, w=1.8): front centre +1.3
    assert circles_collide(np.zeros(2), 0.0, 12.0, w, car_at, 0.0, 4.4, 1.8)
    car_at = rear + np.array([-(th + 1e-3) - 1.3, 0.0])
    assert not circles_collide(np.zeros(2), 0.0, 12.0, w, car_at, 0.0, 4.4, 1.8)


@settings(max_examples=300, deadline=None)
@given(box, box)
def test_circles_match_direct_loop(a, b):
    th = (a[4] + b[4]) / math.sqrt(3.8)
    dmin = min(
        math.hypot(p[0] - q[0], p[1] - q[1])
        for p in _loop_centres(*a)
        for q in _loop_centres(*b)
    )
    assume(abs(dmin - th) > 1e-9)
    assert _call(circles_collide, a, b) == _loop_circles(a, b)


# ------------------------------------------------------------------ boxes


@settings(max_examples=400, deadline=None)
@given(box, box)
def test_boxes_match_shapely(a, b):
    pa, pb = _polygon(*a), _polygon(*b)
    area = pa.intersection(pb).area
    gap = pa.distance(pb)
    # leave out near-touching configurations (floating point decides them either way)
    assume(area > 1e-7 or gap > 1e-7)
    assert _call(boxes_overlap, a, b) == (area > 0)
    assert _call(boxes_overlap, b, a) == (area > 0)


def test_touching_boxes_do_not_collide():
    # axis-aligned 4 x 2 boxes sharing an edge, then sharing a corner
    assert not boxes_overlap(np.zeros(2), 0.0, 4.0, 2.0, np.array([4.0, 0.0]), 0.0, 4.0, 2.0)
    assert not boxes_overlap(np.zeros(2), 0.0, 4.0, 2.0, np.array([4.0, 2.0]), 0.0, 4.0, 2.0)
    assert boxes_overlap(np.zeros(2), 0.0, 4.0, 2.0, np.array([3.999, 1.999]), 0.0, 4.0, 2.0)
    # rotated by 90 degrees: the 4 m side is across
    assert not boxes_overlap(np.zeros(2), 0.0, 4.0, 2.0, np.array([3.0, 0.0]), np.pi / 2, 4.0,
                             2.0)
    assert boxes_overlap(np.zeros(2), 0.0, 4.0, 2.0, np.array([2.99, 0.0]), np.pi / 2, 4.0, 2.0)


def test_boxes_and_circles_differ_where_expected():
    # diagonal corner contact: boxes overlap slightly, circles (inscribed rows) do not
    a = (0.0, 0.0, 0.0, 4.0, 2.0)
    b = (3.9, 1.9, 0.0, 4.0, 2.0)
    assert _call(boxes_overlap, a, b)
    assert not _call(circles_collide, a, b)


# ------------------------------------------------------------------ batched, pruned


def _brute_matrix(xy, yaw, length, width, valid, pair_mask, fn):
    b, k, n, t, _ = xy.shape
    out = np.zeros((b, k, n, n), bool)
    pm = pair_mask | pair_mask.transpose(0, 2, 1)
    for bi, ki, i, j in itertools.product(range(b), range(k), range(n), range(n)):
        if i >= j or not pm[bi, i, j]:
            continue
        v = valid[bi, ki, i] & valid[bi, ki, j]
        hit = fn(xy[bi, ki, i], yaw[bi, ki, i], length[bi, i], width[bi, i],
                 xy[bi, ki, j], yaw[bi, ki, j], length[bi, j], width[bi, j]) & v
        out[bi, ki, i, j] = out[bi, ki, j, i] = hit.any()
    return out


def _random_batch(seed, b=5, k=3, n=7, t=12, spread=14.0):
    rng = np.random.default_rng(seed)
    start = rng.uniform(-spread, spread, size=(b, 1, n, 1, 2))
    vel = rng.normal(scale=6.0, size=(b, k, n, 1, 2))
    tt = (np.arange(t) * 0.1)[None, None, None, :, None]
    xy = start + vel * tt + 300.0  # large absolute coordinates, as in INTERACTION maps
    yaw = rng.uniform(-np.pi, np.pi, size=(b, k, n, t))
    length = rng.choice([0.5, 3.5, 4.5, 9.0, 12.0], size=(b, n))
    width = rng.uniform(0.5, 2.6, size=(b, n))
    valid = rng.random((b, k, n, t)) > 0.2
    pair_mask = rng.random((b, n, n)) > 0.3
    return xy, yaw, length, width, valid, pair_mask


@pytest.mark.parametrize("kernel", ["circles", "boxes"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pruned_batched_kernel_matches_brute_force(kernel, seed):
    xy, yaw, length, width, valid, pm = _random_batch(seed)
    fn = circles_collide if kernel == "circles" else boxes_overlap
    expected = _brute_matrix(xy, yaw, length, width, valid, pm, fn)
    assert expected.any() and not expected.all()  # the fixture exercises both outcomes
    for chunk, window in ((1, 30), (2, 5), (256, 1), (3, 12)):
        got = collision_matrix(xy, yaw, length, width, valid, pm, kernel=kernel,
                               chunk_cases=chunk, window=window)
        np.testing.assert_array_equal(got, expected)
    # all valid (the fast path without masks)
    everyone = np.ones_like(valid)
    np.testing.assert_array_equal(
        collision_matrix(xy, yaw, length, width, None, pm, kernel=kernel, window=5),
        _brute_matrix(xy, yaw, length, width, everyone, pm, fn),
    )
    # float32 inputs give the same answer away from the thresholds
    got32 = collision_matrix(xy.astype(np.float32), yaw.astype(np.float32), length, width,
                             valid, pm, kernel=kernel)
    assert (got32 != expected).mean() < 0.01


def test_colliding_pairs_format_and_defaults():
    xy = np.zeros((2, 1, 3, 4, 2))
    xy[:, :, 1, :, 0] = 1.0  # agent 1 overlaps agent 0; agent 2 far away
    xy[:, :, 2, :, 0] = 50.0
    yaw = np.zeros((2, 1, 3, 4))
    size = np.full((2, 3), 4.5), np.full((2, 3), 1.8)
    b, k, i, j = colliding_pairs(xy, yaw, *size)
    np.testing.assert_array_equal(b, [0, 1])
    np.testing.assert_array_equal(k, [0, 0])
    np.testing.assert_array_equal(i, [0, 0])
    np.testing.assert_array_equal(j, [1, 1])
    valid = np.ones((2, 3, 4), bool)
    valid[1, 1] = False  # (B, N, T) validity broadcast over modes
    b, *_ = colliding_pairs(xy, yaw, *size, valid, kernel="boxes")
    np.testing.assert_array_equal(b, [0])
    with pytest.raises(ValueError, match="unknown collision kernel"):
        colliding_pairs(xy, yaw, *size, kernel="spheres")


def test_reach_bounds_every_collision():
    rng = np.random.default_rng(5)
    for kernel, fn in (("circles", circles_collide), ("boxes", boxes_overlap)):
        a = rng.uniform([-10, -10, -4, 0.3, 0.3], [10, 10, 4, 14, 3], size=(5000, 5))
        b = rng.uniform([-10, -10, -4, 0.3, 0.3], [10, 10, 4, 14, 3], size=(5000, 5))
        hit = fn(a[:, :2], a[:, 2], a[:, 3], a[:, 4], b[:, :2], b[:, 2], b[:, 3], b[:, 4])
        dist = np.hypot(*(a[:, :2] - b[:, :2]).T)
        r = reach(a[:, 3], a[:, 4], kernel) + reach(b[:, 3], b[:, 4], kernel)
        assert hit.any()
        assert (dist[hit] < r[hit]).all()
