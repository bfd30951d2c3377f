"""PettingZoo shell around the pure core: :class:`ThomasParallelEnv`, :func:`parallel_env`, AEC
:func:`env`.

::

    import thomas_env
    env = thomas_env.parallel_env()              # bundled validation scenes, constant velocity
    obs, infos = env.reset(seed=0)
    while env.agents:
        actions = {a: env.action_space(a).sample() for a in env.agents}
        obs, rewards, terms, truncs, infos = env.step(actions)

Agents. ``possible_agents`` are the track ids (strings) of every controlled agent that appears
during an episode of any of the env's scenes (with ``controlled="all"``: every track), fixed
when the env is built; ``agents`` are the controlled agents present now. Agents enter and leave
as the log says: an agent that the log shows for the first time appears in the step's dicts and
in ``agents``; one the log drops is truncated, with an all-zero observation (every mask 0) on
that last step, and never comes back. Background agents (``controlled``'s complement) are not
PettingZoo agents: they replay the log or drive by IDM. For a fixed set of agents present at
every step (SuperSuit, SB3) use :func:`thomas_env.env.wrappers.slot_parallel_env`.

Predictions. Every step (and at reset) the predictor is called once for the whole scene on a
:class:`~thomas_env.datatypes.Snapshot` of the *simulated* last 10 steps; the validated
:class:`~thomas_env.datatypes.JointPrediction` (a value-comparable subclass, so seeded runs
compare equal) is ``infos[agent]["prediction"]`` for every agent in the step's dicts and its
top modes are in the controlled agents' observations. ``predictor=None`` disables it
(``infos[agent]["prediction"]`` is then None).

Online scoring. Whenever the log holds the next ``ScoringConfig.future_steps`` steps, the
step's prediction is scored with :func:`thomas_env.metrics.build_inputs` and
:func:`~thomas_env.metrics.compute_metrics` (marginal and joint metrics, the configured collision
kernel); ``infos[agent]["metrics"]`` holds the step's values (``{}`` when not scored, None for a
metric that does not apply). When the episode ends (the log's end, or no controlled agent left
to act or to enter), ``infos[agent]["episode_summary"]`` holds the averages over the scored steps; the
same summary is :attr:`ThomasParallelEnv.episode_summary`.

Bad input raises :class:`~thomas_env.errors.EnvError` naming the agent, step and scene (wrong
shape or dtype, NaN, actions for agents not live, missing actions), or naming the argument of
``reset`` (a seed that is not None or an integer >= 0, options that are not a dict or
a scene index that is not an integer in range; an unknown option key is only warned about, as
PettingZoo's API test resets with one), :class:`~thomas_env.errors.ConfigError`
(a config field of the wrong type or out of range, see :mod:`thomas_env.env.config`) or
:class:`~thomas_env.errors.PredictorError` (a predictor that raises or returns a malformed
prediction, naming predictor, scene and step).
"""

from __future__ import annotations

import dataclasses
import functools
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec_wrapper
from pettingzoo.utils.wrappers import OrderEnforcingWrapper

from thomas_env.datatypes import JointPrediction, Scene
from thomas_env.env import core
from thomas_env.env import dynamics as dyn
from thomas_env.env import observations as obsmod
from thomas_env.env import rewards as rew
from thomas_env.env.config import EnvConfig, build_config
from thomas_env.errors import ConfigError, EnvError
from thomas_env.predictor import (
    Predictor,
    checked_predict_batch,
    make_predictor,
    place_predictor,
    predictor_from_function,
)
from thomas_env.threads import apply_threads, resolve_threads

DEFAULT_PREDICTOR = "constant-velocity-v0"


