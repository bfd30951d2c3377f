"""Dynamics, expert actions by inverse dynamics, logged paths and the IDM model."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from thomas_env.env import dynamics as dyn
from thomas_env.env.config import DynamicsConfig, IDMConfig
from thomas_env.env.idm import find_leaders, idm_acceleration
from thomas_env.env.paths import build_paths, point_at, project
from thomas_env.testing.synthetic import synthetic_scene

WIDE = DynamicsConfig(max_accel=1e4, max_curvature=1e4, hold_distance=0.0, min_speed=-1e3,
                      max_speed=1e3, max_delta=1e3)
VEHICLES = ("car", "truck", "bus", "motorcycle")


def _synthetic():
    return [synthetic_scene(num_agents=12, seed=s, with_pedestrian=True) for s in range(4)]


@pytest.fixture(scope="module")
def generated():
    """highway-env generated cases (merge, roundabout, intersection), 2 of each."""
    hw = pytest.importorskip("scenarios.highway", reason="scenario generator not available")
    out = []
    for sid in ("merge-v0", "roundabout-v0", "intersection-v0"):
        out += hw.generate_scenes(sid, 2, 3)[0]
    return out


@pytest.fixture(scope="module")
def av2_scene():
    from conftest import AV2_SCENARIO, need

    av2 = pytest.importorskip("thomas_env.data.av2")
    return av2.read_av2_scenario(need(AV2_SCENARIO))


# ------------------------------------------------------------------ forward / inverse


@pytest.mark.parametrize("cfg", [DynamicsConfig(), DynamicsConfig(steering="angle"),
                                 DynamicsConfig(model="delta")], ids=["curv", "angle", "delta"])
def test_inverse_reaches_the_target_exactly_within_bounds(cfg):
    rng = np.random.default_rng(0)
    n = 500
    st = dyn.KinematicState(rng.uniform(-50, 50, n), rng.uniform(-50, 50, n),
                            rng.uniform(-np.pi, np.pi, n), rng.uniform(0.5, 20, n))
    # targets produced by in-bounds actions
    hi = dyn.physical_bounds(cfg)
    act = rng.uniform(-0.9, 0.9, (n, 2)) * hi
    nxt = dyn.step(st, act, 0.1, cfg)
    keep = np.abs(nxt.speed) * 0.1 > 2 * cfg.hold_distance
    got = dyn.inverse(st, nxt.x, nxt.y, 0.1, cfg)
    assert (np.abs(got) <= hi + 1e-9).all()
    back = dyn.step(st, got, 0.1, cfg)
    err = np.hypot(back.x - nxt.x, back.y - nxt.y)[keep]
    assert err.max() < 1e-9


def test_bicycle_step_is_the_documented_update():
    cfg = DynamicsConfig()
    st = dyn.KinematicState(np.array([1.0]), np.array([2.0]), np.array([0.3]), np.array([5.0]))
    nk = dyn.step(st, np.array([[2.0, 0.1]]), 0.1, cfg)
    v = 5.0 + 2.0 * 0.1
    yaw = 0.3 + 0.1 * v * 0.1
    assert nk.speed[0] == pytest.approx(v)
    assert nk.yaw[0] == pytest.approx(yaw)
    assert nk.x[0] == pytest.approx(1.0 + v * np.cos(yaw) * 0.1)
    assert nk.y[0] == pytest.approx(2.0 + v * np.sin(yaw) * 0.1)
    # steering angle: kappa = tan(angle) / wheelbase
    ca = DynamicsConfig(steering="angle")
    na = dyn.step(st, np.array([[2.0, 0.2]]), 0.1, ca)
    assert na.yaw[0] == pytest.approx(0.3 + np.tan(0.2) / ca.wheelbase * v * 0.1)


def test_actions_are_clipped_and_normalised():
    cfg = DynamicsConfig(normalize_actions=True)
    lo, hi = dyn.action_bounds(cfg)
    assert lo.tolist() == [-1, -1] and hi.tolist() == [1, 1]
    phys = dyn.to_physical(np.array([[2.0, -0.5]]), cfg)
    assert phys.tolist() == [[cfg.max_accel, -0.5 * cfg.max_curvature]]
    assert np.allclose(dyn.from_physical(phys, cfg), [[1.0, -0.5]])
    raw = DynamicsConfig()
    lo, hi = dyn.action_bounds(raw)
    assert hi.tolist() == pytest.approx([raw.max_accel, raw.max_curvature])
    st = dyn.KinematicState(np.zeros(1), np.zeros(1), np.zeros(1), np.array([10.0]))
    a = dyn.step(st, np.array([[100.0, 0.0]]), 0.1, raw)
    assert a.speed[0] == pytest.approx(10.0 + raw.max_accel * 0.1)


def test_initial_state_uses_the_backward_difference():
    s = synthetic_scene(num_agents=4, seed=2)
    tr = s.trajectory
    st = dyn.initial_state(tr, 5)
    d = np.hypot(tr.x[:, 5] - tr.x[:, 4], tr.y[:, 5] - tr.y[:, 4])
    assert np.allclose(np.abs(st.speed), d / s.dt)


# ------------------------------------------------------------------ log replay


@pytest.mark.parametrize("cfg", [DynamicsConfig(), DynamicsConfig(steering="angle"),
                                 DynamicsConfig(model="delta")], ids=["curv", "angle", "delta"])
def test_expert_replay_reproduces_synthetic_cases(cfg):
    for scene in _synthetic():
        r = dyn.replay_log(scene, cfg)
        assert r.error.max() < 0.1, scene.scene_id
        assert r.error.max() < 1e-6  # nothing binds on these smooth logs
        assert (np.abs(r.actions) <= dyn.physical_bounds(cfg) + 1e-9).all()
        assert np.array_equal(r.trajectory.valid, scene.trajectory.valid)


@pytest.mark.parametrize("cfg", [DynamicsConfig(), DynamicsConfig(model="delta")],
                         ids=["bicycle", "delta"])
def test_expert_replay_reproduces_generated_cases(generated, cfg):
    """Whole 40-step cases generated with highway-env (its own bicycle at 10 Hz)."""
    for scene in generated:
        assert scene.num_steps == 40
        r = dyn.replay_log(scene, cfg)
        assert r.error.max() < 0.1, (scene.scene_id, r.error.max())


def test_delta_replay_reproduces_every_av2_track_exactly(av2_scene):
    r = dyn.replay_log(av2_scene, DynamicsConfig(model="delta"))
    assert r.error.max() < 1e-6
    # the 40-step window of an INTERACTION case, starting at the prediction time
    t0 = av2_scene.current_step
    w = dyn.replay_log(av2_scene, DynamicsConfig(model="delta"), start=t0, stop=t0 + 40)
    assert w.error.max() < 1e-6


def test_bicycle_inverse_is_exact_on_real_av2_tracks(av2_scene):
    """Without bounds the bicycle's inverse reproduces every AV2 track (incl. pedestrians,
    reversing cars and jitter), so the bounded model's deviations come from its bounds only."""
    r = dyn.replay_log(av2_scene, WIDE)
    assert r.error.max() < 1e-6


