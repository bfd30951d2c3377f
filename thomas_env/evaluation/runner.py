"""Evaluation runner: score predictors at the last history step of each case.

:func:`evaluate` takes what to score as an :class:`EvaluationConfig` (the metric protocol, a
:class:`~thomas_env.metrics.MetricConfig`, plus horizon, batching and the conditional track)
and how to run as :class:`RunOptions` (back-end, workers, threads, device, progress, the
on-disk run). For each predictor and each batch of ``batch_size`` scenes: cut
``Snapshot.from_scene(scene)`` (the current step is the scene's last history step), call
``predictor.predict_batch`` once, validate every prediction
(:meth:`JointPrediction.validate` naming predictor, case, step and field), then score the batch
with :func:`thomas_env.metrics.build_inputs` and :func:`thomas_env.metrics.compute_metrics`.
Per-case values are kept (they do not depend on how cases are batched), and
:class:`~thomas_env.evaluation.results.EvaluationResult` averages them over the valid cases
exactly as :func:`thomas_env.metrics.aggregate` does.

Timing: ``ms_per_case`` is the wall time of the ``predict_batch`` call divided by the number of
scenes in it (prediction only; metric time is not included). Larger batches amortise per-call
overhead, so report ``batch_size`` with timings.

Back-ends (``RunOptions.backend``):

* ``"sequential"`` (default with ``workers=1``): everything in this process.
* ``"process"`` (default with ``workers>1``): a ``spawn`` process pool of ``workers``
  processes; each receives a pickled copy of every predictor once (at start-up) and then
  batches of scenes. Predictors must be picklable (a lambda-based function predictor is not).
  Timings then come from processes sharing the machine's cores.
* ``"ray"``: the same batches on ``workers`` Ray actors (``pip install 'thomas-env[ray]'``):
  each actor receives the pickled predictors once, batches go to whichever actor is free
  (two in flight per actor) and come back as they finish. ``address`` joins an existing
  cluster (``ray start --head`` on one machine, ``ray start --address HEAD:6379`` on the
  others; every node needs thomas-env installed), otherwise a local Ray starts with
  ``workers`` CPUs. A clear :class:`~thomas_env.errors.ConfigError` if Ray is not importable
  or cannot start.

Every back-end gives the same per-case values (they do not depend on batching or order) and
the same :class:`EvaluationResult`. With ``RunOptions.out_dir`` each finished batch is appended
to ``out_dir/run/`` as it finishes (:mod:`thomas_env.evaluation.store`); ``resume=True``
continues a killed run from there, to exactly the numbers of an uninterrupted one.

A predictor that raises is reported as a :class:`~thomas_env.errors.PredictorError` naming the
predictor and the case (the batch is re-run one scene at a time to find the case that raises).
"""

from __future__ import annotations

import pickle
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from thomas_env.datatypes import (
    FUTURE_STEPS,
    HISTORY_STEPS,
    Condition,
    JointPrediction,
    Scene,
    Snapshot,
)
from thomas_env.errors import ConfigError, PredictorError
from thomas_env.evaluation.results import ChunkScores, EvaluationResult, PredictorResult
from thomas_env.metrics import (
    MetricConfig,
    build_inputs,
    compute_metrics,
    concat_values,
)
from thomas_env.predictor import (
    Predictor,
    call_predictor,
    check_predictions,
    make_predictor,
    place_predictor,
    with_predict_batch,
)
from thomas_env.threads import apply_threads, resolve_threads

BACKENDS = ("sequential", "process", "ray")

#: the metrics that average over the forecast scored agents only (a missing forecast is a
#: miss for MR / SMR / cSMR, and leaves these means)
_DISTANCE_METRICS = ("minADE", "minFDE", "minSADE", "minSFDE")


def _at_least(name: str, value: object, low: int, *, optional: bool = False) -> int | None:
    """``value`` as a Python int >= ``low`` (or None when ``optional``), else a ConfigError
    naming the field ``name``."""
    if optional and value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ConfigError(f"{name}={value!r}; must be an integer >= {low}"
                          + (" or None" if optional else ""))
    return int(value)


def _flag(name: str, value: object) -> None:
    if not isinstance(value, (bool, np.bool_)):
        raise ConfigError(f"{name}={value!r}; must be True or False")


#: MetricConfig fields :meth:`EvaluationConfig.settings` adds no entry for: those among its
#: fixed keys, ``dt`` (each scene's) and ``chunk_cases`` (bounds memory, changes no value)
_UNRECORDED_METRIC_FIELDS = ("k", "collision", "miss", "miss_speed", "metrics", "dt",
                             "chunk_cases")


