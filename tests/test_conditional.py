"""Conditional prediction: the Condition datatype, the checked call, pass-through baselines, the
ego rule, evaluate(conditional=True) and the env's conditional query."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import thomas_env
from thomas_env.datatypes import Condition, JointPrediction, Snapshot
from thomas_env.errors import EnvError, PredictorError
from thomas_env.evaluation import EvaluationConfig, RunOptions, evaluate
from thomas_env.evaluation.conditional import EGO_RADIUS, choose_ego, conditional_case
from thomas_env.predictor import checked_predict_batch, make_predictor, predictor_from_function
from thomas_env.testing.synthetic import synthetic_scene


@pytest.fixture(scope="module")
def val():
    from thomas_env.data import spread_subset

    return spread_subset(thomas_env.load_scenes(None, split="val"), 40)


def _scene():
    return synthetic_scene(num_agents=4, seed=3)


def test_condition_is_checked_naming_the_field():
    sc = _scene()
    good = Condition.from_scene(sc, 1)
    assert good.xy.shape == (30, 2) and not good.xy.flags.writeable
    snap = Snapshot.from_scene(sc, condition=good)
    assert snap.condition is good
    bad = [
        (Condition(agent=7, xy=good.xy), "condition.agent"),
        (Condition(agent=True, xy=good.xy), "condition.agent"),
        (Condition(agent=1, xy=good.xy[:10]), "condition.xy"),
        (Condition(agent=1, xy=np.full((30, 2), np.nan)), "condition.xy"),
        (Condition(agent=1, xy=good.xy, yaw=np.zeros(3)), "condition.yaw"),
    ]
    for cond, field in bad:
        with pytest.raises(PredictorError) as e:
            Snapshot.from_scene(sc, condition=cond)
        assert e.value.field == field and e.value.case == sc.scene_id


def test_condition_from_scene_needs_a_logged_future():
    sc = _scene()
    tr = sc.trajectory
    valid = tr.valid.copy()
    valid[2, -1] = False
    cut = dataclasses.replace(sc, trajectory=dataclasses.replace(tr, valid=valid))
    with pytest.raises(PredictorError, match="not logged"):
        Condition.from_scene(cut, 2)


@pytest.mark.parametrize("pid", ["constant-velocity-v0", "kinematic-ctra-v0"])
def test_baselines_pass_the_given_future_through(pid):
    sc = _scene()
    plan = Condition(agent=2, xy=np.cumsum(np.ones((30, 2)), axis=0) + 5.0)
    p = make_predictor(pid)
    free, = checked_predict_batch(p, [Snapshot.from_scene(sc)])
    cond, = checked_predict_batch(p, [Snapshot.from_scene(sc, condition=plan)])
    assert np.array_equal(cond.trajectories[:, 2], np.broadcast_to(plan.xy, (cond.num_modes, 30, 2)))
    others = [0, 1, 3]
    assert np.array_equal(cond.trajectories[:, others], free.trajectories[:, others])
    assert np.isfinite(cond.yaw[:, 2]).all()


def test_asking_a_predictor_without_support_is_a_predictor_error():
    sc = _scene()
    snap = Snapshot.from_scene(sc, condition=Condition.from_scene(sc, 0))
    stay = predictor_from_function(
        lambda s: JointPrediction(
            trajectories=np.repeat(s.current_xy[None, :, None], s.future_steps, axis=2),
            probabilities=np.ones(1)), name="stay-v0")
    with pytest.raises(PredictorError, match="does not support conditional prediction") as e:
        checked_predict_batch(stay, [snap])
    assert e.value.field == "condition" and e.value.predictor == "stay-v0"
    # a predictor that claims support but ignores the plan is caught too
    liar = predictor_from_function(stay._fn, name="liar-v0", supports_condition=True)
    with pytest.raises(PredictorError, match="off the given path") as e:
        checked_predict_batch(liar, [snap])
    assert e.value.field == "trajectories"


def test_choose_ego_prefers_the_interesting_agent_then_the_rule():
    sc = _scene()  # agent 3 is not logged for the whole case
    ia = np.zeros(sc.num_agents, bool)
    ia[2] = True
    assert choose_ego(dataclasses.replace(sc, interesting_agent=ia)) == 2
    # an interesting agent without a full future cannot be the ego: the rule decides
    ia = np.zeros(sc.num_agents, bool)
    ia[3] = True
    sc = dataclasses.replace(sc, interesting_agent=np.zeros(sc.num_agents, bool))
    assert choose_ego(dataclasses.replace(sc, interesting_agent=ia)) == choose_ego(sc)
    # no interesting agent: the scored agent with the most scored neighbours within the radius
    ego = choose_ego(sc)
    t = sc.current_step
    cand = sc.tracks_to_predict & sc.trajectory.valid[:, t:].all(1)  # scored, logged to the end
    xy = np.stack([sc.trajectory.x[:, t], sc.trajectory.y[:, t]], -1)
    d = np.hypot(*(xy[:, None] - xy[None]).transpose(2, 0, 1))
    counts = ((d <= EGO_RADIUS) & cand[None]).sum(1) - 1
    counts[~cand] = -1
    assert ego == int(np.argmax(counts))
    marked, cond = conditional_case(sc)
    assert marked.interesting_agent.sum() == 1 and marked.interesting_agent[ego]
    assert cond.agent == ego
    none = dataclasses.replace(sc, tracks_to_predict=np.zeros(sc.num_agents, bool))
    assert choose_ego(none) is None and conditional_case(none) is None


def test_evaluate_conditional_scores_the_others_and_keeps_baselines(val):
    res = evaluate(["constant-velocity-v0", "kinematic-ctra-v0", "thomas-v0"], val,
                   EvaluationConfig(conditional=True), RunOptions(progress=False))
    s = res.settings
    assert s["conditional"] is True and s["unconditional"] == ["thomas-v0"]
    assert s["cases_without_ego"] + len(res.results[0].case_ids) == len(val)
    # constant velocity passes the ego through and predicts the others as without a condition,
    # and the ego is never scored: its joint numbers equal a plain run on the marked scenes
    marked = [c[0] for c in (conditional_case(sc) for sc in val) if c is not None]
    plain = evaluate(["constant-velocity-v0"], marked, run=RunOptions(progress=False))
    for name in ("minSADE", "SMR", "SCR"):
        assert res.results[0].mean(name) == pytest.approx(plain.results[0].mean(name))
    # EgoCollisionRate is defined now that every case has an ego
    assert np.isfinite(res.results[0].mean("EgoCollisionRate"))


def _reactive():
    """Every other agent moves away from the plan's end point by 1 m: a predictor whose
    forecast of the others depends on the ego's plan."""

    def fn(s):
        xy = np.repeat(s.current_xy[None, :, None], s.future_steps, axis=2).copy()
        if s.condition is not None:
            end = s.condition.xy[-1]
            xy += 0.01 * end  # the others' forecast shifts with the plan
            xy[0, s.condition.agent] = s.condition.xy
        return JointPrediction(trajectories=xy, probabilities=np.ones(1))

    return predictor_from_function(fn, name="reactive-v0", supports_condition=True)