def test_bounded_bicycle_on_av2(av2_scene):
    """Over the 40-step window after the prediction time, every track whose unbounded expert
    actions (same heading hold) stay within the default bounds is reproduced within 0.1 m, and
    so is every car that drives (> 5 m) through the window from its start (heading jitter
    while creeping needs more curvature than the bound, but the bounded inverse picks the
    closest reachable position)."""
    cfg = DynamicsConfig()
    t0 = av2_scene.current_step
    stop = t0 + 40
    tr = av2_scene.trajectory
    unbounded = dataclasses.replace(WIDE, hold_distance=cfg.hold_distance)
    exact = dyn.replay_log(av2_scene, unbounded, start=t0, stop=stop)
    acts = exact.actions[:, t0: stop - 1]
    feasible = (np.abs(acts) <= dyn.physical_bounds(cfg)).all((1, 2))
    bounded = dyn.replay_log(av2_scene, cfg, start=t0, stop=stop)
    err = bounded.error[:, t0:stop].max(1)
    assert feasible.sum() >= 10
    assert err[feasible].max() < 0.1
    v = tr.valid[:, t0:stop]
    path = np.array([np.hypot(np.diff(tr.x[i, t0:stop][v[i]]),
                              np.diff(tr.y[i, t0:stop][v[i]])).sum() for i in range(len(v))])
    driving = np.isin(av2_scene.agents.types, VEHICLES) & tr.valid[:, t0] & (path > 5.0)
    assert driving.sum() >= 3
    assert err[driving].max() < 0.1


# ------------------------------------------------------------------ paths


