"""Argoverse 2 motion-forecasting scenarios: ``scenario_<id>.parquet`` + ``log_map_archive_<id>.json``.

One AV2 scenario is 11 s at 10 Hz: 50 observed steps (history) and 60 future steps, in the city's
map frame (metres, right-handed, x east / y north, like INTERACTION). :func:`read_av2_scenario`
turns one scenario into one :class:`~thomas_env.datatypes.Scene`, keeping every step:
``history_steps = 50``, so ``scene.trajectory`` has 110 steps (50 for the test split, which has
no future).

Tracks:

* every parquet row becomes one (agent, timestep) state; steps with no row are ``valid=False``;
* the focal track (``object_category == 3``) and the scored tracks (category 2) are
  ``tracks_to_predict``; the focal track is the ``interesting_agent``;
* AV2 object types map onto the package's types (:data:`AV2_TYPES`);
* AV2 carries no box sizes: vehicles, buses, motorcycles and static objects get the nominal
  footprint of their type (:data:`thomas_env.data.sizes.NOMINAL_SIZES`, e.g. a car 4.5 m x
  1.9 m, ``size_valid=True``), so that collision checks, rewards and pictures see cars and not
  the 0.5 m default of unsized agents; pedestrians, cyclists and unknown objects stay unsized
  (``length = width = 0``, ``size_valid=False``, the metrics layer's documented rule);
  ``read_av2_scenario(..., nominal_sizes=False)`` keeps every agent unsized. Headings are
  given, so ``heading_valid=True``.

Map (``lane_segments`` of the local map archive):

* one lanelet per lane segment, in the file's order; bounds are the left/right lane boundaries
  (x, y only: z is dropped), the centerline is the mean of both bounds resampled to 10 points
  (:func:`~thomas_env.geometry.frames.centerline_from_bounds`); ``subtypes`` holds the lowercase
  lane type (``vehicle``, ``bike``, ``bus``); AV2 boundaries have no ids, so bound ids are -1;
* successors are the union of each segment's ``successors`` and its reversed ``predecessors``;
* left/right neighbours are kept only when both segments run the same way: AV2 also names the
  opposite-direction lane across a yellow line as ``left_neighbor_id``, which is not a lane-change
  neighbour in the :class:`~thomas_env.datatypes.LaneGraph` sense;
* AV2 local maps are crops of the city map around the scenario, and their segments routinely
  name predecessors, successors or neighbours that lie outside the crop. Such relations cannot
  be expressed as index pairs: they are dropped and counted in the load report's warnings.

Bad input (missing columns, nulls, NaN or inf, unknown object types, timesteps outside the
scenario or beyond :data:`AV2_MAX_STEPS`, more than :data:`AV2_MAX_ROWS` rows or
:data:`AV2_MAX_STATES` (track, step) states, duplicate (track_id, timestep) rows, a malformed
map: not a JSON object, nested too deeply, a lane segment that is not an object, bad ids or
points) raises
:class:`~thomas_env.errors.DataError` naming the file, the row and the field; parquet rows are
named by their 0-based row index in the table, map elements as ``lane_segment <id>``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from thomas_env.datatypes import Agents, LaneGraph, Scene, Source, Trajectory
from thomas_env.errors import DataError
from thomas_env.geometry.frames import centerline_from_bounds

#: AV2 observed (history) steps per scenario: 5 s at 10 Hz.
AV2_HISTORY_STEPS = 50
#: AV2 future steps per scenario (train/val): 6 s at 10 Hz.
AV2_FUTURE_STEPS = 60
#: AV2 step [ms].
AV2_STEP_MS = 100
#: Bounds that keep memory in check for hostile files (a real scenario has 110 steps, a few
#: hundred tracks and some 10^4 rows): timesteps, parquet rows, (tracks x steps) states.
AV2_MAX_STEPS = 1000
AV2_MAX_ROWS = 200_000
AV2_MAX_STATES = 10_000_000
#: Centerline points per lanelet (as the paper does).
CENTERLINE_POINTS = 10

#: AV2 ``object_type`` -> package agent type.
AV2_TYPES = {
    "vehicle": "car",
    "bus": "bus",
    "pedestrian": "pedestrian",
    "cyclist": "bicycle",
    "motorcyclist": "motorcycle",
    "riderless_bicycle": "static",
    "static": "static",
    "construction": "static",
    "background": "unknown",
    "unknown": "unknown",
}

#: AV2 ``object_category`` values.
CATEGORY_SCORED = 2
CATEGORY_FOCAL = 3

#: Columns the reader needs (the others are used when present).
REQUIRED_COLUMNS = (
    "track_id",
    "object_type",
    "object_category",
    "timestep",
    "position_x",
    "position_y",
    "heading",
    "velocity_x",
    "velocity_y",
)
_FLOAT_COLUMNS = ("position_x", "position_y", "heading", "velocity_x", "velocity_y")


@dataclass(frozen=True)
class Av2Files:
    """The two files of one scenario.

    Attributes:
        parquet: ``scenario_<id>.parquet``.
        map_json: ``log_map_archive_<id>.json``.
        scenario_id: the ``<id>`` part of the parquet name.
    """

    parquet: Path
    map_json: Path
    scenario_id: str


def is_av2_path(path: str | Path) -> bool:
    """True if ``path`` is an AV2 scenario parquet, a scenario folder, or a folder of them."""
    p = Path(path)
    if p.is_file():
        return p.suffix == ".parquet" and p.name.startswith("scenario_")
    if p.is_dir():
        return any(p.glob("scenario_*.parquet")) or any(p.glob("*/scenario_*.parquet"))
    return False


def find_av2_files(path: str | Path) -> Av2Files:
    """Locate the parquet and map files of one scenario.

    Args:
        path: a scenario folder holding ``scenario_<id>.parquet`` and
            ``log_map_archive_<id>.json``, or the parquet file itself (the map is looked up in
            the same folder).

    Raises:
        DataError: no parquet, several parquets, or no map archive beside it.
    """
    p = Path(path)
    if p.is_dir():
        found = sorted(p.glob("scenario_*.parquet"))
        if not found:
            raise DataError("no scenario_<id>.parquet in this folder", file=p, field="path")
        if len(found) > 1:
            raise DataError(
                f"{len(found)} scenario parquets in one folder; pass one of them", file=p,
                field="path",
            )
        parquet = found[0]
    elif p.is_file():
        if p.suffix != ".parquet":
            raise DataError("not an AV2 scenario parquet", file=p, field="path")
        parquet = p
    else:
        raise DataError("no such file or folder", file=p, field="path")
    scenario_id = parquet.stem.removeprefix("scenario_")
    map_json = parquet.parent / f"log_map_archive_{scenario_id}.json"
    if not map_json.is_file():
        others = sorted(parquet.parent.glob("log_map_archive_*.json"))
        if len(others) != 1:
            raise DataError(
                f"no log_map_archive_{scenario_id}.json beside the scenario", file=parquet,
                field="map",
            )
        map_json = others[0]
    return Av2Files(parquet=parquet, map_json=map_json, scenario_id=scenario_id)


def find_av2_scenarios(root: str | Path) -> list[Path]:
    """Every ``scenario_*.parquet`` under ``root`` (recursive), sorted by path."""
    r = Path(root)
    if r.is_file():
        return [r]
    return sorted(r.rglob("scenario_*.parquet"))


# --------------------------------------------------------------------------------------------
# tracks


def _column(table, name: str, file: Path):
    if name not in table.column_names:
        raise DataError(
            f"missing column {name!r} (columns: {', '.join(table.column_names)})",
            file=file, row=None, field=name,
        )
    col = table.column(name)
    if col.null_count:
        mask = col.is_null().to_numpy(zero_copy_only=False)
        raise DataError("empty (null) cell", file=file, row=int(np.flatnonzero(mask)[0]), field=name)
    return col


def _numeric(table, name: str, file: Path, dtype) -> np.ndarray:
    col = _column(table, name, file)
    try:
        arr = col.to_numpy(zero_copy_only=False).astype(dtype)
    except (TypeError, ValueError) as e:
        raise DataError(f"non-numeric column ({col.type})", file=file, field=name) from e
    if arr.dtype.kind == "f":
        bad = ~np.isfinite(arr)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise DataError(f"non-finite value {arr[i]}", file=file, row=i, field=name)
    return arr


def _strings(table, name: str, file: Path) -> np.ndarray:
    col = _column(table, name, file)
    return np.asarray(col.to_numpy(zero_copy_only=False)).astype(str)


def _read_table(parquet: Path):
    import pyarrow.parquet as pq

    try:
        # the row count from the footer first: a small, highly compressed parquet file can
        # hold millions of rows
        num_rows = pq.ParquetFile(parquet).metadata.num_rows
        if num_rows > AV2_MAX_ROWS:
            raise DataError(f"{num_rows:,} rows, more than the {AV2_MAX_ROWS:,} an AV2 scenario "
                            "may have", file=parquet, field="file")
        return pq.read_table(parquet)
    except DataError:
        raise
    except Exception as e:  # pyarrow raises ArrowInvalid / OSError for corrupt files
        raise DataError(f"cannot read parquet: {_one_line(e)}", file=parquet,
                        field="file") from None


def _read_tracks(parquet: Path, scenario_id: str):
    table = _read_table(parquet)
    n = table.num_rows
    track = _strings(table, "track_id", parquet)
    otype = _strings(table, "object_type", parquet)
    cat = _numeric(table, "object_category", parquet, np.int64)
    step = _numeric(table, "timestep", parquet, np.float64)
    vals = {c: _numeric(table, c, parquet, np.float64) for c in _FLOAT_COLUMNS}

    frac = step != np.round(step)
    if frac.any():
        i = int(np.flatnonzero(frac)[0])
        raise DataError(f"timestep {step[i]} is not an integer", file=parquet, row=i,
                        field="timestep")
    big = np.abs(step) >= AV2_MAX_STEPS
    if big.any():
        i = int(np.flatnonzero(big)[0])
        raise DataError(f"timestep {step[i]:g} outside [0, {AV2_MAX_STEPS}) (an AV2 scenario "
                        f"has {AV2_HISTORY_STEPS + AV2_FUTURE_STEPS} steps)", file=parquet, row=i,
                        field="timestep")
    step = step.astype(np.int64)
    if "num_timestamps" in table.column_names and n:
        num_ts = _numeric(table, "num_timestamps", parquet, np.float64)
        if num_ts.max() > AV2_MAX_STEPS or num_ts.min() < 0:
            i = int(np.argmax((num_ts > AV2_MAX_STEPS) | (num_ts < 0)))
            raise DataError(f"num_timestamps {num_ts[i]:g} outside [0, {AV2_MAX_STEPS}]",
                            file=parquet, row=i, field="num_timestamps")
        num_t = int(num_ts.max())
    else:
        num_t = int(step.max()) + 1 if n else AV2_HISTORY_STEPS + AV2_FUTURE_STEPS
    num_t = max(num_t, AV2_HISTORY_STEPS)
    out = (step < 0) | (step >= num_t)
    if out.any():
        i = int(np.flatnonzero(out)[0])
        raise DataError(f"timestep {step[i]} outside [0, {num_t})", file=parquet, row=i,
                        field="timestep")
    unknown = ~np.isin(otype, list(AV2_TYPES))
    if unknown.any():
        i = int(np.flatnonzero(unknown)[0])
        raise DataError(f"unknown object_type {otype[i]!r}", file=parquet, row=i,
                        field="object_type")

    # agents in order of first appearance; one row per (track, timestep)
    ids, first, agent_of = np.unique(track, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    agent_of = rank[agent_of.reshape(-1)]
    ids = ids[order]
    key = agent_of * num_t + step
    srt = np.argsort(key, kind="stable")
    dup = np.flatnonzero(key[srt][1:] == key[srt][:-1])
    if dup.size:
        i = int(srt[dup[0] + 1])
        raise DataError(
            f"duplicate row for track {track[i]} at timestep {step[i]}", file=parquet, row=i,
            field="timestep",
        )
    # per-track constant attributes
    for name, arr in (("object_type", otype), ("object_category", cat)):
        first_val = arr[first[order]][agent_of]
        diff = first_val != arr
        if diff.any():
            i = int(np.flatnonzero(diff)[0])
            raise DataError(
                f"track {track[i]} changes {name} from {first_val[i]} to {arr[i]}",
                file=parquet, row=i, field=name,
            )

    a = len(ids)
    shape = (a, num_t)
    if a * num_t > AV2_MAX_STATES:
        raise DataError(f"{a:,} tracks x {num_t} steps = {a * num_t:,} states, more than the "
                        f"{AV2_MAX_STATES:,} a scenario may have", file=parquet, field="track_id")
    grids = {}
    for c, v in vals.items():
        g = np.zeros(shape, dtype=np.float64)
        g[agent_of, step] = v
        grids[c] = g
    valid = np.zeros(shape, dtype=bool)
    valid[agent_of, step] = True

    if "start_timestamp" in table.column_names and n:
        start_ns = float(_numeric(table, "start_timestamp", parquet, np.float64)[0])
        start_ms = int(round(start_ns / 1e6))
    else:
        start_ms = 0
    timestamps = start_ms + AV2_STEP_MS * np.arange(num_t, dtype=np.int64)

    agent_type = otype[first[order]]
    agent_cat = cat[first[order]]
    focal = agent_cat == CATEGORY_FOCAL
    if "focal_track_id" in table.column_names and n:
        focal_id = _strings(table, "focal_track_id", parquet)[0]
        if focal_id in set(ids.tolist()):
            focal = focal | (ids == focal_id)
    if "scenario_id" in table.column_names and n:
        scenario_id = _strings(table, "scenario_id", parquet)[0]
    traj = Trajectory(
        x=grids["position_x"],
        y=grids["position_y"],
        yaw=grids["heading"],
        vx=grids["velocity_x"],
        vy=grids["velocity_y"],
        valid=valid,
        timestamps_ms=timestamps,
    )
    agents = Agents(
        ids=ids.astype(str),
        types=np.asarray([AV2_TYPES[t] for t in agent_type], dtype="<U18"),
        length=np.zeros(a),
        width=np.zeros(a),
        size_valid=np.zeros(a, dtype=bool),
        heading_valid=np.ones(a, dtype=bool),
    )
    ttp = focal | (agent_cat == CATEGORY_SCORED)
    return agents, traj, ttp, focal, n, scenario_id


# --------------------------------------------------------------------------------------------
# map


def _one_line(e: object, limit: int = 200) -> str:
    s = " ".join(str(e).split())
    return s if len(s) <= limit else s[: limit - 3] + "..."


def _short(v: object) -> str:
    s = str(v)
    return s if len(s) <= 40 else s[:37] + "..."


def _json_type(v: object) -> str:
    return {dict: "an object", list: "an array", str: "a string", bool: "a boolean",
            type(None): "null"}.get(type(v), "a number")


def _lane_id(value: object, file: Path, where: str, name: str) -> int:
    """A lane id (an integer in int64, or a string of one) or a DataError naming ``where``."""
    ok = isinstance(value, int) and not isinstance(value, bool)
    if isinstance(value, str) and value.strip().lstrip("+-").isdigit() and value.isascii() \
            and len(value.strip()) <= 20:
        value, ok = int(value), True
    elif isinstance(value, float) and value.is_integer():
        value, ok = int(value), True
    if not ok or not -(2**63) <= value < 2**63:
        raise DataError(f"bad lane id {_short(repr(value))} (an integer is needed)", file=file,
                        row=where, field=name)
    return int(value)


def _polyline(seg: dict, name: str, file: Path, lane_id) -> np.ndarray:
    where = f"lane_segment {lane_id}"
    pts = seg.get(name)
    if not isinstance(pts, list) or len(pts) < 2:
        raise DataError("boundary needs at least 2 points", file=file, row=where, field=name)
    try:
        xy = np.asarray([(float(p["x"]), float(p["y"])) for p in pts], dtype=np.float64)
    except (KeyError, TypeError, ValueError, OverflowError) as e:
        raise DataError(f"bad boundary point ({_one_line(e)})", file=file, row=where,
                        field=name) from None
    if not np.isfinite(xy).all():
        raise DataError("non-finite boundary point", file=file, row=where, field=name)
    return xy


def read_av2_map(path: str | Path) -> tuple[LaneGraph, dict]:
    """Read the ``lane_segments`` of a ``log_map_archive_<id>.json`` into a :class:`LaneGraph`.

    Relations to lane segments outside this local map (AV2 local maps are crops of the city map,
    and segments at the crop's edge routinely name successors, predecessors or neighbours beyond
    it) are dropped; so are left/right neighbours running the opposite way (see the module
    docstring).

    Args:
        path: the map archive JSON.

    Returns:
        ``(lanes, dropped)``: the lane graph, and counts of dropped relations
        ``{"outside_map": n, "opposite_direction": m}``.

    Raises:
        DataError: unreadable JSON, a lane segment without two-point boundaries, a bad id.
    """
    file = Path(path)
    try:
        with open(file, encoding="utf-8") as fh:
            doc = json.load(fh)
    except RecursionError:
        raise DataError("cannot read map archive: JSON nested too deeply (a map archive is an "
                        "object of lane segments a few levels deep)", file=file,
                        field="file") from None
    except (OSError, ValueError) as e:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise DataError(f"cannot read map archive: {_one_line(e)}", file=file,
                        field="file") from None
    if not isinstance(doc, dict):
        raise DataError(f"the map archive must be a JSON object, got {_json_type(doc)}",
                        file=file, field="file")
    if "lane_segments" not in doc:
        raise DataError("no lane_segments object", file=file, field="lane_segments")
    segs = doc["lane_segments"]
    if not isinstance(segs, dict):
        raise DataError(f"lane_segments must be an object (lane id -> segment), got "
                        f"{_json_type(segs)}", file=file, field="lane_segments")

    ids, lefts, rights, subtypes = [], [], [], []
    raw = []
    for key, seg in segs.items():
        if not isinstance(seg, dict):
            raise DataError(f"a lane segment must be an object, got {_json_type(seg)}",
                            file=file, row=f"lane_segment {_short(key)}", field="lane_segments")
        lane_id = _lane_id(seg.get("id", key), file, f"lane_segment {_short(key)}", "id")
        left = _polyline(seg, "left_lane_boundary", file, lane_id)
        right = _polyline(seg, "right_lane_boundary", file, lane_id)
        ids.append(lane_id)
        lefts.append(left)
        rights.append(right)
        subtypes.append(str(seg.get("lane_type") or "vehicle").lower())
        raw.append(seg)
    index = {lane_id: k for k, lane_id in enumerate(ids)}
    if len(index) != len(ids):
        raise DataError("duplicate lane segment id", file=file, field="id")

    dropped = {"outside_map": 0, "opposite_direction": 0}
    cls = np.stack([centerline_from_bounds(l_, r_, CENTERLINE_POINTS)
                    for l_, r_ in zip(lefts, rights, strict=True)]) if ids else \
        np.zeros((0, CENTERLINE_POINTS, 2))
    direction = cls[:, -1] - cls[:, 0] if ids else np.zeros((0, 2))

    def target(value, i, name):
        j = _lane_id(value, file, f"lane_segment {ids[i]}", name)
        if j not in index:
            dropped["outside_map"] += 1
            return None
        return index[j]

    succ, left_n, right_n = set(), set(), set()
    for i, seg in enumerate(raw):
        for name, reverse in (("successors", False), ("predecessors", True)):
            vals = seg.get(name) or []
            if not isinstance(vals, list):
                raise DataError("must be a list of lane ids", file=file,
                                row=f"lane_segment {ids[i]}", field=name)
            for v in vals:
                j = target(v, i, name)
                if j is not None:
                    succ.add((j, i) if reverse else (i, j))
        for name, dest in (("left_neighbor_id", left_n), ("right_neighbor_id", right_n)):
            v = seg.get(name)
            if v is None:
                continue
            j = target(v, i, name)
            if j is None:
                continue
            if float(direction[i] @ direction[j]) <= 0.0:
                dropped["opposite_direction"] += 1
                continue
            dest.add((i, j))

    def pairs(s):
        return np.asarray(sorted(s), dtype=np.int64).reshape(-1, 2)

    m = len(ids)
    lanes = LaneGraph(
        ids=np.asarray(ids, dtype=np.int64),
        centerlines=cls,
        left_bounds=tuple(lefts),
        right_bounds=tuple(rights),
        left_bound_ids=np.full(m, -1, dtype=np.int64),
        right_bound_ids=np.full(m, -1, dtype=np.int64),
        subtypes=np.asarray(subtypes, dtype="<U16"),
        successors=pairs(succ),
        left_neighbours=pairs(left_n),
        right_neighbours=pairs(right_n),
    )
    return lanes, dropped


# --------------------------------------------------------------------------------------------
# scene


def _infer_split(parquet: Path) -> str:
    for part in (parquet.parent.parent.name, parquet.parent.name):
        if part in ("train", "val", "test"):
            return part
    return ""


def read_av2_scenario(path: str | Path, *, report=None, nominal_sizes: bool = True) -> Scene:
    """Read one Argoverse 2 scenario into a :class:`Scene` with every step kept.

    Args:
        path: a scenario folder (``scenario_<id>.parquet`` + ``log_map_archive_<id>.json``) or
            the parquet file itself.
        report: optional :class:`thomas_env.data.report.LoadReport`, updated in place (files,
            scenarios, cases, agents, agents by type, rows read and loaded, lanelets, warnings
            for dropped map relations).
        nominal_sizes: give vehicles, buses, motorcycles and static objects the nominal
            footprint of their type (:data:`thomas_env.data.sizes.NOMINAL_SIZES`, as the
            real-traffic check's windows do), since AV2 carries no sizes; False keeps every
            agent unsized (``length = width = 0``, ``size_valid`` False).

    Returns:
        The scene: ``trajectory`` (A, 110) in the city map frame [m, rad, m/s] with
        ``history_steps = 50`` (the prediction time is step 49); agents in order of first
        appearance in the parquet; ``tracks_to_predict`` = focal + scored tracks;
        ``interesting_agent`` = the focal track.

    Raises:
        DataError: naming the file, the row and the field (see the module docstring).
    """
    files = find_av2_files(path)
    agents, traj, ttp, focal, rows, scenario_id = _read_tracks(files.parquet, files.scenario_id)
    if nominal_sizes:
        from thomas_env.data.sizes import with_nominal_sizes

        agents = with_nominal_sizes(agents)
    lanes, dropped = read_av2_map(files.map_json)
    scene = Scene(
        agents=agents,
        trajectory=traj,
        lanes=lanes,
        tracks_to_predict=ttp,
        interesting_agent=focal,
        history_steps=AV2_HISTORY_STEPS,
        source=Source(
            format="av2",
            file=str(files.parquet),
            map_file=str(files.map_json),
            scenario=scenario_id,
            case_id=0,
            split=_infer_split(files.parquet),
        ),
        dt=AV2_STEP_MS / 1000.0,
    )
    scene.validate()
    if report is not None:
        _update_report(report, scene, files, rows, dropped)
    return scene


def read_av2_scenarios(path: str | Path, *, report=None) -> list[Scene]:
    """Read every scenario under ``path`` (one scenario folder, or a tree of them)."""
    p = Path(path)
    if p.is_file() or any(p.glob("scenario_*.parquet")):
        return [read_av2_scenario(p, report=report)]
    parquets = find_av2_scenarios(p)
    if not parquets:
        raise DataError("no scenario_<id>.parquet under this folder", file=p, field="path")
    return [read_av2_scenario(q, report=report) for q in parquets]


def _update_report(report, scene: Scene, files: Av2Files, rows: int, dropped: dict) -> None:
    """Add one scenario's figures to a :class:`~thomas_env.data.report.LoadReport`.

    ``rows_loaded`` counts the parquet rows that became a state of the scene: every row does
    (one row is one (track, timestep) state; a bad row raises), so it equals ``rows_read`` and
    ``rows_dropped`` stays 0.
    """
    report.set_format("av2")
    report.add_file(files.parquet)
    report.add_file(files.map_json)
    if str(files.map_json) not in report.maps:
        report.maps.append(str(files.map_json))
        report.lanelets += scene.lanes.num_lanelets
    report.rows_read += rows
    report.rows_loaded += int(scene.trajectory.valid.sum())
    report.add_scenes([scene])
    if dropped["outside_map"]:
        report.warn(
            f"{files.map_json}: {dropped['outside_map']} lane relations point to lane segments "
            "outside this local map (dropped: AV2 local maps are crops of the city map)"
        )
    if dropped["opposite_direction"]:
        report.warn(
            f"{files.map_json}: {dropped['opposite_direction']} left/right neighbour relations "
            "join opposite-direction lanes (dropped: not lane-change neighbours)"
        )
