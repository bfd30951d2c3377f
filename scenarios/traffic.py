"""Realistic traffic for the generator (:class:`~scenarios.config.Realism`).

What the bundled default scenes lack and real intersection and roundabout recordings have
(see ``docs/data.md``, "Realistic traffic", for every value and its source):

* **Drivers differ**: every moving vehicle draws its own IDM time gap, standstill gap,
  acceleration, comfortable deceleration, target-speed factor and MOBIL politeness
  (:func:`personalise`), and its own size: passenger cars of normal length and width, and a
  share of vans and trucks. :class:`RealisticDriver` keeps bumper-to-bumper gaps right for
  vehicles of any length (highway-env's IDM assumes 5 m cars).
* **Stop and go**: a share of the vehicles reaching a stop line (the end of a
  ``ScenarioConfig.stop_lanes`` lane) stop there for a while before going on, as IDM drivers
  behind a standing obstacle; queues form behind them.
* **Traffic signals** (off unless ``Realism.signal_probability`` > 0): in a share of the
  episodes the signalised approaches (``ScenarioConfig.signal_groups``) run a fixed-time
  two-phase signal (:class:`Signals`) instead of their stop lines: on red a driver brakes for
  the stop line as for a stop sign and waits for the green (unless it cannot stop braking at
  most :data:`STOP_MAX_DECEL`: then it goes on, as through an amber), so platoons brake into
  queues and queues discharge.
* **Speed wander** (off unless ``Realism.speed_wander`` > 0): every moving vehicle's desired
  speed drifts around its own value, an Ornstein-Uhlenbeck process per vehicle
  (:meth:`RealisticDriver.step`), so free-flowing drivers speed up and slow down by themselves
  over a few seconds and the drivers behind them brake and accelerate in turn, instead of
  holding one speed until a leader or a stop line makes them change it.
* **Parked cars** line the legs (``ScenarioConfig.parking_lanes``), beside the lane's right
  edge, off every lane; they never move (:func:`parked_cars`).
* **Pedestrians and cyclists** walk along the sidewalks to a crosswalk
  (``ScenarioConfig.crossings``), wait at the kerb for a gap in the traffic of the recorded
  episode, cross, and walk on (:func:`crossing_users`). The vehicles do not react to them: a
  user only steps out when no vehicle comes near the crosswalk while they cross (checked
  against the recorded rollout), so none is ever hit.
* **Tracker noise**: every recorded position, heading and velocity gets an AR(1) error of the
  size a drone tracker leaves (:func:`add_tracker_noise`).

Every draw comes from generators seeded by the episode seed, so a realistic run is, like a
default one, a pure function of (scenario, number of cases, seed). Everything here works in
highway-env's y-down frame except :func:`add_tracker_noise`, which takes the recorded arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from scenarios.config import Crossing, Realism, ScenarioConfig
from scenarios.drivers import Driver

#: frames (0.1 s) of empty crosswalk a pedestrian or cyclist wants before and after crossing
CROSS_MARGIN = 10
#: a vehicle is "at" the crosswalk while its centre is closer than this plus half its length
#: to the crosswalk's line, along the road [m]
CROSS_CLEARANCE = 2.5
#: parked cars stand this far outside the lane's right edge (kerb gap) [m]
PARK_OFFSET = 0.3
#: width of the parking strip beside the lane [m]; the sidewalk runs outside it
PARK_STRIP = 2.6
#: sidewalk centre beyond the parking strip [m]
SIDEWALK_OFFSET = 1.2
#: where pedestrians and cyclists wait to cross: this far outside the lane's right edge [m]
KERB_OFFSET = 0.8
#: a stopping vehicle's front bumper comes to rest this far before the stop line [m]
STOP_MARGIN = 1.0
#: a vehicle stops at a stop line only if it can do so braking at most this hard [m/s2]
STOP_MAX_DECEL = 3.0


#: seed stream of the signals' draws (apart from highway-env's generator, so an episode
#: without signals draws exactly what it drew before signals existed)
SIGNAL_STREAM = 0x516
#: seed stream of the speed wander's draws (likewise apart from highway-env's generator)
WANDER_STREAM = 0x3a7
#: the wandering desired speed stays within these shares of the driver's own [-]
WANDER_LIMITS = (0.2, 1.0)


@dataclass
class Signals:
    """Fixed-time two-phase traffic signals of one episode.

    Phase 0 is green from ``0`` to ``cycle / 2 - clearance`` of each cycle, phase 1 from
    ``cycle / 2`` to ``cycle - clearance``; ``offset`` shifts the cycle [s]. ``time`` is the
    episode's simulated time [s], advanced by the rollout.

    Attributes:
        groups: lane index -> phase of each signalised approach.
        cycle, clearance, offset: [s].
        time: [s].
    """

    groups: dict
    cycle: float
    clearance: float
    offset: float
    time: float = 0.0

    def red(self, lane_index) -> bool:
        """Whether the approach ``lane_index`` has no green now (False off the signals)."""
        phase = self.groups.get(lane_index)
        if phase is None:
            return False
        pos = (self.time + self.offset) % self.cycle - 0.5 * self.cycle * phase
        return not 0.0 <= pos < 0.5 * self.cycle - self.clearance


def episode_signals(cfg: ScenarioConfig, r: Realism | None, seed: int) -> Signals | None:
    """The signals of the episode with generator seed ``seed``, or None (no realism, no
    signalised approaches, or not drawn for this episode). Draws from its own stream."""
    if r is None or not cfg.signal_groups or r.signal_probability <= 0.0:
        return None
    rng = np.random.default_rng([int(seed), SIGNAL_STREAM])
    on = bool(rng.uniform() < r.signal_probability)
    cycle = float(rng.uniform(*r.signal_cycle))
    offset = float(rng.uniform(0.0, cycle))
    if not on:
        return None
    return Signals({tuple(li): int(g) for li, g in cfg.signal_groups}, cycle,
                   float(r.signal_clearance), offset)


def episode_wander(r: Realism | None, seed: int) -> np.random.Generator | None:
    """The generator of the speed wander's draws of the episode with generator seed
    ``seed``, or None (no realism or no wander). Its own stream: an episode without wander
    draws exactly what it drew before the wander existed."""
    if r is None or r.speed_wander <= 0.0:
        return None
    return np.random.default_rng([int(seed), WANDER_STREAM])


class RealisticDriver(Driver):
    """A :class:`~scenarios.drivers.Driver` with its own size, stop-line behaviour and
    length-aware IDM gaps (see the module docstring).

    Attributes (per instance, set by :func:`personalise`):
        stop_lanes: lane indices at whose end the driver may stop.
        stop_probability: chance of stopping at each one.
        stop_dwell: (low, high) standing time [s].
        speed_wander: std of the desired-speed wander, a share of the driver's own desired
            speed (0: none); wander_time: its correlation time [s].
    """

    stop_lanes: frozenset = frozenset()
    stop_probability: float = 0.0
    stop_dwell: tuple = (0.0, 0.0)
    speed_wander: float = 0.0
    wander_time: float = 3.0

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._stop_seen: set = set()
        self._stop_left = 0.0  # [s] still to stand; > 0 while a stop is planned
        self._stop_lane = None
        self._base_speed = None  # [m/s] the driver's own desired speed (set by personalise)
        self._wander = None  # the wander's current share (None until the first step)
        self._wander_set = None  # [m/s] the target speed the wander set last

    def desired_gap(self, ego_vehicle, front_vehicle=None, projected: bool = True) -> float:
        """highway-env's IDM gap, centre to centre, with the standstill gap taken between
        bumpers: ``s0 + (L_ego + L_front) / 2`` instead of ``s0 + L_self``."""
        d = super().desired_gap(ego_vehicle, front_vehicle, projected)
        if front_vehicle is not None:
            d += 0.5 * (float(ego_vehicle.LENGTH) + float(front_vehicle.LENGTH)) - self.LENGTH
        return d

    def _stop_gap(self) -> float:
        """Front bumper to the end of the current lane [m]."""
        s = self.lane.local_coordinates(self.position)[0]
        return float(self.lane.length - s - 0.5 * self.LENGTH)

    def _can_stop(self) -> bool:
        """Whether it can stop :data:`STOP_MARGIN` before the stop line braking at most
        :data:`STOP_MAX_DECEL`."""
        gap = self._stop_gap() - STOP_MARGIN
        return gap > 0.0 and self.speed ** 2 / (2.0 * gap) <= STOP_MAX_DECEL

    def _plan_signal(self, signals: Signals) -> None:
        """At a signalised approach: hold at the stop line while it is red (if it can stop
        braking at most :data:`STOP_MAX_DECEL`, decided once per red), go when it is green."""
        li = self.lane_index
        if self._stop_lane is not None and li != self._stop_lane:
            self._stop_left, self._stop_lane = 0.0, None  # passed it
        if not signals.red(li):
            if self._stop_lane == li:
                self._stop_left, self._stop_lane = 0.0, None  # green: go
            self._stop_seen.discard(li)
            return
        if self._stop_lane == li or li in self._stop_seen:
            return  # holding, or decided to go through this red
        self._stop_seen.add(li)
        if self._can_stop():
            self._stop_left, self._stop_lane = math.inf, li

    def _plan_stop(self) -> None:
        li = self.lane_index
        signals = getattr(self.road, "signals", None)
        if signals is not None and li in signals.groups:
            self._plan_signal(signals)
            return
        if li not in self.stop_lanes or li in self._stop_seen:
            if self._stop_lane is not None and li != self._stop_lane:
                self._stop_left, self._stop_lane = 0.0, None  # passed it (pushed on)
            return
        self._stop_seen.add(li)
        rng = self.road.np_random
        go = rng.uniform() < self.stop_probability
        dwell = rng.uniform(*self.stop_dwell)
        if go and self._can_stop():
            self._stop_left, self._stop_lane = max(dwell, 1e-3), li

    def act(self, action=None) -> None:
        if not self.crashed:
            self._plan_stop()
        super().act(action)

    def acceleration(self, ego_vehicle, front_vehicle=None, rear_vehicle=None) -> float:
        """IDM, and, while a stop is planned, IDM towards a standing obstacle at the stop line
        (the smaller of the two)."""
        acc = super().acceleration(ego_vehicle, front_vehicle, rear_vehicle)
        if ego_vehicle is self and self._stop_left > 0.0 and self.lane_index == self._stop_lane:
            v = max(float(self.speed), 0.0)
            v0 = max(abs(float(getattr(self, "target_speed", 0.0))), 1e-3)
            ab = -self.COMFORT_ACC_MAX * self.COMFORT_ACC_MIN
            s_star = STOP_MARGIN + v * self.TIME_WANTED + v * v / (2.0 * math.sqrt(ab))
            gap = max(self._stop_gap(), 0.1)
            stop = self.COMFORT_ACC_MAX * (1.0 - (v / v0) ** self.DELTA - (s_star / gap) ** 2)
            acc = min(acc, stop)
        return acc

    def _wander_speed(self, dt: float) -> None:
        """Advance the desired-speed wander by ``dt`` [s]: ``target_speed = own * clip(1 + w,
        *WANDER_LIMITS)``, ``w`` an Ornstein-Uhlenbeck process of std ``speed_wander`` and
        correlation time ``wander_time``, drawn stationary at the first step and advanced
        exactly over ``dt`` (``w <- rho w + sqrt(1 - rho^2) speed_wander N(0, 1)``, ``rho =
        exp(-dt / wander_time)``) from the episode's wander generator. The road's priority
        rules come first: while highway-env's regulation holds the driver yielding (its
        target speed 0) the wander leaves the target alone, and a target speed the rules
        set (the lane's limit after yielding) becomes the driver's own."""
        if getattr(self, "is_yielding", False):
            return
        if self._wander_set is not None and self.target_speed != self._wander_set:
            self._base_speed = float(self.target_speed)  # set by the road's rules
        rng = self.road.wander_rng
        sigma = self.speed_wander
        if self._wander is None:
            self._wander = sigma * float(rng.normal())
        else:
            rho = math.exp(-dt / self.wander_time)
            self._wander = rho * self._wander + math.sqrt(1.0 - rho * rho) * sigma * float(
                rng.normal())
        lo, hi = WANDER_LIMITS
        self.target_speed = self._base_speed * min(max(1.0 + self._wander, lo), hi)
        self._wander_set = self.target_speed

    def step(self, dt: float) -> None:
        """highway-env's step; then the desired speed wanders (:meth:`_wander_speed`, with
        ``speed_wander`` > 0) and a stop's standing time runs down."""
        super().step(dt)
        if self.speed_wander > 0.0:  # set by personalise, with _base_speed
            self._wander_speed(dt)
        if self._stop_left > 0.0 and self.lane_index == self._stop_lane and \
                self.speed < 0.2 and self._stop_gap() < STOP_MARGIN + 2.0:
            self._stop_left -= dt
            if self._stop_left <= 0.0:
                self._stop_left, self._stop_lane = 0.0, None


