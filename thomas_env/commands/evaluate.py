"""``thomas-env evaluate`` and ``thomas-env benchmark``: score predictors on logged cases.

Both print the paper's Table 1 layout (marginal minADE, minFDE, MR; joint minSADE, minSFDE, SMR,
SCR, cSMR; kernel, cases, ms/scene) with rates in percent; ``--json`` prints exactly one JSON
object on stdout instead (rates as fractions), ``--out DIR`` writes ``results.md``,
``results.csv``, ``results.json`` and ``cases.jsonl``. Progress and notes go to stderr.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import typer

from thomas_env.commands.options import (
    device_option,
    lenient_option,
    precision_option,
    resolve_device_option,
)
from thomas_env.datatypes import FUTURE_STEPS, HISTORY_STEPS, NUM_MODES
from thomas_env.errors import ConfigError, DataError, ThomasEnvError

DATA_HELP = (
    "Scene files or directory (INTERACTION v1.2 layout, Argoverse 2, generated); "
    "omit or 'default' for the bundled default data."
)


def _err(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def load_eval_scenes(data: str | None, split: str, max_cases: int | None,
                     progress: bool = True, lenient: bool = False) -> tuple[list, str]:
    """Scenes to evaluate and a description of where they came from.

    Args:
        data: path, or None / ``"default"`` for the bundled default data.
        split: ``train`` / ``val`` / ``test`` sub-folder (INTERACTION or Argoverse 2 layout).
        max_cases: keep at most this many cases, evenly spread over the split
            (:func:`thomas_env.data.spread_subset`: every scenario is represented, not just the
            first file's); None: all. From Argoverse 2 scenarios only those are read.
        progress: a progress bar over the files loaded, on stderr.
        lenient: skip bad tracks and map elements instead of stopping at the first (the
            count and the first few on stderr).
    """
    from thomas_env import data as data_mod

    if max_cases is not None and max_cases < 1:
        raise ConfigError(f"--max-cases must be >= 1, got {max_cases}")
    path = None if data in (None, "", "default") else data
    _err(f"loading {split} scenes from {path or 'the bundled default data'}")
    files = data_mod.av2_folder_files(path, split)
    if max_cases is not None and max_cases < len(files):
        _err(f"--max-cases {max_cases}: {max_cases} of {len(files)} Argoverse 2 scenarios, "
             "evenly spread over the split (only those are read)")
        return data_mod.load_av2_spread(files, max_cases), str(path)
    report = data_mod.LoadReport()
    try:
        scenes = data_mod.select_scenes(path, split=split, progress=progress, report=report,
                                        lenient=lenient)
    except DataError as e:
        if lenient or e.row in (None, 1):  # not one track's or element's (line 1: the header)
            raise
        raise DataError(f"{e.message} (--lenient skips bad tracks and map elements)",
                        file=e.file, row=e.row, field=e.field) from None
    for note in (report.skipped_note(), report.missing_map_note()):
        if note is not None:
            _err(note)
    if max_cases is not None and max_cases < len(scenes):
        _err(f"--max-cases {max_cases}: {max_cases} of {len(scenes)} cases, evenly spread "
             "over the split")
        scenes = data_mod.select_scenes(scenes=scenes, max_cases=max_cases)
    if not scenes:
        raise ConfigError(f"no scenes found in {data or 'the default data'} (split {split!r})")
    if path is None:
        try:
            where = f"default ({data_mod.default_data_dir()})"
        except (ThomasEnvError, AttributeError):
            where = "default"
    else:
        where = str(path)
    return scenes, where


def scenes_split(data: str | None, split: str, scenes) -> str:
    """The split to report for ``scenes`` loaded from ``data`` with ``--split split``: ``split``,
    except where ``data`` is a file or a folder without the split's folder (a split folder
    itself), which ``--split`` cannot pick from; then the split that all the scenes' files
    name, with a note on stderr where it differs (evaluating ``root/val --split train``
    scored val cases and reported them as train)."""
    from thomas_env.data import split_dirs

    if data in (None, "", "default"):
        return split
    p = Path(data)
    if p.is_dir() and split_dirs(p, split):
        return split
    have = sorted({s.source.split for s in scenes} - {""})
    if len(have) == 1 and have[0] != split:
        _err(f"note: --split {split} does not pick from {data} (a file, or a folder of one "
             f"split's files): its cases are {have[0]} cases, and are reported as such")
        return have[0]
    return split


def with_checkpoints(ids: list[str], checkpoints: list[str]) -> list:
    """Predictor ids, with those named in ``checkpoints`` (``PATH`` for a single id, or
    ``ID=PATH``) replaced by instances loading that checkpoint and named ``ID[file name]``.

    Raises:
        ConfigError: ``PATH`` with several ids, an ``ID=`` that is not among ``ids``, a
            missing file.
    """
    from thomas_env.predictor import make_predictor

    if not checkpoints:
        return ids
    by_id: dict[str, str] = {}
    for c in checkpoints:
        pid, sep, path = c.partition("=")
        if not sep:
            if len(ids) != 1:
                raise ConfigError(f"--checkpoint {c!r}: with several --predictor ids write "
                                  "ID=PATH")
            pid, path = ids[0], c
        if pid not in ids:
            raise ConfigError(f"--checkpoint {c!r}: {pid!r} is not one of the --predictor ids "
                              f"({', '.join(ids)})")
        if Path(path).is_dir():
            raise ConfigError(f"--checkpoint {c!r}: {path!r} is a folder, not a checkpoint file")
        if not Path(path).is_file():
            raise ConfigError(f"--checkpoint {c!r}: no such file {path!r}")
        if pid in by_id:  # the later one replaced the earlier without a word
            raise ConfigError(f"--checkpoint {c!r}: {pid} has a checkpoint already "
                              f"({by_id[pid]!r}); one per id: compare runs with thomas-env "
                              "seeds, or register the second under its own id")
        by_id[pid] = path
    out: list = []
    for pid in ids:
        if pid not in by_id:
            out.append(pid)
            continue
        try:
            p = make_predictor(pid, checkpoint=by_id[pid])
        except TypeError as e:  # the constructor (or its config) has no checkpoint= keyword
            if "checkpoint" not in str(e):
                raise
            raise ConfigError(f"--checkpoint {by_id[pid]!r}: {pid} has no weights to load "
                              "(it takes no checkpoint=); give weights to a learned predictor"
                              ) from None
        try:
            p.name = f"{pid}[{Path(by_id[pid]).name}]"
        except AttributeError:  # a predictor with a read-only name keeps it
            pass
        try:
            # the weights' identity, in the run manifest: --resume refuses a changed file
            # (train --out rewrites its checkpoint after every epoch)
            p.weights_sha256 = file_sha256(by_id[pid])
        except AttributeError:
            pass
        out.append(p)
    return out


def file_sha256(path: str | Path) -> str:
    """SHA-256 hex digest of a file's bytes (read in 1 MiB blocks)."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


