"""Reinforcement learning on the envs (stable-baselines3 PPO), the README example as a test."""

from __future__ import annotations

import numpy as np
import pytest

import thomas_env
from thomas_env.testing.synthetic import synthetic_scene

pytestmark = pytest.mark.slow


def scenes():
    return [synthetic_scene(num_agents=8, seed=s) for s in range(4)]


def test_ppo_on_the_single_agent_env_with_predictions_in_the_observation():
    """The README's PPO example on a few thousand steps (synthetic scenes, so it runs without
    the bundled data)."""
    sb3 = pytest.importorskip("stable_baselines3")
    import torch

    torch.set_num_threads(1)
    env = thomas_env.single_agent_env(scenes=scenes(), dynamics={"normalize_actions": True})
    assert "predictions" in env.observation_space.spaces
    model = sb3.PPO("MultiInputPolicy", env, n_steps=512, batch_size=128, n_epochs=2, seed=0,
                    verbose=0, device="cpu")
    model.learn(total_timesteps=3072)
    assert model.num_timesteps >= 3072
    obs, _ = env.reset(seed=0)
    act, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(act.astype(np.float32))
    # the policy reads the prediction: perturbing it changes the action
    moved = {k: v.copy() for k, v in obs.items()}
    moved["predictions"] = moved["predictions"] + 5.0
    act2, _ = model.predict(moved, deterministic=True)
    assert not np.allclose(act, act2)


def test_ppo_on_the_supersuit_vectorised_parallel_env():
    sb3 = pytest.importorskip("stable_baselines3")
    ss = pytest.importorskip("supersuit")
    import torch

    from thomas_env.env.wrappers import slot_parallel_env

    torch.set_num_threads(1)
    par = slot_parallel_env(scenes=scenes(), dynamics={"normalize_actions": True})
    venv = ss.pettingzoo_env_to_vec_env_v1(par)
    venv = ss.concat_vec_envs_v1(venv, 2, num_cpus=0, base_class="stable_baselines3")
    # no seed=: SB3 would call venv.seed(), which SuperSuit's ConcatVecEnv does not have
    model = sb3.PPO("MlpPolicy", venv, n_steps=64, batch_size=128, n_epochs=1, verbose=0,
                    device="cpu")
    model.learn(total_timesteps=2048)
    assert model.num_timesteps >= 2048
    venv.close()