def _size(rng: np.random.Generator, r: Realism, large: bool) -> tuple[float, float]:
    if large:
        return float(rng.uniform(*r.large_length)), float(rng.uniform(*r.large_width))
    (ml, sl), (mw, sw) = r.car_length, r.car_width
    length = float(np.clip(ml + sl * rng.normal(), ml - 2.5 * sl, ml + 2.5 * sl))
    width = float(np.clip(mw + sw * rng.normal(), mw - 2.5 * sw, mw + 2.5 * sw))
    return length, width


def personalise(d: RealisticDriver, rng, r: Realism, cfg: ScenarioConfig) -> RealisticDriver:
    """Draw ``d``'s own IDM/MOBIL parameters and size from ``rng`` (highway-env's
    ``np_random``), and give it the scenario's stop lines."""
    d.TIME_WANTED = float(rng.uniform(*r.time_gap))
    s0 = float(rng.uniform(*r.min_gap))
    d.COMFORT_ACC_MAX = float(rng.uniform(*r.comfort_acc))
    d.COMFORT_ACC_MIN = -float(rng.uniform(*r.comfort_dec))
    d.POLITENESS = float(rng.uniform(*r.politeness))
    d.target_speed = float(d.target_speed) * float(rng.uniform(*r.speed_factor))
    large = bool(rng.uniform() < r.large_fraction)
    d.LENGTH, d.WIDTH = _size(rng, r, large)
    d.DISTANCE_WANTED = s0 + d.LENGTH
    d.diagonal = float(np.hypot(d.LENGTH, d.WIDTH))
    d.stop_lanes = frozenset(cfg.stop_lanes)
    d.stop_probability = float(r.stop_probability)
    d.stop_dwell = tuple(r.stop_dwell)
    d.speed_wander = float(r.speed_wander)
    d.wander_time = float(r.speed_wander_time)
    d._base_speed = float(d.target_speed)
    return d


