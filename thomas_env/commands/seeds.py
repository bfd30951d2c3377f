"""``thomas-env seeds``: several training runs of each model on the same cases, as means with
95 % t intervals over the runs (:mod:`thomas_env.evaluation.seeds`).

Each GROUP is ``[NAME=]PREDICTOR[=CHECKPOINTS]``: a predictor id and a glob of its training
runs' checkpoints (one per seed; quote the glob), or a bare id for its shipped weights. Scored on
the bundled val split, the val split of every ``--data``, and the real Argoverse 2 windows.
Prints Markdown tables (minSFDE in m, rates in %); ``--json`` prints one JSON object (rates as
fractions); ``--out DIR`` writes ``seeds.md`` and ``seeds.json``. Progress on stderr.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer

from thomas_env.commands.options import lenient_option
from thomas_env.commands.strict_json import finite_or_none
from thomas_env.errors import ConfigError


def register(app: typer.Typer) -> None:
    @app.command("seeds")
    def seeds_cmd(
        groups: list[str] = typer.Argument(
            ..., metavar="GROUP...",
            help="[NAME=]PREDICTOR[=CHECKPOINTS]: e.g. thomas=thomas-v0='runs/thomas-s*.pt', "
                 "or constant-velocity-v0."),
        data: list[str] = typer.Option(
            [], "--data", help="Also score the --split of this data set (repeat)."),
        split: str = typer.Option("val", "--split", help="Split of every --data."),
        lenient: bool = lenient_option(),
        bundled: bool = typer.Option(
            True, "--bundled/--no-bundled", help="Score the bundled val split."),
        real: bool = typer.Option(
            True, "--real/--no-real", help="Score the real Argoverse 2 windows."),
        diff: list[str] = typer.Option(
            [], "--diff", help="A,B: the difference A - B seed by seed (repeat)."),
        max_cases: int | None = typer.Option(
            None, "--max-cases", help="At most this many cases per data set, evenly spread."),
        k: int = typer.Option(6, "--k", help="Modes scored [modes]."),
        threads: int | None = typer.Option(None, "--threads", help="torch CPU threads."),
        workers: int = typer.Option(1, "--workers", help="Evaluation processes."),
        out: Path | None = typer.Option(None, "--out", help="Write seeds.md and seeds.json here."),
        json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
        progress: bool = typer.Option(True, "--progress/--no-progress", help="Progress bars."),
    ) -> None:
        """Training runs of each model scored together: mean [95 % t interval] over seeds."""
        from thomas_env.commands.evaluate import check_out_dir, load_eval_scenes, scenes_split
        from thomas_env.evaluation import EvaluationConfig, RunOptions
        from thomas_env.evaluation.seeds import parse_group, run_seed_table, seed_markdown
        from thomas_env.metrics import MetricConfig

        check_out_dir(out)
        pairs = []
        for d in diff:
            a, sep, b = d.partition(",")
            if not sep or not a or not b:
                raise ConfigError(f"--diff {d!r}: write A,B (two group names)")
            pairs.append((a.strip(), b.strip()))
        parsed = [parse_group(g) for g in groups]
        datasets: dict = {}
        if bundled:
            scenes, _ = load_eval_scenes(None, "val", max_cases, progress)
            datasets["bundled val"] = scenes
        for d in data:
            scenes, where = load_eval_scenes(d, split, max_cases, progress, lenient)
            datasets[f"{where} ({scenes_split(d, split, scenes)})"] = scenes
        config = EvaluationConfig(metric=MetricConfig(k=k))
        run = RunOptions(workers=workers, threads=threads, progress=progress)
        table = run_seed_table(parsed, datasets, real=real, diffs=pairs, config=config, run=run,
                               note=lambda m: print(m, file=sys.stderr, flush=True))
        md = seed_markdown(table)
        if out is not None:
            (out / "seeds.json").write_text(json.dumps(finite_or_none(table), indent=2))
            (out / "seeds.md").write_text(md)
            print(f"wrote {out / 'seeds.md'} and {out / 'seeds.json'}", file=sys.stderr)
        if json_out:
            typer.echo(json.dumps(finite_or_none(table)))
        else:
            typer.echo(md, nl=False)


