"""highway-env scenario generator: seeded IDM/MOBIL traffic recorded at 10 Hz, cut into cases.

:func:`generate_scenes` runs episodes of one scenario (:mod:`scenarios.config`), records every
vehicle every 0.1 s, and cuts each episode into INTERACTION-style cases of 10 history + 30 future
frames (4 s). :func:`export_lane_graph` turns the road network into a
:class:`~thomas_env.datatypes.LaneGraph`.

Frames. highway-env's frame is y-down (screen coordinates: a positive heading turns clockwise on
screen). Every recorded state and every map point is mirrored, ``y -> -y``, ``vy -> -vy``,
``heading -> -heading``, which gives a right-handed frame (x east, y north, headings
counter-clockwise) in which the traffic looks exactly as highway-env draws it. Velocities are
those of highway-env's kinematic bicycle model, ``speed`` along ``heading + beta`` with the slip
angle ``beta = atan(tan(steering) / 2)``, so they match the recorded displacements; speeds never
go below zero (:class:`Driver`).

Determinism. Episode ``e`` of a run with seed ``s`` resets the environment with seed
``s * 100_000 + e``; every random draw (highway-env's own, the entry flows') comes from the
environment's generator, so a run is a pure function of (scenario, number of cases, seed):
two runs give identical arrays. Runs with different seeds use disjoint episode seeds as long as
each uses fewer than 100,000 episodes. Every driver is a :class:`Driver`, an ``IDMVehicle``
subclass whose parameters are pinned here: highway-env's intersection overwrites
``IDMVehicle``'s class attributes when it builds its traffic, which would otherwise leak from one
scenario into the next within one process.

Cases. For each ego (highway-env's controlled vehicles, driven by IDM like everyone else) and
each window of 40 frames starting every ``stride`` frames after ``warmup_s``, a case holds the
vehicles present at the last history frame (frame 10) within ``crop_radius`` of the ego (at most
``max_agents``, the nearest), over the whole window (``valid=False`` where a vehicle is absent).
A window is kept when the ego and at least one other agent are present for all 40 frames and
none of its agents crashes during the window or the second after it. ``tracks_to_predict`` are
the agents present at frame 10 and frame 40 (INTERACTION's rule for train/val files, so that the
written files read back with the same masks; at most ``max_predict``, the nearest);
``interesting_agent`` is the ego. All highway-env vehicles are cars of 5 m x 2 m
(``Vehicle.LENGTH``/``WIDTH``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import gymnasium as gym
import highway_env  # noqa: F401  (registers the highway-env environments)
import numpy as np
from highway_env.road.lane import LineType, StraightLane
from highway_env.road.regulation import RegulatedRoad

from scenarios.config import ScenarioConfig, get_scenario
from scenarios.drivers import Driver
from scenarios.traffic import (
    RealisticDriver,
    add_tracker_noise,
    crossing_users,
    episode_signals,
    episode_wander,
    parked_cars,
    personalise,
)
from thomas_env.datatypes import (
    DT,
    FUTURE_STEPS,
    HISTORY_STEPS,
    Agents,
    LaneGraph,
    Scene,
    Source,
    Trajectory,
)
from thomas_env.errors import ConfigError
from thomas_env.geometry.frames import centerline_from_bounds, wrap_angle

FRAME_DT = DT  # [s] recording period
HISTORY_FRAMES = HISTORY_STEPS
CASE_FRAMES = HISTORY_STEPS + FUTURE_STEPS
FRAME_MS = 100  # [ms]
CRASH_MARGIN = 10  # [frames] a crash this soon after a window also rejects it
EPISODE_SEED_STRIDE = 100_000
CENTERLINE_POINTS = 10
SUCCESSOR_TOL = 1.0  # [m] lane end to lane start distance for a successor relation
NEIGHBOUR_TOL = 0.05  # [m] shared-bound mismatch allowed between neighbour lanes


class _Regulated(RegulatedRoad):
    """highway-env's right-of-way regulation, robust to routes whose lane ids do not exist on
    the next road (``position_heading_along_route`` then raises IndexError: no conflict)."""

    @staticmethod
    def is_conflict_possible(v1, v2, horizon: int = 3, step: float = 0.25) -> bool:
        try:
            return RegulatedRoad.is_conflict_possible(v1, v2, horizon, step)
        except IndexError:
            return False


# --------------------------------------------------------------------------------------------
# road network -> lane graph


@dataclass(frozen=True)
class LaneExport:
    """A lane graph and how it maps onto the highway-env network.

    Attributes:
        lanes: the lane graph (right-handed frame).
        pieces: for each highway-env lane index ``(from, to, id)``, the lanelet indices of its
            pieces in driving order.
        dead_ends: highway-env lane indices with no successor lanelet.
    """

    lanes: LaneGraph
    pieces: dict
    dead_ends: frozenset


def _flip(p: np.ndarray) -> np.ndarray:
    return np.stack([p[..., 0], -p[..., 1]], axis=-1)


_LINE_RANK = {LineType.NONE: 0, LineType.STRIPED: 1, LineType.CONTINUOUS: 2,
              LineType.CONTINUOUS_LINE: 2}
_LINE_TAGS = {0: ("virtual", ""), 1: ("line_thin", "dashed"), 2: ("line_thin", "solid")}


class _UF:
    def __init__(self) -> None:
        self.parent: dict = {}

    def add(self, a) -> None:
        self.parent.setdefault(a, a)

    def find(self, a):
        while self.parent[a] != a:
            self.parent[a] = self.parent[self.parent[a]]
            a = self.parent[a]
        return a

    def union(self, a, b) -> None:
        ra, rb = self.find(a), self.find(b)
        if ra != rb:
            self.parent[rb] = ra


def export_lane_graph(network, cfg: ScenarioConfig) -> LaneExport:
    """Export a highway-env ``RoadNetwork`` as a :class:`LaneGraph`.

    One lanelet per highway-env lane, cut into pieces of at most ``cfg.lanelet_max_length`` so
    that 10-point centerlines stay fine-grained (lanes of one road share the cut points);
    ``cfg.lane_clip`` limits how much of each lane is exported. Bounds are
    ``lane.position(s, -w/2)`` (left) and ``lane.position(s, +w/2)`` (right), mirrored into the
    right-handed frame; straight lanes get two points per bound, curved ones a point every
    ``cfg.curve_step`` metres; centerlines are the mean of the bounds resampled to 10 points.

    Relations: consecutive pieces of a lane follow each other; the last piece of lane i is
    followed by the first piece of every lane of the roads leaving i's end node
    (``network.graph[to]``) that starts within 1 m of i's end; lanes of one road lying side by
    side in the same direction are left/right neighbours and share their common bound (one
    bound id). Where lanelets meet, the bound end points are made identical (the start point of
    the continuing lanelet wins), as a lanelet2 map shares those nodes, so the graph written as
    ``.osm`` reads back unchanged.
    """
    clip = cfg.lane_clip
    max_len = float(cfg.lanelet_max_length)
    ids: list[int] = []
    left_ids: list[int] = []
    right_ids: list[int] = []
    pieces: dict[tuple, list[int]] = {}
    bound_pts: dict[int, np.ndarray] = {}
    bound_rank: dict[int, int] = {}
    next_bound = [100_001]
    left_n: list[tuple[int, int]] = []
    right_n: list[tuple[int, int]] = []

    def new_bound(pts: np.ndarray, rank: int) -> int:
        b = next_bound[0]
        next_bound[0] += 1
        bound_pts[b] = pts
        bound_rank[b] = rank
        return b

    edges = [(fr, to, lanes) for fr, d in network.graph.items() for to, lanes in d.items()]
    for fr, to, lanes in edges:
        lengths = [float(min(ln.length, clip) if clip is not None else ln.length)
                   for ln in lanes]
        n_pieces = max(1, math.ceil(max(lengths) / max_len - 1e-9))
        straight = all(type(ln) is StraightLane for ln in lanes)
        n_pts = 2 if straight else max(2, math.ceil(max(lengths) / n_pieces / cfg.curve_step) + 1)
        geo = []
        for k, ln in enumerate(lanes):
            row = []
            for p in range(n_pieces):
                s = np.linspace(lengths[k] * p / n_pieces, lengths[k] * (p + 1) / n_pieces, n_pts)
                w = np.asarray([ln.width_at(si) for si in s])
                left = _flip(np.asarray([ln.position(si, -wi / 2) for si, wi in zip(s, w,
                                                                                    strict=True)]))
                right = _flip(np.asarray([ln.position(si, wi / 2) for si, wi in zip(s, w,
                                                                                   strict=True)]))
                row.append((left, right))
            geo.append(row)
        # neighbours within the road: lane j's left bound equals lane i's right bound
        right_of: dict[int, int] = {}
        for i in range(len(lanes)):
            for j in range(len(lanes)):
                if i == j or j in right_of.values():
                    continue
                diffs = [np.abs(geo[i][p][1] - geo[j][p][0]).max() for p in range(n_pieces)]
                if max(diffs) <= NEIGHBOUR_TOL:
                    right_of[i] = j
                    break
        base = len(ids)
        left_of = {j: i for i, j in right_of.items()}
        for k in range(len(lanes)):
            pieces[(fr, to, k)] = [base + k * n_pieces + p for p in range(n_pieces)]
            for p in range(n_pieces):
                ids.append(10_001 + base + k * n_pieces + p)
                left_ids.append(-1)
                right_ids.append(-1)
        for k, ln in enumerate(lanes):
            for p in range(n_pieces):
                idx = base + k * n_pieces + p
                right_ids[idx] = new_bound(geo[k][p][1], _LINE_RANK.get(ln.line_types[1], 1))
        for k, ln in enumerate(lanes):
            rank = _LINE_RANK.get(ln.line_types[0], 1)
            for p in range(n_pieces):
                idx = base + k * n_pieces + p
                if k in left_of:
                    i = base + left_of[k] * n_pieces + p
                    b = right_ids[i]
                    bound_rank[b] = max(bound_rank[b], rank)
                    left_ids[idx] = b
                    left_n.append((idx, i))
                    right_n.append((i, idx))
                else:
                    left_ids[idx] = new_bound(geo[k][p][0], rank)
    m = len(ids)
    # successors
    succ: list[tuple[int, int]] = []
    for idxs in pieces.values():
        succ.extend(zip(idxs[:-1], idxs[1:], strict=True))
    centre_start = {}
    centre_end = {}
    for key, idxs in pieces.items():
        a, b = idxs[0], idxs[-1]
        centre_start[key] = 0.5 * (bound_pts[left_ids[a]][0] + bound_pts[right_ids[a]][0])
        centre_end[key] = 0.5 * (bound_pts[left_ids[b]][-1] + bound_pts[right_ids[b]][-1])
    dead = set()
    for (fr, to, k), idxs in pieces.items():
        found = False
        clipped = clip is not None and network.graph[fr][to][k].length > clip
        for nxt, lanes in ([] if clipped else network.graph.get(to, {}).items()):
            for k2 in range(len(lanes)):
                key2 = (to, nxt, k2)
                if np.hypot(*(centre_start[key2] - centre_end[(fr, to, k)])) <= SUCCESSOR_TOL:
                    succ.append((idxs[-1], pieces[key2][0]))
                    found = True
        if not found:
            dead.add((fr, to, k))
    # junctions: make touching bound end points identical (a continuing lanelet's start wins)
    uf = _UF()
    order: dict = {}

    def slot(b: int, end: int):
        key = (b, end)
        if key not in order:
            order[key] = len(order)
            uf.add(key)
        return key

    for i, j in succ:
        for bi, bj in ((left_ids[i], left_ids[j]), (right_ids[i], right_ids[j])):
            uf.union(slot(bj, 0), slot(bi, 1))
    groups: dict = {}
    for key in order:
        groups.setdefault(uf.find(key), []).append(key)
    for members in groups.values():
        starts = [k for k in members if k[1] == 0]
        rep = min(starts or members, key=lambda k: order[k])
        xy = bound_pts[rep[0]][0 if rep[1] == 0 else -1].copy()
        for b, end in members:
            bound_pts[b][0 if end == 0 else -1] = xy
    lefts = tuple(bound_pts[b] for b in left_ids)
    rights = tuple(bound_pts[b] for b in right_ids)
    cls = (np.stack([centerline_from_bounds(lb, rb, CENTERLINE_POINTS)
                     for lb, rb in zip(lefts, rights, strict=True)])
           if m else np.zeros((0, CENTERLINE_POINTS, 2)))

    def pairs(x):
        return np.asarray(sorted(set(x)), dtype=np.int64).reshape(-1, 2)

    lanes_graph = LaneGraph(
        ids=np.asarray(ids, dtype=np.int64),
        centerlines=cls,
        left_bounds=lefts,
        right_bounds=rights,
        left_bound_ids=np.asarray(left_ids, dtype=np.int64),
        right_bound_ids=np.asarray(right_ids, dtype=np.int64),
        subtypes=np.asarray([cfg.lanelet_subtype] * m, dtype="<U16"),
        successors=pairs(succ),
        left_neighbours=pairs(left_n),
        right_neighbours=pairs(right_n),
        bound_types={b: _LINE_TAGS[r] for b, r in sorted(bound_rank.items())},
    )
    lanes_graph.validate()
    return LaneExport(lanes=lanes_graph, pieces=pieces, dead_ends=frozenset(dead))


# --------------------------------------------------------------------------------------------
# simulation


@dataclass(frozen=True, eq=False)
class Rollout:
    """One recorded episode (right-handed frame).

    Attributes:
        x, y, yaw, vx, vy: (N, F) states of the N vehicles seen over F frames [m, rad, m/s].
        valid: (N, F) bool, vehicle on the (exported) road at that frame.
        length, width: (N,) [m].
        crash_frame: (N,) frame at which the vehicle crashed (and was removed), -1 if never.
        egos: indices of the controlled vehicles.
        seed: the reset seed.
        types: (N,) agent types (``car``, ``pedestrian/bicycle``); None: all cars.
    """

    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    valid: np.ndarray
    length: np.ndarray
    width: np.ndarray
    crash_frame: np.ndarray
    egos: tuple
    seed: int
    types: np.ndarray | None = None

    @property
    def num_frames(self) -> int:
        return int(self.x.shape[1])


def make_env(cfg: ScenarioConfig):
    """The highway-env environment of a scenario (not reset)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if ":" in cfg.env_id:  # a thomas-env class (a randomised map), "module:Class"
            import importlib

            module, name = cfg.env_id.split(":")
            return getattr(importlib.import_module(module), name)(config=cfg.env_config_dict)
        return gym.make(cfg.env_id, config=cfg.env_config_dict)