def test_env_conditional_query_changes_the_others_and_not_the_env():
    env = thomas_env.parallel_env(scenes=[_scene()], predictor=_reactive(), controlled="all")
    env.reset(seed=0)
    agent = env.agents[0]
    i = env._index[agent]
    st = env.sim_state
    before = {k: np.copy(getattr(st, k)) for k in ("x", "y", "yaw", "vx", "vy", "valid")}
    pred_before = env.last_prediction
    xy0 = st.xy[i]
    line = np.stack([np.arange(1, 31), np.zeros(30)], -1)
    a = env.predict_conditional(agent, xy0 + line)
    b = env.predict_conditional(agent, xy0 - line)
    others = [j for j in range(st.num_agents) if j != i]
    assert not np.allclose(a.trajectories[:, others], b.trajectories[:, others])
    assert np.allclose(a.trajectories[:, i], xy0 + line)
    assert env.sim_state is st and env.last_prediction is pred_before
    for k, v in before.items():
        assert np.array_equal(getattr(st, k), v), k
    with pytest.raises(EnvError, match="not live"):
        env.predict_conditional("nobody", xy0 + line)
    with pytest.raises(EnvError, match=r"\(30, 2\)"):
        env.predict_conditional(agent, (xy0 + line)[:5])
    with pytest.raises(EnvError, match="numbers"):
        env.predict_conditional(agent, "plan")
    plain = thomas_env.parallel_env(scenes=[_scene()], predictor="thomas-v0")
    plain.reset(seed=0)
    with pytest.raises(PredictorError, match="does not support"):
        plain.predict_conditional(plain.agents[0], np.zeros((30, 2)))


def test_closed_loop_example_picks_between_plans():
    from thomas_env.env.planning import CANDIDATES, choose_plan, run_closed_loop

    scenes = thomas_env.load_scenes(None, split="val", max_cases=1)
    env = thomas_env.parallel_env(scenes=scenes, predictor="kinematic-ctra-v0",
                                  controlled="all")
    env.reset(seed=0)
    agent = env.agents[0]
    name, plan, scores = choose_plan(env, agent)
    assert set(scores) == {n for n, _ in CANDIDATES} and plan.shape == (30, 2)
    assert scores[name] == max(scores.values())
    out = run_closed_loop(env, agent, max_steps=8)
    assert len(out["chosen"]) == 8 and set(out["chosen"]) <= set(scores)


def test_closed_loop_example_keeps_the_scene_being_played():
    """run_closed_loop restarts the scene the env plays (it used to restart the scene cycle
    at scene 0, and to return nothing for an agent of another scene)."""
    from thomas_env.env.planning import run_closed_loop
    from thomas_env.errors import EnvError

    scenes = thomas_env.load_scenes(None, split="val", max_cases=4)[::3]  # two scenes
    env = thomas_env.parallel_env(scenes=scenes, predictor="kinematic-ctra-v0",
                                  controlled="all", max_steps=4)
    env.reset(seed=0, options={"scene": 1})
    agent = env.agents[-1]
    out = run_closed_loop(env, agent)  # to the end of the 4-step episode
    assert env.scene_index == 1 and 1 <= len(out["chosen"]) <= 4
    assert out["summary"] is not None and out["summary"]["scene"] == scenes[1].scene_id
    with pytest.raises(EnvError, match="not a live controlled agent"):
        run_closed_loop(env, "no-such-agent", max_steps=3)
    env.reset(seed=0, options={"scene": 0})
    first = env.agents[0]
    env.reset(seed=0, options={"scene": 1})
    out = run_closed_loop(env, first, max_steps=2, scene=0)
    assert env.scene_index == 0 and len(out["chosen"]) == 2
