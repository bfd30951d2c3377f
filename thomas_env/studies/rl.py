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
  metres the log covers in the same steps, capped at :data:`PROGRESS_CAP`) and return;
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

import numpy as np

from thomas_env.errors import ConfigError
from thomas_env.evaluation.seeds import t_interval

CONDITIONS = ("none", "predictions", "ground_truth")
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

    def __post_init__(self) -> None:
        for name in ("steps", "seeds", "train_cases", "eval_cases", "n_steps", "batch_size",
                     "n_epochs"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"rl-study: {name} must be an integer >= 1, got {v!r}")
        bad = [c for c in self.conditions if c not in CONDITIONS]
        if bad or not self.conditions:
            raise ConfigError(f"rl-study: conditions must be among {', '.join(CONDITIONS)}, "
                              f"got {list(self.conditions)}")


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
    return thomas_env.single_agent_env(
        scenes=scenes, predictor=predictor, shuffle=True, threads=1,
        dynamics=dict(RL_DYNAMICS), observation={"self_prediction": False},
        scoring={"enabled": False})


def evaluate_policy(model, env, episodes: int) -> dict:
    """The deterministic policy on ``episodes`` cases (each once, in order)."""
    coll, prog, rets = [], [], []
    for i in range(episodes):
        obs, _ = env.reset(options={"scene": i})
        st = env.par_env.sim_state
        me = env.par_env._index[env.agent]
        s0 = float(st.path_s[me])
        t0 = st.t
        ret, hit = 0.0, False
        while True:
            act, _ = model.predict(obs, deterministic=True)
            obs, r, term, trunc, info = env.step(act)
            ret += float(r)
            hit = hit or bool(info.get("collided"))
            if term or trunc:
                break
        st = env.par_env.sim_state
        scene = env.par_env.scene
        t1 = min(st.t, scene.num_steps - 1)
        logged = float(np.nansum(np.hypot(np.diff(scene.trajectory.x[me, t0: t1 + 1]),
                                          np.diff(scene.trajectory.y[me, t0: t1 + 1]))))
        done_m = float(st.path_s[me]) - s0
        prog.append(min(PROGRESS_CAP, done_m / logged) if logged > 0.5 else 1.0)
        coll.append(float(hit))
        rets.append(ret)
    return {"collision_rate": float(np.mean(coll)), "progress": float(np.mean(prog)),
            "return": float(np.mean(rets)), "episodes": episodes}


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
    runs = []
    for condition in cfg.conditions:
        for seed in range(cfg.seeds):
            t0 = time.perf_counter()
            env = _env(train, condition, cfg, seed)
            env.reset(seed=seed)
            model = PPO("MultiInputPolicy", env, n_steps=cfg.n_steps,
                        batch_size=cfg.batch_size, n_epochs=cfg.n_epochs,
                        learning_rate=cfg.learning_rate, gamma=cfg.gamma, seed=seed, verbose=0,
                        device="cpu")
            model.learn(cfg.steps, progress_bar=False)
            train_s = time.perf_counter() - t0
            ev = evaluate_policy(model, _env(val, condition, cfg, seed), len(val))
            runs.append({"condition": condition, "seed": seed, "train_seconds": train_s,
                         "timesteps": int(model.num_timesteps), **ev})
            note(f"rl-study: {condition} seed {seed}: collision {ev['collision_rate']:.3f}, "
                 f"progress {ev['progress']:.3f}, return {ev['return']:.2f} "
                 f"({train_s:.0f} s)")
    return {"config": asdict(cfg), "train_cases": len(train), "eval_cases": len(val),
            "runs": runs, "summary": summarise(runs, cfg.conditions),
            "seconds": time.perf_counter() - t_start}


def summarise(runs: list[dict], conditions) -> dict:
    """Per condition, each figure of :data:`FIGURE_BOUNDS` over its runs (one per seed): the
    mean with its 95 % t interval, cut to the range the figure can take (as the seed tables'
    are; ``"clipped"`` says where)."""
    summary = {}
    for condition in conditions:
        rs = [r for r in runs if r["condition"] == condition]
        summary[condition] = {m: t_interval([r[m] for r in rs], bounds)
                              for m, bounds in FIGURE_BOUNDS.items()}
    return summary


def study_markdown(res: dict) -> str:
    """The summary table (means over seeds with 95 % intervals)."""
    c = res["config"]
    lines = [f"PPO on the ego, {c['steps']:,} steps per run, {c['seeds']} seeds per condition, "
             f"{res['train_cases']} train / {res['eval_cases']} val cases of "
             f"{', '.join(c['scenarios'])}; mean over seeds [95 % interval, a rate's cut to "
             f"0-100 %, route progress at its cap {PROGRESS_CAP}].", "",
             "| observation | collision rate [%] | route progress | return |",
             "|---|---|---|---|"]
    names = {"none": "no predictions", "predictions": f"predictions ({c['predictor']})",
             "ground_truth": "ground-truth futures (upper bound)"}
    for cond, s in res["summary"].items():
        cr, pr, rt = s["collision_rate"], s["progress"], s["return"]
        lines.append(f"| {names[cond]} | {100 * cr['mean']:.1f} [{100 * cr['low']:.1f}, "
                     f"{100 * cr['high']:.1f}] | {pr['mean']:.3f} [{pr['low']:.3f}, "
                     f"{pr['high']:.3f}] | {rt['mean']:.2f} [{rt['low']:.2f}, "
                     f"{rt['high']:.2f}] |")
    return "\n".join(lines) + "\n"


def study_plot(res: dict, path: str | Path) -> Path:
    """Bars with 95 % intervals: collision rate and route progress per condition."""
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
        ax.set_xticks(range(len(conds)))
        ax.set_xticklabels([{"none": "none", "predictions": "predicted",
                             "ground_truth": "true"}[c] for c in conds], fontsize=8)
        ax.set_title(label, fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(f"PPO on the ego ({res['config']['steps']:,} steps, "
                 f"{res['config']['seeds']} seeds; bars: mean, 95 % interval; dots: seeds)",
                 fontsize=9)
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


__all__ = ["CONDITIONS", "StudyConfig", "evaluate_policy", "run_study", "study_markdown",
           "study_plot", "write_study"]
