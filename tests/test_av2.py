"""Argoverse 2 reader: the real scenario from tests/data/av2 and small synthetic bad inputs."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from thomas_env.data.av2 import (
    AV2_TYPES,
    find_av2_files,
    is_av2_path,
    read_av2_map,
    read_av2_scenario,
    read_av2_scenarios,
)
from thomas_env.data.report import LoadReport
from thomas_env.errors import DataError

SCENARIO_ID = "0a1e6f0a-1817-4a98-b02e-db8c9327d151"


def _parquet(d: Path) -> Path:
    return d / f"scenario_{SCENARIO_ID}.parquet"


def _map(d: Path) -> Path:
    return d / f"log_map_archive_{SCENARIO_ID}.json"


def _table(d: Path) -> dict:
    import pyarrow.parquet as pq

    return pq.read_table(_parquet(d)).to_pydict()


# ---------------------------------------------------------------------------------------------
# acceptance on the real scenario


def test_real_scenario_counts(av2_scenario_dir):
    report = LoadReport()
    scene = read_av2_scenario(av2_scenario_dir, report=report)
    assert scene.num_agents == 58
    assert report.agents == 58
    assert report.rows_read == 2434
    assert report.rows_loaded == 2434
    assert report.cases == 1
    assert report.format == "av2"
    assert report.scenarios == [SCENARIO_ID]
    assert report.lanelets == 71 == scene.lanes.num_lanelets
    assert int(scene.trajectory.valid.sum()) == 2434
    assert sum(report.agents_by_type.values()) == 58


def test_history_future_split(av2_scenario_dir):
    scene = read_av2_scenario(av2_scenario_dir)
    assert scene.num_steps == 110
    assert scene.history_steps == 50
    assert scene.future_steps == 60
    assert scene.current_step == 49
    assert scene.dt == pytest.approx(0.1)
    assert np.all(np.diff(scene.trajectory.timestamps_ms) == 100)
    # the observed flag of the parquet marks exactly the history steps
    t = _table(av2_scenario_dir)
    steps = np.asarray(t["timestep"])
    obs = np.asarray(t["observed"])
    assert np.all(obs == (steps < 50))


def test_tracks_to_predict_focal_and_scored(av2_scenario_dir):
    t = _table(av2_scenario_dir)
    cat = {tid: c for tid, c in zip(t["track_id"], t["object_category"], strict=True)}
    focal = {tid for tid, c in cat.items() if c == 3}
    scored = {tid for tid, c in cat.items() if c == 2}
    assert focal == set(t["focal_track_id"])
    scene = read_av2_scenario(av2_scenario_dir)
    ids = scene.agents.ids
    assert set(ids[scene.tracks_to_predict].tolist()) == focal | scored
    assert set(ids[scene.interesting_agent].tolist()) == focal
    assert scene.interesting_agent.sum() == 1


def test_states_match_parquet_rows(av2_scenario_dir):
    t = _table(av2_scenario_dir)
    scene = read_av2_scenario(_parquet(av2_scenario_dir))  # the parquet path works too
    tr = scene.trajectory
    for k in range(0, len(t["track_id"]), 97):
        a = scene.agents.index_of(t["track_id"][k])
        s = t["timestep"][k]
        assert tr.valid[a, s]
        assert tr.x[a, s] == t["position_x"][k]
        assert tr.y[a, s] == t["position_y"][k]
        assert tr.yaw[a, s] == t["heading"][k]
        assert tr.vx[a, s] == t["velocity_x"][k]
        assert tr.vy[a, s] == t["velocity_y"][k]
    # invalid entries hold 0, never NaN
    assert np.all(tr.x[~tr.valid] == 0) and np.isfinite(tr.x).all()


def test_types_and_sizes(av2_scenario_dir):
    t = _table(av2_scenario_dir)
    raw = {tid: ty for tid, ty in zip(t["track_id"], t["object_type"], strict=True)}
    scene = read_av2_scenario(av2_scenario_dir)
    for tid, ty in zip(scene.agents.ids.tolist(), scene.agents.types.tolist(), strict=True):
        assert ty == AV2_TYPES[raw[tid]]
    # AV2 has no sizes: cars and static objects get their type's nominal footprint (as the
    # real-check windows), pedestrians and cyclists stay unsized
    from thomas_env.data.windows import NOMINAL_SIZES

    ag = scene.agents
    for ty, ln, wd, sv in zip(ag.types.tolist(), ag.length, ag.width, ag.size_valid,
                              strict=True):
        if ty in NOMINAL_SIZES:
            assert sv and (ln, wd) == NOMINAL_SIZES[ty]
        else:
            assert not sv and ln == wd == 0
    assert {"car", "static"} <= set(ag.types[ag.size_valid].tolist())
    assert not ag.size_valid.all()  # the scenario has pedestrians
    plain = read_av2_scenario(av2_scenario_dir, nominal_sizes=False).agents
    assert not plain.size_valid.any()
    assert np.all(plain.length == 0) and np.all(plain.width == 0)
    assert scene.agents.heading_valid.all()
    assert AV2_TYPES["vehicle"] == "car" and AV2_TYPES["cyclist"] == "bicycle"
    assert AV2_TYPES["motorcyclist"] == "motorcycle" and AV2_TYPES["bus"] == "bus"


def test_map_relations_against_json(av2_scenario_dir):
    doc = json.loads(_map(av2_scenario_dir).read_text())
    segs = doc["lane_segments"]
    ids = [int(v["id"]) for v in segs.values()]
    present = set(ids)
    # oracle: successor pairs by id, from both successors and predecessors lists
    want = set()
    outside = 0
    for v in segs.values():
        for j in v["successors"]:
            if j in present:
                want.add((v["id"], j))
            else:
                outside += 1
        for j in v["predecessors"]:
            if j in present:
                want.add((j, v["id"]))
            else:
                outside += 1
        for key in ("left_neighbor_id", "right_neighbor_id"):
            if v[key] is not None and v[key] not in present:
                outside += 1
    lanes, dropped = read_av2_map(_map(av2_scenario_dir))
    got = {(int(lanes.ids[i]), int(lanes.ids[j])) for i, j in lanes.successors.tolist()}
    assert got == want
    assert dropped["outside_map"] == outside > 0
    assert lanes.ids.tolist() == ids
    lanes.validate()
    # bounds are the JSON boundaries (x, y); centerlines have 10 points between them
    first = next(iter(segs.values()))
    lb = np.asarray([(p["x"], p["y"]) for p in first["left_lane_boundary"]])
    assert np.array_equal(lanes.left_bounds[0], lb)
    assert lanes.centerlines.shape == (71, 10, 2)
    # kept neighbours run the same way; the report names the dropped relations
    d = lanes.centerlines[:, -1] - lanes.centerlines[:, 0]
    for i, j in np.concatenate([lanes.left_neighbours, lanes.right_neighbours]).tolist():
        assert d[i] @ d[j] > 0
    report = LoadReport()
    read_av2_scenario(av2_scenario_dir, report=report)
    assert any(f"{outside} lane relations" in w and "outside" in w for w in report.warnings)
    assert any("opposite-direction" in w for w in report.warnings)


def test_heading_matches_velocity(av2_scenario_dir):
    scene = read_av2_scenario(av2_scenario_dir)
    tr = scene.trajectory
    moving = tr.valid & (tr.speed > 2.0)
    diff = np.angle(np.exp(1j * (np.arctan2(tr.vy, tr.vx) - tr.yaw)))[moving]
    assert np.median(np.abs(diff)) < 0.05


def test_tree_of_scenarios_and_detection(av2_scenario_dir):
    root = av2_scenario_dir.parent
    scenes = read_av2_scenarios(root)
    assert len(scenes) == 1 and scenes[0].source.scenario == SCENARIO_ID
    assert is_av2_path(root) and is_av2_path(av2_scenario_dir)
    assert is_av2_path(_parquet(av2_scenario_dir))
    files = find_av2_files(_parquet(av2_scenario_dir))
    assert files.map_json == _map(av2_scenario_dir)


def test_split_from_folder(tmp_path, av2_scenario_dir):
    d = tmp_path / "val" / SCENARIO_ID
    shutil.copytree(av2_scenario_dir, d)
    assert read_av2_scenario(d).source.split == "val"


# ---------------------------------------------------------------------------------------------
# bad input


def _write(tmp_path: Path, table: dict, map_doc: dict | None = None) -> Path:
    import pyarrow as pa
    import pyarrow.parquet as pq

    d = tmp_path / "scn"
    d.mkdir(exist_ok=True)
    pq.write_table(pa.table(table), d / "scenario_x.parquet")
    doc = map_doc if map_doc is not None else {"lane_segments": {}}
    (d / "log_map_archive_x.json").write_text(json.dumps(doc))
    return d


def _small() -> dict:
    return {
        "track_id": ["1", "1", "2", "2"],
        "object_type": ["vehicle", "vehicle", "pedestrian", "pedestrian"],
        "object_category": [3, 3, 1, 1],
        "timestep": [0, 1, 0, 1],
        "position_x": [0.0, 1.0, 5.0, 5.1],
        "position_y": [0.0, 0.0, 2.0, 2.0],
        "heading": [0.0, 0.0, 0.0, 0.0],
        "velocity_x": [10.0, 10.0, 1.0, 1.0],
        "velocity_y": [0.0, 0.0, 0.0, 0.0],
    }


def test_small_synthetic_scenario(tmp_path):
    d = _write(tmp_path, _small())
    scene = read_av2_scenario(d)
    assert scene.num_agents == 2
    assert scene.num_steps == 50  # test-split style: history only
    assert scene.history_steps == 50
    assert scene.agents.types.tolist() == ["car", "pedestrian"]
    assert scene.tracks_to_predict.tolist() == [True, False]
    assert scene.trajectory.valid.sum() == 4


def test_missing_column(tmp_path):
    t = _small()
    del t["velocity_y"]
    d = _write(tmp_path, t)
    with pytest.raises(DataError) as e:
        read_av2_scenario(d)
    assert e.value.field == "velocity_y"
    assert e.value.file.endswith("scenario_x.parquet")


def test_nan_cell(tmp_path):
    t = _small()
    t["position_x"][2] = float("nan")
    d = _write(tmp_path, t)
    with pytest.raises(DataError) as e:
        read_av2_scenario(d)
    assert (e.value.row, e.value.field) == (2, "position_x")
    assert "scenario_x.parquet" in str(e.value)


def test_null_cell(tmp_path):
    t = _small()
    t["track_id"][3] = None
    d = _write(tmp_path, t)
    with pytest.raises(DataError) as e:
        read_av2_scenario(d)
    assert (e.value.row, e.value.field) == (3, "track_id")


def test_duplicate_track_timestep(tmp_path):
    t = _small()
    t["timestep"][1] = 0
    d = _write(tmp_path, t)
    with pytest.raises(DataError) as e:
        read_av2_scenario(d)
    assert (e.value.row, e.value.field) == (1, "timestep")
    assert "duplicate" in str(e.value)


def test_unknown_object_type(tmp_path):
    t = _small()
    t["object_type"][2] = "spaceship"
    d = _write(tmp_path, t)
    with pytest.raises(DataError) as e:
        read_av2_scenario(d)
    assert (e.value.row, e.value.field) == (2, "object_type")


def test_missing_map(tmp_path):
    d = _write(tmp_path, _small())
    (d / "log_map_archive_x.json").unlink()
    with pytest.raises(DataError) as e:
        read_av2_scenario(d)
    assert e.value.field == "map"


def _seg(i, lb, rb, **rel):
    pts = lambda ps: [{"x": float(x), "y": float(y), "z": 0.0} for x, y in ps]  # noqa: E731
    return {
        "id": i, "left_lane_boundary": pts(lb), "right_lane_boundary": pts(rb),
        "lane_type": "VEHICLE", "predecessors": rel.get("pred", []),
        "successors": rel.get("succ", []), "left_neighbor_id": rel.get("left"),
        "right_neighbor_id": rel.get("right"),
    }


def test_map_drops_outside_and_opposite_relations(tmp_path):
    segs = {
        "1": _seg(1, [(0, 4), (10, 4)], [(0, 0), (10, 0)], succ=[2, 99], left=3),
        "2": _seg(2, [(10, 4), (20, 4)], [(10, 0), (20, 0)], pred=[1, 77]),
        # opposite direction across the left bound of 1
        "3": _seg(3, [(10, 4), (0, 4)], [(10, 8), (0, 8)], left=1),
    }
    d = _write(tmp_path, _small(), {"lane_segments": segs})
    report = LoadReport()
    scene = read_av2_scenario(d, report=report)
    lanes = scene.lanes
    assert lanes.successors.tolist() == [[0, 1]]
    assert lanes.left_neighbours.shape == (0, 2)
    assert lanes.subtypes.tolist() == ["vehicle"] * 3
    np.testing.assert_allclose(lanes.centerlines[0, [0, -1]], [[0, 2], [10, 2]])
    assert any("2 lane relations" in w for w in report.warnings)
    assert any("2 left/right neighbour" in w for w in report.warnings)


def test_bad_map_boundary(tmp_path):
    segs = {"5": _seg(5, [(0, 4)], [(0, 0), (10, 0)])}
    d = _write(tmp_path, _small(), {"lane_segments": segs})
    with pytest.raises(DataError) as e:
        read_av2_scenario(d)
    assert e.value.row == "lane_segment 5"
    assert e.value.field == "left_lane_boundary"


def test_package_loader_reads_av2(av2_scenario_dir):
    from thomas_env.data import load_dataset

    scenes, report = load_dataset(av2_scenario_dir)
    assert len(scenes) == 1 and scenes[0].num_agents == 58
    assert (report.format, report.agents, report.rows_read, report.rows_loaded) == (
        "av2", 58, 2434, 2434)


def _av2_root(tmp_path: Path, src: Path, splits: dict[str, int]) -> Path:
    """An Argoverse 2 download's layout: ``<split>/<scenario folder>`` (copies of ``src``)."""
    root = tmp_path / "av2"
    for split, n in splits.items():
        for i in range(n):
            shutil.copytree(src, root / split / f"{SCENARIO_ID[:-1]}{i}")
    return root


