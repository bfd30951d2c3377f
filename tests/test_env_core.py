"""The pure env core: reset/step semantics, log replay, IDM background, events, scoring."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from thomas_env.datatypes import Snapshot
from thomas_env.env import core
from thomas_env.env.config import EnvConfig, IDMConfig, RewardConfig
from thomas_env.errors import EnvError
from thomas_env.testing.synthetic import synthetic_scene

RNG = np.random.default_rng


def bundled():
    from thomas_env.data import load_scenes
    from thomas_env.errors import DataError

    try:
        scenes = load_scenes(None, split="val")
    except DataError as e:
        pytest.skip(f"bundled default data not available: {e}")
    return scenes[:: max(1, len(scenes) // 8)][:8]  # spread over the scenario types


@pytest.fixture(params=["synthetic", "bundled"])
def scenes(request):
    if request.param == "bundled":
        return bundled()
    return [synthetic_scene(num_agents=10, seed=s, with_pedestrian=True) for s in range(3)]


def rollout(scene, config, policy):
    st = core.reset(scene, RNG(0), config)
    states = [st]
    while not st.done:
        st = core.step(st, policy(st))
        states.append(st)
    return states


def test_reset_starts_at_the_current_step_with_the_logged_history():
    s = synthetic_scene(num_agents=6, seed=1)
    st = core.reset(s, RNG(0), EnvConfig())
    t = s.current_step
    assert st.t == st.start == t and st.end == s.num_steps - 1
    tr = s.trajectory
    assert np.array_equal(st.valid[:, : t + 1], tr.valid[:, : t + 1])
    assert not st.valid[:, t + 1:].any()
    m = tr.valid[:, : t + 1]
    assert np.array_equal(st.x[:, : t + 1][m], tr.x[:, : t + 1][m])
    assert st.controlled.all() and not st.finished.any()


def test_reset_rejects_scenes_without_valid_agents():
    s = synthetic_scene(num_agents=4, seed=0)
    empty = dataclasses.replace(
        s, trajectory=dataclasses.replace(s.trajectory, valid=np.zeros_like(s.trajectory.valid)))
    with pytest.raises(EnvError, match="no valid agents") as e:
        core.reset(empty, RNG(0), EnvConfig())
    assert e.value.scene == s.scene_id
    late = dataclasses.replace(s, trajectory=dataclasses.replace(
        s.trajectory, valid=np.arange(s.num_steps)[None].repeat(4, 0) > 20))
    with pytest.raises(EnvError, match="start step"):
        core.reset(late, RNG(0), EnvConfig())


def test_controlled_masks():
    s = synthetic_scene(num_agents=6, seed=1)
    assert not core.reset(s, RNG(0), EnvConfig(controlled="none")).controlled.any()
    ego = core.reset(s, RNG(0), EnvConfig(controlled="ego")).controlled
    assert np.array_equal(ego, s.interesting_agent)
    ids = core.reset(s, RNG(0), EnvConfig(controlled=("2", "4"))).controlled
    assert s.agents.ids[ids].tolist() == ["2", "4"]
    init = core.reset(s, RNG(0), EnvConfig(controlled="initial")).controlled
    assert np.array_equal(init, s.trajectory.valid[:, s.current_step])
    with pytest.raises(EnvError, match="not tracks") as e:
        core.reset(s, RNG(0), EnvConfig(controlled=("2", "nope")))
    assert e.value.agent == "nope"


def test_log_replay_reproduces_the_log_exactly(scenes):
    for scene in scenes:
        states = rollout(scene, EnvConfig(controlled="none"), lambda st: np.zeros((st.num_agents, 2)))
        last = states[-1]
        tr = scene.trajectory
        assert last.t == scene.num_steps - 1
        assert np.array_equal(last.valid, tr.valid)
        m = tr.valid
        for f in ("x", "y", "yaw", "vx", "vy"):
            assert np.array_equal(getattr(last, f)[m], getattr(tr, f)[m]), f


def test_expert_actions_keep_every_agent_within_01m_of_the_log(scenes):
    for scene in scenes:
        states = rollout(scene, EnvConfig(), core.expert_actions)
        tr = scene.trajectory
        for st in states:
            t = st.t
            pres = st.valid[:, t]
            assert np.array_equal(pres, tr.valid[:, t] & (~st.finished | st.valid[:, t]))
            err = np.hypot(st.x[pres, t] - tr.x[pres, t], st.y[pres, t] - tr.y[pres, t])
            assert err.max(initial=0.0) < 0.1, (scene.scene_id, t, err.max())
        assert not any(st.terminated.any() for st in states), "expert replay must not crash"


def test_agents_enter_and_leave_as_the_log_says():
    s = synthetic_scene(num_agents=6, seed=3, late_entry=True)
    tr = s.trajectory
    # agent 2 leaves after step 20
    valid = tr.valid.copy()
    valid[2, 21:] = False
    s = dataclasses.replace(s, trajectory=dataclasses.replace(tr, valid=valid))
    states = rollout(s, EnvConfig(), core.expert_actions)
    first = int(np.argmax(valid[5]))
    assert first > s.current_step
    for st in states:
        assert st.valid[5, st.t] == (st.t >= first)
        assert st.valid[2, st.t] == (st.t <= 20)
    left = states[21 - s.current_step]
    assert left.truncated[2] and left.finished[2]
    assert states[first - s.current_step].seen[5]


def test_step_is_pure():
    s = synthetic_scene(num_agents=5, seed=0)
    st = core.reset(s, RNG(0), EnvConfig())
    before = {f: getattr(st, f).copy() for f in ("x", "y", "valid", "speed", "path_s")}
    core.step(st, np.ones((5, 2)))
    for f, v in before.items():
        assert np.array_equal(getattr(st, f), v), f


def test_step_rejects_bad_actions_and_finished_episodes():
    s = synthetic_scene(num_agents=5, seed=0)
    st = core.reset(s, RNG(0), EnvConfig())
    a = np.zeros((5, 2))
    a[3, 1] = np.nan
    with pytest.raises(EnvError, match="not finite") as e:
        core.step(st, a)
    assert e.value.agent == "4" and e.value.step == st.t
    with pytest.raises(EnvError, match=r"\(5, 2\)"):
        core.step(st, np.zeros((4, 2)))
    last = rollout(s, EnvConfig(controlled="none"), lambda x: np.zeros((5, 2)))[-1]
    with pytest.raises(EnvError, match="episode is over"):
        core.step(last, np.zeros((5, 2)))


def test_snapshot_history_comes_from_the_simulation():
    s = synthetic_scene(num_agents=5, seed=0)
    st = core.reset(s, RNG(0), EnvConfig())
    a = np.zeros((5, 2))
    a[:, 0] = -5.0  # brake hard: the simulation leaves the log
    for _ in range(3):
        st = core.step(st, a)
    snap = core.snapshot(st)
    assert isinstance(snap, Snapshot) and snap.step == st.t and snap.history_steps == 10
    assert np.array_equal(snap.history.x, st.x[:, st.t - 9: st.t + 1])
    assert not np.allclose(snap.history.x[:, -1], s.trajectory.x[:, st.t])


def test_collision_terminates_and_removes_the_agent():
    s = synthetic_scene(num_agents=4, seed=5)
    tr = s.trajectory
    # put agent 1 10 m ahead of agent 0 in the same lane, standing still in the log
    t = s.current_step
    x, y = tr.x.copy(), tr.y.copy()
    x[1] = x[0, t] + 10.0
    y[1] = y[0, t]
    vx = tr.vx.copy()
    vx[1] = 0.0
    s = dataclasses.replace(s, trajectory=dataclasses.replace(tr, x=x, y=y, vx=vx,
                                                              yaw=tr.yaw * 0))
    cfg = EnvConfig(controlled=("1",), reward=RewardConfig(ignore_logged_events=False))
    st = core.reset(s, RNG(0), cfg)
    v0 = st.speed[0]
    a = np.zeros((4, 2))
    a[0, 0] = 10.0
    hit = None
    while not st.done:
        st = core.step(st, a)
        if st.collided[0]:
            hit = st
            break
    assert hit is not None and hit.terminated[0] and hit.finished[0] and v0 > 0
    nxt = core.step(hit, a)
    assert not nxt.valid[0, nxt.t]


def test_offroad_flag():
    s = synthetic_scene(num_agents=3, seed=2)
    st = core.reset(s, RNG(0), EnvConfig(controlled="all"))
    a = np.zeros((3, 2))
    a[0, 1] = 1.0  # full left turn: leaves the straight road
    off = False
    while not st.done and not off:
        st = core.step(st, a)
        off = bool(st.offroad[0])
    assert off and st.terminated[0]


def test_progress_along_the_logged_route():
    s = synthetic_scene(num_agents=4, seed=6)
    cfg = EnvConfig()
    states = rollout(s, cfg, core.expert_actions)
    st_paths = states[0].statics.paths
    for prev, st in zip(states, states[1:], strict=False):
        ok = st.valid[:, st.t] & prev.valid[:, prev.t]
        want = st_paths.s_log[ok, st.t] - st_paths.s_log[ok, prev.t]
        assert np.allclose(st.progress[ok], want, atol=1e-3)  # 1 m resampled path


def test_idm_background_brakes_for_a_stopped_controlled_agent():
    s = synthetic_scene(num_agents=2, seed=0, late_entry=False)
    tr = s.trajectory
    t = s.current_step
    # two agents in one lane: 0 ahead (controlled, will stop), 1 behind at the same speed
    x = np.stack([tr.x[0], tr.x[0] - 25.0])
    y = np.stack([tr.y[0], tr.y[0]])
    traj = dataclasses.replace(tr, x=x, y=y, yaw=np.zeros_like(x), vx=np.stack([tr.vx[0]] * 2),
                               vy=np.zeros_like(x))
    s = dataclasses.replace(s, trajectory=traj)
    brake = np.array([[-10.0, 0.0], [0.0, 0.0]])
    log = rollout(s, EnvConfig(controlled=("1",), background="log"), lambda st: brake)
    idm = rollout(s, EnvConfig(controlled=("1",), background="idm"), lambda st: brake)

    def min_gap(states):
        return min(np.hypot(st.x[0, st.t] - st.x[1, st.t], st.y[0, st.t] - st.y[1, st.t])
                   for st in states)

    # the replayed follower drives into the stopped car; the IDM follower stops behind it
    assert any(st.collided[0] for st in log)
    assert not any(st.collided[0] for st in idm) and idm[-1].t == s.num_steps - 1
    assert min_gap(idm) > 0.5 * s.agents.length.sum() + 0.5  # bumpers apart
    assert idm[-1].speed[1] < 0.5 < idm[0].speed[1]
    assert idm[1].x[1, t + 1] > idm[0].x[1, t]


def test_idm_agent_without_leader_tracks_the_log_speed():
    s = synthetic_scene(num_agents=1, seed=4, late_entry=False)
    states = rollout(s, EnvConfig(controlled="none", background="idm"),
                     lambda st: np.zeros((1, 2)))
    tr = s.trajectory
    sp = np.hypot(tr.vx[0], tr.vy[0])
    got = np.array([st.speed[0] for st in states[5:]])
    want = sp[[st.t for st in states[5:]]]
    assert np.abs(got - want).max() < 1.0


def test_idm_delta_is_drawn_from_the_seeded_generator():
    s = synthetic_scene(num_agents=5, seed=1)
    cfg = EnvConfig(idm=IDMConfig(delta_range=(3.5, 4.5)))
    a = core.reset(s, RNG(7), cfg).idm_delta
    b = core.reset(s, RNG(7), cfg).idm_delta
    assert np.array_equal(a, b) and ((a >= 3.5) & (a <= 4.5)).all() and len(set(a)) == 5


def test_online_score_at_the_current_step_equals_the_offline_metrics(scenes):
    from thomas_env.metrics import MetricConfig, build_inputs, compute_metrics
    from thomas_env.predictor import make_predictor

    pred = make_predictor("constant-velocity-v0")
    for scene in scenes:
        st = core.reset(scene, RNG(0), EnvConfig())
        assert core.scorable(st)
        p = pred.predict(core.snapshot(st))
        online = core.score_prediction(st, p)
        offline = compute_metrics(build_inputs([scene], [pred.predict(Snapshot.from_scene(scene))]),
                                  MetricConfig())
        assert set(online) == set(offline)
        for k, mv in offline.items():
            want = float(mv.value[0]) if mv.valid[0] else None
            assert online[k] == want, k


def test_no_jerk_on_an_entering_agents_first_action():
    """An agent that enters mid-episode starts with no acceleration: its first action's
    acceleration counted as jerk (only the episode's first step was spared)."""
    import thomas_env
    from thomas_env.testing.synthetic import synthetic_scene

    env = thomas_env.parallel_env(scenes=[synthetic_scene(num_agents=6, seed=0)],
                                  predictor=None,
                                  reward={"w_jerk": 1.0, "w_progress": 0.0, "w_comfort": 0.0})
    env.reset(seed=0)
    assert "6" not in env.agents  # it enters later
    got = []
    while env.agents and len(got) < 2:
        acted = "6" in env.agents
        _, r, *_ = env.step(env.expert_actions())
        if acted:
            got.append(r["6"])
    assert got[0] == 0.0  # its first action
