"""Evaluation runner: score predictors at the last history step of each case.

For each predictor and each batch of ``batch_size`` scenes: cut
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

Back-ends (``backend``):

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
the same :class:`EvaluationResult`. With ``out_dir`` each finished batch is appended to
``out_dir/run/`` as it finishes (:mod:`thomas_env.evaluation.store`); ``resume=True``
continues a killed run from there, to exactly the numbers of an uninterrupted one.

A predictor that raises is reported as a :class:`~thomas_env.errors.PredictorError` naming the
predictor and the case (the batch is re-run one scene at a time to find the case that raises).
"""

from __future__ import annotations

import pickle
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from thomas_env.datatypes import Condition, JointPrediction, Scene, Snapshot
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
)
from thomas_env.threads import apply_threads, resolve_threads

BACKENDS = ("sequential", "process", "ray")


@dataclass(frozen=True)
class EvaluationConfig:
    """Protocol and batching settings of :func:`evaluate`.

    Attributes:
        k: [modes] modes scored (the k most probable of each prediction).
        collision: collision kernel for SCR / cSMR / EgoCollisionRate: ``circles`` or ``boxes``.
        miss: miss test, ``interaction`` or ``radius2``.
        miss_speed: speed of the INTERACTION longitudinal threshold, ``own`` or ``ego``.
        future_steps: [steps] horizon T scored (30 = 3 s at 10 Hz).
        history_steps: [steps] history H given to predictors (10 = 1 s at 10 Hz).
        batch_size: [scenes] per ``predict_batch`` call (and per metric batch).
        metrics: metric names to compute, or None for every registered metric.
        conditional: predict the others given the ego's logged future (the scenes' single
            ``interesting_agent``, see :mod:`thomas_env.evaluation.conditional`).
    """

    k: int = 6
    collision: str = "circles"
    miss: str = "interaction"
    miss_speed: str = "own"
    future_steps: int = 30  # [steps]
    history_steps: int = 10  # [steps]
    batch_size: int = 64  # [scenes]
    metrics: tuple[str, ...] | None = None
    conditional: bool = False

    def __post_init__(self) -> None:
        if self.batch_size < 1:
            raise ConfigError(f"batch_size must be >= 1, got {self.batch_size}")
        if self.future_steps < 1 or self.history_steps < 1:
            raise ConfigError("future_steps and history_steps must be >= 1")
        self.metric_config()  # validates k, collision, miss, miss_speed

    def metric_config(self, dt: float = 0.1) -> MetricConfig:
        """The :class:`~thomas_env.metrics.MetricConfig` for these settings (``dt`` [s])."""
        return MetricConfig(
            k=self.k,
            miss=self.miss,
            miss_speed=self.miss_speed,
            collision=self.collision,
            metrics=self.metrics,
            dt=dt,
        )


def _resolve(p: Predictor | str) -> Predictor:
    if isinstance(p, str):
        return make_predictor(p)
    if not callable(getattr(p, "predict", None)):
        raise ConfigError(f"{p!r} is neither a predictor id nor an object with predict()")
    return p


