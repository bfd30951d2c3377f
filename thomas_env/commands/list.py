"""``thomas-env list``: every registered predictor with its metadata.

::

    thomas-env list [--json | --markdown]

Reads the predictor registry (:func:`thomas_env.predictor.predictor_specs`): the built-ins of
:data:`thomas_env.predictor.BUILTINS` and the plugins found through the
``thomas_env.predictors`` entry-point group, none of them imported. For each: id, description,
entry point, trainer (``thomas-env train``), default checkpoint, the paper tables it fills a
row of (``thomas-env benchmark``) and where it was registered. ``--json`` prints one JSON list
on stdout, one object per predictor (:meth:`~thomas_env.predictor.PredictorSpec.to_dict`:
``id``, ``description``, ``entry_point``, ``kwargs``, ``trainer``, ``tables``, ``checkpoint``,
``builtin``, ``source``), sorted by id. ``--markdown`` prints the built-ins as the README's
table of predictors (:func:`markdown_table`; a test checks the README holds exactly it).
"""

from __future__ import annotations

import json

import typer


def _text(specs) -> str:
    n_builtin = sum(s.builtin for s in specs)
    lines = [f"{len(specs)} predictors ({n_builtin} built-in, {len(specs) - n_builtin} "
             "plugin); --json for every field", ""]
    for s in specs:
        d = s.to_dict()
        kind = "built-in" if s.builtin else s.source
        lines.append(f"{s.id} ({kind})")
        if s.description:
            lines.append(f"  {s.description}")
        lines.append(f"  entry point: {d['entry_point']}")
        lines.append(f"  trainer:     {s.trainer or '-'}")
        lines.append(f"  checkpoint:  {s.checkpoint or '-'}")
        lines.append(f"  tables:      {', '.join(s.tables) or '-'}")
        if s.kwargs:
            lines.append(f"  defaults:    {d['kwargs']}")
        lines.append("")
    return "\n".join(lines).rstrip()


def markdown_table(specs) -> str:
    """The Markdown table of the built-in predictors in ``specs`` (id, description, trainer,
    paper tables), in registration order."""
    rows = ["| id | what | trainable | paper tables |", "|---|---|---|---|"]
    for s in specs:
        if not s.builtin:
            continue
        tables = ", ".join(t.replace("table", "Table ") for t in s.tables) or "-"
        rows.append(f"| `{s.id}` | {s.description} | {'yes' if s.trainer else '-'} | "
                    f"{tables} |")
    return "\n".join(rows)


def register(app: typer.Typer) -> None:
    @app.command("list")
    def list_cmd(
        json_out: bool = typer.Option(False, "--json", help="Print one JSON list on stdout, "
                                      "one object per predictor."),
        markdown: bool = typer.Option(False, "--markdown", help="Print the built-ins as the "
                                      "README's Markdown table."),
    ) -> None:
        """List every registered predictor (built-in and plugins) with its trainer, default
        checkpoint and paper tables."""
        from thomas_env.predictor import predictor_specs

        specs = predictor_specs()
        if json_out:
            typer.echo(json.dumps([s.to_dict() for s in specs]))
        elif markdown:
            from thomas_env.predictor import BUILTINS

            typer.echo(markdown_table([BUILTINS[i] for i in BUILTINS]))
        else:
            typer.echo(_text(specs))
