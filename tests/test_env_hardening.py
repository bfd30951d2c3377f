"""The env refuses bad input with one-line typed errors, hands predictors read-only snapshots,
is reachable from ``gymnasium.make`` in a fresh interpreter and sets the predictor's threads."""

from __future__ import annotations

import dataclasses
import importlib
import os
import subprocess
import sys
import textwrap
import typing

import numpy as np
import pytest
from envkit import synthetic  # tests/envkit.py

import thomas_env
from thomas_env.datatypes import JointPrediction, Snapshot, Trajectory
from thomas_env.env import core
from thomas_env.env.config import COMPONENTS, DynamicsConfig, EnvConfig, IDMConfig, RewardConfig
from thomas_env.env.parallel_env import ThomasParallelEnv
from thomas_env.env.wrappers import SingleAgentEnv, slot_parallel_env
from thomas_env.errors import ConfigError, EnvError, PredictorError
from thomas_env.predictor import make_predictor
from thomas_env.testing.synthetic import synthetic_scene
from thomas_env.threads import default_threads

pe_mod = importlib.import_module("thomas_env.env.parallel_env")
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def one_line(err: BaseException) -> str:
    msg = str(err)
    assert "\n" not in msg, msg
    return msg


# ------------------------------------------------------------------ 1. reset arguments

BAD_SEEDS = ["abc", 1.5, -1, True, False, np.int64(-1), np.float64(2.0), np.bool_(True), [1]]


def _make(kind):
    """The env of ``kind`` over two synthetic scenes."""
    make = {"parallel": ThomasParallelEnv, "single": SingleAgentEnv, "aec": pe_mod.env,
            "slots": slot_parallel_env}[kind]
    return make(synthetic(2))


@pytest.mark.parametrize("kind", ["parallel", "single", "aec", "slots"])
@pytest.mark.parametrize("seed", BAD_SEEDS, ids=repr)
def test_bad_seed_is_an_env_error_naming_the_seed(kind, seed):
    env = _make(kind)
    with pytest.raises(EnvError) as e:
        env.reset(seed=seed)
    msg = one_line(e.value)
    assert f"reset(seed={seed!r})" in msg and "None or an integer >= 0" in msg


@pytest.mark.parametrize("kind", ["parallel", "single", "aec", "slots"])
def test_python_and_numpy_integer_seeds_are_the_same_seed(kind):
    def first_obs(seed):
        env = _make(kind)
        out = env.reset(seed=seed)
        if kind == "aec":
            return env.observe(env.agents[0])
        obs = out[0]
        return obs if kind == "single" else obs[sorted(obs)[0]]

    ref = first_obs(3)
    for seed in (np.int64(3), np.uint8(3), np.int32(3)):
        got = first_obs(seed)
        flat_ref = ref if isinstance(ref, np.ndarray) else np.concatenate(
            [np.ravel(ref[k]) for k in sorted(ref)])
        flat = got if isinstance(got, np.ndarray) else np.concatenate(
            [np.ravel(got[k]) for k in sorted(got)])
        np.testing.assert_array_equal(flat, flat_ref)


def test_single_agent_env_keeps_a_python_int_seed_for_gymnasium():
    env = SingleAgentEnv(synthetic(1))
    env.reset(seed=np.int64(7))
    a = env.np_random.random()
    env.reset(seed=7)
    assert env.np_random.random() == a


BAD_OPTIONS = [
    ({"scene": "x"}, "'scene': 'x'"),
    ({"scene": 1.5}, "'scene': 1.5"),
    ({"scene": -1}, "'scene': -1"),
    ({"scene": 2}, "'scene': 2"),  # two scenes: 0..1
    ({"scene": True}, "'scene': True"),
    ({"scene": None}, "'scene': None"),
    ({"scene": "1", "colour": "red"}, "'scene': '1'"),
    ([("scene", 1)], "must be a dict"),
    ("scene", "must be a dict"),
    (3, "must be a dict"),
]


