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


# ------------------------------------------------------------------ traffic signals


def test_signal_phases_alternate_with_clearance():
    lane_a, lane_b, other = ("o0", "ir0", 0), ("o1", "ir1", 0), ("il0", "o0", 0)
    s = traffic.Signals({lane_a: 0, lane_b: 1}, cycle=40.0, clearance=4.0, offset=0.0)
    def red(t, lane):
        s.time = t
        return s.red(lane)
    # phase 0: green 0..16 s, then amber/all-red to 20 s; phase 1: green 20..36 s
    assert [red(t, lane_a) for t in (0.0, 15.9, 16.0, 19.9, 20.0, 39.9, 40.0)] == [
        False, False, True, True, True, True, False]
    assert [red(t, lane_b) for t in (0.0, 19.9, 20.0, 35.9, 36.0, 40.0)] == [
        True, True, False, False, True, True]
    assert not any(red(t, other) for t in np.arange(0.0, 80.0, 0.5))  # not signalised
    # never green on both phases at once, and each is green 40 % of the cycle
    ts = np.arange(0.0, 400.0, 0.1)
    ga = np.array([not red(t, lane_a) for t in ts])
    gb = np.array([not red(t, lane_b) for t in ts])
    assert not (ga & gb).any() and abs(ga.mean() - 0.4) < 0.01 and abs(gb.mean() - 0.4) < 0.01
    s2 = traffic.Signals({lane_a: 0}, cycle=40.0, clearance=4.0, offset=10.0)
    s2.time = 6.0  # 16 s into the cycle: amber
    assert s2.red(lane_a)


def test_episode_signals_are_drawn_apart_and_off_by_default():
    cfg = get_scenario("intersection-v0")
    assert Realism().signal_probability == 0.0
    assert traffic.episode_signals(cfg, Realism(), 7) is None
    assert traffic.episode_signals(cfg, None, 7) is None
    assert traffic.episode_signals(get_scenario("roundabout-v0"),
                                   Realism(signal_probability=1.0), 7) is None  # no signals
    on = Realism(signal_probability=1.0)
    a, b = traffic.episode_signals(cfg, on, 7), traffic.episode_signals(cfg, on, 7)
    assert a == b and 40.0 <= a.cycle <= 80.0 and 0.0 <= a.offset < a.cycle
    assert set(a.groups.values()) == {0, 1} and len(a.groups) == 4
    half = [traffic.episode_signals(cfg, Realism(signal_probability=0.5), s) is not None
            for s in range(200)]
    assert 70 < sum(half) < 130
    with pytest.raises(ConfigError, match="Realism.signal_probability"):
        Realism(signal_probability=1.5)
    with pytest.raises(ConfigError, match="Realism.signal_clearance"):
        Realism(signal_cycle=(6.0, 10.0), signal_clearance=4.0)


def test_signals_hold_vehicles_at_red_and_release_them_at_green():
    """With signals in every episode, vehicles stand at the stop lines of the approaches on
    red, none stands there through its own green, and they move off after it starts."""
    r = dataclasses.replace(QUIET, signal_probability=1.0, parked_occupancy=0.0,
                            pedestrian_rate=0.0, cyclist_rate=0.0)
    cfg = get_scenario("intersection-v0")
    env = hw.make_env(cfg)
    export = hw.scenario_lanes(cfg, env)
    seed = hw.episode_seed(5, 0)
    sig = traffic.episode_signals(cfg, r, seed)
    ro = hw.rollout(env, cfg, seed, export, r)
    env.close()
    speed = np.hypot(ro.vx, ro.vy)
    # the first vehicle of a queue: its centre 1 m + half its length before the stop line
    r_c = np.hypot(ro.x, ro.y)
    at_line = (r_c > np.hypot(2.0, 11.0)) & (r_c < 18.0) & ro.valid
    stopped = (speed < 0.2) & at_line
    assert stopped.sum() >= 20
    frames = np.arange(ro.x.shape[1])
    # the approach of a stopped vehicle: the leg its position lies on (4 legs 90 degrees apart)
    ang = np.degrees(np.arctan2(ro.y, ro.x))
    held_on_green = 0
    for a, f in zip(*np.nonzero(stopped), strict=True):
        lane = next(li for li in sig.groups
                    if _on_leg(li, ang[a, f]))
        sig.time = frames[f] * 0.1
        held_on_green += not sig.red(lane) and _green_for(sig, lane, frames[f] * 0.1) > 3.0
    assert held_on_green == 0


def _green_for(sig, lane, t: float) -> float:
    """How long the approach ``lane`` has been green at time ``t`` [s] (0 on red)."""
    back = 0.0
    while back < sig.cycle:
        sig.time = t - back
        if sig.red(lane):
            return back
        back += 0.1
    return back


def _on_leg(lane, angle_deg: float) -> bool:
    """Whether a point at ``angle_deg`` around the centre lies on the inbound side of leg
    ``lane`` of highway-env's intersection (o0 south, o1 west, o2 north, o3 east, y up)."""
    k = int(lane[0][1])
    centre = {0: -90.0, 1: 180.0, 2: 90.0, 3: 0.0}[k]
    d = (angle_deg - centre + 180.0) % 360.0 - 180.0
    return abs(d) < 45.0


