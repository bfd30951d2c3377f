"""``thomas-env train``: train a registered predictor on scene files.

::

    thomas-env train --predictor thomas-v0 [--data PATH | --cache CACHE] [--split train]
                     [--epochs N] [--out CKPT] [--resume CKPT | --init CKPT] [--seed S]
                     [--device auto|cpu|cuda|cuda:N] [--precision 32|bf16-mixed]
                     [--accumulate K] [--workers N] [--model-config JSON] [--val-data PATH]
                     [--augment-rotate] [--augment-reflect P] [--augment-dropout P]
                     [--augment-history-noise M] [--augment-heading-noise RAD]
                     [--augment-map-crop P] [--augment-speed-trend P] [--json]

Trainers are looked up in :data:`TRAINERS`, a view of the ``trainer`` field of the predictor
registry (:class:`thomas_env.predictor.PredictorSpec`; predictor id -> ``"module:function"``,
imported lazily so this command needs no torch until it runs). A trainer is called as::

    fn(train_scenes, *, val_scenes, epochs, out, resume, seed, batch_size, threads,
       progress, meta) -> dict

and returns a JSON-able summary (at least ``epochs``, ``minutes``, ``checkpoint``); ``epochs``
and ``batch_size`` may be None, meaning the trainer's default. Other predictors declare
theirs with ``register_predictor(..., trainer=...)`` (or the ``thomas_env.trainers``
entry-point group), or bind one later with :func:`register_trainer`. Validation data default
to the ``val`` split of the training data (skipped with a note when there is none); they only
feed the per-epoch metrics.

Device, precision, gradient accumulation, DataLoader workers and ``--init`` reach the trainer
through :func:`predictors.common.training.training_runtime` (every trainer built on
:func:`predictors.common.training.fit` honours them; one that is not is refused for any
non-default value). The ``--augment-*`` options (training augmentation,
:class:`predictors.common.features.Augmentation`, all off by default) travel the same way, as
``Runtime.augment``; a trainer that builds its own samples refuses them. ``--model-config`` is
passed as ``config_overrides=``. ``--cache`` passes a
:class:`predictors.common.cache.FeatureCache` (``thomas-env preprocess``) instead of scenes,
for the trainers whose module has ``feature_config``.

Started by ``torchrun`` (``torchrun --nproc_per_node N -m thomas_env train ...``) every
process trains its share with DistributedDataParallel; rank 0 alone validates, logs, writes
the checkpoint and prints the summary.
"""

from __future__ import annotations

import importlib
import json
import os
import shlex
import sys
from collections.abc import MutableMapping
from pathlib import Path

import typer

from thomas_env.commands.options import device_option, precision_option
from thomas_env.commands.strict_json import finite_or_none
from thomas_env.errors import ConfigError, DataError
from thomas_env.threads import resolve_threads


class TrainerTable(MutableMapping):
    """predictor id -> trainer ``"module:function"``: a live view of the ``trainer`` of every
    registered :class:`~thomas_env.predictor.PredictorSpec` (built-ins, ``register_predictor(
    ..., trainer=...)`` and entry-point plugins), plus :attr:`extra`, the trainers bound by
    :func:`register_trainer` to ids that are not registered predictors.

    Setting the entry of a registered predictor replaces the trainer in its spec; deleting it
    clears it (no second list to keep in step with the registry).
    """

    def __init__(self) -> None:
        #: trainers of ids that are not registered predictors
        self.extra: dict[str, str] = {}

    def _spec(self, predictor_id: str):
        from thomas_env.predictor import predictor_specs, registry

        predictor_specs()  # entry-point plugins first
        return registry.get(predictor_id)

    def __getitem__(self, predictor_id: str) -> str:
        spec = self._spec(predictor_id)
        if spec is not None and spec.trainer is not None:
            return spec.trainer
        if predictor_id in self.extra:
            return self.extra[predictor_id]
        raise KeyError(predictor_id)

    def __setitem__(self, predictor_id: str, entry_point: str) -> None:
        from dataclasses import replace

        from thomas_env.predictor import registry

        spec = self._spec(predictor_id)
        if spec is None:
            self.extra[predictor_id] = entry_point
        else:
            registry[predictor_id] = replace(spec, trainer=entry_point)
            self.extra.pop(predictor_id, None)

    def __delitem__(self, predictor_id: str) -> None:
        from dataclasses import replace

        from thomas_env.predictor import registry

        spec = self._spec(predictor_id)
        if spec is not None and spec.trainer is not None:
            registry[predictor_id] = replace(spec, trainer=None)
        elif predictor_id in self.extra:
            del self.extra[predictor_id]
        else:
            raise KeyError(predictor_id)

    def __iter__(self):
        from thomas_env.predictor import predictor_specs

        ids = [s.id for s in predictor_specs() if s.trainer is not None]
        return iter(ids + [k for k in sorted(self.extra) if k not in ids])

    def __len__(self) -> int:
        return sum(1 for _ in self)

    def __repr__(self) -> str:
        return f"TrainerTable({dict(self)!r})"