#: ``meta["data"]`` of a checkpoint trained on the bundled default data
BUNDLED_TRAINING_DATA = "bundled"


def bundled_weights(ids) -> list[str]:
    """The registered ids among ``ids`` whose default checkpoint was trained on the bundled
    generated data (its ``meta["data"]`` is :data:`BUNDLED_TRAINING_DATA`), in order.

    Ids that are not strings (instances, e.g. with a ``--checkpoint`` of their own), unknown
    ids, predictors without weights and unreadable checkpoints are left out."""
    from thomas_env.predictor import predictor_spec

    out = []
    for pid in ids:
        if not isinstance(pid, str):
            continue
        try:
            ckpt = predictor_spec(pid).checkpoint
        except ThomasEnvError:
            continue
        if ckpt is None:
            continue
        path = Path(ckpt)
        if not path.is_absolute():
            import predictors

            path = Path(predictors.__file__).resolve().parent.parent / path
        if _checkpoint_data(str(path)) == BUNDLED_TRAINING_DATA:
            out.append(pid)
    return out


def _checkpoint_data(path: str) -> str | None:
    """``meta["data"]`` of the checkpoint ``path`` (None when absent or unreadable)."""
    from predictors.common.checkpoint import checkpoint_meta

    try:
        data = checkpoint_meta(path).get("data")
    except ThomasEnvError:  # a note only: an unreadable file fails later, clearly
        return None
    return data if isinstance(data, str) else None


