"""Vector envs with batched predictions: Gymnasium's VectorEnv conventions, equality with the
envs stepped one by one, next-step autoreset, determinism, the slot layout and SB3 PPO."""

from __future__ import annotations

import numpy as np
import pytest

import thomas_env
from thomas_env.env.vector import ThomasVectorEnv, sb3_vec_env, vector_env
from thomas_env.env.wrappers import SingleAgentEnv, SlotParallelEnv
from thomas_env.errors import ConfigError, EnvError
from thomas_env.testing.synthetic import synthetic_scene

N = 3


@pytest.fixture(scope="module")
def scenes():
    return [synthetic_scene(num_agents=5, num_steps=18, seed=i) for i in range(4)]


def _equal(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b, strict=True))
    return np.array_equal(np.asarray(a), np.asarray(b))


def _actions(rng, n):
    return rng.uniform(-1, 1, size=(n, 2)).astype(np.float32)


def _separate(scenes, seed, steps, acts):
    """N single-agent envs stepped one by one with the vector env's seeding and autoreset."""
    envs = [SingleAgentEnv(scenes, "kinematic-ctra-v0", dynamics={"normalize_actions": True})
            for _ in range(N)]
    out = []
    obs = []
    for i, e in enumerate(envs):
        e.par_env._begin_reset(seed + i, None, cursor=i * len(scenes) // N)
        e.par_env._predict_and_score()
        o, _ = e._after_reset(*e.par_env._end_reset())
        obs.append(o)
    out.append(obs)
    pending = [False] * N
    for t in range(steps):
        row = []
        for i, e in enumerate(envs):
            if pending[i]:
                o, _ = e._after_reset(*e.par_env.reset())
                row.append((o, 0.0, False, False))
                pending[i] = False
            else:
                o, r, te, tr, _ = e.step(acts[t][i])
                row.append((o, r, te, tr))
                pending[i] = te or tr
        out.append(row)
    return out


def test_vector_env_equals_the_envs_stepped_one_by_one(scenes):
    rng = np.random.default_rng(0)
    steps = 30  # past the end of the 8-step episodes: several autoresets
    acts = [_actions(rng, N) for _ in range(steps)]
    v = vector_env(N, scenes=scenes, predictor="kinematic-ctra-v0",
                   dynamics={"normalize_actions": True})
    assert isinstance(v, ThomasVectorEnv) and v.num_envs == N
    ref = _separate(scenes, 7, steps, acts)
    obs, infos = v.reset(seed=7)
    assert v.observation_space.contains(obs)
    for i in range(N):
        assert _equal({k: x[i] for k, x in obs.items()}, ref[0][i])
    resets = 0
    for t in range(steps):
        obs, rew, term, trunc, infos = v.step(acts[t])
        assert v.observation_space.contains(obs)
        assert rew.shape == term.shape == trunc.shape == (N,)
        for i in range(N):
            o, r, te, tr = ref[t + 1][i]
            assert _equal({k: x[i] for k, x in obs.items()}, o), (t, i)
            assert rew[i] == r and term[i] == te and trunc[i] == tr, (t, i)
        resets += int((term | trunc).sum())
        assert "prediction" in infos and infos["_prediction"].all()
    assert resets >= N  # every env finished at least one episode


def test_next_step_autoreset_and_determinism(scenes):
    def run(seed):
        v = vector_env(N, scenes=scenes, predictor="constant-velocity-v0", shuffle=True)
        rec = [v.reset(seed=seed)[0]]
        done_prev = np.zeros(N, bool)
        for _ in range(20):
            obs, rew, term, trunc, _ = v.step(np.zeros((N, 2), np.float32))
            # the step after an episode ends resets that env: reward 0, not done
            assert (rew[done_prev] == 0).all() and not (term | trunc)[done_prev].any()
            done_prev = term | trunc
            rec.append((obs, rew, term, trunc))
        return rec

    a, b = run(3), run(3)
    assert all(_equal(x, y) for x, y in zip(a, b, strict=True))
    c = run(4)
    assert not all(_equal(x, y) for x, y in zip(a, c, strict=True))


def test_one_predictor_call_per_step(scenes):
    calls = []

    class Counting(thomas_env.Predictor):
        num_modes = 1

        def predict_batch(self, snaps):
            calls.append(len(snaps))
            return thomas_env.make_predictor("constant-velocity-v0").predict_batch(snaps)

        def predict(self, snap):
            return self.predict_batch([snap])[0]

    v = vector_env(4, scenes=scenes, predictor=Counting())
    v.reset(seed=0)
    for _ in range(5):
        v.step(np.zeros((4, 2), np.float32))
    assert calls == [4] * 6


def test_slot_layout_matches_the_slot_envs(scenes):
    v = vector_env(2, scenes=scenes, predictor="kinematic-ctra-v0", layout="slots")
    s = v.num_slots
    ref = [SlotParallelEnv(scenes, "kinematic-ctra-v0", num_slots=s) for _ in range(2)]
    obs, infos = v.reset(seed=1)
    assert obs.shape == v.observation_space.shape == (2, s, v.single_observation_space.shape[0])
    for i, e in enumerate(ref):
        e.par_env._begin_reset(1 + i, None, cursor=i * len(scenes) // 2)
        e.par_env._predict_and_score()
        o, _ = e._after_reset(*e.par_env._end_reset())
        assert np.array_equal(obs[i], np.stack([o[a] for a in e.possible_agents]))
        assert infos["active"][i].sum() == sum(a is not None for a in e.slot_agent.values())
    rng = np.random.default_rng(1)
    for _ in range(4):
        acts = rng.uniform(-0.2, 0.2, size=(2, s, 2))
        obs, rew, term, trunc, infos = v.step(acts)
        assert rew.shape == term.shape == (2, s) and infos["agent"].shape == (2, s)
        for i, e in enumerate(ref):
            o, r, *_ = e.step({a: acts[i, j] for j, a in enumerate(e.possible_agents)})
            assert np.array_equal(obs[i], np.stack([o[a] for a in e.possible_agents]))
            assert np.array_equal(rew[i], [r[a] for a in e.possible_agents])


def test_slot_layout_builds_one_env_per_slot_env(scenes, monkeypatch):
    built = []
    init = SlotParallelEnv.__init__

    def counting(self, *args, **kwargs):
        built.append(self)
        init(self, *args, **kwargs)

    monkeypatch.setattr(SlotParallelEnv, "__init__", counting)
    v = vector_env(3, scenes=scenes, predictor="kinematic-ctra-v0", layout="slots")
    assert len(built) == 3 and v.envs == built  # the env that sized the slots is the first
    assert all(e.par_env.predictor is v.predictor for e in v.envs)


def test_bad_input(scenes):
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ConfigError, match="num_envs"):
            vector_env(bad, scenes=scenes)
    with pytest.raises(ConfigError, match="layout"):
        vector_env(2, scenes=scenes, layout="grid")
    v = vector_env(2, scenes=scenes, predictor="constant-velocity-v0")
    v.reset(seed=0)
    with pytest.raises(EnvError, match="shape"):
        v.step(np.zeros((3, 2)))


def test_sb3_ppo_trains_on_the_vector_env(scenes):
    pytest.importorskip("stable_baselines3")
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_checker import check_env as sb3_check  # noqa: F401

    torch.set_num_threads(1)
    venv = sb3_vec_env(vector_env(4, scenes=scenes, predictor="constant-velocity-v0",
                                  dynamics={"normalize_actions": True}))
    model = PPO("MultiInputPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0)
    model.learn(total_timesteps=300)
    assert model.num_timesteps >= 300
    obs = venv.reset()
    act, _ = model.predict(obs, deterministic=True)
    assert act.shape == (4, 2)


@pytest.mark.parametrize("layout", ["single", "slots"])
def test_an_unseeded_reset_spreads_the_envs_over_the_scenes(scenes, layout):
    """stable-baselines3 without seed= resets unseeded: every env started at scene 0, so the
    N envs stepped the same scenes in lockstep."""
    v = vector_env(4, scenes=scenes, predictor=None, max_steps=3, layout=layout)
    v.reset()
    n = len(scenes)
    assert [e.par_env.scene_index for e in v.envs] == [i * n // 4 for i in range(4)]
    v.close()


def test_shuffle_without_a_seed_draws_an_order():
    """shuffle=True was ignored until a seeded reset: the scenes came in file order."""
    sc = [synthetic_scene(num_agents=2, seed=i) for i in range(40)]
    e = thomas_env.parallel_env(scenes=sc, predictor=None, shuffle=True, max_steps=1)
    got = []
    for _ in range(40):
        e.reset()
        got.append(e.scene_index)
    assert sorted(got) == list(range(40)) and got != list(range(40))  # one pass, permuted
    plain = thomas_env.parallel_env(scenes=sc, predictor=None, max_steps=1)
    firsts = []
    for _ in range(3):
        plain.reset()
        firsts.append(plain.scene_index)
    assert firsts == [0, 1, 2]  # without shuffle: in order, as before


def test_pickled_copies_of_a_shuffled_env_draw_their_own_orders():
    """SuperSuit's concat_vec_envs copies the env with cloudpickle: the copies shared the
    generator made at construction, drew the same order and stepped the same scenes."""
    import pickle

    sc = [synthetic_scene(num_agents=2, seed=i) for i in range(20)]
    env = thomas_env.parallel_env(scenes=sc, predictor=None, shuffle=True, max_steps=1)
    copies = [pickle.loads(pickle.dumps(env)) for _ in range(4)]
    firsts = []
    for c in copies:
        c.reset()
        firsts.append([c.scene_index] + [(c.reset(), c.scene_index)[1] for _ in range(4)])
    assert len({tuple(f) for f in firsts}) > 1