def predict_scenes(
    predictor: Predictor,
    name: str,
    scenes: Sequence[Scene],
    *,
    history_steps: int = 10,
    future_steps: int = 30,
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


def score_chunk(predictor: Predictor, name: str, scenes: Sequence[Scene],
                config: EvaluationConfig) -> ChunkScores:
    """Predict and score one batch of scenes (the unit of work of every back-end)."""
    # a predictor that does not read conditions is scored as the unconditional baseline
    conditional = config.conditional and bool(getattr(predictor, "supports_condition", False))
    preds, elapsed = predict_scenes(predictor, name, scenes, history_steps=config.history_steps,
                                    future_steps=config.future_steps, conditional=conditional)
    inputs = build_inputs(scenes, preds, future_steps=config.future_steps, k=config.k)
    values = compute_metrics(inputs, config.metric_config(dt=float(scenes[0].dt)))
    n = len(scenes)
    return ChunkScores(
        values=values,
        ms=np.full(n, elapsed / n),
        num_modes=max(p.num_modes for p in preds),
        num_agents=np.asarray([s.num_agents for s in scenes], dtype=np.int64),
        num_targets=inputs.target.sum(axis=1).astype(np.int64),
    )


# ------------------------------------------------------------------ worker processes

_WORKER_PREDICTORS: list[tuple[str, Predictor]] = []


def _init_worker(blob: bytes, threads: int) -> None:
    global _WORKER_PREDICTORS
    apply_threads(threads)
    _WORKER_PREDICTORS = pickle.loads(blob)


MAIN_GUARD_HINT = (
    "worker processes re-import the script that started them: put the code that calls "
    "evaluate(..., workers>1) under `if __name__ == \"__main__\":` (or use workers=1)"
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


def _worker_task(pi: int, scenes: list[Scene], config: EvaluationConfig) -> tuple:
    name, pred = _WORKER_PREDICTORS[pi]
    try:
        return ("ok", score_chunk(pred, name, scenes, config))
    except PredictorError as e:  # keep the fields across the process boundary
        return _failure(e)


def _unwrap(res: tuple) -> ChunkScores:
    if res[0] == "error":
        msg, pred, case, step, fld = res[1]
        raise PredictorError(msg, predictor=pred, case=case, step=step, field=fld)
    return res[1]


# ------------------------------------------------------------------ main entry


def evaluate(
    predictors: Sequence[Predictor | str] | Predictor | str,
    scenes: Sequence[Scene],
    *,
    k: int = 6,
    collision: str = "circles",
    miss: str = "interaction",
    miss_speed: str = "own",
    future_steps: int = 30,
    history_steps: int = 10,
    batch_size: int = 64,
    metrics: Sequence[str] | None = None,
    workers: int = 1,
    backend: str | None = None,
    progress: bool = True,
    settings: dict | None = None,
    threads: int | None = None,
    conditional: bool = False,
    address: str | None = None,
    out_dir: str | Path | None = None,
    resume: bool = False,
    force: bool = False,
    device: str | None = None,
    precision: str | None = None,
) -> EvaluationResult:
    """Score every predictor at the last history step of every scene.

    Args:
        predictors: predictor ids (``"constant-velocity-v0"``) or :class:`Predictor` objects.
        scenes: the cases (any agent counts; each scored at ``scene.current_step``).
        k: [modes] modes scored per prediction (the k most probable).
        collision: ``"circles"`` (INTERPRET scorer, default) or ``"boxes"``.
        miss: ``"interaction"`` (default) or ``"radius2"``.
        miss_speed: ``"own"`` (default) or ``"ego"``.
        future_steps: [steps] horizon T.
        history_steps: [steps] history given to predictors.
        batch_size: [scenes] per ``predict_batch`` call.
        metrics: metric names, or None for all registered ones.
        workers: processes (``> 1`` selects the ``"process"`` back-end unless ``backend`` says
            ``"ray"``).
        backend: ``"sequential"``, ``"process"`` or ``"ray"`` (default from ``workers``).
        progress: show a progress bar on stderr.
        settings: extra entries for ``EvaluationResult.settings`` (e.g. ``data``, ``split``).
        conditional: score the others given the ego's logged future: each scene's ego
            (:func:`thomas_env.evaluation.conditional.choose_ego`: its ``interesting_agent``,
            else a documented rule) is marked as the ``interesting_agent`` and its future is
            the snapshot's ``condition``; scenes without an agent logged for the whole horizon
            are left out (``settings["cases_without_ego"]``). Predictors without
            ``supports_condition`` get no condition: they are scored on the same cases, with
            the same ego left out, as the unconditional baseline
            (``settings["unconditional"]`` lists them).
        address: Ray cluster to join (``ray.init(address=...)``, e.g. ``"auto"`` or
            ``"ray://head:10001"``) with ``backend="ray"``; None starts a local Ray with
            ``workers`` CPUs (or uses the one already started).
        out_dir: stream every finished case to ``out_dir/run/`` as it finishes
            (:class:`~thomas_env.evaluation.store.CaseStore`), so a killed run can resume.
        resume: continue the unfinished run in ``out_dir`` (its configuration must match):
            finished cases are read back, only the others are computed.
        force: start over even if ``out_dir`` holds an unfinished run.
        device: run every predictor that has a model on this torch device (``"cpu"``,
            ``"cuda"``, ``"cuda:N"``, ``"auto"``), by calling its ``to_device(device,
            precision)``; None leaves each where it is (the CPU unless made otherwise).
            Predictors without ``to_device`` (the kinematic baselines) run on the CPU and are
            reported so in ``settings["devices"]``.
        precision: ``"32"`` or ``"bf16-mixed"`` with ``device``.
        threads: torch threads per process (this one, or each worker); None:
            :func:`thomas_env.threads.default_threads` for ``workers`` processes (1 on a 2-core
            machine), so that workers never oversubscribe the cores.

    Returns:
        EvaluationResult with one PredictorResult per predictor, in the order given.

    Raises:
        PredictorError: a predictor raised or returned a malformed prediction (names the
            predictor, the case and the field).
        ConfigError: bad settings, no scenes, an unknown predictor id, or a horizon longer
            than every case's logged future (cases with a shorter future than
            ``future_steps`` are not scored; ``settings["cases_with_short_future"]`` counts
            them).
    """
    if isinstance(predictors, (str, Predictor)):
        predictors = [predictors]
    if not predictors:
        raise ConfigError("no predictors to evaluate")
    scenes = list(scenes)
    if not scenes:
        raise ConfigError("no scenes to evaluate")
    if workers < 1:
        raise ConfigError(f"workers must be >= 1, got {workers}")
    backend = backend or ("process" if workers > 1 else "sequential")
    if backend not in BACKENDS:
        raise ConfigError(f"backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    if backend != "sequential":
        _refuse_in_bootstrapping_child()
    threads = resolve_threads(threads, workers if backend != "sequential" else 1)
    if backend == "sequential":
        apply_threads(threads)
    config = EvaluationConfig(
        k=k, collision=collision, miss=miss, miss_speed=miss_speed, future_steps=future_steps,
        history_steps=history_steps, batch_size=batch_size,
        metrics=None if metrics is None else tuple(metrics), conditional=conditional,
    )
    without_ego = 0
    if conditional:
        from thomas_env.evaluation.conditional import conditional_case

        cases = [conditional_case(s, future_steps) for s in scenes]
        without_ego = sum(c is None for c in cases)
        scenes = [c[0] for c in cases if c is not None]
        if not scenes:
            raise ConfigError(f"conditional: no case has an agent logged for the {future_steps} "
                              "future steps to condition on")
    short = sum(1 for s in scenes if s.future_steps < future_steps)
    if short == len(scenes):
        longest = max(s.future_steps for s in scenes)
        raise ConfigError(
            f"future_steps={future_steps} is longer than the logged future of every case "
            f"(at most {longest} steps after the current step): nothing to score; use "
            f"future_steps <= {longest}")
    named = _named([place_predictor(_resolve(p), device, precision) for p in predictors])
    chunks = [scenes[i : i + batch_size] for i in range(0, len(scenes), batch_size)]
    keys = [f"{i}|{sc.scene_id}" for i, sc in enumerate(scenes)]
    chunk_keys = [keys[i : i + batch_size] for i in range(0, len(scenes), batch_size)]
    store = None
    if out_dir is not None:
        from thomas_env.evaluation.store import CaseStore, cases_hash

        run_cfg = {k: v for k, v in asdict(config).items() if k != "batch_size"}
        run_cfg["metrics"] = None if metrics is None else list(metrics)
        store = CaseStore(Path(out_dir), {"config": run_cfg, "cases": len(scenes),
                                          "cases_hash": cases_hash(keys),
                                          "settings": _jsonable(settings or {})},
                          [n for n, _ in named], resume=resume, force=force)
    elif resume:
        raise ConfigError("resume needs an output folder (out_dir / --out) holding the run")

    parts: dict[tuple[int, int], ChunkScores] = {}
    jobs: list[tuple[int, int]] = []
    for pi in range(len(named)):
        for ci, ck in enumerate(chunk_keys):
            if store is not None and all(k in store.finished(pi) for k in ck):
                parts[(pi, ci)] = store.chunk_from_records(pi, ck)
            else:
                jobs.append((pi, ci))

    with _Progress(progress, [n for n, _ in named], len(scenes)) as bar:
        for (pi, ci) in parts:
            bar.advance(pi, len(chunks[ci]))

        def on_done(pi: int, ci: int, cs: ChunkScores) -> None:
            parts[(pi, ci)] = cs
            if store is not None:
                store.append(pi, chunk_keys[ci], cs)
            bar.advance(pi, len(chunks[ci]))

        if jobs:
            if backend == "sequential":
                _run_sequential(named, chunks, jobs, config, on_done)
            elif backend == "process":
                _run_process(named, chunks, jobs, config, workers, threads, on_done)
            else:
                _run_ray(named, chunks, jobs, config, workers, threads, on_done, address)
    if store is not None:
        store.complete()
    by_pred = [[parts[(pi, ci)] for ci in range(len(chunks))] for pi in range(len(named))]

    case_ids = tuple(s.scene_id for s in scenes)
    results = []
    for (name, _), chunk_scores in zip(named, by_pred, strict=True):
        values = concat_values([c.values for c in chunk_scores])
        results.append(
            PredictorResult(
                predictor=name,
                case_ids=case_ids,
                values={n: v.value for n, v in values.items()},
                valid={n: v.valid for n, v in values.items()},
                notes={n: v.note for n, v in values.items() if v.note},
                ms_per_case=np.concatenate([c.ms for c in chunk_scores]),
                num_modes=max(c.num_modes for c in chunk_scores),
                num_agents=np.concatenate([c.num_agents for c in chunk_scores]),
                num_targets=np.concatenate([c.num_targets for c in chunk_scores]),
            )
        )
    info = asdict(config)
    info["metrics"] = list(results[0].values)
    info.update({"scenes": len(scenes), "workers": workers, "backend": backend,
                 "threads": threads, "cases_with_short_future": short,
                 "device": "cpu" if device is None else str(device),
                 "devices": {n: str(getattr(p, "device", "cpu")) for n, p in named}})
    if store is not None:
        info["resumed_cases"] = sum(len(store.finished(i)) for i in range(len(named))) - sum(
            len(chunks[ci]) for (_, ci) in jobs)
        info["run_folder"] = str(store.folder)
    if conditional:
        info["cases_without_ego"] = without_ego
        info["unconditional"] = [n for n, p in named
                                 if not getattr(p, "supports_condition", False)]
    info.update(settings or {})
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


def _run_sequential(named, chunks, jobs, config, on_done) -> None:
    for pi, ci in jobs:
        name, pred = named[pi]
        on_done(pi, ci, score_chunk(pred, name, chunks[ci], config))


def _pickled(named) -> bytes:
    try:
        return pickle.dumps(named)
    except Exception as e:  # noqa: BLE001
        raise ConfigError(
            f"predictors cannot be sent to worker processes ({type(e).__name__}: {e}); "
            "use workers=1 or a picklable predictor"
        ) from e


def _run_process(named, chunks, jobs, config, workers, threads, on_done) -> None:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    blob = _pickled(named)
    try:
        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                 initializer=_init_worker, initargs=(blob, threads)) as pool:
            futs = {pool.submit(_worker_task, pi, chunks[ci], config): (pi, ci)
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

    def score(self, pi: int, ci: int, scenes: list[Scene], config: EvaluationConfig) -> tuple:
        name, pred = self.named[pi]
        try:
            return pi, ci, ("ok", score_chunk(pred, name, scenes, config))
        except PredictorError as e:
            return pi, ci, _failure(e)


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
    try:
        if address is not None:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    except (ConnectionError, RuntimeError, ValueError) as e:
        raise ConfigError(f"cannot start or join Ray (address {address!r}): {e}") from None


def _run_ray(named, chunks, jobs, config, workers, threads, on_done, address=None) -> None:
    """Batches as method calls on ``workers`` Ray actors: each actor receives the predictors
    once; results come back (and are reported) as they finish."""
    blob = _pickled(named)
    ray_init(workers, address)
    import ray

    actor_cls = ray.remote(num_cpus=1)(_RayScorer)
    blob_ref = ray.put(blob)
    actors = [actor_cls.remote(blob_ref, threads) for _ in range(max(1, workers))]
    todo = list(jobs)
    pending = {}
    try:
        # two batches in flight per actor keep every worker busy
        for actor in actors * 2:
            if not todo:
                break
            pi, ci = todo.pop(0)
            pending[actor.score.remote(pi, ci, chunks[ci], config)] = actor
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            actor = pending.pop(done[0])
            pi, ci, res = ray.get(done[0])
            on_done(pi, ci, _unwrap(res))
            if todo:
                npi, nci = todo.pop(0)
                pending[actor.score.remote(npi, nci, chunks[nci], config)] = actor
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

