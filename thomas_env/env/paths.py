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
    k = paths.xy.shape[1]
    r = rows[:, None]
    u = s / paths.spacing
    i = np.clip(np.floor(u).astype(np.int64), 0, k - 2)
    frac = u - i
    p0 = paths.xy[r, i]
    p1 = paths.xy[r, i + 1]
    xy = p0 + frac[..., None] * (p1 - p0)  # linear, also extrapolates past the last vertex
    yaw = paths.yaw[r, i]
    neg = s < 0
    if neg.any():
        y0 = paths.start_yaw[r]
        ext = paths.xy[r, 0] + s[..., None] * np.stack([np.cos(y0), np.sin(y0)], -1)
        xy = np.where(neg[..., None], ext, xy)
        yaw = np.where(neg, y0, yaw)
    if squeeze:
        return xy[:, 0], yaw[:, 0]
    return xy, yaw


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
    idx = np.clip(i0[:, None] + np.arange(-w, w + 1)[None], 0, k - 2)  # (N, 2w+1)
    r = rows[:, None]
    a = paths.xy[r, idx]
    seg = paths.xy[r, idx + 1] - a
    l2 = (seg ** 2).sum(-1)
    rel = xy[:, None, :] - a
    u = np.where(l2 > 0, (rel * seg).sum(-1) / np.where(l2 > 0, l2, 1.0), 0.0)
    # the first segment extends backwards, the last one forwards
    lo = np.where(idx == 0, -np.inf, 0.0)
    hi = np.where(idx == k - 2, np.inf, 1.0)
    u = np.clip(u, lo, hi)
    foot = a + u[..., None] * seg
    d = np.hypot(xy[:, None, 0] - foot[..., 0], xy[:, None, 1] - foot[..., 1])
    j = d.argmin(1)
    rr = np.arange(n)
    s = (idx[rr, j] + u[rr, j]) * paths.spacing
    return s, d[rr, j]
