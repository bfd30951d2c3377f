"""Wrappers: a Gymnasium single-agent env and a fixed-slot parallel env for SuperSuit / SB3.

:func:`single_agent_env` -- one controlled agent (the case's ego by default), everything else
background (log replay or IDM); a :class:`gymnasium.Env` with the same Dict observation and
(2,) Box action as the parallel env. It passes :func:`gymnasium.utils.env_checker.check_env`.
Training stable-baselines3 PPO on it, with the predictions in the observation::

    import thomas_env
    from stable_baselines3 import PPO

    env = thomas_env.single_agent_env(dynamics={"normalize_actions": True})
    model = PPO("MultiInputPolicy", env, n_steps=512, batch_size=128, verbose=1)
    model.learn(total_timesteps=20_000)

:func:`slot_parallel_env` -- SuperSuit's vector envs need the same agents at every step of an
episode (``pettingzoo_env_to_vec_env_v1`` asserts ``agents == possible_agents``). Tracks enter
and leave, so this wrapper exposes ``num_slots`` fixed agents ``slot_0 .. slot_{n-1}``: at
reset slot ``i`` is bound to the ``i``-th controlled agent present (``controlled="initial"`` by
default: agents entering later are background); a slot without an agent, or whose agent has
left, collided or gone off-road, is "black-death" padded: zero observation, reward 0, its
actions ignored, and every slot is done together when the underlying episode ends: terminated
where its agent's episode was terminated (a collision, off-road), even steps before, and
truncated otherwise (its agent reached the end of its log or the step limit, an empty slot), so
that a learner bootstraps only the slots whose agent could have gone on; a truncated slot's
info also carries ``"TimeLimit.truncated": True``, which stable-baselines3 reads behind
SuperSuit (whose SB3 wrapper merges both flags into one ``done``). With
``flatten=True`` (default) observations are flattened to one Box (SuperSuit's black-death and
most SB3 policies want a Box)::

    import supersuit as ss
    venv = ss.pettingzoo_env_to_vec_env_v1(thomas_env.env.wrappers.slot_parallel_env())
    venv = ss.concat_vec_envs_v1(venv, 4, num_cpus=0, base_class="stable_baselines3")

:func:`rllib_env` -- the same slots, flattened, inside RLlib's ``ParallelPettingZooEnv``.
"""

from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from thomas_env.env.observations import empty_observation
from thomas_env.env.parallel_env import (
    DEFAULT_PREDICTOR,
    RESET_OPTIONS,
    ThomasParallelEnv,
    check_seed,
)
from thomas_env.errors import ConfigError, EnvError


class _OverParallelEnv:
    """What a wrapper of a :class:`ThomasParallelEnv` (``par_env``) hands on unchanged."""

    par_env: ThomasParallelEnv

    def render(self):
        """The inner env's frame: (H, W, 3) uint8 for ``"rgb_array"``, None for ``"human"``."""
        return self.par_env.render()

    def close(self) -> None:
        """Close the inner env's window, if any."""
        self.par_env.close()


