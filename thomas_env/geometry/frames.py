"""Frames and angles: rigid 2-D transforms, angle wrapping, polyline resampling."""

from __future__ import annotations

import numpy as np


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap angles [rad] to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def rotation(yaw: float | np.ndarray) -> np.ndarray:
    """(..., 2, 2) rotation matrices for counter-clockwise angles ``yaw`` [rad]."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def to_frame(xy: np.ndarray, origin: np.ndarray, yaw: float) -> np.ndarray:
    """Express points ``xy`` (..., 2) [m] in the frame at ``origin`` (2,) rotated by ``yaw``.

    The frame's +x axis points along ``yaw``. Inverse: :func:`from_frame`.
    """
    c, s = np.cos(yaw), np.sin(yaw)
    d = np.asarray(xy, dtype=np.float64) - origin
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def from_frame(xy: np.ndarray, origin: np.ndarray, yaw: float) -> np.ndarray:
    """Inverse of :func:`to_frame`: frame coordinates (..., 2) back to the parent frame."""
    c, s = np.cos(yaw), np.sin(yaw)
    p = np.asarray(xy, dtype=np.float64)
    return np.stack(
        [c * p[..., 0] - s * p[..., 1] + origin[0], s * p[..., 0] + c * p[..., 1] + origin[1]],
        axis=-1,
    )


def rotate_vectors(v: np.ndarray, yaw: float) -> np.ndarray:
    """Rotate free vectors (..., 2) (velocities) counter-clockwise by ``yaw`` [rad]."""
    c, s = np.cos(yaw), np.sin(yaw)
    v = np.asarray(v, dtype=np.float64)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], axis=-1)


def polyline_length(pts: np.ndarray) -> float:
    """Arc length [m] of an (n, 2) polyline."""
    if len(pts) < 2:
        return 0.0
    return float(np.hypot(*np.diff(pts, axis=0).T).sum())


def resample_polyline(pts: np.ndarray, num: int) -> np.ndarray:
    """Resample an (n, 2) polyline to ``num`` points equally spaced in arc length.

    The first and last points are kept exactly. A single point is repeated.
    """
    pts = np.asarray(pts, dtype=np.float64)
    if len(pts) == 0:
        return np.zeros((num, 2))
    if len(pts) == 1:
        return np.repeat(pts, num, axis=0)
    seg = np.hypot(*np.diff(pts, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return np.repeat(pts[:1], num, axis=0)
    t = np.linspace(0.0, s[-1], num)
    out = np.stack([np.interp(t, s, pts[:, 0]), np.interp(t, s, pts[:, 1])], axis=-1)
    out[0], out[-1] = pts[0], pts[-1]
    return out


def centerline_from_bounds(left: np.ndarray, right: np.ndarray, num: int = 10) -> np.ndarray:
    """Centerline (num, 2) as the mean of both bounds resampled to a common parameterisation.

    This is how lanelet2 builds a centerline when the bounds have different point counts,
    up to lanelet2's finer point matching: both bounds are resampled by relative arc length.
    """
    n = max(num, len(left), len(right), 2) * 4
    c = 0.5 * (resample_polyline(left, n) + resample_polyline(right, n))
    return resample_polyline(c, num)