class InfoPrediction(JointPrediction):
    """A :class:`JointPrediction` that compares by value (arrays equal), so the infos of two
    seeded runs compare equal (Gymnasium's and PettingZoo's determinism checks)."""

    __hash__ = None  # type: ignore[assignment]

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, JointPrediction):
            return NotImplemented
        for f in dataclasses.fields(JointPrediction):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if a is None or b is None:
                if a is not b:
                    return False
            elif not np.array_equal(a, b):
                return False
        return True

    @classmethod
    def of(cls, p: JointPrediction) -> InfoPrediction:
        return cls(**{f.name: getattr(p, f.name) for f in dataclasses.fields(JointPrediction)})


#: The keys ``reset(options=...)`` knows.
RESET_OPTIONS = ("scene",)


def _is_int(v: object) -> bool:
    """A Python or numpy integer, not a bool."""
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def check_seed(seed: object) -> int | None:
    """``seed`` as ``reset`` takes it: None, or an integer >= 0 (Python or numpy, what
    Gymnasium and PettingZoo accept), returned as a Python int.

    Raises:
        EnvError: anything else (a string, a float, a bool, a negative integer).
    """
    if seed is None:
        return None
    if not _is_int(seed) or seed < 0:
        got = "a negative integer" if _is_int(seed) else f"a {type(seed).__name__}"
        raise EnvError(f"reset(seed={seed!r}): the seed must be None or an integer >= 0 "
                       f"(Python or numpy), got {got}")
    return int(seed)


@functools.cache
def _bundled_scenes(root: str, split: str) -> tuple[Scene, ...]:
    from thomas_env.data import select_scenes

    # shared by every env of the process: read-only, so that writing into env.scene's arrays
    # raises instead of changing the scenes of every other env
    lanes: dict = {}
    return tuple(_readonly_scene(s, lanes) for s in select_scenes(root, split=split))


def _readonly_scene(scene: Scene, lanes: dict) -> Scene:
    """``scene`` with read-only views of its trajectory's, agents' and lane graph's arrays and
    of its masks. ``lanes``: the read-only lane graphs made so far, by ``id`` of the original
    (the scenes of one map share one graph, and so its cached polygons)."""
    from thomas_env.datatypes.prediction import _readonly, _readonly_array

    ro = lanes.get(id(scene.lanes))
    if ro is None:
        ro = lanes[id(scene.lanes)] = _readonly(scene.lanes)
    return dataclasses.replace(scene, trajectory=_readonly(scene.trajectory),
                               agents=_readonly(scene.agents), lanes=ro,
                               tracks_to_predict=_readonly_array(scene.tracks_to_predict),
                               interesting_agent=_readonly_array(scene.interesting_agent))


def default_scenes(split: str = "val") -> tuple[Scene, ...]:
    """The bundled default scenes of ``split`` (:func:`thomas_env.data.select_scenes` of
    :func:`~thomas_env.data.default_data_dir`), read once per process and data folder.

    The one process-wide cache of the env layer, on purpose: every env built without
    ``scenes`` (the quickstart, ``gymnasium.make``, the tests) shares the same immutable tuple
    of frozen scenes, and building one takes milliseconds instead of reading the files again
    (about 0.2 to 0.5 s for the 600 val scenes, 1.6 s for the 6,000 train scenes).
    """
    from thomas_env.data import default_data_dir

    return _bundled_scenes(str(default_data_dir()), split)


def resolve_scenes(scenes, split: str = "val") -> list[Scene]:
    """``None`` (bundled default data, ``split``: :func:`default_scenes`), a path
    (:func:`thomas_env.data.select_scenes`), a Scene or a sequence of Scenes, as a new list.
    """
    if scenes is None:
        out = list(default_scenes(split))
    elif isinstance(scenes, (str, Path)):
        from thomas_env.data import select_scenes

        out = select_scenes(scenes, split=split)
    elif isinstance(scenes, Scene):
        out = [scenes]
    elif isinstance(scenes, Sequence):
        out = list(scenes)
        bad = [i for i, s in enumerate(out) if not isinstance(s, Scene)]
        if bad:
            raise ConfigError(f"scenes[{bad[0]}] is a {type(out[bad[0]]).__name__}, not a Scene")
    else:
        raise ConfigError(f"scenes must be None, a path, a Scene or a list of Scenes, "
                          f"got {type(scenes).__name__}")
    if not out:
        raise ConfigError(f"no scenes to run (from {scenes!r})")
    return out