# --------------------------------------------------------------------------------------------
# recorded-only agents (highway-env frame, y down)


@dataclass(frozen=True)
class StaticAgent:
    """A parked car: position [m], heading [rad] (highway-env frame), size [m]."""

    x: float
    y: float
    heading: float
    length: float
    width: float


def parked_cars(network, cfg: ScenarioConfig, r: Realism,
                rng: np.random.Generator) -> list[StaticAgent]:
    """Parked cars along the right edge of ``cfg.parking_lanes``: slots one after the other
    (a car's length plus a gap of 0.8 to 3 m), each occupied with ``r.parked_occupancy``."""
    cars: list[StaticAgent] = []
    for index, s_from, s_to in cfg.parking_lanes:
        lane = network.get_lane(tuple(index))
        s = float(s_from) + float(rng.uniform(0.0, 4.0))
        while True:
            length, width = _size(rng, r, False)
            if s + length > float(s_to):
                break
            if rng.uniform() < r.parked_occupancy:
                sc = s + 0.5 * length
                lat = 0.5 * lane.width_at(sc) + PARK_OFFSET + 0.5 * width + 0.1 * rng.normal()
                x, y = lane.position(sc, lat)
                heading = float(lane.heading_at(sc)) + 0.03 * float(rng.normal())
                cars.append(StaticAgent(float(x), float(y), heading, length, width))
            s += length + float(rng.uniform(0.8, 3.0))
    return cars


