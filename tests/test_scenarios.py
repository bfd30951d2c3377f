"""highway-env scenario generator: registry, determinism, frames, case rules, map export,
round trip through the INTERACTION readers, and the ``generate`` command."""

from __future__ import annotations

import dataclasses
import gzip
import json
import subprocess
import sys

import numpy as np
import pytest

import scenarios
from scenarios.config import ScenarioConfig, get_scenario
from thomas_env.errors import ConfigError

pytest.importorskip("highway_env")

from scenarios import highway as hw  # noqa: E402
from scenarios.files import generate_files, write_cases  # noqa: E402

# a small, fast highway: few vehicles, short episodes
SMALL_HIGHWAY = dataclasses.replace(
    get_scenario("highway-v0"),
    env_config=(("lanes_count", 3), ("vehicles_count", 12), ("controlled_vehicles", 2),
                ("vehicles_density", 2.0)),
    episode_s=6.0,
    warmup_s=1.0,
    lane_clip=800.0,
)


def _same_scenes(a, b) -> None:
    assert len(a) == len(b)
    for s, t in zip(a, b, strict=True):
        assert np.array_equal(s.agents.ids, t.agents.ids)
        for f in ("x", "y", "yaw", "vx", "vy", "valid", "timestamps_ms"):
            assert np.array_equal(getattr(s.trajectory, f), getattr(t.trajectory, f)), f
        assert np.array_equal(s.tracks_to_predict, t.tracks_to_predict)
        assert np.array_equal(s.interesting_agent, t.interesting_agent)
        assert s.source.case_id == t.source.case_id


# ---------------------------------------------------------------------------------------------
# registry


def test_registry_lists_the_scenario_types():
    ids = scenarios.list_scenarios()
    for sid in ("highway-v0", "merge-v0", "roundabout-v0", "intersection-v0",
                "intersection-multi-agent-v0"):
        assert sid in ids
        cfg = scenarios.SCENARIOS[sid]
        assert cfg.scenario_id == sid
        assert cfg.simulation_frequency % 10 == 0
        assert cfg.env_config_dict["policy_frequency"] == 10
    assert set(scenarios.DEFAULT_SCENARIOS) <= set(ids)
    with pytest.raises(ConfigError, match="unknown scenario"):
        get_scenario("nope-v0")


def test_config_rejects_frequency_not_multiple_of_10():
    with pytest.raises(ConfigError, match="multiple of 10"):
        ScenarioConfig(scenario_id="x", env_id="highway-v0", simulation_frequency=15)


