"""Gymnasium single-agent env, fixed-slot parallel env, SuperSuit / SB3 vectorisation, RLlib."""

from __future__ import annotations

import numpy as np
import pytest
from envkit import synthetic  # tests/envkit.py
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

import thomas_env
from thomas_env.env.wrappers import SingleAgentEnv, slot_parallel_env

GYM_ID = "thomas_env/SingleAgent-v0"


def single(kind, **cfg):
    if kind == "bundled":
        return thomas_env.single_agent_env(**cfg)
    return thomas_env.single_agent_env(scenes=synthetic(), **cfg)


def register():
    import gymnasium

    if GYM_ID not in gymnasium.registry:
        gymnasium.register(id=GYM_ID, entry_point="thomas_env.env.wrappers:SingleAgentEnv")


def test_check_env(kind):
    check_env(single(kind))
    check_env(single(kind, render_mode="rgb_array"))
    check_env(single(kind, dynamics={"normalize_actions": True}, background="idm"))


def test_gymnasium_make():
    import gymnasium

    register()
    env = gymnasium.make(GYM_ID, scenes=synthetic(), render_mode="rgb_array")
    obs, info = env.reset(seed=1)
    assert env.observation_space.contains(obs) and "prediction" in info
    frame = env.render()
    assert frame.shape[2] == 3
    check_env(env.unwrapped)


def test_single_agent_follows_the_ego_and_ends_with_it():
    scenes = synthetic(2)
    env = thomas_env.single_agent_env(scenes=scenes)
    obs, info = env.reset(seed=0)
    assert env.agent == scenes[0].agents.ids[scenes[0].interesting_agent][0]
    steps, total = 0, 0.0
    term = trunc = False
    while not (term or trunc):
        obs, r, term, trunc, info = env.step(env.expert_action())
        total += r
        steps += 1
        assert env.observation_space.contains(obs)
        assert info["prediction"] is not None
    assert trunc and not term and steps == 30 and total > 0  # progress along the route
    assert "episode_summary" in info
    from thomas_env.errors import EnvError

    with pytest.raises(EnvError, match="episode is over"):
        env.step(env.action_space.sample())
    env.reset()
    assert env.par_env.scene is scenes[1]


def test_single_agent_rejects_controlled_and_names_missing_agent():
    from thomas_env.errors import ConfigError, EnvError

    with pytest.raises(ConfigError):
        thomas_env.single_agent_env(scenes=synthetic(1), controlled="all")
    late = synthetic(1)[0].agents.ids[-1]  # enters after the start
    env = thomas_env.single_agent_env(scenes=synthetic(1), agent=late)
    with pytest.raises(EnvError, match="not present"):
        env.reset(seed=0)


def test_slot_env_passes_the_parallel_api_and_keeps_a_fixed_agent_set():
    parallel_api_test(slot_parallel_env(scenes=synthetic()), num_cycles=200)
    env = slot_parallel_env(scenes=synthetic(1), num_slots=12)
    obs, infos = env.reset(seed=0)
    assert env.agents == env.possible_agents == [f"slot_{i}" for i in range(12)]
    live_slots = [s for s, a in env.slot_agent.items() if a is not None]
    assert len(live_slots) == 9  # the late agent is background under controlled="initial"
    space = env.observation_space("slot_0")
    assert all(space.contains(o) for o in obs.values())
    assert not obs["slot_11"].any() and infos["slot_11"]["agent"] is None
    rng = np.random.default_rng(0)
    offroad_step, t, last = None, 0, {}
    while env.agents:
        acts = {s: rng.uniform(-1, 1, 2).astype(np.float32) for s in env.agents}
        acts["slot_0"] = np.array([-10.0, 1.0], np.float32)  # drives off the road
        live = set(env.par_env.agents)
        obs, rew, term, trunc, infos = env.step(acts)
        t += 1
        # each slot's info on its agent's last live step
        last.update({s: i for s, i in infos.items() if i["agent"] in live})
        if offroad_step is None and infos["slot_0"].get("offroad"):
            offroad_step = t
        assert set(obs) == set(env.possible_agents)
        if env.agents:
            assert not any(term.values()) and not any(trunc.values())
            assert env.agents == env.possible_agents
            assert rew["slot_11"] == 0.0 and not obs["slot_11"].any()
    # every slot is done at the end: terminated where its agent's episode was (a collision or
    # off-road, even steps before the end; every slot was reported truncated), truncated
    # where its agent reached the end or there was none. slot_0 left the road early.
    assert offroad_step is not None and offroad_step < t
    assert term["slot_0"] and not trunc["slot_0"]
    ended = {s: bool(last.get(s, {}).get("collided") or last.get(s, {}).get("offroad"))
             for s in env.possible_agents}
    assert 1 < sum(ended.values()) < len(live_slots)  # both kinds occur
    for s in env.possible_agents:
        assert (term[s], trunc[s]) == (ended[s], not ended[s]), s
        # SB3's timeout flag, which it reads behind SuperSuit's merged "done"
        assert infos[s].get("TimeLimit.truncated", False) == (not ended[s]), s


