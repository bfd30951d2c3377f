"""Heading estimate for predictions without yaw: straight, turning, stopped, starting agents."""

from __future__ import annotations

import numpy as np

from thomas_env.geometry import estimate_yaw, wrap_angle

DT = 0.1


def _angdiff(a, b):
    return np.abs(wrap_angle(np.asarray(a) - np.asarray(b)))


def test_straight_agent():
    h = np.deg2rad(30.0)
    t = np.arange(1, 31) * DT
    cur = np.array([10.0, -5.0])
    xy = cur + 12.0 * t[:, None] * np.array([np.cos(h), np.sin(h)])
    yaw = estimate_yaw(xy, current_yaw=0.3, current_xy=cur)
    assert yaw.shape == (30,)
    assert _angdiff(yaw, h).max() < 1e-9


def test_turning_agent_follows_tangent():
    r, v = 20.0, 8.0  # [m], [m/s]: counter-clockwise circle around the origin
    t = np.arange(0, 31) * DT
    ang = v / r * t
    xy = r * np.stack([np.cos(ang), np.sin(ang)], -1)
    tangent = ang + np.pi / 2
    yaw = estimate_yaw(xy[1:], current_yaw=np.pi / 2, current_xy=xy[0])
    # centred windows give the exact tangent in the interior, close to it at the ends
    assert _angdiff(yaw[1:-2], tangent[2:-2]).max() < 1e-9
    assert _angdiff(yaw, tangent[1:]).max() < v / r * 2 * DT
    # heading keeps increasing through the turn
    assert np.all(np.diff(np.unwrap(yaw)) > 0)


def test_stopped_agent_keeps_current_heading():
    rng = np.random.default_rng(1)
    cur = np.array([3.0, 4.0])
    xy = cur + rng.normal(scale=0.01, size=(30, 2))  # jitter of a parked car
    yaw = estimate_yaw(xy, current_yaw=1.234, current_xy=cur)
    np.testing.assert_allclose(yaw, 1.234)
    # raw finite differences would point anywhere
    raw = np.arctan2(*np.diff(xy, axis=0).T[::-1])
    assert _angdiff(raw, 1.234).max() > 1.0


def test_stopping_agent_holds_last_moving_heading():
    h = -2.0
    u = np.array([np.cos(h), np.sin(h)])
    speed = np.clip(10.0 - 5.0 * np.arange(1, 31) * DT, 0.0, None)  # stops after 2 s
    s = np.cumsum(speed * DT)
    xy = s[:, None] * u + np.random.default_rng(2).normal(scale=0.005, size=(30, 2))
    yaw = estimate_yaw(xy, current_yaw=h + 0.2, current_xy=np.zeros(2))
    assert _angdiff(yaw, h).max() < 0.05  # moving part follows the motion, then held


def test_starting_agent_uses_current_heading_until_it_moves():
    h = 0.7
    u = np.array([np.cos(h + 0.4), np.sin(h + 0.4)])
    t = np.arange(1, 31) * DT
    s = np.where(t < 1.0, 0.0, 0.5 * 3.0 * (t - 1.0) ** 2)  # waits 1 s, then 3 m/s^2
    yaw = estimate_yaw(s[:, None] * u, current_yaw=h, current_xy=np.zeros(2))
    np.testing.assert_allclose(yaw[:8], h)
    assert _angdiff(yaw[-10:], h + 0.4).max() < 1e-9


def test_batched_shapes_and_no_current_xy():
    rng = np.random.default_rng(3)
    heads = rng.uniform(-np.pi, np.pi, size=(2, 3))
    t = np.arange(1, 31) * DT
    u = np.stack([np.cos(heads), np.sin(heads)], -1)
    xy = 5.0 * t[None, None, :, None] * u[:, :, None, :]
    yaw = estimate_yaw(xy, current_yaw=np.zeros((2, 3)))
    assert yaw.shape == (2, 3, 30)
    assert _angdiff(yaw, heads[..., None]).max() < 1e-9
    yaw32 = estimate_yaw(xy.astype(np.float32), current_yaw=np.zeros((2, 3)))
    assert yaw32.dtype == np.float32
    assert (yaw >= -np.pi).all() and (yaw < np.pi).all()