def note_bundled_weights(ids, data: str | None) -> str | None:
    """The stderr note of ``evaluate`` / ``benchmark`` on data other than the bundled default:
    which of ``ids`` run weights trained on the bundled generated scenes only, and what to use
    on real traffic instead (None: no such id, or the data is the bundled default)."""
    if data in (None, "", "default"):
        return None
    names = bundled_weights(ids)
    if not names:
        return None
    shown = ", ".join(names[:4]) + (f" and {len(names) - 4} more" if len(names) > 4 else "")
    return (f"note: {shown} run{'s' if len(names) == 1 else ''} weights trained on the bundled "
            "generated highway-env scenes only; on real traffic they do not hold up "
            "(docs/models.md, 'Real traffic: which weights'). The *-realistic-v0 and "
            "thomas-realistic-v1 built-ins are trained on the realistic generated set; for real "
            "numbers train on your data: thomas-env train -p ID "
            f"--data {data} (docs/training.md).")


def check_out_dir(out: Path | None, option: str = "--out") -> None:
    """Fail before any work when ``out`` cannot take the results: an existing file, or a folder
    that cannot be created or written into. Creates the folder."""
    if out is None:
        return
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{option} {out}: is a file; give a folder for the results")
    from thomas_env.evaluation.report import check_writable

    check_writable(out, f"{option} {out}: cannot write there")


def _run_and_report(predictors: list, scenes: list, config, run, *, json_out: bool,
                    by_scenario: bool = False, extra: dict | None = None,
                    after=None) -> None:
    """Evaluate (``config``: :class:`~thomas_env.evaluation.EvaluationConfig`, ``run``:
    :class:`~thomas_env.evaluation.RunOptions`, whose ``settings`` name the data), print the
    notes on stderr, write ``run.out_dir`` and print the table (or ``--json``). ``after``:
    optional ``after(result) -> dict`` of further entries, merged into ``extra``."""
    import json

    from thomas_env.evaluation import evaluate, rich_table, write_result

    out = run.out_dir
    _err(f"evaluating {len(predictors)} predictor(s) on {len(scenes)} case(s) from "
         f"{run.settings.get('data')}")
    result = evaluate(predictors, scenes, config, run)
    if after is not None:
        extra = {**(extra or {}), **after(result)}
    if result.settings.get("resumed_cases"):
        _err(f"resumed: {result.settings['resumed_cases']} case result(s) read back from "
             f"{result.settings['run_folder']}")
    if config.conditional:
        _err(f"conditional: the ego's logged future is given; "
             f"{len(scenes) - result.settings.get('cases_without_ego', 0)} case(s) scored, "
             f"{result.settings.get('cases_without_ego', 0)} without an agent logged for the "
             "whole horizon left out")
        for name in result.settings.get("unconditional", []):
            _err(f"note: {name} does not read conditions: scored without the ego's future, "
                 "as the unconditional baseline (same cases, same ego left out)")
    for r in result.results:
        if r.num_unforecast is not None and r.num_unforecast.sum():
            _err(f"note: {r.predictor} did not forecast {int(r.num_unforecast.sum())} of "
                 f"{int(r.num_targets.sum())} scored agents: they count as misses, and its "
                 "minADE/minFDE/minSADE/minSFDE average over the agents it forecast only")
    short = result.settings.get("cases_with_short_future", 0)
    if short:
        _err(f"note: {short} of {len(scenes)} case(s) log fewer than {config.future_steps} "
             "future steps and are not scored")
    written = write_result(result, out) if out is not None else {}
    for kind, p in written.items():
        _err(f"wrote {kind}: {p}")
    if json_out:
        obj = result.to_dict()
        obj["device"] = result.settings.get("device", "cpu")
        if by_scenario:
            obj["by_scenario"] = result.scenario_rows()
        if out is not None:
            obj["out"] = str(out)
        obj.update(extra or {})
        typer.echo(json.dumps(obj, allow_nan=False))
        return
    from rich.console import Console

    console = Console() if sys.stdout.isatty() else Console(width=200)
    console.print(rich_table(result))
    if by_scenario:
        from thomas_env.evaluation.report import scenario_table

        console.print(scenario_table(result))
    if (extra or {}).get("bands"):
        console.print(bands_table(extra["bands"]))
    for note in (extra or {}).get("skipped", []):
        _err(f"skipped {note['predictor']}: {note['reason']}")