@pytest.mark.parametrize("kind", ["parallel", "single", "aec", "slots"])
@pytest.mark.parametrize(("options", "says"), BAD_OPTIONS, ids=repr)
def test_bad_options_are_an_env_error_naming_the_option(kind, options, says):
    env = _make(kind)
    with pytest.raises(EnvError) as e:
        env.reset(options=options)
    msg = one_line(e.value)
    assert "reset(options=" in msg and says in msg
    if "'scene'" in says:
        assert "integer index in 0..1" in msg


@pytest.mark.parametrize("kind", ["parallel", "single", "aec", "slots"])
def test_unknown_option_keys_are_warned_about_once_and_ignored(kind):
    # not an error: PettingZoo's api_test and parallel_api_test reset with {"options": 1}
    import warnings

    env = _make(kind)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        env.reset(seed=0, options={"scene": 1, "colour": "red"})
    msgs = [str(x.message) for x in w if "unknown option" in str(x.message)]
    assert msgs == ["reset(options=...): unknown option(s) ['colour'] ignored; known: ['scene']"]
    inner = env.unwrapped if kind == "aec" else getattr(env, "par_env", env)
    assert inner.scene_index == 1


def test_a_refused_reset_changes_nothing():
    env = ThomasParallelEnv(synthetic(3), shuffle=True)
    env.reset(seed=4)
    before = (env.scene.scene_id, env.sim_state, env._rng.bit_generator.state, env._cursor)
    for kw in ({"seed": 9, "options": {"scene": "x"}}, {"seed": -9}, {"options": [1]}):
        with pytest.raises(EnvError):
            env.reset(**kw)
    assert (env.scene.scene_id, env.sim_state, env._rng.bit_generator.state,
            env._cursor) == before
    single = SingleAgentEnv(synthetic(2))
    single.reset(seed=1)
    rng_state = single.np_random.bit_generator.state
    with pytest.raises(EnvError):
        single.reset(seed=2, options={"scene": 7})
    assert single.np_random.bit_generator.state == rng_state


def test_good_options_still_pick_the_scene():
    scenes = synthetic(3)
    env = ThomasParallelEnv(scenes)
    for v in (2, np.int64(1), np.int16(0)):
        env.reset(options={"scene": v})
        assert env.scene is scenes[int(v)]
    env.reset(options={})
    env.reset(options=None)


# ------------------------------------------------------------------ 1. config fields

CONFIGS = (*COMPONENTS.values(), EnvConfig)


def _wrong_value(tp) -> object:
    """A value of the wrong type for the annotation ``tp``."""
    args = typing.get_args(tp)
    if tp is str or str in args:
        return 3.5
    return "x"


def _every_field():
    for cls in CONFIGS:
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            yield pytest.param(cls, f.name, _wrong_value(hints[f.name]),
                               id=f"{cls.__name__}.{f.name}")


@pytest.mark.parametrize(("cls", "name", "value"), list(_every_field()))
def test_every_config_field_of_the_wrong_type_is_a_config_error(cls, name, value):
    with pytest.raises(ConfigError) as e:
        cls(**{name: value})
    msg = one_line(e.value)
    assert f"{cls.__name__}.{name}={value!r}" in msg, msg