def resolve_predictor(predictor) -> Predictor | None:
    """An id (``"constant-velocity-v0"``), a :class:`Predictor`, a function or None."""
    if predictor is None:
        return None
    if isinstance(predictor, str):
        return make_predictor(predictor)
    if isinstance(predictor, Predictor) or hasattr(predictor, "predict"):
        return predictor
    if callable(predictor):
        return predictor_from_function(predictor)
    raise ConfigError(f"predictor must be an id, a Predictor, a function or None, "
                      f"got {type(predictor).__name__}")


class ThomasParallelEnv(ParallelEnv):
    """Multi-agent driving env over logged scenes, with a predictor scored online.

    Args:
        scenes: None (bundled default scenes of ``split``), a path for
            :func:`thomas_env.load_scenes`, a :class:`Scene` or a list of them. Resets cycle
            through them (in order, or a seeded permutation with ``shuffle=True``);
            ``reset(options={"scene": i})`` picks one.
        predictor: predictor id, :class:`Predictor`, function ``snapshot -> JointPrediction``
            or None (no predictions; fastest).
        config: :class:`EnvConfig`; ``**options`` override its fields (``threads=1``: torch
            threads of the predictor, set before it is built).
        render_mode: None, ``"rgb_array"`` or ``"human"``.
        split: split of the bundled data when ``scenes`` is None or a path.
    """

    metadata = {
        "name": "thomas_env_v0",
        "render_modes": ["rgb_array", "human"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(self, scenes=None, predictor=DEFAULT_PREDICTOR, *, config: EnvConfig | None = None,
                 render_mode: str | None = None, split: str = "val", **options) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(f"render_mode={render_mode!r}; choose one of "
                              f"{self.metadata['render_modes']} or None")
        self.config = build_config(config, **options)
        self.scenes = resolve_scenes(scenes, split)
        # scene index -> (scene, its statics under self.config), filled by each scene's first
        # episode (the scene is kept to notice a scene replaced in self.scenes)
        self._statics: dict[int, tuple[Scene, core.SceneStatics]] = {}
        if predictor is not None:  # torch threads before a learned predictor is built or used
            apply_threads(resolve_threads(self.config.threads))
        self.predictor = place_predictor(resolve_predictor(predictor),
                                         self.config.predictor_device,
                                         self.config.predictor_precision)
        if self.config.background == "predictor" and self.predictor is None:
            raise ConfigError("background='predictor' needs a predictor (the background "
                              "follows its most probable joint mode)")
        self.render_mode = render_mode
        self._obs_space = obsmod.observation_space(self.config.observation)
        self._obs_work = obsmod._Workspace()  # scratch of build_observations, step to step
        low, high = dyn.action_bounds(self.config.dynamics)
        self._act_space = spaces.Box(low, high, shape=(2,), dtype=np.float32)
        self._rng = np.random.default_rng()
        self._order = np.arange(len(self.scenes))
        self._cursor = 0
        self._cycle_started = False  # the scene order is drawn on the first reset
        self._state: core.State | None = None
        self._prediction: JointPrediction | None = None
        self._metrics: dict = {}
        self._scored: list[dict] = []
        self.episode_summary: dict | None = None
        self._viewer = None
        self.agents: list[str] = []
        seen: dict[str, None] = {}
        for sc in self.scenes:
            seen.update(dict.fromkeys(self._episode_agents_of(sc)))
        self.possible_agents = list(seen)

    # ------------------------------------------------------------------ spaces

    def observation_space(self, agent: str) -> spaces.Dict:
        """The (shared, cached) Dict observation space; the same object for every agent."""
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Box:
        """The (shared, cached) (2,) Box action space (see :class:`DynamicsConfig`)."""
        return self._act_space

    # ------------------------------------------------------------------ properties

    @property
    def sim_state(self) -> core.State:
        """The core :class:`~thomas_env.env.core.State` (after :meth:`reset`)."""
        if self._state is None:
            raise EnvError("call reset() first")
        return self._state

    @property
    def scene(self) -> Scene:
        """The current episode's logged scene."""
        return self.sim_state.scene

    @property
    def last_prediction(self) -> JointPrediction | None:
        """The joint prediction of the current step."""
        return self._prediction

    @property
    def last_metrics(self) -> dict:
        """The current step's online scores (``{}`` when the step is not scored)."""
        return self._metrics

    @property
    def episode_over(self) -> bool:
        """True once the log's end (or ``max_steps``) is reached."""
        return self._state is None or self._state.done

    def state(self) -> Scene:
        """The global scene as simulated so far (steps after the current one invalid)."""
        return self.sim_state.to_scene()

    def expert_actions(self) -> dict[str, np.ndarray]:
        """Actions (float32, the action space's units) that bring every live agent to its
        logged position at the next step (inverse dynamics)."""
        st = self.sim_state
        act = core.expert_actions(st).astype(np.float32)
        index = self._index
        return dict(zip(self.agents, act[[index[a] for a in self.agents]], strict=True))

    # ------------------------------------------------------------------ episode

    def _episode_agents_of(self, scene: Scene) -> list[str]:
        cfg = self.config
        start = scene.current_step if cfg.start_step is None else cfg.start_step
        start = min(max(start, 0), scene.num_steps - 1)
        end = scene.num_steps - 1 if cfg.max_steps is None else min(
            scene.num_steps - 1, start + cfg.max_steps)
        # an agent that first appears on the episode's last step never acts and is never
        # reported (see _end_step): not a possible agent either
        appear = scene.trajectory.valid[:, start: max(end, start + 1)].any(1)
        try:
            ctrl = core._controlled_mask(scene, cfg, scene.trajectory.valid[:, start])
        except EnvError:
            return []
        return [str(i) for i in scene.agents.ids[appear & ctrl]]

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start an episode on the next scene; returns ``(observations, infos)``.

        Args:
            seed: None, or an integer >= 0 (Python or numpy): re-seeds the env's generator and
                restarts the scene cycle.
            options: None or a dict; ``{"scene": i}`` picks scene ``i`` of :attr:`scenes`
                (an integer in ``0 .. len(scenes) - 1``). No other key is known: other keys
                are ignored with a ``UserWarning`` (PettingZoo's API test passes one).

        Raises:
            EnvError: a bad seed, options that are not a dict or a scene index that is not an
                integer in range (checked before anything changes).
        """
        self._begin_reset(seed, options)
        self._predict_and_score()
        return self._end_reset()

    # The phases of reset and step, so that a vector env (thomas_env.env.vector) can advance
    # many envs, predict for all of them in one batch, then finish each: begin -> prediction
    # (_predict_and_score, or _predict_and_score(pred) with a batched one) -> end.

    def _begin_reset(self, seed, options, cursor: int = 0) -> None:
        """``cursor``: where a seeded reset, or the first reset, starts in the scene cycle (a
        vector env starts its N envs at different places). An unseeded first reset draws the
        ``shuffle`` permutation from fresh entropy (it used to leave the scenes in order)."""
        seed = check_seed(seed)
        idx = self._check_options(options)
        if seed is not None or not self._cycle_started:
            # unseeded: fresh entropy here, not the generator made in __init__, which copies
            # of the env (SuperSuit's concat_vec_envs pickles it) would all share
            self._rng = np.random.default_rng(seed)
            n = len(self.scenes)
            self._order = self._rng.permutation(n) if self.config.shuffle else np.arange(n)
            self._cursor = cursor
            self._cycle_started = True
        if idx is None:
            idx = int(self._order[self._cursor % len(self._order)])
            self._cursor += 1
        scene = self.scenes[idx]
        self.scene_index = idx
        self._state = core.reset(scene, self._rng, self.config, self._statics_of(idx))
        self._ids = [str(i) for i in scene.agents.ids]
        self._index = {a: i for i, a in enumerate(self._ids)}
        self._scored = []
        self.episode_summary = None

    def _statics_of(self, idx: int) -> core.SceneStatics:
        """:func:`core.scene_statics` of scene ``idx``, computed on its first episode and kept
        for the env's life."""
        kept = self._statics.get(idx)
        scene = self.scenes[idx]
        if kept is None or kept[0] is not scene:
            kept = self._statics[idx] = (scene, core.scene_statics(scene, self.config))
        return kept[1]

    def _share_statics(self, other: ThomasParallelEnv) -> None:
        """Keep the statics in ``other``'s store from now on, when both envs play the same
        scenes under the same config (a vector env's N envs then compute each scene's once)."""
        if other.config == self.config and len(other.scenes) == len(self.scenes) and all(
                a is b for a, b in zip(other.scenes, self.scenes, strict=True)):
            self._statics = other._statics

    def _end_reset(self):
        live = np.flatnonzero(self._state.acting)
        self.agents = [self._ids[i] for i in live]
        obs = self._observe(live)
        infos = self._infos(live.tolist())
        return obs, infos

    def _check_options(self, options) -> int | None:
        """The scene index of ``reset``'s ``options`` (None: the next one of the cycle)."""
        if options is None:
            return None
        if not isinstance(options, Mapping):
            raise EnvError(f"reset(options={options!r}): options must be a dict (or None), "
                           f"got a {type(options).__name__}")
        idx = None
        if "scene" in options:
            v, n = options["scene"], len(self.scenes)
            if not _is_int(v) or not 0 <= v < n:
                raise EnvError(f"reset(options={{'scene': {v!r}}}): the scene must be an "
                               f"integer index in 0..{n - 1} ({n} scenes)")
            idx = int(v)
        unknown = [k for k in options if k not in RESET_OPTIONS]
        if unknown:
            # a warning, not an error: PettingZoo's api_test / parallel_api_test (and so
            # thomas_env.testing.check_env) reset with options={"options": 1} and expect it
            # to be accepted
            warnings.warn(f"reset(options=...): unknown option(s) {unknown} ignored; known: "
                          f"{list(RESET_OPTIONS)}", UserWarning, stacklevel=3)
        return idx

    def step(self, actions: Mapping[str, np.ndarray]):
        """One 0.1 s step for every agent; returns ``(obs, rewards, terminations,
        truncations, infos)`` keyed by the agents that acted and the ones that entered."""
        ctx = self._begin_step(actions)
        self._predict_and_score()
        return self._end_step(ctx)

    def _begin_step(self, actions) -> tuple:
        st = self.sim_state
        dense = self._check_actions(actions, st)
        prev = list(self.agents)
        self._state = core.step(st, dense)
        return st, prev

    def _end_step(self, ctx: tuple):
        st, prev = ctx
        new = self._state
        ids = self._ids
        # agents that appear on this step; one that is already done (it enters on the
        # episode's last step, or collides as it appears) never gets to act, and is not
        # reported: PettingZoo's AEC conversion keys the dead agents it steps by their last
        # action, and would fail on it
        entered = np.flatnonzero(new.seen & ~st.seen & new.controlled
                                 & ~new.terminated & ~new.truncated)
        prev_idx = [self._index[a] for a in prev]
        keys_list = prev_idx + entered.tolist()
        keys_idx = np.asarray(keys_list, dtype=np.int64)
        keys = [ids[i] for i in keys_list]
        present = new.valid[keys_idx, new.t] if keys_idx.size else np.zeros(0, bool)
        obs = self._observe(keys_idx[present])
        if not present.all():
            for i in keys_idx[~present]:
                obs[ids[i]] = obsmod.empty_observation(self._obs_space)
        r = rew.reward(new.progress, new.collided, new.offroad, new.accel, new.lat_accel,
                       new.jerk, self.config.reward).tolist()
        # the agents that acted are the first len(prev) keys; the others just entered
        n_prev = len(prev_idx)
        rewards = {keys[j]: (r[i] if j < n_prev else 0.0) for j, i in enumerate(keys_list)}
        term_l, trunc_l = new.terminated.tolist(), new.truncated.tolist()
        terms = {keys[j]: term_l[i] for j, i in enumerate(keys_list)}
        truncs = {keys[j]: trunc_l[i] for j, i in enumerate(keys_list)}
        self.agents = [a for a in keys if not (terms[a] or truncs[a])]
        infos = self._infos(keys_list)
        if self.episode_summary is None and self._ended(new):
            self.episode_summary = self._summary()
            for a in keys:
                infos[a]["episode_summary"] = self.episode_summary
        return obs, rewards, terms, truncs, infos

    def _ended(self, st: core.State) -> bool:
        if st.done:
            return True
        if self.agents or self.config.controlled == "none":
            return False
        future = st.scene.trajectory.valid[:, st.t + 1: st.end + 1].any(1)
        return not (st.controlled & ~st.seen & future).any()

    def _check_actions(self, actions, st: core.State) -> np.ndarray:
        scene_id = st.scene.scene_id
        if not isinstance(actions, Mapping):
            raise EnvError(f"actions must be a dict agent -> action, got {type(actions).__name__}",
                           step=st.t, scene=scene_id)
        live = set(self.agents)
        for k in actions:
            if k not in live:
                why = "is not an agent of this scene" if k not in self._index else "is not live"
                raise EnvError(f"action for agent {k!r}, which {why}", agent=str(k), step=st.t,
                               scene=scene_id)
        dense = np.zeros((st.num_agents, 2), np.float64)
        agents = self.agents
        if len(actions) == len(agents):
            # the common case, checked in bulk: every value a (2,) array of one real dtype
            # (expert_actions, action_space.sample); anything else, or a non-finite value,
            # goes through the one-by-one checks below, which raise the same errors
            try:
                vals = [actions[a] for a in agents]
            except KeyError:
                vals = None
            if vals:
                dt = getattr(vals[0], "dtype", None)
                if dt is not None and dt.kind in "fiu" and all(
                        type(v) is np.ndarray and v.dtype == dt and v.shape == (2,)
                        for v in vals):
                    arr = np.stack(vals)
                    if np.isfinite(arr).all():
                        index = self._index
                        dense[[index[a] for a in agents]] = arr
                        return dense
        for a in agents:
            if a not in actions:
                raise EnvError("no action for a live agent", agent=a, step=st.t, scene=scene_id)
            v = actions[a]
            arr = np.asarray(v)
            if arr.dtype.kind not in "fiu":
                raise EnvError(f"action dtype {arr.dtype} is not a real number type",
                               agent=a, step=st.t, scene=scene_id)
            if arr.shape != (2,):
                raise EnvError(f"action shape {arr.shape}, expected (2,)", agent=a, step=st.t,
                               scene=scene_id)
            if not np.isfinite(arr).all():
                raise EnvError(f"action {arr.tolist()} is not finite", agent=a, step=st.t,
                               scene=scene_id)
            dense[self._index[a]] = arr
        return dense

    # ------------------------------------------------------------------ predictions

    def action_towards(self, agent: str, xy) -> np.ndarray:
        """The action (float32, the action space's units) that brings ``agent`` as close as
        the dynamics allow to ``xy`` (2,) [m] at the next step (inverse dynamics): how a
        planner executes the first point of a plan."""
        st = self.sim_state
        if agent not in self.agents:
            raise EnvError(f"agent {agent!r} is not live at this step", agent=str(agent),
                           step=st.t, scene=st.scene.scene_id)
        target = np.zeros((st.num_agents, 2))
        i = self._index[agent]
        target[i] = np.asarray(xy, dtype=np.float64).reshape(2)
        ok = np.zeros(st.num_agents, dtype=bool)
        ok[i] = True
        return core.actions_towards(st, target, ok)[i].astype(np.float32)

    def predict_conditional(self, agent: str, plan, yaw=None) -> JointPrediction:
        """What the others will do if ``agent`` follows ``plan``: the predictor's joint forecast
        at the current step with ``agent``'s future given (conditional prediction). The env is
        not advanced and nothing is scored or recorded.

        Args:
            agent: a live agent (usually a controlled one asking about its candidate plans).
            plan: (T, 2) positions [m] in the scene frame at the next T steps, T the scoring
                horizon (``scoring.future_steps``, 30 by default).
            yaw: optional (T,) headings [rad] along the plan.

        Returns:
            The :class:`JointPrediction` (the agent's own forecast is the plan).

        Raises:
            EnvError: an agent that is not live, a plan of the wrong shape or with non-finite
                values, no predictor.
            PredictorError: a predictor without ``supports_condition``.
        """
        from thomas_env.datatypes import Condition
        from thomas_env.errors import PredictorError

        st = self.sim_state
        if self.predictor is None:
            raise EnvError("predict_conditional needs a predictor (the env has none)",
                           scene=st.scene.scene_id)
        if agent not in self.agents:
            raise EnvError(f"agent {agent!r} is not live at this step (live: "
                           f"{', '.join(self.agents[:10])}{' ...' if len(self.agents) > 10 else ''})",
                           agent=str(agent), step=st.t, scene=st.scene.scene_id)
        horizon = st.config.scoring.future_steps
        try:
            cond = Condition(agent=self._index[agent], xy=np.asarray(plan, dtype=np.float64),
                             yaw=None if yaw is None else np.asarray(yaw, dtype=np.float64))
            cond.validate(st.num_agents, horizon)
        except (TypeError, ValueError) as e:
            raise EnvError(f"plan must be a (T, 2) array of numbers ({e})", agent=agent,
                           step=st.t) from None
        except PredictorError as e:
            raise EnvError(f"{e.message} (T = scoring.future_steps = {horizon})", agent=agent,
                           step=st.t, scene=st.scene.scene_id) from None
        pred, = checked_predict_batch(self.predictor, [core.snapshot(st, cond)], batch=False)
        return pred

    def _predict_and_score(self, pred: JointPrediction | None = None) -> None:
        """The step's prediction (``pred`` when a vector env predicted it in a batch, else one
        checked call) and its online scores."""
        st = self._state
        self._metrics = {}
        if self.predictor is None:
            self._prediction = None
            return
        if pred is None:
            pred, = checked_predict_batch(self.predictor, [core.snapshot(st)], batch=False)
        self._prediction = InfoPrediction.of(pred)
        if st.config.background == "predictor" and (
                st.plan is None or st.t - st.plan_step >= st.config.replan_every):
            self._state = st = core.with_plan(st, pred)
        if core.scorable(st):
            self._metrics = core.score_prediction(st, self._prediction)
            self._scored.append(self._metrics)

    def _summary(self) -> dict:
        names: list[str] = []
        for m in self._scored:
            names.extend(k for k in m if k not in names)
        means = {}
        for n in names:
            vals = [m[n] for m in self._scored if m.get(n) is not None]
            means[n] = float(np.mean(vals)) if vals else None
        st = self._state
        return {"metrics": means, "steps_scored": len(self._scored),
                "steps": st.episode_steps, "scene": st.scene.scene_id}

    # ------------------------------------------------------------------ obs / infos

    def _observe(self, rows: np.ndarray) -> dict[str, dict[str, np.ndarray]]:
        rows = np.asarray(rows, dtype=np.int64)
        if rows.size == 0:
            return {}
        batch = obsmod.build_observations(self._state, rows, self._prediction,
                                          self.config.observation, workspace=self._obs_work)
        ids = self._ids
        out = {ids[r]: {} for r in rows.tolist()}
        per_agent = list(out.values())
        # list(v) splits v into its rows (the same views as v[j]) in one C loop; the agents'
        # dicts are filled key by key (fewer Python-level tuples than zipping rows)
        for name, v in batch.items():
            for d, row in zip(per_agent, list(v), strict=True):
                d[name] = row
        return out

    def _infos(self, rows: list[int]) -> dict[str, dict]:
        """``{agent: self._info(i)}`` for the agent indices ``rows`` (one pass)."""
        st = self._state
        pred, metrics, t, scene = self._prediction, self._metrics, st.t, st.scene.scene_id
        col, off = st.collided.tolist(), st.offroad.tolist()
        ids = self._ids
        return {ids[i]: {"prediction": pred, "agent_index": i, "metrics": metrics, "step": t,
                         "scene": scene, "collided": col[i], "offroad": off[i]} for i in rows}

    def _info(self, i: int) -> dict:
        st = self._state
        return {
            "prediction": self._prediction,
            "agent_index": i,
            "metrics": self._metrics,
            "step": st.t,
            "scene": st.scene.scene_id,
            "collided": bool(st.collided[i]),
            "offroad": bool(st.offroad[i]),
        }

    # ------------------------------------------------------------------ rendering

    def render(self):
        """``"rgb_array"``: an (H, W, 3) uint8 frame; ``"human"``: draws in a window, None."""
        if self.render_mode is None:
            warnings.warn("render() called without a render_mode; pass render_mode= to the env",
                          stacklevel=2)
            return None
        # the one import against the layer order (env <- viz), kept lazy: PettingZoo's render
        # contract puts frames in the env, and thomas_env.viz.scene depends on datatypes only,
        # so there is no cycle; matplotlib is only loaded when a frame is drawn
        from thomas_env.viz import render_frame, show_frame

        st = self.sim_state
        frame = render_frame(st.to_scene(), st.t, prediction=self._prediction,
                             controlled=st.controlled,
                             num_modes=self.config.observation.num_modes,
                             history_steps=self.config.observation.history_steps,
                             title=f"{st.scene.scene_id}  t={st.t}")
        if self.render_mode == "rgb_array":
            return frame
        self._viewer = show_frame(frame, self._viewer)
        return None

    def close(self) -> None:
        """Close the human-mode window, if any."""
        if self._viewer is not None:
            from thomas_env.viz import close_viewer

            close_viewer(self._viewer)
            self._viewer = None


def parallel_env(scenes=None, predictor=DEFAULT_PREDICTOR, **cfg) -> ThomasParallelEnv:
    """The PettingZoo ParallelEnv; see :class:`ThomasParallelEnv` for the arguments."""
    return ThomasParallelEnv(scenes, predictor, **cfg)


class _AECEnv(parallel_to_aec_wrapper):
    """PettingZoo's ``parallel_to_aec_wrapper`` of the env, with a clear error where its agent
    cycle cannot start: no controlled agent present at reset."""

    def reset(self, seed=None, options=None):
        try:
            super().reset(seed=seed, options=options)
        except ZeroDivisionError:  # PettingZoo's AgentSelector over no agents
            if self.env.agents:
                raise
            st = self.env.sim_state
            raise EnvError(
                f"the AEC env has no controlled agent present at reset (controlled="
                f"{self.env.config.controlled!r}): PettingZoo's AEC cycle needs an agent to "
                "step. Use thomas_env.parallel_env for log replay (controlled='none') and for "
                "agents that enter later", step=st.t, scene=st.scene.scene_id) from None


def env(scenes=None, predictor=DEFAULT_PREDICTOR, **cfg):
    """The PettingZoo AEC env (:func:`pettingzoo.utils.conversions.parallel_to_aec` of
    :func:`parallel_env`).

    PettingZoo's AEC cycle steps the agents present: ``reset`` raises :class:`EnvError` when no
    controlled agent is present (``controlled="none"``, or only agents that enter later), and
    the episode ends for AEC once no agent is left, even if others enter later (the parallel
    env keeps stepping until they have)."""
    return OrderEnforcingWrapper(_AECEnv(parallel_env(scenes, predictor, **cfg)))
