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

import numpy as np

from thomas_env.datatypes import (
    Condition,
    JointPrediction,
    LaneGraph,
    Scene,
    Snapshot,
    Trajectory,
)
from thomas_env.env import dynamics as dyn
from thomas_env.env import rewards as rew
from thomas_env.env.config import EnvConfig
from thomas_env.env.idm import find_leaders, idm_acceleration
from thomas_env.env.paths import Paths, build_paths, point_at, project
from thomas_env.errors import EnvError
from thomas_env.geometry.collision import boxes_overlap
from thomas_env.geometry.frames import resample_polyline, wrap_angle

_STATICS: dict[tuple, tuple[Scene, SceneStatics]] = {}
_NO_LANES = LaneGraph.empty()  # stands in for the lanes while a step's snapshot is cut


@dataclass(frozen=True, eq=False)
class SceneStatics:
    """Per-scene quantities computed once (cached by scene identity).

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
    # scene and config, see scene_statics), so every episode on the scene shares them.

    @cached_property
    def centerline_xy(self) -> tuple[np.ndarray, np.ndarray]:
        """(M, P) x and (M, P) y of :attr:`centerlines`, each contiguous."""
        cl = self.centerlines
        return np.ascontiguousarray(cl[..., 0]), np.ascontiguousarray(cl[..., 1])

    @cached_property
    def box_reach(self) -> np.ndarray:
        """(A,) half diagonal of each footprint [m]: two boxes whose centres are farther
        apart than the sum cannot overlap."""
        return 0.5 * np.hypot(self.length, self.width)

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
    """The :class:`SceneStatics` of ``scene`` (cached per scene object and the config fields
    they depend on; the cache keeps at most 256 entries)."""
    rc, oc = config.reward, config.observation
    key = (id(scene), oc.lane_points, rc.unsized_length, rc.unsized_width, rc.offroad_types)
    hit = _STATICS.get(key)
    if hit is not None and hit[0] is scene:
        return hit[1]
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
    st = SceneStatics(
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
    if len(_STATICS) > 256:
        _STATICS.clear()
    _STATICS[key] = (scene, st)
    return st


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
        """The simulated trajectory (A, T); steps after ``t`` invalid."""
        return Trajectory(x=self.x, y=self.y, yaw=self.yaw, vx=self.vx, vy=self.vy,
                          valid=self.valid, timestamps_ms=self.scene.trajectory.timestamps_ms)

    def to_scene(self) -> Scene:
        """The global scene as simulated so far (the log's agents, lanes and provenance)."""
        return dataclasses.replace(self.scene, trajectory=self.trajectory())


#: slack [m] of the bounding-circle test before the box-overlap test (far beyond the rounding
#: error of the separating-axis test, far below the distances it prunes)
_REACH_SLACK = 0.1


def _collisions(statics: SceneStatics, rows: np.ndarray, xy: np.ndarray, yaw: np.ndarray,
                valid: np.ndarray, *, log_xy: np.ndarray | None = None,
                log_yaw: np.ndarray | None = None,
                log_valid: np.ndarray | None = None) -> np.ndarray:
    """:func:`rewards.collisions` of ``rows`` (same arguments, footprints from ``statics``),
    with the box-overlap test run only on the pairs within reach.

    Pairs whose centres are farther apart than the sum of the half diagonals (plus
    ``_REACH_SLACK``) cannot overlap; the others go through the same elementwise
    :func:`~thomas_env.geometry.collision.boxes_overlap` (and, for the hits, the same test of
    the logged boxes), so the result is the same as testing every pair."""
    rows = np.asarray(rows)
    out = np.zeros(rows.size, bool)
    if rows.size == 0:
        return out
    r = statics.box_reach
    x, y = xy[:, 0], xy[:, 1]
    dx = x[rows][:, None] - x[None, :]
    dy = y[rows][:, None] - y[None, :]
    lim = r[rows][:, None] + r[None, :] + _REACH_SLACK
    near = ~(dx * dx + dy * dy >= lim * lim)  # (non-finite positions are kept)
    near &= valid[None, :]
    near[np.arange(rows.size), rows] = False
    ci, j = np.nonzero(near)
    if ci.size == 0:
        return out
    i = rows[ci]
    ln, wd = statics.length, statics.width
    hit = boxes_overlap(xy[i], yaw[i], ln[i], wd[i], xy[j], yaw[j], ln[j], wd[j])
    if log_xy is not None and hit.any():
        both = log_valid[i] & log_valid[j]
        hit &= ~(boxes_overlap(log_xy[i], log_yaw[i], ln[i], wd[i],
                               log_xy[j], log_yaw[j], ln[j], wd[j]) & both)
    out[ci[hit]] = True
    return out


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


def reset(scene: Scene, rng: np.random.Generator, config: EnvConfig | None = None) -> State:
    """The state at the episode's first step.

    Args:
        scene: the logged scene.
        rng: seeded generator (draws the per-agent IDM exponents when
            ``IDMConfig.delta_range`` is set).
        config: env config (default :class:`EnvConfig` ()).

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
    statics = scene_statics(scene, config)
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

    Args:
        state: the current state.
        actions: (A, 2) actions in the caller's units (see
            :class:`~thomas_env.env.config.DynamicsConfig`); only the rows of
            ``state.acting`` agents are read. Must be finite there.

    Raises:
        EnvError: the episode is over, or an acting agent's action is not finite.
    """
    scene, cfg, st = state.scene, state.config, state.statics
    t = state.t
    if t >= state.end:
        raise EnvError("the episode is over; call reset()", step=t, scene=scene.scene_id)
    tr = scene.trajectory
    t1 = t + 1
    dt = scene.dt
    acting = state.acting
    actions = np.asarray(actions, dtype=np.float64)
    if actions.shape != (state.num_agents, 2):
        raise EnvError(f"actions must be ({state.num_agents}, 2), got {actions.shape}",
                       step=t, scene=scene.scene_id)
    bad = acting & ~np.isfinite(actions).all(1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise EnvError("action is not finite", agent=str(scene.agents.ids[i]), step=t,
                       scene=scene.scene_id)

    alive = state.valid[:, t] & ~state.finished
    log_next = tr.valid[:, t1]
    cont = alive & log_next
    leave = alive & ~log_next
    enter = ~state.seen & log_next

    x, y, yaw = state.x.copy(), state.y.copy(), state.yaw.copy()
    vx, vy, valid = state.vx.copy(), state.vy.copy(), state.valid.copy()
    speed = np.zeros(state.num_agents)
    path_s = state.path_s.copy()
    route_offset = state.route_offset.copy()
    progress = np.zeros(state.num_agents)
    accel = np.zeros(state.num_agents)
    lat_accel = np.zeros(state.num_agents)

    # controlled agents: dynamics
    ci = np.flatnonzero(cont & state.controlled)
    if ci.size:
        kin = dyn.KinematicState(x[ci, t], y[ci, t], yaw[ci, t], state.speed[ci])
        phys = dyn.to_physical(actions[ci], cfg.dynamics)
        nk = dyn.step(kin, phys, dt, cfg.dynamics)
        x[ci, t1], y[ci, t1], yaw[ci, t1] = nk.x, nk.y, nk.yaw
        vx[ci, t1], vy[ci, t1] = nk.vx, nk.vy
        speed[ci] = nk.speed
        accel[ci] = (nk.speed - kin.speed) / dt
        lat_accel[ci] = nk.speed * wrap_angle(nk.yaw - kin.yaw) / dt
        s_new, off = project(st.paths, ci, np.stack([nk.x, nk.y], -1), state.path_s[ci],
                             cfg.reward.route_window)
        progress[ci] = s_new - state.path_s[ci]
        path_s[ci] = s_new
        route_offset[ci] = off

    # background agents: log replay, IDM, or the predictor's plan (IDM as the fallback)
    bg = cont & ~state.controlled
    if cfg.background == "predictor":
        bi = np.flatnonzero(bg)
        if bi.size:
            follow = _plan_step(state, bi, x, y, yaw, vx, vy, speed, path_s)
            rest = bi[~follow]
            if rest.size:
                _idm_step(state, rest, x, y, yaw, vx, vy, speed, path_s)
    elif cfg.background == "idm":
        bi = np.flatnonzero(bg)
        if bi.size:
            _idm_step(state, bi, x, y, yaw, vx, vy, speed, path_s)
    else:
        bi = np.flatnonzero(bg)
        x[bi, t1], y[bi, t1], yaw[bi, t1] = tr.x[bi, t1], tr.y[bi, t1], tr.yaw[bi, t1]
        vx[bi, t1], vy[bi, t1] = tr.vx[bi, t1], tr.vy[bi, t1]
        speed[bi] = tr.vx[bi, t1] * np.cos(tr.yaw[bi, t1]) + tr.vy[bi, t1] * np.sin(
            tr.yaw[bi, t1])
        path_s[bi] = st.paths.s[bi, t1]

    # entering agents start from the log
    ei = np.flatnonzero(enter)
    if ei.size:
        x[ei, t1], y[ei, t1], yaw[ei, t1] = tr.x[ei, t1], tr.y[ei, t1], tr.yaw[ei, t1]
        vx[ei, t1], vy[ei, t1] = tr.vx[ei, t1], tr.vy[ei, t1]
        kin0 = dyn.initial_state(tr, t1, ei, hold_distance=cfg.dynamics.hold_distance)
        speed[ei] = kin0.speed
        path_s[ei] = st.paths.s[ei, t1]
        route_offset[ei] = 0.0
    now = cont | enter
    valid[:, t1] = now
    gone = np.flatnonzero(~now)
    if gone.size:
        for arr in (x, y, yaw, vx, vy):
            arr[gone, t1] = 0.0

    # events of controlled agents present at t1
    check = np.flatnonzero(cont & state.controlled)  # agents that acted (not just entered)
    collided = np.zeros(state.num_agents, bool)
    offroad = np.zeros(state.num_agents, bool)
    if check.size:
        xy1 = np.stack([x[:, t1], y[:, t1]], -1)
        log_xy = np.stack([tr.x[:, t1], tr.y[:, t1]], -1)
        collided[check] = _collisions(
            st, check, xy1, yaw[:, t1], now,
            log_xy=log_xy if cfg.reward.ignore_logged_events else None,
            log_yaw=tr.yaw[:, t1], log_valid=tr.valid[:, t1],
        )
        chk = check[st.offroad_checked[check]]
        if chk.size:
            off = rew.offroad(st.drivable, xy1[chk])
            if cfg.reward.ignore_logged_events and off.any():
                off &= ~(st.log_offroad(tr)[chk, t1] & tr.valid[chk, t1])
            offroad[chk] = off
    rc = cfg.reward
    term = state.controlled & now & (
        (collided & rc.terminate_on_collision) | (offroad & rc.terminate_on_offroad)
    )
    last = t1 >= state.end
    trunc = state.controlled & ((leave & ~state.finished) | (now & ~term & last))
    finished = state.finished | leave | term | (now & last)
    jerk = np.where(cont & state.controlled, (accel - state.accel) / dt, 0.0)
    jerk = np.where(state.episode_steps == 0, 0.0, jerk)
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


def with_plan(state: State, prediction: JointPrediction | None) -> State:
    """``state`` with the most probable joint mode of ``prediction`` (made at ``state.t``) as
    the plan a ``"predictor"`` background follows."""
    if prediction is None:
        return dataclasses.replace(state, plan=None, plan_step=-1, plan_valid=None)
    best = int(np.argmax(np.asarray(prediction.probabilities)))
    return dataclasses.replace(state, plan=np.asarray(prediction.trajectories)[best],
                               plan_step=state.t,
                               plan_valid=np.asarray(prediction.valid_agents, bool).copy())


def _plan_step(state: State, bi: np.ndarray, x, y, yaw, vx, vy, speed, path_s) -> np.ndarray:
    """Move background agents ``bi`` towards their planned position at ``t + 1`` through the
    bicycle model (writes in place); returns (len(bi),) bool, the agents that followed the
    plan. The others (no plan, not forecast, past the plan's end, or whose next position would
    overlap another agent or leave the drivable area) are left for IDM."""
    follow = np.zeros(bi.size, bool)
    plan = state.plan
    if plan is None:
        return follow
    t, t1, dt = state.t, state.t + 1, state.scene.dt
    k = t1 - state.plan_step - 1
    if not 0 <= k < plan.shape[1]:
        return follow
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
    hit = _collisions(st, bi, all_xy, all_yaw, present)
    off = np.zeros(bi.size, bool)
    chk = st.offroad_checked[bi]
    if chk.any() and st.drivable is not None:
        off[chk] = rew.offroad(st.drivable, nxy[chk])
        was = rew.offroad(st.drivable, xy_t[bi[chk]])
        off[chk] &= ~was  # an agent already off the lanelets (a driveway) may stay there
    follow = ok & ~hit & ~off
    f = bi[follow]
    x[f, t1], y[f, t1], yaw[f, t1] = nk.x[follow], nk.y[follow], nk.yaw[follow]
    vx[f, t1], vy[f, t1] = nk.vx[follow], nk.vy[follow]
    speed[f] = nk.speed[follow]
    if f.size:
        s_new, _ = project(st.paths, f, nxy[follow], state.path_s[f],
                           state.config.reward.route_window)
        path_s[f] = s_new
    return follow


def _idm_step(state: State, bi: np.ndarray, x, y, yaw, vx, vy, speed, path_s) -> None:
    """IDM update of background agents ``bi`` from ``t`` to ``t + 1`` (writes in place)."""
    cfg = state.config.idm
    st = state.statics
    t, t1, dt = state.t, state.t + 1, state.scene.dt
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
    x[bi, t1], y[bi, t1], yaw[bi, t1] = p1[:, 0], p1[:, 1], yaw1
    vx[bi, t1], vy[bi, t1] = v1 * np.cos(yaw1), v1 * np.sin(yaw1)
    speed[bi] = v1
    path_s[bi] = s1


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
    ``future_steps`` (kernel ``ScoringConfig.collision``).

    Returns:
        metric name -> value (None where the metric does not apply to this step).
    """
    from thomas_env.metrics import MetricConfig, build_inputs, compute_metrics
    from thomas_env.metrics.core import _only_builtin_metrics
    from thomas_env.metrics.inputs import _single_case

    sc = state.config.scoring
    scene = _scoring_window(state)
    if _only_builtin_metrics():
        # the built-in metrics ignore empty mode slots: leave build_inputs' padding out
        inputs = _single_case(scene, prediction, step=0, future_steps=sc.future_steps, k=sc.k)
    else:
        inputs = build_inputs([scene], [prediction], step=0, future_steps=sc.future_steps,
                              k=sc.k)
    res = compute_metrics(inputs, MetricConfig(k=sc.k, collision=sc.collision, miss=sc.miss,
                                               dt=state.scene.dt))
    return {name: (float(mv.value[0]) if bool(mv.valid[0]) else None)
            for name, mv in res.items()}
