"""Dynamics of controlled agents and expert actions by inverse dynamics.

Two models, both vectorised over agents (every argument is an (N,) array):

**Kinematic bicycle** (``DynamicsConfig.model = "bicycle"``), state ``(x, y, yaw, v)`` with
``v`` the signed speed along the heading [m/s], action ``(a, kappa)``: acceleration [m/s^2]
and path curvature [1/m] (or a steering angle [rad], ``kappa = tan(angle) / wheelbase``).
One step of ``dt`` is the semi-implicit Euler update (speed first, then heading, then
position, each using the freshly updated value)::

    v'   = clip(v + a dt, min_speed, max_speed)
    yaw' = yaw + kappa v' dt
    p'   = p + v' dt (cos yaw', sin yaw')

This form is exactly invertible: given the next position, ``v' = +-|p' - p| / dt`` and
``yaw'`` is the direction of the displacement, so the expert action reproduces the next
position exactly whenever it lies within the bounds. Each step's expert action aims at the
logged position from the *simulated* state, so errors never accumulate beyond what one step's
bounds refuse. When a bound does bind (tracker jitter of a parked car, start-up transients of a
track) the inverse picks the feasible action closest to the target: heading change clipped to
``kappa_max |v'| dt``, then the speed that projects the displacement onto that heading.
Below ``hold_distance`` of displacement the heading is held (jitter has no direction).

**Position delta** (``model = "delta"``), action ``(dx, dy)`` [m]: the displacement over one
step in the agent's heading frame (x forward, y left). The heading becomes the direction of
motion (held below ``hold_distance``); the speed is the displacement over ``dt``. Its inverse
is exact for any log within ``max_delta``.

Logged tracks that the bicycle cannot follow (sideways jitter, reversals within a few tenths of
a second, as in raw Argoverse 2 tracks) are reproduced exactly by the delta model; see
``tests/test_dynamics.py`` for both on generated scenes and on the real Argoverse 2 scenario.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from thomas_env.datatypes import Scene, Trajectory
from thomas_env.env.config import DynamicsConfig
from thomas_env.geometry.frames import wrap_angle


@dataclass(frozen=True, eq=False)
class KinematicState:
    """Per-agent dynamic state, all (N,) arrays.

    Attributes:
        x, y: position [m] in the scene frame.
        yaw: heading [rad].
        speed: signed speed along the heading [m/s] (negative when reversing).
    """

    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray

    @property
    def vx(self) -> np.ndarray:
        return self.speed * np.cos(self.yaw)

    @property
    def vy(self) -> np.ndarray:
        return self.speed * np.sin(self.yaw)

    def take(self, idx) -> KinematicState:
        return KinematicState(self.x[idx], self.y[idx], self.yaw[idx], self.speed[idx])


def action_bounds(config: DynamicsConfig) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of the action space, (2,) float32 each, in the caller's units.

    With ``normalize_actions`` both are ``-1`` / ``1``.
    """
    hi = physical_bounds(config)
    if config.normalize_actions:
        hi = np.ones(2)
    return (-hi).astype(np.float32), hi.astype(np.float32)


def physical_bounds(config: DynamicsConfig) -> np.ndarray:
    """(2,) symmetric bounds of the physical action (see :class:`DynamicsConfig`)."""
    if config.model == "delta":
        return np.array([config.max_delta, config.max_delta])
    second = config.max_curvature if config.steering == "curvature" else config.max_steering_angle
    return np.array([config.max_accel, second])


def to_physical(actions: np.ndarray, config: DynamicsConfig) -> np.ndarray:
    """(N, 2) caller actions -> physical units, clipped to the bounds."""
    hi = physical_bounds(config)
    a = np.asarray(actions, dtype=np.float64)
    if config.normalize_actions:
        a = a * hi
    return np.clip(a, -hi, hi)


def from_physical(actions: np.ndarray, config: DynamicsConfig) -> np.ndarray:
    """(N, 2) physical actions (within bounds) -> the caller's units (inverse of above)."""
    a = np.clip(np.asarray(actions, dtype=np.float64), -physical_bounds(config),
                physical_bounds(config))
    if config.normalize_actions:
        a = a / physical_bounds(config)
    return a


def _curvature(second: np.ndarray, config: DynamicsConfig) -> np.ndarray:
    if config.steering == "curvature":
        return second
    return np.tan(second) / config.wheelbase


def _second_from_curvature(kappa: np.ndarray, config: DynamicsConfig) -> np.ndarray:
    if config.steering == "curvature":
        return np.clip(kappa, -config.max_curvature, config.max_curvature)
    ang = np.arctan(kappa * config.wheelbase)
    return np.clip(ang, -config.max_steering_angle, config.max_steering_angle)