def test_supersuit_vectorisation_for_stable_baselines3():
    ss = pytest.importorskip("supersuit")
    venv = ss.pettingzoo_env_to_vec_env_v1(slot_parallel_env(scenes=synthetic()))
    venv = ss.concat_vec_envs_v1(venv, 2, num_cpus=0, base_class="stable_baselines3")
    obs = venv.reset()
    assert obs.shape[0] == venv.num_envs and obs.dtype == np.float32
    dones = timeouts = 0
    for _ in range(70):  # past the end of two 30-step episodes
        acts = np.stack([venv.action_space.sample() for _ in range(venv.num_envs)])
        obs, rew, done, infos = venv.step(acts)
        assert np.isfinite(obs).all() and np.isfinite(rew).all()
        dones += int(done.sum())
        # SB3 bootstraps a done with a terminal observation and TimeLimit.truncated
        timeouts += sum(bool(d and i.get("TimeLimit.truncated")
                             and i.get("terminal_observation") is not None)
                        for d, i in zip(done, infos, strict=True))
    assert dones >= venv.num_envs and 0 < timeouts <= dones
    venv.close()


def test_rllib_parallel_pettingzoo_env():
    pytest.importorskip("ray", reason="ray[rllib] is not installed (optional extra 'ray')")
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    env = ParallelPettingZooEnv(slot_parallel_env(scenes=synthetic(), flatten=True))
    obs, infos = env.reset(seed=0)
    assert set(obs) == set(env.par_env.possible_agents)
    for _ in range(5):
        acts = {a: env.action_space[a].sample() if isinstance(env.action_space, dict)
                else env.par_env.action_space(a).sample() for a in obs}
        obs, rew, term, trunc, infos = env.step(acts)
        assert "__all__" in term
        if term["__all__"] or trunc["__all__"]:
            break


