"""``thomas-env rl-study``: does an RL agent drive better with predictions in its observation?

PPO on the ego of the bundled merge and intersection cases with no predictions, a predictor's
forecast and the true futures (an upper bound), several seeds each, evaluated on held-out val
cases (:mod:`thomas_env.studies.rl`). Needs the ``rl`` extra (stable-baselines3). Progress on
stderr; ``--out DIR`` writes ``rl_study.json``, ``rl_study.md`` and ``rl_study.png``; ``--json``
prints one JSON object.
"""

from __future__ import annotations

import json
from pathlib import Path

import typer

from thomas_env.errors import ConfigError


def register(app: typer.Typer) -> None:
    @app.command("rl-study")
    def rl_study(
        steps: int = typer.Option(20_000, "--steps", help="PPO steps per run."),
        seeds: int = typer.Option(3, "--seeds", help="Runs per condition."),
        eval_cases: int = typer.Option(60, "--eval-cases", help="Held-out val cases."),
        train_cases: int = typer.Option(600, "--train-cases", help="Training cases."),
        predictor: str = typer.Option("kinematic-ctra-v0", "--predictor",
                                      help="Predictor of the 'predictions' condition."),
        condition: list[str] = typer.Option(
            [], "--condition", help="none | predictions | ground_truth (repeat; default all)."),
        background: str = typer.Option(
            "log", "--background", help="The other agents: log (replay) or idm (reactive "
            "IDM drivers; ground_truth is then their logged future, not their true one)."),
        modes: int = typer.Option(3, "--modes", help="Scene modes in the observation's "
                                  "prediction block (every condition)."),
        prediction_steps: int = typer.Option(30, "--prediction-steps", help="Future steps "
                                             "in the observation's prediction block."),
        normalize_obs: bool = typer.Option(
            False, "--normalize-obs", help="Standardise the observations (SB3 VecNormalize; "
            "statistics frozen for the evaluation)."),
        control: str = typer.Option(
            "full", "--control", help="What PPO controls: full (acceleration and curvature) "
            "or longitudinal (acceleration; the curvature follows the log)."),
        out: Path = typer.Option(None, "--out", help="Write the table, JSON and plot here."),
        json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
    ) -> None:
        """PPO with and without predictions in the observation (and with true futures)."""
        try:
            import stable_baselines3  # noqa: F401
        except ImportError:
            raise ConfigError("rl-study needs stable-baselines3: pip install "
                              "'thomas-env[rl]'") from None
        from thomas_env.studies.rl import (
            CONDITIONS,
            StudyConfig,
            run_study,
            study_markdown,
            write_study,
        )

        if out is not None:
            from thomas_env.commands.evaluate import check_out_dir

            check_out_dir(out)
        cfg = StudyConfig(steps=steps, seeds=seeds, eval_cases=eval_cases,
                          train_cases=train_cases, predictor=predictor,
                          conditions=tuple(condition) or CONDITIONS, background=background,
                          modes=modes, prediction_steps=prediction_steps,
                          normalize_obs=normalize_obs, control=control)
        res = run_study(cfg)
        if out is not None:
            res["files"] = write_study(res, out)
        if json_out:
            typer.echo(json.dumps(res))
        else:
            typer.echo(study_markdown(res))
