"""Pure environment core: ``reset(scene, rng, config) -> State`` and ``step(state, actions)``.

The core never mutates its inputs: :func:`step` returns a new :class:`State`. Everything is
vectorised numpy over the scene's A agents; the PettingZoo and Gymnasium shells
(:mod:`thomas_env.env.parallel_env`, :mod:`thomas_env.env.wrappers`) only convert dicts.

Timeline. An episode starts at ``start`` (default the scene's current step, i.e. the last
history step, so the first observation has a full history) and ends at ``end`` (the log's last
step, or ``start + max_steps``). The simulated trajectory holds the log for every step up to
``start``; each :func:`step` fills one more column ``t + 1``:

* agents present in the log at ``t`` and ``t + 1`` continue: controlled agents through the
  dynamics (:mod:`thomas_env.env.dynamics`), background agents by log replay or IDM
  (:mod:`thomas_env.env.idm`);
* agents absent at ``t`` that the log shows at ``t + 1`` enter from the log (first time only);
* agents that the log drops at ``t + 1`` leave for good (a controlled one is truncated);
* a controlled agent that collides or leaves the drivable area is terminated (configurable):
  it is still present at ``t + 1`` (where it crashed) and removed after. Only agents that
  acted are checked; an agent is never terminated on the step it enters.

Per controlled agent the step records progress along its logged path, the box-overlap
collision and off-road flags and the accelerations the comfort term needs
(:mod:`thomas_env.env.rewards`).

Predictions and online scoring are helpers here (:func:`snapshot`, :func:`score_prediction`)
that the shells call once per step for the whole scene.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np

from thomas_env.datatypes import (
    Condition,
    JointPrediction,
    LaneGraph,
    Scene,
    Snapshot,
    Trajectory,
)
from thomas_env.datatypes.prediction import _readonly_array
from thomas_env.env import dynamics as dyn
from thomas_env.env import rewards as rew
from thomas_env.env.config import EnvConfig
from thomas_env.env.idm import find_leaders, idm_acceleration
from thomas_env.env.paths import Paths, build_paths, point_at, project
from thomas_env.errors import EnvError
from thomas_env.geometry.collision import reach
from thomas_env.geometry.frames import resample_polyline, wrap_angle

_NO_LANES = LaneGraph.empty()  # stands in for the lanes while a step's snapshot is cut


@dataclass(frozen=True, eq=False)
class SceneStatics:
    """Per-scene quantities computed once per scene and env config (:func:`scene_statics`).

    Attributes:
        paths: every agent's logged path.
        log_speed: (A, T) logged speed [m/s].
        length, width: (A,) footprints [m], unsized agents given the nominal footprint.
        offroad_checked: (A,) bool, agent types checked against the drivable area.
        centerlines: (M, P, 2) lanelet centerlines resampled to the observation's P points.
        drivable: prepared shapely geometry of the drivable area, or None without lanelets.
        snapshot_lanes: the scene's lanes as :meth:`Snapshot.from_scene` hands them to a
            predictor (read-only views, made once per scene and shared by every step's
            snapshot: a lane graph holds two arrays per lanelet, too many to re-wrap each step).
    """

    paths: Paths
    log_speed: np.ndarray
    length: np.ndarray
    width: np.ndarray
    offroad_checked: np.ndarray
    centerlines: np.ndarray
    drivable: object
    snapshot_lanes: LaneGraph

    # Derived quantities below are computed on first use and kept on this object (one per
    # scene and config, kept by the env), so every episode on the scene shares them.

    @cached_property
    def centerline_xy(self) -> tuple[np.ndarray, np.ndarray]:
        """(M, P) x and (M, P) y of :attr:`centerlines`, each contiguous."""
        cl = self.centerlines
        return np.ascontiguousarray(cl[..., 0]), np.ascontiguousarray(cl[..., 1])

    @cached_property
    def box_reach(self) -> np.ndarray:
        """(A,) half diagonal of each footprint [m]: two boxes whose centres are farther
        apart than the sum cannot overlap."""
        return reach(self.length, self.width, "boxes")

    def log_offroad(self, trajectory: Trajectory) -> np.ndarray:
        """(A, T) bool, :func:`rewards.offroad` of every logged position of ``trajectory``
        (the scene's log; computed on first use, as the same point test of each position)."""
        got = self.__dict__.get("_log_offroad")
        if got is None or got[0] is not trajectory:
            a, t = trajectory.x.shape
            xy = np.stack([trajectory.x.ravel(), trajectory.y.ravel()], -1)
            got = (trajectory, rew.offroad(self.drivable, xy).reshape(a, t))
            self.__dict__["_log_offroad"] = got
        return got[1]


def scene_statics(scene: Scene, config: EnvConfig) -> SceneStatics:
    """The :class:`SceneStatics` of ``scene`` under ``config`` (its ``lane_points`` and
    ``RewardConfig``'s footprint and off-road fields), computed afresh: an env computes them
    once per scene and passes them to :func:`reset`
    (:class:`~thomas_env.env.parallel_env.ThomasParallelEnv` keeps them beside its scenes)."""
    rc, oc = config.reward, config.observation
    tr = scene.trajectory
    ag = scene.agents
    length = np.where(ag.size_valid & (ag.length > 0), ag.length, rc.unsized_length)
    width = np.where(ag.size_valid & (ag.width > 0), ag.width, rc.unsized_width)
    lanes = scene.lanes
    p = oc.lane_points
    if lanes.num_lanelets:
        cl = lanes.centerlines
        if cl.shape[1] != p:
            cl = np.stack([resample_polyline(c, p) for c in cl])
        drivable = lanes.drivable_area
        import shapely

        if drivable.is_empty:
            drivable = None
        else:
            shapely.prepare(drivable)
    else:
        cl = np.zeros((0, p, 2))
        drivable = None
    return SceneStatics(
        paths=build_paths(tr),
        log_speed=np.hypot(tr.vx, tr.vy),
        length=length.astype(np.float64),
        width=width.astype(np.float64),
        offroad_checked=np.isin(ag.types, np.asarray(rc.offroad_types)),
        centerlines=np.asarray(cl, dtype=np.float64),
        drivable=drivable,
        # after drivable_area was computed: the read-only copy inherits the cached geometry
        snapshot_lanes=Snapshot.from_scene(scene, step=0, history_steps=1).lanes,
    )


@dataclass(frozen=True, eq=False)
class State:
    """The simulation at step ``t``.

    Attributes:
        scene: the logged scene (ground truth).
        statics: per-scene precomputed quantities.
        config: the env config.
        t: current step (index into the log).
        start, end: first and last step of the episode.
        x, y, yaw, vx, vy: (A, T) simulated states; columns ``> t`` are 0.
        valid: (A, T) bool, simulated presence (columns ``> t`` False).
        speed: (A,) signed dynamic speed at ``t`` [m/s].
        path_s: (A,) arc position along the agent's logged path at ``t`` [m].
        route_offset: (A,) distance from the logged path at ``t`` [m].
        controlled: (A,) bool, agents that take the caller's actions.
        seen: (A,) bool, agents that have been present during the episode.
        finished: (A,) bool, agents whose episode is over (left, terminated, truncated).
        collided, offroad: (A,) bool events of the last step (controlled agents).
        terminated, truncated: (A,) bool, set by the last step for controlled agents.
        progress: (A,) advance along the logged path during the last step [m].
        accel, lat_accel, jerk: (A,) longitudinal / lateral acceleration [m/s^2] and
            longitudinal jerk [m/s^3] of the last step (controlled agents).
        idm_delta: (A,) IDM velocity exponent per agent.
        episode_steps: number of steps taken.
        plan: (A, H, 2) positions [m] a ``"predictor"`` background follows: the most probable
            joint mode of the prediction made at ``plan_step`` (step k of the plan is
            ``plan_step + 1 + k``); None until the shell sets one (:func:`with_plan`).
        plan_step: step the plan was made at.
        plan_valid: (A,) bool, agents the plan forecasts.
    """

    scene: Scene
    statics: SceneStatics
    config: EnvConfig
    t: int
    start: int
    end: int
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    valid: np.ndarray
    speed: np.ndarray
    path_s: np.ndarray
    route_offset: np.ndarray
    controlled: np.ndarray
    seen: np.ndarray
    finished: np.ndarray
    collided: np.ndarray
    offroad: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    progress: np.ndarray
    accel: np.ndarray
    lat_accel: np.ndarray
    jerk: np.ndarray
    idm_delta: np.ndarray
    episode_steps: int = 0
    plan: np.ndarray | None = None
    plan_step: int = -1
    plan_valid: np.ndarray | None = None

    @property
    def num_agents(self) -> int:
        return self.scene.num_agents

    @property
    def present(self) -> np.ndarray:
        """(A,) bool, agents present at ``t``."""
        return self.valid[:, self.t]

    @property
    def acting(self) -> np.ndarray:
        """(A,) bool, controlled agents that take an action at ``t``."""
        return self.controlled & self.valid[:, self.t] & ~self.finished

    @property
    def done(self) -> bool:
        """True when the episode has reached its last step."""
        return self.t >= self.end

    @property
    def xy(self) -> np.ndarray:
        """(A, 2) positions at ``t`` [m]."""
        return np.stack([self.x[:, self.t], self.y[:, self.t]], -1)

    def trajectory(self) -> Trajectory:
        """The simulated trajectory (A, T); steps after ``t`` invalid. Read-only views of the
        state's arrays (no copy): writing into them raises instead of changing the
        simulation."""
        ro = _readonly_array
        return Trajectory(x=ro(self.x), y=ro(self.y), yaw=ro(self.yaw), vx=ro(self.vx),
                          vy=ro(self.vy), valid=ro(self.valid),
                          timestamps_ms=ro(self.scene.trajectory.timestamps_ms))

    def to_scene(self) -> Scene:
        """The global scene as simulated so far (the log's agents, lanes and provenance)."""
        return dataclasses.replace(self.scene, trajectory=self.trajectory())


def _controlled_mask(scene: Scene, config: EnvConfig, present: np.ndarray) -> np.ndarray:
    c = config.controlled
    a = scene.num_agents
    if c == "all":
        return np.ones(a, bool)
    if c == "none":
        return np.zeros(a, bool)
    if c == "ego":
        m = scene.interesting_agent.astype(bool) & scene.trajectory.valid.any(1)
        if not m.any():  # no ego in this scene: the first agent present at the start
            m = np.zeros(a, bool)
            if present.any():
                m[int(np.argmax(present))] = True
        return m
    if c == "initial":
        return present.copy()
    ids = scene.agents.ids.astype(str)
    m = np.isin(ids, np.asarray(c, dtype=str))
    missing = sorted(set(c) - set(ids.tolist()))
    if missing:
        raise EnvError(f"controlled agent(s) {missing} are not tracks of this scene",
                       agent=missing[0], scene=scene.scene_id)
    return m


def reset(scene: Scene, rng: np.random.Generator, config: EnvConfig | None = None,
          statics: SceneStatics | None = None) -> State:
    """The state at the episode's first step.

    Args:
        scene: the logged scene.
        rng: seeded generator (draws the per-agent IDM exponents when
            ``IDMConfig.delta_range`` is set).
        config: env config (default :class:`EnvConfig` ()).
        statics: :func:`scene_statics` of ``scene`` and ``config`` (None: computed here; an
            env passes the ones it keeps, so that every episode on a scene shares them).

    Raises:
        EnvError: no valid agent at the start step, a start step with no step after it, or
            controlled ids that are not tracks of the scene.
    """
    config = EnvConfig() if config is None else config
    tr = scene.trajectory
    a, t_all = tr.x.shape
    start = scene.current_step if config.start_step is None else int(config.start_step)
    if a == 0 or not tr.valid.any():
        raise EnvError("the scene has no valid agents", scene=scene.scene_id, step=start)
    if start >= t_all - 1:
        raise EnvError(f"start step {start} leaves no step in a log of {t_all} steps",
                       scene=scene.scene_id, step=start)
    present = tr.valid[:, start]
    if not present.any():
        raise EnvError("no agent is valid at the start step", scene=scene.scene_id, step=start)
    end = t_all - 1 if config.max_steps is None else min(t_all - 1, start + config.max_steps)
    statics = scene_statics(scene, config) if statics is None else statics
    keep = np.zeros((a, t_all), bool)
    keep[:, : start + 1] = True
    m = keep & tr.valid

    def z(v):
        return np.where(m, v, 0.0).astype(np.float64)

    kin = dyn.initial_state(tr, start, hold_distance=config.dynamics.hold_distance)
    if config.idm.delta_range is not None:
        lo, hi = config.idm.delta_range
        idm_delta = rng.uniform(lo, hi, size=a)
    else:
        idm_delta = np.full(a, float(config.idm.delta))
    zeros = np.zeros(a)
    f = np.zeros(a, bool)
    return State(
        scene=scene,
        statics=statics,
        config=config,
        t=start,
        start=start,
        end=end,
        x=z(tr.x),
        y=z(tr.y),
        yaw=z(tr.yaw),
        vx=z(tr.vx),
        vy=z(tr.vy),
        valid=m,
        speed=np.where(present, kin.speed, 0.0),
        path_s=statics.paths.s[:, start].copy(),
        route_offset=zeros.copy(),
        controlled=_controlled_mask(scene, config, present),
        seen=present.copy(),
        finished=f.copy(),
        collided=f.copy(),
        offroad=f.copy(),
        terminated=f.copy(),
        truncated=f.copy(),
        progress=zeros.copy(),
        accel=zeros.copy(),
        lat_accel=zeros.copy(),
        jerk=zeros.copy(),
        idm_delta=idm_delta,
    )


def step(state: State, actions: np.ndarray) -> State:
    """Advance ``state`` by one step.

    The step's jobs, each a function of ``state`` (at ``t``) alone: move the controlled agents
    (:func:`_move_controlled`), the background agents (:func:`_move_background`) and the
    entering ones (:func:`_move_entering`) to ``t + 1`` (three disjoint sets of agents), then
    find the events of the controlled agents that acted (:func:`_events`) and whose episode
    ends (:func:`_episode_ends`).

    Args:
        state: the current state.
        actions: (A, 2) actions in the caller's units (see
            :class:`~thomas_env.env.config.DynamicsConfig`); only the rows of
            ``state.acting`` agents are read. Must be finite there.

    Raises:
        EnvError: the episode is over, or an acting agent's action is not finite.
    """
    actions = _checked_actions(state, actions)
    a, t1, dt = state.num_agents, state.t + 1, state.scene.dt
    alive = state.valid[:, state.t] & ~state.finished
    log_next = state.scene.trajectory.valid[:, t1]
    cont = alive & log_next  # present at t and t + 1
    leave = alive & ~log_next
    enter = ~state.seen & log_next
    now = cont | enter
    acted = cont & state.controlled

    ctrl, effort = _move_controlled(state, actions, np.flatnonzero(acted))
    entering = _move_entering(state, np.flatnonzero(enter))
    moves = [ctrl, *_move_background(state, np.flatnonzero(cont & ~state.controlled)), entering]
    x, y, yaw = state.x.copy(), state.y.copy(), state.yaw.copy()
    vx, vy, valid = state.vx.copy(), state.vy.copy(), state.valid.copy()
    speed = np.zeros(a)
    path_s = state.path_s.copy()
    for m in moves:
        r = m.rows
        x[r, t1], y[r, t1], yaw[r, t1] = m.x, m.y, m.yaw
        vx[r, t1], vy[r, t1] = m.vx, m.vy
        speed[r] = m.speed
        path_s[r] = m.path_s
    valid[:, t1] = now
    gone = np.flatnonzero(~now)
    if gone.size:
        for arr in (x, y, yaw, vx, vy):
            arr[gone, t1] = 0.0
    route_offset = state.route_offset.copy()
    route_offset[ctrl.rows] = effort.route_offset
    route_offset[entering.rows] = 0.0
    progress, accel, lat_accel = (_scatter(a, ctrl.rows, v) for v in
                                  (effort.progress, effort.accel, effort.lat_accel))

    collided, offroad = _events(state, np.flatnonzero(acted), x[:, t1], y[:, t1], yaw[:, t1],
                                now)
    term, trunc, finished = _episode_ends(state, collided, offroad, now, leave)
    jerk = np.where(acted, (accel - state.accel) / dt, 0.0)
    # no jerk on an agent's first acting step: the episode's first, or the first after it
    # entered (its previous acceleration is no action's)
    entered_now = ~state.valid[:, state.t - 1] if state.t > 0 else np.ones(a, bool)
    jerk = np.where((state.episode_steps == 0) | entered_now, 0.0, jerk)
    return dataclasses.replace(
        state,
        t=t1,
        x=x, y=y, yaw=yaw, vx=vx, vy=vy, valid=valid,
        speed=speed,
        path_s=path_s,
        route_offset=route_offset,
        seen=state.seen | enter,
        finished=finished,
        collided=collided,
        offroad=offroad,
        terminated=term,
        truncated=trunc,
        progress=progress,
        accel=accel,
        lat_accel=lat_accel,
        jerk=jerk,
        episode_steps=state.episode_steps + 1,
    )


class _Move(NamedTuple):
    """Agents ``rows`` at ``t + 1``, as one of the step's moves computes them.

    Attributes:
        rows: (R,) agent indices.
        x, y: (R,) positions [m]; yaw: (R,) headings [rad]; vx, vy: (R,) velocities [m/s].
        speed: (R,) signed dynamic speed [m/s].
        path_s: (R,) arc position along the agent's logged path [m].
    """

    rows: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    speed: np.ndarray
    path_s: np.ndarray


class _Effort(NamedTuple):
    """What the controlled agents' move records for the reward, each (R,) over its rows:
    ``progress`` along the logged path [m], ``accel`` / ``lat_accel`` longitudinal / lateral
    acceleration [m/s^2] and ``route_offset``, the distance from the logged path [m]."""

    progress: np.ndarray
    accel: np.ndarray
    lat_accel: np.ndarray
    route_offset: np.ndarray


_NOWHERE = np.zeros(0)
_NO_MOVE = _Move(np.zeros(0, np.int64), *([_NOWHERE] * 7))


def _scatter(a: int, rows: np.ndarray, values: np.ndarray) -> np.ndarray:
    """(a,) zeros with ``values`` (R,) at ``rows`` (R,)."""
    out = np.zeros(a)
    out[rows] = values
    return out


def _checked_actions(state: State, actions) -> np.ndarray:
    """``actions`` as an (A, 2) float64 array.

    Raises:
        EnvError: the episode is over, a shape other than (A, 2), or a non-finite action of
            an acting agent.
    """
    scene, t = state.scene, state.t
    if t >= state.end:
        raise EnvError("the episode is over; call reset()", step=t, scene=scene.scene_id)
    actions = np.asarray(actions, dtype=np.float64)
    if actions.shape != (state.num_agents, 2):
        raise EnvError(f"actions must be ({state.num_agents}, 2), got {actions.shape}",
                       step=t, scene=scene.scene_id)
    bad = state.acting & ~np.isfinite(actions).all(1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise EnvError("action is not finite", agent=str(scene.agents.ids[i]), step=t,
                       scene=scene.scene_id)
    return actions


def _move_controlled(state: State, actions: np.ndarray, rows: np.ndarray
                     ) -> tuple[_Move, _Effort]:
    """Controlled agents ``rows`` (present at ``t`` and ``t + 1``) through the dynamics with
    their ``actions`` (A, 2) (caller units), projected onto their logged paths."""
    if rows.size == 0:
        return _NO_MOVE, _Effort(_NOWHERE, _NOWHERE, _NOWHERE, _NOWHERE)
    cfg, t, dt = state.config, state.t, state.scene.dt
    kin = dyn.KinematicState(state.x[rows, t], state.y[rows, t], state.yaw[rows, t],
                             state.speed[rows])
    nk = dyn.step(kin, dyn.to_physical(actions[rows], cfg.dynamics), dt, cfg.dynamics)
    s_new, off = project(state.statics.paths, rows, np.stack([nk.x, nk.y], -1),
                         state.path_s[rows], cfg.reward.route_window)
    return (_Move(rows, nk.x, nk.y, nk.yaw, nk.vx, nk.vy, nk.speed, s_new),
            _Effort(progress=s_new - state.path_s[rows], accel=(nk.speed - kin.speed) / dt,
                    lat_accel=nk.speed * wrap_angle(nk.yaw - kin.yaw) / dt, route_offset=off))


def _move_background(state: State, rows: np.ndarray) -> list[_Move]:
    """Background agents ``rows`` (present at ``t`` and ``t + 1``) by
    ``EnvConfig.background``: log replay, IDM, or the predictor's plan (:func:`_plan_moves`)
    with IDM for the agents that cannot follow it. Disjoint moves."""
    mode = state.config.background
    if mode == "log":
        tr, t1 = state.scene.trajectory, state.t + 1
        yaw = tr.yaw[rows, t1]
        return [_from_log(state, rows, tr.vx[rows, t1] * np.cos(yaw)
                          + tr.vy[rows, t1] * np.sin(yaw))]
    if rows.size == 0:
        return []
    if mode == "predictor":
        follow, planned = _plan_moves(state, rows)
        rest = rows[~follow]
        return [planned, _idm_moves(state, rest)] if rest.size else [planned]
    return [_idm_moves(state, rows)]


def _move_entering(state: State, rows: np.ndarray) -> _Move:
    """Agents ``rows`` that enter at ``t + 1``: the log's state there, the speed as the
    dynamics would have it (:func:`~thomas_env.env.dynamics.initial_state`)."""
    if rows.size == 0:
        return _NO_MOVE
    kin0 = dyn.initial_state(state.scene.trajectory, state.t + 1, rows,
                             hold_distance=state.config.dynamics.hold_distance)
    return _from_log(state, rows, kin0.speed)


def _from_log(state: State, rows: np.ndarray, speed: np.ndarray) -> _Move:
    """Agents ``rows`` at their logged state of ``t + 1``, with dynamic ``speed`` (R,) [m/s]."""
    tr, t1 = state.scene.trajectory, state.t + 1
    return _Move(rows, tr.x[rows, t1], tr.y[rows, t1], tr.yaw[rows, t1], tr.vx[rows, t1],
                 tr.vy[rows, t1], speed, state.statics.paths.s[rows, t1])


def _events(state: State, rows: np.ndarray, x1: np.ndarray, y1: np.ndarray, yaw1: np.ndarray,
            now: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A,) bool collided and (A,) bool off-road at ``t + 1`` of the agents ``rows`` (the
    controlled agents that acted), given every agent's new pose ``x1, y1`` (A,) [m], ``yaw1``
    (A,) [rad] and presence ``now`` (A,); with ``RewardConfig.ignore_logged_events`` the
    collisions and off-road positions the log has at ``t + 1`` do not count."""
    st, tr, t1 = state.statics, state.scene.trajectory, state.t + 1
    ignore_logged = state.config.reward.ignore_logged_events
    collided = np.zeros(state.num_agents, bool)
    offroad = np.zeros(state.num_agents, bool)
    if rows.size == 0:
        return collided, offroad
    xy1 = np.stack([x1, y1], -1)
    log_xy = np.stack([tr.x[:, t1], tr.y[:, t1]], -1)
    collided[rows] = rew.collisions(rows, xy1, yaw1, now, st.length, st.width,
                                    log_xy=log_xy if ignore_logged else None,
                                    log_yaw=tr.yaw[:, t1], log_valid=tr.valid[:, t1],
                                    radius=st.box_reach)
    chk = rows[st.offroad_checked[rows]]
    if chk.size:
        off = rew.offroad(st.drivable, xy1[chk])
        if ignore_logged and off.any():
            off &= ~(st.log_offroad(tr)[chk, t1] & tr.valid[chk, t1])
        offroad[chk] = off
    return collided, offroad


def _episode_ends(state: State, collided: np.ndarray, offroad: np.ndarray, now: np.ndarray,
                  leave: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A,) bool terminated, truncated and finished after the step: a controlled agent that
    collided or went off-road is terminated (``RewardConfig.terminate_on_*``), one that the
    log drops (``leave``) or that is present (``now``) at the episode's last step is truncated;
    every agent that left, was terminated or reached the last step is finished."""
    rc = state.config.reward
    ctrl = state.controlled
    term = ctrl & now & ((collided & rc.terminate_on_collision)
                         | (offroad & rc.terminate_on_offroad))
    last = state.t + 1 >= state.end
    trunc = ctrl & ((leave & ~state.finished) | (now & ~term & last))
    finished = state.finished | leave | term | (now & last)
    return term, trunc, finished


def with_plan(state: State, prediction: JointPrediction | None) -> State:
    """``state`` with the most probable joint mode of ``prediction`` (made at ``state.t``) as
    the plan a ``"predictor"`` background follows."""
    if prediction is None:
        return dataclasses.replace(state, plan=None, plan_step=-1, plan_valid=None)
    best = int(np.argmax(np.asarray(prediction.probabilities)))
    return dataclasses.replace(state, plan=np.asarray(prediction.trajectories)[best],
                               plan_step=state.t,
                               plan_valid=np.asarray(prediction.valid_agents, bool).copy())


def _plan_moves(state: State, bi: np.ndarray) -> tuple[np.ndarray, _Move]:
    """Background agents ``bi`` (R,) towards their planned position at ``t + 1`` through the
    bicycle model: (R,) bool, the agents that follow the plan, and their move. The others (no
    plan, not forecast, past the plan's end, or whose next position would overlap another
    agent or leave the drivable area) are left for IDM."""
    follow = np.zeros(bi.size, bool)
    plan = state.plan
    if plan is None:
        return follow, _NO_MOVE
    t, t1, dt = state.t, state.t + 1, state.scene.dt
    k = t1 - state.plan_step - 1
    if not 0 <= k < plan.shape[1]:
        return follow, _NO_MOVE
    cfg = state.config.dynamics
    st = state.statics
    ok = state.plan_valid[bi]
    kin = dyn.KinematicState(state.x[bi, t], state.y[bi, t], state.yaw[bi, t], state.speed[bi])
    phys = dyn.inverse(kin, plan[bi, k, 0], plan[bi, k, 1], dt, cfg)
    nk = dyn.step(kin, phys, dt, cfg)
    nxy = np.stack([nk.x, nk.y], -1)
    # the safety fallback: the new box must not overlap another present agent (at its current
    # position) nor leave the road
    xy_t = np.stack([state.x[:, t], state.y[:, t]], -1)
    present = state.valid[:, t] & ~state.finished
    all_xy = xy_t.copy()
    all_xy[bi] = nxy
    all_yaw = state.yaw[:, t].copy()
    all_yaw[bi] = nk.yaw
    hit = rew.collisions(bi, all_xy, all_yaw, present, st.length, st.width, radius=st.box_reach)
    off = np.zeros(bi.size, bool)
    chk = st.offroad_checked[bi]
    if chk.any() and st.drivable is not None:
        off[chk] = rew.offroad(st.drivable, nxy[chk])
        was = rew.offroad(st.drivable, xy_t[bi[chk]])
        off[chk] &= ~was  # an agent already off the lanelets (a driveway) may stay there
    follow = ok & ~hit & ~off
    f = bi[follow]
    s_new = _NOWHERE
    if f.size:
        s_new, _ = project(st.paths, f, nxy[follow], state.path_s[f],
                           state.config.reward.route_window)
    return follow, _Move(f, nk.x[follow], nk.y[follow], nk.yaw[follow], nk.vx[follow],
                         nk.vy[follow], nk.speed[follow], s_new)


def _idm_moves(state: State, bi: np.ndarray) -> _Move:
    """IDM move of background agents ``bi`` (R,) along their logged paths to ``t + 1``."""
    cfg = state.config.idm
    st = state.statics
    t, dt = state.t, state.scene.dt
    now = state.valid[:, t] & ~state.finished
    xy = np.stack([state.x[:, t], state.y[:, t]], -1)
    s0 = state.path_s[bi]
    v = np.maximum(state.speed[bi], 0.0)
    leader, gap = find_leaders(st.paths, bi, s0, st.width[bi], xy, st.width, now, cfg)
    has = leader >= 0
    lead = np.where(has, leader, 0)
    _, yaw_here = point_at(st.paths, bi, s0)
    u = np.stack([np.cos(yaw_here), np.sin(yaw_here)], -1)
    lead_v = np.stack([state.vx[lead, t], state.vy[lead, t]], -1)
    dv = v - (lead_v * u).sum(-1)
    acc = idm_acceleration(v, st.log_speed[bi, t], np.where(has, gap, 1.0), dv, has,
                           st.length[bi], st.length[lead], cfg, state.idm_delta[bi])
    v1 = np.maximum(v + acc * dt, 0.0)
    s1 = s0 + 0.5 * (v + v1) * dt
    p1, yaw1 = point_at(st.paths, bi, s1)
    return _Move(bi, p1[:, 0], p1[:, 1], yaw1, v1 * np.cos(yaw1), v1 * np.sin(yaw1), v1, s1)


def expert_actions(state: State) -> np.ndarray:
    """(A, 2) actions (caller units) that bring every agent to its logged position at
    ``t + 1`` (0 for agents without a logged next step)."""
    tr = state.scene.trajectory
    t = state.t
    t1 = min(t + 1, tr.num_steps - 1)
    ok = state.valid[:, t] & tr.valid[:, t1] & (t1 > t)
    return actions_towards(state, np.stack([tr.x[:, t1], tr.y[:, t1]], -1), ok)


def actions_towards(state: State, xy_next: np.ndarray, ok: np.ndarray | None = None
                    ) -> np.ndarray:
    """(A, 2) actions (caller units) that bring each agent as close as the dynamics allow to
    ``xy_next`` (A, 2) [m] at ``t + 1`` (inverse dynamics; 0 where ``ok`` (A,) is False or the
    agent is absent)."""
    t = state.t
    cfg = state.config.dynamics
    kin = dyn.KinematicState(state.x[:, t], state.y[:, t], state.yaw[:, t], state.speed)
    xy_next = np.asarray(xy_next, dtype=np.float64)
    phys = dyn.inverse(kin, xy_next[:, 0], xy_next[:, 1], state.scene.dt, cfg)
    ok = state.valid[:, t] if ok is None else ok & state.valid[:, t]
    return np.where(ok[:, None], dyn.from_physical(phys, cfg), 0.0)


def targets(state: State) -> np.ndarray:
    """(A,) bool, the agents asked for and scored at ``t`` (``ScoringConfig.targets``)."""
    if state.config.scoring.targets == "present":
        return state.valid[:, state.t].copy()
    return state.scene.tracks_to_predict.astype(bool) & state.valid[:, state.t]


def snapshot(state: State, condition: Condition | None = None) -> Snapshot:
    """What the predictor sees at ``t``: the *simulated* last ``history_steps`` steps (and,
    for a conditional query, ``condition``: one agent's given future).

    Built by :meth:`Snapshot.from_scene` on the simulated scene with the step's
    :func:`targets` as ``tracks_to_predict``: steps before the log's start are padded as
    invalid (timestamps extended back by ``dt``), and every array is a read-only view (or a
    read-only padded copy), so a predictor that writes into its snapshot raises instead of
    changing the simulation. The lanes are the scene's, made read-only once per scene
    (:attr:`SceneStatics.snapshot_lanes`; the same object at every step).
    """
    sc = state.config.scoring
    scene = dataclasses.replace(state.scene, trajectory=state.trajectory(),
                                tracks_to_predict=targets(state), lanes=_NO_LANES)
    snap = Snapshot.from_scene(scene, step=state.t, history_steps=sc.history_steps,
                               future_steps=sc.future_steps, condition=condition)
    # the scene's read-only lanes, cut once per scene by the same constructor (SceneStatics)
    return dataclasses.replace(snap, lanes=state.statics.snapshot_lanes)


def scorable(state: State) -> bool:
    """True when the log holds the next ``future_steps`` steps after ``t``."""
    sc = state.config.scoring
    return sc.enabled and state.t + sc.future_steps <= state.scene.num_steps - 1


def scoring_scene(state: State) -> Scene:
    """The scene the step's prediction is scored on: simulated up to ``t`` (so the metrics'
    current positions are the prediction's origins), the log after ``t`` (ground truth),
    and the step's targets as ``tracks_to_predict``."""
    tr = state.scene.trajectory
    t = state.t
    cut = np.arange(tr.num_steps)[None, :] <= t

    def mix(sim, log):
        return np.where(cut, sim, log)

    traj = Trajectory(
        x=mix(state.x, tr.x), y=mix(state.y, tr.y), yaw=mix(state.yaw, tr.yaw),
        vx=mix(state.vx, tr.vx), vy=mix(state.vy, tr.vy), valid=mix(state.valid, tr.valid),
        timestamps_ms=tr.timestamps_ms,
    )
    return dataclasses.replace(state.scene, trajectory=traj, tracks_to_predict=targets(state))


def _scoring_window(state: State) -> Scene:
    """:func:`scoring_scene` cut to its steps ``t .. t + future_steps``: what
    :func:`~thomas_env.metrics.build_inputs` reads of it at ``step=t`` is this scene's at
    ``step=0`` (the same values, without mixing the whole log)."""
    tr = state.scene.trajectory
    t = state.t
    hi = min(t + state.config.scoring.future_steps + 1, tr.num_steps)

    def cut(sim, log):
        w = log[:, t:hi].copy()
        w[:, 0] = sim[:, t]
        return w

    traj = Trajectory(
        x=cut(state.x, tr.x), y=cut(state.y, tr.y), yaw=cut(state.yaw, tr.yaw),
        vx=cut(state.vx, tr.vx), vy=cut(state.vy, tr.vy), valid=cut(state.valid, tr.valid),
        timestamps_ms=tr.timestamps_ms[t:hi],
    )
    return dataclasses.replace(state.scene, trajectory=traj, tracks_to_predict=targets(state))


def score_prediction(state: State, prediction: JointPrediction) -> dict[str, float | None]:
    """Marginal and joint metrics of the step's prediction against the log's next
    ``future_steps`` (options ``ScoringConfig.metric``, with the scene's ``dt``).

    Returns:
        metric name -> value (None where the metric does not apply to this step).
    """
    from thomas_env.metrics import build_inputs, compute_metrics
    from thomas_env.metrics.core import _only_builtin_metrics
    from thomas_env.metrics.inputs import _single_case

    sc = state.config.scoring
    mc = sc.metric if sc.metric.dt == state.scene.dt else dataclasses.replace(
        sc.metric, dt=state.scene.dt)
    scene = _scoring_window(state)
    if _only_builtin_metrics():
        # the built-in metrics ignore empty mode slots: leave build_inputs' padding out
        inputs = _single_case(scene, prediction, step=0, future_steps=sc.future_steps, k=mc.k)
    else:
        inputs = build_inputs([scene], [prediction], step=0, future_steps=sc.future_steps,
                              k=mc.k)
    res = compute_metrics(inputs, mc)
    return {name: (float(mv.value[0]) if bool(mv.valid[0]) else None)
            for name, mv in res.items()}
