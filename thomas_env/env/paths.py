"""Logged paths, one per agent, resampled uniformly by arc length (vectorised look-ups).

Each agent's path is the polyline of its logged positions over the whole log; standing still
adds no length. It is resampled every ``spacing`` metres, so looking up a point at arc length
``s`` or projecting a position near a previous projection is plain indexing (no search over
the log). Beyond its logged end the path continues straight along its final heading, before
its start straight back along its initial heading.

The paths serve three users: the IDM drivers follow them (:mod:`thomas_env.env.idm`), the
progress reward measures advance along them (:mod:`thomas_env.env.rewards`), and the
observation shows the route ahead (:mod:`thomas_env.env.observations`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from thomas_env.datatypes import Trajectory

#: resampling step of the paths [m]
SPACING = 1.0


@dataclass(frozen=True, eq=False)
class Paths:
    """Per-agent logged paths.

    Attributes:
        s_log: (A, T) arc length of the logged position at each step [m] (non-decreasing;
            carried over invalid steps).
        xy: (A, K, 2) vertices at arc lengths ``k * spacing`` [m]; past an agent's length the
            straight extension along its end heading.
        yaw: (A, K) heading of the segment starting at each vertex [rad].
        length: (A,) logged path length [m].
        start_yaw, end_yaw: (A,) headings used to extend the path before / after [rad].
        spacing: resampling step [m].
    """

    s_log: np.ndarray
    xy: np.ndarray
    yaw: np.ndarray
    length: np.ndarray
    start_yaw: np.ndarray
    end_yaw: np.ndarray
    spacing: float

    @property
    def s(self) -> np.ndarray:
        """Alias of :attr:`s_log`."""
        return self.s_log

    @cached_property
    def _segments(self) -> tuple[np.ndarray, np.ndarray]:
        """(A, K - 1, 2) segment vectors ``xy[k + 1] - xy[k]`` and (A, K - 1) their squared
        lengths, computed once per paths object (the projection reads them every step)."""
        seg = self.xy[:, 1:] - self.xy[:, :-1]
        return seg, (seg ** 2).sum(-1)

    @cached_property
    def _planes(self) -> tuple[np.ndarray, ...]:
        """Flat contiguous copies for ``np.take``: vertex x, y (A * K,), segment x, y and
        squared length (A * (K - 1),)."""
        seg, l2 = self._segments
        return (np.ascontiguousarray(self.xy[..., 0]).ravel(),
                np.ascontiguousarray(self.xy[..., 1]).ravel(),
                np.ascontiguousarray(seg[..., 0]).ravel(),
                np.ascontiguousarray(seg[..., 1]).ravel(),
                np.ascontiguousarray(l2).ravel())


def _fill(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Forward-fill then backward-fill ``values`` (A, T, ...) along T where ``valid`` is False."""
    a, t = valid.shape
    idx = np.where(valid, np.arange(t)[None], -1)
    idx = np.maximum.accumulate(idx, axis=1)
    first = np.where(valid.any(1), valid.argmax(1), 0)
    idx = np.where(idx < 0, first[:, None], idx)
    return values[np.arange(a)[:, None], idx]


def build_paths(traj: Trajectory, spacing: float = SPACING, min_segment: float = 0.05) -> Paths:
    """Paths from a logged trajectory (A, T).

    Args:
        traj: the log.
        spacing: resampling step [m].
        min_segment: logged steps shorter than this [m] do not set the end headings (jitter of
            standing agents has no direction); agents that never move use their logged heading.
    """
    valid = traj.valid
    a, t = valid.shape
    pts = _fill(np.stack([traj.x, traj.y], -1).astype(np.float64), valid)
    log_yaw = _fill(traj.yaw.astype(np.float64), valid)
    seg = np.diff(pts, axis=1)
    seg_len = np.hypot(seg[..., 0], seg[..., 1])
    s_log = np.concatenate([np.zeros((a, 1)), np.cumsum(seg_len, axis=1)], axis=1)
    length = s_log[:, -1].copy()
    seg_yaw = np.arctan2(seg[..., 1], seg[..., 0])
    moving = seg_len > min_segment
    first_valid = np.where(valid.any(1), valid.argmax(1), 0)
    start_yaw = log_yaw[np.arange(a), first_valid]
    end_yaw = log_yaw[:, -1].copy()
    for i in np.flatnonzero(moving.any(1)):
        mv = np.flatnonzero(moving[i])
        start_yaw[i] = seg_yaw[i, mv[0]]
        end_yaw[i] = seg_yaw[i, mv[-1]]
    k = int(np.ceil(length.max(initial=0.0) / spacing)) + 2
    sk = np.arange(k) * spacing
    xy = np.empty((a, k, 2))
    for i in range(a):
        inside = sk <= length[i]
        if t >= 2 and length[i] > 0:
            # np.interp needs increasing xp: drop the zero-length steps
            keep = np.concatenate([[True], seg_len[i] > 0])
            xp = s_log[i, keep]
            xy[i, inside, 0] = np.interp(sk[inside], xp, pts[i, keep, 0])
            xy[i, inside, 1] = np.interp(sk[inside], xp, pts[i, keep, 1])
        else:
            xy[i, inside] = pts[i, 0]
        out = ~inside
        end = pts[i, -1]
        d = sk[out] - length[i]
        xy[i, out, 0] = end[0] + d * np.cos(end_yaw[i])
        xy[i, out, 1] = end[1] + d * np.sin(end_yaw[i])
    dxy = np.diff(xy, axis=1)
    yaw = np.empty((a, k))
    yaw[:, :-1] = np.arctan2(dxy[..., 1], dxy[..., 0])
    short = np.hypot(dxy[..., 0], dxy[..., 1]) < 1e-9
    yaw[:, :-1] = np.where(short, end_yaw[:, None], yaw[:, :-1])
    yaw[:, -1] = end_yaw
    return Paths(s_log=s_log, xy=xy, yaw=yaw, length=length, start_yaw=start_yaw,
                 end_yaw=end_yaw, spacing=float(spacing))


