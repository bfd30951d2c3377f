"""``thomas-env simulate``: how close to the log is a simulated background?

Every agent of each case is driven by the chosen background (``--background log|idm|predictor``,
repeatable; ``predictor`` with ``--predictor ID``, repeatable) from the last history step to the
end of the log (or ``--horizon`` steps), and compared with the log
(:mod:`thomas_env.evaluation.realism`: ADE, FDE, collision rate, off-road rate, progress).
Prints a table; ``--json`` one JSON object with ``rows``.
"""

from __future__ import annotations

import json

import typer

from thomas_env.commands.evaluate import DATA_HELP, load_eval_scenes, scenes_split
from thomas_env.commands.options import lenient_option


def register(app: typer.Typer) -> None:
    @app.command("simulate")
    def simulate(
        background: list[str] = typer.Option(
            ["log", "idm"], "--background", help="log | idm | predictor (repeat)."),
        predictor: list[str] = typer.Option(
            [], "--predictor", help="Predictor(s) driving the 'predictor' background."),
        data: str = typer.Option(None, "--data", help=DATA_HELP),
        split: str = typer.Option("val", "--split", help="Split sub-folder."),
        max_cases: int = typer.Option(None, "--max-cases",
                                      help="At most N cases, evenly spread."),
        horizon: int = typer.Option(None, "--horizon", help="Rollout length [steps]."),
        replan_every: int = typer.Option(5, "--replan-every",
                                         help="Steps between predictions [steps]."),
        lenient: bool = lenient_option(),
        json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
    ) -> None:
        """Roll out backgrounds and compare them with the log (realism table)."""
        from thomas_env.errors import ConfigError
        from thomas_env.evaluation.realism import realism, realism_markdown

        if "predictor" in background and not predictor:
            raise ConfigError("--background predictor needs at least one --predictor ID")
        scenes, where = load_eval_scenes(data, split, max_cases, lenient=lenient)
        split = scenes_split(data, split, scenes)
        rows = []
        for bg in background:
            for pred in (predictor if bg == "predictor" else [None]):
                rows.append(realism(scenes, bg, pred, replan_every=replan_every,
                                    horizon=horizon))
        if json_out:
            from thomas_env.commands.strict_json import finite_or_none

            # strict JSON: a figure no case defines (NaN) is null
            typer.echo(json.dumps(finite_or_none({"rows": rows, "data": where, "split": split}),
                                  allow_nan=False))
        else:
            typer.echo(realism_markdown(rows, f"{where} [{split}]"))