@dataclass(frozen=True)
class EvaluationConfig:
    """What :func:`evaluate` scores: the metric protocol, the horizon, the batching and the
    track. Every field but ``batch_size`` decides the numbers (and must match to resume a
    run); how the work runs is :class:`RunOptions`.

    ::

        EvaluationConfig(metric=MetricConfig(k=6, collision="boxes"), batch_size=16)

    Attributes:
        metric: the metric protocol (:class:`~thomas_env.metrics.MetricConfig`): ``k``
            [modes] scored (the k most probable of each prediction), the ``collision`` kernel
            of SCR / cSMR / EgoCollisionRate (``circles`` or ``boxes``), the ``miss`` test
            (``interaction`` or ``radius2``) and its ``miss_speed`` (``own`` or ``ego``), the
            ``metrics`` computed (None: every registered one), ...; its ``dt`` [s] is
            replaced by each scene's step.
        future_steps: [steps] horizon T scored (30 = 3 s at 10 Hz).
        history_steps: [steps] history H given to predictors (10 = 1 s at 10 Hz).
        batch_size: [scenes] per ``predict_batch`` call (and per metric batch); per-case
            values do not depend on it, timings do.
        conditional: predict the others given the ego's logged future (the scenes' single
            ``interesting_agent``, see :mod:`thomas_env.evaluation.conditional`).

    Raises:
        ConfigError: a field out of range or of the wrong type, named
            (``EvaluationConfig.batch_size=0; must be an integer >= 1``).
    """

    metric: MetricConfig = field(default_factory=MetricConfig)
    future_steps: int = FUTURE_STEPS  # [steps]
    history_steps: int = HISTORY_STEPS  # [steps]
    batch_size: int = 64  # [scenes]
    conditional: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.metric, MetricConfig):
            raise ConfigError(f"EvaluationConfig.metric={self.metric!r}; must be a "
                              "thomas_env.metrics.MetricConfig")
        for name in ("future_steps", "history_steps", "batch_size"):
            object.__setattr__(self, name, _at_least(f"EvaluationConfig.{name}",
                                                     getattr(self, name), 1))
        _flag("EvaluationConfig.conditional", self.conditional)

    def metric_config(self, dt: float) -> MetricConfig:
        """:attr:`metric` for scenes sampled every ``dt`` [s]."""
        return replace(self.metric, dt=dt)

    def settings(self) -> dict:
        """The flat record of this config in ``EvaluationResult.settings`` and in a run's
        manifest: ``k``, ``collision``, ``miss``, ``miss_speed``, ``future_steps``,
        ``history_steps``, ``batch_size``, ``metrics`` (a list, or None), ``conditional``,
        then every other :class:`~thomas_env.metrics.MetricConfig` field that decides the
        numbers (``unsized_rule``, ...) where it differs from its default."""
        m = self.metric
        out = {"k": m.k, "collision": m.collision, "miss": m.miss, "miss_speed": m.miss_speed,
               "future_steps": self.future_steps, "history_steps": self.history_steps,
               "batch_size": self.batch_size,
               "metrics": None if m.metrics is None else list(m.metrics),
               "conditional": self.conditional}
        default = MetricConfig()
        out.update({f.name: getattr(m, f.name) for f in fields(m)
                    if f.name not in _UNRECORDED_METRIC_FIELDS
                    and getattr(m, f.name) != getattr(default, f.name)})
        return out


