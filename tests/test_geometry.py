"""Randomised maps of the realistic data set (scenarios.config.Geometry, scenarios.geometry):
the rebuilt intersection equals highway-env's at its defaults, connector lanes are consistent,
variants are drawn within the documented ranges, generate and export, and are reachable from
the command line."""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest

import scenarios
from scenarios.config import Geometry, describe_geometry, map_variant, variant_name
from thomas_env.errors import ConfigError

pytest.importorskip("highway_env")

from scenarios import highway as hw  # noqa: E402
from scenarios.geometry import ConnectorLane, SkewedIntersectionEnv, setback  # noqa: E402


def _intersections():
    import gymnasium as gym

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = gym.make("intersection-v0").unwrapped
        ref.reset(seed=0)
        ours = SkewedIntersectionEnv()
        ours.reset(seed=0)
    return ref.road.network, ours.road.network


def test_default_layout_is_highway_envs_intersection():
    """Same nodes, priorities, speed limits; lanes within 5 mm (the turns are Bezier curves
    where highway-env has circular arcs)."""
    ref, ours = _intersections()
    edges = {(a, b) for a, d in ref.graph.items() for b in d}
    assert edges == {(a, b) for a, d in ours.graph.items() for b in d}
    for a, b in edges:
        la, lb = ref.graph[a][b][0], ours.graph[a][b][0]
        assert (la.priority, la.speed_limit) == (lb.priority, lb.speed_limit), (a, b)
        assert lb.length == pytest.approx(la.length, abs=0.03), (a, b)
        for s in np.linspace(0.0, la.length, 15):
            for lat in (-2.0, 0.0, 2.0):
                p, q = la.position(s, lat), lb.position(s * lb.length / la.length, lat)
                assert np.hypot(*(p - q)) < 5e-3, (a, b, s, lat)


def test_connector_lane_coordinates_round_trip():
    lane = ConnectorLane([0.0, 0.0], 0.0, [10.0, 8.0], math.radians(70.0), width=3.5)
    rng = np.random.default_rng(0)
    for s, lat in zip(rng.uniform(-3.0, lane.length + 3.0, 60), rng.uniform(-1.7, 1.7, 60),
                      strict=True):
        lon, la = lane.local_coordinates(lane.position(float(s), float(lat)))
        assert lon == pytest.approx(s, abs=0.03) and la == pytest.approx(lat, abs=0.03)
    assert lane.heading_at(0.0) == pytest.approx(0.0)
    assert lane.heading_at(lane.length) == pytest.approx(math.radians(70.0))
    h = np.array([lane.heading_at(s) for s in np.arange(0.0, lane.length, 0.1)])
    assert np.abs(np.diff(h)).max() < 0.02  # smooth: no kinks between samples
    assert np.allclose(lane.position(lane.length, 0.0), [10.0, 8.0], atol=1e-6)
    assert lane.width_at(3.0) == 3.5
    # a straight connector is a straight segment
    straight = ConnectorLane([0.0, 0.0], 0.0, [20.0, 0.0], 0.0)
    assert straight.length == pytest.approx(20.0)
    assert np.allclose(straight.position(7.0, 1.0), [7.0, 1.0])


def test_setback_clears_sharp_corners():
    assert setback(4.0, 9.0, (90, 180, 270, 360)) == 11.0  # highway-env's outer distance
    sharp = setback(4.0, 5.0, (90, 150, 270, 330))
    assert sharp > 5.0 + 2.0 and sharp >= 4.0 / math.tan(math.radians(30.0))


@pytest.mark.parametrize("sid", scenarios.config.VARIANT_SCENARIOS)
def test_variants_are_drawn_within_the_documented_ranges(sid):
    g = Geometry()
    seen = set()
    for v in range(1, 41):
        cfg = map_variant(sid, v)
        assert cfg == map_variant(sid, v)  # a pure function of (type, variant)
        assert cfg.scenario_id == variant_name(sid, v) == f"{sid}-map{v}"
        d = describe_geometry(cfg)
        seen.add(json.dumps(d, sort_keys=True))
        if sid == "intersection-v0":
            assert g.lane_width[0] <= d["lane_width"] <= g.lane_width[1]
            assert g.corner_radius[0] <= d["corner_radius"] <= g.corner_radius[1]
            a = np.array(d["leg_angles"]) - 90.0 * np.arange(1, 5)
            assert np.all(np.abs(a[[0, 2]]) <= g.leg_jitter[1] + 1e-9)
            assert np.all(np.abs(a[[1, 3]]) <= g.crossing_angle[1] + g.leg_jitter[1] + 1e-9)
        elif sid == "roundabout-v0":
            r = d["roundabout_radius"]
            assert g.roundabout_radius[0] <= r <= g.roundabout_radius[1]
            assert d["speed_limit"] == pytest.approx(math.sqrt(g.ring_lateral_acc * r), abs=0.01)
        elif sid == "highway-v0":
            assert g.highway_lanes[0] <= d["lanes_count"] <= g.highway_lanes[1]
        else:
            assert g.merge_lanes[0] <= d["lanes_count"] <= g.merge_lanes[1]
            assert g.merge_parallel[0] <= d["parallel_merge_length"] <= g.merge_parallel[1]
            assert len(cfg.spawns) == d["lanes_count"] + 1
    # every draw differs; the highway's only draw is its lane count, and all counts come up
    expected = g.highway_lanes[1] - g.highway_lanes[0] + 1 if sid == "highway-v0" else 40
    assert len(seen) == expected


