"""Vector envs: N logged scenes stepped together, one predictor call per step for all N.

With a learned predictor in the loop the predictor dominates the step (THOMAS: about 30 ms per
scene on one CPU thread). :func:`vector_env` steps ``num_envs`` envs side by side and, at every
step, hands the predictor the N snapshots in one ``predict_batch`` call (THOMAS batches scenes),
instead of N ``predict`` calls.

Two layouts:

* ``layout="single"`` (default): a :class:`gymnasium.vector.VectorEnv` over N single-agent envs
  (:class:`~thomas_env.env.wrappers.SingleAgentEnv`: one controlled agent, the case's ego or
  the first one present, everything else background). Gymnasium's conventions:
  ``single_observation_space`` is the env's ``Dict``, ``observation_space`` the batched one
  (each entry ``(N, ...)``); actions ``(N, 2)``; rewards, terminations, truncations ``(N,)``;
  ``infos`` a dict of arrays with ``_key`` masks; autoreset in Gymnasium's ``NEXT_STEP`` mode
  (the step after an episode ends resets that env, ignores its action and returns reward 0).
* ``layout="slots"``: the multi-agent view, N :class:`~thomas_env.env.wrappers.SlotParallelEnv`
  with ``S = num_slots`` fixed agent slots each (flattened observations). A dict of arrays:
  ``reset() -> (obs (N, S, D) float32, infos)``; ``step(actions (N, S, 2)) -> (obs (N, S, D),
  rewards (N, S), terminations (N, S), truncations (N, S), infos)``, where
  ``infos["active"]`` (N, S) bool marks the slots bound to a live agent and ``infos["agent"]``
  (N, S) object the track id of each slot (None when empty). An env whose episode ended is reset
  on the next step (``NEXT_STEP``, as above).

Seeding: ``reset(seed=s)`` seeds env ``i`` with ``s + i`` and starts it at place
``i * len(scenes) // N`` of its scene cycle: the scenes in order, so the N envs start on
different scenes, or with ``shuffle=True`` a permutation drawn from the env's own seed, so two
envs may play the same scene at the same time. One predictor object, one list of scenes and the
statics computed on them are shared by the N envs. Outputs equal those of the N envs stepped
one by one with the same predictor (a test checks it), as long as the predictor's
``predict_batch`` equals its ``predict`` (the predictor contract,
:func:`thomas_env.testing.check_predictor`); the networks' float32 results depend slightly on
the batch (THOMAS's predicted positions within about 1e-5 m).

:func:`sb3_vec_env` adapts the single layout to stable-baselines3's ``VecEnv`` (``Dict``
observations: ``MultiInputPolicy``).
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space, concatenate, create_empty_array

from thomas_env.env import core
from thomas_env.env.parallel_env import DEFAULT_PREDICTOR, check_seed
from thomas_env.env.wrappers import SingleAgentEnv, SlotParallelEnv
from thomas_env.errors import ConfigError, EnvError
from thomas_env.predictor import checked_predict_batch

LAYOUTS = ("single", "slots")


def _check_num_envs(num_envs) -> int:
    if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
        raise ConfigError(f"num_envs must be an integer >= 1, got {num_envs!r}")
    return int(num_envs)


class _Batched:
    """The shared machinery: N sub-envs (each with a ``par_env``), reset/step in phases with
    one batched predictor call between them."""

    def _make_envs(self, cls, num_envs, scenes, predictor, *, first=None, **kw):
        """``num_envs`` envs of ``cls`` sharing one predictor, the scenes and their statics;
        ``first``: an env of ``cls`` already built with these arguments, used as the first."""
        first = cls(scenes, predictor, **kw) if first is None else first
        shared = first.par_env.predictor  # one predictor object for every env
        # the scenes are read once: every env gets the first one's, and their statics
        self.envs = [first] + [cls(first.par_env.scenes, shared, **kw)
                               for _ in range(num_envs - 1)]
        for e in self.envs[1:]:
            e.par_env._share_statics(first.par_env)
        self.predictor = shared
        self._pending_reset = np.zeros(num_envs, dtype=bool)

    def _predict(self, rows) -> None:
        """One batched prediction for the envs ``rows`` (after their begin phase)."""
        if self.predictor is None or not rows:
            for i in rows:
                self.envs[i].par_env._predict_and_score()
            return
        snaps = [core.snapshot(self.envs[i].par_env.sim_state) for i in rows]
        preds = checked_predict_batch(self.predictor, snaps)
        for i, pred in zip(rows, preds, strict=True):
            self.envs[i].par_env._predict_and_score(pred)

    def _reset_all(self, seed, options):
        n = len(self.envs)
        seed = check_seed(seed)
        nscenes = len(self.envs[0].par_env.scenes)
        for i, e in enumerate(self.envs):
            e.par_env._begin_reset(None if seed is None else seed + i, options,
                                   cursor=i * nscenes // n)
        self._predict(list(range(n)))
        self._pending_reset[:] = False
        return [e._after_reset(*e.par_env._end_reset()) for e in self.envs]

    def _step_all(self, per_env_actions):
        """``(kind, outputs)`` per env: ``"reset"`` for envs autoreset on this step."""
        n = len(self.envs)
        ctx = [None] * n
        for i, e in enumerate(self.envs):
            if self._pending_reset[i]:
                e.par_env._begin_reset(None, None)
            else:
                ctx[i] = e.par_env._begin_step(e._inner_actions(per_env_actions[i]))
        self._predict(list(range(n)))
        out = []
        for i, e in enumerate(self.envs):
            if self._pending_reset[i]:
                out.append(("reset", e._after_reset(*e.par_env._end_reset())))
            else:
                out.append(("step", e._after_step(*e.par_env._end_step(ctx[i]))))
        return out

    def close_extras(self, **kwargs) -> None:
        for e in getattr(self, "envs", ()):  # also when the constructor failed half way
            e.close()


class ThomasVectorEnv(_Batched, VectorEnv):
    """N single-agent envs with batched predictions (Gymnasium ``VectorEnv``; see the module
    docstring).

    Args:
        num_envs: N.
        scenes, predictor: as :class:`~thomas_env.env.parallel_env.ThomasParallelEnv` (one
            predictor object serves every env).
        agent: the controlled agent of each env (``"ego"`` or a track id).
        **cfg: :class:`~thomas_env.env.config.EnvConfig` fields.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int, scenes=None, predictor=DEFAULT_PREDICTOR, *,
                 agent: str = "ego", **cfg) -> None:
        self.num_envs = _check_num_envs(num_envs)
        self._make_envs(SingleAgentEnv, self.num_envs, scenes, predictor, agent=agent, **cfg)
        self.single_observation_space = self.envs[0].observation_space
        self.single_action_space = self.envs[0].action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._obs = create_empty_array(self.single_observation_space, self.num_envs)

    def _batch_obs(self, items):
        self._obs = concatenate(self.single_observation_space, items, self._obs)
        return _copy(self._obs)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Reset every env; returns the batched observation and infos (dict of arrays)."""
        outs = self._reset_all(seed, options)
        infos: dict = {}
        for i, (_, info) in enumerate(outs):
            infos = self._add_info(infos, info, i)
        return self._batch_obs([o for o, _ in outs]), infos

    def step(self, actions):
        """``actions`` (N, 2); returns ``(obs, rewards (N,), terminations (N,), truncations
        (N,), infos)`` with Gymnasium's next-step autoreset."""
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs, *self.single_action_space.shape):
            raise EnvError(f"actions must have shape ({self.num_envs}, "
                           f"{', '.join(map(str, self.single_action_space.shape))}), "
                           f"got {actions.shape}")
        outs = self._step_all(list(actions))
        obs, infos = [], {}
        rew = np.zeros(self.num_envs, dtype=np.float64)
        term = np.zeros(self.num_envs, dtype=bool)
        trunc = np.zeros(self.num_envs, dtype=bool)
        for i, (kind, out) in enumerate(outs):
            if kind == "reset":
                o, info = out
            else:
                o, rew[i], term[i], trunc[i], info = out
            obs.append(o)
            infos = self._add_info(infos, info, i)
        self._pending_reset = term | trunc
        return self._batch_obs(obs), rew, term, trunc, infos