class SingleAgentEnv(_OverParallelEnv, gymnasium.Env):
    """One controlled agent in a logged scene (Gymnasium API).

    Args:
        scenes, predictor: as :class:`ThomasParallelEnv`.
        agent: ``"ego"`` (the case's interesting agent, else the first agent present) or a
            track id present in every scene.
        render_mode: None, ``"rgb_array"`` or ``"human"``.
        **cfg: :class:`~thomas_env.env.config.EnvConfig` fields (``controlled`` is set here).
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}

    def __init__(self, scenes=None, predictor=DEFAULT_PREDICTOR, *, agent: str = "ego",
                 render_mode: str | None = None, **cfg) -> None:
        if "controlled" in cfg:
            raise ConfigError("single_agent_env controls one agent: pass agent=, not controlled=")
        controlled = "ego" if agent == "ego" else (str(agent),)
        self.par_env = ThomasParallelEnv(scenes, predictor, render_mode=render_mode,
                                         controlled=controlled, **cfg)
        self.render_mode = render_mode
        self.observation_space = self.par_env.observation_space("")
        self.action_space = self.par_env.action_space("")
        self.agent: str | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode; returns ``(observation, info)`` of the controlled agent.

        Args:
            seed: None or an integer >= 0 (Python or numpy).
            options: None or ``{"scene": i}`` (see :meth:`ThomasParallelEnv.reset`).

        Raises:
            EnvError: a bad seed or options (checked before anything changes), or a controlled
                agent that is not present at the start step.
        """
        seed = check_seed(seed)
        self.par_env._check_options(options)  # raises, or warns once about unknown keys
        if options:
            options = {k: v for k, v in options.items() if k in RESET_OPTIONS}
        super().reset(seed=seed)
        return self._after_reset(*self.par_env.reset(seed=seed, options=options))

    # the single-agent view of the parallel env's outputs (also used by thomas_env.env.vector)

    def _after_reset(self, obs, infos):
        if len(self.par_env.agents) != 1:
            st = self.par_env.sim_state
            raise EnvError(f"the controlled agent is not present at the start step "
                           f"(live: {self.par_env.agents})", step=st.t, scene=st.scene.scene_id)
        self.agent = self.par_env.agents[0]
        return obs[self.agent], infos[self.agent]

    def _inner_actions(self, action) -> dict:
        if self.agent is None:
            raise EnvError("call reset() first")
        if self.agent not in self.par_env.agents:
            st = self.par_env.sim_state
            raise EnvError("the episode is over; call reset()", agent=self.agent, step=st.t,
                           scene=st.scene.scene_id)
        return {self.agent: action}

    def _after_step(self, obs, rew, term, trunc, infos):
        a = self.agent
        return obs[a], rew[a], term[a], trunc[a], infos[a]

    def step(self, action):
        return self._after_step(*self.par_env.step(self._inner_actions(action)))

    def expert_action(self) -> np.ndarray:
        """The inverse-dynamics action that follows the log for the next step."""
        return self.par_env.expert_actions()[self.agent]


def single_agent_env(scenes=None, predictor=DEFAULT_PREDICTOR, **cfg) -> SingleAgentEnv:
    """Gymnasium env with one controlled agent; see :class:`SingleAgentEnv`."""
    return SingleAgentEnv(scenes, predictor, **cfg)