@pytest.mark.parametrize("fmt", ["auto", "av2"])
def test_av2_root_reads_the_split_folder_only(tmp_path, av2_scenario_dir, fmt):
    """An Argoverse 2 root (train/, val/, test/ of scenario folders): ``split`` picks the
    folder, as for an INTERACTION root; the other splits are never read with it."""
    from thomas_env.data import load_scenes

    root = _av2_root(tmp_path, av2_scenario_dir, {"train": 2, "val": 1, "test": 1})
    for split, n in (("train", 2), ("val", 1), ("test", 1)):
        scenes = load_scenes(root, split=split, format=fmt)
        assert len(scenes) == n
        assert {s.source.split for s in scenes} == {split}


def test_av2_root_without_the_split_is_an_error(tmp_path, av2_scenario_dir):
    from thomas_env.data import load_scenes

    root = _av2_root(tmp_path, av2_scenario_dir, {"val": 1})
    with pytest.raises(DataError, match="without a folder for split 'train'.*it has val") as e:
        load_scenes(root, split="train")
    assert e.value.field == "split"
    (root / "train").mkdir()
    with pytest.raises(DataError, match="no .csv case files nor Argoverse 2 scenarios"):
        load_scenes(root, split="train")


def test_a_folder_of_scenario_folders_is_still_read_whole(tmp_path, av2_scenario_dir):
    from thomas_env.data import av2_scenario_files, load_scenes

    root = tmp_path / "mine"
    for i in range(2):
        shutil.copytree(av2_scenario_dir, root / f"s{i}")
    assert len(av2_scenario_files(root, "val")) == 2
    assert len(load_scenes(root, split="val")) == 2


