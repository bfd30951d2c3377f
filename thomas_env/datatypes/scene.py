"""Scene model: frozen numpy dataclasses with validity masks (Waymax-style).

Conventions used everywhere in the package:

* ``A`` agents, ``T`` time steps at ``dt`` = 0.1 s (10 Hz), ``M`` lanelets, ``P`` centerline points.
* Positions in metres in the scene's (right-handed, x east / y north) frame, headings in radians
  counter-clockwise from +x, velocities in m/s.
* Missing data is ``valid=False``, never NaN: invalid entries hold 0.
* Updates go through :func:`dataclasses.replace`; :meth:`validate` checks shapes and dtypes.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from thomas_env.errors import DataError

#: Agent types used across readers. INTERACTION uses ``car``, ``truck``, ``pedestrian/bicycle``;
#: Argoverse 2 uses ``vehicle``, ``pedestrian``, ``cyclist``, ``motorcyclist``, ``bus``, ...
#: Readers map every source type onto one of these names.
AGENT_TYPES = (
    "car",
    "truck",
    "bus",
    "motorcycle",
    "bicycle",
    "pedestrian",
    "pedestrian/bicycle",
    "static",
    "unknown",
)

#: Types that carry no length/width/heading in INTERACTION files.
VULNERABLE_TYPES = frozenset({"pedestrian", "bicycle", "pedestrian/bicycle"})

DT = 0.1  # [s] every dataset here is resampled or recorded at 10 Hz


def _arr(x, dtype) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(x, dtype=dtype))


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Agent states over time.

    Attributes:
        x, y: (A, T) positions [m] in the scene frame.
        yaw: (A, T) heading [rad], counter-clockwise from +x.
        vx, vy: (A, T) velocity [m/s] in the scene frame.
        valid: (A, T) bool, False where the agent is not observed.
        timestamps_ms: (T,) int64 time of each step [ms].
    """

    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    valid: np.ndarray
    timestamps_ms: np.ndarray

    @property
    def num_agents(self) -> int:
        return int(self.x.shape[0])

    @property
    def num_steps(self) -> int:
        return int(self.x.shape[1])

    @property
    def xy(self) -> np.ndarray:
        """(A, T, 2) positions [m]."""
        return np.stack([self.x, self.y], axis=-1)

    @property
    def vel(self) -> np.ndarray:
        """(A, T, 2) velocities [m/s]."""
        return np.stack([self.vx, self.vy], axis=-1)

    @property
    def speed(self) -> np.ndarray:
        """(A, T) speed [m/s]."""
        return np.hypot(self.vx, self.vy)

    def slice_time(self, start: int, stop: int) -> Trajectory:
        """Steps ``start:stop`` (python slice semantics)."""
        s = slice(start, stop)
        return Trajectory(
            x=self.x[:, s],
            y=self.y[:, s],
            yaw=self.yaw[:, s],
            vx=self.vx[:, s],
            vy=self.vy[:, s],
            valid=self.valid[:, s],
            timestamps_ms=self.timestamps_ms[s],
        )

    def take(self, idx: np.ndarray) -> Trajectory:
        """Agents ``idx`` (int indices or bool mask)."""
        return Trajectory(
            x=self.x[idx],
            y=self.y[idx],
            yaw=self.yaw[idx],
            vx=self.vx[idx],
            vy=self.vy[idx],
            valid=self.valid[idx],
            timestamps_ms=self.timestamps_ms,
        )

    def validate(self) -> None:
        shape = self.x.shape
        if len(shape) != 2:
            raise DataError(f"trajectory arrays must be (A, T), got {shape}", field="x")
        for name in ("y", "yaw", "vx", "vy", "valid"):
            if getattr(self, name).shape != shape:
                raise DataError(
                    f"shape {getattr(self, name).shape} differs from x's {shape}", field=name
                )
        if self.valid.dtype != np.bool_:
            raise DataError("valid must be bool", field="valid")
        if self.timestamps_ms.shape != (shape[1],):
            raise DataError("timestamps_ms must be (T,)", field="timestamps_ms")
        for name in ("x", "y", "yaw", "vx", "vy"):
            if not np.isfinite(getattr(self, name)).all():
                raise DataError("non-finite value inside the core", field=name)

    @staticmethod
    def empty(num_agents: int, timestamps_ms: np.ndarray) -> Trajectory:
        """All-invalid trajectory of ``num_agents`` over the given timestamps."""
        t = len(timestamps_ms)
        z = np.zeros((num_agents, t), dtype=np.float64)
        return Trajectory(
            x=z.copy(),
            y=z.copy(),
            yaw=z.copy(),
            vx=z.copy(),
            vy=z.copy(),
            valid=np.zeros((num_agents, t), dtype=bool),
            timestamps_ms=_arr(timestamps_ms, np.int64),
        )