class ThomasSlotVectorEnv(_Batched):
    """N fixed-slot multi-agent envs with batched predictions, as dicts of arrays (see the
    module docstring, ``layout="slots"``).

    Args:
        num_envs: N.
        scenes, predictor: as :class:`~thomas_env.env.parallel_env.ThomasParallelEnv`.
        num_slots: slots per env (default: the largest number of controlled agents present at
            the start step over the scenes).
        **cfg: :class:`~thomas_env.env.config.EnvConfig` fields.
    """

    def __init__(self, num_envs: int, scenes=None, predictor=DEFAULT_PREDICTOR, *,
                 num_slots: int | None = None, **cfg) -> None:
        self.num_envs = _check_num_envs(num_envs)
        first = SlotParallelEnv(scenes, predictor, num_slots=num_slots, flatten=True, **cfg)
        num_slots = first.num_slots
        self._make_envs(SlotParallelEnv, self.num_envs, first.par_env.scenes,
                        first.par_env.predictor, first=first, num_slots=num_slots,
                        flatten=True, **cfg)
        self.num_slots = num_slots
        self.slots = list(self.envs[0].possible_agents)
        space = self.envs[0].observation_space(self.slots[0])
        self.single_observation_space = space
        self.single_action_space = self.envs[0].action_space(self.slots[0])
        self.observation_space = spaces.Box(-np.inf, np.inf, (self.num_envs, num_slots,
                                                               space.shape[0]), np.float32)
        self.action_space = spaces.Box(
            np.broadcast_to(self.single_action_space.low, (self.num_envs, num_slots, 2)),
            np.broadcast_to(self.single_action_space.high, (self.num_envs, num_slots, 2)),
            dtype=self.single_action_space.dtype)

    def _pack(self, outs):
        n, s = self.num_envs, self.num_slots
        obs = np.zeros(self.observation_space.shape, np.float32)
        active = np.zeros((n, s), bool)
        agent = np.full((n, s), None, dtype=object)
        for i, env_obs in enumerate(outs):
            for j, slot in enumerate(self.slots):
                obs[i, j] = env_obs[slot]
                a = self.envs[i].slot_agent.get(slot)
                agent[i, j] = a
                active[i, j] = a is not None and a in self.envs[i].par_env.agents
        return obs, {"active": active, "agent": agent}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        outs = self._reset_all(seed, options)
        return self._pack([o for o, _ in outs])

    def step(self, actions):
        """``actions`` (N, S, 2); see the module docstring for the outputs."""
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs, self.num_slots, 2):
            raise EnvError(f"actions must have shape ({self.num_envs}, {self.num_slots}, 2), "
                           f"got {actions.shape}")
        per_env = [{slot: actions[i, j] for j, slot in enumerate(self.slots)}
                   for i in range(self.num_envs)]
        outs = self._step_all(per_env)
        n, s = self.num_envs, self.num_slots
        rew = np.zeros((n, s))
        term = np.zeros((n, s), bool)
        trunc = np.zeros((n, s), bool)
        obs_list = []
        for i, (kind, out) in enumerate(outs):
            if kind == "reset":
                obs_list.append(out[0])
                continue
            o, r, te, tr, _ = out
            obs_list.append(o)
            for j, slot in enumerate(self.slots):
                rew[i, j], term[i, j], trunc[i, j] = r[slot], te[slot], tr[slot]
        obs, infos = self._pack(obs_list)
        self._pending_reset = (term | trunc).any(axis=1)
        return obs, rew, term, trunc, infos

    def close(self) -> None:
        self.close_extras()


