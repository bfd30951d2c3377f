"""``thomas-env inspect PATH``: what a data path holds and what loading it keeps.

Prints a table of files, scenarios, cases, agents by type, rows read, rows loaded, lanelets, the
lanelets with a bound chained from several ways, and skipped primitives (``--json``: one JSON
object on stdout, :meth:`LoadReport.to_dict` plus the arguments: ``lanelets_chained`` counts
those lanelets and ``chained`` lists them, each with its chained sides' way ids and bound ids).
Warnings go to stderr (and are in the JSON's ``warnings``), among them a file with a header line
and no data rows. With no PATH the bundled default data is inspected.
"""

from __future__ import annotations

import json
import sys

import typer


def _table(report, path_label: str) -> None:
    from rich.console import Console
    from rich.table import Table

    d = report.to_dict()
    out = Console(file=sys.stdout, soft_wrap=False)
    t = Table(title=f"thomas-env inspect {path_label}", show_header=True, header_style="bold")
    t.add_column("item")
    t.add_column("value", overflow="fold")

    def short(items: list[str], k: int = 6) -> str:
        head = ", ".join(items[:k])
        return head + (f", ... ({len(items)} in all)" if len(items) > k else "")

    t.add_row("format", d["format"] or "-")
    t.add_row("files", f"{len(d['files'])}: {short(d['files'], 4)}" if d["files"] else "0")
    t.add_row("maps", short(d["maps"], 4) if d["maps"] else "-")
    t.add_row("scenarios", f"{len(d['scenarios'])}: {short(d['scenarios'])}"
              if d["scenarios"] else "0")
    t.add_row("cases", f"{d['cases']:,}")
    t.add_row("agents", f"{d['agents']:,}")
    by_type = ", ".join(f"{k} {v:,}" for k, v in d["agents_by_type"].items())
    t.add_row("agents by type", by_type or "-")
    t.add_row("rows read", f"{d['rows_read']:,}")
    t.add_row("rows loaded", f"{d['rows_loaded']:,}")
    t.add_row("rows not in any scene", f"{d['rows_dropped']:,}")
    t.add_row("lanelets", f"{d['lanelets']:,}")
    t.add_row("lanelets with chained bounds", f"{d['lanelets_chained']:,}")
    t.add_row("skipped", str(len(d["skipped"])))
    out.print(t)
    if d["skipped"]:
        s = Table(title="skipped primitives", show_header=True, header_style="bold")
        s.add_column("element")
        s.add_column("file", overflow="fold")
        s.add_column("reason", overflow="fold")
        for e in d["skipped"][:50]:
            s.add_row(str(e["element"]), str(e["file"]), str(e["reason"]))
        out.print(s)
        if len(d["skipped"]) > 50:
            out.print(f"... and {len(d['skipped']) - 50} more (see --json)")


def register(app: typer.Typer) -> None:
    @app.command("inspect")
    def inspect(
        path: str = typer.Argument(
            None, help="Case/track CSV, INTERACTION v1.2 root, AV2 scenario, or map. "
            "Default: the bundled scenes."
        ),
        map_file: str = typer.Option(None, "--map", help="lanelet2 map (.osm / .osm_xy) to use."),
        fmt: str = typer.Option(
            "auto", "--format", help="auto, interaction, interaction-tracks or av2."
        ),
        split: str = typer.Option("val", "--split",
                                  help="Split folder of an INTERACTION or Argoverse 2 root."),
        lenient: bool = typer.Option(
            False, "--lenient", help="Skip bad tracks / map primitives and report them."
        ),
        max_cases: int = typer.Option(None, "--max-cases", help="Stop after this many cases."),
        json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
    ) -> None:
        """Read PATH and report files, cases, agents, rows read/loaded, lanelets, skips."""
        from thomas_env.data import load_dataset
        from thomas_env.errors import ConfigError

        if max_cases is not None and max_cases < 1:
            raise ConfigError(f"--max-cases must be >= 1, got {max_cases}")
        _, report = load_dataset(
            path, split=split, map=map_file, format=fmt, lenient=lenient, max_cases=max_cases
        )
        for w in report.warnings:
            print(f"warning: {w}", file=sys.stderr)
        if json_out:
            d = report.to_dict()
            d["path"] = path if path is not None else "(bundled default data)"
            typer.echo(json.dumps(d))
        else:
            _table(report, path if path is not None else "(bundled default data)")