@pytest.mark.parametrize(("options", "says"), [
    ({"max_steps": "x"}, "EnvConfig.max_steps='x'; expected an integer or None"),
    ({"max_steps": 0}, "EnvConfig.max_steps=0; must be >= 1 or None"),
    ({"max_steps": True}, "EnvConfig.max_steps=True; expected an integer or None"),
    ({"max_steps": 2.0}, "EnvConfig.max_steps=2.0; expected an integer or None"),
    ({"start_step": -1}, "EnvConfig.start_step=-1; must be >= 0"),
    ({"shuffle": 1}, "EnvConfig.shuffle=1; expected a bool"),
    ({"background": None}, "EnvConfig.background=None; expected a string"),
    ({"dynamics": {"max_accel": "fast"}}, "DynamicsConfig.max_accel='fast'; expected a real"),
    ({"dynamics": {"max_accel": float("nan")}}, "DynamicsConfig.max_accel=nan"),
    ({"dynamics": {"normalize_actions": "yes"}}, "DynamicsConfig.normalize_actions='yes'"),
    ({"dynamics": {"nope": 1}}, "unknown dynamics option(s) ['nope']; known:"),
    ({"idm": {"delta_range": (4.0,)}}, "IDMConfig.delta_range=(4.0,); expected a tuple of 2"),
    ({"observation": {"num_modes": 2.5}}, "ObservationConfig.num_modes=2.5; expected an integer"),
    ({"observation": {"num_modes": 0}}, "ObservationConfig.num_modes=0; must be >= 1"),
    ({"reward": {"offroad_types": ("car", 1)}}, "RewardConfig.offroad_types=('car', 1)"),
    ({"scoring": {"metric": {"k": "6"}}}, "MetricConfig.k='6'; expected an integer"),
    ({"scoring": {"metric": {"miss": "radius3"}}}, "MetricConfig.miss='radius3'; choose one of"),
    ({"scoring": {"metric": {"nope": 1}}}, "unknown scoring.metric option(s) ['nope']; known:"),
    ({"scoring": {"metric": "boxes"}}, "ScoringConfig.metric='boxes'; expected a MetricConfig"),
    # the metric options moved from ScoringConfig into ScoringConfig.metric
    ({"scoring": {"k": 3}}, "(now ScoringConfig.metric.k: write scoring={'metric': {'k': 3}})"),
    ({"scoring": {"collision": "boxes", "miss": "radius2"}},
     "(now ScoringConfig.metric.collision, ScoringConfig.metric.miss: write "
     "scoring={'metric': {'collision': 'boxes', 'miss': 'radius2'}})"),
    ({"threads": "2"}, "EnvConfig.threads='2'; expected an integer or None"),
    ({"threads": -1}, "EnvConfig.threads=-1; must be a positive integer"),
], ids=repr)
def test_bad_env_options_name_the_field_the_value_and_what_is_allowed(options, says):
    with pytest.raises(ConfigError) as e:
        thomas_env.parallel_env(scenes=synthetic(1), **options)
    assert says in one_line(e.value)


def test_config_accepts_numpy_scalars_and_lists_and_stores_python_values():
    cfg = EnvConfig(max_steps=np.int64(5), shuffle=np.bool_(True),
                    dynamics=DynamicsConfig(max_accel=np.float32(4.0), max_speed=30),
                    reward=RewardConfig(offroad_types=["car", "truck"]),
                    idm=IDMConfig(delta_range=[3.5, 4.5]), controlled=[1, 2])
    assert type(cfg.max_steps) is int and cfg.shuffle is True
    assert type(cfg.dynamics.max_accel) is float and cfg.dynamics.max_speed == 30.0
    assert cfg.reward.offroad_types == ("car", "truck") and cfg.idm.delta_range == (3.5, 4.5)
    assert cfg.controlled == ("1", "2")
    hash(cfg)  # every field hashable (a list of offroad types used to break the statics cache)
    env = thomas_env.parallel_env(scenes=synthetic(1), reward={"offroad_types": ["car"]},
                                  max_steps=np.int64(3))
    env.reset(seed=0)
    steps = 0
    while env.agents:
        env.step(env.expert_actions())
        steps += 1
    assert steps == 3


def test_scoring_metric_options_are_given_nested_and_reach_the_metrics():
    from thomas_env.env.config import ScoringConfig
    from thomas_env.metrics import MetricConfig

    env = thomas_env.parallel_env(scenes=synthetic(1), scoring={"metric": {
        "k": np.int64(2), "collision": "boxes", "metrics": ["minADE", "SCR"]}})
    assert env.config.scoring.metric == MetricConfig(k=2, collision="boxes",
                                                     metrics=("minADE", "SCR"))
    assert env.config.scoring.future_steps == 30  # the other scoring fields keep their defaults
    _, infos = env.reset(seed=0)
    metrics = next(iter(infos.values()))["metrics"]
    assert set(metrics) == {"minADE", "SCR"}, metrics
    obj = thomas_env.parallel_env(scenes=synthetic(1), scoring=ScoringConfig(
        metric=MetricConfig(k=2, collision="boxes", metrics=("minADE", "SCR"))))
    assert obj.config == env.config


# ------------------------------------------------------------------ 2. read-only snapshots