@dataclass(frozen=True, eq=False)
class Agents:
    """Per-agent metadata, constant over a scene.

    Attributes:
        ids: (A,) str track ids (INTERACTION ``"3"`` or ``"P4"``; Argoverse 2 track ids).
        types: (A,) str, one of :data:`AGENT_TYPES`.
        length, width: (A,) box size [m]; 0 where ``size_valid`` is False.
        size_valid: (A,) bool, False for agents whose files carry no size (INTERACTION
            pedestrians/bicycles).
        heading_valid: (A,) bool, False for agents whose files carry no heading (``psi_rad``
            empty); their ``yaw`` is then estimated from velocity by the reader.
    """

    ids: np.ndarray
    types: np.ndarray
    length: np.ndarray
    width: np.ndarray
    size_valid: np.ndarray
    heading_valid: np.ndarray

    @property
    def num_agents(self) -> int:
        return int(self.ids.shape[0])

    def take(self, idx: np.ndarray) -> Agents:
        return Agents(
            ids=self.ids[idx],
            types=self.types[idx],
            length=self.length[idx],
            width=self.width[idx],
            size_valid=self.size_valid[idx],
            heading_valid=self.heading_valid[idx],
        )

    def index_of(self, track_id: str) -> int:
        hits = np.flatnonzero(self.ids == str(track_id))
        if len(hits) == 0:
            raise KeyError(track_id)
        return int(hits[0])

    def validate(self) -> None:
        n = self.ids.shape
        for name in ("types", "length", "width", "size_valid", "heading_valid"):
            if getattr(self, name).shape != n:
                raise DataError(f"shape differs from ids' {n}", field=name)
        if len(set(self.ids.tolist())) != len(self.ids):
            raise DataError("duplicate agent ids", field="ids")


@dataclass(frozen=True, eq=False)
class LaneGraph:
    """Lanelet graph (INTERACTION lanelet2 maps, Argoverse 2 lane segments, highway-env lanes).

    Attributes:
        ids: (M,) int64 lanelet ids (OSM relation id / AV2 lane segment id).
        centerlines: (M, P, 2) centerline [m], resampled uniformly by arc length to
            ``P`` points (``P`` <= 10 as in the paper; all lanelets share one ``P``).
        left_bounds, right_bounds: tuple of M arrays (n_i, 2) [m], the full bound polylines,
            aligned so both run in the driving direction.
        left_bound_ids, right_bound_ids: (M,) int64 id of the bound's way/line (shared bounds
            share an id; -1 where the source has none).
        subtypes: (M,) str lanelet subtype (``road``, ``highway``, ``crosswalk``, ...).
        successors: (E_s, 2) int64 index pairs ``(i, j)``: lanelet j follows lanelet i.
        left_neighbours: (E_l, 2) pairs ``(i, j)``: lanelet j is the left neighbour of i
            (same direction, sharing i's left bound).
        right_neighbours: (E_r, 2) pairs ``(i, j)``: lanelet j is the right neighbour of i.
        bound_types: optional mapping way id -> (type, subtype) of bound lines, kept so that a
            map written back has the same line types.
    """

    ids: np.ndarray
    centerlines: np.ndarray
    left_bounds: tuple
    right_bounds: tuple
    left_bound_ids: np.ndarray
    right_bound_ids: np.ndarray
    subtypes: np.ndarray
    successors: np.ndarray
    left_neighbours: np.ndarray
    right_neighbours: np.ndarray
    bound_types: dict = field(default_factory=dict)

    @property
    def num_lanelets(self) -> int:
        return int(self.ids.shape[0])

    @property
    def predecessors(self) -> np.ndarray:
        """(E_s, 2) pairs ``(i, j)``: lanelet j precedes lanelet i (successors reversed)."""
        return np.ascontiguousarray(self.successors[:, ::-1])

    @cached_property
    def polygons(self) -> tuple:
        """M shapely polygons (left bound, then right bound reversed); cached."""
        import shapely

        polys = []
        for left, right in zip(self.left_bounds, self.right_bounds, strict=True):
            ring = np.concatenate([left, right[::-1]], axis=0)
            poly = shapely.Polygon(ring) if len(ring) >= 3 else shapely.Polygon()
            if not poly.is_valid:
                poly = shapely.make_valid(poly)
            polys.append(poly)
        return tuple(polys)

    @cached_property
    def drivable_area(self):
        """Union of all lanelet polygons (shapely geometry); cached."""
        import shapely

        if self.num_lanelets == 0:
            return shapely.Polygon()
        return shapely.union_all(list(self.polygons))

    def index_of(self, lanelet_id: int) -> int:
        hits = np.flatnonzero(self.ids == int(lanelet_id))
        if len(hits) == 0:
            raise KeyError(lanelet_id)
        return int(hits[0])

    def validate(self) -> None:
        m = self.num_lanelets
        if self.centerlines.ndim != 3 or self.centerlines.shape[0] != m:
            raise DataError("centerlines must be (M, P, 2)", field="centerlines")
        if len(self.left_bounds) != m or len(self.right_bounds) != m:
            raise DataError("one left and one right bound per lanelet", field="left_bounds")
        for name in ("successors", "left_neighbours", "right_neighbours"):
            e = getattr(self, name)
            if e.ndim != 2 or e.shape[1] != 2:
                raise DataError("relations must be (E, 2) index pairs", field=name)
            if e.size and (e.min() < 0 or e.max() >= m):
                raise DataError("relation index out of range", field=name)

    @staticmethod
    def empty(num_points: int = 10) -> LaneGraph:
        e = np.zeros((0, 2), dtype=np.int64)
        return LaneGraph(
            ids=np.zeros(0, dtype=np.int64),
            centerlines=np.zeros((0, num_points, 2)),
            left_bounds=(),
            right_bounds=(),
            left_bound_ids=np.zeros(0, dtype=np.int64),
            right_bound_ids=np.zeros(0, dtype=np.int64),
            subtypes=np.zeros(0, dtype="<U16"),
            successors=e,
            left_neighbours=e.copy(),
            right_neighbours=e.copy(),
        )