class SlotParallelEnv(_OverParallelEnv, ParallelEnv):
    """Fixed agent set ``slot_0 .. slot_{n-1}`` over :class:`ThomasParallelEnv` (see the module
    docstring).

    Args:
        scenes, predictor: as :class:`ThomasParallelEnv`.
        num_slots: number of slots; default the largest number of controlled agents present at
            the start step over the scenes.
        flatten: flatten the Dict observation to a Box.
        render_mode: passed on.
        **cfg: :class:`~thomas_env.env.config.EnvConfig` fields (``controlled`` defaults to
            ``"initial"``).
    """

    metadata = {**ThomasParallelEnv.metadata, "name": "thomas_env_slots_v0"}

    def __init__(self, scenes=None, predictor=DEFAULT_PREDICTOR, *, num_slots: int | None = None,
                 flatten: bool = True, render_mode: str | None = None, **cfg) -> None:
        cfg.setdefault("controlled", "initial")
        self.par_env = ThomasParallelEnv(scenes, predictor, render_mode=render_mode, **cfg)
        self.render_mode = render_mode
        if num_slots is None:
            num_slots = max(len(self._initial(s)) for s in self.par_env.scenes)
        if isinstance(num_slots, (bool, np.bool_)) or not isinstance(num_slots, (int, np.integer)) \
                or num_slots < 1:
            raise ConfigError(f"num_slots={num_slots!r}; expected an integer >= 1 (or None)")
        self.num_slots = int(num_slots)
        self._refuse_late_controlled()
        self.possible_agents = [f"slot_{i}" for i in range(self.num_slots)]
        self.agents: list[str] = []
        self.flatten = flatten
        self._dict_space = self.par_env.observation_space("")
        self._space = spaces.flatten_space(self._dict_space) if flatten else self._dict_space
        self._act = self.par_env.action_space("")
        self._zero = self._encode(empty_observation(self._dict_space))
        self.slot_agent: dict[str, str | None] = {}
        # slot -> its agent's episode was terminated (True) or truncated (False); None: live
        self._ended: dict[str, bool | None] = {}

    def _refuse_late_controlled(self) -> None:
        """Slots are bound at reset, so a controlled agent that enters later would get no
        action (the step failed with "no action for a live agent"): refuse such a
        ``controlled`` up front, naming the first scene and agent.

        Raises:
            ConfigError: a scene with a controlled agent absent at the start step and present
                before the episode's end.
        """
        cfg = self.par_env.config
        if cfg.controlled in ("initial", "none"):
            return
        for scene in self.par_env.scenes:
            start = scene.current_step if cfg.start_step is None else int(cfg.start_step)
            if not 0 <= start < scene.num_steps - 1:
                continue  # the env's reset names that
            # the episode's controlled agents (those that act in it) less those bound at reset
            bound = set(self._initial(scene))
            late = [a for a in self.par_env._episode_agents_of(scene) if a not in bound]
            if late:
                raise ConfigError(
                    f"controlled={cfg.controlled!r}: agent {late[0]} of scene {scene.scene_id} "
                    "enters after the start step, and the slots are bound at reset, so no "
                    "slot could act for it; use controlled='initial' (agents that enter later "
                    "are background), or the parallel env, whose agents may enter")

    def _initial(self, scene) -> list[str]:
        cfg = self.par_env.config
        start = scene.current_step if cfg.start_step is None else cfg.start_step
        from thomas_env.env.core import _controlled_mask

        pres = scene.trajectory.valid[:, start]
        try:
            m = _controlled_mask(scene, cfg, pres) & pres
        except EnvError:
            return []
        return [str(i) for i in scene.agents.ids[m]]

    def observation_space(self, agent: str):
        return self._space

    def action_space(self, agent: str):
        return self._act

    def _encode(self, obs: dict):
        return spaces.flatten(self._dict_space, obs) if self.flatten else obs

    def reset(self, seed: int | None = None, options: dict | None = None):
        return self._after_reset(*self.par_env.reset(seed=seed, options=options))

    # the slot view of the parallel env's outputs (also used by thomas_env.env.vector)

    def _after_reset(self, obs, infos):
        live = list(self.par_env.agents)
        if len(live) > self.num_slots:
            raise EnvError(f"{len(live)} controlled agents but only {self.num_slots} slots; "
                           "pass a larger num_slots", scene=self.par_env.scene.scene_id)
        self.slot_agent = {s: (live[i] if i < len(live) else None)
                           for i, s in enumerate(self.possible_agents)}
        self._ended = {s: None for s in self.possible_agents}
        self.agents = list(self.possible_agents)
        out_obs, out_inf = {}, {}
        for s, a in self.slot_agent.items():
            out_obs[s] = self._encode(obs[a]) if a is not None else self._zero.copy()
            out_inf[s] = {**infos[a], "agent": a} if a is not None else {"agent": None}
        return out_obs, out_inf

    def _inner_actions(self, actions) -> dict:
        live = set(self.par_env.agents)
        return {a: actions[s] for s, a in self.slot_agent.items()
                if a is not None and a in live and s in actions}

    def step(self, actions):
        return self._after_step(*self.par_env.step(self._inner_actions(actions)))

    def _after_step(self, obs, rew, term, trunc, infos):
        done = not self.par_env.agents
        out = ({}, {}, {}, {}, {})
        for s, a in self.slot_agent.items():
            here = a is not None and a in obs
            if here and (term[a] or trunc[a]):
                self._ended[s] = bool(term[a])
            out[0][s] = self._encode(obs[a]) if here else self._zero.copy()
            out[1][s] = float(rew[a]) if here else 0.0
            # every slot is done with the episode; terminated where its agent's episode was
            out[2][s] = bool(done and self._ended.get(s))
            out[3][s] = bool(done and not self._ended.get(s))
            out[4][s] = {**infos[a], "agent": a} if here else {"agent": a}
            if out[3][s]:
                # SB3's timeout convention: SuperSuit's SB3 wrapper merges terminated and
                # truncated into one "done", and SB3 bootstraps only where this is set
                out[4][s]["TimeLimit.truncated"] = True
        if done:
            self.agents = []
        return out

    def state(self):
        return self.par_env.state()


def slot_parallel_env(scenes=None, predictor=DEFAULT_PREDICTOR, **cfg) -> SlotParallelEnv:
    """Fixed-slot parallel env for SuperSuit / stable-baselines3; see :class:`SlotParallelEnv`."""
    return SlotParallelEnv(scenes, predictor, **cfg)