#: predictor id -> trainer entry point "module:function" (read from the predictor registry)
TRAINERS = TrainerTable()


def register_trainer(predictor_id: str, entry_point: str, *, override: bool = False) -> None:
    """Bind ``predictor_id`` to a trainer ``"module:function"`` (see the module docstring):
    the ``trainer`` of its :class:`~thomas_env.predictor.PredictorSpec` when it is a
    registered predictor, else an entry of :attr:`TrainerTable.extra`. Plugins can instead
    pass ``trainer=`` to :func:`thomas_env.register_predictor`."""
    if ":" not in entry_point:
        raise ConfigError(f"trainer entry point {entry_point!r} must be 'module:function'")
    old = TRAINERS.get(predictor_id)
    if old is not None and old != entry_point and not override:
        raise ConfigError(f"a trainer for {predictor_id!r} is already registered ({old!r}); "
                          "pass override=True")
    TRAINERS[predictor_id] = entry_point


def get_trainer(predictor_id: str):
    """The trainer function of ``predictor_id``; ConfigError naming the known ids if none."""
    ep = TRAINERS.get(predictor_id)
    if ep is None:
        known = ", ".join(sorted(TRAINERS)) or "none"
        raise ConfigError(f"no trainer for predictor {predictor_id!r}; trainable: {known}")
    mod, _, attr = ep.partition(":")
    try:
        return getattr(importlib.import_module(mod), attr)
    except (ImportError, AttributeError) as e:
        raise ConfigError(f"cannot load trainer {ep!r} for {predictor_id!r}: {e}") from e


def _load(data: str | None, split: str, max_scenes: int | None) -> list:
    from thomas_env.data import LoadReport, load_scenes

    path = None if data in (None, "", "default") else data
    report = LoadReport()
    scenes = list(load_scenes(path, split=split, max_cases=max_scenes, report=report))
    if (missing := report.missing_map_note()) is not None and _rank() == 0:
        print(missing, file=sys.stderr, flush=True)
    if max_scenes is not None and len(scenes) == max_scenes and _rank() == 0:
        if (few := first_scenes_note(path, split, max_scenes, scenes)) is not None:
            print(few, file=sys.stderr, flush=True)
    return scenes


def first_scenes_note(data: str | None, split: str, max_scenes: int, scenes) -> str | None:
    """A note where ``--max-scenes M`` took the first M scenes in file order and so read fewer
    of the split's files than it has (None otherwise): an INTERACTION split holds one file per
    location, so a quick run on the first 2,000 train cases learns one location, while
    evaluate's ``--max-cases`` spreads its cases over the files. Argoverse 2 (one scenario
    per file, in the random order of their ids) is left alone.
    """
    if not scenes or scenes[0].source.format == "av2":
        return None
    from predictors.common.cache import cache_sources

    try:
        tasks, _ = cache_sources(data, split)
    except DataError:
        return None
    files = {str(Path(f).resolve()) for t in tasks for f in t}
    used = sorted({str(Path(s.source.file).resolve()) for s in scenes if s.source.file})
    if not used or len(used) >= len(files):
        return None
    names = _first_names([Path(f).name for f in used])
    return (f"note: --max-scenes {max_scenes} takes the first {max_scenes} scenes in file "
            f"order: they come from {len(used)} of the split's {len(files)} files ({names}), "
            "so not from all of its locations or scenario kinds (evaluate --max-cases spreads "
            "over the files)")