def _arrays(obj, prefix):
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if isinstance(v, np.ndarray):
            yield f"{prefix}.{f.name}", v
        elif isinstance(v, tuple):
            for i, x in enumerate(v):
                if isinstance(x, np.ndarray):
                    yield f"{prefix}.{f.name}[{i}]", x


@pytest.mark.parametrize("start_step", [None, 0])  # full history, and padded before the log
def test_every_snapshot_array_is_read_only(start_step):
    from thomas_env.data import load_scenes

    scene = load_scenes(None, split="val", max_cases=1)[0]  # a scene with lanelets
    assert scene.lanes.num_lanelets
    st = core.reset(scene, np.random.default_rng(0), EnvConfig(start_step=start_step))
    for _ in range(3):
        snap = core.snapshot(st)
        arrays = [*_arrays(snap.history, "history"), *_arrays(snap.agents, "agents"),
                  *_arrays(snap.lanes, "lanes"),
                  ("tracks_to_predict", snap.tracks_to_predict),
                  ("interesting_agent", snap.interesting_agent)]
        assert len(arrays) > 2 * scene.lanes.num_lanelets
        writable = [name for name, a in arrays if a.flags.writeable]
        assert not writable, writable
        st = core.step(st, core.expert_actions(st))


class Vandal:
    """Writes into its snapshot (history, agents, lanes, targets), then predicts constant
    velocity; records which writes numpy refused."""

    name = "vandal"

    def __init__(self, catch: bool):
        self.catch = catch
        self.refused = []
        self.cv = make_predictor("constant-velocity-v0")

    def predict(self, snap: Snapshot) -> JointPrediction:
        writes = [
            lambda: snap.history.x.__setitem__((slice(None), -1), 1e6),
            lambda: snap.history.valid.__setitem__(slice(None), False),
            lambda: snap.history.timestamps_ms.__setitem__(0, -1),
            lambda: snap.agents.length.__setitem__(0, 99.0),
            lambda: snap.tracks_to_predict.__setitem__(slice(None), False),
            lambda: snap.lanes.centerlines.__setitem__(0, 0.0),
        ]
        for w in writes:
            try:
                w()
                self.refused.append(False)
            except ValueError as e:
                if not self.catch:
                    raise
                assert "read-only" in str(e)
                self.refused.append(True)
        return self.cv.predict(snap)


def _rollout(env, steps):
    obs, infos = env.reset(seed=0)
    out = [(obs, None, infos)]
    n = 0
    while env.agents and n < steps:
        obs, rew, term, trunc, infos = env.step(env.expert_actions())
        out.append((obs, rew, infos))
        n += 1
    return out, env.sim_state


@pytest.mark.parametrize("start_step", [None, 0])
def test_a_predictor_writing_into_its_snapshot_cannot_change_the_simulation(start_step):
    from thomas_env.data import load_scenes

    scene = load_scenes(None, split="val", max_cases=1)[0]
    vandal = Vandal(catch=True)
    got, st = _rollout(ThomasParallelEnv([scene], vandal, start_step=start_step), 40)
    ref, st_ref = _rollout(ThomasParallelEnv([scene], "constant-velocity-v0",
                                             start_step=start_step), 40)
    assert vandal.refused and all(vandal.refused)
    for name in ("x", "y", "yaw", "vx", "vy", "valid"):
        np.testing.assert_array_equal(getattr(st, name), getattr(st_ref, name))
    assert [m[2][a]["metrics"] for m in got for a in m[2]] == \
        [m[2][a]["metrics"] for m in ref for a in m[2]]
    # the logged scene itself is untouched
    fresh = load_scenes(None, split="val", max_cases=1)[0]
    for a, b in ((scene.agents.length, fresh.agents.length),
                 (scene.tracks_to_predict, fresh.tracks_to_predict),
                 (scene.lanes.centerlines, fresh.lanes.centerlines),
                 (scene.trajectory.x, fresh.trajectory.x)):
        np.testing.assert_array_equal(a, b)


