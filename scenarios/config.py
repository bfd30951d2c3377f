"""Scenario ids -> generator configs (lightweight: no highway-env import here).

Each thomas-env scenario wraps one highway-env environment (``env_id``) with overrides that turn
it into a traffic generator rather than an RL task:

* every vehicle, the ego(s) included, is driven by highway-env's IDM + MOBIL model (the egos'
  action-driven vehicles are replaced by IDM drivers after each reset), so the traffic is
  multi-agent and reactive; speeds never go below zero;
* the simulation runs at ``simulation_frequency`` (a multiple of 10 Hz) and every vehicle is
  recorded every 0.1 s;
* episodes run for up to ``episode_s`` seconds, until every ego has left the map;
  vehicles that reach the end of a dead-end lane leave the road (they are no longer recorded);
  crashed vehicles are removed at once and no case is cut from a window in which one of its
  agents crashes (or crashes within 1 s after the window);
* optional entry flows (``spawns``) keep the traffic going on the merge, roundabout and
  intersection; optional right-of-way regulation (highway-env's ``RegulatedRoad`` yielding,
  used by its intersection) also runs on the roundabout, whose IDM drivers otherwise collide at
  the entries about every 10 s.

The scenario ids (highway-env's names, thomas-env's traffic):

===============================  ===============================  ==============================
id                               highway-env environment          traffic
===============================  ===============================  ==============================
``highway-v0``                   ``highway-v0``                   4 lanes, 64 vehicles, 4 egos
``merge-v0``                     ``merge-generic-v0``             2 lanes + on-ramp, 12 vehicles
                                                                  + entry flows
``roundabout-v0``                ``roundabout-generic-v0``        single-lane ring, 11 vehicles
                                                                  + entry flows, 8 m/s limit
``intersection-v0``              ``intersection-v0``              4-way, priority road, random
                                                                  destinations, entry flows
``intersection-multi-agent-v0``  ``intersection-multi-agent-v0``  as above with 2 egos
===============================  ===============================  ==============================

``merge-v0`` and ``roundabout-v0`` use highway-env's "generic" variants because they take a
vehicle count (highway-env's own ``merge-v0`` / ``roundabout-v0`` have 5 vehicles, and the
latter's entry lanes end 5 to 8 m away from its ring, which a lanelet map cannot connect). The
ring of ``roundabout-v0`` has one lane because highway-env's two-lane ring makes its IDM drivers
cut across each other when they exit, and a speed limit of 8 m/s because its entries meet the
ring at 66 degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from thomas_env.errors import ConfigError


@dataclass(frozen=True)
class SpawnLane:
    """An entry flow: new IDM vehicles enter at the start of one lane.

    Attributes:
        lane: highway-env lane index ``(from, to, id)``.
        rate: mean arrivals [veh/s] (a Bernoulli draw every 0.1 s).
        speed: mean entry speed [m/s] (normal, std ``speed_std``).
        speed_std: [m/s].
        longitudinal: mean entry position along the lane [m] (normal, std 1 m, clipped to >= 0).
        min_gap: no vehicle enters while another is closer than this to the entry point [m].
        destinations: highway-env nodes a new vehicle is routed to (uniform choice; () keeps
            the road's default next-lane choice).
    """

    lane: tuple[str, str, int]
    rate: float  # [veh/s]
    speed: float  # [m/s]
    speed_std: float = 1.0  # [m/s]
    longitudinal: float = 5.0  # [m]
    min_gap: float = 15.0  # [m]
    destinations: tuple[str, ...] = ()


@dataclass(frozen=True)
class Crossing:
    """A crosswalk of a two-way leg: pedestrians and cyclists cross here (realistic traffic).

    Attributes:
        inbound: highway-env lane index of the leg's lane towards the junction.
        outbound: the leg's lane away from the junction, beside ``inbound``.
        s: where the crosswalk crosses ``inbound``, as a distance along it [m] (the outbound
            lane is crossed at the same point).
    """

    inbound: tuple[str, str, int]
    outbound: tuple[str, str, int]
    s: float  # [m]


@dataclass(frozen=True)
class Realism:
    """What makes generated traffic look like real traffic (``thomas-env generate
    --realistic``); the defaults are documented, with their sources, in ``docs/data.md``
    ("Realistic traffic"). Off (``None``) for the bundled default data.

    Every range is a uniform draw per vehicle (``(low, high)``) from the episode's generator.

    Attributes:
        time_gap: IDM time gap ``T`` [s].
        min_gap: IDM standstill gap ``s0`` (bumper to bumper) [m].
        comfort_acc: IDM acceleration ``a`` [m/s2].
        comfort_dec: IDM comfortable deceleration ``b`` [m/s2] (positive).
        speed_factor: factor on the lane's target speed.
        politeness: MOBIL politeness.
        car_length, car_width: passenger car size [m] (normal: mean, std, clipped to
            mean +- 2.5 std).
        large_fraction: share of vans and trucks among moving vehicles.
        large_length, large_width: their size range [m].
        stop_probability: share of vehicles that stop at a stop line (the end of a
            ``ScenarioConfig.stop_lanes`` lane) before going on.
        stop_dwell: how long they stand there [s].
        signal_probability: share of the episodes whose signalised approaches
            (``ScenarioConfig.signal_groups``) run fixed-time traffic signals instead of the
            stop lines (0: never, the documented realistic data set).
        signal_cycle: the signals' cycle length [s], drawn per episode.
        signal_clearance: amber plus all-red at the end of each green [s].
        speed_wander: std of each moving vehicle's desired-speed wander, as a share of its
            desired speed (an Ornstein-Uhlenbeck process per vehicle; 0: none, the
            documented realistic data set).
        speed_wander_time: the wander's correlation time [s].
        parked_occupancy: share of roadside parking slots (along
            ``ScenarioConfig.parking_lanes``) that hold a parked car.
        pedestrian_rate, cyclist_rate: arrivals per crossing [1/s] over the episode.
        pedestrian_speed, cyclist_speed: walking / riding speed [m/s].
        position_noise: std of the tracker's position error [m] (AR(1) in time).
        heading_noise: std of its heading error [rad].
        velocity_noise: std of its velocity error [m/s].
        noise_correlation: AR(1) coefficient of the errors from one 0.1 s frame to the next.
        max_agents: most agents in one case (real cases often hold 10 to 27).
    """

    time_gap: tuple[float, float] = (1.0, 2.0)  # [s]
    min_gap: tuple[float, float] = (1.5, 4.0)  # [m]
    comfort_acc: tuple[float, float] = (1.0, 2.5)  # [m/s2]
    comfort_dec: tuple[float, float] = (2.0, 4.0)  # [m/s2]
    speed_factor: tuple[float, float] = (0.85, 1.1)
    politeness: tuple[float, float] = (0.0, 0.5)
    car_length: tuple[float, float] = (4.5, 0.35)  # [m] mean, std
    car_width: tuple[float, float] = (1.8, 0.08)  # [m] mean, std
    large_fraction: float = 0.06
    large_length: tuple[float, float] = (6.0, 10.0)  # [m]
    large_width: tuple[float, float] = (2.1, 2.5)  # [m]
    stop_probability: float = 0.35
    stop_dwell: tuple[float, float] = (0.5, 3.0)  # [s]
    signal_probability: float = 0.0
    signal_cycle: tuple[float, float] = (40.0, 80.0)  # [s]
    signal_clearance: float = 4.0  # [s]
    speed_wander: float = 0.0
    speed_wander_time: float = 3.0  # [s]
    parked_occupancy: float = 0.2
    pedestrian_rate: float = 0.03  # [1/s] per crossing
    cyclist_rate: float = 0.01  # [1/s] per crossing
    pedestrian_speed: tuple[float, float] = (1.0, 1.6)  # [m/s]
    cyclist_speed: tuple[float, float] = (3.0, 5.5)  # [m/s]
    position_noise: float = 0.05  # [m]
    heading_noise: float = 0.01  # [rad]
    velocity_noise: float = 0.05  # [m/s]
    noise_correlation: float = 0.8
    max_agents: int = 24

    def __post_init__(self) -> None:
        for name in ("time_gap", "min_gap", "comfort_acc", "comfort_dec", "speed_factor",
                     "politeness", "large_length", "large_width", "stop_dwell",
                     "pedestrian_speed", "cyclist_speed", "signal_cycle"):
            lo, hi = getattr(self, name)
            if not 0.0 <= lo <= hi:
                raise ConfigError(f"Realism.{name} must be a range 0 <= low <= high, got "
                                  f"{(lo, hi)}")
        for name in ("large_fraction", "stop_probability", "parked_occupancy",
                     "signal_probability"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"Realism.{name} must be in [0, 1], got {getattr(self, name)}")
        for name in ("pedestrian_rate", "cyclist_rate", "position_noise", "heading_noise",
                     "velocity_noise", "speed_wander"):
            if getattr(self, name) < 0.0:
                raise ConfigError(f"Realism.{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.noise_correlation < 1.0:
            raise ConfigError("Realism.noise_correlation must be in [0, 1), got "
                              f"{self.noise_correlation}")
        if not self.speed_wander_time > 0.0:
            raise ConfigError("Realism.speed_wander_time must be > 0, got "
                              f"{self.speed_wander_time}")
        if self.max_agents < 2:
            raise ConfigError(f"Realism.max_agents must be >= 2, got {self.max_agents}")
        if not 0.0 <= self.signal_clearance < 0.5 * self.signal_cycle[0]:
            raise ConfigError("Realism.signal_clearance must be in [0, half the shortest "
                              f"cycle), got {self.signal_clearance} with cycles "
                              f"{self.signal_cycle}")


@dataclass(frozen=True)
class Geometry:
    """Randomised map geometry of the realistic data set: each map of a scenario type draws
    its own road layout (:func:`map_variant`); the ranges are documented, with their sources,
    in ``docs/data.md`` ("Realistic traffic"). Every range is a uniform draw per map.

    Attributes:
        lane_width: intersection lane width [m] (highway-env: 4.0).
        corner_radius: intersection right-turn radius [m] (highway-env: 9.0).
        crossing_angle: how far the priority road (legs 1 and 3) is turned from a right-angled
            crossing [deg].
        leg_jitter: each leg's own extra turn [deg].
        roundabout_radius: ring radius [m] (highway-env: 20).
        ring_lateral_acc: the ring's speed limit is ``sqrt(ring_lateral_acc * radius)``
            [m/s2] (3.2 gives the default ring's 8 m/s at 20 m).
        highway_lanes: lanes of ``highway-v0`` (integers, both ends included).
        merge_lanes: main-road lanes of ``merge-v0`` (integers, both ends included).
        merge_before, merge_converge, merge_parallel: lengths of the on-ramp's sections [m]
            (highway-env: 150, 80, 80).
    """

    lane_width: tuple[float, float] = (3.0, 4.0)  # [m]
    corner_radius: tuple[float, float] = (5.0, 12.0)  # [m]
    crossing_angle: tuple[float, float] = (-20.0, 20.0)  # [deg]
    leg_jitter: tuple[float, float] = (-6.0, 6.0)  # [deg]
    roundabout_radius: tuple[float, float] = (14.0, 30.0)  # [m]
    ring_lateral_acc: float = 3.2  # [m/s2]
    highway_lanes: tuple[int, int] = (2, 5)
    merge_lanes: tuple[int, int] = (1, 3)
    merge_before: tuple[float, float] = (80.0, 200.0)  # [m]
    merge_converge: tuple[float, float] = (50.0, 120.0)  # [m]
    merge_parallel: tuple[float, float] = (50.0, 150.0)  # [m]

    def __post_init__(self) -> None:
        for name in ("lane_width", "corner_radius", "roundabout_radius", "merge_before",
                     "merge_converge", "merge_parallel"):
            lo, hi = getattr(self, name)
            if not 0.0 < lo <= hi:
                raise ConfigError(f"Geometry.{name} must be a range 0 < low <= high, got "
                                  f"{(lo, hi)}")
        for name in ("crossing_angle", "leg_jitter"):
            lo, hi = getattr(self, name)
            if not -30.0 <= lo <= hi <= 30.0:
                raise ConfigError(f"Geometry.{name} must be a range within [-30, 30] deg, got "
                                  f"{(lo, hi)}")
        if self.roundabout_radius[1] > 30.0:
            raise ConfigError("Geometry.roundabout_radius: highway-env's legs keep their "
                              "length only up to a 30 m ring")
        for name, least in (("highway_lanes", 1), ("merge_lanes", 1)):
            lo, hi = getattr(self, name)
            if not (isinstance(lo, int) and isinstance(hi, int) and least <= lo <= hi <= 6):
                raise ConfigError(f"Geometry.{name} must be integers 1 <= low <= high <= 6, "
                                  f"got {(lo, hi)}")
        if self.ring_lateral_acc <= 0.0:
            raise ConfigError("Geometry.ring_lateral_acc must be > 0")


@dataclass(frozen=True)
class ScenarioConfig:
    """How one scenario is simulated, recorded, cut into cases and exported as a map.

    Attributes:
        scenario_id: thomas-env id (file names use it: ``maps/<id>.osm``).
        env_id: highway-env environment id.
        env_config: overrides of the highway-env config, as ``(key, value)`` pairs.
        description: one line for ``list_scenarios``.
        simulation_frequency: [Hz], a multiple of 10; every vehicle is recorded each 0.1 s.
        episode_s: longest episode [s].
        warmup_s: simulated time before the first case window starts [s].
        stride: frames (0.1 s) between the starts of consecutive case windows of one ego.
        crop_radius: a case holds the vehicles within this distance of its ego at the last
            history frame [m].
        max_agents: most agents in one case (the nearest to the ego are kept).
        max_predict: most ``tracks_to_predict`` in one case (the nearest to the ego).
        min_full_agents: a case needs at least this many agents present for all its 40 frames.
        regulated: run highway-env's right-of-way regulation (``RegulatedRoad``).
        regulation_frequency: [Hz] of the regulation's conflict checks.
        spawns: entry flows.
        speed_limit: if set, every lane's speed limit after each reset [m/s] (IDM target speeds
            are clipped to it).
        lane_change: drivers may change lanes (MOBIL); False keeps every driver in its lane.
        idm: IDM parameter overrides for every driver, as ``(name, value)`` pairs (names of
            highway-env's ``IDMVehicle`` class attributes, e.g. ``("TIME_WANTED", 1.5)``).
        lanelet_max_length: highway-env lanes are cut into lanelets of at most this length [m].
        lane_clip: lanes are exported (and vehicles recorded) only up to this distance from
            their start [m] (``highway-v0``'s lanes are 10 km long); ``None``: no clip.
        curve_step: spacing of bound points on curved lanes [m].
        lanelet_subtype: lanelet2 subtype of the exported lanelets.
        parking_lanes: realistic traffic only: lanes along whose right edge cars park, as
            ``(lane index, s from, s to)`` with ``s`` along the lane [m].
        crossings: realistic traffic only: crosswalks (:class:`Crossing`).
        stop_lanes: realistic traffic only: lanes at whose end some vehicles stop for a
            while (``Realism.stop_probability``).
        signal_groups: realistic traffic only: ``(lane index, phase)`` of the approaches
            that traffic signals can control (``Realism.signal_probability``), a stop line at
            each lane's end; phase 0 has the first green of the cycle, phase 1 the second.
    """

    scenario_id: str
    env_id: str
    env_config: tuple = ()
    description: str = ""
    simulation_frequency: int = 10  # [Hz]
    episode_s: float = 60.0  # [s]
    warmup_s: float = 1.0  # [s]
    stride: int = 10  # [frames]
    crop_radius: float = 50.0  # [m]
    max_agents: int = 16
    max_predict: int = 40
    min_full_agents: int = 2
    regulated: bool = False
    regulation_frequency: int = 2  # [Hz] (highway-env's default)
    spawns: tuple[SpawnLane, ...] = ()
    speed_limit: float | None = None  # [m/s]
    lane_change: bool = True
    idm: tuple = ()
    lanelet_max_length: float = 50.0  # [m]
    lane_clip: float | None = None  # [m]
    curve_step: float = 2.0  # [m]
    lanelet_subtype: str = "road"
    parking_lanes: tuple = ()
    crossings: tuple[Crossing, ...] = ()
    stop_lanes: tuple = ()
    signal_groups: tuple = ()

    def __post_init__(self) -> None:
        if self.simulation_frequency < 10 or self.simulation_frequency % 10:
            raise ConfigError(
                f"{self.scenario_id}: simulation_frequency must be a multiple of 10 Hz, got "
                f"{self.simulation_frequency}"
            )
        if self.stride < 1:
            raise ConfigError(f"{self.scenario_id}: stride must be >= 1 frame")
        if self.max_agents < self.min_full_agents:
            raise ConfigError(f"{self.scenario_id}: max_agents < min_full_agents")

    @property
    def env_config_dict(self) -> dict:
        """The highway-env config overrides, with 10 Hz policy and the simulation frequency."""
        cfg = dict(self.env_config)
        cfg["simulation_frequency"] = self.simulation_frequency
        cfg["policy_frequency"] = 10
        return cfg


_RING_DESTS = ("exr", "sxr", "nxr", "wxr")
_CROSS_DESTS = ("o0", "o1", "o2", "o3")

#: the unsignalised intersection, shared by the single- and the multi-agent scenario
_INTERSECTION = ScenarioConfig(
    scenario_id="intersection-v0",
    env_id="intersection-v0",
    env_config=(("destination", None), ("initial_vehicle_count", 10)),
    description="4-way unsignalised intersection with a priority road, entry flows",
    episode_s=40.0,
    warmup_s=1.0,
    stride=10,
    crop_radius=50.0,
    regulated=True,
    regulation_frequency=2,
    spawns=tuple(
        SpawnLane((f"o{k}", f"ir{k}", 0), rate=0.15, speed=8.0, speed_std=1.0,
                  destinations=tuple(d for d in _CROSS_DESTS if d != f"o{k}"))
        for k in range(4)
    ),
    lanelet_max_length=30.0,
    # each leg: 100 m in and out; no parking within 20 m of the junction (crosswalk, corner)
    parking_lanes=tuple(p for k in range(4) for p in (
        ((f"o{k}", f"ir{k}", 0), 0.0, 80.0), ((f"il{k}", f"o{k}", 0), 20.0, 100.0))),
    crossings=tuple(Crossing((f"o{k}", f"ir{k}", 0), (f"il{k}", f"o{k}", 0), 94.0)
                    for k in range(4)),
    stop_lanes=tuple((f"o{k}", f"ir{k}", 0) for k in range(4)),
    # opposite legs (0 and 2, 1 and 3) share a phase
    signal_groups=tuple(((f"o{k}", f"ir{k}", 0), k % 2) for k in range(4)),
)

#: scenario id -> config.
SCENARIOS: dict[str, ScenarioConfig] = {
    "highway-v0": ScenarioConfig(
        scenario_id="highway-v0",
        env_id="highway-v0",
        env_config=(("lanes_count", 4), ("vehicles_count", 60), ("controlled_vehicles", 4),
                    ("vehicles_density", 2.0)),
        description="4-lane highway, 64 IDM/MOBIL vehicles, 4 egos spread through traffic",
        episode_s=40.0,
        warmup_s=5.0,
        stride=10,
        crop_radius=50.0,
        lanelet_max_length=50.0,
        lane_clip=2500.0,
        lanelet_subtype="highway",
    ),
    "merge-v0": ScenarioConfig(
        scenario_id="merge-v0",
        env_id="merge-generic-v0",
        env_config=(("lanes_count", 2), ("vehicles_count", 10)),
        description="2-lane highway with an on-ramp merge, 12 vehicles plus entry flows",
        episode_s=40.0,
        warmup_s=1.0,
        stride=10,
        crop_radius=50.0,
        spawns=(
            SpawnLane(("a", "b", 0), rate=0.25, speed=28.0, speed_std=2.0, min_gap=25.0),
            SpawnLane(("a", "b", 1), rate=0.25, speed=28.0, speed_std=2.0, min_gap=25.0),
            SpawnLane(("j", "k", 0), rate=0.15, speed=20.0, speed_std=2.0, min_gap=25.0),
        ),
        lanelet_subtype="highway",
    ),
    "roundabout-v0": ScenarioConfig(
        scenario_id="roundabout-v0",
        env_id="roundabout-generic-v0",
        env_config=(("vehicles_count", 10), ("roundabout_lanes", 1)),
        description="single-lane roundabout with 4 two-way legs, 11 vehicles plus entry flows",
        episode_s=40.0,
        warmup_s=1.0,
        stride=10,
        crop_radius=50.0,
        speed_limit=8.0,
        regulated=True,
        regulation_frequency=2,
        spawns=tuple(
            SpawnLane((f"{leg}er", f"{leg}es", 0), rate=0.08, speed=12.0, speed_std=2.0,
                      longitudinal=5.0, min_gap=20.0, destinations=_RING_DESTS)
            for leg in ("s", "e", "n", "w")
        ),
        lanelet_max_length=30.0,
        # the straight 90 m of each leg; the crosswalk 5 m before the entry's curve
        parking_lanes=tuple(p for leg in ("s", "e", "n", "w") for p in (
            ((f"{leg}er", f"{leg}es", 0), 0.0, 75.0),
            ((f"{leg}xs", f"{leg}xr", 0), 15.0, 90.0))),
        crossings=tuple(Crossing((f"{leg}er", f"{leg}es", 0), (f"{leg}xs", f"{leg}xr", 0),
                                 85.0) for leg in ("s", "e", "n", "w")),
        stop_lanes=tuple((f"{leg}es", f"{leg}e", 0) for leg in ("s", "e", "n", "w")),
    ),
    "intersection-v0": _INTERSECTION,
    "intersection-multi-agent-v0": replace(
        _INTERSECTION,
        scenario_id="intersection-multi-agent-v0",
        env_id="intersection-multi-agent-v0",
        env_config=(("destination", None), ("initial_vehicle_count", 10),
                    ("controlled_vehicles", 2)),
        description="intersection-v0 with two egos (highway-env's multi-agent intersection)",
    ),
}


#: scenario types whose map :func:`map_variant` can randomise
VARIANT_SCENARIOS = ("highway-v0", "merge-v0", "roundabout-v0", "intersection-v0")
#: the env of a randomised intersection map (legs at any angle, any lane width)
SKEWED_INTERSECTION = "scenarios.geometry:SkewedIntersectionEnv"


def variant_name(scenario_id: str, variant: int) -> str:
    """File and map name of map ``variant`` of a scenario type: ``<scenario>-map<variant>``."""
    return f"{scenario_id}-map{int(variant)}"


def map_variant(scenario_id: str, variant: int, geometry: Geometry | None = None
                ) -> ScenarioConfig:
    """The config of map ``variant`` (>= 1) of a scenario type, its geometry drawn from
    ``geometry`` (default :class:`Geometry`) with a generator seeded by ``variant`` alone.

    The scenario id becomes :func:`variant_name`; the drawn values are kept in the config's
    ``env_config`` (and, for the ring, ``speed_limit``), so :func:`describe_geometry` can list
    them. Entry flows, parking lanes, crosswalks and stop lines follow the drawn layout.

    Raises:
        ConfigError: a scenario type without variants, or ``variant < 1``.
    """
    g = Geometry() if geometry is None else geometry
    if scenario_id not in VARIANT_SCENARIOS:
        raise ConfigError(f"map variants exist for {', '.join(VARIANT_SCENARIOS)}; got "
                          f"{scenario_id!r}")
    if int(variant) < 1:
        raise ConfigError(f"map variants are numbered from 1, got {variant}")
    base = get_scenario(scenario_id)
    rng = np.random.default_rng([int(variant), VARIANT_SCENARIOS.index(scenario_id)])

    def u(r) -> float:
        return round(float(rng.uniform(*r)), 2)

    name = variant_name(scenario_id, variant)
    if scenario_id == "intersection-v0":
        skew = u(g.crossing_angle)
        angles = tuple(round(90.0 * (k + 1) + (skew if k % 2 else 0.0) + u(g.leg_jitter), 2)
                       for k in range(4))
        cfg = dict(base.env_config)
        cfg.update(lane_width=u(g.lane_width), corner_radius=u(g.corner_radius),
                   leg_angles=angles)
        return replace(base, scenario_id=name, env_id=SKEWED_INTERSECTION,
                       env_config=tuple(cfg.items()))
    if scenario_id == "roundabout-v0":
        radius = u(g.roundabout_radius)
        cfg = dict(base.env_config)
        cfg["roundabout_radius"] = radius
        return replace(base, scenario_id=name, env_config=tuple(cfg.items()),
                       speed_limit=round(math.sqrt(g.ring_lateral_acc * radius), 2))
    if scenario_id == "highway-v0":
        lanes = int(rng.integers(g.highway_lanes[0], g.highway_lanes[1] + 1))
        cfg = dict(base.env_config)
        cfg.update(lanes_count=lanes, vehicles_count=15 * lanes)
        return replace(base, scenario_id=name, env_config=tuple(cfg.items()))
    lanes = int(rng.integers(g.merge_lanes[0], g.merge_lanes[1] + 1))
    cfg = dict(base.env_config)
    cfg.update(lanes_count=lanes, vehicles_count=5 * lanes,
               before_merge_length=u(g.merge_before), converge_merge_length=u(g.merge_converge),
               parallel_merge_length=u(g.merge_parallel))
    main = next(sp for sp in base.spawns if sp.lane[:2] == ("a", "b"))
    ramp = next(sp for sp in base.spawns if sp.lane[:2] == ("j", "k"))
    spawns = tuple(replace(main, lane=("a", "b", i)) for i in range(lanes)) + (ramp,)
    return replace(base, scenario_id=name, env_config=tuple(cfg.items()), spawns=spawns)


def scenario_config(scenario_id: str, variant: int = 0) -> ScenarioConfig:
    """The generator config of ``scenario_id`` on its own map (``variant`` 0) or on its
    randomised map ``variant`` (:func:`map_variant`); :class:`ConfigError` for an unknown id
    or variant."""
    return get_scenario(scenario_id) if variant == 0 else map_variant(scenario_id, variant)


def describe_geometry(cfg: ScenarioConfig) -> dict:
    """The drawn layout of a map variant (or of a default scenario): lanes, widths, radii,
    angles and lengths as far as its env config sets them, plus the speed limit."""
    keys = ("lanes_count", "lane_width", "corner_radius", "leg_angles", "roundabout_radius",
            "before_merge_length", "converge_merge_length", "parallel_merge_length")
    env = dict(cfg.env_config)
    out = {k: env[k] for k in keys if k in env}
    if cfg.speed_limit is not None:
        out["speed_limit"] = cfg.speed_limit
    return out


def get_scenario(scenario_id: str) -> ScenarioConfig:
    """The config of ``scenario_id``; :class:`ConfigError` listing the known ids otherwise."""
    try:
        return SCENARIOS[scenario_id]
    except KeyError:
        raise ConfigError(
            f"unknown scenario {scenario_id!r}; choose one of {', '.join(SCENARIOS)}"
        ) from None
