"""RL-friendly rewards, the log oracle and the RL study (tiny budget: the structure, not the
result)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import thomas_env
from thomas_env.datatypes import Snapshot
from thomas_env.env.config import RewardConfig
from thomas_env.env.oracle import LogOracle
from thomas_env.env.rewards import reward, reward_terms
from thomas_env.testing.synthetic import synthetic_scene


def test_comfort_and_jerk_penalties_are_capped():
    cfg = RewardConfig()
    z = np.zeros(2)
    terms = reward_terms(z, np.zeros(2, bool), np.zeros(2, bool), np.array([0.0, 300.0]),
                         np.array([0.0, 447.0]), np.array([0.0, 1e4]),
                         RewardConfig(w_jerk=0.01))
    assert terms["comfort"][1] == pytest.approx(-cfg.w_comfort * cfg.penalty_cap)
    assert terms["jerk"][1] == pytest.approx(-0.01 * cfg.penalty_cap)
    r = reward(np.array([2.0]), np.array([True]), np.array([False]), np.array([1.0]),
               np.array([0.0]), np.array([0.0]), cfg)
    assert r[0] == pytest.approx(0.1 * 2.0 - 10.0 - 0.01 / 9.0)


def test_random_policy_returns_are_bounded():
    env = thomas_env.single_agent_env(dynamics={"normalize_actions": True})
    env.action_space.seed(0)
    for ep in range(8):
        env.reset(seed=ep)
        ret = 0.0
        while True:
            _, r, te, tr, _ = env.step(env.action_space.sample())
            ret += r
            assert r >= -10.0 - 2.0 - 0.08
            if te or tr:
                break
        assert -20.0 < ret < 20.0  # was about -1,180 before the cap


def test_log_oracle_returns_the_logged_future():
    sc = synthetic_scene(num_agents=4, seed=1)
    oracle = LogOracle([sc])
    snap = Snapshot.from_scene(sc)
    p = oracle.predict(snap)
    t = sc.current_step
    full = sc.trajectory.valid[:, t + 1: t + 31].all(1)
    assert np.array_equal(p.agent_valid, full)
    i = int(np.flatnonzero(full)[0])
    assert np.allclose(p.trajectories[0, i, :, 0], sc.trajectory.x[i, t + 1: t + 31])
    late = Snapshot.from_scene(sc, step=sc.num_steps - 5)
    assert not oracle.predict(late).agent_valid.any()


def test_self_prediction_can_be_left_out():
    sc = [synthetic_scene(num_agents=4, seed=2)]
    on = thomas_env.single_agent_env(scenes=sc, predictor="constant-velocity-v0")
    off = thomas_env.single_agent_env(scenes=sc, predictor="constant-velocity-v0",
                                      observation={"self_prediction": False})
    a, _ = on.reset(seed=0)
    b, _ = off.reset(seed=0)
    # (modes, 1 + neighbours): constant velocity has one mode; entry 0 is the agent itself
    assert a["predictions_mask"][0, 0] == 1 and not b["predictions_mask"][:, 0].any()
    assert np.array_equal(a["predictions_mask"][:, 1:], b["predictions_mask"][:, 1:])


def test_rl_study_runs_every_condition_and_writes_its_files(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    import torch

    from thomas_env.cli import main

    torch.set_num_threads(1)
    code = main(["rl-study", "--steps", "256", "--seeds", "2", "--eval-cases", "3",
                 "--train-cases", "12", "--out", str(tmp_path), "--json"])
    assert code == 0
    res = json.loads(capsys.readouterr().out)
    assert [r["condition"] for r in res["runs"]] == ["none"] * 2 + ["predictions"] * 2 + [
        "ground_truth"] * 2
    for s in res["summary"].values():
        for m in ("collision_rate", "progress", "return"):
            assert s[m]["low"] <= s[m]["mean"] <= s[m]["high"] and s[m]["n"] == 2
    for name in ("rl_study.json", "rl_study.md", "rl_study.png"):
        assert (tmp_path / name).is_file()
    ref = res["reference"]
    assert ref["episodes"] == 3 and 0.0 <= ref["collision_rate"] <= 1.0
    for r in res["runs"]:  # every collision is placed (front, side or rear of the ego)
        assert sum(r["collisions"].values()) == round(r["collision_rate"] * 3)
        assert len(r["lag_at_collision_m"]) == sum(r["collisions"].values())
    md = (tmp_path / "rl_study.md").read_text()
    assert "reference: the log's own actions" in md and "| observation | front |" in md
    assert (tmp_path / "rl_study.png").read_bytes()[:4] == b"\x89PNG"


def test_summary_intervals_are_cut_to_each_figures_range():
    from thomas_env.studies.rl import PROGRESS_CAP, summarise

    runs = [{"condition": "none", "collision_rate": c, "progress": p, "return": r}
            for c, p, r in ((0.0, 1.5, -3.0), (0.1, 1.2, 5.0))]
    s = summarise(runs, ["none"])["none"]
    # two runs: t = 12.71, so the uncut intervals reach below 0 % and above the cap
    assert s["collision_rate"]["low"] == 0.0 and s["collision_rate"]["clipped"]
    assert s["progress"]["high"] == PROGRESS_CAP and s["progress"]["clipped"]
    assert s["progress"]["low"] < 1.2 and s["progress"]["mean"] == pytest.approx(1.35)
    assert "clipped" not in s["return"] and s["return"]["low"] < -3.0 < 5.0 < s["return"]["high"]


def _two_car_state(other_x: float, other_y: float):
    """A stand-in for the env state with the ego (agent 0, at the origin heading +x, 1 m
    behind its log) and one other 4.5 x 1.8 m car at (other_x, other_y)."""
    from types import SimpleNamespace

    ones = np.ones(2)
    statics = SimpleNamespace(length=4.5 * ones, width=1.8 * ones,
                              paths=SimpleNamespace(s=np.array([[0.0, 11.0], [0.0, 0.0]])))
    return SimpleNamespace(t=1, statics=statics, path_s=np.array([10.0, 0.0]),
                           x=np.array([[0.0, 0.0], [0.0, other_x]]),
                           y=np.array([[0.0, 0.0], [0.0, other_y]]),
                           yaw=np.zeros((2, 2)), valid=np.ones((2, 2), bool))


@pytest.mark.parametrize(("dx", "dy", "side"), [(3.0, 0.3, "front"), (-3.0, -0.3, "rear"),
                                                (0.5, 1.2, "side"), (9.0, 0.0, "unknown")])
def test_collision_side_tells_where_the_ego_was_hit(dx, dy, side):
    from thomas_env.studies.rl import collision_side

    got, lag = collision_side(_two_car_state(dx, dy), 0)
    assert got == side and lag == pytest.approx(1.0)


def test_reference_policy_drives_like_the_log_without_collisions():
    from thomas_env.studies.rl import ExpertPolicy, StudyConfig, _cases, _env, evaluate_policy

    cfg = StudyConfig(eval_cases=6)
    val = _cases("val", cfg.scenarios, cfg.eval_cases)
    env = _env(val, "none", cfg, 0)
    ref = evaluate_policy(ExpertPolicy(env), env, len(val))
    # the others replay the log and the ego follows its own: the log's (collision-free) scene
    assert ref["collision_rate"] == 0.0 and sum(ref["collisions"].values()) == 0
    assert ref["progress"] > 0.9


def test_study_background_reaches_the_env_and_is_checked():
    from thomas_env.errors import ConfigError
    from thomas_env.studies.rl import StudyConfig, _cases, _env

    cfg = StudyConfig(background="idm")
    env = _env(_cases("val", cfg.scenarios, 2), "none", cfg, 0)
    assert env.par_env.config.background == "idm"
    with pytest.raises(ConfigError, match="background must be one of log, idm"):
        StudyConfig(background="predictor")


def test_study_prediction_block_size_is_an_option():
    from thomas_env.studies.rl import StudyConfig, _cases, _env

    cfg = StudyConfig(modes=1, prediction_steps=10)
    env = _env(_cases("val", cfg.scenarios, 2), "predictions", cfg, 0)
    obs, _ = env.reset(seed=0)
    assert obs["predictions"].shape == (1, 9, 10, 2)
    assert obs["prediction_probabilities"].shape == (1,)
    from thomas_env.errors import ConfigError

    with pytest.raises(ConfigError, match="prediction_steps must be <= 30"):
        StudyConfig(prediction_steps=40)


def test_normalized_study_evaluates_with_the_frozen_training_statistics():
    pytest.importorskip("stable_baselines3")
    import torch
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from thomas_env.studies.rl import StudyConfig, _cases, _env, _NormalizedPolicy, run_study

    torch.set_num_threads(1)
    cfg = StudyConfig(steps=128, seeds=1, eval_cases=2, train_cases=4, n_steps=64,
                      batch_size=32, n_epochs=1, conditions=("none",), normalize_obs=True)
    res = run_study(cfg, progress=False)
    assert res["config"]["normalize_obs"] and res["runs"][0]["timesteps"] >= 128

    class Capture:
        def predict(self, obs, deterministic=True):
            self.obs = obs
            return np.zeros(2, np.float32), None

    env = _env(_cases("val", cfg.scenarios, 2), "none", cfg, 0)
    norm = VecNormalize(DummyVecEnv([lambda: env]), norm_obs=True, norm_reward=False)
    norm.reset()
    for _ in range(5):
        norm.step(np.zeros((1, 2), np.float32))
    norm.training = False
    raw, _ = env.reset(seed=0)
    model = Capture()
    _NormalizedPolicy(model, norm).predict(raw)
    mean = norm.obs_rms["ego_state"].mean
    assert np.allclose(model.obs["ego_state"],
                       np.clip((raw["ego_state"] - mean)
                               / np.sqrt(norm.obs_rms["ego_state"].var + norm.epsilon), -10, 10))
    assert not np.allclose(model.obs["ego_state"], raw["ego_state"])


def test_difference_interval_is_welchs():
    from thomas_env.studies.rl import difference_interval

    # one side without spread: Welch's df is the other side's n - 1 (t = 4.303 at df 2)
    d = difference_interval([1.0, 2.0, 3.0], [0.0, 0.0, 0.0])
    assert d["mean"] == pytest.approx(2.0)
    assert d["high"] - d["mean"] == pytest.approx(4.303 / np.sqrt(3.0))
    # equal spreads and sizes: df = 2 (n - 1) = 4, t = 2.776
    d = difference_interval([0.1, 0.2, 0.3], [0.0, 0.1, 0.2], (-1.0, 1.0))
    assert d["mean"] == pytest.approx(0.1)
    assert d["high"] - d["mean"] == pytest.approx(2.776 * np.sqrt(2 * 0.01 / 3))
    cut = difference_interval([0.9, 1.0], [0.0, 0.5], (-1.0, 1.0))
    assert cut["high"] == 1.0 and cut["clipped"]
    assert difference_interval([0.5], [0.1, 0.2])["low"] == pytest.approx(0.35)


def test_collision_side_without_the_egos_log_has_no_lag():
    from thomas_env.studies.rl import collision_side, summarise

    st = _two_car_state(3.0, 0.0)
    st.statics.paths.s[0, 1] = np.nan  # the log has no position for the ego at t
    assert collision_side(st, 0) == ("front", None)
    runs = [{"condition": "none", "collision_rate": 0.5, "progress": 1.0, "return": 0.0,
             "collisions": {"front": 2, "side": 0, "rear": 0, "unknown": 0},
             "lag_at_collision_m": [None, 1.5]}]
    assert summarise(runs, ["none"])["none"]["lag_at_collision_m"] == 1.5


def test_longitudinal_control_takes_the_curvature_from_the_log():
    from thomas_env.errors import ConfigError
    from thomas_env.studies.rl import LongitudinalOnly, StudyConfig, _cases, _env

    cfg = StudyConfig(control="longitudinal")
    env = _env(_cases("val", cfg.scenarios, 2), "none", cfg, 0)
    assert isinstance(env, LongitudinalOnly) and env.action_space.shape == (1,)
    env.reset(seed=0)
    expert = env.unwrapped.expert_action()
    full = env.action(np.array([0.25], np.float32))
    assert full.shape == (2,) and full[0] == np.float32(0.25) and full[1] == expert[1]
    env.step(np.array([0.25], np.float32))
    with pytest.raises(ConfigError, match="control must be one of full, longitudinal"):
        StudyConfig(control="lateral")


def test_longitudinal_study_runs_and_keeps_the_full_reference():
    pytest.importorskip("stable_baselines3")
    import torch

    from thomas_env.studies.rl import StudyConfig, run_study, study_markdown

    torch.set_num_threads(1)
    cfg = StudyConfig(steps=64, seeds=1, eval_cases=2, train_cases=3, n_steps=32,
                      batch_size=16, n_epochs=1, conditions=("none",), control="longitudinal")
    res = run_study(cfg, progress=False)
    assert res["runs"][0]["episodes"] == 2 and res["reference"]["episodes"] == 2
    assert "the curvature follows the log" in study_markdown(res)