def test_a_predictor_whose_write_raises_is_a_predictor_error_and_the_state_is_unchanged():
    scenes = synthetic(1)
    env = ThomasParallelEnv(scenes, Vandal(catch=False))
    with pytest.raises(PredictorError, match="read-only") as e:
        env.reset(seed=0)
    one_line(e.value)
    st = env.sim_state  # the reset state, before the predictor ran
    tr = scenes[0].trajectory
    keep = np.arange(tr.num_steps)[None, :] <= st.t
    np.testing.assert_array_equal(st.x, np.where(keep & tr.valid, tr.x, 0.0))
    np.testing.assert_array_equal(st.valid, keep & tr.valid)


def _hand_built_snapshot(state) -> Snapshot:
    """``core.snapshot`` as it was before it used ``Snapshot.from_scene`` (the reference)."""
    h = state.config.scoring.history_steps
    t = state.t
    lo = t - h + 1
    ts = state.scene.trajectory.timestamps_ms
    if lo >= 0:
        sl = slice(lo, t + 1)
        hist = Trajectory(x=state.x[:, sl], y=state.y[:, sl], yaw=state.yaw[:, sl],
                          vx=state.vx[:, sl], vy=state.vy[:, sl], valid=state.valid[:, sl],
                          timestamps_ms=ts[sl])
    else:
        pad = -lo
        dt_ms = int(round(state.scene.dt * 1000))

        def p(v, fill=0.0):
            return np.concatenate([np.full((v.shape[0], pad), fill, v.dtype), v[:, : t + 1]], 1)

        hist = Trajectory(
            x=p(state.x), y=p(state.y), yaw=p(state.yaw), vx=p(state.vx), vy=p(state.vy),
            valid=p(state.valid, False),
            timestamps_ms=np.concatenate(
                [int(ts[0]) - dt_ms * np.arange(pad, 0, -1), ts[: t + 1]]).astype(np.int64),
        )
    return Snapshot(agents=state.scene.agents, history=hist, lanes=state.scene.lanes,
                    tracks_to_predict=core.targets(state),
                    interesting_agent=state.scene.interesting_agent,
                    future_steps=state.config.scoring.future_steps, dt=state.scene.dt,
                    scene_id=state.scene.scene_id, step=t)


def _same_array(a, b, what):
    assert a.dtype == b.dtype and a.shape == b.shape, (what, a.dtype, b.dtype, a.shape, b.shape)
    np.testing.assert_array_equal(a, b, err_msg=what)


def _same_snapshot(a: Snapshot, b: Snapshot):
    for f in dataclasses.fields(Trajectory):
        _same_array(getattr(a.history, f.name), getattr(b.history, f.name), f"history.{f.name}")
    for name, x in _arrays(b.agents, "agents"):
        _same_array(dict(_arrays(a.agents, "agents"))[name], x, name)
    for name, x in _arrays(b.lanes, "lanes"):
        _same_array(dict(_arrays(a.lanes, "lanes"))[name], x, name)
    _same_array(a.tracks_to_predict, b.tracks_to_predict, "tracks_to_predict")
    _same_array(a.interesting_agent, b.interesting_agent, "interesting_agent")
    assert (a.future_steps, a.dt, a.scene_id, a.step) == (b.future_steps, b.dt, b.scene_id, b.step)


LONG = dict(num_agents=12, num_steps=140, with_pedestrian=True)


@pytest.mark.parametrize("cfg", [
    {},
    {"start_step": 0, "scoring": {"metric": {"collision": "boxes"}}},  # padded history, 9 steps
    {"start_step": 3, "scoring": {"targets": "present", "history_steps": 6}},
    {"controlled": "ego", "background": "idm"},
], ids=repr)
def test_snapshot_equals_the_hand_built_one_over_a_100_step_rollout(cfg):
    scene = synthetic_scene(seed=3, **LONG)
    seen = []

    def record(snap):
        seen.append(snap)
        return make_predictor("constant-velocity-v0").predict(snap)

    env = ThomasParallelEnv([scene], record, **cfg)
    env.reset(seed=0)
    for i in range(101):  # the reset and 100 steps
        if i:
            env.step(env.expert_actions())
        assert len(seen) == i + 1
        _same_snapshot(core.snapshot(env.sim_state), _hand_built_snapshot(env.sim_state))
        _same_snapshot(seen[-1], _hand_built_snapshot(env.sim_state))