def _first_names(names: list[str]) -> str:
    """The first three of ``names``, with ", ..." where there are more."""
    return ", ".join(names[:3]) + (", ..." if len(names) > 3 else "")


def first_cached_scenes_note(used: list[str], every: list[str], max_scenes: int
                             ) -> str | None:
    """:func:`first_scenes_note` for ``--cache``: the first M of a cache's scene ids
    (``scenario/case``) against all of them, by scenario (an INTERACTION location). A cache of
    one scene per scenario (Argoverse 2) is left alone."""
    def scenario(sid: str) -> str:
        return sid.rsplit("/", 1)[0]

    if len(used) >= len(every):
        return None
    have, total = {scenario(s) for s in used}, {scenario(s) for s in every}
    if len(total) == len(every) or len(have) >= len(total):
        return None
    names = _first_names(sorted(have))
    return (f"note: --max-scenes {max_scenes} takes the first {max_scenes} scenes of the "
            f"cache: they come from {len(have)} of its {len(total)} scenarios ({names}), so "
            "not from all of its locations or scenario kinds")


def checkpoint_train_config(path: Path) -> dict:
    """The ``meta.train_config`` a training checkpoint records (``{}`` where it records none).

    Raises:
        CheckpointError: as :func:`predictors.common.checkpoint.checkpoint_meta`.
    """
    from predictors.common.checkpoint import checkpoint_meta

    tc = checkpoint_meta(path).get("train_config")
    return tc if isinstance(tc, dict) else {}


def check_checkpoint_out(out: Path | None) -> None:
    """Fail before the first epoch where the checkpoint ``out`` cannot be written: a folder,
    a parent that is a file, or a folder that cannot be created or written into (the first
    write came after an epoch's training, and left a stray ``.tmp`` behind)."""
    if out is None:
        return
    from thomas_env.evaluation.report import check_writable

    if out.is_dir():
        raise ConfigError(f"--out {out}: is a folder; give the checkpoint's file name "
                          f"(e.g. {out / 'model.pt'})")
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ConfigError(f"--out {out}: {parent} is a file, not a folder")
            break
    check_writable(out.parent, f"--out {out}: cannot write there")


def _shared_files(train: tuple[str | None, str], val: tuple[str | None, str]) -> list[str]:
    """The files that the training data and the validation data both read (resolved paths,
    sorted): ``train`` and ``val`` are ``(data, split)`` as ``--data``/``--split`` give them.

    Files are what :func:`predictors.common.cache.cache_sources` resolves: a split folder's
    files, Argoverse 2 scenarios, or else the path itself (recorded track files and single
    case files have no splits, so both splits read them whole). Empty when either side does
    not resolve (its loading reports that).
    """
    from predictors.common.cache import cache_sources

    def files(data, split) -> set[str]:
        tasks, _ = cache_sources(None if data in (None, "", "default") else data, split)
        return {str(Path(f).resolve()) for t in tasks for f in t}

    try:
        return sorted(files(*train) & files(*val))
    except DataError:
        return []


def _takes(fn, name: str, *, via_kwargs: bool = True) -> bool:
    """Whether ``fn`` accepts the keyword ``name``: by name, or (``via_kwargs``) through
    ``**kwargs``."""
    import inspect

    try:
        params = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):
        return False
    return any(p.name == name or (via_kwargs and p.kind is p.VAR_KEYWORD) for p in params)


def _env_int(name: str, default: int) -> int:
    """The integer that torchrun set in environment variable ``name`` (``default`` when it is
    unset, empty or not an integer)."""
    try:
        return int(os.environ.get(name) or default)
    except ValueError:
        return default


def _local_processes() -> int:
    """Training processes on this node: torchrun's ``LOCAL_WORLD_SIZE`` (1 otherwise). The
    default ``--threads`` splits the node's cores between them: each process's own pool of
    the old fixed default of 2 made 4 threads of two processes on 2 cores (torch measured
    4.5x slower with 2 threads than with 1 on a loaded 2-core machine)."""
    return max(1, _env_int("LOCAL_WORLD_SIZE", 1))


def _rank() -> int:
    """This process's rank under torchrun (0 otherwise)."""
    return _env_int("RANK", 0)