def point_at(paths: Paths, rows: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions and headings at arc length ``s`` on the paths of agents ``rows``.

    Args:
        paths: the paths.
        rows: (N,) agent indices.
        s: (N,) or (N, J) arc lengths [m] (any value: the paths extend straight).

    Returns:
        xy (N, [J,] 2) [m] and yaw (N, [J]) [rad].
    """
    rows = np.asarray(rows)
    s = np.asarray(s, dtype=np.float64)
    squeeze = s.ndim == 1
    if squeeze:
        s = s[:, None]
    x, y = points_at(paths, rows, s, planar=True)
    xy = np.stack([x, y], -1)
    k = paths.xy.shape[1]
    i = np.minimum(np.maximum(np.floor(s / paths.spacing).astype(np.int64), 0), k - 2)
    yaw = np.take(paths.yaw.reshape(-1), i + (rows * k)[:, None])
    neg = s < 0
    if neg.any():
        yaw = np.where(neg, paths.start_yaw[rows][:, None], yaw)
    if squeeze:
        return xy[:, 0], yaw[:, 0]
    return xy, yaw


def points_at(paths: Paths, rows: np.ndarray, s: np.ndarray, planar: bool = False):
    """The positions (N, J, 2) [m] of :func:`point_at` for (N, J) ``s``, without headings
    (``planar``: as two (N, J) arrays x and y, each a new array)."""
    rows = np.asarray(rows)
    s = np.asarray(s, dtype=np.float64)
    k = paths.xy.shape[1]
    u = s / paths.spacing
    i = np.minimum(np.maximum(np.floor(u).astype(np.int64), 0), k - 2)
    frac = u - i
    px, py, sx, sy, _ = paths._planes
    fv = i + (rows * k)[:, None]
    fs = i + (rows * (k - 1))[:, None]
    x = np.take(px, fv)
    x += frac * np.take(sx, fs)
    y = np.take(py, fv)
    y += frac * np.take(sy, fs)
    neg = s < 0
    if neg.any():
        y0 = paths.start_yaw[rows][:, None]
        x0, y0_ = np.take(px, rows * k)[:, None], np.take(py, rows * k)[:, None]
        x = np.where(neg, x0 + s * np.cos(y0), x)
        y = np.where(neg, y0_ + s * np.sin(y0), y)
    if planar:
        return x, y
    return np.stack([x, y], -1)


def project(paths: Paths, rows: np.ndarray, xy: np.ndarray, s_prev: np.ndarray,
            window: float) -> tuple[np.ndarray, np.ndarray]:
    """Arc length of the projection of points ``xy`` (N, 2) onto the paths of ``rows``.

    Only the segments within ``window`` metres of ``s_prev`` (N,) are searched, so a path that
    loops (roundabouts) cannot make the projection jump.

    Returns:
        s (N,) arc length [m] and the distance from the path (N,) [m].
    """
    rows = np.asarray(rows)
    n = rows.size
    if n == 0:
        return np.zeros(0), np.zeros(0)
    k = paths.xy.shape[1]
    w = int(np.ceil(window / paths.spacing))
    i0 = np.floor(s_prev / paths.spacing).astype(np.int64)
    idx = np.minimum(np.maximum(i0[:, None] + np.arange(-w, w + 1)[None], 0), k - 2)  # (N, 2w+1)
    # the vertices and segments of the window, gathered from flat planes (np.take is several
    # times faster than 2-d fancy indexing); the arithmetic is the (N, 2w+1, 2) one written
    # per coordinate: ``(rel * seg).sum(-1)`` is ``(rel_x seg_x + rel_y seg_y) + 0.0``
    # exactly (numpy's sum starts from +0.0, which only fixes the sign of a zero)
    px, py, sx, sy, sl2 = paths._planes
    fv = idx + (rows * k)[:, None]
    fs = idx + (rows * (k - 1))[:, None]
    ax, ay = np.take(px, fv), np.take(py, fv)
    segx, segy, l2 = np.take(sx, fs), np.take(sy, fs), np.take(sl2, fs)
    qx, qy = xy[:, 0:1], xy[:, 1:2]
    dot = (qx - ax) * segx
    dot += (qy - ay) * segy
    dot += 0.0
    pos = l2 > 0
    u = np.where(pos, dot / np.where(pos, l2, 1.0), 0.0)
    # the first segment extends backwards, the last one forwards
    lo = np.where(idx == 0, -np.inf, 0.0)
    hi = np.where(idx == k - 2, np.inf, 1.0)
    u = np.clip(u, lo, hi)
    d = np.hypot(qx - (ax + u * segx), qy - (ay + u * segy))
    j = d.argmin(1)
    rr = np.arange(n)
    s = (idx[rr, j] + u[rr, j]) * paths.spacing
    return s, d[rr, j]
