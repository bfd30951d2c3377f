"""Do predictions help an RL agent? PPO on the ego, with and without the others' predicted
futures in its observation, and with their true futures as an upper bound.

Setup (``thomas-env rl-study``; every number is an option):

* scenes: the bundled merge and intersection cases (``merge-v0``, ``intersection-v0``): PPO
  trains on the train split and is evaluated on an evenly spread subset of the val split it
  never saw;
* the env: :func:`thomas_env.single_agent_env`, the ego (the first agent present; the bundled
  data have no ``interesting_agent``) driven through the kinematic bicycle with normalised
  actions bounded as a car's (:data:`RL_DYNAMICS`: curvature 0.15 /m, 4 m/s^2), the others
  replaying the log, the default rewards (progress along the logged route,
  collision -10 and off-road -2, both ending the episode, capped comfort penalty);
* the three conditions differ only in the ``predictions`` entries of the observation (the
  neighbours' top-3 joint modes; the ego's own entry is left out in every condition,
  ``ObservationConfig.self_prediction=False``):

  - ``none``: no predictor (the entries are 0 with mask 0);
  - ``predictions``: a predictor's forecast (default ``kinematic-ctra-v0``, six physics modes:
    a learned predictor would cost about 30 ms a step on this CPU, the study's whole budget);
  - ``ground_truth``: the others' logged futures (:class:`thomas_env.env.oracle.LogOracle`),
    which are their real futures since they replay the log: an upper bound;

* PPO (stable-baselines3, ``MultiInputPolicy``) with the same budget and hyper-parameters in
  every run, ``seeds`` seeds per condition (the seed drives PPO, the env's scene order and the
  policy's initialisation);
* evaluation: the deterministic policy on ``eval_cases`` val cases, once each: collision rate
  (episodes with a collision), route progress (metres advanced along the logged route over the
  metres the log covers in the same steps, capped at :data:`PROGRESS_CAP`) and return; for
  each collision, where the ego was hit (:func:`collision_side`: front, side or rear) and how
  far it was behind its own log then, to tell collisions the ego drove into from those that a
  log-replayed agent, which cannot react, drove into it;
* reference: the log's own actions through the same bicycle and bounds
  (:class:`ExpertPolicy`), evaluated the same way (no training): what driving like the log
  scores here;
* background (``background``): the others replay the log (default) or are reactive IDM
  drivers along their logged paths;
* intervals: the mean over seeds with a 95 % Student-t interval over the seeds' means (with 3
  seeds, t = 4.30: wide, and honest about it); the collision rate's is cut to 0-100 % and the
  route progress's at its cap.

The result says whether predictions help at this budget; it is the measurement, not a claim.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import gymnasium
import numpy as np

from thomas_env.datatypes import FUTURE_STEPS
from thomas_env.errors import ConfigError
from thomas_env.evaluation.seeds import cut_interval, t95, t_interval

CONDITIONS = ("none", "predictions", "ground_truth")
#: the backgrounds the study can put around the ego (``EnvConfig.background``)
BACKGROUNDS = ("log", "idm")
#: what PPO controls (``StudyConfig.control``)
CONTROLS = ("full", "longitudinal")
LONGITUDINAL_NOTE = ", PPO gives the acceleration only (the curvature follows the log)"
#: the action bounds of a car, not of the log replay: the env's defaults (curvature up to
#: 1 /m, 10 m/s^2, wide enough to replay any logged track) let an untrained Gaussian policy
#: turn at a 1 m radius at speed and leave the road within 3 steps; measured on 10,000 PPO
#: steps, route progress 0.54 with the defaults and 0.995 with these
RL_DYNAMICS = (("normalize_actions", True), ("max_curvature", 0.15), ("max_accel", 4.0))
#: an episode's route progress is capped here (an agent that races ahead of a crawling log
#: would otherwise outweigh the rest of the evaluation)
PROGRESS_CAP = 1.5
#: the range of each evaluation figure, to which its interval over the seeds is cut (None:
#: unbounded); progress can dip below 0 (a projection onto the route that moves back)
FIGURE_BOUNDS = {"collision_rate": (0.0, 1.0), "progress": (-np.inf, PROGRESS_CAP),
                 "return": None}


@dataclass(frozen=True)
class StudyConfig:
    """Settings of :func:`run_study`.

    Attributes:
        steps: PPO environment steps per run [steps].
        seeds: runs per condition.
        scenarios: generated scenario ids whose cases are used.
        train_cases: training cases, evenly spread over the train split's cases of those
            scenarios.
        eval_cases: evaluation cases, evenly spread over the val split's.
        predictor: the predictor of the ``predictions`` condition.
        n_steps, batch_size, n_epochs, learning_rate, gamma: PPO's (SB3 names).
        conditions: which of :data:`CONDITIONS` to run.
        background: the other agents: ``"log"`` (replay the log: ``ground_truth`` is then
            their true future) or ``"idm"`` (reactive IDM drivers along their logged paths:
            ``ground_truth`` is then their logged future, no longer the true one).
        modes, prediction_steps: of the observation's prediction block (its
            ``ObservationConfig.num_modes`` and ``prediction_steps``), the same in every
            condition: ``modes x (1 + 8) x prediction_steps x 2`` numbers, 1,620 by default.
        control: ``"full"``: PPO gives both actions, acceleration and curvature;
            ``"longitudinal"``: PPO gives the acceleration only and the curvature is the
            log's (:class:`LongitudinalOnly`), so the ego keeps to its logged path's shape
            and the policy only chooses when to go, brake or yield.
        normalize_obs: train on observations standardised by SB3's ``VecNormalize`` (running
            mean and std of every entry, clipped at 10; rewards left as they are), and
            evaluate with the statistics frozen at the end of training. Off: the raw
            observation (metres, m/s), as the env gives it.
    """

    steps: int = 20_000
    seeds: int = 3
    scenarios: tuple[str, ...] = ("merge-v0", "intersection-v0")
    train_cases: int = 600
    eval_cases: int = 60
    predictor: str = "kinematic-ctra-v0"
    n_steps: int = 512
    batch_size: int = 128
    n_epochs: int = 5
    learning_rate: float = 3e-4
    gamma: float = 0.99
    conditions: tuple[str, ...] = CONDITIONS
    background: str = "log"
    modes: int = 3
    prediction_steps: int = 30
    normalize_obs: bool = False
    control: str = "full"

    def __post_init__(self) -> None:
        for name in ("steps", "seeds", "train_cases", "eval_cases", "n_steps", "batch_size",
                     "n_epochs", "modes", "prediction_steps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"rl-study: {name} must be an integer >= 1, got {v!r}")
        bad = [c for c in self.conditions if c not in CONDITIONS]
        if bad or not self.conditions:
            raise ConfigError(f"rl-study: conditions must be among {', '.join(CONDITIONS)}, "
                              f"got {list(self.conditions)}")
        if self.prediction_steps > FUTURE_STEPS:
            raise ConfigError(f"rl-study: prediction_steps must be <= {FUTURE_STEPS} (the "
                              f"predictions' horizon), got {self.prediction_steps}")
        if self.control not in CONTROLS:
            raise ConfigError(f"rl-study: control must be one of {', '.join(CONTROLS)}, got "
                              f"{self.control!r}")
        if self.background not in BACKGROUNDS:
            raise ConfigError(f"rl-study: background must be one of {', '.join(BACKGROUNDS)}, "
                              f"got {self.background!r}")


def _cases(split: str, scenarios, n: int):
    from thomas_env.data import select_scenes

    scenes = [s for s in select_scenes(split=split) if s.source.scenario in scenarios]
    if not scenes:
        raise ConfigError(f"rl-study: no {split} cases of {', '.join(scenarios)}")
    return select_scenes(scenes=scenes, max_cases=max(1, n))


def _env(scenes, condition: str, cfg: StudyConfig, seed: int):
    import thomas_env
    from thomas_env.env.oracle import LogOracle

    predictor = {"none": None, "predictions": cfg.predictor,
                 "ground_truth": LogOracle(scenes)}[condition]
    env = thomas_env.single_agent_env(
        scenes=scenes, predictor=predictor, shuffle=True, threads=1,
        dynamics=dict(RL_DYNAMICS), scoring={"enabled": False}, background=cfg.background,
        observation={"self_prediction": False, "num_modes": cfg.modes,
                     "prediction_steps": cfg.prediction_steps})
    return LongitudinalOnly(env) if cfg.control == "longitudinal" else env


class LongitudinalOnly(gymnasium.ActionWrapper):
    """The ego's acceleration from the policy, its curvature from the log: each step the
    curvature of the env's ``expert_action`` (the one that brings the ego to its logged next
    position), so the ego keeps to the shape of its logged path at whatever speed the policy
    drives. The action space is the acceleration's alone, ``(1,)``, in the env's units."""

    def __init__(self, env) -> None:
        super().__init__(env)
        box = env.action_space
        self.action_space = gymnasium.spaces.Box(box.low[:1], box.high[:1], dtype=box.dtype)

    def action(self, action):
        full = np.array(self.env.unwrapped.expert_action(), dtype=self.env.action_space.dtype)
        full[0] = np.asarray(action, dtype=full.dtype).reshape(-1)[0]
        return full


#: where the other agent is, seen from the ego at the collision: its centre's bearing in the
#: ego's frame within 45 degrees of straight ahead is ``"front"`` (the ego drove into it),
#: beyond 135 degrees ``"rear"`` (it drove into the ego), between them ``"side"``
COLLISION_SIDES = ("front", "side", "rear")


def collision_side(state, me: int) -> tuple[str, float]:
    """Where the ego ``me`` was hit at ``state.t`` (one of :data:`COLLISION_SIDES`, of the
    overlapping agent nearest to the ego; ``"unknown"`` if none overlaps) and how far the ego
    is behind its own log there [m] (the log's arc length along the ego's logged path minus
    the ego's; negative: ahead of it; None where the log has no position for the ego)."""
    from thomas_env.geometry.collision import boxes_overlap

    t, st = state.t, state.statics
    x, y, yaw, ok = state.x[:, t], state.y[:, t], state.yaw[:, t], state.valid[:, t].copy()
    ok[me] = False
    others = np.flatnonzero(ok)
    lag = float(st.paths.s[me, min(t, st.paths.s.shape[1] - 1)] - state.path_s[me])
    lag = lag if np.isfinite(lag) else None  # the ego's log has no position at t
    if others.size == 0:
        return "unknown", lag
    xy = np.stack([x, y], -1)
    hit = boxes_overlap(xy[me][None], yaw[me], st.length[me], st.width[me], xy[others],
                        yaw[others], st.length[others], st.width[others])
    if not hit.any():
        return "unknown", lag
    hits = others[hit]
    j = hits[np.argmin(np.hypot(x[hits] - x[me], y[hits] - y[me]))]
    dx, dy = x[j] - x[me], y[j] - y[me]
    c, s = np.cos(yaw[me]), np.sin(yaw[me])
    bearing = abs(float(np.degrees(np.arctan2(c * dy - s * dx, c * dx + s * dy))))
    side = "front" if bearing <= 45.0 else "rear" if bearing >= 135.0 else "side"
    return side, lag


def evaluate_policy(model, env, episodes: int) -> dict:
    """The deterministic policy on ``episodes`` cases (each once, in order).

    ``model``: anything with SB3's ``predict(obs, deterministic=True) -> (action, state)``.
    Returns the collision rate, route progress and return (means over the episodes), and for
    the episodes with a collision where the ego was hit (``collisions``: counts by
    :data:`COLLISION_SIDES`) and how far it was behind its log then (``lag_at_collision_m``,
    one value per collision [m])."""
    coll, prog, rets = [], [], []
    sides = dict.fromkeys((*COLLISION_SIDES, "unknown"), 0)
    lags = []
    base = env.unwrapped  # the SingleAgentEnv under any action wrapper
    for i in range(episodes):
        obs, _ = env.reset(options={"scene": i})
        st = base.par_env.sim_state
        me = base.par_env._index[base.agent]
        s0 = float(st.path_s[me])
        t0 = st.t
        ret, hit = 0.0, False
        while True:
            act, _ = model.predict(obs, deterministic=True)
            obs, r, term, trunc, info = env.step(act)
            ret += float(r)
            if info.get("collided") and not hit:
                side, lag = collision_side(base.par_env.sim_state, me)
                sides[side] += 1
                lags.append(lag)
            hit = hit or bool(info.get("collided"))
            if term or trunc:
                break
        st = base.par_env.sim_state
        scene = base.par_env.scene
        t1 = min(st.t, scene.num_steps - 1)
        logged = float(np.nansum(np.hypot(np.diff(scene.trajectory.x[me, t0: t1 + 1]),
                                          np.diff(scene.trajectory.y[me, t0: t1 + 1]))))
        done_m = float(st.path_s[me]) - s0
        prog.append(min(PROGRESS_CAP, done_m / logged) if logged > 0.5 else 1.0)
        coll.append(float(hit))
        rets.append(ret)
    return {"collision_rate": float(np.mean(coll)), "progress": float(np.mean(prog)),
            "return": float(np.mean(rets)), "episodes": episodes, "collisions": sides,
            "lag_at_collision_m": lags}


class _NormalizedPolicy:
    """``model.predict`` on observations standardised by the (frozen) ``VecNormalize``
    statistics the model was trained with."""

    def __init__(self, model, vec_normalize) -> None:
        self.model, self.norm = model, vec_normalize

    def predict(self, obs, deterministic: bool = True):
        return self.model.predict(self.norm.normalize_obs(obs), deterministic=deterministic)


class ExpertPolicy:
    """The reference policy of :func:`run_study`: each step, the action that brings the ego to
    its logged next state through the bicycle model (the env's ``expert_action``), i.e. the
    log's own driving within the study's car bounds; ``predict`` as SB3's."""

    def __init__(self, env) -> None:
        self.env = env

    def predict(self, obs, deterministic: bool = True):
        return self.env.expert_action(), None


def run_study(cfg: StudyConfig, progress: bool = True) -> dict:
    """Train and evaluate every (condition, seed); returns per-run figures and the summary."""
    import torch
    from stable_baselines3 import PPO

    def note(msg):
        if progress:
            print(msg, file=sys.stderr, flush=True)

    torch.set_num_threads(1)
    train = _cases("train", cfg.scenarios, cfg.train_cases)
    val = _cases("val", cfg.scenarios, cfg.eval_cases)
    t_start = time.perf_counter()
    ref_env = _env(val, "none", cfg, 0).unwrapped  # both actions: the log's own driving
    reference = evaluate_policy(ExpertPolicy(ref_env), ref_env, len(val))
    note(f"rl-study: reference (the log's actions): collision {reference['collision_rate']:.3f}"
         f", progress {reference['progress']:.3f}, return {reference['return']:.2f}")
    runs = []
    for condition in cfg.conditions:
        for seed in range(cfg.seeds):
            t0 = time.perf_counter()
            env = _env(train, condition, cfg, seed)
            env.reset(seed=seed)
            if cfg.normalize_obs:
                from stable_baselines3.common.monitor import Monitor
                from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

                env = VecNormalize(DummyVecEnv([lambda env=env: Monitor(env)]), norm_obs=True,
                                   norm_reward=False)
            model = PPO("MultiInputPolicy", env, n_steps=cfg.n_steps,
                        batch_size=cfg.batch_size, n_epochs=cfg.n_epochs,
                        learning_rate=cfg.learning_rate, gamma=cfg.gamma, seed=seed, verbose=0,
                        device="cpu")
            model.learn(cfg.steps, progress_bar=False)
            train_s = time.perf_counter() - t0
            policy = model
            if cfg.normalize_obs:
                env.training = False  # freeze the statistics for the evaluation
                policy = _NormalizedPolicy(model, env)
            ev = evaluate_policy(policy, _env(val, condition, cfg, seed), len(val))
            runs.append({"condition": condition, "seed": seed, "train_seconds": train_s,
                         "timesteps": int(model.num_timesteps), **ev})
            note(f"rl-study: {condition} seed {seed}: collision {ev['collision_rate']:.3f}, "
                 f"progress {ev['progress']:.3f}, return {ev['return']:.2f} "
                 f"({train_s:.0f} s)")
    return {"config": asdict(cfg), "train_cases": len(train), "eval_cases": len(val),
            "reference": reference, "runs": runs, "summary": summarise(runs, cfg.conditions),
            "seconds": time.perf_counter() - t_start}


def difference_interval(a, b, bounds: tuple[float, float] | None = None) -> dict:
    """Mean of ``a`` minus mean of ``b`` (independent runs: PPO seeds of two conditions) with
    its 95 % Welch interval (unequal variances; the Welch-Satterthwaite degrees of freedom
    rounded down, so the interval is a little wide), cut to ``bounds`` as :func:`t_interval`
    cuts its. Fewer than two runs on a side: low = high = the difference."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    if a.size == 0 or b.size == 0:
        return {"mean": float("nan"), "low": float("nan"), "high": float("nan")}
    d = float(a.mean() - b.mean())
    if a.size < 2 or b.size < 2:
        return {"mean": d, "low": d, "high": d}
    va, vb = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    se = float(np.sqrt(va + vb))
    if se == 0.0:
        return {"mean": d, "low": d, "high": d}
    df = (va + vb) ** 2 / (va ** 2 / (a.size - 1) + vb ** 2 / (b.size - 1))
    half = t95(max(1, int(np.floor(df + 1e-9)))) * se  # 3.9999999 is 4
    return cut_interval({"mean": d, "low": d - half, "high": d + half}, bounds)


def _median_lag(lags: list) -> float | None:
    """The median of the known lags [m] (None entries: the log had no position), None if
    there are none."""
    known = [x for x in lags if x is not None]
    return float(np.median(known)) if known else None


def summarise(runs: list[dict], conditions) -> dict:
    """Per condition, each figure of :data:`FIGURE_BOUNDS` over its runs (one per seed): the
    mean with its 95 % t interval, cut to the range the figure can take (as the seed tables'
    are; ``"clipped"`` says where)."""
    summary = {}
    for condition in conditions:
        rs = [r for r in runs if r["condition"] == condition]
        summary[condition] = {m: t_interval([r[m] for r in rs], bounds)
                              for m, bounds in FIGURE_BOUNDS.items()}
        sides = {k: sum(r.get("collisions", {}).get(k, 0) for r in rs)
                 for k in (*COLLISION_SIDES, "unknown")}
        summary[condition]["collisions"] = sides
        summary[condition]["lag_at_collision_m"] = _median_lag(
            [x for r in rs for x in r.get("lag_at_collision_m", [])])
    base = [r for r in runs if r["condition"] == "none"]
    for condition in conditions:
        if condition == "none" or not base:
            continue
        rs = [r for r in runs if r["condition"] == condition]
        summary[condition]["minus_none"] = {
            m: difference_interval([r[m] for r in rs], [r[m] for r in base],
                                   (-1.0, 1.0) if m == "collision_rate" else None)
            for m in FIGURE_BOUNDS}
    return summary


def study_markdown(res: dict) -> str:
    """The summary table (means over seeds with 95 % intervals) with the reference policy's
    row, each condition's difference to ``none`` (Welch intervals) and where the ego was hit
    in the episodes with a collision (all seeds together)."""
    c = res["config"]
    bg = c.get("background", "log")
    others = ("the others replay the log" if bg == "log"
              else "the others are reactive IDM drivers")
    lines = [f"PPO on the ego, {c['steps']:,} steps per run, {c['seeds']} seeds per condition, "
             f"{res['train_cases']} train / {res['eval_cases']} val cases of "
             f"{', '.join(c['scenarios'])}, {others}, prediction block of {c.get('modes', 3)} "
             f"mode(s) x {c.get('prediction_steps', 30)} steps"
             f"{', observations standardised (VecNormalize)' if c.get('normalize_obs') else ''}"
             f"{LONGITUDINAL_NOTE if c.get('control') == 'longitudinal' else ''}"
             f"; mean over seeds [95 % interval, a rate's "
             f"cut to 0-100 %, route progress at its cap {PROGRESS_CAP}].", "",
             "| observation | collision rate [%] | route progress | return |",
             "|---|---|---|---|"]
    truth = ("ground-truth futures (upper bound)" if bg == "log"
             else "logged futures (not the reactive drivers' true futures)")
    names = {"none": "no predictions", "predictions": f"predictions ({c['predictor']})",
             "ground_truth": truth}
    for cond, s in res["summary"].items():
        cr, pr, rt = s["collision_rate"], s["progress"], s["return"]
        lines.append(f"| {names[cond]} | {100 * cr['mean']:.1f} [{100 * cr['low']:.1f}, "
                     f"{100 * cr['high']:.1f}] | {pr['mean']:.3f} [{pr['low']:.3f}, "
                     f"{pr['high']:.3f}] | {rt['mean']:.2f} [{rt['low']:.2f}, "
                     f"{rt['high']:.2f}] |")
    ref = res.get("reference")
    if ref is not None:
        lines.append(f"| reference: the log's own actions (no training) | "
                     f"{100 * ref['collision_rate']:.1f} | {ref['progress']:.3f} | "
                     f"{ref['return']:.2f} |")
    diffs = [(names[cond], s["minus_none"]) for cond, s in res["summary"].items()
             if "minus_none" in s]
    if diffs:
        lines += ["", "Difference to no predictions (mean over seeds, 95 % Welch interval):", "",
                  "| observation | collision rate [points] | route progress | return |",
                  "|---|---|---|---|"]
        for name, d in diffs:
            cr, pr, rt = d["collision_rate"], d["progress"], d["return"]
            lines.append(f"| {name} | {100 * cr['mean']:+.1f} [{100 * cr['low']:+.1f}, "
                         f"{100 * cr['high']:+.1f}] | {pr['mean']:+.3f} [{pr['low']:+.3f}, "
                         f"{pr['high']:+.3f}] | {rt['mean']:+.2f} [{rt['low']:+.2f}, "
                         f"{rt['high']:+.2f}] |")
    lines += ["", "Where the ego was hit (episodes with a collision, all seeds; the other "
              "agent's bearing from the ego: front within 45 degrees of its heading, rear "
              "beyond 135) and the median of how far the ego was behind its own log then:", "",
              "| observation | front | side | rear | ego behind its log [m] |",
              "|---|---|---|---|---|"]
    rows = [(names[cond], s["collisions"], s["lag_at_collision_m"])
            for cond, s in res["summary"].items() if "collisions" in s]
    if ref is not None and "collisions" in ref:
        rows.append(("reference: the log's own actions", ref["collisions"],
                     _median_lag(ref["lag_at_collision_m"])))
    for name, sides, lag in rows:
        lines.append(f"| {name} | {sides['front']} | {sides['side']} | {sides['rear']} | "
                     f"{'-' if lag is None else f'{lag:.1f}'} |")
    return "\n".join(lines) + "\n"


def study_plot(res: dict, path: str | Path) -> Path:
    """Bars with 95 % intervals: collision rate, route progress and return per condition, the
    seeds as dots and the reference policy (the log's actions) as a dashed line."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    path = Path(path)
    fig = Figure(figsize=(8.0, 3.4), dpi=100)
    FigureCanvasAgg(fig)
    conds = list(res["summary"])
    colours = {"none": "#9e9e9e", "predictions": "#1f77b4", "ground_truth": "#2ca02c"}
    for k, (metric, label, scale) in enumerate((("collision_rate", "collision rate [%]", 100),
                                                ("progress", "route progress", 1),
                                                ("return", "return", 1))):
        ax = fig.add_subplot(1, 3, k + 1)
        for i, cond in enumerate(conds):
            s = res["summary"][cond][metric]
            m = scale * s["mean"]
            err = [[m - scale * s["low"]], [scale * s["high"] - m]]
            ax.bar(i, m, color=colours[cond], yerr=err, capsize=4)
            seeds = [scale * r[metric] for r in res["runs"] if r["condition"] == cond]
            ax.scatter([i] * len(seeds), seeds, color="black", s=8, zorder=3)
        ref = res.get("reference")
        if ref is not None:
            ax.axhline(scale * ref[metric], color="black", linestyle="--", linewidth=1.0)
        ax.set_xticks(range(len(conds)))
        ax.set_xticklabels([{"none": "none", "predictions": "predicted",
                             "ground_truth": "true"}[c] for c in conds], fontsize=8)
        ax.set_title(label, fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    dashed = "; dashed: the log's own actions" if res.get("reference") is not None else ""
    fig.suptitle(f"PPO on the ego ({res['config']['steps']:,} steps, "
                 f"{res['config']['seeds']} seeds; bars: mean, 95 % interval; dots: seeds"
                 f"{dashed})", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    return path


def write_study(res: dict, out: str | Path) -> dict[str, str]:
    """``rl_study.json``, ``rl_study.md`` and ``rl_study.png`` in ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "rl_study.json").write_text(json.dumps(res, indent=1) + "\n", encoding="utf-8")
    (out / "rl_study.md").write_text(study_markdown(res), encoding="utf-8")
    png = study_plot(res, out / "rl_study.png")
    return {"json": str(out / "rl_study.json"), "markdown": str(out / "rl_study.md"),
            "plot": str(png)}


__all__ = ["BACKGROUNDS", "COLLISION_SIDES", "CONDITIONS", "CONTROLS", "ExpertPolicy",
           "LongitudinalOnly", "StudyConfig",
           "collision_side", "difference_interval", "evaluate_policy", "run_study",
           "study_markdown", "study_plot", "write_study"]