def test_rllib_env_ends_each_slot_with_its_own_flag_in_rllibs_episode():
    # one slot crashes (terminated), the others run to the end (truncated). RLlib's own
    # wrapper set neither __all__ (the episode never ended, the next step raised), and with
    # the black-death slots ending together RLlib's episode marked every slot terminated
    pytest.importorskip("ray", reason="ray[rllib] is not installed (optional extra 'ray')")
    from ray.rllib.env.multi_agent_episode import MultiAgentEpisode

    from thomas_env.env.wrappers import rllib_env

    env = rllib_env(scenes=synthetic(1), num_slots=12)
    obs, infos = env.reset(seed=0)
    assert set(obs) == {f"slot_{i}" for i in range(9)}  # slots 9..11 are empty: never seen
    ep = MultiAgentEpisode(observation_space=env.observation_space,
                           action_space=env.action_space)
    ep.add_env_reset(observations=obs, infos=infos)
    rng = np.random.default_rng(0)
    flags, steps = {}, 0
    while steps < 200:
        # as RLlib's runner: actions for the slots observed and not done
        acts = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in obs if a not in flags}
        if "slot_0" in acts:
            acts["slot_0"] = np.array([-10.0, 1.0], np.float32)  # drives off the road
        obs, rew, term, trunc, infos = env.step(acts)
        ep.add_env_step(observations=obs, actions=acts, rewards=rew, infos=infos,
                        terminateds=term, truncateds=trunc)
        steps += 1
        for s in obs:
            assert s not in flags, f"{s} reported after it left"
            assert not (term[s] and trunc[s])
            if term[s] or trunc[s]:
                flags[s] = "terminated" if term[s] else "truncated"
                crash = infos[s].get("collided") or infos[s].get("offroad")
                assert bool(term[s]) == bool(crash), s
        if term["__all__"] or trunc["__all__"]:
            # the slots the episode's end truncates carry only "__all__"
            flags.update({s: "truncated" for s in obs if s not in flags})
            break
    assert trunc["__all__"] and not term["__all__"] and env.par_env.agents == []
    assert set(flags) == {f"slot_{i}" for i in range(9)}
    assert flags["slot_0"] == "terminated" and "truncated" in flags.values()
    for s, flag in flags.items():  # RLlib keeps each slot's own flag
        single = ep.agent_episodes[s]
        assert (single.is_terminated, single.is_truncated) == (flag == "terminated",
                                                               flag == "truncated"), s
    obs, _ = env.reset(seed=1)  # and the next episode starts with every live slot
    assert set(obs) == {f"slot_{i}" for i in range(9)}


def test_single_agent_env_class_is_gymnasium():
    import gymnasium

    env = SingleAgentEnv(scenes=synthetic(1))
    assert isinstance(env, gymnasium.Env)
    assert env.metadata["render_modes"] == ["rgb_array", "human"]


def test_rllib_ppo_trains_on_the_readme_recipe(capsys):
    """The README's RLlib recipe, run as written with 2 iterations: PPO trains on the
    multi-agent env through fixed slots and flattened observations."""
    pytest.importorskip("ray.rllib", reason="ray[rllib] is not installed (optional extra 'ray')")
    import ray
    import torch
    from test_readme import _python_block

    torch.set_num_threads(1)
    code = _python_block("PPOConfig")
    assert "ITERATIONS = 20" in code
    if ray.is_initialized():
        ray.shutdown()
    ns: dict = {}
    try:
        exec(compile(code.replace("ITERATIONS = 20", "ITERATIONS = 2"), "README", "exec"), ns)
    finally:
        ray.shutdown()
    out = capsys.readouterr().out.splitlines()
    steps = [float(line.split()[1]) for line in out if line[:2] in ("0 ", "1 ")]
    assert steps == [512.0, 1024.0]  # two iterations of the configured batch were trained
    assert ns["result"]["training_iteration"] == 2


def test_slots_refuse_a_controlled_agent_that_enters_later():
    """With controlled='all' (or a list, or 'ego') a track entering mid-episode was live but in
    no slot: the step failed with "no action for a live agent" (every AV2 scenario)."""
    from thomas_env.env.wrappers import slot_parallel_env
    from thomas_env.errors import ConfigError
    from thomas_env.testing.synthetic import synthetic_scene

    sc = [synthetic_scene(num_agents=6, seed=0)]  # agent 6 enters later
    with pytest.raises(ConfigError, match="agent 6 of scene synthetic/0 enters after the start"):
        slot_parallel_env(scenes=sc, controlled="all")
    with pytest.raises(ConfigError, match="enters after the start"):
        slot_parallel_env(scenes=sc, controlled=["1", "6"])
    # the default binds the agents present at reset, and one that never enters in the episode
    # is no obstacle
    for kw in ({}, {"controlled": "all", "max_steps": 3},
               {"controlled": "all", "max_steps": 6}):  # 6: agent 6 appears on the last step
        env = slot_parallel_env(scenes=sc, **kw)
        env.reset(seed=0)
        while env.agents:
            env.step({s: np.zeros(2, np.float32) for s in env.agents})
