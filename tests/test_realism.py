"""Realistic traffic (``scenarios.Realism``, ``scenarios.traffic``): per-driver behaviour and
sizes, stop lines, parked cars, pedestrians and cyclists, tracker noise, determinism, the
round trip through the INTERACTION readers and ``generate --realistic``."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from scenarios.config import Realism
from thomas_env.errors import ConfigError

pytest.importorskip("highway_env")

from scenarios import highway as hw  # noqa: E402
from scenarios import traffic  # noqa: E402
from scenarios.config import get_scenario  # noqa: E402

QUIET = dataclasses.replace(Realism(), position_noise=0.0, heading_noise=0.0,
                            velocity_noise=0.0)


@pytest.fixture(scope="module")
def intersection():
    """12 realistic intersection cases, and the same without tracker noise."""
    noisy, _ = hw.generate_scenes("intersection-v0", 12, seed=3, realism=Realism())
    quiet, lanes = hw.generate_scenes("intersection-v0", 12, seed=3, realism=QUIET)
    return noisy, quiet, lanes


@pytest.mark.parametrize("field,value", [
    ("time_gap", (2.0, 1.0)), ("min_gap", (-1.0, 1.0)), ("stop_probability", 1.5),
    ("parked_occupancy", -0.1), ("pedestrian_rate", -1.0), ("position_noise", -0.1),
    ("noise_correlation", 1.0), ("max_agents", 1),
])
def test_bad_realism_is_refused(field, value):
    with pytest.raises(ConfigError, match=f"Realism.{field}"):
        Realism(**{field: value})


def test_same_seed_same_realistic_cases(intersection):
    noisy, _, _ = intersection
    again, _ = hw.generate_scenes("intersection-v0", 12, seed=3, realism=Realism())
    for a, b in zip(noisy, again, strict=True):
        assert np.array_equal(a.agents.ids, b.agents.ids)
        for f in ("x", "y", "yaw", "vx", "vy", "valid"):
            assert np.array_equal(getattr(a.trajectory, f), getattr(b.trajectory, f)), f


def test_default_traffic_is_untouched_by_realism_code():
    """Without realism every agent is a 5 m x 2 m car (the bundled data's rule)."""
    scenes, _ = hw.generate_scenes("intersection-v0", 3, seed=3)
    for s in scenes:
        assert set(s.agents.types.tolist()) == {"car"}
        assert np.all(s.agents.length == 5.0) and np.all(s.agents.width == 2.0)


def test_sizes_vary_within_the_documented_ranges(intersection):
    _, quiet, _ = intersection
    cars = np.concatenate([s.agents.length[s.agents.size_valid] for s in quiet])
    widths = np.concatenate([s.agents.width[s.agents.size_valid] for s in quiet])
    r = Realism()
    assert cars.std() > 0.2
    assert cars.min() >= r.car_length[0] - 2.5 * r.car_length[1] - 1e-9
    assert cars.max() <= r.large_length[1] + 1e-9
    assert widths.min() >= r.car_width[0] - 2.5 * r.car_width[1] - 1e-9


def test_parked_cars_stand_still_off_the_lanes(intersection):
    """Without tracker noise, parked cars do not move at all, and they lie off every lane."""
    from thomas_env.geometry import lanelet_centerlines  # noqa: F401  (public helper exists)

    _, quiet, lanes = intersection
    found = 0
    for s in quiet:
        tr = s.trajectory
        cars = s.agents.types == "car"
        full = tr.valid.all(axis=1) & cars
        still = full & (np.ptp(tr.x, axis=1) == 0.0) & (np.ptp(tr.y, axis=1) == 0.0)
        for a in np.flatnonzero(still):
            found += 1
            assert np.all(tr.vx[a] == 0.0) and np.all(tr.vy[a] == 0.0)
            d = np.hypot(lanes.centerlines[..., 0] - tr.x[a, 0],
                         lanes.centerlines[..., 1] - tr.y[a, 0]).min()
            assert d > 2.0  # beside the lane, not on it
    assert found > 0


def test_parked_cars_jitter_by_the_tracker_noise_only(intersection):
    noisy, quiet, _ = intersection
    r = Realism()
    for n, q in zip(noisy, quiet, strict=True):
        tr, tq = n.trajectory, q.trajectory
        still = tq.valid.all(axis=1) & (np.ptp(tq.x, axis=1) == 0.0) & \
            (np.ptp(tq.y, axis=1) == 0.0)
        for a in np.flatnonzero(still):
            dev = np.hypot(tr.x[a] - tq.x[a], tr.y[a] - tq.y[a])
            assert 0.0 < dev.max() < 8 * r.position_noise


def test_pedestrians_are_interaction_pedestrians_and_never_hit(intersection):
    _, quiet, _ = intersection
    seen = 0
    for s in quiet:
        ped = s.agents.types == "pedestrian/bicycle"
        if not ped.any():
            continue
        seen += int(ped.sum())
        assert all(str(i).startswith("P") for i in s.agents.ids[ped])
        assert not s.agents.size_valid[ped].any() and not s.agents.heading_valid[ped].any()
        assert not s.tracks_to_predict[ped].any()
        tr = s.trajectory
        veh = np.flatnonzero(~ped)
        for p in np.flatnonzero(ped):
            for t in np.flatnonzero(tr.valid[p]):
                v = veh[tr.valid[veh, t]]
                d = np.hypot(tr.x[v, t] - tr.x[p, t], tr.y[v, t] - tr.y[p, t])
                reach = 0.5 * np.hypot(s.agents.length[v], s.agents.width[v])
                assert np.all(d > reach), (s.source.case_id, p, t)
        speed = np.hypot(tr.vx[ped], tr.vy[ped])[tr.valid[ped]]
        assert speed.max() <= Realism().cyclist_speed[1] + 0.5
    assert seen > 0


def test_some_vehicles_stop_at_the_stop_lines():
    """With every driver stopping, vehicles stand still at the end of the inbound lanes."""
    r = dataclasses.replace(QUIET, stop_probability=1.0, parked_occupancy=0.0,
                            pedestrian_rate=0.0, cyclist_rate=0.0)
    cfg = get_scenario("intersection-v0")
    env = hw.make_env(cfg)
    export = hw.scenario_lanes(cfg, env)
    ro = hw.rollout(env, cfg, hw.episode_seed(5, 0), export, r)
    speed = np.hypot(ro.vx, ro.vy)
    # the stop lines are at (+-2, +-11) / (+-11, +-2) in the right-handed frame
    at_line = (np.abs(np.hypot(ro.x, ro.y) - np.hypot(2.0, 11.0)) < 8.0) & ro.valid
    stopped = (speed < 0.2) & at_line
    assert stopped.sum(axis=1).max() >= 5  # someone stood there for half a second or more
    env.close()


def test_tracker_noise_has_the_requested_size_and_correlation():
    r = dataclasses.replace(Realism(), position_noise=0.1, noise_correlation=0.8)
    n, f = 400, 200
    x, y, yaw, vx, vy = (np.zeros((n, f)) for _ in range(5))
    valid = np.ones((n, f), dtype=bool)
    valid[:, :5] = False
    traffic.add_tracker_noise(x, y, yaw, vx, vy, valid, r, np.random.default_rng(0))
    assert np.all(x[:, :5] == 0.0)
    assert abs(x[:, 5:].std() - 0.1) < 0.01
    rho = np.corrcoef(x[:, 5:-1].ravel(), x[:, 6:].ravel())[0, 1]
    assert abs(rho - 0.8) < 0.03
    assert abs(yaw.std() - r.heading_noise) < 0.002


def test_realistic_files_read_back_with_the_same_masks(tmp_path, intersection):
    from scenarios.files import write_cases
    from thomas_env.data.interaction import read_case_file

    noisy, _, lanes = intersection
    path = tmp_path / "intersection-v0_val.csv"
    write_cases(noisy, path, kind="val")
    back = read_case_file(path, lanes=lanes)
    for s, b in zip(noisy, back, strict=True):
        assert np.array_equal(b.agents.ids, s.agents.ids)
        assert np.array_equal(b.agents.types, s.agents.types)
        assert np.array_equal(b.agents.size_valid, s.agents.size_valid)
        assert np.array_equal(b.tracks_to_predict, s.tracks_to_predict)
        v = s.trajectory.valid
        np.testing.assert_allclose(b.trajectory.x[v], s.trajectory.x[v], atol=5e-4 + 1e-9)


def test_generate_realistic_command(tmp_path, capsys):
    from thomas_env.cli import main

    assert main(["generate", "--scenario", "roundabout-v0", "--cases", "3", "--seed", "4",
                 "--realistic", "--out", str(tmp_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["cases"] == 3
    assert main(["generate", "--realistic"]) == 2
    assert "--out" in capsys.readouterr().err
    assert main(["generate", "--realistic", "--default", "--out", str(tmp_path)]) == 2


def test_realistic_set_files_equal_single_file_runs(tmp_path):
    """``generate --realistic`` (the whole set, in worker processes) writes, per file, the bytes
    of ``generate --scenario ... --realistic`` with the set's seed."""
    from scenarios import SplitSpec
    from scenarios.files import generate_default, generate_files

    spec = SplitSpec("merge-v0", "val", 2, 24, variant=11)
    generate_default(tmp_path / "set", specs=(spec,), workers=1, realistic=True)
    generate_files("merge-v0", 2, 24, tmp_path / "one", split="val", compress=True,
                   realistic=True, variant=11)
    for rel in (spec.relpath, "maps/merge-v0-map11.osm"):
        assert (tmp_path / "set" / rel).read_bytes() == (tmp_path / "one" / rel).read_bytes()
    with pytest.raises(ConfigError, match="not bundled"):
        generate_default(None, specs=(spec,), realistic=True)