@dataclass(frozen=True)
class RunOptions:
    """How :func:`evaluate` runs: where, on how many processes, threads and which device,
    with which progress display and on-disk record. What is scored is
    :class:`EvaluationConfig`; every back-end gives the same per-case values.

    ::

        RunOptions(workers=4, out_dir="runs/val", resume=True, progress=False)

    Attributes:
        workers: [processes] evaluation processes or Ray actors (1: this process, the timing
            reference; ``> 1`` selects the ``"process"`` back-end unless ``backend`` says
            ``"ray"``).
        backend: ``"sequential"``, ``"process"`` or ``"ray"``; None: ``"ray"`` with an
            ``address``, else ``"sequential"`` with one worker and ``"process"`` with more
            (:attr:`resolved_backend`).
        address: Ray cluster to join (``ray.init(address=...)``, e.g. ``"auto"`` or
            ``"ray://head:10001"``; only with the ``"ray"`` back-end); None starts a local Ray
            with ``workers`` CPUs (or uses the one already started). ``workers`` beyond the
            cluster's CPUs are not started (said on stderr): they would never be scheduled.
        threads: [threads] torch threads per process (this one, or each worker); None:
            :func:`thomas_env.threads.default_threads` for ``workers`` processes (1 on a 2-core
            machine), so that workers never oversubscribe the cores.
        device: run every predictor that has a model on this torch device (``"cpu"``,
            ``"cuda"``, ``"cuda:N"``, ``"auto"``) by calling its ``to_device(device,
            precision)``; None leaves each where it is (the CPU unless made otherwise).
            Predictors without ``to_device`` (the kinematic baselines) run on the CPU and are
            reported so in ``settings["devices"]``.
        precision: ``"32"`` or ``"bf16-mixed"`` with ``device``.
        progress: a progress bar on stderr.
        out_dir: stream every finished case to ``out_dir/run/`` as it finishes
            (:class:`~thomas_env.evaluation.store.CaseStore`), so a killed run can resume;
            None: keep nothing on disk.
        resume: continue the unfinished run in ``out_dir`` (its configuration must match):
            finished cases are read back, only the others are computed.
        force: start over even if ``out_dir`` holds an unfinished run.
        settings: extra entries of ``EvaluationResult.settings`` (e.g. ``data``, ``split``),
            recorded in the run's manifest too.
        keep_predictions: also return every prediction, as
            ``PredictorResult.predictions`` (one per case, in ``case_ids`` order), so that
            diagnostics can reuse them instead of predicting again; they come back from
            worker processes too. Not with ``resume`` (cases read back from disk have none).

    Raises:
        ConfigError: a field out of range or of the wrong type, named
            (``RunOptions.workers=0; must be an integer >= 1``), an unknown back-end, or
            ``resume`` without ``out_dir``.
    """

    workers: int = 1  # [processes]
    backend: str | None = None
    address: str | None = None
    threads: int | None = None  # [threads per process]
    device: str | None = None
    precision: str | None = None
    progress: bool = True
    out_dir: str | Path | None = None
    resume: bool = False
    force: bool = False
    settings: dict = field(default_factory=dict)
    keep_predictions: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "workers", _at_least("RunOptions.workers", self.workers, 1))
        # 0 threads: the default, as resolve_threads reads it
        object.__setattr__(self, "threads", _at_least("RunOptions.threads", self.threads, 0,
                                                      optional=True))
        if self.backend is not None and self.backend not in BACKENDS:
            raise ConfigError(f"RunOptions.backend={self.backend!r}; choose one of "
                              f"{', '.join(BACKENDS)}")
        for name in ("address", "device", "precision"):
            if not isinstance(getattr(self, name), (str, type(None))):
                raise ConfigError(f"RunOptions.{name}={getattr(self, name)!r}; must be a "
                                  "string or None")
        if not isinstance(self.out_dir, (str, Path, type(None))):
            raise ConfigError(f"RunOptions.out_dir={self.out_dir!r}; must be a path or None")
        for name in ("progress", "resume", "force", "keep_predictions"):
            _flag(f"RunOptions.{name}", getattr(self, name))
        if not isinstance(self.settings, dict):
            raise ConfigError(f"RunOptions.settings={self.settings!r}; must be a dict")
        if self.resume and self.out_dir is None:
            raise ConfigError("RunOptions.resume needs an output folder (out_dir / --out) "
                              "holding the run")
        if self.address is not None and self.backend not in (None, "ray"):
            raise ConfigError(f"RunOptions.address={self.address!r} joins a Ray cluster: it "
                              f"needs backend='ray' (--backend ray), not {self.backend!r}")
        if self.resume and self.keep_predictions:
            raise ConfigError("RunOptions.keep_predictions cannot be combined with resume: the "
                              "cases read back from out_dir have no predictions")

    @property
    def resolved_backend(self) -> str:
        """:attr:`backend`, or its default: ``ray`` with an :attr:`address`, else by
        :attr:`workers`."""
        if self.backend is None and self.address is not None:
            return "ray"
        return self.backend or ("process" if self.workers > 1 else "sequential")


def _resolve(p: Predictor | str) -> Predictor:
    if isinstance(p, str):
        return make_predictor(p)
    if not callable(getattr(p, "predict", None)):
        raise ConfigError(f"{p!r} is neither a predictor id nor an object with predict()")
    return with_predict_batch(p)


def predict_scenes(
    predictor: Predictor,
    name: str,
    scenes: Sequence[Scene],
    *,
    history_steps: int = HISTORY_STEPS,
    future_steps: int = FUTURE_STEPS,
    conditional: bool = False,
) -> tuple[list[JointPrediction], float]:
    """Validated predictions for ``scenes`` at their last history step, in one batch
    (:func:`thomas_env.predictor.call_predictor` then
    :func:`~thomas_env.predictor.check_predictions`).

    Returns:
        (predictions, elapsed [ms] of the ``predict_batch`` call, checks not included).

    Raises:
        PredictorError: naming predictor, case, step and field.
    """
    snaps = [
        Snapshot.from_scene(s, history_steps=history_steps, future_steps=future_steps,
                            condition=_ego_condition(s, future_steps) if conditional else None)
        for s in scenes
    ]
    t0 = time.perf_counter()
    raw = call_predictor(predictor, snaps, name)
    elapsed = (time.perf_counter() - t0) * 1000.0
    return check_predictions(raw, snaps, name), elapsed


