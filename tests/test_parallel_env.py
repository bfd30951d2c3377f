"""PettingZoo conformance and behaviour of the parallel / AEC env."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from envkit import bundled_or_skip, synthetic  # tests/envkit.py
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test, render_test

import thomas_env
from thomas_env.datatypes import JointPrediction, Scene
from thomas_env.errors import EnvError, PredictorError
from thomas_env.predictor import Predictor, make_predictor
from thomas_env.testing import check_determinism, check_env
from thomas_env.testing.synthetic import synthetic_scene


def make(kind, **cfg):
    """The env under test: the no-argument default for the bundled data, else synthetic."""
    if kind == "bundled":
        return thomas_env.parallel_env(**cfg)
    return thomas_env.parallel_env(scenes=synthetic(), **cfg)


def make_aec(kind, **cfg):
    if kind == "bundled":
        return thomas_env.env(**cfg)
    return thomas_env.env(scenes=synthetic(), **cfg)


class CountingPredictor(Predictor):
    """Constant velocity, counting calls."""

    def __init__(self):
        self.inner = make_predictor("constant-velocity-v0")
        self.calls = 0
        self.name = "counting-v0"

    def predict(self, snapshot):
        self.calls += 1
        return self.inner.predict(snapshot)


# ------------------------------------------------------------------ conformance


def test_parallel_api(kind):
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        parallel_api_test(make(kind), num_cycles=500)
    assert not [x for x in w if "dead" in str(x.message) or "Live agent" in str(x.message)]


def test_parallel_api_closed_loop_idm():
    parallel_api_test(thomas_env.parallel_env(scenes=synthetic(), background="idm",
                                              controlled="initial"), num_cycles=500)


def test_aec_api(kind):
    api_test(make_aec(kind), num_cycles=500)


def test_render(kind):
    render_test(lambda render_mode=None: make_aec(kind, render_mode=render_mode))
    env = make(kind, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.std() > 5  # something was drawn


def test_seed_one_step(kind):
    parallel_seed_test(lambda: make(kind))


def test_determinism_over_100_steps(kind):
    """Same seed, same random actions: identical observations, rewards, terminations and infos
    (JointPrediction and metrics included) for 100 steps, across episode resets."""
    check_determinism(lambda: make(kind), steps=100)
    env = make(kind)
    env.reset(seed=42)
    out = env.step({a: env.action_space(a).sample() for a in env.agents})
    info = next(iter(out[4].values()), None)
    if info is not None and info["prediction"] is not None:
        assert isinstance(info["prediction"], JointPrediction)


class UnseededNoise(Predictor):
    """Constant velocity plus noise from the global numpy generator: not reproducible."""

    name = "unseeded-noise"
    num_modes = 1

    def __init__(self):
        self.cv = make_predictor("constant-velocity-v0")

    def predict(self, snap):
        p = self.cv.predict(snap)
        noise = np.random.normal(0.0, 0.5, np.shape(p.trajectories))  # noqa: NPY002
        return JointPrediction(trajectories=p.trajectories + noise,
                               probabilities=p.probabilities)


def test_check_env_passes_and_catches_an_unseeded_predictor():
    rep = check_env(scenes=synthetic(2), num_cycles=20, steps=30)
    assert {k: v for k, v in rep.items() if k != "resets"} == {
        "parallel_api_test": "passed", "api_test": "passed", "render_test": "passed",
        "determinism": "passed"}
    with pytest.raises(EnvError, match="determinism: .* differ"):
        check_env(scenes=synthetic(2), predictor=UnseededNoise(), num_cycles=5, steps=30,
                  render=False)


def test_prediction_in_infos_for_every_live_agent_every_step(kind):
    pred = CountingPredictor()
    env = make(kind, predictor=pred)
    for ep in range(2):
        obs, infos = env.reset(seed=ep)
        calls = pred.calls
        assert set(infos) == set(env.agents)
        assert all(isinstance(i["prediction"], JointPrediction) for i in infos.values())
        while env.agents:
            acts = env.expert_actions()
            obs, rew, term, trunc, infos = env.step(acts)
            assert pred.calls == calls + 1  # once per step for the whole scene
            calls = pred.calls
            assert set(acts) <= set(infos)
            for a, i in infos.items():
                assert isinstance(i["prediction"], JointPrediction), a
                assert i["prediction"] is env.last_prediction
                assert i["prediction"].num_agents == env.scene.num_agents


def test_observations_are_in_the_cached_space_and_carry_the_prediction():
    scenes = synthetic()
    env = thomas_env.parallel_env(scenes=scenes)
    obs, infos = env.reset(seed=0)
    space = env.observation_space("1")
    assert space is env.observation_space("2") and env.action_space("1") is env.action_space("3")
    for a, o in obs.items():
        assert space.contains(o), a
    a = env.agents[0]
    i = env.scene.agents.index_of(a)
    o = obs[a]
    st = env.sim_state
    pred = infos[a]["prediction"]
    # slot 0 of the prediction is the agent itself, in its own frame
    from thomas_env.geometry.frames import to_frame

    mine = to_frame(pred.trajectories[0, i], st.xy[i], st.yaw[i, st.t])
    assert np.allclose(o["predictions"][0, 0], mine[: o["predictions"].shape[2]], atol=1e-4)
    assert o["predictions_mask"][0, 0] == 1 and o["prediction_probabilities"][0] == 1
    assert o["predictions_mask"][1:].sum() == 0  # constant velocity has one mode
    # own history: current position at the origin, heading along +x
    assert np.allclose(o["ego_history"][-1, :4], [0, 0, 1, 0], atol=1e-5)
    # neighbours nearest first
    nb = o["neighbours"][:, -1, :2]
    d = np.hypot(*nb.T)[o["neighbours_mask"][:, -1] > 0]
    assert (np.diff(d) >= -1e-5).all() and len(d) > 0
    assert o["lanes_mask"].sum() > 0
    # observation built the same way for every agent, also after steps
    for _ in range(3):
        obs, *_ = env.step(env.expert_actions())
        assert all(space.contains(v) for v in obs.values())


def test_state_is_the_global_scene():
    env = thomas_env.parallel_env(scenes=synthetic())
    env.reset(seed=0)
    env.step(env.expert_actions())
    s = env.state()
    assert isinstance(s, Scene) and s.num_agents == env.scene.num_agents
    t = env.sim_state.t
    assert s.trajectory.valid[:, t].any() and not s.trajectory.valid[:, t + 1:].any()


def test_possible_agents_are_track_ids_and_agents_enter_late():
    scenes = synthetic(1)
    env = thomas_env.parallel_env(scenes=scenes)
    obs, _ = env.reset(seed=0)
    ids = scenes[0].agents.ids.tolist()
    assert env.possible_agents == ids
    late = ids[-1]
    assert late not in env.agents
    seen = False
    while env.agents:
        obs, rew, term, trunc, infos = env.step(env.expert_actions())
        if late in obs and not seen:
            seen = True
            assert rew[late] == 0.0 and late in env.agents
    assert seen


def test_log_replay_without_controlled_agents_steps_to_the_end():
    env = thomas_env.parallel_env(scenes=synthetic(1), controlled="none")
    obs, infos = env.reset(seed=0)
    assert env.agents == [] and obs == {}
    n = 0
    while not env.episode_over:
        env.step({})
        n += 1
    assert n == 30 and env.episode_summary is not None
    assert env.episode_summary["steps_scored"] == 1
    with pytest.raises(EnvError, match="episode is over"):
        env.step({})


def test_episode_summary_averages_the_scored_steps():
    s = synthetic_scene(num_agents=8, seed=1, num_steps=60)
    env = thomas_env.parallel_env(scenes=[s])
    _, infos = env.reset(seed=0)
    scored = [next(iter(infos.values()))["metrics"]]
    last = None
    while env.agents:
        _, _, _, _, infos = env.step(env.expert_actions())
        m = env.last_metrics
        if m:
            scored.append(m)
        if infos and "episode_summary" in next(iter(infos.values())):
            last = next(iter(infos.values()))["episode_summary"]
    assert last is not None and last is env.episode_summary
    assert last["steps_scored"] == len(scored) == 60 - 30 - 10 + 1
    assert last["metrics"]["minADE"] == pytest.approx(np.mean([m["minADE"] for m in scored]))


def test_online_scores_equal_the_evaluation_runner(kind):
    if kind == "bundled":
        b = bundled_or_skip()
        scenes = b[:: max(1, len(b) // 20)][:20]  # spread over the scenario types
    else:
        scenes = synthetic(4)
    env = thomas_env.parallel_env(scenes=scenes, controlled="none")
    online = []
    for i in range(len(scenes)):
        env.reset(options={"scene": i})
        online.append(env.last_metrics)
    from thomas_env.metrics import MetricConfig, build_inputs, compute_metrics

    p = make_predictor("constant-velocity-v0")
    from thomas_env.datatypes import Snapshot

    offline = compute_metrics(build_inputs(scenes, [p.predict(Snapshot.from_scene(s))
                                                    for s in scenes]), MetricConfig())
    evaluation = pytest.importorskip("thomas_env.evaluation")
    res = evaluation.evaluate("constant-velocity-v0", scenes,
                              run=evaluation.RunOptions(progress=False))
    r = res["constant-velocity-v0"]
    def same(a, b):  # equal up to float rounding (batching pads agents: summation order)
        if a is None or b is None:
            return a is b
        return a == pytest.approx(b, rel=1e-12, abs=1e-12)

    for name, mv in offline.items():
        for b in range(len(scenes)):
            want = float(mv.value[b]) if mv.valid[b] else None
            assert same(online[b][name], want), (name, b, online[b][name], want)
            if name in r.values:
                got = float(r.values[name][b]) if r.valid[name][b] else None
                assert same(got, online[b][name]), (name, b)


# ------------------------------------------------------------------ bad input


def test_bad_actions_name_agent_step_and_scene():
    env = thomas_env.parallel_env(scenes=synthetic(1))
    env.reset(seed=0)
    a = env.agents[0]
    good = env.expert_actions()
    scene = env.scene.scene_id
    cases = [
        ({**good, a: np.zeros(3, np.float32)}, "shape"),
        ({**good, a: np.array(["x", "y"])}, "dtype"),
        ({**good, a: np.array([True, False])}, "dtype"),
        ({**good, a: np.array([np.nan, 0.0])}, "not finite"),
        ({**good, "nobody": np.zeros(2)}, "not an agent"),
        ({k: v for k, v in good.items() if k != a}, "no action"),
    ]
    for acts, msg in cases:
        with pytest.raises(EnvError, match=msg) as e:
            env.step(acts)
        assert e.value.step == env.sim_state.t and e.value.scene == scene
        assert str(e.value.agent) in str(e.value)
    late = env.scene.agents.ids[-1]
    with pytest.raises(EnvError, match="not live") as e:
        env.step({**good, late: np.zeros(2)})
    assert e.value.agent == late


def test_predictor_errors_name_predictor_scene_and_step():
    s = synthetic(1)

    def boom(snapshot):
        raise RuntimeError("kaput")

    with pytest.raises(PredictorError, match="kaput") as e:
        thomas_env.parallel_env(scenes=s, predictor=boom).reset(seed=0)
    assert e.value.case == s[0].scene_id and e.value.step == s[0].current_step

    def short(snapshot):
        return JointPrediction(trajectories=np.zeros((1, snapshot.num_agents, 5, 2)),
                               probabilities=np.ones(1))

    with pytest.raises(PredictorError, match="future steps") as e:
        thomas_env.parallel_env(scenes=s, predictor=short).reset(seed=0)
    assert e.value.field == "trajectories"

    def unnormalised(snapshot):
        return JointPrediction(trajectories=np.zeros((2, snapshot.num_agents, 30, 2)),
                               probabilities=np.array([0.5, 0.7]))

    with pytest.raises(PredictorError, match="probabilities"):
        thomas_env.parallel_env(scenes=s, predictor=unnormalised).reset(seed=0)

    calls = []

    def fails_later(snapshot):
        calls.append(snapshot.step)
        if len(calls) > 2:
            return "not a prediction"
        return make_predictor("constant-velocity-v0").predict(snapshot)

    env = thomas_env.parallel_env(scenes=s, predictor=fails_later)
    env.reset(seed=0)
    env.step(env.expert_actions())
    with pytest.raises(PredictorError, match="not a JointPrediction") as e:
        env.step(env.expert_actions())
    assert e.value.step == s[0].current_step + 2


def test_unknown_option_and_bad_config():
    from thomas_env.errors import ConfigError

    with pytest.raises(ConfigError, match="unknown env option"):
        thomas_env.parallel_env(scenes=synthetic(1), colour="red")
    with pytest.raises(ConfigError, match="background"):
        thomas_env.parallel_env(scenes=synthetic(1), background="teleport")
    env = thomas_env.parallel_env(scenes=synthetic(1), dynamics={"model": "delta"})
    assert env.config.dynamics.model == "delta"


def test_no_predictor_option():
    env = thomas_env.parallel_env(scenes=synthetic(1), predictor=None)
    obs, infos = env.reset(seed=0)
    assert all(i["prediction"] is None and i["metrics"] == {} for i in infos.values())
    o = next(iter(obs.values()))
    assert o["predictions_mask"].sum() == 0 and o["predictions"].sum() == 0


def test_scene_cycling_is_seeded():
    scenes = synthetic(4)
    ids = []
    for _ in range(2):
        env = thomas_env.parallel_env(scenes=scenes, shuffle=True)
        env.reset(seed=5)
        order = [env.scene.scene_id] + [env.reset()[0] and env.scene.scene_id
                                        or env.scene.scene_id for _ in range(3)]
        ids.append(order)
    assert ids[0] == ids[1] and sorted(ids[0]) == sorted(s.scene_id for s in scenes)
    env = thomas_env.parallel_env(scenes=scenes)
    got = []
    for i in range(5):
        env.reset(seed=0 if i == 0 else None)
        got.append(env.scene.scene_id)
    assert got == [s.scene_id for s in scenes] + [scenes[0].scene_id]
    env.reset(options={"scene": 2})
    assert env.scene is scenes[2]


def test_render_command(tmp_path):
    pytest.importorskip("thomas_env.commands.render")
    from thomas_env.commands.render import render_case

    bundled_or_skip()
    png = render_case(None, 0, "constant-velocity-v0", tmp_path / "a.png")
    assert (tmp_path / "a.png").stat().st_size > 1000 and png["frames"] == 1
    gif = render_case(None, 0, None, tmp_path / "a.gif", max_frames=5)
    assert gif["frames"] == 5
    from PIL import Image

    assert Image.open(tmp_path / "a.gif").n_frames == 5


def test_render_cli_reports_errors(tmp_path, capsys):
    from thomas_env.cli import main

    assert main(["render", str(tmp_path / "missing"), "--out", str(tmp_path / "x.png")]) == 2
    assert "error" in capsys.readouterr().err


def test_render_command_on_written_cases(tmp_path, capsys):
    import json

    from thomas_env.cli import main
    from thomas_env.data import write_case_file, write_osm

    scenes = synthetic(2)
    (tmp_path / "maps").mkdir()
    write_osm(scenes[0].lanes, tmp_path / "maps" / "synthetic.osm")
    write_case_file(scenes, tmp_path / "synthetic_val.csv", kind="val")
    out = tmp_path / "case.png"
    rc = main(["render", str(tmp_path / "synthetic_val.csv"), "--case", "1", "--out", str(out),
               "--json"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert res["frames"] == 1 and res["out"] == str(out) and out.stat().st_size > 1000
    assert res["metrics"]["minADE"] is not None
    rc = main(["render", str(tmp_path / "synthetic_val.csv"), "--case", "0", "--out",
               str(tmp_path / "case.gif"), "--predictor", "none"])
    assert rc == 0
    from PIL import Image

    assert Image.open(tmp_path / "case.gif").n_frames == 31
    assert main(["render", str(tmp_path / "synthetic_val.csv"), "--case", "7", "--out",
                 str(out)]) == 2
    assert main(["render", str(tmp_path / "synthetic_val.csv"), "--out",
                 str(tmp_path / "x.jpg")]) == 2


def test_expert_actions_through_the_env_stay_within_01m_of_the_log(kind):
    env = make(kind)
    for ep in range(3):
        env.reset(seed=ep) if ep == 0 else env.reset()
        tr = env.scene.trajectory
        while env.agents:
            env.step(env.expert_actions())
            st = env.sim_state
            t = st.t
            pres = st.valid[:, t]
            assert np.array_equal(pres, tr.valid[:, t])
            err = np.hypot(st.x[pres, t] - tr.x[pres, t], st.y[pres, t] - tr.y[pres, t])
            assert err.max(initial=0.0) < 0.1, (env.scene.scene_id, t)
        assert st.t == st.end  # nobody crashed or left the road: the episode ran to the end


def test_state_and_the_shared_scenes_cannot_be_written_into():
    """env.state() handed out the simulation's own arrays, and env.scene the process-wide
    bundled scenes: writing into them moved the next step's agents, or the scenes of every
    env built later in the process."""
    env = thomas_env.parallel_env(predictor=None, max_steps=5)
    env.reset(seed=0)
    t = env.sim_state.t
    with pytest.raises(ValueError, match="read-only"):
        env.state().trajectory.x[0, t] += 1000
    with pytest.raises(ValueError, match="read-only"):
        env.scene.trajectory.x[:] += 1000
    with pytest.raises(ValueError, match="read-only"):
        env.scene.tracks_to_predict[:] = False
    with pytest.raises(ValueError, match="read-only"):
        env.scene.lanes.centerlines[0] += 1.0
    with pytest.raises(ValueError, match="read-only"):
        env.scene.lanes.left_bounds[0][0] += 1.0
    env.step(env.expert_actions())  # the episode goes on
    # the scenes of one map still share one lane graph (and its cached polygons)
    from thomas_env.env.parallel_env import default_scenes

    scenes = default_scenes("val")
    assert len({id(s.lanes) for s in scenes}) == len({s.source.scenario for s in scenes})


def test_a_probability_just_above_one_stays_in_the_observation_space():
    """Validation accepts probabilities that sum to 1 within 1e-4: a lone mode of 1.00005 went
    into the observation as is, outside its Box(0, 1)."""
    from thomas_env.datatypes import JointPrediction

    def stay(snapshot):
        xy = snapshot.current_xy
        traj = np.repeat(xy[None, :, None], snapshot.future_steps, axis=2)
        return JointPrediction(trajectories=traj, probabilities=np.array([1.00005]))

    env = thomas_env.parallel_env(scenes=synthetic(1, num_agents=4),
                                  predictor=thomas_env.predictor_from_function(stay))
    obs, _ = env.reset(seed=0)
    space = env.observation_space(env.agents[0])
    for o in obs.values():
        assert o["prediction_probabilities"][0] == 1.0 and space.contains(o)


def test_an_agent_appearing_on_the_last_step_is_not_a_possible_agent():
    """It never acts and is never reported, yet possible_agents listed it."""
    from thomas_env.testing.synthetic import synthetic_scene

    sc = [synthetic_scene(num_agents=6, seed=0)]  # agent 6 first appears on step 6
    for max_steps, listed in ((6, False), (7, True)):
        env = thomas_env.parallel_env(scenes=sc, predictor=None, max_steps=max_steps)
        env.reset(seed=0)
        reported = set(env.agents)
        while env.agents:
            reported |= set(env.step(env.expert_actions())[0])
        assert ("6" in env.possible_agents) == listed == ("6" in reported)