def test_cache_tasks_of_an_av2_root_hold_the_split_only(tmp_path, av2_scenario_dir):
    """``preprocess --data ROOT --split val`` of an Argoverse 2 root caches val alone (it
    used to take every scenario below the root: train and test mixed into the cache)."""
    from predictors.common.cache import cache_sources

    root = _av2_root(tmp_path, av2_scenario_dir, {"train": 2, "val": 1})
    tasks, split = cache_sources(str(root), "val")
    files = [Path(f) for t in tasks for f in t]
    assert split is None and len(files) == 1 and files[0].parent.parent.name == "val"
    tasks, _ = cache_sources(str(root), "train")
    assert sum(len(t) for t in tasks) == 2
    with pytest.raises(DataError, match="without a folder for split 'test'"):
        cache_sources(str(root), "test")


def test_max_cases_from_av2_scenarios_reads_only_the_picked_files(tmp_path, av2_scenario_dir,
                                                                  monkeypatch):
    """``select_scenes(root, max_cases=n)`` of Argoverse 2 scenarios picks the same scenes as
    loading them all and spreading (one scene per file, in file order) but reads n files."""
    import thomas_env.data.av2 as av2_mod
    from thomas_env.data import select_scenes, spread_subset

    root = _av2_root(tmp_path, av2_scenario_dir, {"val": 7})
    every = select_scenes(root, split="val")
    reads = []
    real = av2_mod.read_av2_scenario
    monkeypatch.setattr(av2_mod, "read_av2_scenario",
                        lambda p, **kw: reads.append(p) or real(p, **kw))
    picked = select_scenes(root, split="val", max_cases=3)
    assert len(reads) == 3
    assert [s.source.file for s in picked] == [s.source.file for s in spread_subset(every, 3)]
    assert picked[1].source.file != picked[0].source.file
    np.testing.assert_array_equal(picked[2].trajectory.x, every[-1].trajectory.x)


def test_loading_progress_bar_only_when_asked(tmp_path, av2_scenario_dir, capsys):
    from thomas_env.data import load_scenes

    root = _av2_root(tmp_path, av2_scenario_dir, {"val": 2})
    load_scenes(root, split="val")
    assert "loading" not in capsys.readouterr().err
    load_scenes(root, split="val", progress=True)
    assert "scenario" in capsys.readouterr().err
