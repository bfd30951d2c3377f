"""Reactive background drivers: highway-env's Intelligent Driver Model on the logged path.

Each IDM agent keeps to its own logged path (:mod:`thomas_env.env.paths`) and chooses only its
speed, with highway-env's ``IDMVehicle.acceleration`` (same formula, same constants, see
:class:`~thomas_env.env.config.IDMConfig`), vectorised over agents::

    acc = a (1 - (v / v0)^delta) - a (d* / d)^2          (second term only with a leader)
    d*  = d0 + v T + v dv / (2 sqrt(a b)),  dv = (v_ego - v_lead) . u_ego
    acc = clip(acc, -acc_max, acc_max)

with ``a = comfort_acc_max``, ``b = -comfort_acc_min``, ``T = time_wanted``, ``d`` the
centre-to-centre distance along the path and ``d0 = jam_gap + (l_ego + l_lead) / 2`` (equal to
highway-env's ``DISTANCE_WANTED`` for two 5 m vehicles). highway-env's lane-change model (MOBIL)
does not apply: the path is the log's. The desired speed ``v0`` is the logged speed at the
current time, so an IDM agent with nothing ahead follows the log's speed profile, and one held
up stays behind schedule, as a real driver would.

The leader is the nearest agent (any type, controlled or not) whose centre lies within the
corridor ``(w_ego + w_other) / 2 + lateral_margin`` of probe points spaced ``path_step``
along the path ahead, up to ``lookahead``.
"""

from __future__ import annotations

import numpy as np

from thomas_env.env.config import IDMConfig
from thomas_env.env.paths import Paths, point_at


def not_zero(x: np.ndarray, eps: float = 1e-2) -> np.ndarray:
    """highway-env's ``utils.not_zero``, elementwise: ``x`` pushed away from 0 by ``eps``."""
    x = np.asarray(x, dtype=np.float64)
    return np.where(np.abs(x) > eps, x, np.where(x >= 0, eps, -eps))


def idm_acceleration(
    speed: np.ndarray,
    desired_speed: np.ndarray,
    gap: np.ndarray,
    dv: np.ndarray,
    has_leader: np.ndarray,
    length: np.ndarray,
    lead_length: np.ndarray,
    config: IDMConfig,
    delta: np.ndarray | float | None = None,
) -> np.ndarray:
    """IDM acceleration [m/s^2] (N,), highway-env's formula.

    Args:
        speed: (N,) own speed [m/s].
        desired_speed: (N,) ``v0`` [m/s].
        gap: (N,) centre-to-centre distance to the leader along the path [m].
        dv: (N,) own velocity minus the leader's, projected on the own heading [m/s].
        has_leader: (N,) bool.
        length, lead_length: (N,) vehicle lengths [m] (for ``d0``).
        config: IDM constants.
        delta: (N,) or scalar velocity exponent (default ``config.delta``).
    """
    a = config.comfort_acc_max
    v = np.maximum(speed, 0.0)
    v0 = np.abs(not_zero(np.maximum(desired_speed, 0.0), config.min_desired_speed))
    acc = a * (1.0 - np.power(v / v0, config.delta if delta is None else delta))
    ab = -config.comfort_acc_max * config.comfort_acc_min
    d0 = config.jam_gap + 0.5 * (length + lead_length)
    d_star = d0 + speed * config.time_wanted + speed * dv / (2.0 * np.sqrt(ab))
    interaction = a * np.power(d_star / not_zero(gap), 2)
    acc = np.where(has_leader, acc - interaction, acc)
    return np.clip(acc, -config.acc_max, config.acc_max)


def find_leaders(
    paths: Paths,
    rows: np.ndarray,
    s: np.ndarray,
    width: np.ndarray,
    others_xy: np.ndarray,
    others_width: np.ndarray,
    others_valid: np.ndarray,
    config: IDMConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest agent ahead on each IDM agent's path.

    Args:
        paths: logged paths.
        rows: (N,) indices of the IDM agents (into the A agents).
        s: (N,) their arc positions [m].
        width: (N,) their widths [m].
        others_xy: (A, 2) positions of every agent [m].
        others_width: (A,) widths [m].
        others_valid: (A,) bool, agents present.
        config: IDM settings (lookahead, probe spacing, corridor margin).

    Returns:
        leader (N,) agent index or -1, and gap (N,) centre distance along the path [m]
        (``inf`` without a leader).
    """
    n = len(rows)
    if n == 0:
        return np.zeros(0, np.int64), np.zeros(0)
    k = int(np.ceil(config.lookahead / config.path_step))
    offs = np.arange(k + 1) * config.path_step  # (K+1,)
    probe_xy, probe_yaw = point_at(paths, rows, s[:, None] + offs[None])  # (N, K+1, 2)
    rel = others_xy[None, None, :, :] - probe_xy[:, :, None, :]  # (N, K+1, A, 2)
    c = np.cos(probe_yaw)[..., None]
    sn = np.sin(probe_yaw)[..., None]
    lon = rel[..., 0] * c + rel[..., 1] * sn
    lat = -rel[..., 0] * sn + rel[..., 1] * c
    half = 0.5 * (width[:, None, None] + others_width[None, None, :]) + config.lateral_margin
    gap = offs[None, :, None] + lon  # along-path distance estimate from the probe
    hit = (
        (np.abs(lat) < half)
        & (np.abs(lon) <= 0.5 * config.path_step + 1e-9)
        & (gap > 0)
        & (gap <= config.lookahead)
        & others_valid[None, None, :]
    )
    hit[np.arange(n), :, rows] = False  # never oneself
    gap = np.where(hit, gap, np.inf).min(axis=1)  # (N, A)
    leader = gap.argmin(axis=1)
    best = gap[np.arange(n), leader]
    leader = np.where(np.isfinite(best), leader, -1)
    return leader.astype(np.int64), best