def test_scenarios_import_is_lightweight():
    code = ("import sys, scenarios; scenarios.list_scenarios(); scenarios.default_data_dir(); "
            "assert 'highway_env' not in sys.modules, 'highway_env imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_default_data_seeds_disjoint():
    seeds = [s.seed for s in scenarios.DEFAULT_DATA]
    assert len(set(seeds)) == len(seeds)
    for sid in scenarios.DEFAULT_SCENARIOS:
        splits = {s.split for s in scenarios.DEFAULT_DATA if s.scenario == sid}
        assert splits == {"train", "val"}
    # episode seeds of different run seeds never collide
    assert hw.episode_seed(11, 99_999) < hw.episode_seed(12, 0)


# ---------------------------------------------------------------------------------------------
# determinism


def test_same_seed_same_arrays():
    a, la = hw.generate_scenes("merge-v0", 12, seed=7)
    b, lb = hw.generate_scenes("merge-v0", 12, seed=7)
    _same_scenes(a, b)
    assert np.array_equal(la.centerlines, lb.centerlines)
    c, _ = hw.generate_scenes("merge-v0", 12, seed=8)
    assert not all(np.array_equal(s.trajectory.x, t.trajectory.x) for s, t in zip(a, c,
                                                                                 strict=True))


def test_determinism_survives_intersection_in_between():
    # highway-env's intersection overwrites IDMVehicle class attributes; drivers are pinned
    from highway_env.vehicle.behavior import IDMVehicle

    a, _ = hw.generate_scenes(SMALL_HIGHWAY, 6, seed=3)
    hw.generate_scenes("intersection-v0", 2, seed=1)
    assert IDMVehicle.DISTANCE_WANTED == 7  # what highway-env's intersection does
    assert hw.Driver.DISTANCE_WANTED == 10.0 and hw.Driver.COMFORT_ACC_MIN == -5.0
    b, _ = hw.generate_scenes(SMALL_HIGHWAY, 6, seed=3)
    _same_scenes(a, b)


# ---------------------------------------------------------------------------------------------
# frames: y-down highway-env -> right-handed scenes


def test_flip_against_raw_highway_env_state():
    cfg = SMALL_HIGHWAY
    env = hw.make_env(cfg)
    export = hw.scenario_lanes(cfg, env)
    seed = hw.episode_seed(5, 0)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env.reset(seed=seed)
    raw = [(v.position.copy(), float(v.heading), float(v.speed))
           for v in env.unwrapped.road.vehicles]
    ro = hw.rollout(env, cfg, seed, export)
    assert ro.valid[:, 0].sum() == len(raw)
    for k, (pos, heading, speed) in enumerate(raw):
        assert ro.x[k, 0] == pos[0]
        assert ro.y[k, 0] == -pos[1]
        assert np.isclose(ro.yaw[k, 0], -heading)
        assert np.isclose(np.hypot(ro.vx[k, 0], ro.vy[k, 0]), speed)


@pytest.mark.parametrize("sid", ["intersection-v0", "roundabout-v0"])
def test_right_handed_motion(sid):
    scenes, lanes = hw.generate_scenes(sid, 15, seed=2)
    dang, dvel = [], []
    for s in scenes:
        t = s.trajectory
        both = t.valid[:, 1:] & t.valid[:, :-1]
        dx, dy = np.diff(t.x, axis=1) / 0.1, np.diff(t.y, axis=1) / 0.1
        moving = both & (np.hypot(dx, dy) > 2.0)
        # displacement agrees with the recorded velocity (central value of the step)
        vxm = 0.5 * (t.vx[:, 1:] + t.vx[:, :-1])
        vym = 0.5 * (t.vy[:, 1:] + t.vy[:, :-1])
        dvel.append(np.hypot(dx - vxm, dy - vym)[moving])
        # heading points along the motion: a wrong flip gives errors of ~2*|heading|
        ang = np.arctan2(dy, dx) - 0.5 * (t.yaw[:, 1:] + t.yaw[:, :-1])
        dang.append(np.abs(np.angle(np.exp(1j * ang)))[moving])
    dang, dvel = np.concatenate(dang), np.concatenate(dvel)
    assert dang.size > 100
    assert np.median(dang) < np.radians(3)
    assert np.median(dvel) < 0.3
    # vehicles drive on the exported map (same frame as the trajectories)
    import shapely

    inside = np.concatenate([
        shapely.contains_xy(lanes.drivable_area, s.trajectory.x[s.trajectory.valid],
                            s.trajectory.y[s.trajectory.valid]) for s in scenes])
    assert inside.mean() > 0.99


@pytest.mark.parametrize("sid", ["merge-v0", "intersection-v0"])
def test_tracks_are_contiguous_without_jumps(sid):
    # vehicles enter and leave (entry flows, dead ends, crashes): a track never comes back and
    # never jumps (track ids are never reused for another vehicle)
    cfg = get_scenario(sid)
    env = hw.make_env(cfg)
    export = hw.scenario_lanes(cfg, env)
    for e in range(2):
        ro = hw.rollout(env, cfg, hw.episode_seed(6, e), export)
        assert ro.valid.shape[0] > len(ro.egos) + 3
        for k in range(ro.valid.shape[0]):
            f = np.flatnonzero(ro.valid[k])
            assert f.size and np.all(np.diff(f) == 1), k
            step = np.hypot(np.diff(ro.x[k, f]), np.diff(ro.y[k, f]))
            assert step.size == 0 or step.max() < 4.5, k


def test_speeds_never_negative():
    scenes, _ = hw.generate_scenes("intersection-v0", 20, seed=4)
    for s in scenes:
        t = s.trajectory
        along = t.vx * np.cos(t.yaw) + t.vy * np.sin(t.yaw)
        assert along[t.valid].min() > -1e-9


# ---------------------------------------------------------------------------------------------
# case rules


@pytest.mark.parametrize("sid", ["merge-v0", "intersection-v0"])
def test_case_rules(sid):
    cfg = get_scenario(sid)
    scenes, lanes = hw.generate_scenes(sid, 20, seed=1, split="val")
    assert len(scenes) == 20
    assert [s.source.case_id for s in scenes] == list(range(1, 21))
    for s in scenes:
        s.validate()
        t = s.trajectory
        assert s.num_steps == 40 and s.history_steps == 10
        assert np.array_equal(t.timestamps_ms, np.arange(1, 41) * 100)
        assert s.interesting_agent.sum() == 1
        ego = int(np.flatnonzero(s.interesting_agent)[0])
        assert t.valid[ego].all()
        assert t.valid.all(axis=1).sum() >= 2
        assert t.valid[:, 9].all()  # every agent is present at the last history frame
        assert np.array_equal(s.tracks_to_predict, t.valid[:, 9] & t.valid[:, -1])
        d = np.hypot(t.x[:, 9] - t.x[ego, 9], t.y[:, 9] - t.y[ego, 9])
        assert d.max() <= cfg.crop_radius
        assert s.num_agents <= cfg.max_agents
        assert set(s.agents.types.tolist()) == {"car"}
        assert np.all(s.agents.length == 5.0) and np.all(s.agents.width == 2.0)
        assert s.source.format == "highway-env" and s.source.split == "val"
        assert s.lanes is lanes


def _toy_rollout(num_frames=80, crash=-1):
    n = 4
    f = np.arange(num_frames) * 0.1
    x = np.stack([10.0 * f + 10 * k for k in range(n)])
    x[3] += 200.0  # far away
    y = np.zeros_like(x)
    valid = np.ones((n, num_frames), dtype=bool)
    valid[2, :15] = False  # enters late
    crash_frame = np.full(n, -1)
    crash_frame[1] = crash
    if crash >= 0:
        valid[1, crash:] = False
    z = np.zeros_like(x)
    return hw.Rollout(x=x, y=y, yaw=z, vx=z + 10.0, vy=z, valid=valid, length=np.full(n, 5.0),
                      width=np.full(n, 2.0), crash_frame=crash_frame, egos=(0,), seed=0)


def test_cut_cases_windows_crop_and_masks():
    cfg = dataclasses.replace(get_scenario("merge-v0"), warmup_s=0.0, stride=10,
                              crop_radius=50.0)
    from thomas_env.datatypes import LaneGraph

    cases = hw.cut_cases(_toy_rollout(), cfg, LaneGraph.empty())
    # windows start at 0, 10, ..., 40; the far vehicle is never in a case
    assert len(cases) == 5
    for c in cases:
        assert "4" not in c.agents.ids.tolist()
    first = cases[0]  # window 0..39: vehicle 3 enters at frame 15, after the history
    assert first.agents.ids.tolist() == ["1", "2"]
    second = cases[1]  # window 10..49: vehicle 3 is present at frame 19
    assert second.agents.ids.tolist() == ["1", "2", "3"]
    assert second.tracks_to_predict.tolist() == [True, True, True]
    assert second.trajectory.valid[2].tolist() == [False] * 5 + [True] * 35
    assert np.all(second.trajectory.x[~second.trajectory.valid] == 0)


def test_cut_cases_reject_crash_windows():
    cfg = dataclasses.replace(get_scenario("merge-v0"), warmup_s=0.0, stride=10)
    from thomas_env.datatypes import LaneGraph

    cases = hw.cut_cases(_toy_rollout(num_frames=120, crash=65), cfg, LaneGraph.empty())
    starts = []
    for c in cases:
        starts.append(int(round(c.trajectory.x[np.flatnonzero(c.interesting_agent)[0], 0])))
    # ego x = 10 m/s * t, so a window starting at frame k has x = k. Vehicle 2 crashes at
    # frame 65: windows where it is an agent (present at their frame 10) and crashes during
    # the window or the second after it are gone (20..50); from 60 on it is no agent.
    assert starts == [0, 10, 60, 70, 80]


def test_multi_agent_intersection_has_two_egos():
    cfg = get_scenario("intersection-multi-agent-v0")
    env = hw.make_env(cfg)
    export = hw.scenario_lanes(cfg, env)
    ro = hw.rollout(env, cfg, hw.episode_seed(1, 0), export)
    assert len(ro.egos) == 2
    cases = hw.cut_cases(ro, cfg, export.lanes)
    egos = {int(c.agents.ids[c.interesting_agent][0]) - 1 for c in cases}
    assert egos <= set(ro.egos) and len(cases) > 0


# ---------------------------------------------------------------------------------------------
# map export


@pytest.mark.parametrize("sid", list(scenarios.SCENARIOS))
def test_lane_export(sid):
    cfg = get_scenario(sid)
    ex = hw.scenario_lanes(cfg)
    g = ex.lanes
    g.validate()
    assert g.num_lanelets > 0 and len(g.successors) > 0
    assert g.centerlines.shape[1] == 10
    for i, j in g.successors.tolist():
        assert np.array_equal(g.left_bounds[i][-1], g.left_bounds[j][0])
        assert np.array_equal(g.right_bounds[i][-1], g.right_bounds[j][0])
    for i, j in g.left_neighbours.tolist():
        assert g.left_bound_ids[i] == g.right_bound_ids[j]
        assert np.array_equal(g.left_bounds[i], g.right_bounds[j])
    assert {(j, i) for i, j in g.left_neighbours.tolist()} == set(
        map(tuple, g.right_neighbours.tolist()))
    # left bounds lie to the left of the driving direction (right-handed frame)
    for lb, rb, c in zip(g.left_bounds, g.right_bounds, g.centerlines, strict=True):
        d = c[-1] - c[0]
        m = c[len(c) // 2]
        for p, sign in ((lb[len(lb) // 2], 1), (rb[len(rb) // 2], -1)):
            assert sign * (d[0] * (p[1] - m[1]) - d[1] * (p[0] - m[0])) > 0
    used = set(g.left_bound_ids.tolist()) | set(g.right_bound_ids.tolist())
    assert used == set(g.bound_types)
    assert set(g.subtypes.tolist()) == {cfg.lanelet_subtype}
    if cfg.lanelet_max_length:
        lengths = [np.hypot(*np.diff(c, axis=0).T).sum() for c in g.centerlines]
        assert max(lengths) <= cfg.lanelet_max_length + 1.0


def test_highway_lanes_neighbours():
    g = hw.scenario_lanes("highway-v0").lanes
    # 4 lanes x 50 pieces of 50 m; 3 neighbour pairs per piece
    assert g.num_lanelets == 200
    assert len(g.left_neighbours) == len(g.right_neighbours) == 150


# ---------------------------------------------------------------------------------------------
# round trip through the readers


def test_round_trip_through_interaction_readers(tmp_path):
    from thomas_env.data import load_scenes
    from thomas_env.data.interaction import read_case_file
    from thomas_env.data.osm import read_osm

    scenes, lanes = hw.generate_scenes("roundabout-v0", 10, seed=9, split="val")
    files = generate_files("roundabout-v0", 10, 9, tmp_path, split="val")
    assert [f["kind"] for f in files] == ["map", "val"]
    assert files[1]["cases"] == 10
    g = read_osm(tmp_path / "maps" / "roundabout-v0.osm")
    assert np.array_equal(g.ids, lanes.ids)
    for name in ("successors", "left_neighbours", "right_neighbours", "left_bound_ids",
                 "right_bound_ids"):
        assert np.array_equal(getattr(g, name), getattr(lanes, name)), name
    for a, b in zip(g.left_bounds + g.right_bounds, lanes.left_bounds + lanes.right_bounds,
                    strict=True):
        np.testing.assert_allclose(a, b, atol=1e-5)
    np.testing.assert_allclose(g.centerlines, lanes.centerlines, atol=1e-5)
    back = read_case_file(tmp_path / "val" / "roundabout-v0_val.csv", lanes=g)
    assert len(back) == len(scenes)
    for s, r in zip(scenes, back, strict=True):
        assert r.source.case_id == s.source.case_id
        assert np.array_equal(r.agents.ids, s.agents.ids)
        assert np.array_equal(r.agents.types, s.agents.types)
        np.testing.assert_allclose(r.agents.length, s.agents.length)
        assert np.array_equal(r.trajectory.valid, s.trajectory.valid)
        assert np.array_equal(r.trajectory.timestamps_ms, s.trajectory.timestamps_ms)
        v = s.trajectory.valid
        for f in ("x", "y", "vx", "vy"):
            np.testing.assert_allclose(getattr(r.trajectory, f)[v], getattr(s.trajectory, f)[v],
                                       atol=5e-4 + 1e-9)
        dyaw = np.angle(np.exp(1j * (r.trajectory.yaw[v] - s.trajectory.yaw[v])))
        assert np.abs(dyaw).max() <= 5e-4 + 1e-9
        # train/val files carry no masks: tracks_to_predict comes back by the same rule
        assert np.array_equal(r.tracks_to_predict, s.tracks_to_predict)
    # the package loader finds the map beside the split folder
    loaded = load_scenes(tmp_path, split="val")
    assert len(loaded) == 10
    assert loaded[0].lanes.num_lanelets == lanes.num_lanelets


# ---------------------------------------------------------------------------------------------
# files and the generate command


def test_gzip_output_is_reproducible(tmp_path):
    scenes, _ = hw.generate_scenes("merge-v0", 4, seed=1)
    a, b = tmp_path / "a" / "x_train.csv.gz", tmp_path / "b" / "x_train.csv.gz"
    write_cases(scenes, a, kind="train")
    write_cases(scenes, b, kind="train")
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes()[4:8] == b"\0\0\0\0"  # mtime 0
    plain = tmp_path / "x_train.csv"
    write_cases(scenes, plain, kind="train")
    assert gzip.decompress(a.read_bytes()) == plain.read_bytes()


def _cli(args):
    from thomas_env.cli import main

    return main(args)


def test_generate_command_twice_identical(tmp_path, capsys):
    args = ["generate", "--scenario", "merge-v0", "--cases", "6", "--seed", "4"]
    assert _cli(args + ["--out", str(tmp_path / "a"), "--json"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1
    summary = json.loads(out[0])
    assert summary["cases"] == 6 and summary["agents"] > 6
    assert _cli(args + ["--out", str(tmp_path / "b"), "--split", "val"]) == 0
    assert _cli(args + ["--out", str(tmp_path / "c")]) == 0
    for rel in ("maps/merge-v0.osm", "train/merge-v0_train.csv"):
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "c" / rel).read_bytes()
    assert (tmp_path / "b" / "val" / "merge-v0_val.csv").is_file()
    paths = {f["path"] for f in summary["files"]}
    assert str(tmp_path / "a" / "train" / "merge-v0_train.csv") in paths
    assert sum(f["bytes"] for f in summary["files"]) == summary["bytes"]


def test_generate_command_errors(tmp_path, capsys):
    assert _cli(["generate", "--scenario", "merge-v0"]) == 2
    assert _cli(["generate", "--scenario", "nope-v0", "--out", str(tmp_path)]) == 2
    assert _cli(["generate", "--scenario", "merge-v0", "--out", str(tmp_path), "--split",
                 "test"]) == 2
    err = capsys.readouterr().err
    assert "unknown scenario" in err and "split" in err
    assert not any(tmp_path.iterdir())


def test_generate_list(capsys):
    assert _cli(["generate", "--list", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["scenarios"]
    assert [r["id"] for r in rows] == scenarios.list_scenarios()


def test_generate_refuses_to_replace_a_case_file_unasked(tmp_path, capsys):
    """A second generate into the same --out replaced the case file without a word; with
    --gzip it left X.csv beside X.csv.gz, which no command could then load."""
    from thomas_env.data import load_scenes

    args = ["generate", "--scenario", "merge-v0", "--cases", "2", "--out", str(tmp_path)]
    assert _cli(args) == 0
    first = (tmp_path / "train" / "merge-v0_train.csv").read_bytes()
    assert _cli(args + ["--seed", "1", "--gzip"]) == 2
    err = capsys.readouterr().err
    assert "already holds" in err and "pass --force to replace it" in err
    assert (tmp_path / "train" / "merge-v0_train.csv").read_bytes() == first
    assert _cli(args + ["--seed", "1", "--gzip", "--force"]) == 0
    assert sorted(p.name for p in (tmp_path / "train").iterdir()) == ["merge-v0_train.csv.gz"]
    assert len(load_scenes(tmp_path, split="train")) == 2
    assert _cli(args + ["--seed", "-1", "--force"]) == 2
    assert "--seed must be >= 0, got -1" in capsys.readouterr().err


def test_generate_force_removes_nothing_when_an_option_is_refused(tmp_path, capsys):
    """--force had deleted the case file before --cases / --signals were checked: a typo
    left the folder without its data."""
    args = ["generate", "--scenario", "merge-v0", "--cases", "2", "--out", str(tmp_path)]
    assert _cli(args) == 0
    path = tmp_path / "train" / "merge-v0_train.csv"
    first = path.read_bytes()
    bad_cases = ["generate", "--scenario", "merge-v0", "--cases", "-2", "--out",
                 str(tmp_path), "--force", "--gzip"]
    assert _cli(bad_cases) == 2
    assert "cases must be >= 0, got -2" in capsys.readouterr().err
    assert _cli(args + ["--realistic", "--signals", "1.5", "--force"]) == 2
    capsys.readouterr()
    assert sorted(p.name for p in (tmp_path / "train").iterdir()) == [path.name]
    assert path.read_bytes() == first


@pytest.mark.parametrize("extra", [["--cases", "2"], ["--seed", "3"], ["--split", "val"],
                                   ["--gzip"]])
@pytest.mark.parametrize("whole", ["--default", "--realistic"])
def test_generate_whole_data_sets_refuse_one_files_options(tmp_path, capsys, whole, extra):
    """--realistic alone (and --default) ignored --cases and --seed and wrote the whole set
    (about 25 MB for --realistic)."""
    assert _cli(["generate", whole, "--out", str(tmp_path), *extra]) == 2
    err = capsys.readouterr().err
    assert f"{extra[0]} chooses one scenario's file (with --scenario)" in err
    assert not any(tmp_path.iterdir())


def test_generate_out_that_is_a_file_is_refused_before_any_work(tmp_path, capsys):
    f = tmp_path / "notadir"
    f.write_text("x")
    assert _cli(["generate", "--scenario", "merge-v0", "--cases", "2", "--out", str(f)]) == 2
    assert f"--out {f}: is a file, not a folder" in capsys.readouterr().err
