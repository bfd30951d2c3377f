"""``thomas-env score``: score an INTERPRET multi-agent submission against ground truth."""

from __future__ import annotations

import json
import sys

import typer

from thomas_env.datatypes import NUM_MODES


def register(app: typer.Typer) -> None:
    @app.command("score")
    def score(
        submission: str = typer.Option(
            ..., "--submission", help="Directory or .zip of <scenario>_sub.csv files."
        ),
        ground_truth: str = typer.Option(
            ..., "--ground-truth",
            help="Ground-truth case files (<scenario>_val.csv): a folder of them, or one file."
        ),
        json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
        allow_missing: bool = typer.Option(
            False, "--allow-missing", help="Count agents with missing rows as misses."
        ),
        k: int = typer.Option(NUM_MODES, "--k", help="Modes to score (the first k of the file)."),
        collision: str = typer.Option(
            "circles", "--collision", help="Collision kernel: circles (INTERPRET) or boxes."
        ),
        miss_speed: str = typer.Option(
            "own", "--miss-speed", help="Speed for the miss threshold: own (default) or ego."
        ),
        max_unzipped_mb: float = typer.Option(
            128.0,
            "--max-unzipped-mb",
            help="Cap [MiB] on the decompressed size of a zip submission (against zip bombs); "
            "raise it for a larger real submission.",
        ),
        conditional: bool = typer.Option(
            False, "--conditional",
            help="Conditional track: the ego's future was given; score the others (the ego: "
                 "each case's interesting_agent, else the rule of evaluate --conditional).",
        ),
    ) -> None:
        """Leaderboard metrics of an INTERPRET submission, overall and per scenario.

        Rates are fractions. The ego (interesting_agent) is excluded from every metric but
        EgoCollisionRate. With --conditional the submission is scored as the conditional
        track (the ego's future was given; ground truth without interesting_agent marks the
        ego as evaluate --conditional does).
        """
        from thomas_env.errors import ConfigError, SubmissionError
        from thomas_env.evaluation.submission import format_score, score_submission
        from thomas_env.metrics import MetricConfig

        if not max_unzipped_mb > 0 or max_unzipped_mb == float("inf"):
            raise SubmissionError(f"--max-unzipped-mb must be a positive, finite number, got "
                                  f"{max_unzipped_mb}")

        cfg = MetricConfig(collision=collision, miss_speed=miss_speed)
        result = score_submission(
            submission,
            ground_truth,
            k=k,
            allow_missing=allow_missing,
            config=cfg,
            progress=lambda m: print(m, file=sys.stderr, flush=True),
            max_unzipped_bytes=max(1, int(max_unzipped_mb * 2**20)),
            conditional=conditional,
        )
        if not result.overall.get("cases"):
            raise ConfigError(
                f"nothing to score: no case of the ground truth {ground_truth} has a scored "
                "agent (a track to predict) logged at frames 11..40, so every metric would "
                "be undefined (evaluate refuses such data alike)")
        if json_out:
            for n in result.notes:
                print(f"note: {n}", file=sys.stderr)
            typer.echo(json.dumps(result.to_dict()))
        else:
            typer.echo(format_score(result))