def max_curvature(config: DynamicsConfig) -> float:
    """Largest |curvature| [1/m] the steering bound allows."""
    if config.steering == "curvature":
        return float(config.max_curvature)
    return float(np.tan(config.max_steering_angle) / config.wheelbase)


def step(state: KinematicState, actions: np.ndarray, dt: float,
         config: DynamicsConfig) -> KinematicState:
    """Advance ``state`` by one step of ``dt`` [s] under physical ``actions`` (N, 2).

    Actions are clipped to the bounds (call :func:`to_physical` first for caller units).
    """
    act = np.clip(np.asarray(actions, dtype=np.float64), -physical_bounds(config),
                  physical_bounds(config))
    if config.model == "delta":
        c, s = np.cos(state.yaw), np.sin(state.yaw)
        gx = c * act[:, 0] - s * act[:, 1]
        gy = s * act[:, 0] + c * act[:, 1]
        d = np.hypot(gx, gy)
        moving = d > config.hold_distance
        yaw = np.where(moving, np.arctan2(gy, gx), state.yaw)
        speed = np.where(moving, d, gx * c + gy * s) / dt
        speed = np.clip(speed, config.min_speed, config.max_speed)
        return KinematicState(state.x + gx, state.y + gy, yaw, speed)
    v = np.clip(state.speed + act[:, 0] * dt, config.min_speed, config.max_speed)
    yaw = wrap_angle(state.yaw + _curvature(act[:, 1], config) * v * dt)
    return KinematicState(
        state.x + v * np.cos(yaw) * dt, state.y + v * np.sin(yaw) * dt, yaw, v
    )


#: the directions of :func:`inverse`'s comparison (reversing, forward) and the heading offset
#: of each (the displacement is behind the heading when reversing)
_SIGNS = np.array([[-1.0], [1.0]])
_TURN_OFFSETS = np.array([[np.pi], [0.0]])


def inverse(state: KinematicState, x_next: np.ndarray, y_next: np.ndarray, dt: float,
            config: DynamicsConfig) -> np.ndarray:
    """Expert actions (N, 2), physical units within the bounds, that bring ``state`` closest
    to the next positions ``(x_next, y_next)`` (N,) [m] in one step of ``dt`` [s].

    Exact (to float rounding) whenever the required action lies within the bounds.
    """
    dx = np.asarray(x_next, dtype=np.float64) - state.x
    dy = np.asarray(y_next, dtype=np.float64) - state.y
    d = np.hypot(dx, dy)
    moving = d > config.hold_distance
    c, s = np.cos(state.yaw), np.sin(state.yaw)
    if config.model == "delta":
        lon = c * dx + s * dy
        lat = -s * dx + c * dy
        return np.clip(np.stack([lon, lat], -1), -config.max_delta, config.max_delta)
    amax = config.max_accel
    kmax = max_curvature(config)
    lon = c * dx + s * dy
    phi = np.arctan2(dy, dx)
    # forward or reversing: whichever needs the smaller share of the bounds (a large turn in
    # one step and a reversal both put the displacement behind the heading)
    v_lo = np.maximum(state.speed - amax * dt, config.min_speed)
    v_hi = np.minimum(state.speed + amax * dt, config.max_speed)

    if config.min_speed < 0:
        # the share of the bounds each direction needs, reversing (row 0) and forward (row 1)
        # evaluated side by side: v = sign d / dt, turn = |wrap(phi + (pi or 0) - yaw)|
        v = _SIGNS * d / dt
        turn = np.abs(wrap_angle(phi + _TURN_OFFSETS - state.yaw))
        over_v = np.maximum(np.maximum(v_lo - v, v - v_hi), 0.0) / (amax * dt)
        over_k = turn / np.maximum(kmax * np.abs(v) * dt, 1e-12)
        need = np.maximum(over_v, over_k)
        reverse = need[0] < need[1]
    else:
        reverse = np.zeros(np.shape(d), bool)
    target_yaw = np.where(reverse, phi + np.pi, phi)
    v_want = np.where(moving, np.where(reverse, -d, d), lon) / dt
    v1 = np.clip(v_want, v_lo, v_hi)
    dyaw = np.where(moving, wrap_angle(target_yaw - state.yaw), 0.0)
    lim = kmax * np.abs(v1) * dt
    dyaw = np.clip(dyaw, -lim, lim)
    yaw1 = state.yaw + dyaw
    # best speed along the reachable heading (exact when nothing was clipped)
    v2 = np.clip((dx * np.cos(yaw1) + dy * np.sin(yaw1)) / dt, v_lo, v_hi)
    accel = (v2 - state.speed) / dt
    moves = np.abs(v2) * dt > 1e-9
    kappa = np.where(moves, dyaw / np.where(moves, v2 * dt, 1.0), 0.0)
    return np.stack([np.clip(accel, -amax, amax), _second_from_curvature(kappa, config)], -1)