@dataclass(frozen=True)
class CrossingUser:
    """A pedestrian or cyclist: positions (F, 2) [m] (highway-env frame) over the episode's
    frames, ``valid`` (F,) where they are on their path, and whether they ride."""

    xy: np.ndarray
    valid: np.ndarray
    cyclist: bool


def _sidewalk(lane, s: float, kerb: bool = False) -> np.ndarray:
    """The sidewalk point right of ``lane`` at ``s`` (``kerb``: the waiting point at the
    crosswalk, just outside the lane's edge)."""
    off = 0.5 * lane.width_at(s) + (KERB_OFFSET if kerb else PARK_STRIP + SIDEWALK_OFFSET)
    return np.asarray(lane.position(s, off), dtype=np.float64)


def _occupied(c: Crossing, network, vx: np.ndarray, vy: np.ndarray, valid: np.ndarray,
              length: np.ndarray) -> np.ndarray:
    """(F,) bool: some vehicle is at the crosswalk at that frame (positions (N, F),
    highway-env frame)."""
    lane = network.get_lane(c.inbound)
    p = np.asarray(lane.position(c.s, 0.0))
    heading = float(lane.heading_at(c.s))
    d = np.array([math.cos(heading), math.sin(heading)])
    n = np.array([-d[1], d[0]])
    along = (vx - p[0]) * d[0] + (vy - p[1]) * d[1]
    across = (vx - p[0]) * n[0] + (vy - p[1]) * n[1]
    half_road = 2.0 * lane.width_at(c.s) + 1.0  # both lanes of the leg, and a metre
    near = (np.abs(along) < CROSS_CLEARANCE + 0.5 * length[:, None]) & \
        (np.abs(across) < half_road) & valid
    return near.any(axis=0)