def _model_config(text: str | None) -> dict | None:
    """``--model-config``: a JSON object, or the path of a JSON file holding one."""
    if text is None:
        return None
    src = "--model-config"
    raw = text
    if not text.lstrip().startswith("{"):
        p = Path(text)
        if not p.is_file():
            raise ConfigError(f"--model-config {text!r}: neither a JSON object nor a file")
        src, raw = str(p), p.read_text()
    try:
        obj = json.loads(raw)
    except json.JSONDecodeError as e:
        raise ConfigError(f"{src}: not valid JSON ({e.msg} at line {e.lineno} column "
                          f"{e.colno})") from None
    if not isinstance(obj, dict):
        raise ConfigError(f"{src}: must be a JSON object of config fields, got "
                          f"{type(obj).__name__}")
    return obj


#: Augmentation field -> the option that sets it
AUGMENT_OPTIONS = {"rotate": "--augment-rotate", "reflect": "--augment-reflect",
                   "agent_dropout": "--augment-dropout",
                   "history_noise": "--augment-history-noise",
                   "heading_noise": "--augment-heading-noise",
                   "map_crop": "--augment-map-crop",
                   "speed_trend": "--augment-speed-trend"}


def augmentation_of(**given):
    """The ``--augment-*`` options (keyword = :class:`~predictors.common.features.Augmentation`
    field, None = not given) as an Augmentation, the options not given off; None when none
    is given (then ``--resume`` keeps the checkpoint's augmentation).

    Raises:
        ConfigError: a bad value, named by its option (``--augment-reflect 1.5 is out of
            range; allowed: ...``).
    """
    given = {k: v for k, v in given.items() if v is not None}
    if not given:
        return None
    from predictors.common.features import Augmentation
    from predictors.common.fields import ConfigFieldError

    try:
        return Augmentation(**given)
    except ConfigFieldError as e:
        raise ConfigError(f"{AUGMENT_OPTIONS.get(e.field, e.field)} {e.value!r} {e.problem}; "
                          f"allowed: {e.allowed}") from None


def cache_feature_config(predictor_id: str):
    """The feature config a cache for ``predictor_id`` holds: its trainer module's
    ``feature_config(predictor_id)``.

    Raises:
        ConfigError: no trainer, or a trainer without feature caches (it builds its own
            samples, e.g. ``thomas-conditional-v0``).
    """
    get_trainer(predictor_id)  # imports the trainer's module; names the known ids if none
    module = sys.modules[TRAINERS[predictor_id].partition(":")[0]]
    fn = getattr(module, "feature_config", None)
    if fn is None:
        raise ConfigError(f"{predictor_id}: its trainer builds its own training samples and "
                          "cannot use a feature cache; train it from scenes (--data)")
    return fn(predictor_id)


