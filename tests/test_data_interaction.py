"""INTERACTION readers/writers: known answers on the shared track file, round trips, loading."""

from __future__ import annotations

import numpy as np
import pytest

from thomas_env.data import LoadReport, load_dataset, load_scenes
from thomas_env.data.interaction import (
    read_case_file,
    read_track_files,
    write_case_file,
    yaw_from_velocity,
)
from thomas_env.data.osm import write_osm
from thomas_env.testing.synthetic import straight_lanes, synthetic_scene

# -- shared track file: 2 cars; track 1 frames 1..100 at x = frame, y = 2.5, heading 0;
# -- track 2 frames 31..100 at x = 131 - frame, y = 5.5, heading 3.1415.


def test_track_file_known_answer(interaction_tracks, interaction_map):
    from thomas_env.data.osm import read_osm

    rep = LoadReport()
    lanes = read_osm(interaction_map, report=rep)
    scenes = read_track_files(interaction_tracks, lanes=lanes, map_file=str(interaction_map),
                              report=rep)
    # 100 frames, windows of 40 every 10 frames: starts 1, 11, ..., 61
    assert [s.source.case_id for s in scenes] == list(range(7))
    assert [s.agents.ids.tolist() for s in scenes[:3]] == [["1"]] * 3  # track 2 starts at 31
    assert all(s.agents.ids.tolist() == ["1", "2"] for s in scenes[3:])
    s0, s3 = scenes[0], scenes[3]
    assert s0.num_steps == 40 and s0.history_steps == 10
    np.testing.assert_allclose(s0.trajectory.x[0], np.arange(1, 41))
    np.testing.assert_allclose(s0.trajectory.y[0], 2.5)
    np.testing.assert_array_equal(s0.trajectory.timestamps_ms, np.arange(1, 41) * 100)
    # window 3 = frames 31..70: track 2 at x = 131 - frame, moving in -x, heading 3.1415
    np.testing.assert_allclose(s3.trajectory.x[1], 131 - np.arange(31, 71))
    np.testing.assert_allclose(s3.trajectory.yaw[1], 3.1415)
    np.testing.assert_allclose(s3.agents.length, [4, 4])
    np.testing.assert_allclose(s3.agents.width, [1.8, 1.8])
    assert s3.agents.types.tolist() == ["car", "car"]
    assert s3.tracks_to_predict.tolist() == [True, True]
    assert not s3.interesting_agent.any()
    assert s3.source.format == "interaction-tracks"
    assert s3.source.scenario == "TestScenarioForScripts"
    assert s3.lanes.num_lanelets == 2
    for s in scenes:
        s.validate()
    assert rep.rows_read == 170
    assert rep.rows_loaded == 170
    assert rep.lanelets == 2
    assert rep.cases == 7 and rep.agents == 3 + 2 * 4
    assert rep.agents_by_type == {"car": 11}