def rllib_env(scenes=None, predictor=DEFAULT_PREDICTOR, **cfg):
    """The multi-agent env for RLlib (the ``ray`` extra): :func:`slot_parallel_env` with
    flattened observations inside RLlib's ``ParallelPettingZooEnv``.

    RLlib needs both: its default PPO model has no encoder for ``Dict`` observation spaces
    ("No default encoder config for obs space=Dict(...)"), and ``ParallelPettingZooEnv`` builds
    its spaces from the agents present at the first reset, so a track that enters later raises
    ``KeyError``. Fixed slots give a fixed agent set; the flat Box suits the default encoder.
    Register it with ``ray.tune.registry.register_env("thomas_env_slots", lambda c:
    rllib_env(**c))`` (the README's RLlib recipe, which a test runs).

    Unlike the black-death slots of :func:`slot_parallel_env`, a slot leaves RLlib's episode on
    the step its agent's episode ends (terminated for a collision or off-road, truncated at
    the end of its log or the step limit) and an empty slot never appears, so that RLlib
    bootstraps exactly the slots whose agent could have gone on.
    """
    cfg = {**cfg, "flatten": True}
    return _rllib_slot_class()(slot_parallel_env(scenes, predictor, **cfg))


_RLLIB_SLOT_CLASS: list = []


def _rllib_slot_class():
    """RLlib's ``ParallelPettingZooEnv`` for the slots, with each slot's end as RLlib needs it.

    RLlib's ``MultiAgentEpisode`` reads the flags of a step where every agent is done as the
    episode's: if any is terminated, it marks the episode and so *every* agent terminated,
    and bootstraps none. The black-death slots all end together (a crashed agent's slot
    terminated, the others truncated), so RLlib would bootstrap no slot of an episode with a
    crash; and its own wrapper sets ``__all__`` only where every agent has the same flag, so
    such an episode never ended. Here a slot leaves the episode on the step its agent's
    episode ends, with that agent's flag and last observation, and is left out afterwards
    (an empty slot never appears); the episode ends when the last slot does, terminated only
    if every slot was, and the slots that the end truncates carry no flag of their own but
    ``truncateds["__all__"]`` (a flag of their own would make RLlib, with one terminated slot
    among the done ones, mark the episode and them terminated).
    """
    if not _RLLIB_SLOT_CLASS:
        from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

        class RLlibSlotEnv(ParallelPettingZooEnv):
            def __init__(self, env) -> None:
                super().__init__(env)
                self._left: set[str] = set()  # slots out of this episode (done or empty)
                self._flags: dict[str, bool] = {}  # slot -> it ended terminated

            def reset(self, *, seed=None, options=None):
                obs, infos = super().reset(seed=seed, options=options)
                slots = self.par_env
                self._left = {s for s, a in slots.slot_agent.items() if a is None}
                self._flags = {}
                return ({s: o for s, o in obs.items() if s not in self._left},
                        {s: i for s, i in infos.items() if s not in self._left})

            def step(self, action_dict):
                obs, rew, term, trunc, infos = self.par_env.step(action_dict)
                ended = self.par_env._ended
                over = not self.par_env.agents
                out: tuple[dict, dict, dict, dict, dict] = ({}, {}, {}, {}, {})
                for s in obs:
                    if s in self._left:
                        continue
                    flag = ended.get(s)
                    terminated = bool(flag) if flag is not None else bool(term[s])
                    truncated = (not flag) if flag is not None else bool(trunc[s])
                    out[0][s], out[1][s], out[4][s] = obs[s], rew[s], infos[s]
                    out[2][s] = terminated
                    # a slot that the episode's end truncates is left to "__all__": RLlib
                    # reads "every agent done, one terminated" as a terminated episode and
                    # would mark it terminated too
                    out[3][s] = truncated and not over
                    if terminated or truncated:
                        self._left.add(s)
                        self._flags[s] = terminated
                every = bool(self._flags) and all(self._flags.values())
                out[2]["__all__"] = over and every
                out[3]["__all__"] = over and not every
                return out

        _RLLIB_SLOT_CLASS.append(RLlibSlotEnv)
    return _RLLIB_SLOT_CLASS[0]