def register(app: typer.Typer) -> None:
    @app.command("train")
    def train(
        predictor: str = typer.Option(..., "--predictor", "-p", help="Predictor id to train, e.g. "
                                      "thomas-v0."),
        data: str = typer.Option(None, "--data", help="Training data (INTERACTION v1.2 layout, "
                                 "case/track files, generated); omit for the bundled data."),
        split: str = typer.Option("train", "--split", help="Split folder of --data to train on."),
        epochs: int = typer.Option(None, "--epochs", help="Epochs (default: the trainer's)."),
        out: Path = typer.Option(None, "--out", help="Checkpoint written after every epoch."),
        resume: Path = typer.Option(None, "--resume", help="Continue from this checkpoint."),
        seed: int = typer.Option(0, "--seed", help="Seed of initialisation, shuffling, draws."),
        val_data: str = typer.Option(None, "--val-data", help="Validation data (default: "
                                     "--data's val split)."),
        val_split: str = typer.Option("val", "--val-split", help="Split of --val-data."),
        no_val: bool = typer.Option(False, "--no-val", help="Skip per-epoch validation."),
        batch_size: int = typer.Option(None, "--batch-size", help="Scenes per step."),
        threads: int = typer.Option(
            None, "--threads", help="torch CPU threads per process (default: (cores - 1) // "
            "processes on this node, 1 to 8; under torchrun the node's processes are "
            "LOCAL_WORLD_SIZE)."),
        max_scenes: int = typer.Option(None, "--max-scenes", help="Use the first N "
                                       "training scenes in file order (a note says when they "
                                       "leave files of the split unread)."),
        max_val_scenes: int = typer.Option(None, "--max-val-scenes", help="Validate on at most "
                                           "this many scenes (evenly spaced)."),
        json_out: bool = typer.Option(False, "--json", help="Print one JSON summary on stdout."),
        quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
        device: str = device_option(what="training"),
        precision: str = precision_option(),
        accumulate: int = typer.Option(
            1, "--accumulate", help="Micro-batches per optimisation step (gradient "
            "accumulation): global batch = batch size x processes x this."),
        workers: int = typer.Option(
            0, "--workers", help="DataLoader worker processes building the training samples "
            "(0: in the training process)."),
        cache: Path = typer.Option(
            None, "--cache", help="Train from this feature cache (thomas-env preprocess) "
            "instead of --data."),
        init: Path = typer.Option(
            None, "--init", help="Start from this checkpoint's weights (shipped or trained) "
            "with a fresh optimizer and schedule (fine-tuning)."),
        backbone: Path = typer.Option(
            None, "--backbone", help="heatmap-learned-*: the THOMAS checkpoint whose frozen "
            "backbone the learned sampler is trained on (default: the shipped thomas-v0, "
            "trained on the bundled scenes); give your own THOMAS run for your data."),
        model_config: str = typer.Option(
            None, "--model-config", help="Model config changes as a JSON object or file, "
            "e.g. '{\"encoder\": {\"hidden\": 64}}'."),
        augment_rotate: bool = typer.Option(
            None, "--augment-rotate/--no-augment-rotate", help="Augmentation: turn each "
            "training scene's frame by a uniform random angle about the reference agent."),
        augment_reflect: float = typer.Option(
            None, "--augment-reflect", metavar="P", help="Augmentation: probability in [0, 1] "
            "of mirroring a training scene (y -> -y, left/right lanes swapped)."),
        augment_dropout: float = typer.Option(
            None, "--augment-dropout", metavar="P", help="Augmentation: probability in [0, 1] "
            "of removing each context agent (never a loss or the reference agent)."),
        augment_history_noise: float = typer.Option(
            None, "--augment-history-noise", metavar="M", help="Augmentation: std [m] of "
            "Gaussian noise on past history positions (never the future)."),
        augment_heading_noise: float = typer.Option(
            None, "--augment-heading-noise", metavar="RAD", help="Augmentation: std [rad] of "
            "Gaussian noise on past history headings."),
        augment_map_crop: float = typer.Option(
            None, "--augment-map-crop", metavar="P", help="Augmentation: probability in "
            "[0, 1] of cropping the map so that a loss agent is left off the lane graph (as "
            "recorded maps end)."),
        augment_speed_trend: float = typer.Option(
            None, "--augment-speed-trend", metavar="P", help="Augmentation: probability in "
            "[0, 1] per moving agent of a constant extra acceleration along its path over "
            "the whole window, so that a history's braking or speeding up goes on in its "
            "future."),
    ) -> None:
        """Train PREDICTOR on --data (progress and per-epoch validation on stderr)."""
        fn = get_trainer(predictor)
        if epochs is not None and epochs < 1:
            raise ConfigError(f"--epochs must be >= 1, got {epochs}")
        if accumulate < 1:
            raise ConfigError(f"--accumulate must be >= 1, got {accumulate}")
        if batch_size is not None and batch_size < 1:
            raise ConfigError(f"--batch-size must be >= 1, got {batch_size}")
        if seed < 0:
            raise ConfigError(f"--seed must be >= 0, got {seed}")
        if max_val_scenes is not None and max_val_scenes < 1:
            raise ConfigError(f"--max-val-scenes must be >= 1 (or --no-val), got "
                              f"{max_val_scenes}")
        if workers < 0:
            raise ConfigError(f"--workers must be >= 0, got {workers}")
        if resume is not None and init is not None:
            raise ConfigError("--init starts a new run from a checkpoint's weights, --resume "
                              "continues one: give one of them")
        if init is not None and not init.is_file():
            raise ConfigError(f"--init {init}: no such checkpoint file")
        check_checkpoint_out(out)
        if resume is not None:
            # --resume continues the run: its epochs and batch unless given (the trainer's
            # defaults ran a 3-epoch run on to 16, on another learning-rate schedule)
            tc = checkpoint_train_config(resume)
            if epochs is None and isinstance(tc.get("epochs"), int):
                epochs = tc["epochs"]
            if batch_size is None and isinstance(tc.get("batch_size"), int):
                batch_size = tc["batch_size"]
        threads = resolve_threads(threads or None, workers=_local_processes())
        overrides = _model_config(model_config)
        augment = augmentation_of(rotate=augment_rotate, reflect=augment_reflect,
                                  agent_dropout=augment_dropout,
                                  history_noise=augment_history_noise,
                                  heading_noise=augment_heading_noise,
                                  map_crop=augment_map_crop,
                                  speed_trend=augment_speed_trend)
        from predictors.common.device import check_precision, resolve_device

        dev = resolve_device(device)
        prec = check_precision(precision, dev)
        main_rank = _rank() == 0

        def note(msg: str) -> None:
            if main_rank:
                print(msg, file=sys.stderr, flush=True)

        if cache is not None:
            if data is not None:
                raise ConfigError("--cache replaces --data: give one of them (the cache "
                                  "records the data it was built from)")
            from predictors.common.cache import FeatureCache

            scenes = FeatureCache(cache, limit=max_scenes)
            cache_feature_config(predictor)  # refuses trainers without feature caches
            if max_scenes is not None and (few := first_cached_scenes_note(
                    scenes.scene_ids, scenes.all_scene_ids, max_scenes)) is not None:
                note(few)
            src = scenes.manifest.get("data")
            data_for_val = None if src in (None, "bundled") else src
            trained_on = (data_for_val, str(scenes.manifest.get("split") or split))
            where = f"cache {cache}"
        else:
            scenes = _load(data, split, max_scenes)
            data_for_val = data
            trained_on = (data, split)
            where = f"{data or 'bundled'}, {split}"
        if not len(scenes):
            raise ConfigError(f"no training scenes in {data or 'the bundled data'} "
                              f"(split {split!r})")
        val = []
        if not no_val:
            explicit = val_data is not None
            if not explicit and val_split == trained_on[1]:
                raise ConfigError(f"--val-split {val_split} is the training split: its "
                                  "figures would not be held out; give another split, "
                                  "--val-data, or --no-val")
            try:
                val = _load(val_data if explicit else data_for_val, val_split, None)
            except DataError as e:
                if explicit or val_split != "val":  # a split asked for by name: a typo
                    raise
                note(f"note: no validation data ({e}); training without validation")
            shared = _shared_files(trained_on, (val_data if explicit else data_for_val,
                                                val_split)) if val else []
            if shared and not explicit:
                # recorded track files, a single case file: --split does not split them, and
                # validating on the training scenes would report figures that are not held out
                note(f"note: --data has no separate {val_split!r} split (recorded track files "
                     f"or a single case file: it reads the training files, e.g. {shared[0]}); "
                     "training without validation (pass --val-data to validate on other "
                     "data)")
                val = []
            elif shared:
                note(f"warning: --val-data shares {len(shared)} file(s) with the training data "
                     f"(e.g. {shared[0]}): its validation figures are not held out")
        n_val = len(val) if max_val_scenes is None else min(len(val), max_val_scenes)
        note(f"training {predictor} on {len(scenes)} scenes ({where}); validation on {n_val}")
        opts = [("--predictor", predictor), ("--data", data), ("--cache", cache),
                ("--split", split), ("--epochs", epochs), ("--out", out),
                ("--resume", resume), ("--init", init), ("--backbone", backbone),
                ("--seed", seed), ("--val-data", val_data),
                ("--val-split", val_split if val_split != "val" else None),
                ("--max-val-scenes", max_val_scenes), ("--batch-size", batch_size),
                ("--threads", threads), ("--max-scenes", max_scenes),
                ("--device", device), ("--precision", precision),
                ("--accumulate", accumulate if accumulate != 1 else None),
                ("--workers", workers or None), ("--model-config", model_config),
                ("--augment-reflect", augment_reflect), ("--augment-dropout", augment_dropout),
                ("--augment-history-noise", augment_history_noise),
                ("--augment-heading-noise", augment_heading_noise),
                ("--augment-map-crop", augment_map_crop),
                ("--augment-speed-trend", augment_speed_trend)]
        command = " ".join(["thomas-env", "train"] + [
            f"{k} {shlex.quote(str(v))}" for k, v in opts if v is not None])
        if augment_rotate is not None:
            command += " --augment-rotate" if augment_rotate else " --no-augment-rotate"
        if no_val:
            command += " --no-val"
        meta = {"command": command, "data": str(data or "bundled"), "split": split}
        if cache is not None:
            meta.update({"cache": str(cache), "data": str(scenes.manifest.get("data")),
                         "split": str(scenes.manifest.get("split"))})
        kwargs = {"val_scenes": val, "epochs": epochs, "out": out, "resume": resume,
                  "seed": seed, "batch_size": batch_size, "threads": threads,
                  "progress": not quiet, "meta": meta}
        if max_val_scenes is not None:
            kwargs["val_max_scenes"] = max_val_scenes
        if overrides:
            kwargs["config_overrides"] = overrides
        if init is not None and _takes(fn, "init"):
            # the trainer then also adopts the checkpoint's model config (not only its weights)
            kwargs["init"] = str(init)
        frozen = _takes(fn, "thomas_checkpoint", via_kwargs=False)
        if backbone is not None:
            if not frozen:
                raise ConfigError(f"--backbone: the trainer of {predictor} trains no frozen "
                                  "THOMAS backbone (heatmap-learned-* do)")
            if not backbone.is_file():
                raise ConfigError(f"--backbone {backbone}: no such checkpoint file")
            kwargs["thomas_checkpoint"] = str(backbone)
        elif frozen and data_for_val not in (None, "", "default", "bundled"):
            note(f"note: {predictor} learns its sampler on the frozen backbone of the shipped "
                 "thomas-v0, trained on the bundled generated scenes; pass --backbone CKPT "
                 "with a THOMAS run on your data")
        kwargs = {k: v for k, v in kwargs.items()
                  if not (k in ("epochs", "batch_size") and v is None)}
        from predictors.common import training as tr

        calls_before = tr.FIT_CALLS[0]
        try:
            with tr.training_runtime(device=str(dev), precision=prec, accumulate=accumulate,
                                     workers=workers,
                                     init=None if init is None else str(init),
                                     augment=augment):
                summary = fn(scenes, **kwargs)
        except TypeError as e:
            if "config_overrides" in str(e):
                raise ConfigError(f"--model-config: the trainer of {predictor} takes no "
                                  "config changes") from None
            raise
        if tr.FIT_CALLS[0] == calls_before and (
                dev.type != "cpu" or prec != "32" or accumulate != 1 or workers
                or init is not None or cache is not None or augment is not None):
            raise ConfigError(f"the trainer of {predictor} does not train with "
                              "predictors.common.training.fit: --device/--precision/"
                              "--accumulate/--workers/--init/--cache/--augment-* do not reach "
                              "it")
        trained_as = summary.get("predictor")
        if isinstance(trained_as, str) and trained_as != predictor:
            # e.g. thomas-marginal-v0: one model serves it and thomas-v0
            note(f"note: {predictor} is trained as {trained_as} (one model serves both): the "
                 f"checkpoint loads as either, and its per-epoch validation figures are "
                 f"{trained_as}'s")
        summary = {**summary, "device": str(dev), "precision": prec,
                   "world_size": _env_int("WORLD_SIZE", 1),
                   "accumulate": accumulate,
                   # the scenes validated on (--max-val-scenes of them), not those loaded
                   "val_scenes": n_val}
        if not main_rank:
            return
        if json_out:
            # strict JSON: a metric that is undefined (NaN, e.g. EgoCollisionRate without an
            # ego) is null, as in evaluate --json
            typer.echo(json.dumps(finite_or_none(summary), default=_jsonable, allow_nan=False))
        else:
            final = summary.get("final", {})
            vals = {k[4:]: v for k, v in final.items() if k.startswith("val_")}
            typer.echo(f"{predictor}: {summary.get('epochs')} epochs in "
                       f"{summary.get('minutes', 0):.1f} min -> {summary.get('checkpoint') or '-'}")
            if vals:
                typer.echo("validation: " + ", ".join(
                    f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                    for k, v in vals.items()))


def _jsonable(o):
    if isinstance(o, Path):
        return str(o)
    try:
        import numpy as np

        if isinstance(o, np.generic):
            return o.item()
    except ImportError:
        pass
    return str(o)
