"""Generic, seeded, resumable training loop shared by the torch predictors.

The paper's recipe (THOMAS appendix, "Training details"), scaled to a CPU: Adam, learning
rate 1e-3 halved at fixed points of the schedule (the paper's epochs 3, 6, 9 and 13 of 16,
kept as fractions of the run so a shorter run halves at the same relative points), batches of
scenes, at most 8 predicted agents per training scene (drawn at random), a random reference
agent per scene.

What a model brings (:func:`fit` arguments):

* ``model.loss(batch) -> (loss tensor, {name: float})`` on a collated
  :class:`~predictors.common.features.Batch`;
* ``make_features(scene, rng) -> SceneFeatures`` (e.g.
  :func:`~predictors.common.features.training_features`);
* ``predictor_factory(model) -> predictor`` for the per-epoch validation metrics (computed with
  :mod:`thomas_env.metrics` on the validation scenes).

Reproducibility: the learning rate is a function of the epoch (:meth:`TrainConfig.lr_at`), the
shuffling and every random draw of epoch ``e`` come from
``np.random.default_rng([seed, e])`` and torch is re-seeded with ``seed + e`` at the start of
each epoch, so a run resumed from the checkpoint of epoch ``e`` continues exactly as the
uninterrupted run would (same thread count assumed). A checkpoint is written after every
epoch (model, optimizer, scheduler, epoch, history) and can be passed back as ``resume``.

Augmentation (:class:`~predictors.common.features.Augmentation`, :attr:`TrainConfig.augment`
or :attr:`Runtime.augment`, off by default) is drawn as one seed per sample in the schedule
(:meth:`~predictors.common.features.TrainingSample.draw`) and applied where the sample is
built, so it is reproducible in DataLoader workers, across ranks, from a feature cache and
across a resume. It is a training choice, not part of the model config: resuming without
asking for augmentation keeps the checkpoint's; asking for another one is allowed and noted
(the continuation then differs from an uninterrupted run). Trainers whose ``make_features`` is
not a :class:`~predictors.common.features.TrainingSample` refuse it (``ConfigError``).
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import datetime
import math
import os
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.utils.data
from torch import nn

from predictors.common.cache import FeatureCache
from predictors.common.checkpoint import (
    copy_checkpoint,
    load_into,
    read_checkpoint,
    save_checkpoint,
)
from predictors.common.device import announce, autocast, check_precision, resolve_device
from predictors.common.features import (
    Augmentation,
    FeatureConfig,
    SceneFeatures,
    TrainingSample,
    collate,
)
from predictors.common.fields import config_from_dict
from predictors.common.validation import evaluate_predictor
from thomas_env.datatypes import NUM_MODES, Scene
from thomas_env.errors import CheckpointError, ConfigError, ThomasEnvError
from thomas_env.threads import resolve_threads


@dataclass(frozen=True)
class TrainConfig:
    """Training schedule.

    Attributes:
        epochs: passes over the training scenes.
        batch_size: scenes per optimisation step.
        lr: initial Adam learning rate.
        lr_milestones: fractions of ``epochs`` after which the learning rate is multiplied by
            ``lr_gamma`` (the paper's 3, 6, 9, 13 of 16 epochs).
        lr_gamma: factor at each milestone.
        seed: seed of every random draw.
        max_agents: predicted (loss) agents per training scene [agents].
        grad_clip: max gradient norm (None: no clipping).
        threads: torch CPU threads (None: :func:`thomas_env.threads.default_threads`, the
            command line's default: ``(cores - 1)``, at least 1, at most 8; the resolved
            count is what the config holds and the checkpoint records).
        val_k: modes scored in the per-epoch validation.
        val_max_scenes: validate on at most this many validation scenes, evenly spaced
            through the list (None: all).
        augment: training augmentation (:class:`~predictors.common.features.Augmentation`,
            every option off by default; a dict of its fields is accepted). Only trainers
            whose ``make_features`` is a :class:`~predictors.common.features.TrainingSample`
            (or that set :attr:`Runtime.standard_features`) can apply it.
    """

    epochs: int = 16
    batch_size: int = 16
    lr: float = 1e-3
    lr_milestones: tuple[float, ...] = (3 / 16, 6 / 16, 9 / 16, 13 / 16)
    lr_gamma: float = 0.5
    seed: int = 0
    max_agents: int = 8  # [agents]
    grad_clip: float | None = 5.0
    threads: int | None = None
    val_k: int = NUM_MODES
    val_max_scenes: int | None = None
    augment: Augmentation = Augmentation()

    def __post_init__(self) -> None:
        if self.epochs < 1:
            raise ConfigError(f"epochs must be >= 1, got {self.epochs}")
        if self.batch_size < 1:
            raise ConfigError(f"batch_size must be >= 1, got {self.batch_size}")
        object.__setattr__(self, "threads", resolve_threads(self.threads))
        if isinstance(self.augment, dict):
            object.__setattr__(self, "augment", augmentation_from_dict(self.augment))
        if not isinstance(self.augment, Augmentation):
            raise ConfigError(f"augment must be an Augmentation, got "
                              f"{type(self.augment).__name__}")

    def milestones(self) -> list[int]:
        """Epoch counts after which the learning rate drops (16 epochs: [3, 6, 9, 13])."""
        ms = {int(round(f * self.epochs)) for f in self.lr_milestones}
        return sorted(m for m in ms if 1 <= m < self.epochs)

    def lr_at(self, epoch: int) -> float:
        """Learning rate of (0-based) ``epoch``: ``lr * gamma ** (milestones <= epoch)``.

        A pure function of the epoch, so a resumed run uses the same schedule as an
        uninterrupted one.
        """
        return self.lr * self.lr_gamma ** sum(1 for m in self.milestones() if m <= epoch)


def augmentation_from_dict(d: dict, source: str = "augment") -> Augmentation:
    """An :class:`~predictors.common.features.Augmentation` from its ``asdict`` form (keys left
    out are off).

    Raises:
        ConfigError: a key that is not an option, or a bad value (named with ``source``).
    """
    try:
        return config_from_dict(Augmentation, d)
    except CheckpointError as e:
        raise ConfigError(f"{source}: {e}") from None


def _resume_changes(meta: dict, history: list, config: TrainConfig, parts: int,
                    train_scenes: int, new_meta: dict | None = None) -> list[str]:
    """What a resumed run changes against the checkpoint's run (``meta``): the seed, the
    batch, the number of epochs (where the learning rates of the epochs done differ), the split
    of each step's batch over processes x accumulation (``parts``; the same product gives the
    same run), the number of training scenes, and the training data and split (against
    ``new_meta``), each as ``"X, the run so far had Y"``. Figures the checkpoint does not
    record are not compared."""
    tc = meta.get("train_config") or {}
    out = []
    for key in ("seed", "batch_size"):
        if key in tc and tc[key] != getattr(config, key):
            out.append(f"{key} {getattr(config, key)}, the run so far had {tc[key]}")
    if isinstance(tc.get("epochs"), int) and tc["epochs"] != config.epochs:
        # the learning-rate milestones are fractions of the epochs: a longer (or shorter) run
        # is the uninterrupted one only where the epochs done had the rates it gives them
        old = dataclasses.replace(config, epochs=tc["epochs"])
        done = range(len(history))
        if [old.lr_at(e) for e in done] != [config.lr_at(e) for e in done]:
            out.append(f"{config.epochs} epochs, whose learning-rate schedule differs over the "
                       f"{len(history)} epoch(s) done; the run so far had {tc['epochs']}")
    before = None
    if "world_size" in meta:
        before = int(meta["world_size"]) * int(meta.get("accumulate", 1))
    elif history and "world_size" in history[-1]:
        before = int(history[-1]["world_size"])
    if before is not None and before != parts:
        out.append(f"{parts} part(s) per step (processes x --accumulate), the run so far had "
                   f"{before}")
    if "train_scenes" in meta and int(meta["train_scenes"]) != train_scenes:
        out.append(f"{train_scenes} training scenes, the run so far had "
                   f"{meta['train_scenes']}")
    for key in ("data", "split"):  # as the command line records them
        was, now = meta.get(key), (new_meta or {}).get(key)
        if was is None or now is None or was == now:
            continue
        if key == "data" and Path(str(was)).resolve() == Path(str(now)).resolve():
            continue  # the same folder written another way
        out.append(f"{key} {now}, the run so far had {was}")
    return out


def _config_meta(config: TrainConfig) -> dict:
    """``asdict(config)`` for the checkpoint's meta, without ``augment`` when it is off (so
    that a run without augmentation writes the meta it always wrote)."""
    d = asdict(config)
    if not config.augment.active:
        d.pop("augment")
    return d


def _checkpoint_augmentation(ck: dict, source: str) -> Augmentation:
    """The augmentation a checkpoint was trained with (off when its meta records none)."""
    tc = (ck.get("meta") or {}).get("train_config") or {}
    d = tc.get("augment") if isinstance(tc, dict) else None
    if d is None:
        return Augmentation()
    try:
        return config_from_dict(Augmentation, d)
    except CheckpointError as e:
        raise CheckpointError(f"{source}: meta.train_config.augment: {e}") from None


@dataclass
class TrainResult:
    """What :func:`fit` did.

    Attributes:
        epochs: epochs completed (including resumed ones).
        history: one dict per epoch: mean training losses, learning rate, seconds, and the
            validation metrics (``val_*``) when validation scenes were given.
        checkpoint: path of the last checkpoint written ('' if none).
        seconds: wall-clock time of this call [s].
    """

    epochs: int
    history: list[dict] = field(default_factory=list)
    checkpoint: str = ""
    seconds: float = 0.0


def training_summary(predictor_id: str, result: TrainResult, model: nn.Module, *,
                     train_scenes: int, val_scenes: int, started: float) -> dict:
    """The dict every trainer returns (``thomas-env train --json`` prints it).

    Args:
        predictor_id: the trained plugin id.
        result: what :func:`fit` did.
        model: the trained model (its trainable parameters are counted).
        train_scenes, val_scenes: [scenes] used for training and validation.
        started: ``time.perf_counter()`` when the trainer began.

    Returns:
        ``predictor``, ``epochs``, ``minutes`` [min], ``checkpoint``, ``parameters``
        (trainable), ``train_scenes``, ``val_scenes``, ``history``, ``final`` (the last
        epoch's dict, or ``{}``).
    """
    return {
        "predictor": predictor_id,
        "epochs": result.epochs,
        "minutes": (time.perf_counter() - started) / 60.0,
        "checkpoint": result.checkpoint,
        "parameters": int(sum(p.numel() for p in model.parameters() if p.requires_grad)),
        "train_scenes": train_scenes,
        "val_scenes": val_scenes,
        "history": result.history,
        "final": result.history[-1] if result.history else {},
    }


def _progress(total: int, desc: str, enabled: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, file=sys.stderr, disable=not enabled, leave=False,
                dynamic_ncols=True)


# ---------------------------------------------------------------------------- runtime


@dataclass(frozen=True)
class Runtime:
    """Where and how :func:`fit` runs: not part of the schedule, except ``accumulate``.

    Attributes:
        device: ``"cpu"`` (default), ``"auto"``, ``"cuda"``, ``"cuda:N"``
            (:func:`predictors.common.device.resolve_device`; under ``torchrun`` CUDA is
            ``cuda:LOCAL_RANK``).
        precision: ``"32"`` or ``"bf16-mixed"`` (autocast of the forward pass and loss).
        accumulate: micro-batches per optimisation step (gradient accumulation): the global
            batch is ``batch_size x world size x accumulate`` scenes.
        workers: DataLoader worker processes building the samples (0: in this process).
        init: checkpoint whose weights the model starts from (fine-tuning: fresh optimizer,
            schedule from epoch 1); its architecture must be the model's.
        standard_features: the trainer's ``make_features`` is
            :func:`~predictors.common.features.training_features` of the model config's
            ``features`` with ``config.max_agents``, so :func:`fit` may use the
            :class:`~predictors.common.features.TrainingSample` form (draws up front, samples
            built in DataLoader workers, per-rank shares, feature caches). Set by the
            built-in trainers, whose ``make_features`` is exactly that.
        distributed: ``torch.distributed`` when started by ``torchrun`` (``WORLD_SIZE`` > 1)
            if True (default); False ignores the environment (one process).
        max_steps: stop every epoch after this many optimisation steps (None: the whole
            epoch). For benchmarks and smoke runs (``thomas-env bench train``); the epoch's
            order and draws are those of the full epoch, so a capped run is a prefix of it.
        augment: training augmentation replacing :attr:`TrainConfig.augment` (None: the
            config's). The command line's ``--augment-*`` options set it, so that every
            trainer built on :func:`fit` honours them without an argument of its own.
    """

    device: str = "cpu"
    precision: str = "32"
    accumulate: int = 1
    workers: int = 0
    init: str | None = None
    standard_features: bool = False
    distributed: bool = True
    max_steps: int | None = None
    augment: Augmentation | None = None

    def __post_init__(self) -> None:
        if self.augment is not None and not isinstance(self.augment, Augmentation):
            raise ConfigError(f"augment must be an Augmentation or None, got "
                              f"{type(self.augment).__name__}")
        if self.accumulate < 1:
            raise ConfigError(f"accumulate must be >= 1, got {self.accumulate}")
        if self.workers < 0:
            raise ConfigError(f"workers must be >= 0, got {self.workers}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ConfigError(f"max_steps must be >= 1, got {self.max_steps}")


_RUNTIME: contextvars.ContextVar[Runtime | None] = contextvars.ContextVar(
    "thomas_training_runtime", default=None)


def current_runtime() -> Runtime:
    """The :class:`Runtime` that :func:`fit` uses when given none."""
    return _RUNTIME.get() or Runtime()


@contextlib.contextmanager
def training_runtime(**changes) -> Iterator[Runtime]:
    """Run the enclosed trainers with these :class:`Runtime` fields changed.

    The command line wraps the trainer in it (``--device``, ``--precision``, ``--accumulate``,
    ``--workers``, ``--init``, ``--augment-*``), so that trainers which do not pass a runtime
    to :func:`fit` themselves still honour the options.
    """
    rt = dataclasses.replace(current_runtime(), **changes)
    token = _RUNTIME.set(rt)
    try:
        yield rt
    finally:
        _RUNTIME.reset(token)


def standard_sample(model_config: dict, max_agents: int) -> TrainingSample:
    """The :class:`TrainingSample` of a model config with a ``features`` entry (at the top or
    inside a nested config, e.g. the learned-sampling ablation's ``thomas``)."""
    feats = model_config.get("features")
    if not isinstance(feats, dict):
        feats = next((v["features"] for v in model_config.values()
                      if isinstance(v, dict) and isinstance(v.get("features"), dict)), None)
    if feats is None:
        raise ConfigError("the model config has no 'features' entry: its trainer must give "
                          "fit a TrainingSample as make_features")
    return TrainingSample(FeatureConfig(**feats), max_agents=max_agents)


#: keyword arguments of the built-in trainers that go to the :class:`Runtime`
RUNTIME_OPTIONS = ("device", "precision", "accumulate", "workers", "init")


def runtime_options(kwargs: dict) -> dict:
    """Pop the :data:`RUNTIME_OPTIONS` from a trainer's ``kwargs`` (those given, not None)."""
    popped = {k: kwargs.pop(k, None) for k in RUNTIME_OPTIONS}
    return {k: v for k, v in popped.items() if v is not None}


def init_config(init, *, arch: str, version: int, from_dict: Callable[[dict], object]):
    """The model config of checkpoint ``init`` (fine-tuning starts from its architecture).

    Raises:
        CheckpointError: unreadable, another architecture or version, a bad config field.
    """
    ck = read_checkpoint(init, arch=arch, version=version)
    try:
        return from_dict(ck.get("config", {}))
    except ThomasEnvError as e:
        raise CheckpointError(f"{init}: {e}") from e


def apply_overrides(config, overrides: dict | None):
    """``config`` (a frozen dataclass config) with the nested dict ``overrides`` merged in
    (``{"encoder": {"hidden": 64}}``), every field checked.

    Raises:
        ConfigError: an unknown key or a bad value, named by its path.
    """
    if not overrides:
        return config
    if not isinstance(overrides, dict):
        raise ConfigError(f"model config overrides must be a JSON object, got "
                          f"{type(overrides).__name__}")

    def merge(base: dict, new: dict) -> dict:
        out = dict(base)
        for k, v in new.items():
            out[k] = merge(base[k], v) if isinstance(v, dict) and isinstance(base.get(k),
                                                                              dict) else v
        return out

    from predictors.common.fields import config_from_dict

    try:
        return config_from_dict(type(config), merge(dataclasses.asdict(config), overrides))
    except CheckpointError as e:
        raise ConfigError(f"model config: {e}") from None


# ---------------------------------------------------------------------------- distributed


@dataclass
class _Dist:
    """This process's place in a ``torch.distributed`` run (world 1: not distributed)."""

    world: int = 1
    rank: int = 0
    local_rank: int = 0
    owned: bool = False  # the process group was created here (and is destroyed here)

    @property
    def main(self) -> bool:
        return self.rank == 0

    @classmethod
    def from_env(cls, enabled: bool) -> _Dist:
        world = int(os.environ.get("WORLD_SIZE", "1") or 1)
        if not enabled or world <= 1:
            return cls()
        for key in ("RANK", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
            if key not in os.environ:
                raise ConfigError(f"WORLD_SIZE={world} but {key} is not set: start "
                                  "distributed training with torchrun")
        return cls(world=world, rank=int(os.environ["RANK"]),
                   local_rank=int(os.environ["LOCAL_RANK"]))

    def start(self, device: torch.device) -> None:
        import torch.distributed as dist

        if self.world <= 1:
            return
        if not dist.is_available():
            raise ConfigError("this torch has no torch.distributed")
        if dist.is_initialized():
            if dist.get_world_size() != self.world:
                raise ConfigError(f"a process group of {dist.get_world_size()} is running, "
                                  f"WORLD_SIZE is {self.world}")
            return
        backend = "nccl" if device.type == "cuda" else "gloo"
        if device.type == "cuda":
            torch.cuda.set_device(device)
        dist.init_process_group(backend, timeout=datetime.timedelta(hours=2))
        self.owned = True
        from thomas_env.process import PROCESS_GROUP, note_started

        note_started(PROCESS_GROUP)  # the CLI then exits without teardown (cli.entry)

    def barrier(self) -> None:
        if self.world > 1:
            import torch.distributed as dist

            dist.barrier()

    def gather(self, obj) -> list:
        """Every rank's ``obj`` (rank order) on every rank."""
        if self.world <= 1:
            return [obj]
        import torch.distributed as dist

        out: list = [None] * self.world
        dist.all_gather_object(out, obj)
        return out

    def stop(self) -> None:
        if self.owned:
            import torch.distributed as dist

            dist.destroy_process_group()
            self.owned = False


class _LossModule(nn.Module):
    """``forward(batch) = model.loss(batch)``: what DistributedDataParallel wraps (it
    all-reduces the gradients of what ``forward`` computed).

    Every trainable parameter takes part in every step: a micro-batch without loss agents
    reaches the encoder only, and DDP (without ``find_unused_parameters``, which costs a graph
    traversal per step) needs the same parameters used on every rank. Zero times one element
    of each adds nothing to the loss nor to any gradient.
    """

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model
        self._params = [p for p in model.parameters() if p.requires_grad]

    def forward(self, batch):
        loss, logs = self.model.loss(batch)
        if self._params:
            touch = torch.stack([p.reshape(-1)[0] for p in self._params]).sum() * 0.0
            loss = loss + touch.to(loss.dtype)
        return loss, logs


# ---------------------------------------------------------------------------- sampling


def _chunks(items: list, per: int, parts: int) -> list[list]:
    """One step's items split into ``parts`` micro-batches: ``per`` each for a full step, as
    even as possible (sizes differ by at most one) for the last, shorter one."""
    if parts == 1:
        return [items]
    if len(items) == per * parts:
        return [items[c * per:(c + 1) * per] for c in range(parts)]
    bounds = np.linspace(0, len(items), parts + 1).round().astype(int)
    sizes = np.diff(bounds)
    out, at = [], 0
    for n in sorted(sizes, reverse=True):  # larger micro-batches first, as array_split
        out.append(items[at:at + n])
        at += n
    return out


class DistributedBatchSampler(torch.utils.data.Sampler):
    """The micro-batches of one rank for one epoch, the schedule of :func:`fit`.

    Epoch ``e``: the order is ``np.random.default_rng([seed, e]).permutation(n)`` and, with a
    :class:`~predictors.common.features.TrainingSample`, every scene's random choices
    (reference agent, loss agents) are drawn from the same generator in that order, as the
    single-process loop always did. Consecutive runs of ``batch_size x world x accumulate``
    scenes of the order form the optimisation steps; each step is cut into ``world x
    accumulate`` micro-batches of ``batch_size``, micro-batch ``r x accumulate + k`` going to
    rank ``r`` as its ``k``-th. The last, shorter step is cut as evenly as possible (a step
    with fewer scenes than micro-batches is padded with the first scenes of the epoch, as
    :class:`torch.utils.data.DistributedSampler` pads). So the run does not depend on how the
    global batch is split between ranks and accumulation steps: ``world=2`` equals
    ``accumulate=2`` in one process (gradients averaged over the micro-batches).

    Not :class:`torch.utils.data.DistributedSampler` itself: its order (a torch permutation
    interleaved across ranks) would make a one-process run differ from the schedule every
    shipped checkpoint was trained with. Like it, call :meth:`set_epoch` before each epoch.

    With augmentation on, each scene's augmentation seed is drawn right after its loss agents
    (:meth:`~predictors.common.features.TrainingSample.draw`); with it off nothing more is
    drawn, so the stream is the one every shipped checkpoint was trained with.

    Yields lists of ``(scene index, reference agent or None, loss agent indices or None,
    augmentation seed or None)``.
    """

    def __init__(self, n: int, *, batch_size: int, seed: int, world: int = 1, rank: int = 0,
                 accumulate: int = 1, sample: TrainingSample | None = None,
                 candidates: Callable[[int], tuple[np.ndarray, np.ndarray]] | None = None
                 ) -> None:
        self.n = int(n)
        self.batch_size = int(batch_size)
        self.seed = int(seed)
        self.world = int(world)
        self.rank = int(rank)
        self.accumulate = int(accumulate)
        self.sample = sample
        self.candidates = candidates
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    @property
    def parts(self) -> int:
        return self.world * self.accumulate

    @property
    def steps(self) -> int:
        return math.ceil(self.n / (self.batch_size * self.parts))

    def plan(self, rng: np.random.Generator | None = None) -> list[list[list]]:
        """Every step's micro-batches (all ranks); consumes ``rng`` (default: the epoch's)."""
        rng = rng if rng is not None else np.random.default_rng([self.seed, self.epoch])
        order = rng.permutation(self.n)
        if self.sample is not None:
            items = []
            for i in order:
                ref, loss, aug = self.sample.draw(*self.candidates(int(i)), rng)
                items.append((int(i), ref, loss, aug))
        else:
            items = [(int(i), None, None, None) for i in order]
        g = self.batch_size * self.parts
        steps = []
        for s in range(self.steps):
            step = items[s * g:(s + 1) * g]
            if len(step) < self.parts:
                step = step + [items[j % len(items)] for j in range(self.parts - len(step))]
            steps.append(_chunks(step, self.batch_size, self.parts))
        return steps

    def own(self, step: list[list]) -> list[list]:
        """This rank's micro-batches of a step."""
        k = self.accumulate
        return step[self.rank * k:(self.rank + 1) * k]

    def __iter__(self):
        for step in self.plan():
            yield from self.own(step)

    def __len__(self) -> int:
        return self.steps * self.accumulate


class _Samples(torch.utils.data.Dataset):
    """Training samples of in-memory scenes or of a feature cache, for a DataLoader."""

    def __init__(self, source, sample: TrainingSample) -> None:
        self.source = source
        self.sample = sample

    def __len__(self) -> int:
        return len(self.source)

    def __getitem__(self, item):
        i, ref, loss, aug = item
        if isinstance(self.source, FeatureCache):
            prep = self.source.window(i)
        else:
            prep = self.sample.window(self.source[i])
        return self.sample.build(prep, ref, loss, aug)


def _check_standard(make_features, sample: TrainingSample, scene: Scene) -> None:
    """The trainer said its ``make_features`` is the standard sample: check it on a scene."""
    a = make_features(scene, np.random.default_rng(0))
    b = sample(scene, np.random.default_rng(0))
    same = all(np.array_equal(getattr(a, f), getattr(b, f))
               for f in ("hist", "pose", "lane_nbr", "fut", "loss_mask"))
    if not same:
        raise ConfigError("the trainer's make_features is not training_features of its model "
                          "config (Runtime.standard_features is wrong for this trainer)")


# ---------------------------------------------------------------------------- fit

#: calls of :func:`fit` in this process (the command line checks its options reached one)
FIT_CALLS = [0]



def fit(
    model: nn.Module,
    train_scenes: Sequence[Scene] | FeatureCache,
    *,
    make_features: Callable[[Scene, np.random.Generator], SceneFeatures],
    arch: str,
    version: int,
    model_config: dict,
    config: TrainConfig = TrainConfig(),
    val_scenes: Sequence[Scene] | None = None,
    predictor_factory: Callable[[nn.Module], object] | None = None,
    out: str | Path | None = None,
    resume: str | Path | None = None,
    meta: dict | None = None,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
    runtime: Runtime | None = None,
) -> TrainResult:
    """Train ``model`` on ``train_scenes`` (see the module docstring).

    Args:
        model: module with ``loss(batch)``.
        train_scenes: training scenes (only the train split; never the validation one), or a
            :class:`~predictors.common.cache.FeatureCache` of them.
        make_features: training sample of a scene from the epoch's rng; a
            :class:`~predictors.common.features.TrainingSample` lets the samples be built in
            DataLoader workers, per rank, or read from a feature cache.
        arch, version, model_config: written into checkpoints and checked on ``resume``.
        config: schedule.
        val_scenes: scenes for the per-epoch validation metrics (optional).
        predictor_factory: ``model -> predictor`` used for validation.
        out: checkpoint path written after every epoch (None: no checkpoint); ``{epoch}`` in
            it keeps one file per epoch.
        resume: checkpoint to continue from (its model config must equal ``model_config``).
        meta: provenance stored in the checkpoint (command line, data, ...).
        progress: show a progress bar on stderr.
        log: one-line-per-epoch logger (default: print to stderr).
        runtime: device, precision, accumulation, workers, ``init``
            (default: :func:`current_runtime`).

    Returns:
        :class:`TrainResult` (on every rank of a distributed run; only rank 0 validates,
        logs and writes checkpoints).

    Raises:
        ConfigError: no scenes, bad runtime settings (CUDA where there is none, ...), a cache
            or augmentation with a trainer that builds its own samples, ``resume`` with
            ``init``.
        CheckpointError: ``resume`` / ``init`` of another architecture or whose parameters do
            not match; ``resume`` of an inference-only checkpoint.
        DataError: a stale or unreadable feature cache.
    """
    t_start = time.perf_counter()
    FIT_CALLS[0] += 1
    rt = runtime or current_runtime()
    dist_ = _Dist.from_env(rt.distributed)
    dev = resolve_device(rt.device)
    if dist_.world > 1 and dev.type == "cuda" and rt.device not in ("auto", "cuda") and \
            dist_.local_rank != dev.index:
        raise ConfigError(f"device {rt.device!r} under torchrun: pass --device cuda (or auto), "
                          "each rank then takes cuda:LOCAL_RANK")
    precision = check_precision(rt.precision, dev)
    quiet_log = log or (lambda s: print(s, file=sys.stderr, flush=True))

    def log_(msg: str) -> None:
        if dist_.main:
            quiet_log(msg)

    progress = progress and dist_.main
    torch.set_num_threads(config.threads)
    if rt.init is not None and resume is not None:
        raise ConfigError("--init starts a new run from a checkpoint's weights, --resume "
                          "continues one: give one of them")
    cached = isinstance(train_scenes, FeatureCache)
    scenes = train_scenes if cached else list(train_scenes)
    if not len(scenes):
        raise ConfigError("no training scenes")
    sample = make_features if isinstance(make_features, TrainingSample) else None
    if sample is None and rt.standard_features:
        sample = standard_sample(model_config, config.max_agents)
        if not cached:
            _check_standard(make_features, sample, scenes[0])
    augment, explicit = _requested_augmentation(config, rt, make_features)
    if augment.active and sample is None:
        raise _augment_refused((meta or {}).get("predictor") or arch, augment)
    if cached:
        if sample is None:
            raise ConfigError("--cache: this trainer builds its own training samples (its "
                              "make_features is not a TrainingSample); train it from scenes")
        train_scenes.check(sample.cfg)
    dist_.start(dev)
    try:
        return _fit(model, scenes, sample, make_features, dist_, dev, precision, rt,
                    augment=augment, explicit_augment=explicit,
                    arch=arch, version=version, model_config=model_config, config=config,
                    val_scenes=val_scenes, predictor_factory=predictor_factory, out=out,
                    resume=resume, meta=meta, progress=progress, log=log_, t_start=t_start)
    finally:
        dist_.stop()


def _requested_augmentation(config: TrainConfig, rt: Runtime, make_features
                            ) -> tuple[Augmentation, bool]:
    """The augmentation this call asks for and whether it asks at all (else a resumed run
    keeps its checkpoint's): :attr:`Runtime.augment` when set (the command line), else
    :attr:`TrainConfig.augment` when on, else that of a ``make_features``
    :class:`~predictors.common.features.TrainingSample`."""
    if rt.augment is not None:
        return rt.augment, True
    if config.augment.active:
        return config.augment, True
    if isinstance(make_features, TrainingSample) and make_features.augment.active:
        return make_features.augment, True
    return Augmentation(), False


def _augment_refused(who: str, augment: Augmentation) -> ConfigError:
    return ConfigError(f"{who}: its trainer builds its own training samples (its "
                       "make_features is not a TrainingSample), so it cannot apply training "
                       f"augmentation ({augment.describe()}); train it without --augment-*")


def _fit(model, scenes, sample, make_features, dist_: _Dist, dev: torch.device,
         precision: str, rt: Runtime, *, augment: Augmentation, explicit_augment: bool, arch,
         version, model_config, config, val_scenes, predictor_factory, out, resume, meta,
         progress, log, t_start) -> TrainResult:
    if dist_.main:
        where = f" x {dist_.world} processes (torch.distributed)" if dist_.world > 1 else ""
        announce(dev, precision, f"training{where}")
    model.to(dev)
    opt = torch.optim.Adam(model.parameters(), lr=config.lr)
    history: list[dict] = []
    start = 0
    resumed_meta: dict = {}
    if resume is not None:
        ck = read_checkpoint(resume, arch=arch, version=version)
        _same_config(ck.get("config", {}), model_config, str(resume))
        load_into(model, ck["state_dict"], source=str(resume))
        ts = ck.get("train_state")
        if not ts:
            raise CheckpointError(f"{resume}: no 'train_state' (a shipped inference-only "
                                  "checkpoint cannot be resumed; start from its weights with "
                                  "--init)")
        opt.load_state_dict(ts["optimizer"])
        start = int(ts["epoch"])
        history = list(ts.get("history", []))
        log(f"resumed from {resume} after epoch {start}")
        resumed_meta = ck.get("meta") or {}
        before = _checkpoint_augmentation(ck, str(resume))
        if not explicit_augment:
            augment = before  # a resumed run keeps its augmentation unless told otherwise
        elif augment != before:
            log(f"note: resumed with augmentation {augment.describe()}, the run so far had "
                f"{before.describe()}: the continuation differs from an uninterrupted run")
    elif rt.init is not None:
        ck = read_checkpoint(rt.init, arch=arch, version=version)
        load_into(model, ck["state_dict"], source=str(rt.init))
        log(f"initialised from the weights of {rt.init} (fresh optimizer and schedule)")
    if augment.active and sample is None:
        raise _augment_refused((meta or {}).get("predictor") or arch, augment)
    if sample is not None and sample.augment != augment:
        sample = dataclasses.replace(sample, augment=augment)
    if config.augment != augment:
        config = dataclasses.replace(config, augment=augment)  # what the checkpoints record
    if augment.active:
        log(f"augmentation: {augment.describe()}")
    val = list(val_scenes or [])
    if config.val_max_scenes is not None and len(val) > config.val_max_scenes:
        # an evenly spaced subset: files are often grouped by scenario
        step = len(val) / config.val_max_scenes
        val = [val[int(i * step)] for i in range(config.val_max_scenes)]
    k_acc = rt.accumulate
    parts = dist_.world * k_acc
    cached = isinstance(scenes, FeatureCache)
    if sample is not None:
        cands = scenes.candidates if cached else _candidates_of(scenes, sample)
    else:
        cands = None
    sampler = DistributedBatchSampler(len(scenes), batch_size=config.batch_size,
                                      seed=config.seed, world=dist_.world, rank=dist_.rank,
                                      accumulate=k_acc, sample=sample, candidates=cands)
    loader = None
    if sample is None and rt.workers:
        # the trainer builds its own batches in this process: the workers would be ignored
        raise ConfigError(f"--workers {rt.workers}: the trainer of "
                          f"{(meta or {}).get('predictor') or arch} builds its batches itself, "
                          "without DataLoader workers; leave --workers out")
    if sample is not None:
        loader = torch.utils.data.DataLoader(
            _Samples(scenes, sample), batch_sampler=sampler, collate_fn=collate,
            num_workers=rt.workers, pin_memory=dev.type == "cuda",
            persistent_workers=rt.workers > 0,
            # its own generator: a DataLoader iterator draws its workers' base seed, which
            # from the global one would shift the model's torch draws (ILVM's noise)
            generator=torch.Generator().manual_seed(config.seed))
    net: nn.Module = model
    if dist_.world > 1:
        from torch.nn.parallel import DistributedDataParallel

        net = DistributedDataParallel(_LossModule(model),
                                      device_ids=[dev.index] if dev.type == "cuda" else None)

    def forward(batch):
        with autocast(dev, precision):
            return net(batch) if net is not model else model.loss(batch)

    run_meta = {"device": str(dev), "precision": precision, "world_size": dist_.world,
                "accumulate": k_acc, "global_batch": config.batch_size * parts,
                "train_scenes": len(scenes)}
    if rt.init is not None:
        run_meta["init"] = str(rt.init)
    if start and start < config.epochs:
        for what in _resume_changes(resumed_meta, history, config, parts, len(scenes), meta):
            log(f"note: resumed with {what}: the continuation differs from an "
                "uninterrupted run")
    ckpt_path = ""
    batches = None
    if resume is not None and start >= config.epochs:
        log(f"note: {resume} has trained {start} epoch(s), and this run asks for "
            f"{config.epochs}: nothing to train" + (
                f"; its weights go to {out} as they are" if out is not None else ""))
        if out is not None:
            path = str(out).format(epoch=start) if "{epoch" in str(out) else out
            if dist_.main:
                copy_checkpoint(resume, path)
            ckpt_path = str(path)
    for epoch in range(start, config.epochs):
        t0 = time.perf_counter()
        rng = np.random.default_rng([config.seed, epoch])
        torch.manual_seed(config.seed + epoch)
        lr = config.lr_at(epoch)
        for group in opt.param_groups:
            group["lr"] = lr
        model.train()
        sampler.set_epoch(epoch)
        sums: dict[str, float] = {}
        count = 0
        waited = 0.0
        n_steps = sampler.steps if rt.max_steps is None else min(sampler.steps, rt.max_steps)
        bar = _progress(n_steps, f"epoch {epoch + 1}/{config.epochs}", progress)
        if loader is not None:
            batches = iter(loader)
            steps = None
        else:
            steps = sampler.plan(rng)
        for s in range(n_steps):
            opt.zero_grad(set_to_none=True)
            stepped = False
            if steps is not None:  # the trainer's own make_features, in schedule order
                tw = time.perf_counter()
                micro = []
                for c, chunk in enumerate(steps[s]):
                    feats = [make_features(scenes[i], rng) for i, *_ in chunk]
                    if c // k_acc == dist_.rank:
                        micro.append(collate(feats))
                waited += time.perf_counter() - tw
            for k in range(k_acc):
                if steps is None:
                    tw = time.perf_counter()
                    try:
                        batch = next(batches)
                    except ThomasEnvError as e:  # raised in a DataLoader worker
                        raise _unwrapped(e) from None
                    waited += time.perf_counter() - tw
                else:
                    batch = micro[k]
                batch = batch.to(dev, non_blocking=True)
                if parts > 1:  # each micro-batch's torch draws independent of the split
                    torch.manual_seed(int(np.random.SeedSequence(
                        [config.seed, epoch, s, dist_.rank * k_acc + k]).generate_state(1)[0]))
                sync = net.no_sync() if (net is not model and k < k_acc - 1) else \
                    contextlib.nullcontext()
                with sync:
                    loss, logs = forward(batch)
                    if loss.requires_grad:
                        (loss / k_acc if k_acc > 1 else loss).backward()
                        stepped = True
                    elif dist_.world > 1:
                        raise ConfigError("the model's loss has no gradient: nothing to "
                                          "all-reduce")
                for key, v in logs.items():
                    sums[key] = sums.get(key, 0.0) + float(v)
                count += 1
            if stepped:
                if config.grad_clip is not None:
                    nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
                opt.step()
            bar.update(1)
            bar.set_postfix({k: f"{v / count:.3f}" for k, v in sums.items()})
        bar.close()
        if dist_.world > 1:  # the epoch's means over every rank's micro-batches
            gathered = dist_.gather((sums, count, waited))
            sums, count = {}, 0
            for part_sums, part_count, _ in gathered:
                for key, v in part_sums.items():
                    sums[key] = sums.get(key, 0.0) + v
                count += part_count
            waited = max(w for _, _, w in gathered)
        seconds = time.perf_counter() - t0
        rec = {"epoch": epoch + 1, "lr": lr, **{k: v / max(count, 1) for k, v in sums.items()},
               "train_seconds": seconds}
        if sample is not None or dist_.world > 1 or parts > 1:
            rec.update({"data_seconds": waited, "world_size": dist_.world})
        if dist_.main and val and predictor_factory is not None:
            model.eval()
            tv = time.perf_counter()
            metrics = evaluate_predictor(predictor_factory(model), val, k=config.val_k)
            rec.update({f"val_{k}": v for k, v in metrics.items()})
            rec["val_seconds"] = time.perf_counter() - tv
            model.train()
        history.append(rec)
        log(_format_epoch(rec))
        if out is not None:
            path = str(out).format(epoch=epoch + 1) if "{epoch" in str(out) else out
            if dist_.main:
                save_checkpoint(
                    path, arch=arch, version=version, config=model_config,
                    state_dict=model.state_dict(),
                    meta={**(meta or {}), "epochs": epoch + 1, "train_config": _config_meta(config),
                          **run_meta},
                    train_state={"epoch": epoch + 1, "optimizer": _cpu(opt.state_dict()),
                                 "history": history},
                )
            ckpt_path = str(path)
        dist_.barrier()  # the other ranks wait for rank 0's validation and checkpoint
    batches = loader = None  # noqa: F841 -- stops persistent DataLoader workers
    model.eval()
    return TrainResult(epochs=len(history), history=history, checkpoint=ckpt_path,
                       seconds=time.perf_counter() - t_start)


def _unwrapped(e: Exception) -> Exception:
    """An error of this package raised in a DataLoader worker, as its own one line: torch
    re-raises it with the worker's whole traceback as the message ("Caught DataError in
    DataLoader worker process 0. Original Traceback ...")."""
    text = str(e)
    if "DataLoader worker process" not in text:
        return e
    last = text.strip().splitlines()[-1]
    head = f"{type(e).__module__}.{type(e).__name__}: "
    try:
        return type(e)(last[len(head):] if last.startswith(head) else last)
    except TypeError:  # an error type with other arguments: as torch raised it
        return e


def _candidates_of(scenes: Sequence[Scene], sample: TrainingSample):
    """Scene index -> draw candidates, computed once (two columns of each validity mask)."""
    table = [sample.candidates(s) for s in scenes]
    return table.__getitem__


def _cpu(obj):
    """``obj`` (an optimizer state dict) with every tensor on the CPU."""
    if isinstance(obj, torch.Tensor):
        return obj.detach().cpu() if obj.device.type != "cpu" else obj
    if isinstance(obj, dict):
        return {k: _cpu(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return type(obj)(_cpu(v) for v in obj)
    return obj


def _format_epoch(rec: dict) -> str:
    keys = [k for k in rec if k not in ("epoch",)]
    parts = [f"epoch {rec['epoch']}"]
    for k in keys:
        v = rec[k]
        parts.append(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}")
    return " ".join(parts)


#: model-config fields added after checkpoints without them were written, with the value such a
#: checkpoint loads with (its dataclass default): a resumed checkpoint that lacks one is the
#: same config as a model that has this value there (matched on the last dotted components)
LEGACY_DEFAULTS = {"decoder.grid_origin": "corner"}


def _legacy_default(name: str, value) -> bool:
    return any((name == k or name.endswith("." + k)) and value == v
               for k, v in LEGACY_DEFAULTS.items())


def _same_config(got: dict, want: dict, source: str, prefix: str = "") -> None:
    """Raise CheckpointError naming the first config key that differs (a key of
    :data:`LEGACY_DEFAULTS` missing from the checkpoint counts as its legacy value)."""
    for key in sorted(set(got) | set(want)):
        name = f"{prefix}{key}"
        if key not in got:
            if _legacy_default(name, want[key]):
                continue
            raise CheckpointError(f"{source}: config key {name!r} missing from the checkpoint")
        if key not in want:
            raise CheckpointError(f"{source}: unexpected config key {name!r} in the checkpoint")
        a, b = got[key], want[key]
        if isinstance(a, dict) and isinstance(b, dict):
            _same_config(a, b, source, prefix=f"{name}.")
            continue
        if isinstance(a, list | tuple) and isinstance(b, list | tuple):
            a, b = list(a), list(b)
        if a != b:
            raise CheckpointError(
                f"{source}: config {name!r} is {got[key]!r} in the checkpoint, "
                f"{want[key]!r} in the model being trained"
            )