def _ego_condition(scene: Scene, future_steps: int) -> Condition:
    """The logged future of the scene's single ``interesting_agent`` (conditional runs mark
    it, :func:`thomas_env.evaluation.conditional.conditional_case`)."""
    ego = np.flatnonzero(scene.interesting_agent)
    if ego.size != 1:
        raise ConfigError(f"{scene.scene_id}: a conditional run needs exactly one "
                          f"interesting_agent, the scene has {ego.size}")
    return Condition.from_scene(scene, int(ego[0]), future_steps=future_steps)


def _has_target(scene: Scene, future_steps: int) -> bool:
    """Whether ``scene`` has an agent that the metrics score (:mod:`thomas_env.metrics.inputs`:
    a track to predict, not the ego, logged at the horizon)."""
    h = scene.current_step + future_steps
    if h >= scene.num_steps:
        return False
    return bool((scene.tracks_to_predict & ~scene.interesting_agent
                 & scene.trajectory.valid[:, h]).any())


def score_chunk(predictor: Predictor, name: str, scenes: Sequence[Scene],
                config: EvaluationConfig, keep_predictions: bool = False) -> ChunkScores:
    """Predict and score one batch of scenes (the unit of work of every back-end); with
    ``keep_predictions`` the scores carry the predictions too."""
    # a predictor that does not read conditions is scored as the unconditional baseline
    conditional = config.conditional and bool(getattr(predictor, "supports_condition", False))
    preds, elapsed = predict_scenes(predictor, name, scenes, history_steps=config.history_steps,
                                    future_steps=config.future_steps, conditional=conditional)
    inputs = build_inputs(scenes, preds, future_steps=config.future_steps, k=config.metric.k,
                          yaw_min_speed=config.metric.yaw_min_speed)
    values = compute_metrics(inputs, config.metric_config(dt=float(scenes[0].dt)))
    n = len(scenes)
    return ChunkScores(
        values=values,
        ms=np.full(n, elapsed / n),
        num_modes=max(p.num_modes for p in preds),
        num_agents=np.asarray([s.num_agents for s in scenes], dtype=np.int64),
        num_targets=inputs.target.sum(axis=1).astype(np.int64),
        predictions=tuple(preds) if keep_predictions else None,
        num_unforecast=(inputs.target & ~inputs.forecast).sum(axis=1).astype(np.int64),
    )


# ------------------------------------------------------------------ worker processes

_WORKER_PREDICTORS: list[tuple[str, Predictor]] = []


def _exit_with_parent(parent: int, every: float = 1.0) -> None:
    """Start a daemon thread that ends this worker process once ``parent`` (the evaluation's
    process) is gone: a parent killed with SIGTERM or SIGKILL cannot stop its pool, and the
    workers (each holding the predictors, and a CUDA context on a GPU) would live on."""
    import os
    import threading

    def watch() -> None:
        while True:
            time.sleep(every)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _init_worker(blob: bytes, threads: int, parent: int | None = None) -> None:
    global _WORKER_PREDICTORS
    if parent is not None:
        _exit_with_parent(parent)
    apply_threads(threads)
    _WORKER_PREDICTORS = pickle.loads(blob)


MAIN_GUARD_HINT = (
    "worker processes re-import the script that started them: put the code that calls "
    "evaluate(..., run=RunOptions(workers>1)) under `if __name__ == \"__main__\":` (or use "
    "workers=1)"
)


def _refuse_in_bootstrapping_child() -> None:
    """Fail fast in a spawned worker that is re-running an unguarded script.

    A ``spawn`` worker imports the parent's ``__main__`` before it takes work; a script without
    a ``__main__`` guard then calls :func:`evaluate` again inside the worker, which would start
    workers of its own (and, with a slow predictor, load everything again first). The worker
    says why on one line and exits; the parent then reports :data:`MAIN_GUARD_HINT`.
    """
    import multiprocessing as mp

    if getattr(mp.current_process(), "_inheriting", False):
        print(f"error: {MAIN_GUARD_HINT}", file=sys.stderr, flush=True)
        raise SystemExit(2)


def _failure(e: PredictorError) -> tuple:
    return ("error", (e.message, e.predictor, e.case, e.step, e.field))


