"""The THOMAS paper's comparison tables, rerun: Table 1 (state of the art), Table 2 (ablations),
the appendix's hierarchical-refinement N sweep and a real-traffic check.

:func:`run_benchmark` evaluates every built-in predictor (and every predictor named in the two
tables, :mod:`thomas_env.evaluation.paper`) with :func:`thomas_env.evaluation.evaluate` on one
split, then lays the results out as the paper does (:mod:`thomas_env.evaluation.tables`) and
writes them (:func:`thomas_env.evaluation.report.write_report`). What it runs is a
:class:`BenchmarkConfig` (data, split, cases, the evaluation protocol, the sweep, the real
check); how it runs is a :class:`~thomas_env.evaluation.runner.RunOptions`.

Columns: marginal mADE, mFDE, MR; joint mFDE, MR, SCR, cMR, then the collision kernel used
for SCR/cMR, the cases scored and the inference time per scene. Markdown tables print rates in
percent and distances in metres (the paper's units); CSV and JSON hold rates as fractions, with
the paper's published numbers (INTERACTION v1.2 validation, percent) beside them for reference.

N sweep (appendix "Speed / Performance trade-off"): ``thomas-marginal-v0`` with the last
refinement count N2 set to each of ``sweep`` (default 4, 16, 64, 128; the paper sweeps 2 to
128) on ``sweep_cases`` cases (default 120) evenly spread over the split, reporting marginal
MR_6 and inference ms per scene. It is kept small so the whole benchmark runs in minutes on a
laptop CPU; the output says which N values and how many cases were used.

A predictor that cannot be loaded here (no shipped checkpoint yet, a missing optional
dependency) is skipped with the reason (``skipped`` in the output), and its table rows say
"not available" instead of numbers.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

from thomas_env.data import LoadReport, select_scenes, spread_subset
from thomas_env.errors import ConfigError, ThomasEnvError
from thomas_env.evaluation.paper import table_predictors, table_rows
from thomas_env.evaluation.report import write_report, write_result
from thomas_env.evaluation.runner import (
    EvaluationConfig,
    RunOptions,
    _at_least,
    _flag,
    evaluate,
    moved_options,
)
from thomas_env.evaluation.tables import build_table

#: default last-level refinement counts N2 of the sweep (the paper's 2..128, thinned)
DEFAULT_SWEEP = (4, 16, 64, 128)
SWEEP_PREDICTOR = "thomas-marginal-v0"
#: [scenes] largest batch of the sweep (its timings are per scene at this batch size)
SWEEP_BATCH_SIZE = 16
#: how :func:`run_benchmark` runs when given no :class:`RunOptions`: the CLI's default ``--out``
DEFAULT_RUN = RunOptions(out_dir="benchmark-out")


@dataclass(frozen=True)
class BenchmarkConfig:
    """What :func:`run_benchmark` runs (how it runs: :class:`RunOptions`).

    ::

        BenchmarkConfig(max_cases=120, evaluation=EvaluationConfig(
            metric=MetricConfig(collision="boxes")), sweep=(), real_check=False)

    Attributes:
        data: scenes (any path :func:`thomas_env.data.load_scenes` reads, e.g. an INTERACTION
            v1.2 download), or None / ``"default"`` for the bundled default data.
        split: split folder (``val`` by default).
        max_cases: [cases] evaluate at most this many, evenly spread over the split
            (:func:`thomas_env.data.spread_subset`); None: all.
        evaluation: the protocol of every evaluation of the benchmark
            (:class:`~thomas_env.evaluation.runner.EvaluationConfig`: ``metric.k`` [modes],
            ``metric.collision`` kernel of SCR / cSMR, ``batch_size`` [scenes], ...); the N
            sweep batches at most :data:`SWEEP_BATCH_SIZE` scenes.
        sweep: last-level refinement counts N of the speed/coverage sweep (empty or None: no
            sweep).
        sweep_cases: [cases] used by the sweep, evenly spread over the split
            (:func:`thomas_env.data.spread_subset`).
        real_check: also score every predictor on the real-traffic check (the shipped
            Argoverse 2 scenario in sliding 4 s windows, :func:`run_real_check`), reported
            beside the split as ``real_check``.

    Raises:
        ConfigError: a field out of range or of the wrong type, named
            (``BenchmarkConfig.max_cases=0; must be an integer >= 1 or None``).
    """

    data: str | Path | None = None
    split: str = "val"
    max_cases: int | None = None  # [cases]
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)
    sweep: tuple[int, ...] | None = DEFAULT_SWEEP
    sweep_cases: int = 120  # [cases]
    real_check: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.data, (str, Path, type(None))):
            raise ConfigError(f"BenchmarkConfig.data={self.data!r}; must be a path or None")
        if not isinstance(self.split, str):
            raise ConfigError(f"BenchmarkConfig.split={self.split!r}; must be a string")
        object.__setattr__(self, "max_cases", _at_least("BenchmarkConfig.max_cases",
                                                        self.max_cases, 1, optional=True))
        if not isinstance(self.evaluation, EvaluationConfig):
            raise ConfigError(f"BenchmarkConfig.evaluation={self.evaluation!r}; must be an "
                              "EvaluationConfig")
        if isinstance(self.sweep, (str, bytes)):
            raise ConfigError(f"BenchmarkConfig.sweep={self.sweep!r}; must be integers")
        object.__setattr__(self, "sweep", tuple(_at_least("BenchmarkConfig.sweep value", n, 1)
                                                for n in self.sweep or ()))
        object.__setattr__(self, "sweep_cases", _at_least("BenchmarkConfig.sweep_cases",
                                                          self.sweep_cases, 1))
        _flag("BenchmarkConfig.real_check", self.real_check)


def benchmark_predictors(ids: Sequence[str] | None = None) -> tuple[list, list[dict]]:
    """Instances of ``ids`` (default: every built-in plus every table predictor) that load.

    Returns:
        (predictors, skipped) with ``skipped`` entries ``{"predictor", "reason"}``.
    """
    from thomas_env.predictor import BUILTINS, make_predictor, register_builtins

    register_builtins()  # the built-ins back if a caller removed any
    if ids is None:
        ids = list(BUILTINS) + [p for p in table_predictors() if p not in BUILTINS]
    loaded, skipped = [], []
    for pid in ids:
        try:
            loaded.append(make_predictor(pid))
        except (ThomasEnvError, ImportError, OSError) as e:
            skipped.append({"predictor": pid, "reason": f"{type(e).__name__}: {e}"})
    return loaded, skipped


def _finite(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _with_metrics(config: EvaluationConfig, names: tuple[str, ...]) -> EvaluationConfig:
    return replace(config, metric=replace(config.metric, metrics=names))


def run_sweep(scenes: Sequence, *, values: Sequence[int] = DEFAULT_SWEEP,
              predictor: str = SWEEP_PREDICTOR, config: EvaluationConfig | None = None,
              run: RunOptions | None = None) -> dict:
    """MR_k and ms per scene of ``predictor`` with the last refinement count set to each N.

    Every value is timed on the same cases with the same batch size, one after the other in
    this process, each after an untimed warm-up batch (so the first value does not carry the
    start-up cost of the allocator and the kernels).

    Args:
        scenes: the cases.
        values: last-level refinement counts N.
        predictor: registered id of a predictor with hierarchical decoder settings.
        config: the protocol (its ``metric.k`` [modes], ``batch_size`` [scenes], ...; only
            ``minFDE`` and ``MR`` are computed); None: the defaults with
            ``batch_size=``:data:`SWEEP_BATCH_SIZE`.
        run: its ``progress``, ``threads``, ``device`` and ``precision`` are used; the sweep
            always runs in this process (it measures time) and keeps nothing on disk.

    Returns:
        ``{"predictor", "n1", "k", "values", "cases", "batch_size", "points": [{"n",
        "refine", "points_per_agent", "MR", "minFDE", "ms_per_scene"}]}``, or
        ``{"skipped": reason}`` when the predictor cannot be loaded.
    """
    from thomas_env.predictor import make_predictor, place_predictor, register_builtins

    config = EvaluationConfig(batch_size=SWEEP_BATCH_SIZE) if config is None else config
    run = RunOptions() if run is None else run
    register_builtins()
    try:
        base = make_predictor(predictor)
    except (ThomasEnvError, ImportError, OSError) as e:
        return {"skipped": f"{predictor}: {type(e).__name__}: {e}"}
    dec = getattr(getattr(base, "cfg", None), "decoder", None)
    if dec is None or not hasattr(dec, "refine"):
        return {"skipped": f"{predictor} has no hierarchical decoder settings"}
    n1 = tuple(dec.refine[:-1])
    prev_cells = dec.points_per_level()[-2]  # cells the last refinement chooses from
    batch_size = config.batch_size
    warm_up = (_with_metrics(config, ("MR",)), RunOptions(progress=False, threads=run.threads))
    timed = (_with_metrics(config, ("minFDE", "MR")),
             RunOptions(progress=run.progress, threads=run.threads))
    points = []
    for n in values:
        n = int(n)
        if not 1 <= n <= prev_cells:
            raise ConfigError(f"sweep value N = {n} must be in [1, {prev_cells}]")
        refine = (*n1, n)
        try:
            p = make_predictor(predictor, refine=refine)
        except (ThomasEnvError, TypeError) as e:
            return {"skipped": f"{predictor} does not take refine=: {e}"}
        p = place_predictor(p, run.device, run.precision)
        p.name = f"{predictor}[N={n}]"
        evaluate([p], scenes[:batch_size], *warm_up)  # not timed
        r = evaluate([p], scenes, *timed).results[0]
        points.append({"n": n, "refine": list(refine),
                       "points_per_agent": int(dec.points_evaluated(refine)),
                       "MR": _finite(r.mean("MR")), "minFDE": _finite(r.mean("minFDE")),
                       "ms_per_scene": _finite(r.ms_per_scene)})
    return {"predictor": predictor, "n1": list(n1), "k": config.metric.k,
            "values": [int(v) for v in values], "cases": len(scenes), "batch_size": batch_size,
            "points": points}


def run_real_check(predictors, config: EvaluationConfig | None = None,
                   run: RunOptions | None = None, *, note=None) -> dict:
    """Every predictor on the real-traffic check
    (:func:`thomas_env.data.windows.real_check_scenes`: one real Argoverse 2 scenario cut into
    sliding 4 s windows). A warning light for models trained on generated scenes, too small to
    tune on.

    Args:
        predictors: predictor ids or objects.
        config: the protocol (None: the defaults).
        run: its ``progress`` and ``threads`` are used (the check runs in this process, on the
            predictors as they are placed).
        note: optional callable(str) for a line on what runs.

    Returns:
        ``{"source", "cases", "results": [rows as evaluate --json]}`` or
        ``{"skipped": reason}``. Each row also has ``standing_agents``, ``standing_moved_m``
        and ``standing_moved_share``: the scored agents that stood still in their history and
        how far the top scene mode moves them
        (:func:`thomas_env.evaluation.diagnostics.standing_motion`), ``bands``: minFDE by
        speed and by distance from the lane graph
        (:func:`thomas_env.evaluation.diagnostics.error_bands`), and ``misses``: the agents the
        best scene mode misses and those every mode misses, standing, slow and moving
        (:func:`thomas_env.evaluation.diagnostics.miss_groups`).
    """
    from thomas_env.data.windows import real_check_dir, real_check_scenes

    run = RunOptions() if run is None else run
    try:
        scenes = real_check_scenes()
    except ThomasEnvError as e:
        return {"skipped": f"real-traffic check unavailable: {e}"}
    if not scenes:
        return {"skipped": f"no real-traffic windows in {real_check_dir()}"}
    if note is not None:
        note(f"real-traffic check: {len(predictors)} predictor(s) on {len(scenes)} Argoverse 2 "
             "window(s)")
    from thomas_env.datatypes import Snapshot
    from thomas_env.evaluation.diagnostics import error_bands, miss_groups, standing_motion
    from thomas_env.predictor import make_predictor

    objs = [make_predictor(p) if isinstance(p, str) else p for p in predictors]
    res = evaluate(objs, scenes, config, RunOptions(
        progress=run.progress, threads=run.threads, keep_predictions=True,
        settings={"data": "real-traffic check (Argoverse 2)", "split": "windows"}))
    cfg = EvaluationConfig() if config is None else config
    rows = res.rows()
    for row, pr, obj in zip(rows, res.results, objs, strict=True):
        # the scoring pass's predictions serve both diagnostics (the same snapshots); a
        # conditional run scores conditioned predictions of the cases with an ego, so the
        # diagnostics then predict every window again, unconditioned
        preds = pr.predictions
        if cfg.conditional:
            preds = obj.predict_batch([
                Snapshot.from_scene(sc, history_steps=cfg.history_steps,
                                    future_steps=cfg.future_steps) for sc in scenes])
        kw = {"history_steps": cfg.history_steps, "future_steps": cfg.future_steps,
              "predictions": preds}
        st = standing_motion(None, scenes, **kw)
        row["standing_agents"] = st["agents"]
        row["standing_moved_m"] = st["mean_m"]
        row["standing_moved_share"] = st["moved_share"]
        row["bands"] = error_bands(None, scenes, k=cfg.metric.k, **kw)
        row["misses"] = miss_groups(None, scenes, k=cfg.metric.k, miss=cfg.metric.miss,
                                    miss_speed=cfg.metric.miss_speed, **kw)
    return {"source": "Argoverse 2 scenario 0a1e6f0a-1817-4a98-b02e-db8c9327d151 (Austin), "
                      "10 + 30 step windows every 10 steps; CC BY-NC-SA 4.0",
            "cases": len(scenes), "results": rows}


def run_benchmark(config: BenchmarkConfig | None = None, run: RunOptions | None = None, *,
                  predictors: Sequence | None = None, scenes: Sequence | None = None,
                  plotter=None, **moved) -> dict:
    """Evaluate every built-in predictor and lay the results out as the paper's tables.

    ::

        run_benchmark(BenchmarkConfig(max_cases=60, sweep=()),
                      RunOptions(out_dir="bench-out", progress=False))

    Args:
        config: what runs (:class:`BenchmarkConfig`: data, split, cases, the evaluation
            protocol, the N sweep, the real-traffic check); None: its defaults.
        run: how (:class:`~thomas_env.evaluation.runner.RunOptions`): ``out_dir`` takes
            ``tables.md``, ``table1.csv``, ``table2.csv``, ``benchmark.json``, the
            evaluation's ``results.*`` / ``cases.jsonl`` (and the plots, see ``plotter``;
            None: write nothing), and with ``resume`` / ``force`` continues (or restarts) the
            unfinished run there (the evaluation's cases stream to ``out_dir/run/``; the N
            sweep is rerun); ``progress`` shows progress bars and notes on stderr; ``workers``,
            ``backend``, ``address`` run the main evaluation; ``threads``, ``device``,
            ``precision`` hold for every part. None: :data:`DEFAULT_RUN` (``out_dir``
            ``benchmark-out``, progress on).
        predictors: ids or predictor objects (default: every built-in and table predictor).
        scenes: scenes to use instead of loading ``config.data`` (tests, notebooks).
        plotter: ``plotter(report, out) -> {kind: path}`` writing the plots into ``out``;
            the CLI passes :func:`thomas_env.viz.plots.write_benchmark_plots` (grouped bars of
            the joint metrics, MR_6 against ms for the N sweep). None: no plots.

    Returns:
        ``{"results": [...], "table1": ..., "table2": ..., "n_sweep": ..., "skipped": [...],
        "kernel", "settings", "units", "seconds", "files"}``; ``results`` entries have the keys
        of ``thomas-env evaluate --json`` (``predictor, cases, minADE, minFDE, MR, minSADE,
        minSFDE, SMR, SCR, cSMR``, plus ``kernel``, ``ms_per_scene``, ...; rates as fractions).

    Raises:
        ConfigError: no scenes, or no predictor could be loaded; a keyword of the former
            signature (``max_cases=``, ``k=``, ``workers=``, ...), naming where it went
            (``max_cases``, ``data``, ``split``, ``sweep``: :class:`BenchmarkConfig`).
    """
    if moved:
        raise ConfigError(moved_options("run_benchmark()", moved, {
            f.name: "BenchmarkConfig" for f in fields(BenchmarkConfig) if f.name != "evaluation"}))
    config = BenchmarkConfig() if config is None else config
    run = DEFAULT_RUN if run is None else run
    if not isinstance(config, BenchmarkConfig):
        raise ConfigError(f"config={config!r}; must be a BenchmarkConfig")
    t0 = time.perf_counter()
    data, split, out = config.data, config.split, run.out_dir

    def note(msg: str) -> None:
        if run.progress:
            print(msg, file=sys.stderr, flush=True)

    if scenes is None:
        where = str(data) if data not in (None, "", "default") else "default (bundled)"
    else:
        where = "given scenes" if data is None else str(data)
    report = LoadReport()
    scenes = select_scenes(data, split=split, scenes=scenes, report=report)
    if (missing := report.missing_map_note()) is not None:
        print(missing, file=sys.stderr, flush=True)
    max_cases = config.max_cases
    if max_cases is not None and max_cases < len(scenes):
        note(f"max_cases={max_cases}: {max_cases} of {len(scenes)} cases, evenly spread "
             "over the split")
        scenes = spread_subset(scenes, max_cases)
    if not scenes:
        raise ConfigError(f"no scenes found in {where} (split {split!r})")

    if predictors is None:
        preds, skipped = benchmark_predictors()
    else:
        ids = [p for p in predictors if isinstance(p, str)]
        objs = [p for p in predictors if not isinstance(p, str)]
        loaded, skipped = benchmark_predictors(ids) if ids else ([], [])
        preds = loaded + objs
    for s in skipped:
        note(f"skipping {s['predictor']}: {s['reason']}")
    if not preds:
        reasons = "; ".join(f"{s['predictor']}: {s['reason']}" for s in skipped)
        raise ConfigError(f"no predictor could be loaded ({reasons})")
    note(f"benchmark: {len(preds)} predictor(s) on {len(scenes)} case(s) from {where} "
         f"[{split}]")
    ev = config.evaluation
    result = evaluate(preds, scenes, ev, replace(
        run, settings={**run.settings, "data": where, "split": split}))
    rows = result.rows()
    kernel = result.kernel

    sweep_res: dict = {"skipped": "disabled"}
    if config.sweep:
        sub = spread_subset(scenes, config.sweep_cases)
        note(f"N sweep of {SWEEP_PREDICTOR}: N in {list(config.sweep)} on {len(sub)} case(s)")
        sweep_res = run_sweep(sub, values=config.sweep, run=run, config=replace(
            ev, batch_size=min(ev.batch_size, SWEEP_BATCH_SIZE)))
        if "skipped" in sweep_res:
            note(f"N sweep skipped: {sweep_res['skipped']}")

    real: dict = {"skipped": "disabled"}
    if config.real_check:
        real = run_real_check(preds, ev, run, note=note)

    report = {
        "results": rows,
        "by_scenario": result.scenario_rows(),
        "real_check": real,
        "table1": build_table(table_rows("table1"), rows, kernel=kernel,
                              title="Table 1: comparison with the state of the art"),
        "table2": build_table(table_rows("table2"), rows, kernel=kernel,
                              title="Table 2: ablations"),
        "n_sweep": sweep_res,
        "skipped": skipped,
        "kernel": kernel,
        "settings": dict(result.settings),
        "device": result.settings.get("device", "cpu"),
        "units": {"distances": "m", "rates": "fraction", "ms_per_scene": "ms",
                  "paper": "distances m, rates %"},
    }
    report["seconds"] = time.perf_counter() - t0
    report["files"] = {}
    if out is not None:
        report["files"] = {k: str(v) for k, v in write_result(result, out).items()}
        report["files"].update(write_report(report, out, plotter=plotter))
        for kind, p in report["files"].items():
            note(f"wrote {kind}: {p}")
    return report


__all__ = [
    "DEFAULT_RUN",
    "DEFAULT_SWEEP",
    "SWEEP_BATCH_SIZE",
    "SWEEP_PREDICTOR",
    "BenchmarkConfig",
    "benchmark_predictors",
    "run_benchmark",
    "run_real_check",
    "run_sweep",
]