@pytest.mark.parametrize("cfg", [{}, {"start_step": 0}], ids=repr)
def test_100_step_rollout_with_online_scoring_is_unchanged(cfg, monkeypatch):
    """Observations, rewards and online metrics equal those of the hand-built snapshot."""
    scene = synthetic_scene(seed=4, **LONG)

    def run():
        out, _ = _rollout(ThomasParallelEnv([scene], "constant-velocity-v0", **cfg), 100)
        return out, out[-1][2]

    new, new_last = run()
    with monkeypatch.context() as m:
        m.setattr(core, "snapshot", _hand_built_snapshot)
        old, old_last = run()
    assert len(new) == len(old) == 101
    scored = 0
    for (o1, r1, i1), (o2, r2, i2) in zip(new, old, strict=True):
        assert r1 == r2 and sorted(o1) == sorted(o2)
        for a in o1:
            for k in o1[a]:
                _same_array(o1[a][k], o2[a][k], f"{a}.{k}")
            assert i1[a]["metrics"] == i2[a]["metrics"]
            assert i1[a]["prediction"] == i2[a]["prediction"]
            scored += bool(i1[a]["metrics"])
    assert scored > 0
    summ = [i.get("episode_summary") for i in new_last.values()]
    assert summ == [i.get("episode_summary") for i in old_last.values()]


# ------------------------------------------------------------------ 3. gymnasium.make

def _fresh(code: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)


def _runs_in_a_fresh_interpreter(code: str) -> None:
    """``code`` (then ``print('ok')``) exits cleanly in a new interpreter."""
    r = _fresh(textwrap.dedent(code) + "print('ok')\n")
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr[-2000:]


def test_gymnasium_make_with_the_module_prefix_works_in_a_fresh_interpreter():
    _runs_in_a_fresh_interpreter("""
        import gymnasium, sys
        assert 'thomas_env' not in sys.modules
        env = gymnasium.make('thomas_env:thomas_env/SingleAgent-v0')
        obs, info = env.reset(seed=0)
        assert env.observation_space.contains(obs)
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        assert 'prediction' in info
        env = gymnasium.make('thomas_env:thomas_env/SingleAgent-v0', predictor=None,
                             max_steps=2, threads=1)
        import numpy as np
        env.reset(seed=np.int64(1))
    """)


def test_gymnasium_make_plain_id_after_import_and_refused_before():
    _runs_in_a_fresh_interpreter("""
        import gymnasium
        try:
            gymnasium.make('thomas_env/SingleAgent-v0')
            raise SystemExit('made before import')
        except gymnasium.error.NamespaceNotFound:
            pass
        import thomas_env
        env = gymnasium.make('thomas_env/SingleAgent-v0')
        env.reset(seed=0)
    """)


def test_import_thomas_env_stays_light():
    r = _fresh(
        "import sys\n"
        "import thomas_env\n"
        "heavy = [m for m in ('torch', 'highway_env', 'pettingzoo', 'matplotlib',\n"
        "                     'thomas_env.env.parallel_env', 'predictors') if m in sys.modules]\n"
        "print(heavy)\n")
    assert r.returncode == 0 and r.stdout.strip() == "[]", (r.stdout, r.stderr[-2000:])


# ------------------------------------------------------------------ 4. threads

def test_threads_option_is_applied_before_the_predictor_is_built(monkeypatch):
    calls = []
    real_make = pe_mod.make_predictor
    monkeypatch.setattr(pe_mod, "apply_threads", lambda n: calls.append(("threads", n)) or n)
    monkeypatch.setattr(pe_mod, "make_predictor",
                        lambda name: calls.append(("predictor", name)) or real_make(name))
    env = thomas_env.parallel_env(scenes=synthetic(1), threads=1)
    assert env.config.threads == 1
    assert calls == [("threads", 1), ("predictor", "constant-velocity-v0")]
    calls.clear()
    thomas_env.parallel_env(scenes=synthetic(1))  # None: the default for this machine
    assert calls[0] == ("threads", default_threads())
    calls.clear()
    thomas_env.parallel_env(scenes=synthetic(1), predictor=None, threads=2)
    assert calls == []  # no predictor, nothing to set