def _driver_class(realism):
    return Driver if realism is None else RealisticDriver


def _personalise(d, cfg: ScenarioConfig, realism) -> None:
    if realism is not None:
        personalise(d, d.road.np_random, realism, cfg)


def _to_driver(v, cfg: ScenarioConfig, realism=None):
    d = _driver_class(realism).create_from(v)
    if "DELTA" in vars(v):
        d.DELTA = v.DELTA
    for name, value in cfg.idm:
        setattr(d, name, value)
    d.enable_lane_change = cfg.lane_change
    if hasattr(v, "color"):
        d.color = v.color
    _personalise(d, cfg, realism)
    return d


def _reset(env, cfg: ScenarioConfig, seed: int, realism=None):
    """Reset, make every vehicle a :class:`Driver`, install the regulation; returns unwrapped."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env.reset(seed=seed)
    u = env.unwrapped
    road = u.road
    egos = list(u.controlled_vehicles)
    new = []
    for v in road.vehicles:
        d = _to_driver(v, cfg, realism)
        if v in egos:
            egos[egos.index(v)] = d
        new.append(d)
    road.vehicles = new
    u.controlled_vehicles = egos
    if cfg.speed_limit is not None:
        for lanes in (ln for d in road.network.graph.values() for ln in d.values()):
            for lane in lanes:
                lane.speed_limit = float(cfg.speed_limit)
    if cfg.regulated:
        if not isinstance(road, RegulatedRoad):
            road.steps = 0
        road.__class__ = _Regulated
        road.REGULATION_FREQUENCY = cfg.regulation_frequency
    return u


def _spawn(u, cfg: ScenarioConfig, realism=None) -> None:
    road = u.road
    rng = u.np_random
    for sp in cfg.spawns:
        draw = rng.uniform()
        if draw >= sp.rate * FRAME_DT:
            continue
        s = max(0.0, sp.longitudinal + rng.normal())
        speed = sp.speed + sp.speed_std * rng.normal()
        dest = (sp.destinations[int(rng.integers(len(sp.destinations)))]
                if sp.destinations else None)
        lane = road.network.get_lane(sp.lane)
        pos = lane.position(s, 0.0)
        if any(np.hypot(*(v.position - pos)) < sp.min_gap for v in road.vehicles):
            continue
        v = _driver_class(realism).make_on_lane(road, sp.lane, longitudinal=s, speed=speed)
        if dest is not None:
            v.plan_route_to(dest)
        v.randomize_behavior()
        for name, value in cfg.idm:
            setattr(v, name, value)
        v.enable_lane_change = cfg.lane_change
        _personalise(v, cfg, realism)
        road.vehicles.append(v)


def rollout(env, cfg: ScenarioConfig, seed: int, export: LaneExport,
            realism=None) -> Rollout:
    """Run one episode and record every vehicle every 0.1 s (see the module docstring);
    ``realism`` (a :class:`~scenarios.config.Realism`) adds what :mod:`scenarios.traffic`
    describes."""
    u = _reset(env, cfg, seed, realism)
    road = u.road
    signals = road.signals = episode_signals(cfg, realism, seed)
    road.wander_rng = episode_wander(realism, seed)
    substeps = cfg.simulation_frequency // 10
    dt = 1.0 / cfg.simulation_frequency
    max_frames = int(round(cfg.episode_s / FRAME_DT)) + 1
    # track index of each vehicle, kept on the object: id() values are reused once a removed
    # vehicle is freed, so they cannot key the tracks
    attr = "_thomas_env_track"
    sizes: list[tuple[float, float]] = []
    rows: list[tuple] = []  # (frame, track, x, y, heading, speed, course)
    crash: dict[int, int] = {}
    egos = list(u.controlled_vehicles)
    clip = cfg.lane_clip

    def record(frame: int) -> None:
        for v in road.vehicles:
            if clip is not None and v.lane.local_coordinates(v.position)[0] > clip:
                continue
            k = getattr(v, attr, None)
            if k is None:
                k = len(sizes)
                setattr(v, attr, k)
                sizes.append((float(v.LENGTH), float(v.WIDTH)))
            # the bicycle model moves the reference point along heading + slip angle
            beta = math.atan(0.5 * math.tan(float(v.action.get("steering", 0.0))))
            rows.append((frame, k, float(v.position[0]), float(v.position[1]),
                         float(v.heading), float(v.speed), float(v.heading) + beta))

    record(0)
    for frame in range(1, max_frames):
        for _ in range(substeps):
            road.act()
            road.step(dt)
            if signals is not None:
                signals.time += dt
        keep = []
        for v in road.vehicles:
            if v.crashed:
                k = getattr(v, attr, None)
                if k is not None:
                    crash.setdefault(k, frame)
                continue
            if v.lane_index in export.dead_ends and v.lane.local_coordinates(v.position)[0] >= (
                    v.lane.length - v.LENGTH):
                continue
            keep.append(v)
        if len(keep) != len(road.vehicles):
            road.vehicles = keep
        _spawn(u, cfg, realism)
        record(frame)
        if not any(any(e is v for v in road.vehicles) for e in egos):
            break
    n = len(sizes)
    f = max(r[0] for r in rows) + 1 if rows else 0
    arr = np.asarray(rows, dtype=np.float64).reshape(-1, 7)
    fi = arr[:, 0].astype(np.int64)
    ti = arr[:, 1].astype(np.int64)
    grid = {k: np.zeros((n, f)) for k in ("x", "y", "yaw", "vx", "vy")}
    valid = np.zeros((n, f), dtype=bool)
    heading = arr[:, 4]
    speed = arr[:, 5]
    course = arr[:, 6]
    # mirror y-down highway-env into the right-handed frame
    grid["x"][ti, fi] = arr[:, 2]
    grid["y"][ti, fi] = -arr[:, 3]
    grid["yaw"][ti, fi] = wrap_angle(-heading)
    grid["vx"][ti, fi] = speed * np.cos(course)
    grid["vy"][ti, fi] = -speed * np.sin(course)
    valid[ti, fi] = True
    size = np.asarray(sizes, dtype=np.float64).reshape(-1, 2)
    cf = np.full(n, -1, dtype=np.int64)
    for t, fr in crash.items():
        cf[t] = fr
    ro = Rollout(
        x=grid["x"], y=grid["y"], yaw=grid["yaw"], vx=grid["vx"], vy=grid["vy"], valid=valid,
        length=size[:, 0], width=size[:, 1], crash_frame=cf,
        egos=tuple(getattr(e, attr) for e in egos if getattr(e, attr, None) is not None),
        seed=int(seed),
    )
    if realism is not None:
        ro = _realistic(ro, road.network, cfg, realism)
    return ro


def _realistic(ro: Rollout, network, cfg: ScenarioConfig, realism) -> Rollout:
    """The rollout with parked cars, pedestrians and cyclists added, and tracker noise
    (:mod:`scenarios.traffic`); draws from generators seeded by the episode seed."""
    rng = np.random.default_rng([ro.seed, 2])
    f = ro.num_frames
    parked = parked_cars(network, cfg, realism, rng)
    # the recorded vehicles back in highway-env's frame, for the crosswalk gaps
    users = crossing_users(network, cfg, realism, rng, ro.x, -ro.y, ro.valid, ro.length,
                           FRAME_DT)
    n_new = len(parked) + len(users)
    x = np.zeros((n_new, f))
    y = np.zeros((n_new, f))
    yaw = np.zeros((n_new, f))
    vx = np.zeros((n_new, f))
    vy = np.zeros((n_new, f))
    valid = np.zeros((n_new, f), dtype=bool)
    length = np.zeros(n_new)
    width = np.zeros(n_new)
    for i, p in enumerate(parked):
        x[i], y[i], yaw[i] = p.x, -p.y, wrap_angle(-p.heading)
        valid[i] = True
        length[i], width[i] = p.length, p.width
    for j, user in enumerate(users):
        i = len(parked) + j
        on = np.flatnonzero(user.valid)  # one contiguous stretch of frames
        a, b = int(on[0]), int(on[-1]) + 1
        x[i, a:b], y[i, a:b] = user.xy[a:b, 0], -user.xy[a:b, 1]
        if b - a > 1:  # velocities of the path itself (never across its ends)
            vx[i, a:b] = np.gradient(x[i, a:b]) / FRAME_DT
            vy[i, a:b] = np.gradient(y[i, a:b]) / FRAME_DT
        valid[i] = user.valid
    types = np.asarray(["car"] * ro.x.shape[0] + ["car"] * len(parked)
                       + ["pedestrian/bicycle"] * len(users), dtype="<U24")
    out = Rollout(
        x=np.concatenate([ro.x, x]), y=np.concatenate([ro.y, y]),
        yaw=np.concatenate([ro.yaw, yaw]), vx=np.concatenate([ro.vx, vx]),
        vy=np.concatenate([ro.vy, vy]), valid=np.concatenate([ro.valid, valid]),
        length=np.concatenate([ro.length, length]), width=np.concatenate([ro.width, width]),
        crash_frame=np.concatenate([ro.crash_frame, np.full(n_new, -1, dtype=np.int64)]),
        egos=ro.egos, seed=ro.seed, types=types,
    )
    add_tracker_noise(out.x, out.y, out.yaw, out.vx, out.vy, out.valid, realism,
                      np.random.default_rng([ro.seed, 3]))
    out.yaw[:] = np.where(out.valid, wrap_angle(out.yaw), 0.0)
    return out


def cut_cases(ro: Rollout, cfg: ScenarioConfig, lanes: LaneGraph, *, split: str = "",
              first_case_id: int = 1) -> list[Scene]:
    """Cut a rollout into 40-frame cases centred on its egos (see the module docstring)."""
    scenes: list[Scene] = []
    warm = int(round(cfg.warmup_s / FRAME_DT))
    cur = HISTORY_FRAMES - 1
    for t0 in range(warm, ro.num_frames - CASE_FRAMES + 1, cfg.stride):
        win = slice(t0, t0 + CASE_FRAMES)
        for ego in ro.egos:
            if not ro.valid[ego, win].all():
                continue
            tc = t0 + cur
            present = np.flatnonzero(ro.valid[:, tc])
            d = np.hypot(ro.x[present, tc] - ro.x[ego, tc], ro.y[present, tc] - ro.y[ego, tc])
            near = d <= cfg.crop_radius
            present, d = present[near], d[near]
            order = np.lexsort((present, d))[: cfg.max_agents]
            sel = present[order]
            full = ro.valid[sel, win].all(axis=1)
            if full.sum() < cfg.min_full_agents:
                continue
            cf = ro.crash_frame[sel]
            if ((cf >= t0) & (cf < t0 + CASE_FRAMES + CRASH_MARGIN)).any():
                continue
            vulnerable = (np.zeros(len(sel), dtype=bool) if ro.types is None
                          else ro.types[sel] == "pedestrian/bicycle")
            # ttp by INTERACTION's rule (present at frames 10 and 40, not a pedestrian or
            # bicycle), nearest max_predict
            ttp_sel = ro.valid[sel, tc] & ro.valid[sel, t0 + CASE_FRAMES - 1] & ~vulnerable
            keep = np.flatnonzero(ttp_sel)[: cfg.max_predict]
            ttp_sel = np.zeros(len(sel), dtype=bool)
            ttp_sel[keep] = True
            srt = np.argsort(sel, kind="stable")
            sel, ttp_sel, vulnerable = sel[srt], ttp_sel[srt], vulnerable[srt]
            a = len(sel)
            v = ro.valid[sel, win]
            z = np.where(v, 1.0, 0.0)
            traj = Trajectory(
                x=ro.x[sel, win] * z, y=ro.y[sel, win] * z, yaw=ro.yaw[sel, win] * z,
                vx=ro.vx[sel, win] * z, vy=ro.vy[sel, win] * z, valid=v,
                timestamps_ms=(np.arange(CASE_FRAMES, dtype=np.int64) + 1) * FRAME_MS,
            )
            agents = Agents(
                ids=np.asarray([f"P{i + 1}" if p else str(i + 1)
                                for i, p in zip(sel.tolist(), vulnerable.tolist(),
                                                strict=True)]),
                types=(np.asarray(["car"] * a, dtype="<U24") if ro.types is None
                       else ro.types[sel].copy()),
                length=np.where(vulnerable, 0.0, ro.length[sel]),
                width=np.where(vulnerable, 0.0, ro.width[sel]),
                size_valid=~vulnerable,
                heading_valid=~vulnerable,
            )
            scenes.append(Scene(
                agents=agents,
                trajectory=traj,
                lanes=lanes,
                tracks_to_predict=ttp_sel,
                interesting_agent=sel == ego,
                history_steps=HISTORY_FRAMES,
                source=Source(format="highway-env", scenario=cfg.scenario_id,
                              case_id=first_case_id + len(scenes), split=split),
                dt=FRAME_DT,
            ))
    return scenes


def scenario_lanes(scenario_id: str | ScenarioConfig, env=None) -> LaneExport:
    """The exported road network of a scenario (independent of the seed)."""
    cfg = scenario_id if isinstance(scenario_id, ScenarioConfig) else get_scenario(scenario_id)
    env = env if env is not None else make_env(cfg)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env.reset(seed=0)
    return export_lane_graph(env.unwrapped.road.network, cfg)


def episode_seed(seed: int, episode: int) -> int:
    """Reset seed of episode ``episode`` of a run with ``seed``."""
    return int(seed) * EPISODE_SEED_STRIDE + int(episode)


def generate_scenes(
    scenario_id: str | ScenarioConfig,
    num_cases: int,
    seed: int,
    *,
    split: str = "",
    progress: Callable[[int, int], None] | None = None,
    stats: dict | None = None,
    realism=None,
) -> tuple[list[Scene], LaneGraph]:
    """Generate ``num_cases`` cases of a scenario, deterministically from ``seed``.

    Args:
        scenario_id: a key of :data:`scenarios.SCENARIOS`, or a :class:`ScenarioConfig`.
        num_cases: cases to produce (episodes run until there are enough).
        seed: run seed; episode ``e`` resets with ``seed * 100_000 + e``.
        split: recorded in each scene's source (``train``/``val``/'').
        progress: called as ``progress(cases_so_far, num_cases)`` after each episode.
        stats: if given, filled with ``episodes``, ``frames`` (simulated 0.1 s frames),
            ``crashes`` (vehicles removed after a crash) and ``vehicles``.
        realism: a :class:`~scenarios.config.Realism` for realistic traffic
            (:mod:`scenarios.traffic`; its ``max_agents`` replaces the scenario's); None: the
            plain IDM/MOBIL traffic of the bundled default data.

    Returns:
        ``(scenes, lanes)``: 40-step scenes (``history_steps = 10``, case ids 1..num_cases)
        sharing the scenario's lane graph, and that graph.

    Raises:
        ConfigError: unknown scenario, negative count, or no case after many episodes.
    """
    cfg = scenario_id if isinstance(scenario_id, ScenarioConfig) else get_scenario(scenario_id)
    scenario_id = cfg.scenario_id
    if num_cases < 0:
        raise ConfigError(f"num_cases must be >= 0, got {num_cases}")
    if realism is not None:
        cfg = replace(cfg, max_agents=max(realism.max_agents, cfg.min_full_agents))
    env = make_env(cfg)
    export = scenario_lanes(cfg, env)
    scenes: list[Scene] = []
    st = {"episodes": 0, "frames": 0, "crashes": 0, "vehicles": 0}
    max_episodes = 20 + 5 * num_cases
    e = 0
    while len(scenes) < num_cases:
        if e >= max_episodes:
            raise ConfigError(
                f"{scenario_id}: only {len(scenes)} cases after {e} episodes (seed {seed})"
            )
        ro = rollout(env, cfg, episode_seed(seed, e), export, realism)
        e += 1
        st["episodes"] += 1
        st["frames"] += ro.num_frames
        st["crashes"] += int((ro.crash_frame >= 0).sum())
        st["vehicles"] += int(ro.valid.shape[0])
        got = cut_cases(ro, cfg, export.lanes, split=split, first_case_id=len(scenes) + 1)
        scenes.extend(got[: num_cases - len(scenes)])
        if progress is not None:
            progress(len(scenes), num_cases)
    env.close()
    if stats is not None:
        stats.update(st)
    return scenes, export.lanes