@pytest.mark.parametrize("kwargs", [dict(lane_width=(0.0, 3.0)), dict(crossing_angle=(-40, 0)),
                                    dict(roundabout_radius=(20.0, 35.0)),
                                    dict(highway_lanes=(0, 3)), dict(merge_lanes=(2.0, 3)),
                                    dict(ring_lateral_acc=0.0), dict(merge_before=(90, 80))])
def test_bad_geometry_is_refused(kwargs):
    with pytest.raises(ConfigError, match="Geometry"):
        Geometry(**kwargs)


def test_variants_only_for_known_types():
    with pytest.raises(ConfigError, match="map variants exist"):
        map_variant("intersection-multi-agent-v0", 1)
    with pytest.raises(ConfigError, match="numbered from 1"):
        map_variant("roundabout-v0", 0)


def test_skewed_intersection_generates_on_its_own_map():
    """Realistic cases on a skewed map: the exported legs point where the variant says (the
    exporter flips y), every inbound lane continues three ways, and the vehicles drive on
    the map's lanes."""
    cfg = map_variant("intersection-v0", 1)
    d = describe_geometry(cfg)
    scenes, lanes = hw.generate_scenes(cfg, 4, seed=5, realism=scenarios.Realism())
    assert len(scenes) == 4 and {s.source.scenario for s in scenes} == {cfg.scenario_id}
    export = hw.scenario_lanes(cfg)
    net = hw.make_env(cfg)
    net.reset(seed=0)
    graph = net.unwrapped.road.network.graph
    for k, angle in enumerate(d["leg_angles"]):
        lane = graph[f"o{k}"][f"ir{k}"][0]
        far, near = lane.position(0.0, 0.0), lane.position(lane.length, 0.0)
        u = far - near
        assert math.degrees(math.atan2(u[1], u[0])) % 360 == pytest.approx(angle % 360, abs=1e-6)
        assert lane.width == d["lane_width"]
        assert len(graph[f"ir{k}"]) == 3
    # exported: legs at the flipped angles, width kept
    w = np.hypot(*(lanes.left_bounds[0][0] - lanes.right_bounds[0][0]))
    assert w == pytest.approx(d["lane_width"], abs=1e-3)
    assert export.lanes.num_lanelets == lanes.num_lanelets
    succ = np.bincount(lanes.successors[:, 0], minlength=lanes.num_lanelets)
    assert (succ == 3).sum() == 4  # the four inbound lanes' last pieces
    centres = lanes.centerlines.reshape(-1, 2)
    for s in scenes:
        t = s.history_steps - 1
        cars = (s.agents.types == "car") & s.trajectory.valid[:, t]
        xy = np.stack([s.trajectory.x[cars, t], s.trajectory.y[cars, t]], axis=1)
        dist = np.hypot(*(xy[:, None, :] - centres[None]).transpose(2, 0, 1)).min(axis=1)
        # moving cars on a lane, parked ones beside it: all within a lane and a parking strip
        assert dist.max() < 8.0


def test_generate_map_command(tmp_path, capsys):
    from thomas_env.cli import main

    assert main(["generate", "--scenario", "roundabout-v0", "--map", "2", "--cases", "2",
                 "--seed", "4", "--out", str(tmp_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["cases"] == 2
    assert (tmp_path / "maps" / "roundabout-v0-map2.osm").is_file()
    assert (tmp_path / "train" / "roundabout-v0-map2_train.csv").is_file()
    from thomas_env.data import load_scenes

    scenes = load_scenes(tmp_path / "train" / "roundabout-v0-map2_train.csv")
    assert len(scenes) == 2 and scenes[0].source.scenario == "roundabout-v0-map2"
    assert main(["generate", "--map", "2", "--out", str(tmp_path)]) == 2
    assert "--scenario" in capsys.readouterr().err
    assert main(["generate", "--scenario", "intersection-multi-agent-v0", "--map", "1",
                 "--out", str(tmp_path)]) == 2
    assert "map variants exist" in capsys.readouterr().err


def test_realistic_data_set_layout():
    """Per scenario type and split, the default data's case counts, spread over maps that
    differ between train and val; every file its own seed, none of the default data's."""
    real = scenarios.REALISTIC_DATA
    default = {s.seed for s in scenarios.DEFAULT_DATA}
    seeds = [s.seed for s in real]
    assert len(set(seeds)) == len(seeds) and not default & set(seeds)
    assert len({s.relpath for s in real}) == len(real)
    for d in scenarios.DEFAULT_DATA:
        mine = [s for s in real if (s.scenario, s.split) == (d.scenario, d.split)]
        assert sum(s.cases for s in mine) == d.cases
        assert all(s.variant >= 1 for s in mine)
    for sid in scenarios.DEFAULT_SCENARIOS:
        train = {s.variant for s in real if s.scenario == sid and s.split == "train"}
        val = {s.variant for s in real if s.scenario == sid and s.split == "val"}
        assert len(train) == 10 and len(val) == 3 and not train & val