def bands_table(bands: dict):
    """A rich table of :func:`thomas_env.evaluation.diagnostics.error_bands` results, one row
    per predictor: agents and minFDE [m] in each speed, lane-distance and progress band."""
    from rich.table import Table

    first = next(iter(bands.values()))

    def label(b, unit):
        hi = "inf" if b["high"] is None else f"{b['high']:g}"
        return f"{b['low']:g}-{hi} {unit}"

    t = Table(title="minFDE \\[m] by speed, by distance from the lane graph and by logged "
                    "progress (agents)")
    t.add_column("predictor")
    for b in first["speed"]:
        t.add_column(label(b, "m/s"), justify="right")
    for b in first["lane_distance"]:
        t.add_column(label(b, "m off lanes"), justify="right")
    for b in first["progress"]:
        t.add_column(label(b, "progress"), justify="right")
    for name, r in bands.items():
        cells = [f"{b['minFDE']:.2f} ({b['agents']})" if b["minFDE"] is not None else "-"
                 for b in (*r["speed"], *r["lane_distance"], *r["progress"])]
        t.add_row(name, *cells)
    return t


#: the options evaluate and benchmark share, one definition each: name -> (default, flag, help)
_SHARED_OPTIONS = {
    "k": (NUM_MODES, "--k", "Modes scored per prediction (K)."),
    "collision": ("circles", "--collision", "Collision kernel: circles (INTERPRET) or boxes."),
    "max_cases": (None, "--max-cases", "Score at most N cases."),
    "batch_size": (64, "--batch-size", "Scenes per predict_batch."),
    "workers": (1, "--workers", "Worker processes (1: sequential)."),
    "threads": (None, "--threads", "Torch threads per process (default: (cores - 1) // workers, "
                "at least 1, at most 8; 1 on a 2-core machine)."),
    "backend": (None, "--backend", "sequential | process | ray (default: sequential, process "
                "with --workers > 1)."),
    "address": (None, "--address", "Ray cluster to join with --backend ray (e.g. auto, "
                "ray://head:10001); default: a local Ray with --workers CPUs."),
    "force": (False, "--force", "Start over even if --out holds an unfinished run."),
}


def _shared(name: str):
    """The typer option ``name`` of :data:`_SHARED_OPTIONS`."""
    default, flag, help_text = _SHARED_OPTIONS[name]
    return typer.Option(default, flag, help=help_text)


def _check_address(address: str | None) -> None:
    """An unreachable --address fails before the scenes load (ray.init retries for minutes)."""
    if address is not None:
        from thomas_env.evaluation.runner import check_reachable

        check_reachable(address)