def _worker_task(pi: int, scenes: list[Scene], config: EvaluationConfig,
                 keep: bool = False) -> tuple:
    name, pred = _WORKER_PREDICTORS[pi]
    try:
        return ("ok", score_chunk(pred, name, scenes, config, keep))
    except PredictorError as e:  # keep the fields across the process boundary
        return _failure(e)


def _unwrap(res: tuple) -> ChunkScores:
    if res[0] == "error":
        msg, pred, case, step, fld = res[1]
        raise PredictorError(msg, predictor=pred, case=case, step=step, field=fld)
    return res[1]


# ------------------------------------------------------------------ main entry


def moved_options(where: str, moved: dict, owners: dict[str, str] | None = None) -> str:
    """The message for keyword arguments of the former ``evaluate`` / ``run_benchmark``
    signatures: where each one lives now (an unknown one is named as such). ``owners`` maps
    further names to the class that holds them now."""
    metric = {f.name for f in fields(MetricConfig)}
    evaluation = {f.name for f in fields(EvaluationConfig)} - {"metric"}
    runs = {f.name for f in fields(RunOptions)}
    owners = owners or {}
    parts = []
    for name in moved:
        if name in owners:
            parts.append(f"{name} -> {owners[name]}({name}=...)")
        elif name in metric:
            parts.append(f"{name} -> EvaluationConfig(metric=MetricConfig({name}=...))")
        elif name in evaluation:
            parts.append(f"{name} -> EvaluationConfig({name}=...)")
        elif name in runs:
            parts.append(f"{name} -> RunOptions({name}=...)")
        else:
            parts.append(f"{name}: not an option")
    return (f"{where} takes config objects (thomas_env.evaluation.EvaluationConfig for what is "
            f"scored, RunOptions for how it runs; see docs/changelog.md): " + "; ".join(parts))


