"""The speed-ups' replacements of plain numpy computations give the same values bit for bit.

:func:`thomas_env.geometry.frames.hypot_min` (the nearest lanelet point of the observations)
against ``np.hypot(dx, dy).min(-1)`` / ``.argmin(-1)`` on random inputs, with the cases that
decide its candidate test: repeated vectors (exact ties), lengths that differ in the last
bits, zeros, underflowing and non-finite components.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from thomas_env.geometry.frames import hypot_min


def _reference(dx, dy):
    h = np.hypot(dx, dy)
    return h.min(-1), h.argmin(-1)


def _check(dx, dy):
    want_d, want_j = _reference(dx, dy)
    got_d, got_j = hypot_min(dx, dy)
    assert got_d.shape == want_d.shape and got_j.shape == want_j.shape
    assert got_d.dtype == want_d.dtype
    np.testing.assert_array_equal(got_j, want_j)
    assert want_d.tobytes() == got_d.tobytes()  # bit for bit (NaN and -0.0 included)


_finite = st.floats(-1e3, 1e3, allow_nan=False, width=64)


@settings(max_examples=300, deadline=None)
@given(shape=hnp.array_shapes(min_dims=1, max_dims=3, min_side=1, max_side=12),
       data=st.data())
def test_hypot_min_matches_hypot_on_random_arrays(shape, data):
    dx = data.draw(hnp.arrays(np.float64, shape, elements=_finite))
    dy = data.draw(hnp.arrays(np.float64, shape, elements=_finite))
    _check(dx, dy)


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), rows=st.integers(1, 30), cols=st.integers(1, 40),
       scale=st.sampled_from([1e-160, 1e-3, 1.0, 60.0, 1e5]))
def test_hypot_min_matches_hypot_with_ties_and_near_ties(seed, rows, cols, scale):
    rng = np.random.default_rng(seed)
    dx = rng.normal(size=(rows, cols)) * scale
    dy = rng.normal(size=(rows, cols)) * scale
    # exact ties (clamped window indices repeat a segment), swapped components, near ties
    # (one ulp apart) and zeros
    k = rng.integers(0, cols, size=rows)
    dx[:, -1], dy[:, -1] = dx[np.arange(rows), k], dy[np.arange(rows), k]
    if cols > 2:
        dx[:, 1], dy[:, 1] = dy[:, 0], dx[:, 0]
        dx[:, 2] = np.nextafter(dx[:, 0], np.inf)
        dy[:, 2] = dy[:, 0]
    zero = rng.random((rows, cols)) < 0.05
    dx[zero] = 0.0
    dy[zero] = -0.0
    _check(dx, dy)
    _check(dx.reshape(1, rows, cols), dy.reshape(1, rows, cols))


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
def test_hypot_min_non_finite_falls_back():
    dx = np.array([[1.0, np.nan, 0.5], [np.inf, 2.0, 3.0], [1e300, 1e300, 2.0], [3.0, 4.0, 5.0]])
    dy = np.array([[1.0, 0.0, 0.5], [0.0, np.nan, 3.0], [1e300, 0.0, 0.0], [4.0, 3.0, 0.0]])
    _check(dx, dy)


def test_lane_observations_use_the_nearest_point_of_each_lanelet():
    """The observation's lanelet order is that of np.hypot's per-lanelet minimum distance."""
    import thomas_env
    from thomas_env.env import observations as obsmod
    from thomas_env.testing.synthetic import synthetic_scene

    env = thomas_env.parallel_env(scenes=[synthetic_scene(seed=2, num_agents=12)],
                                  predictor=None, controlled="all")
    env.reset(seed=0)
    for _ in range(5):
        env.step(env.expert_actions())
    state = env.sim_state
    rows = np.flatnonzero(state.acting)
    cfg = env.config.observation
    obs = obsmod.build_observations(state, rows, None, cfg)
    clx, cly = state.statics.centerline_xy
    ox, oy = state.x[rows, state.t], state.y[rows, state.t]
    d = np.hypot(clx[None] - ox[:, None, None], cly[None] - oy[:, None, None]).min(-1)
    d = np.where(d <= cfg.lane_radius, d, np.inf)
    order = np.argsort(d, axis=1, kind="stable")[:, : cfg.num_lanes]
    n = order.shape[1]
    ok = np.isfinite(np.take_along_axis(d, order, 1))
    np.testing.assert_array_equal(obs["lanes_mask"][:, :n], ok.astype(np.float32))
    yaw = state.yaw[rows, state.t]
    c, s = np.cos(yaw)[:, None, None], np.sin(yaw)[:, None, None]
    gx = clx[order] - ox[:, None, None]
    gy = cly[order] - oy[:, None, None]
    want = np.stack([c * gx + s * gy, c * gy - s * gx], -1).astype(np.float32)
    want[~ok] = 0.0
    np.testing.assert_array_equal(obs["lanes"][:, :n], want)