def vector_env(num_envs: int, scenes=None, predictor=DEFAULT_PREDICTOR, *,
               layout: str = "single", **cfg):
    """N envs stepped together with one predictor call per step (see the module docstring).

    Args:
        num_envs: N.
        scenes, predictor: as :func:`thomas_env.parallel_env`.
        layout: ``"single"`` (a Gymnasium ``VectorEnv`` of single-agent envs) or ``"slots"``
            (multi-agent, dicts of ``(N, S, ...)`` arrays).
        **cfg: env config fields (``agent=`` for ``single``, ``num_slots=`` for ``slots``).
    """
    if layout == "single":
        return ThomasVectorEnv(num_envs, scenes, predictor, **cfg)
    if layout == "slots":
        return ThomasSlotVectorEnv(num_envs, scenes, predictor, **cfg)
    raise ConfigError(f"layout must be one of {', '.join(LAYOUTS)}, got {layout!r}")


def _copy(obs):
    if isinstance(obs, dict):
        return {k: _copy(v) for k, v in obs.items()}
    return np.copy(obs)


def sb3_vec_env(venv: ThomasVectorEnv):
    """A stable-baselines3 ``VecEnv`` over ``venv`` (the ``rl`` extra): ``Dict`` observations
    for ``MultiInputPolicy``; on the step an episode ends, ``infos[i]["terminal_observation"]``
    holds its last observation and the returned observation is already the reset one (SB3's
    convention), and ``infos[i]["TimeLimit.truncated"]`` is set for truncations."""
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv

    class _SB3(VecEnv):
        def __init__(self, v: ThomasVectorEnv) -> None:
            self.venv = v
            super().__init__(v.num_envs, v.single_observation_space, v.single_action_space)
            self._actions = None
            self._seed = None

        def reset(self):
            obs, _ = self.venv.reset(seed=self._seed)
            self._seed = None
            return obs

        def seed(self, seed=None):
            self._seed = seed
            return [None if seed is None else seed + i for i in range(self.num_envs)]

        def step_async(self, actions) -> None:
            self._actions = np.asarray(actions, dtype=np.float32)

        def step_wait(self):
            v = self.venv
            obs, rew, term, trunc, _ = v.step(self._actions)
            done = term | trunc
            infos = [{} for _ in range(self.num_envs)]
            if done.any():
                # SB3 resets at once: run the next-step reset of the ended envs now
                rows = [i for i in range(self.num_envs) if done[i]]
                for i in rows:
                    infos[i]["terminal_observation"] = {k: val[i].copy() for k, val in
                                                        obs.items()}
                    infos[i]["TimeLimit.truncated"] = bool(trunc[i] and not term[i])
                    v.envs[i].par_env._begin_reset(None, None)
                v._predict(rows)
                for i in rows:
                    o, _ = v.envs[i]._after_reset(*v.envs[i].par_env._end_reset())
                    for k in obs:
                        obs[k][i] = o[k]
                v._pending_reset[rows] = False
            return obs, rew.astype(np.float32), done, infos

        def close(self) -> None:
            self.venv.close()

        def get_attr(self, attr_name, indices=None):
            return [getattr(self.venv.envs[i], attr_name) for i in self._idx(indices)]

        def set_attr(self, attr_name, value, indices=None) -> None:
            for i in self._idx(indices):
                setattr(self.venv.envs[i], attr_name, value)

        def env_method(self, method_name, *args, indices=None, **kwargs):
            return [getattr(self.venv.envs[i], method_name)(*args, **kwargs)
                    for i in self._idx(indices)]

        def env_is_wrapped(self, wrapper_class, indices=None):
            return [isinstance(self.venv.envs[i], wrapper_class) for i in self._idx(indices)]

        def _idx(self, indices):
            if indices is None:
                return range(self.num_envs)
            return [indices] if isinstance(indices, int) else list(indices)

    return _SB3(venv)


__all__ = ["LAYOUTS", "ThomasSlotVectorEnv", "ThomasVectorEnv", "sb3_vec_env", "vector_env"]