def evaluate(
    predictors: Sequence[Predictor | str] | Predictor | str,
    scenes: Sequence[Scene],
    config: EvaluationConfig | None = None,
    run: RunOptions | None = None,
    **moved,
) -> EvaluationResult:
    """Score every predictor at the last history step of every scene.

    ::

        evaluate(["constant-velocity-v0"], scenes,
                 EvaluationConfig(metric=MetricConfig(k=6), batch_size=16),
                 RunOptions(workers=2, progress=False))

    Args:
        predictors: predictor ids (``"constant-velocity-v0"``) or :class:`Predictor` objects.
        scenes: the cases (any agent counts; each scored at ``scene.current_step``).
        config: what is scored (:class:`EvaluationConfig`: the metric protocol, the horizon,
            the batch size, the conditional track); None: its defaults. With
            ``conditional``, each scene's ego
            (:func:`thomas_env.evaluation.conditional.choose_ego`: its ``interesting_agent``,
            else a documented rule) is marked as the ``interesting_agent`` and its future is
            the snapshot's ``condition``; scenes without an agent logged for the whole horizon
            are left out (``settings["cases_without_ego"]``). Predictors without
            ``supports_condition`` get no condition: they are scored on the same cases, with
            the same ego left out, as the unconditional baseline
            (``settings["unconditional"]`` lists them).
        run: how it runs (:class:`RunOptions`: back-end, workers, threads, device, progress,
            the on-disk run and its resume, extra settings); None: its defaults (this process,
            a progress bar, nothing on disk).

    Returns:
        EvaluationResult with one PredictorResult per predictor, in the order given; its
        ``settings`` hold :meth:`EvaluationConfig.settings`, the run's (``workers``,
        ``backend``, ``threads``, ``device``, ...) and ``run.settings``.

    Raises:
        PredictorError: a predictor raised or returned a malformed prediction (names the
            predictor, the case and the field).
        ConfigError: bad settings, no scenes, an unknown predictor id, or a horizon longer
            than every case's logged future (cases with a shorter future than
            ``future_steps`` are not scored; ``settings["cases_with_short_future"]`` counts
            them); a keyword of the former signature (``k=6``, ``workers=2``, ...), naming
            where it went.
    """
    if moved:
        raise ConfigError(moved_options("evaluate()", moved))
    config = EvaluationConfig() if config is None else config
    run = RunOptions() if run is None else run
    if not isinstance(config, EvaluationConfig):
        raise ConfigError(f"config={config!r}; must be an EvaluationConfig")
    if not isinstance(run, RunOptions):
        raise ConfigError(f"run={run!r}; must be a RunOptions")
    if isinstance(predictors, (str, Predictor)):
        predictors = [predictors]
    if not predictors:
        raise ConfigError("no predictors to evaluate")
    scenes = list(scenes)
    if not scenes:
        raise ConfigError("no scenes to evaluate")
    backend, workers, future_steps = run.resolved_backend, run.workers, config.future_steps
    if backend != "sequential":
        _refuse_in_bootstrapping_child()
    threads = resolve_threads(run.threads, workers if backend != "sequential" else 1)
    if backend == "sequential":
        apply_threads(threads)
    without_ego = 0
    if config.conditional:
        from thomas_env.evaluation.conditional import conditional_case

        cases = [conditional_case(s, future_steps) for s in scenes]
        without_ego = sum(c is None for c in cases)
        scenes = [c[0] for c in cases if c is not None]
        if not scenes:
            raise ConfigError(f"conditional: no case has an agent logged for the {future_steps} "
                              "future steps to condition on")
    if not any(s.trajectory.valid[:, s.history_steps:].any() for s in scenes):
        raise ConfigError(
            f"none of the {len(scenes)} case(s) has a logged state after its current step "
            "(a test split holds the history only): nothing to score; for INTERACTION test "
            "cases `thomas-env predict` writes the INTERPRET submission")
    short = sum(1 for s in scenes if s.future_steps < future_steps)
    if short == len(scenes):
        longest = max(s.future_steps for s in scenes)
        raise ConfigError(
            f"future_steps={future_steps} is longer than the logged future of every case "
            f"(at most {longest} steps after the current step): nothing to score; use "
            f"future_steps <= {longest}")
    if not any(_has_target(s, future_steps) for s in scenes):
        raise ConfigError(
            f"none of the {len(scenes)} case(s) has a scored agent (a track to predict other "
            f"than the ego) logged {future_steps} steps after the current step: nothing to "
            "score (a test split: its agents have no future, as in test_conditional, where "
            "only the ego's is given)")
    named = _named([place_predictor(_resolve(p), run.device, run.precision)
                    for p in predictors])
    batch_size = config.batch_size
    chunks = [scenes[i : i + batch_size] for i in range(0, len(scenes), batch_size)]
    keys = [f"{i}|{sc.scene_id}" for i, sc in enumerate(scenes)]
    chunk_keys = [keys[i : i + batch_size] for i in range(0, len(scenes), batch_size)]
    store = None
    if run.out_dir is not None:
        from thomas_env.evaluation.store import CaseStore, cases_hash

        run_cfg = {k: v for k, v in config.settings().items() if k != "batch_size"}
        manifest = {"config": run_cfg, "cases": len(scenes), "cases_hash": cases_hash(keys),
                    "settings": _jsonable(run.settings)}
        # predictors that name their weights' hash (evaluate -c): a resumed run must use the
        # same weights as the cases read back
        weights = {n: getattr(p, "weights_sha256", None) for n, p in named}
        if any(weights.values()):
            manifest["weights"] = weights
        store = CaseStore(Path(run.out_dir), manifest, [n for n, _ in named],
                          resume=run.resume, force=run.force)

    parts: dict[tuple[int, int], ChunkScores] = {}
    jobs: list[tuple[int, int]] = []
    for pi in range(len(named)):
        for ci, ck in enumerate(chunk_keys):
            if store is not None and all(k in store.finished(pi) for k in ck):
                parts[(pi, ci)] = store.chunk_from_records(pi, ck)
            else:
                jobs.append((pi, ci))

    with _Progress(run.progress, [n for n, _ in named], len(scenes)) as bar:
        for (pi, ci) in parts:
            bar.advance(pi, len(chunks[ci]))

        def on_done(pi: int, ci: int, cs: ChunkScores) -> None:
            parts[(pi, ci)] = cs
            if store is not None:
                store.append(pi, chunk_keys[ci], cs)
            bar.advance(pi, len(chunks[ci]))

        if jobs:
            keep = run.keep_predictions
            if backend == "sequential":
                _run_sequential(named, chunks, jobs, config, on_done, keep)
            elif backend == "process":
                _run_process(named, chunks, jobs, config, workers, threads, on_done, keep)
            else:
                _run_ray(named, chunks, jobs, config, workers, threads, on_done, run.address,
                         keep)
    if store is not None:
        store.complete()
    by_pred = [[parts[(pi, ci)] for ci in range(len(chunks))] for pi in range(len(named))]

    case_ids = tuple(s.scene_id for s in scenes)
    results = []
    for (name, _), chunk_scores in zip(named, by_pred, strict=True):
        values = concat_values([c.values for c in chunk_scores])
        unforecast = (np.concatenate([c.num_unforecast for c in chunk_scores])
                      if all(c.num_unforecast is not None for c in chunk_scores) else None)
        notes = {n: v.note for n, v in values.items() if v.note}
        if unforecast is not None and unforecast.sum():
            targets = int(sum(c.num_targets.sum() for c in chunk_scores))
            why = (f"{int(unforecast.sum())} of {targets} scored agents not forecast: "
                   "averaged over the forecast ones (counted as misses)")
            for n in _DISTANCE_METRICS:
                if n in values:
                    notes[n] = f"{notes[n]}; {why}" if notes.get(n) else why
        results.append(
            PredictorResult(
                predictor=name,
                case_ids=case_ids,
                values={n: v.value for n, v in values.items()},
                valid={n: v.valid for n, v in values.items()},
                notes=notes,
                ms_per_case=np.concatenate([c.ms for c in chunk_scores]),
                num_modes=max(c.num_modes for c in chunk_scores),
                num_agents=np.concatenate([c.num_agents for c in chunk_scores]),
                num_targets=np.concatenate([c.num_targets for c in chunk_scores]),
                predictions=(tuple(p for c in chunk_scores for p in c.predictions)
                             if run.keep_predictions else None),
                num_unforecast=unforecast,
            )
        )
    info = config.settings()
    info["metrics"] = list(results[0].values)
    info.update({"scenes": len(scenes), "workers": workers, "backend": backend,
                 "threads": threads, "cases_with_short_future": short,
                 "device": "cpu" if run.device is None else str(run.device),
                 "devices": {n: str(getattr(p, "device", "cpu")) for n, p in named}})
    if store is not None:
        info["resumed_cases"] = sum(len(store.finished(i)) for i in range(len(named))) - sum(
            len(chunks[ci]) for (_, ci) in jobs)
        info["run_folder"] = str(store.folder)
    if config.conditional:
        info["cases_without_ego"] = without_ego
        info["unconditional"] = [n for n, p in named
                                 if not getattr(p, "supports_condition", False)]
    info.update(run.settings)
    return EvaluationResult(results=tuple(results), settings=info)


