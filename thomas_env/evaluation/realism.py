"""How realistic is a simulated background? Rollouts compared with the log.

Every agent of a case is background (``controlled="none"``) and driven by one of the env's
background models from the case's current step to the end of the log (or ``horizon`` steps):
``log`` (replay: the reference, zero error by construction), ``idm`` (reactive IDM drivers on
their logged paths) or ``predictor`` (the most probable joint mode of a predictor, re-predicted
every ``replan_every`` steps, tracked by the bicycle model, IDM as the safety fallback). Per
rollout, over the agents present at the start:

* **ADE** [m]: mean distance between simulated and logged positions over the agent-steps both
  have; **FDE** [m]: the same at each agent's last such step;
* **collision rate**: agents whose box overlaps another agent's at some step, pairs whose
  logged boxes overlap at that step excepted (tracker boxes of parked cars touch);
* **off-road rate**: agents whose centre leaves the drivable area at some step where the log
  keeps it on the lanelets;
* **progress**: the distance driven along the agent's logged path over the distance the log
  covers in the same steps (1 = the log's pace).

:func:`realism` averages these over cases (agents pooled for the rates).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

import numpy as np

from thomas_env.errors import ConfigError

METRICS = ("ADE", "FDE", "collision_rate", "offroad_rate", "progress")


def rollout_metrics(env) -> dict:
    """Run ``env`` (a :class:`~thomas_env.env.parallel_env.ThomasParallelEnv` just reset, every
    agent background) to its episode's end and compare with the log."""
    from thomas_env.env import rewards as rew

    st0 = env.sim_state
    start = st0.t
    while not env.episode_over:
        env.step({})
    st = env.sim_state
    scene = env.scene
    tr = scene.trajectory
    stat = st.statics
    end = st.t
    agents = np.flatnonzero(st0.valid[:, start])
    both = st.valid[:, start + 1: end + 1] & tr.valid[:, start + 1: end + 1]
    both[~np.isin(np.arange(scene.num_agents), agents)] = False
    d = np.hypot(st.x[:, start + 1: end + 1] - tr.x[:, start + 1: end + 1],
                 st.y[:, start + 1: end + 1] - tr.y[:, start + 1: end + 1])
    ade = float(d[both].mean()) if both.any() else float("nan")
    last = np.where(both.any(1), both.shape[1] - 1 - np.argmax(both[:, ::-1], axis=1), -1)
    fin = [d[i, last[i]] for i in agents if last[i] >= 0]
    fde = float(np.mean(fin)) if fin else float("nan")
    collided = np.zeros(scene.num_agents, bool)
    offroad = np.zeros(scene.num_agents, bool)
    for t in range(start + 1, end + 1):
        rows = np.flatnonzero(st.valid[:, t])
        if rows.size < 1:
            continue
        xy = np.stack([st.x[:, t], st.y[:, t]], -1)
        log_xy = np.stack([tr.x[:, t], tr.y[:, t]], -1)
        if rows.size >= 2:
            collided[rows] |= rew.collisions(rows, xy, st.yaw[:, t], st.valid[:, t],
                                             stat.length, stat.width, log_xy=log_xy,
                                             log_yaw=tr.yaw[:, t], log_valid=tr.valid[:, t])
        chk = rows[stat.offroad_checked[rows]]
        if chk.size and stat.drivable is not None:
            off = rew.offroad(stat.drivable, xy[chk])
            logged = tr.valid[chk, t]
            off &= ~(rew.offroad(stat.drivable, log_xy[chk]) & logged)
            offroad[chk] |= off
    prog = []
    for i in agents:
        if last[i] < 0:
            continue
        t1 = start + 1 + last[i]
        ds_log = float(stat.paths.s[i, t1] - stat.paths.s[i, start])
        if ds_log > 1.0:
            prog.append(float(st.path_s[i] - stat.paths.s[i, start]) / ds_log
                        if t1 == end else float("nan"))
    prog = [p for p in prog if np.isfinite(p)]
    return {"ADE": ade, "FDE": fde, "agents": int(agents.size),
            "collided": int(collided[agents].sum()), "offroad": int(offroad[agents].sum()),
            "progress": float(np.mean(prog)) if prog else float("nan"),
            "steps": int(end - start)}


def realism(scenes: Sequence, background: str, predictor=None, *, replan_every: int = 5,
            horizon: int | None = None, progress: bool = True) -> dict:
    """The realism metrics of ``background`` over ``scenes`` (see the module docstring).

    Args:
        scenes: the cases.
        background: ``log``, ``idm`` or ``predictor``.
        predictor: a predictor id or object (``background="predictor"``).
        replan_every: steps between predictions of the predictor background.
        horizon: rollout length [steps] (None: to the end of each log).
        progress: a line on stderr every 50 cases.
    """
    import thomas_env

    if background == "predictor" and predictor is None:
        raise ConfigError("--background predictor needs --predictor")
    env = thomas_env.parallel_env(scenes=list(scenes), controlled="none",
                                  background=background,
                                  predictor=predictor if background == "predictor" else None,
                                  replan_every=replan_every, max_steps=horizon,
                                  scoring={"enabled": False})
    per = []
    for i in range(len(env.scenes)):
        env.reset(options={"scene": i})
        per.append(rollout_metrics(env))
        if progress and (i + 1) % 50 == 0:
            print(f"simulate {background}: {i + 1}/{len(env.scenes)} cases", file=sys.stderr,
                  flush=True)
    agents = sum(p["agents"] for p in per)
    out = {
        "background": background,
        "predictor": None if background != "predictor" else str(
            getattr(env.predictor, "name", predictor)),
        "cases": len(per),
        "agents": agents,
        "steps": int(np.mean([p["steps"] for p in per])) if per else 0,
        "ADE": _mean_defined([p["ADE"] for p in per]),
        "FDE": _mean_defined([p["FDE"] for p in per]),
        "collision_rate": sum(p["collided"] for p in per) / max(agents, 1),
        "offroad_rate": sum(p["offroad"] for p in per) / max(agents, 1),
        "progress": _mean_defined([p["progress"] for p in per]),
    }
    if background == "predictor":
        out["replan_every"] = replan_every
    return out


def _mean_defined(values) -> float:
    """The mean of the finite ``values``; NaN (no warning) when none is (e.g. every case's
    rollout ended before a step could be compared)."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else float("nan")


def _cell(value: float, fmt: str) -> str:
    return "n/a" if not np.isfinite(value) else format(value, fmt)


def realism_markdown(rows: list[dict], where: str = "") -> str:
    """Rows of :func:`realism` as a Markdown table (rates in %)."""
    lines = [f"Background realism against the log{f' ({where})' if where else ''}: "
             "every agent simulated from the last history step; ADE/FDE in m, rates in % of "
             "agents, progress = distance along the logged path / the log's.", "",
             "| background | cases | steps | ADE [m] | FDE [m] | collisions [%] | off-road [%] | "
             "progress |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        name = r["background"] + (f" ({r['predictor']}, every {r['replan_every']} steps)"
                                  if r.get("predictor") else "")
        lines.append(f"| {name} | {r['cases']} | {r['steps']} | {_cell(r['ADE'], '.2f')} | "
                     f"{_cell(r['FDE'], '.2f')} | {100 * r['collision_rate']:.2f} | "
                     f"{100 * r['offroad_rate']:.2f} | {_cell(r['progress'], '.3f')} |")
    return "\n".join(lines) + "\n"


__all__ = ["METRICS", "realism", "realism_markdown", "rollout_metrics"]
