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