def initial_state(traj: Trajectory, t: int, idx: np.ndarray | None = None,
                  hold_distance: float = 0.02) -> KinematicState:
    """Dynamic state of agents ``idx`` (default all) taken from the log at step ``t``.

    Speed and heading come from the backward difference of the logged positions when step
    ``t - 1`` is valid and the agent moved more than ``hold_distance`` (the same quantities
    the dynamics produce, so the replay starts consistent); otherwise from the logged velocity
    projected on the logged heading, and the logged heading.
    """
    idx = np.arange(traj.num_agents) if idx is None else np.asarray(idx)
    x = traj.x[idx, t].astype(np.float64)
    y = traj.y[idx, t].astype(np.float64)
    yaw = traj.yaw[idx, t].astype(np.float64)
    speed = traj.vx[idx, t] * np.cos(yaw) + traj.vy[idx, t] * np.sin(yaw)
    if t > 0:
        prev = traj.valid[idx, t - 1] & traj.valid[idx, t]
        dx = x - traj.x[idx, t - 1]
        dy = y - traj.y[idx, t - 1]
        d = np.hypot(dx, dy)
        dt = float(np.diff(traj.timestamps_ms[t - 1: t + 1])[0]) / 1000.0
        dt = dt if dt > 0 else 0.1
        lon = dx * np.cos(yaw) + dy * np.sin(yaw)
        fwd = lon >= 0
        phi = np.arctan2(dy, dx)
        ok = prev & (d > hold_distance)
        yaw = np.where(ok, np.where(fwd, phi, wrap_angle(phi + np.pi)), yaw)
        speed = np.where(ok, np.where(fwd, d, -d) / dt, np.where(prev, lon / dt, speed))
    return KinematicState(x, y, yaw, speed)


@dataclass(frozen=True, eq=False)
class Replay:
    """Result of :func:`replay_log`.

    Attributes:
        actions: (A, T - 1, 2) physical expert actions; step ``t``'s action moves the agent
            from ``t`` to ``t + 1`` (0 where the agent is not valid at both).
        trajectory: (A, T) simulated trajectory (equal to the log where no dynamics ran).
        error: (A, T) position error [m] against the log (0 where invalid).
    """

    actions: np.ndarray
    trajectory: Trajectory
    error: np.ndarray


def replay_log(scene: Scene, config: DynamicsConfig | None = None, start: int = 0,
               stop: int | None = None) -> Replay:
    """Drive every agent through the dynamics with expert actions, closed loop, over
    ``[start, stop)`` of the log.

    An agent enters at its first valid step (state from :func:`initial_state`) and follows the
    dynamics while it stays valid; after a gap it re-enters from the log.
    """
    config = DynamicsConfig() if config is None else config
    tr = scene.trajectory
    a, t_all = tr.x.shape
    stop = t_all if stop is None else min(stop, t_all)
    dt = scene.dt
    x, y, yaw, vx, vy = (np.zeros((a, t_all)) for _ in range(5))
    valid = np.zeros((a, t_all), bool)
    actions = np.zeros((a, max(t_all - 1, 0), 2))
    st = initial_state(tr, start, hold_distance=config.hold_distance)

    def put(t, s, m):
        x[m, t], y[m, t], yaw[m, t] = s.x[m], s.y[m], s.yaw[m]
        vx[m, t], vy[m, t] = s.vx[m], s.vy[m]
        valid[m, t] = True

    put(start, st, tr.valid[:, start])
    for t in range(start, stop - 1):
        go = tr.valid[:, t] & tr.valid[:, t + 1]
        act = inverse(st, tr.x[:, t + 1], tr.y[:, t + 1], dt, config)
        act = np.where(go[:, None], act, 0.0)
        actions[:, t] = act
        nxt = step(st, act, dt, config)
        enter = ~tr.valid[:, t] & tr.valid[:, t + 1]
        if enter.any():
            fresh = initial_state(tr, t + 1, hold_distance=config.hold_distance)
            nxt = KinematicState(*(np.where(enter, getattr(fresh, f), getattr(nxt, f))
                                   for f in ("x", "y", "yaw", "speed")))
        put(t + 1, nxt, tr.valid[:, t + 1])
        st = nxt
    sim = Trajectory(x=x, y=y, yaw=yaw, vx=vx, vy=vy, valid=valid,
                     timestamps_ms=tr.timestamps_ms)
    err = np.where(valid, np.hypot(x - tr.x, y - tr.y), 0.0)
    return Replay(actions=actions, trajectory=sim, error=err)