def _named(preds: list[Predictor]) -> list[tuple[str, Predictor]]:
    """(name, predictor) pairs with unique names (``name#2`` for a repeated name)."""
    out, seen = [], {}
    for p in preds:
        base = str(getattr(p, "name", type(p).__name__))
        seen[base] = seen.get(base, 0) + 1
        out.append((base if seen[base] == 1 else f"{base}#{seen[base]}", p))
    return out


def _jsonable(d: dict) -> dict:
    """``d`` with values that JSON cannot hold turned into strings (for the run manifest)."""
    import json

    out = {}
    for k, v in d.items():
        try:
            json.dumps(v)
            out[str(k)] = v
        except (TypeError, ValueError):
            out[str(k)] = str(v)
    return out


def _run_sequential(named, chunks, jobs, config, on_done, keep=False) -> None:
    for pi, ci in jobs:
        name, pred = named[pi]
        on_done(pi, ci, score_chunk(pred, name, chunks[ci], config, keep))


def _pickled(named) -> bytes:
    try:
        return pickle.dumps(named)
    except Exception as e:  # noqa: BLE001
        raise ConfigError(
            f"predictors cannot be sent to worker processes ({type(e).__name__}: {e}); "
            "use workers=1 or a picklable predictor"
        ) from e


def _run_process(named, chunks, jobs, config, workers, threads, on_done, keep=False) -> None:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    blob = _pickled(named)
    try:
        import os

        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                 initializer=_init_worker,
                                 initargs=(blob, threads, os.getpid())) as pool:
            futs = {pool.submit(_worker_task, pi, chunks[ci], config, keep): (pi, ci)
                    for pi, ci in jobs}
            try:
                for fut in as_completed(futs):
                    pi, ci = futs[fut]
                    on_done(pi, ci, _unwrap(fut.result()))
            except BaseException:
                for f in futs:
                    f.cancel()
                raise
    except BrokenProcessPool as e:
        raise ConfigError(f"a worker process died ({e}); if this was started from a script: "
                          f"{MAIN_GUARD_HINT}") from e


class _RayScorer:
    """A Ray actor holding every predictor (unpickled once per worker) that scores batches."""

    def __init__(self, blob: bytes, threads: int) -> None:
        apply_threads(threads)
        self.named = pickle.loads(blob)

    def score(self, pi: int, ci: int, scenes: list[Scene], config: EvaluationConfig,
              keep: bool = False) -> tuple:
        name, pred = self.named[pi]
        try:
            return pi, ci, ("ok", score_chunk(pred, name, scenes, config, keep))
        except PredictorError as e:
            return pi, ci, _failure(e)