def _walk(points: list[np.ndarray], speed: float, start: int, wait_until: int,
          num_frames: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Positions along ``points`` (kerb = points[1], other kerb = points[2]) at ``speed``,
    standing at the kerb from arrival to ``wait_until`` (frame)."""
    xy = np.zeros((num_frames, 2))
    valid = np.zeros(num_frames, dtype=bool)
    seg = [float(np.hypot(*(b - a))) for a, b in zip(points[:-1], points[1:], strict=True)]
    arrive = start + int(math.ceil(seg[0] / (speed * dt)))
    go = max(arrive, wait_until)
    for f in range(start, num_frames):
        if f <= arrive:
            t = (f - start) * dt * speed
            a, b, L = points[0], points[1], seg[0]
            xy[f] = a + (b - a) * min(t / max(L, 1e-9), 1.0)
        elif f <= go:
            xy[f] = points[1]
        else:
            t = (f - go) * dt * speed
            if t <= seg[1]:
                xy[f] = points[1] + (points[2] - points[1]) * (t / max(seg[1], 1e-9))
            elif t <= seg[1] + seg[2]:
                u = (t - seg[1]) / max(seg[2], 1e-9)
                xy[f] = points[2] + (points[3] - points[2]) * u
            else:
                break
        valid[f] = True
    return xy, valid


def crossing_users(network, cfg: ScenarioConfig, r: Realism, rng: np.random.Generator,
                   vx: np.ndarray, vy: np.ndarray, valid: np.ndarray, length: np.ndarray,
                   dt: float) -> list[CrossingUser]:
    """Pedestrians and cyclists of one episode at ``cfg.crossings`` (see the module docstring).

    Each arrives (a Bernoulli draw per frame at ``r.pedestrian_rate`` / ``r.cyclist_rate``) 10 to
    40 m from the crosswalk on a sidewalk of either side, walks to the kerb, waits until the
    crosswalk is free of vehicles for the whole crossing plus :data:`CROSS_MARGIN` frames either
    side (``vx, vy, valid, length``: the recorded vehicles, (N, F) highway-env frame), crosses
    to the other side's sidewalk and walks 10 to 40 m away from the junction. Users whose gap
    does not come before the episode ends stand at the kerb until then.
    """
    num_frames = int(valid.shape[1])
    users: list[CrossingUser] = []
    for c in cfg.crossings:
        lane_in = network.get_lane(c.inbound)
        lane_out = network.get_lane(c.outbound)
        s_out = float(lane_out.local_coordinates(np.asarray(lane_in.position(c.s, 0.0)))[0])
        busy = _occupied(c, network, vx, vy, valid, length)
        for f0 in range(num_frames):
            for cyclist, rate in ((False, r.pedestrian_rate), (True, r.cyclist_rate)):
                if rng.uniform() >= rate * dt:
                    continue
                speed = float(rng.uniform(*(r.cyclist_speed if cyclist else r.pedestrian_speed)))
                d0, d1 = (float(x) for x in rng.uniform(10.0, 40.0, size=2))
                from_in = bool(rng.uniform() < 0.5)
                # the leg's two sidewalks: right of its inbound and of its outbound lane
                kerb_in = _sidewalk(lane_in, c.s, kerb=True)
                kerb_out = _sidewalk(lane_out, s_out, kerb=True)
                far_in = _sidewalk(lane_in, c.s - (d0 if from_in else d1))
                far_out = _sidewalk(lane_out, s_out + (d1 if from_in else d0))
                pts = ([far_in, kerb_in, kerb_out, far_out] if from_in
                       else [far_out, kerb_out, kerb_in, far_in])
                cross_frames = int(math.ceil(float(np.hypot(*(pts[2] - pts[1]))) /
                                             (speed * dt)))
                arrive = f0 + int(math.ceil(float(np.hypot(*(pts[1] - pts[0]))) /
                                            (speed * dt)))
                go = num_frames
                for g in range(arrive, num_frames):
                    lo, hi = max(0, g - CROSS_MARGIN), min(num_frames, g + cross_frames +
                                                           CROSS_MARGIN + 1)
                    if not busy[lo:hi].any():
                        go = g
                        break
                xy, ok = _walk(pts, speed, f0, go, num_frames, dt)
                if ok.any():
                    users.append(CrossingUser(xy=xy, valid=ok, cyclist=cyclist))
    return users


def add_tracker_noise(x: np.ndarray, y: np.ndarray, yaw: np.ndarray, vx: np.ndarray,
                      vy: np.ndarray, valid: np.ndarray, r: Realism,
                      rng: np.random.Generator) -> None:
    """Add AR(1) tracker errors in place to the (N, F) recorded arrays where ``valid``:
    ``e[t] = rho e[t-1] + sqrt(1 - rho^2) sigma w[t]``, stationary with std ``sigma``
    (``r.position_noise`` [m] on x and y, ``r.heading_noise`` [rad], ``r.velocity_noise``
    [m/s] on vx and vy)."""
    n, f = x.shape
    rho = float(r.noise_correlation)
    k = math.sqrt(1.0 - rho * rho)
    for arr, sigma in ((x, r.position_noise), (y, r.position_noise), (yaw, r.heading_noise),
                       (vx, r.velocity_noise), (vy, r.velocity_noise)):
        w = rng.normal(size=(n, f))
        e = np.empty((n, f))
        e[:, 0] = w[:, 0]
        for t in range(1, f):
            e[:, t] = rho * e[:, t - 1] + k * w[:, t]
        arr += np.where(valid, sigma * e, 0.0)