def test_threads_one_runs_and_sets_the_thread_environment(monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "7")
    env = thomas_env.parallel_env(scenes=synthetic(1), threads=1)
    obs, infos = env.reset(seed=0)
    assert all(i["prediction"] is not None for i in infos.values())
    env.step(env.expert_actions())
    assert os.environ["OMP_NUM_THREADS"] == "1"
    single = thomas_env.single_agent_env(scenes=synthetic(1), threads=1)
    single.reset(seed=0)


@pytest.mark.parametrize(("threads", "says"), [
    (-1, "EnvConfig.threads=-1; must be a positive integer"),
    ("2", "EnvConfig.threads='2'; expected an integer or None"),
    (1.5, "EnvConfig.threads=1.5; expected an integer or None"),
    (True, "EnvConfig.threads=True; expected an integer or None"),
])
def test_bad_threads_are_refused(threads, says):
    for make in (thomas_env.parallel_env, thomas_env.single_agent_env, thomas_env.env):
        with pytest.raises(ConfigError) as e:
            make(scenes=synthetic(1), threads=threads)
        assert says in one_line(e.value)


# ------------------------------------------------------------------ slot wrapper arguments

@pytest.mark.parametrize("num_slots", [0, "2", 1.5, True])
def test_bad_num_slots_is_a_config_error(num_slots):
    with pytest.raises(ConfigError) as e:
        slot_parallel_env(synthetic(1), num_slots=num_slots)
    assert f"num_slots={num_slots!r}; expected an integer >= 1" in one_line(e.value)


# ------------------------------------------------------------------ AEC on real data


@pytest.mark.parametrize("max_steps", [6, 20])
def test_aec_episode_where_a_track_enters_on_the_last_step(av2_scenario_dir, max_steps):
    """On the real AV2 scenario a track first appears at step 49 + max_steps for these
    max_steps: it enters already truncated, is not reported, and PettingZoo's AEC conversion
    (which failed with KeyError on it) and api_test run through."""
    from pettingzoo.test import api_test

    scenes = thomas_env.load_scenes(av2_scenario_dir)
    par = thomas_env.parallel_env(scenes=scenes, predictor=None, controlled="all",
                                  max_steps=max_steps)
    par.reset(seed=0)
    reported = set(par.agents)
    while par.agents:
        obs, _, term, trunc, _ = par.step(par.expert_actions())
        assert set(obs) == set(term) == set(trunc)
        reported |= set(obs)
        if not par.agents:
            break
    st = par.sim_state
    last_entrants = {str(i) for i in np.flatnonzero(
        st.controlled & st.valid[:, st.t] & ~st.scene.trajectory.valid[:, :st.t].any(1))}
    assert last_entrants and not last_entrants & reported  # there is one; it is not reported
    aec = thomas_env.env(scenes=scenes, predictor=None, controlled="all", max_steps=max_steps)
    aec.reset(seed=0)
    for a in aec.agent_iter():
        _, _, te, tr, _ = aec.last()
        aec.step(None if te or tr else aec.action_space(a).sample())
    api_test(thomas_env.env(scenes=scenes, predictor=None, controlled="all",
                            max_steps=max_steps), num_cycles=100)


@pytest.mark.parametrize("controlled", ["none", "late"])
def test_aec_reset_without_an_agent_is_an_env_error(av2_scenario_dir, controlled):
    from thomas_env.testing import check_env

    scenes = thomas_env.load_scenes(av2_scenario_dir)
    if controlled == "late":  # a track that enters after the start step
        tr = scenes[0].trajectory
        late = np.flatnonzero(~tr.valid[:, scenes[0].history_steps - 1]
                              & tr.valid[:, scenes[0].history_steps:].any(1))
        controlled = [str(scenes[0].agents.ids[late[0]])]
    aec = thomas_env.env(scenes=scenes, predictor=None, controlled=controlled)
    with pytest.raises(EnvError, match="no controlled agent present at reset") as e:
        aec.reset(seed=0)
    one_line(e.value)
    if controlled == "none":
        report = check_env(scenes=scenes, predictor=None, controlled="none", render=False,
                           steps=5, num_cycles=5)
        assert report["parallel_api_test"] == "passed"
        assert report["api_test"].startswith("skipped")