#: seconds to wait for a Ray head's TCP port before giving up (ray.init itself retries for
#: minutes: an unreachable address ran for over 200 s without an error)
RAY_CONNECT_TIMEOUT_S = 10.0


def check_reachable(address: str, timeout: float = RAY_CONNECT_TIMEOUT_S) -> None:
    """Refuse a Ray ``address`` (``HOST:PORT`` of the head's GCS, or ``ray://HOST:PORT`` of a
    Ray Client server) whose port takes no TCP connection within ``timeout`` seconds.
    ``auto``, ``local``, other client schemes and anything without a port are left to Ray.

    Raises:
        ConfigError: the host is unknown, or nothing answers on the port.
    """
    import socket

    if "://" in address and not address.startswith("ray://"):
        return  # another client scheme (anyscale://...): Ray's to resolve
    rest = address[len("ray://"):] if address.startswith("ray://") else address
    host, sep, port = rest.rpartition(":")
    if not sep or not host or not port.isdigit():
        return
    host = host.strip("[]")  # [::1]:6379
    try:
        with socket.create_connection((host, int(port)), timeout=timeout):
            pass
    except OSError as e:
        why = (f"no answer within {timeout:g} s" if isinstance(e, TimeoutError)
               else (e.strerror or str(e)).lower())
        raise ConfigError(
            f"cannot reach the Ray cluster at {address!r} ({why}): start "
            "one there with 'ray start --head' or check the address (HOST:6379 for the head, "
            "ray://HOST:10001 for a Ray Client server, 'auto' for a cluster started on this "
            "machine)") from None


def ray_init(workers: int, address: str | None = None) -> None:
    """Join the Ray cluster at ``address``, or start a local one with ``workers`` CPUs (no
    dashboard), unless Ray is already initialised."""
    try:
        import ray
    except ImportError as e:
        raise ConfigError(
            "backend='ray' needs Ray: pip install 'thomas-env[ray]' (or use workers=N)"
        ) from e
    if ray.is_initialized():
        return
    if address is not None:
        check_reachable(address)
    try:
        if address is not None:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    except (ConnectionError, RuntimeError, ValueError) as e:
        raise ConfigError(f"cannot start or join Ray (address {address!r}): {e}") from None


def _run_ray(named, chunks, jobs, config, workers, threads, on_done, address=None,
             keep=False) -> None:
    """Batches as method calls on ``workers`` Ray actors: each actor receives the predictors
    once; results come back (and are reported) as they finish."""
    blob = _pickled(named)
    ray_init(workers, address)
    import ray

    actor_cls = ray.remote(num_cpus=1)(_RayScorer)
    blob_ref = ray.put(blob)
    cpus = int(ray.cluster_resources().get("CPU", 0))
    if cpus < 1:
        raise ConfigError(f"the Ray cluster (address {address!r}) has no CPU to run a worker on")
    if workers > cpus:
        # an actor that needs a CPU the cluster does not have is never scheduled, and the
        # batches handed to it would wait forever
        print(f"ray: the cluster has {cpus} CPU(s): {cpus} worker(s), not {workers}",
              file=sys.stderr, flush=True)
        workers = cpus
    actors = [actor_cls.remote(blob_ref, threads) for _ in range(max(1, workers))]
    todo = list(jobs)
    pending = {}
    try:
        # two batches in flight per actor keep every worker busy
        for actor in actors * 2:
            if not todo:
                break
            pi, ci = todo.pop(0)
            pending[actor.score.remote(pi, ci, chunks[ci], config, keep)] = actor
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            actor = pending.pop(done[0])
            pi, ci, res = ray.get(done[0])
            on_done(pi, ci, _unwrap(res))
            if todo:
                npi, nci = todo.pop(0)
                pending[actor.score.remote(npi, nci, chunks[nci], config, keep)] = actor
    finally:
        for actor in actors:
            ray.kill(actor)


class _Progress:
    """A rich progress bar on stderr, one task per predictor (no-op when disabled)."""

    def __init__(self, enabled: bool, names: list[str], total: int) -> None:
        self.enabled = enabled
        self.names = names
        self.total = total
        self._bar = None
        self._tasks: list = []

    def __enter__(self) -> _Progress:
        if self.enabled:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
            )

            self._bar = Progress(
                TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                TimeElapsedColumn(), console=Console(stderr=True),
            )
            self._bar.__enter__()
            from rich.markup import escape

            # names such as ``x[modes shuffled]`` are not markup
            self._tasks = [self._bar.add_task(escape(n), total=self.total) for n in self.names]
        return self

    def advance(self, pi: int, n: int) -> None:
        if self._bar is not None:
            self._bar.advance(self._tasks[pi], n)

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.__exit__(*exc)