def register(app: typer.Typer) -> None:
    @app.command("evaluate")
    def evaluate_cmd(
        predictor: list[str] = typer.Option(
            ..., "--predictor", "-p", help="Predictor id (repeat for several)."
        ),
        data: str | None = typer.Option(None, "--data", help=DATA_HELP),
        split: str = typer.Option("val", "--split", help="Split sub-folder (train/val/test)."),
        k: int = _shared("k"),
        collision: str = _shared("collision"),
        miss: str = typer.Option("interaction", "--miss", help="Miss test: interaction|radius2."),
        miss_speed: str = typer.Option(
            "own", "--miss-speed", help="Speed of the INTERACTION threshold: own|ego."
        ),
        future_steps: int = typer.Option(
            FUTURE_STEPS, "--future-steps", help="Horizon T scored [steps] (30 = 3 s at 10 Hz)."
        ),
        history_steps: int = typer.Option(
            HISTORY_STEPS, "--history-steps", help="History given to predictors [steps]."
        ),
        max_cases: int | None = _shared("max_cases"),
        batch_size: int = _shared("batch_size"),
        workers: int = _shared("workers"),
        out: Path | None = typer.Option(
            None, "--out", help="Write results.md/.csv/.json and cases.jsonl here; finished "
            "cases stream to DIR/run/ as they finish (--resume continues a killed run)."
        ),
        json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
        progress: bool = typer.Option(True, "--progress/--no-progress", help="Progress bar."),
        checkpoint: list[str] = typer.Option(
            [], "--checkpoint", "-c",
            help="Weights to load: PATH (with a single --predictor) or ID=PATH (repeatable); "
                 "the row is named ID[file name].",
        ),
        shuffle_modes: bool = typer.Option(
            False, "--shuffle-modes",
            help="Also score each predictor with every agent's modes permuted independently "
                 "(row ID[modes shuffled]): what the joint pairing of the modes buys.",
        ),
        by_scenario: bool = typer.Option(
            False, "--by-scenario",
            help="Also break the metrics down by scenario (the case id before '/': an "
                 "INTERACTION location, a generated scenario id); --json adds 'by_scenario'.",
        ),
        bands: bool = typer.Option(
            False, "--bands",
            help="Also break each predictor's marginal minFDE (K modes) down by the agents' "
                 "speed and by their distance from the lane graph (off-map agents); --json "
                 "adds 'bands'."),
        shuffle_seed: int = typer.Option(
            0, "--shuffle-seed", help="Seed of the first --shuffle-modes draw."),
        shuffle_repeats: int = typer.Option(
            1, "--shuffle-repeats",
            help="Independent --shuffle-modes draws (seeds --shuffle-seed, +1, ...), one row each."),
        threads: int | None = _shared("threads"),
        backend: str = _shared("backend"),
        address: str = _shared("address"),
        resume: bool = typer.Option(
            False, "--resume", help="Continue the unfinished run in --out (same settings)."),
        force: bool = _shared("force"),
        device: str = device_option(),
        precision: str = precision_option(),
        lenient: bool = lenient_option(),
        conditional: bool = typer.Option(
            False, "--conditional",
            help="Conditional prediction: give each predictor the ego's logged future and "
                 "score the others (the ego: the case's interesting_agent, else the scored "
                 "agent with the most scored neighbours within 30 m)."),
    ) -> None:
        """Score predictors at the last history step of each case (marginal and joint metrics).

        The table shows distances in metres and rates in percent; --json and the files hold
        rates as fractions.
        """
        from thomas_env.evaluation import EvaluationConfig, RunOptions
        from thomas_env.metrics import MetricConfig

        check_out_dir(out)
        dev, prec = resolve_device_option(device, precision, "evaluate")
        if shuffle_repeats < 1:
            raise ConfigError(f"--shuffle-repeats must be >= 1, got {shuffle_repeats}")
        if shuffle_seed < 0:
            raise ConfigError(f"--shuffle-seed must be >= 0, got {shuffle_seed}")
        config = EvaluationConfig(
            metric=MetricConfig(k=k, collision=collision, miss=miss, miss_speed=miss_speed),
            future_steps=future_steps, history_steps=history_steps, batch_size=batch_size,
            conditional=conditional)
        run = RunOptions(workers=workers, backend=backend, address=address, threads=threads,
                         device=dev, precision=prec, progress=progress, out_dir=out,
                         resume=resume, force=force)
        _check_address(address)
        preds = with_checkpoints(list(predictor), list(checkpoint))
        note = note_bundled_weights(preds, data)
        if note:
            _err(note)
        if shuffle_modes:
            from thomas_env.evaluation.diagnostics import ShuffledModes
            from thomas_env.predictor import make_predictor

            loaded = [make_predictor(p) if isinstance(p, str) else p for p in preds]
            seeds = range(shuffle_seed, shuffle_seed + shuffle_repeats)
            preds = [x for p in loaded
                     for x in (p, *(ShuffledModes(p, seed=s, label_seed=shuffle_repeats > 1)
                                    for s in seeds))]
        scenes, where = load_eval_scenes(data, split, max_cases, progress, lenient)
        split = scenes_split(data, split, scenes)
        extra = None
        after = None
        run = replace(run, settings={"data": where, "split": split,
                                     **({"lenient": True} if lenient else {})})
        if bands:
            from thomas_env.evaluation.diagnostics import error_bands
            from thomas_env.predictor import make_predictor, place_predictor

            preds = [make_predictor(p) if isinstance(p, str) else p for p in preds]
            _err(f"--bands: minFDE by speed and by lane distance, {len(preds)} predictor(s)")
            band_kw = {"k": k, "history_steps": history_steps, "future_steps": future_steps,
                       "batch_size": batch_size}
            names = [getattr(p, "name", type(p).__name__) for p in preds]
            if conditional or run.resume:
                # conditioned predictions (or cases read back from disk): predict unconditioned
                extra = {"bands": {n: error_bands(place_predictor(p, dev, prec), scenes,
                                                  **band_kw)
                                   for n, p in zip(names, preds, strict=True)}}
            else:
                # the scoring pass's predictions serve the bands (one prediction per case)
                run = replace(run, keep_predictions=True)

                def after(result) -> dict:
                    return {"bands": {n: error_bands(None, scenes, predictions=r.predictions,
                                                     **band_kw)
                                      for n, r in zip(names, result.results, strict=True)}}
        _run_and_report(preds, scenes, config, run, json_out=json_out,
                        by_scenario=by_scenario, extra=extra, after=after)

    @app.command("benchmark")
    def benchmark_cmd(
        data: str | None = typer.Option(None, "--data", help=DATA_HELP),
        split: str = typer.Option("val", "--split", help="Split sub-folder (train/val/test)."),
        k: int = _shared("k"),
        collision: str = _shared("collision"),
        max_cases: int | None = _shared("max_cases"),
        batch_size: int = _shared("batch_size"),
        workers: int = _shared("workers"),
        out: Path = typer.Option(
            Path("benchmark-out"), "--out", help="Directory for results.md/.csv/.json, cases."
        ),
        json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
        progress: bool = typer.Option(True, "--progress/--no-progress", help="Progress bar."),
        no_sweep: bool = typer.Option(
            False, "--no-sweep", help="Skip the decoder's N sweep (speed/coverage plot)."
        ),
        threads: int | None = _shared("threads"),
        backend: str = _shared("backend"),
        address: str = _shared("address"),
        device: str = device_option(),
        precision: str = precision_option(),
        no_real_check: bool = typer.Option(
            False, "--no-real-check",
            help="Skip the real-traffic check (the shipped Argoverse 2 scenario in 4 s "
                 "windows, reported beside the split)."),
        resume: bool = typer.Option(
            False, "--resume", help="Continue the unfinished benchmark in --out."),
        force: bool = _shared("force"),
    ) -> None:
        """Run every built-in predictor on the bundled default validation split.

        Prints the paper's Table 1 (ILVM, SceneTransformer, THOMAS) and Table 2 (ablations) with
        the evaluation table of every predictor, and writes Markdown, CSV, JSON and four plots
        (joint metrics bar chart; MR_6 against inference time over THOMAS's N sweep; SMR and
        SCR per scenario) into --out. Built-ins that cannot be loaded (missing weights or
        optional dependencies) are skipped with the reason on stderr (and in the JSON's
        ``skipped`` list).
        """
        import json

        from thomas_env.evaluation import EvaluationConfig, RunOptions
        from thomas_env.evaluation.benchmark import DEFAULT_SWEEP, BenchmarkConfig, run_benchmark
        from thomas_env.evaluation.report import rows_markdown
        from thomas_env.evaluation.tables import report_markdown
        from thomas_env.metrics import MetricConfig
        from thomas_env.viz.plots import write_benchmark_plots

        check_out_dir(out)
        dev, prec = resolve_device_option(device, precision, "benchmark")
        config = BenchmarkConfig(
            data=data, split=split, max_cases=max_cases,
            evaluation=EvaluationConfig(metric=MetricConfig(k=k, collision=collision),
                                        batch_size=batch_size),
            sweep=() if no_sweep else DEFAULT_SWEEP, real_check=not no_real_check)
        run = RunOptions(workers=workers, backend=backend, address=address, threads=threads,
                         device=dev, precision=prec, progress=progress, out_dir=out,
                         resume=resume, force=force)
        _check_address(address)
        from thomas_env.predictor import BUILTINS

        note = note_bundled_weights(list(BUILTINS), data)
        if note:
            _err(note)
        report = run_benchmark(config, run, plotter=write_benchmark_plots)
        if json_out:
            typer.echo(json.dumps(report, allow_nan=False, default=str))
            return
        typer.echo(report_markdown(report))
        typer.echo(rows_markdown(report["results"], report.get("kernel", "")))