def test_paths_point_and_projection_round_trip():
    s = synthetic_scene(num_agents=6, seed=4)
    p = build_paths(s.trajectory)
    rows = np.arange(6)
    assert np.allclose(p.s_log[:, 0], 0) and (np.diff(p.s_log, axis=1) >= -1e-12).all()
    # logged positions lie on the path at their logged arc length
    t = 20
    xy, _ = point_at(p, rows, p.s_log[:, t])
    log_xy = np.stack([s.trajectory.x[:, t], s.trajectory.y[:, t]], -1)
    ok = s.trajectory.valid[:, t]
    assert np.abs(xy - log_xy)[ok].max() < 0.05
    # projecting a point shifted sideways gives back the arc length and the offset
    _, yaw = point_at(p, rows, p.s_log[:, t])
    normal = np.stack([-np.sin(yaw), np.cos(yaw)], -1)
    sp, off = project(p, rows, xy + 0.7 * normal, p.s_log[:, t] - 3.0, 30.0)
    assert np.allclose(sp, p.s_log[:, t], atol=0.05)
    assert np.allclose(off, 0.7, atol=0.02)
    # beyond the end the path continues straight
    far, _ = point_at(p, rows, p.length + 10.0)
    end, _ = point_at(p, rows, p.length)
    assert np.allclose(np.hypot(*(far - end).T), 10.0, atol=1e-6)


# ------------------------------------------------------------------ IDM


def test_idm_defaults_are_highway_envs_constants():
    # in a fresh interpreter: highway-env's intersection env rewrites IDMVehicle's class
    # constants when it builds its road (the generated-scene fixture runs it)
    import subprocess
    import sys

    code = ("from thomas_env.env.config import IDMConfig; "
            "assert IDMConfig() == IDMConfig.from_highway_env(), IDMConfig.from_highway_env()")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


def test_idm_acceleration_matches_highway_env():
    """The vectorised formula against ``IDMVehicle.acceleration`` on a straight highway-env
    road, free road and following, for several speeds and gaps."""
    from highway_env.road.lane import StraightLane
    from highway_env.road.road import Road, RoadNetwork
    from highway_env.vehicle.behavior import IDMVehicle

    net = RoadNetwork()
    net.add_lane("a", "b", StraightLane([0, 0], [1000, 0], speed_limit=None))
    road = Road(network=net, np_random=np.random.default_rng(0))
    cfg = IDMConfig.from_highway_env()  # the class constants as they are now
    cases = [(10.0, 25.0, None, 0.0), (20.0, 25.0, 30.0, 15.0), (15.0, 15.0, 12.0, 15.0),
             (5.0, 20.0, 8.0, 0.0), (25.0, 30.0, 60.0, 20.0), (0.0, 10.0, 11.0, 0.0)]
    for v, v0, gap, v_lead in cases:
        ego = IDMVehicle(road, [100.0, 0.0], heading=0.0, speed=v, target_speed=v0)
        front = None
        if gap is not None:
            front = IDMVehicle(road, [100.0 + gap, 0.0], heading=0.0, speed=v_lead)
        want = float(np.clip(ego.acceleration(ego, front), -ego.ACC_MAX, ego.ACC_MAX))
        got = idm_acceleration(np.array([v]), np.array([v0]),
                               np.array([gap if gap is not None else 1.0]),
                               np.array([v - v_lead]), np.array([gap is not None]),
                               np.array([ego.LENGTH]), np.array([ego.LENGTH]), cfg)[0]
        assert got == pytest.approx(want, rel=1e-9, abs=1e-9), (v, v0, gap, v_lead)


def test_find_leaders_picks_the_nearest_agent_ahead_in_the_corridor():
    from thomas_env.datatypes import Trajectory

    t = 5
    x = np.array([0.0, 20.0, 35.0, -10.0, 10.0])
    y = np.array([0.0, 0.3, 0.0, 0.0, 3.5])  # 1 ahead, 2 further, 3 behind, 4 other lane
    xs = x[:, None] + np.arange(t)[None] * 1.0
    tr = Trajectory(x=xs, y=np.repeat(y[:, None], t, 1), yaw=np.zeros((5, t)),
                    vx=np.full((5, t), 10.0), vy=np.zeros((5, t)), valid=np.ones((5, t), bool),
                    timestamps_ms=np.arange(t) * 100)
    p = build_paths(tr)
    xy = np.stack([xs[:, -1], y], -1)
    lead, gap = find_leaders(p, np.array([0, 3, 2]), p.s_log[[0, 3, 2], -1], np.full(3, 1.8),
                             xy, np.full(5, 1.8), np.ones(5, bool), IDMConfig())
    assert lead.tolist() == [1, 0, -1]
    assert gap[0] == pytest.approx(20.0, abs=0.5) and gap[1] == pytest.approx(10.0, abs=0.5)
    assert np.isinf(gap[2])
