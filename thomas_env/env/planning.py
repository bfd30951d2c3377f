"""A tiny planner that asks the predictor "what will the others do if I follow this plan?".

:func:`candidate_plans` builds a few constant-acceleration plans along the agent's current
heading (keep the speed, brake, speed up); :func:`choose_plan` asks the env's predictor for the
others' joint forecast given each plan (:meth:`ThomasParallelEnv.predict_conditional`: the env is
not advanced) and keeps the plan with the largest clearance to the others' most probable joint
mode, preferring the first candidate on ties. :func:`run_closed_loop` drives one controlled
agent with it for a whole episode: at every step it picks a plan and executes its first point
(:meth:`ThomasParallelEnv.action_towards`).

This is an example of the conditional query in closed loop, not a planner to drive with: the
plans ignore the lanes, and clearance is centre-to-centre distance [m].
"""

from __future__ import annotations

import numpy as np

#: (name, longitudinal acceleration [m/s^2]) of the candidate plans, the first preferred
CANDIDATES = (("keep", 0.0), ("brake", -3.0), ("speed-up", 1.5))


def candidate_plans(env, agent: str, horizon: int | None = None) -> dict[str, np.ndarray]:
    """name -> (T, 2) plan [m]: constant acceleration from the agent's current speed along its
    current heading, speeds clipped at 0 (T: the env's scoring horizon)."""
    st = env.sim_state
    i = env._index[agent]
    t = st.t
    horizon = st.config.scoring.future_steps if horizon is None else int(horizon)
    dt = st.scene.dt
    speed = max(float(np.hypot(st.vx[i, t], st.vy[i, t])), 0.0)
    heading = np.array([np.cos(st.yaw[i, t]), np.sin(st.yaw[i, t])])
    origin = np.array([st.x[i, t], st.y[i, t]])
    plans = {}
    for name, acc in CANDIDATES:
        v = np.maximum(speed + acc * dt * np.arange(1, horizon + 1), 0.0)
        s = np.cumsum(v * dt)
        plans[name] = origin[None] + s[:, None] * heading[None]
    return plans


def clearance(pred, agent_index: int, plan: np.ndarray) -> float:
    """Smallest distance [m] between ``plan`` (T, 2) and the other forecast agents in the most
    probable joint mode of ``pred`` (inf when no other agent is forecast)."""
    mode = int(np.argmax(pred.probabilities))
    tr = np.asarray(pred.trajectories)[mode]  # (A, T, 2)
    valid = np.ones(tr.shape[0], bool) if pred.agent_valid is None else np.asarray(
        pred.agent_valid, bool).copy()
    valid[agent_index] = False
    if not valid.any():
        return float("inf")
    d = np.hypot(*(tr[valid] - plan[None]).transpose(2, 0, 1))
    return float(d.min())


def choose_plan(env, agent: str) -> tuple[str, np.ndarray, dict[str, float]]:
    """The candidate plan with the largest clearance given the others' conditional forecast;
    returns ``(name, plan, clearance of every candidate)``."""
    i = env._index[agent]
    scores = {}
    plans = candidate_plans(env, agent)
    for name, plan in plans.items():
        scores[name] = clearance(env.predict_conditional(agent, plan), i, plan)
    best = max(plans, key=lambda n: (scores[n], -list(plans).index(n)))
    return best, plans[best], scores


def run_closed_loop(env, agent: str, seed: int = 0, max_steps: int | None = None, *,
                    scene: int | None = None) -> dict:
    """Drive ``agent`` (controlled by ``env``) with :func:`choose_plan` until its episode ends;
    the other controlled agents replay their logged paths. Returns the plans chosen per step
    and the env's episode summary.

    The episode is a fresh reset (``seed``) of scene ``scene`` (an index into the env's
    scenes); by default the scene the env is playing (the first one before any reset).

    Raises:
        EnvError: ``agent`` is not a live controlled agent of that scene at its first step.
    """
    from thomas_env.errors import EnvError

    if scene is None:
        scene = getattr(env, "scene_index", None)
    env.reset(seed=seed, options=None if scene is None else {"scene": scene})
    if agent not in env.agents:
        st = env.sim_state
        raise EnvError(f"agent {agent!r} is not a live controlled agent at the start of the "
                       f"episode (agents: {', '.join(env.agents) or 'none'})", step=st.t,
                       scene=st.scene.scene_id)
    chosen: list[str] = []
    while agent in env.agents and (max_steps is None or len(chosen) < max_steps):
        name, plan, _ = choose_plan(env, agent)
        chosen.append(name)
        actions = env.expert_actions()
        actions[agent] = env.action_towards(agent, plan[0])
        env.step(actions)
    return {"chosen": chosen, "summary": env.episode_summary}


__all__ = ["CANDIDATES", "candidate_plans", "choose_plan", "clearance", "run_closed_loop"]