@pytest.mark.parametrize(
    "stride, starts, loaded",
    [
        (30, [1, 31, 61], 170),
        # windows 1..40 (track 1 only: track 2 is not valid at frame 10) and 51..90 (both):
        # track 1 rows 1..40 + 51..90, track 2 rows 51..90
        (50, [1, 51], 80 + 40),
    ],
)
def test_track_windows_stride_and_rows_loaded(interaction_tracks, stride, starts, loaded):
    rep = LoadReport()
    scenes = read_track_files(interaction_tracks, stride=stride, report=rep)
    assert [int(s.trajectory.timestamps_ms[0]) // 100 for s in scenes] == starts
    assert rep.rows_read == 170
    assert rep.rows_loaded == loaded


def test_track_history_future_options(interaction_tracks):
    scenes = read_track_files(interaction_tracks, history=5, future=5, stride=20)
    assert all(s.num_steps == 10 and s.history_steps == 5 for s in scenes)
    # starts 1, 21, 41, 61, 81: track 2 valid at the last history frame from start 41 on
    assert [s.num_agents for s in scenes] == [1, 1, 2, 2, 2]


def test_too_short_track_file_reports_no_case(tmp_path):
    p = tmp_path / "vehicle_tracks_000.csv"
    p.write_text("track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width\n"
                 + "".join(f"1,{f},{f * 100},car,{f},0,10,0,0,4,2\n" for f in range(1, 21)))
    rep = LoadReport()
    assert read_track_files(p, report=rep) == []
    assert rep.rows_read == 20 and rep.rows_loaded == 0
    assert any("no case cut" in w for w in rep.warnings)


def _scenes(n=3, seed=0):
    out = []
    for k in range(n):
        s = synthetic_scene(num_agents=7, seed=seed + k, with_pedestrian=True)
        from dataclasses import replace

        # INTERACTION conventions: pedestrians are "pedestrian/bicycle" with P ids
        types = s.agents.types.astype("<U24")
        ids = s.agents.ids.copy().astype("<U8")
        types[2] = "pedestrian/bicycle"
        ids[2] = "P3"
        agents = replace(s.agents, types=types, ids=ids)
        src = replace(s.source, format="interaction", case_id=k + 1)
        out.append(replace(s, agents=agents, source=src))
    return out


def _round(a):
    return np.round(np.asarray(a, dtype=float), 3)


def test_case_file_round_trip(tmp_path):
    scenes = _scenes()
    lanes = scenes[0].lanes
    p = tmp_path / "Synthetic_train.csv"
    write_case_file(scenes, p, kind="train")
    text = p.read_text().splitlines()
    assert text[0] == ("case_id,track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,"
                       "length,width")
    assert text[1].startswith("1.0,1,1,100,car,")
    ped_rows = [ln for ln in text if ",P3," in ln]
    assert ped_rows and all(ln.endswith(",,,") for ln in ped_rows)  # empty psi/length/width

    rep = LoadReport()
    back = read_case_file(p, lanes=lanes, map_file="m.osm", report=rep)
    assert len(back) == len(scenes)
    assert rep.rows_read == rep.rows_loaded == sum(int(s.trajectory.valid.sum()) for s in scenes)
    for s, b in zip(scenes, back, strict=True):
        b.validate()
        assert b.source.case_id == s.source.case_id
        assert b.source.scenario == "Synthetic" and b.source.split == "train"
        assert b.source.format == "interaction" and b.source.map_file == "m.osm"
        assert b.agents.ids.tolist() == s.agents.ids.tolist()
        assert b.agents.types.tolist() == s.agents.types.tolist()
        np.testing.assert_array_equal(b.trajectory.valid, s.trajectory.valid)
        np.testing.assert_array_equal(b.trajectory.timestamps_ms, s.trajectory.timestamps_ms)
        v = s.trajectory.valid
        for name in ("x", "y", "vx", "vy"):
            np.testing.assert_array_equal(getattr(b.trajectory, name)[v],
                                          _round(getattr(s.trajectory, name))[v])
        hv = s.agents.heading_valid
        np.testing.assert_array_equal(b.trajectory.yaw[hv][v[hv]],
                                      _round(s.trajectory.yaw)[hv][v[hv]])
        # the pedestrian's yaw is estimated from the (written) velocity
        np.testing.assert_allclose(
            b.trajectory.yaw[~hv],
            yaw_from_velocity(b.trajectory.vx[~hv], b.trajectory.vy[~hv], b.trajectory.valid[~hv]),
        )
        np.testing.assert_array_equal(b.agents.size_valid, s.agents.size_valid)
        np.testing.assert_array_equal(b.agents.heading_valid, s.agents.heading_valid)
        np.testing.assert_array_equal(b.agents.length, _round(s.agents.length))
        # train files carry no masks: valid at frames 10 and 40, not a pedestrian
        ttp = v[:, 9] & v[:, 39] & (s.agents.types != "pedestrian/bicycle")
        np.testing.assert_array_equal(b.tracks_to_predict, ttp)
        assert not b.interesting_agent.any()
        assert b.lanes is lanes
    # writing what was read gives the same bytes
    q = tmp_path / "again_train.csv"
    write_case_file(back, q, kind="train")
    assert q.read_bytes() == p.read_bytes()


def test_obs_file_round_trip(tmp_path):
    scenes = _scenes(2, seed=5)
    p = tmp_path / "Synthetic_obs.csv"
    write_case_file(scenes, p, kind="obs")
    header = p.read_text().splitlines()[0]
    assert header.endswith(",track_to_predict,interesting_agent")
    back = read_case_file(p)
    for s, b in zip(scenes, back, strict=True):
        assert b.num_steps == 10 and b.history_steps == 10
        assert b.source.split == "test"
        present = s.trajectory.valid[:, :10].any(axis=1)
        assert b.agents.ids.tolist() == s.agents.ids[present].tolist()
        np.testing.assert_array_equal(b.tracks_to_predict, s.tracks_to_predict[present])
        np.testing.assert_array_equal(b.interesting_agent, s.interesting_agent[present])
        np.testing.assert_array_equal(b.trajectory.x, _round(s.trajectory.x[present, :10]))
    q = tmp_path / "again_obs.csv"
    write_case_file(back, q, kind="obs")
    assert q.read_bytes() == p.read_bytes()


def test_writer_rejects_bad_scenes(tmp_path):
    from thomas_env.errors import ConfigError, DataError

    s = _scenes(1)[0]
    with pytest.raises(ConfigError):
        write_case_file([s], tmp_path / "x.csv", kind="test")
    with pytest.raises(DataError) as e:
        write_case_file([s, s], tmp_path / "x.csv")
    assert e.value.field == "case_id"
    short = synthetic_scene(num_steps=30)
    with pytest.raises(DataError) as e:
        write_case_file([short], tmp_path / "x.csv")
    assert e.value.field == "num_steps"


def test_estimate_yaw_holds_below_min_speed():
    vx = np.array([[0.0, 0.1, 1.0, 0.0, 0.05, -1.0]])
    vy = np.array([[0.0, 0.0, 1.0, 0.0, 0.0, 0.0]])
    valid = np.ones_like(vx, dtype=bool)
    yaw = yaw_from_velocity(vx, vy, valid)
    # before the first move: the first estimate; below 0.2 m/s: the last one held
    np.testing.assert_allclose(yaw[0], [np.pi / 4] * 5 + [np.pi])
    assert np.all(yaw_from_velocity(vx * 0, vy * 0, valid) == 0)
    yaw = yaw_from_velocity(vx, vy, np.array([[True, True, True, False, True, True]]))
    assert yaw[0, 3] == 0.0


def test_vehicle_and_pedestrian_track_files(tmp_path, interaction_tracks):
    v = tmp_path / "Scn_vehicle_tracks_000.csv"
    v.write_text(interaction_tracks.read_text())
    p = tmp_path / "Scn_pedestrian_tracks_000.csv"
    p.write_text("track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy\n"
                 + "".join(f"P1,{f},{f * 100},pedestrian/bicycle,{50 + 0.1 * f:.3f},10,0.000,"
                           f"{1.0 if f < 50 else 0.0:.3f}\n" for f in range(1, 101)))
    rep = LoadReport()
    scenes = read_track_files(v, p, report=rep)
    assert rep.rows_read == 270 and rep.rows_loaded == 270
    s = scenes[0]
    assert s.agents.ids.tolist() == ["1", "P1"]
    k = 1
    assert s.agents.types[k] == "pedestrian/bicycle"
    assert not s.agents.size_valid[k] and not s.agents.heading_valid[k]
    assert s.agents.length[k] == 0 and s.agents.width[k] == 0
    assert not s.tracks_to_predict[k]  # pedestrians are not predicted in train/val cases
    # heading from velocity (0, 1): +pi/2, held after the pedestrian stops at frame 50
    last = scenes[-1]
    assert np.allclose(last.trajectory.yaw[last.agents.index_of("P1")], np.pi / 2)
    # load_dataset finds the pedestrian twin by name
    scenes2, rep2 = load_dataset(v)
    assert rep2.rows_read == 270 and len(scenes2) == len(scenes)


def _v12_root(tmp_path):
    root = tmp_path / "INTERACTION-Dataset-DR-multi-v1_2"
    for d in ("maps", "train", "val"):
        (root / d).mkdir(parents=True)
    write_osm(straight_lanes(), root / "maps" / "Synthetic.osm")
    write_case_file(_scenes(3), root / "train" / "Synthetic_train.csv", kind="train")
    write_case_file(_scenes(2, seed=7), root / "val" / "Synthetic_val.csv", kind="val")
    return root


def test_load_v12_root(tmp_path):
    root = _v12_root(tmp_path)
    train, rep = load_dataset(root, split="train")
    assert len(train) == 3 and rep.cases == 3
    assert all(s.lanes.num_lanelets == 12 for s in train)
    assert train[0].source.map_file.endswith("maps/Synthetic.osm")
    assert rep.lanelets == 12 and rep.maps == [train[0].source.map_file]
    val = load_scenes(root)  # split="val" by default
    assert len(val) == 2 and all(s.source.split == "val" for s in val)
    assert len(load_scenes(root, split="train", max_cases=2)) == 2
    # a case file alone finds ../maps/<scenario>.osm
    alone, rep = load_dataset(root / "val" / "Synthetic_val.csv")
    assert alone[0].lanes.num_lanelets == 12 and rep.maps
    # the package-level twin
    import thomas_env

    assert len(thomas_env.load_scenes(root, split="train")) == 3


def test_default_data_is_scenarios_default_data_dir(tmp_path, monkeypatch):
    import scenarios

    root = _v12_root(tmp_path)
    monkeypatch.setattr(scenarios, "default_data_dir", lambda: root, raising=False)
    scenes, rep = load_dataset(None, split="train")
    assert len(scenes) == 3 and rep.format == "interaction"


def test_map_only_and_missing_map(tmp_path):
    root = _v12_root(tmp_path)
    _, rep = load_dataset(root / "maps" / "Synthetic.osm")
    assert rep.format == "lanelet2" and rep.lanelets == 12 and rep.cases == 0
    (root / "maps" / "Synthetic.osm").unlink()
    scenes, rep = load_dataset(root, split="train")
    assert scenes[0].lanes.num_lanelets == 0
    assert any("no map" in w for w in rep.warnings)
