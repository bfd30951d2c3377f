"""``thomas-env generate``: highway-env scenes written as INTERACTION case files + lanelet2 maps.

* ``thomas-env generate --scenario NAME --cases N --seed S --out DIR [--split train|val]
  [--gzip]`` writes ``DIR/maps/NAME.osm`` and ``DIR/<split>/NAME_<split>.csv`` (``.csv.gz``
  with ``--gzip``). The same command twice gives identical files.
* ``thomas-env generate --default [--out DIR]`` regenerates the bundled default data
  (:data:`scenarios.DEFAULT_DATA`: train and val splits of four scenario types, fixed seeds)
  byte for byte; without ``--out`` it rewrites the bundled folder in place.
* ``thomas-env generate --realistic --out DIR`` writes the realistic data set
  (:data:`scenarios.REALISTIC_DATA`: the default case counts on randomised maps,
  :class:`scenarios.Geometry`, with :class:`scenarios.Realism`'s parked cars, stop lines,
  pedestrians and cyclists, per-driver behaviour and sizes, tracker noise);
  ``--scenario NAME --realistic`` writes one such file.
* ``--scenario NAME --map N`` generates on the scenario type's randomised map ``N``
  (``DIR/maps/NAME-mapN.osm``, ``DIR/<split>/NAME-mapN_<split>.csv``), with or without
  ``--realistic``.
* ``--realistic --signals P``: in a share ``P`` of the episodes the intersection approaches
  run fixed-time traffic signals instead of stop lines (``Realism.signal_probability``).
* ``--realistic --speed-wander S``: every moving driver's desired speed wanders with std
  ``S`` of its own (``Realism.speed_wander``).
* ``thomas-env generate --list`` lists the scenario ids.

Progress goes to stderr; ``--json`` prints one JSON object on stdout: ``files`` (path, kind,
bytes, cases, agents, rows), ``cases``, ``agents``, ``bytes``, ``seconds``.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import typer

from thomas_env.errors import ConfigError


def _stderr(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


class _Progress:
    """Prints ``label: done/total cases`` to stderr at each tenth of the way and at the end."""

    def __init__(self) -> None:
        self.shown: dict[str, int] = {}

    def __call__(self, label: str, done: int, total: int) -> None:
        step = max(1, total // 10)
        last = self.shown.get(label, -step)
        if done >= total or done - last >= step:
            if self.shown.get(label) != done:
                _stderr(f"  {label}: {done}/{total} cases")
            self.shown[label] = done


def register(app: typer.Typer) -> None:
    @app.command("generate")
    def generate(
        scenario: str = typer.Option(None, "--scenario", help="Scenario id (see --list)."),
        cases: int = typer.Option(None, "--cases", help="With --scenario: number of cases "
                                  "to generate (default 100)."),
        seed: int = typer.Option(None, "--seed", help="With --scenario: generator seed "
                                 "(default 0)."),
        out: Path = typer.Option(None, "--out", help="Output folder (maps/, train/, val/)."),
        split: str = typer.Option(None, "--split", help="With --scenario: train or val "
                                  "(default train)."),
        gzip_out: bool = typer.Option(False, "--gzip", help="With --scenario: write the case "
                                      "file as .csv.gz."),
        default: bool = typer.Option(
            False, "--default", help="Regenerate the bundled default data (all splits)."),
        realistic: bool = typer.Option(
            False, "--realistic",
            help="Realistic traffic (docs/data.md): with --scenario, one file; alone, the "
                 "whole realistic data set (train and val of the four default scenario "
                 "types) under --out."),
        variant: int = typer.Option(
            0, "--map",
            help="With --scenario: generate on the scenario type's randomised map N >= 1 "
                 "(docs/data.md, 'Randomised maps'); 0: the scenario's own map."),
        signals: float = typer.Option(
            0.0, "--signals", metavar="P",
            help="With --realistic: share of the episodes whose intersection approaches run "
                 "fixed-time traffic signals instead of stop lines (docs/data.md, 'Traffic "
                 "signals'); 0, the default, gives the documented realistic data set."),
        speed_wander: float = typer.Option(
            0.0, "--speed-wander", metavar="S",
            help="With --realistic: std of every moving driver's desired-speed wander, a "
                 "share of its desired speed (docs/data.md, 'Speed wander'); 0, the default, "
                 "gives the documented realistic data set."),
        force: bool = typer.Option(
            False, "--force", help="With --scenario: replace the case file if --out has it "
                                   "(either .csv or .csv.gz)."),
        list_only: bool = typer.Option(False, "--list", help="List the scenario ids."),
        json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
    ) -> None:
        """Generate highway-env scenes as INTERACTION case files and a lanelet2 map."""
        import scenarios

        if list_only:
            rows = [{"id": sid, "env_id": cfg.env_id, "description": cfg.description}
                    for sid, cfg in scenarios.SCENARIOS.items()]
            if json_out:
                typer.echo(json.dumps({"scenarios": rows}))
            else:
                for r in rows:
                    typer.echo(f"{r['id']:<30} {r['env_id']:<30} {r['description']}")
            return
        from scenarios import files as sf

        t0 = time.perf_counter()
        if out is not None and out.exists() and not out.is_dir():
            raise ConfigError(f"--out {out}: is a file, not a folder")
        if signals and not realistic:
            raise ConfigError("--signals is part of the realistic traffic: add --realistic")
        if speed_wander and not realistic:
            raise ConfigError("--speed-wander is part of the realistic traffic: add "
                              "--realistic")
        if variant and scenario is None:
            raise ConfigError("--map N picks a randomised map of one scenario type: give "
                              "--scenario")
        if scenario is None and (default or realistic):
            given = [flag for flag, v in (("--cases", cases), ("--seed", seed),
                                          ("--split", split)) if v is not None]
            given += ["--gzip"] if gzip_out else []
            if given:
                raise ConfigError(
                    f"{', '.join(given)} choose{'s' if len(given) == 1 else ''} one scenario's "
                    f"file (with --scenario); {'--default' if default else '--realistic'} "
                    "alone writes the whole data set with its documented case counts, seeds "
                    "and files (docs/data.md)")
        if realistic and scenario is None:
            if default:
                raise ConfigError("--default is the bundled data; --realistic alone writes the "
                                  "realistic data set: give one of them")
            if out is None:
                raise ConfigError("--realistic: give --out DIR (the realistic data set is "
                                  "not bundled)")
            _stderr(f"generating the realistic data set in {out}")
            show = _Progress()
            files = sf.generate_default(
                out, realistic=True, signals=signals, speed_wander=speed_wander,
                progress=lambda spec, done, total: show(spec.relpath, done, total))
        elif default:
            if scenario is not None:
                raise ConfigError("--default regenerates every scenario: drop --scenario")
            target = scenarios.default_data_dir() if out is None else out
            _stderr(f"regenerating the default data in {target}")
            show = _Progress()
            files = sf.generate_default(
                target, progress=lambda spec, done, total: show(spec.relpath, done, total))
        else:
            if scenario is None:
                raise ConfigError("give --scenario NAME (see --list) or --default")
            if out is None:
                raise ConfigError("give --out DIR for the generated files")
            cases = 100 if cases is None else cases
            seed = 0 if seed is None else seed
            split = "train" if split is None else split
            if seed < 0:
                raise ConfigError(f"--seed must be >= 0, got {seed}")
            name = scenarios.scenario_config(scenario, variant).scenario_id
            there = [p for p in (sf.case_file_path(out, name, split, c) for c in (False, True))
                     if p.exists()]
            if there and not force:
                raise ConfigError(f"--out {out}: already holds {there[0]}; pass --force to "
                                  "replace it, or choose another folder")
            _stderr(f"generating {cases} {split} cases of {name} (seed {seed}) in {out}")

            show = _Progress()
            files = sf.generate_files(
                scenario, cases, seed, out, split=split, compress=gzip_out,
                progress=lambda done, total: show(name, done, total), realistic=realistic,
                variant=variant, signals=signals, speed_wander=speed_wander)
            # --force: the new file has replaced its namesake; the other compression's twin,
            # which would be read too, goes only now (a refused option removes nothing)
            written = sf.case_file_path(out, name, split, gzip_out)
            for p in there:
                if p != written:
                    p.unlink()
        seconds = time.perf_counter() - t0
        summary = {
            "files": files,
            "cases": int(sum(f.get("cases", 0) for f in files)),
            "agents": int(sum(f.get("agents", 0) for f in files)),
            "bytes": int(sum(f["bytes"] for f in files)),
            "seconds": round(seconds, 2),
        }
        if json_out:
            typer.echo(json.dumps(summary))
        else:
            for f in files:
                extra = f", {f['cases']} cases, {f['agents']} agents" if "cases" in f else ""
                typer.echo(f"{f['path']}: {f['bytes']:,} bytes{extra}")
            typer.echo(f"{summary['cases']} cases, {summary['bytes']:,} bytes in "
                       f"{seconds:.1f} s")
