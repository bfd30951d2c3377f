"""Frames and angles: rigid 2-D transforms, angle wrapping, polyline resampling.

Polylines come one at a time (:func:`resample_polyline`, :func:`centerline_from_bounds`) or many
at once (:func:`resample_polylines`, :func:`lanelet_centerlines`: the same rule over
polylines of different lengths, padded into one array by :func:`pad_polylines`; used for whole
maps, and not bit-identical to the one-at-a-time functions, which interpolate in metres rather
than in relative arc length).
"""

from __future__ import annotations

import numpy as np


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap angles [rad] to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


#: relative slack of :func:`hypot_min`'s candidate test on squared lengths: far above their
#: rounding error (a few 1e-16, that of ``np.hypot`` included), far below real differences
_HYPOT_SLACK = 1e-12
#: absolute slack [m^2] for squared lengths that underflow (lengths below about 1e-145 m)
_HYPOT_TINY = 1e-290


def hypot_min(dx: np.ndarray, dy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.hypot(dx, dy).min(-1)`` and ``.argmin(-1)``, bit for bit, evaluating ``hypot``
    (slow: tens of ns per element) only near each row's minimum.

    The squared lengths ``dx * dx + dy * dy`` pick the candidates: within
    :data:`_HYPOT_SLACK` (relative) of their row's smallest one. A vector whose ``hypot`` is
    the row's minimum is always a candidate (both roundings are within 1e-15 relative of the
    true lengths), so the minimum, and its first index, are those of ``np.hypot`` over the
    whole row. Non-finite inputs fall back to the plain computation.

    Args:
        dx, dy: (..., J) vector components [m], J >= 1.

    Returns:
        (...) smallest length [m] and (...) int index of its first occurrence along the
        last axis.
    """
    shape = dx.shape[:-1]
    dx = dx.reshape(-1, dx.shape[-1])
    dy = dy.reshape(dx.shape)
    r, m = dx.shape
    q = dx * dx
    q += dy * dy
    j = q.argmin(-1)
    flat = j + np.arange(0, r * m, m)
    qmin = np.take(q, flat)
    if not np.isfinite(qmin).all():
        h = np.hypot(dx, dy)
        return h.min(-1).reshape(shape), h.argmin(-1).reshape(shape)
    lim = qmin * (1.0 + _HYPOT_SLACK)
    lim += _HYPOT_TINY
    cand = q <= lim[:, None]
    if np.count_nonzero(cand) == r:  # the usual case: each row's smallest squared length alone
        return np.hypot(np.take(dx, flat), np.take(dy, flat)).reshape(shape), j.reshape(shape)
    h = np.full(q.shape, np.inf)
    h[cand] = np.hypot(dx[cand], dy[cand])
    return h.min(-1).reshape(shape), h.argmin(-1).reshape(shape)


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


def pad_polylines(polys: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Polylines of different lengths as one array.

    Args:
        polys: M polylines (n_i, 2), each with at least one point.

    Returns:
        ``(pts, n)``: (M, P, 2) points with P = max n_i, each polyline padded by repeating its
        last point, and (M,) int64 point counts n_i.
    """
    n = np.asarray([len(q) for q in polys], dtype=np.int64)
    p = int(n.max(initial=1))
    out = np.empty((len(polys), p, 2))
    for i, q in enumerate(polys):
        out[i, : len(q)] = q
        out[i, len(q):] = q[-1]
    return out, n


def resample_polylines(polys: list[np.ndarray], num: int) -> np.ndarray:
    """Many polylines resampled to ``num`` points each, equally spaced in arc length.

    Args:
        polys: M polylines (n_i, 2) [m], each with at least one point.
        num: points per output polyline.

    Returns:
        (M, num, 2): the rule of :func:`resample_polyline` (first and last points kept exactly,
        a polyline of zero length repeats its first point), batched.
    """
    pts, n = pad_polylines(polys)
    m, width = pts.shape[:2]
    if width == 1:
        return np.repeat(pts, num, axis=1)
    seg = np.hypot(*np.diff(pts, axis=1).transpose(2, 0, 1))
    s = np.concatenate([np.zeros((m, 1)), np.cumsum(seg, axis=1)], axis=1)
    total = s[:, -1]
    ok = total > 0
    sn = s / np.where(ok, total, 1.0)[:, None]
    u = np.linspace(0.0, 1.0, num)
    # one searchsorted over all polylines: polyline i lives in [2 i, 2 i + 1]
    off = 2.0 * np.arange(m)
    flat = (sn + off[:, None]).ravel()
    q = (u[None, :] + off[:, None]).ravel()
    idx = np.searchsorted(flat, q, side="right") - 1
    base = np.repeat(np.arange(m) * width, num)
    hi = base + np.repeat(np.maximum(n - 2, 0), num)
    idx = np.clip(idx, base, hi)
    p0 = pts.reshape(-1, 2)[idx]
    p1 = pts.reshape(-1, 2)[idx + 1]
    s0 = flat[idx]
    s1 = flat[idx + 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        fr = np.where(s1 > s0, (q - s0) / np.where(s1 > s0, s1 - s0, 1.0), 0.0)
    out = (p0 + np.clip(fr, 0.0, 1.0)[:, None] * (p1 - p0)).reshape(m, num, 2)
    rows = np.arange(m)
    out[:, 0] = pts[:, 0]
    out[:, -1] = pts[rows, n - 1]
    out[~ok] = pts[~ok, :1]
    return out


def lanelet_centerlines(lefts: list[np.ndarray], rights: list[np.ndarray],
                            num: int = 10) -> np.ndarray:
    """Centerlines of many lanelets at once, the batched twin of :func:`centerline_from_bounds`.

    Args:
        lefts, rights: M left and right bounds (n_i, 2) [m].
        num: centerline points.

    Returns:
        (M, num, 2) centerlines [m], by the rule of :func:`centerline_from_bounds`: both bounds
        resampled to ``4 * max(num, points, 2)`` points by relative arc length
        (:func:`resample_polylines`), averaged, resampled to ``num``.
    """
    m = len(lefts)
    if m == 0:
        return np.zeros((0, num, 2))
    out = np.empty((m, num, 2))
    sizes = np.asarray([max(num, len(a), len(b), 2) * 4 for a, b in zip(lefts, rights,
                                                                          strict=True)])
    for size in np.unique(sizes).tolist():
        idx = np.flatnonzero(sizes == size)
        lb = resample_polylines([lefts[i] for i in idx], size)
        rb = resample_polylines([rights[i] for i in idx], size)
        mid = 0.5 * (lb + rb)
        out[idx] = resample_polylines(list(mid), num)
    return out