@dataclass(frozen=True)
class Source:
    """Where a scene came from.

    Attributes:
        format: ``"interaction"``, ``"interaction-tracks"``, ``"av2"`` or ``"highway-env"``.
        file: path of the track/case/scenario file.
        map_file: path of the map file ('' if none).
        scenario: scenario name (INTERACTION ``DR_USA_Roundabout_FT``, AV2 scenario id,
            highway-env scenario id).
        case_id: case id within the file (INTERACTION ``case_id``; for track files the index of
            the cut window; 0 for AV2).
        split: ``train``, ``val``, ``test`` or ''.
    """

    format: str
    file: str = ""
    map_file: str = ""
    scenario: str = ""
    case_id: int = 0
    split: str = ""

    @property
    def scene_id(self) -> str:
        return f"{self.scenario}/{self.case_id}"


@dataclass(frozen=True, eq=False)
class Scene:
    """One case: agents, their logged trajectories, the lane graph and provenance.

    Attributes:
        agents: metadata of the A agents.
        trajectory: (A, T) logged states; steps ``[0, history_steps)`` are the history.
        lanes: the lane graph.
        tracks_to_predict: (A,) bool, agents scored by the metrics.
        interesting_agent: (A,) bool, the case's ego (INTERACTION ``interesting_agent``, AV2 focal
            track); excluded from the metrics except EgoCollisionRate.
        history_steps: number of history steps (10 for INTERACTION, 50 for AV2). The prediction
            time ("current step") is ``history_steps - 1``.
        source: provenance.
        dt: time step [s].
    """

    agents: Agents
    trajectory: Trajectory
    lanes: LaneGraph
    tracks_to_predict: np.ndarray
    interesting_agent: np.ndarray
    history_steps: int
    source: Source
    dt: float = DT

    @property
    def num_agents(self) -> int:
        return self.agents.num_agents

    @property
    def num_steps(self) -> int:
        return self.trajectory.num_steps

    @property
    def future_steps(self) -> int:
        return self.num_steps - self.history_steps

    @property
    def current_step(self) -> int:
        return self.history_steps - 1

    @property
    def scene_id(self) -> str:
        return self.source.scene_id

    def take_agents(self, idx: np.ndarray) -> Scene:
        """The same scene restricted to agents ``idx``."""
        return dataclasses.replace(
            self,
            agents=self.agents.take(idx),
            trajectory=self.trajectory.take(idx),
            tracks_to_predict=self.tracks_to_predict[idx],
            interesting_agent=self.interesting_agent[idx],
        )

    def validate(self) -> None:
        """Check shapes, dtypes and finiteness; raise :class:`DataError` naming the field."""
        self.agents.validate()
        self.trajectory.validate()
        self.lanes.validate()
        a = self.num_agents
        if self.trajectory.num_agents != a:
            raise DataError("trajectory and agents disagree on A", field="trajectory")
        for name in ("tracks_to_predict", "interesting_agent"):
            m = getattr(self, name)
            if m.shape != (a,) or m.dtype != np.bool_:
                raise DataError("must be an (A,) bool mask", field=name)
        if not 0 < self.history_steps <= self.num_steps:
            raise DataError("history_steps outside [1, T]", field="history_steps")
