"""Predictor-driven background agents and the realism table (thomas-env simulate)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import thomas_env
from thomas_env.cli import main
from thomas_env.env import core
from thomas_env.errors import ConfigError
from thomas_env.evaluation.realism import realism
from thomas_env.testing.synthetic import synthetic_scene


def _scenes():
    return [synthetic_scene(num_agents=6, seed=i, num_steps=40) for i in range(3)]


def test_predictor_background_follows_the_plan_and_replans():
    env = thomas_env.parallel_env(scenes=_scenes(), predictor="constant-velocity-v0",
                                  controlled="none", background="predictor", replan_every=3)
    env.reset(options={"scene": 0})
    st = env.sim_state
    assert st.plan is not None and st.plan_step == st.t and st.plan.shape[1] == 30
    plans = [st.plan_step]
    while not env.episode_over:
        env.step({})
        plans.append(env.sim_state.plan_step)
    assert sorted(set(plans))[:3] == [plans[0], plans[0] + 3, plans[0] + 6]
    st = env.sim_state
    tr = env.scene.trajectory
    moved = st.valid & tr.valid
    # the agents were not replayed: positions differ from the log, but stay near it
    d = np.hypot(st.x - tr.x, st.y - tr.y)[moved]
    assert d.max() > 0.01 and np.isfinite(d).all()


def test_plan_positions_are_followed_through_the_bicycle_model():
    env = thomas_env.parallel_env(scenes=_scenes()[:1], predictor="constant-velocity-v0",
                                  controlled="none", background="predictor")
    env.reset(options={"scene": 0})
    st = env.sim_state
    plan = st.plan.copy()
    env.step({})
    new = env.sim_state
    i = np.flatnonzero(st.plan_valid & new.valid[:, new.t])
    err = np.hypot(new.x[i, new.t] - plan[i, 0, 0], new.y[i, new.t] - plan[i, 0, 1])
    assert err.max() < 0.5  # a constant-velocity plan is easy to track


def test_idm_takes_over_when_the_plan_would_collide():
    sc = _scenes()[0]
    env = thomas_env.parallel_env(scenes=[sc], predictor="constant-velocity-v0",
                                  controlled="none", background="predictor")
    env.reset(options={"scene": 0})
    st = env.sim_state
    t = st.t
    a, b = np.flatnonzero(st.valid[:, t])[:2]
    x, y = st.x.copy(), st.y.copy()
    # agent b stands just ahead of agent a, on a's planned next position
    c, s = np.cos(st.yaw[a, t]), np.sin(st.yaw[a, t])
    target = np.array([x[a, t] + 0.5 * c, y[a, t] + 0.5 * s])
    x[b, t], y[b, t] = target
    plan = np.repeat(np.stack([x[:, t], y[:, t]], -1)[:, None], 30, axis=1)
    plan[a, 0] = target
    blocked = core.State(**{**st.__dict__, "plan": plan, "x": x, "y": y})
    follow, move = core._plan_moves(blocked, np.asarray([a]))
    assert not follow[0] and move.rows.size == 0
    # with b out of the way the plan is followed
    x[b, t], y[b, t] = target + 100.0
    free = core.State(**{**st.__dict__, "plan": plan, "x": x, "y": y})
    follow, move = core._plan_moves(free, np.asarray([a]))
    assert follow[0] and move.rows.tolist() == [a]


def test_background_predictor_needs_a_predictor():
    with pytest.raises(ConfigError, match="needs a predictor"):
        thomas_env.parallel_env(scenes=_scenes(), predictor=None, background="predictor")
    with pytest.raises(ConfigError, match="replan_every"):
        thomas_env.parallel_env(scenes=_scenes(), background="predictor", replan_every=0)


def test_realism_of_the_log_is_perfect_and_idm_is_not():
    scenes = _scenes()
    log = realism(scenes, "log", progress=False)
    assert log["ADE"] == 0.0 and log["FDE"] == 0.0 and log["collision_rate"] == 0.0
    assert log["progress"] == pytest.approx(1.0)
    idm = realism(scenes, "idm", progress=False)
    assert idm["ADE"] > 0.0 and idm["cases"] == 3 and idm["agents"] == log["agents"]
    pred = realism(scenes, "predictor", "constant-velocity-v0", progress=False)
    assert pred["predictor"] == "constant-velocity-v0" and pred["replan_every"] == 5


def test_simulate_command(capsys):
    code = main(["simulate", "--background", "log", "--background", "predictor",
                 "--predictor", "constant-velocity-v0", "--max-cases", "4", "--json"])
    assert code == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert [r["background"] for r in rows] == ["log", "predictor"]
    assert main(["simulate", "--background", "predictor"]) == 2
    assert "needs at least one --predictor" in capsys.readouterr().err


def test_a_figure_no_case_defines_is_null_in_json_and_na_in_the_table(capsys):
    """Scenes whose agents do not move: progress (driven / logged distance) is defined for no
    agent. simulate --json printed NaN (not JSON) with a 'Mean of empty slice' warning."""
    import dataclasses
    import warnings

    from thomas_env.evaluation.realism import realism_markdown

    scenes = []
    for i in range(2):
        sc = synthetic_scene(num_agents=3, seed=i, late_entry=False)
        tr = sc.trajectory
        still = {k: np.repeat(getattr(tr, k)[:, :1], tr.x.shape[1], 1) for k in ("x", "y", "yaw")}
        zero = {k: np.zeros_like(getattr(tr, k)) for k in ("vx", "vy")}
        scenes.append(dataclasses.replace(sc, trajectory=dataclasses.replace(tr, **still, **zero)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        row = realism(scenes, "log", progress=False)
    assert np.isnan(row["progress"]) and row["ADE"] == 0.0
    assert "| n/a |" in realism_markdown([row])


def test_simulate_json_is_strict(capsys, monkeypatch):
    import thomas_env.evaluation.realism as realism_mod

    real = realism_mod.realism

    def no_progress(*a, **k):
        return {**real(*a, **k), "progress": float("nan")}

    monkeypatch.setattr(realism_mod, "realism", no_progress)
    assert main(["simulate", "--background", "log", "--max-cases", "2", "--json"]) == 0

    def refuse(name):
        raise AssertionError(f"{name} in the JSON")

    rows = json.loads(capsys.readouterr().out, parse_constant=refuse)["rows"]
    assert rows[0]["progress"] is None