def test_generate_signals_option(tmp_path, capsys):
    from thomas_env.cli import main

    assert main(["generate", "--scenario", "intersection-v0", "--cases", "2", "--seed", "4",
                 "--signals", "0.5", "--out", str(tmp_path)]) == 2
    assert "--realistic" in capsys.readouterr().err
    assert main(["generate", "--scenario", "intersection-v0", "--cases", "2", "--seed", "4",
                 "--realistic", "--signals", "1.5", "--out", str(tmp_path)]) == 2
    assert "signals" in capsys.readouterr().err
    assert main(["generate", "--scenario", "intersection-v0", "--cases", "2", "--seed", "4",
                 "--realistic", "--signals", "1", "--out", str(tmp_path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["cases"] == 2


def test_an_episode_without_signals_is_the_episode_of_the_set_without_them():
    """Signals draw from their own stream: an episode they skip is bit for bit the one of
    the documented set (whose realistic data is unchanged by the option)."""
    cfg = get_scenario("intersection-v0")
    half = dataclasses.replace(QUIET, signal_probability=0.5)
    seed = next(hw.episode_seed(9, e) for e in range(50)
                if traffic.episode_signals(cfg, half, hw.episode_seed(9, e)) is None)
    env = hw.make_env(cfg)
    export = hw.scenario_lanes(cfg, env)
    a = hw.rollout(env, cfg, seed, export, half)
    b = hw.rollout(env, cfg, seed, export, QUIET)
    env.close()
    for f in ("x", "y", "yaw", "vx", "vy", "valid"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f


# ------------------------------------------------------------------ speed wander


def test_speed_wander_is_off_by_default_and_checked():
    assert Realism().speed_wander == 0.0
    assert traffic.episode_wander(Realism(), 7) is None
    assert traffic.episode_wander(None, 7) is None
    a = traffic.episode_wander(Realism(speed_wander=0.3), 7).normal(size=4)
    assert np.array_equal(a, traffic.episode_wander(Realism(speed_wander=0.3), 7).normal(size=4))
    with pytest.raises(ConfigError, match="Realism.speed_wander"):
        Realism(speed_wander=-0.1)
    with pytest.raises(ConfigError, match="Realism.speed_wander_time"):
        Realism(speed_wander_time=0.0)


def test_speed_wander_is_an_ornstein_uhlenbeck_process_within_the_limits():
    """Each driver's wander has the requested std and correlation time, and its target speed
    stays within the documented shares of its own desired speed."""
    r = dataclasses.replace(QUIET, speed_wander=0.3, speed_wander_time=3.0)
    cfg = get_scenario("highway-v0")  # no yielding: every step advances the wander
    env = hw.make_env(cfg)
    seed = hw.episode_seed(4, 0)
    u = hw._reset(env, cfg, seed, r)
    road = u.road
    road.wander_rng = traffic.episode_wander(r, seed)
    dt = 1.0 / cfg.simulation_frequency
    drivers = [v for v in road.vehicles if isinstance(v, traffic.RealisticDriver)]
    assert len(drivers) >= 10
    w = np.zeros((len(drivers), 400))
    for k in range(w.shape[1]):
        road.act()
        road.step(dt)
        for i, d in enumerate(drivers):
            w[i, k] = d._wander
            share = d.target_speed / d._base_speed
            assert traffic.WANDER_LIMITS[0] - 1e-12 <= share <= traffic.WANDER_LIMITS[1] + 1e-12
            assert share == pytest.approx(min(max(1.0 + d._wander, 0.2), 1.0))
    env.close()
    assert abs(w.std() - 0.3) < 0.05
    lag = int(round(3.0 / dt))  # one correlation time: exp(-1)
    rho = np.corrcoef(w[:, :-lag].ravel(), w[:, lag:].ravel())[0, 1]
    assert abs(rho - np.exp(-1.0)) < 0.1


def test_speed_wander_keeps_the_yield_rules():
    """The wander leaves a yielding driver's target speed (0) alone: with it, intersection
    and roundabout episodes crash no more vehicles than the same episodes without it (a
    wander that overwrote the yield crashed 4 vehicles in the three intersection episodes,
    none without)."""
    on = dataclasses.replace(QUIET, speed_wander=0.3)
    for sid in ("intersection-v0", "roundabout-v0"):
        cfg = get_scenario(sid)
        env = hw.make_env(cfg)
        export = hw.scenario_lanes(cfg, env)
        crashed = {}
        for name, r in (("off", QUIET), ("on", on)):
            crashed[name] = sum(int((hw.rollout(env, cfg, hw.episode_seed(11, e), export,
                                                r).crash_frame >= 0).sum()) for e in range(3))
        env.close()
        assert crashed["on"] <= crashed["off"] + 1, (sid, crashed)


def test_speed_wander_changes_the_traffic_and_is_reproducible():
    r = dataclasses.replace(QUIET, speed_wander=0.3)
    cfg = get_scenario("merge-v0")
    env = hw.make_env(cfg)
    export = hw.scenario_lanes(cfg, env)
    seed = hw.episode_seed(2, 0)
    a = hw.rollout(env, cfg, seed, export, r)
    b = hw.rollout(env, cfg, seed, export, r)
    c = hw.rollout(env, cfg, seed, export, QUIET)
    env.close()
    for f in ("x", "y", "vx", "vy", "valid"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    assert a.x.shape != c.x.shape or not np.array_equal(a.x, c.x)


def test_generate_speed_wander_option(tmp_path, capsys):
    from thomas_env.cli import main

    assert main(["generate", "--scenario", "merge-v0", "--cases", "2", "--seed", "4",
                 "--speed-wander", "0.3", "--out", str(tmp_path)]) == 2
    assert "--realistic" in capsys.readouterr().err
    assert main(["generate", "--scenario", "merge-v0", "--cases", "2", "--seed", "4",
                 "--realistic", "--speed-wander", "-1", "--out", str(tmp_path)]) == 2
    assert "wander" in capsys.readouterr().err
    assert main(["generate", "--scenario", "merge-v0", "--cases", "2", "--seed", "4",
                 "--realistic", "--speed-wander", "0.3", "--out", str(tmp_path),
                 "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["cases"] == 2
