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

Reproducibility: the learning rate is a function of the epoch (:meth:`TrainConfig.lr_at`), the shuffling and every random draw of epoch ``e`` come from
``np.random.default_rng([seed, e])`` and torch is re-seeded with ``seed + e`` at the start of
each epoch, so a run resumed from the checkpoint of epoch ``e`` continues exactly as the
uninterrupted run would (same thread count assumed). A checkpoint is written after every
epoch (model, optimizer, scheduler, epoch, history) and can be passed back as ``resume``.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from predictors.common.checkpoint import load_into, read_checkpoint, save_checkpoint
from predictors.common.features import SceneFeatures, collate
from predictors.common.validation import evaluate_predictor
from thomas_env.datatypes import Scene
from thomas_env.errors import CheckpointError, ConfigError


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
        threads: torch CPU threads.
        val_k: modes scored in the per-epoch validation.
        val_max_scenes: validate on at most this many validation scenes, evenly spaced
            through the list (None: all).
    """

    epochs: int = 16
    batch_size: int = 16
    lr: float = 1e-3
    lr_milestones: tuple[float, ...] = (3 / 16, 6 / 16, 9 / 16, 13 / 16)
    lr_gamma: float = 0.5
    seed: int = 0
    max_agents: int = 8  # [agents]
    grad_clip: float | None = 5.0
    threads: int = 2
    val_k: int = 6
    val_max_scenes: int | None = None

    def __post_init__(self) -> None:
        if self.epochs < 1:
            raise ConfigError(f"epochs must be >= 1, got {self.epochs}")
        if self.batch_size < 1:
            raise ConfigError(f"batch_size must be >= 1, got {self.batch_size}")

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


def _progress(total: int, desc: str, enabled: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, file=sys.stderr, disable=not enabled, leave=False,
                dynamic_ncols=True)


def fit(
    model: nn.Module,
    train_scenes: Sequence[Scene],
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
) -> TrainResult:
    """Train ``model`` on ``train_scenes`` (see the module docstring).

    Args:
        model: module with ``loss(batch)``.
        train_scenes: training scenes (only the train split; never the validation one).
        make_features: training sample of a scene from the epoch's rng.
        arch, version, model_config: written into checkpoints and checked on ``resume``.
        config: schedule.
        val_scenes: scenes for the per-epoch validation metrics (optional).
        predictor_factory: ``model -> predictor`` used for validation.
        out: checkpoint path written after every epoch (None: no checkpoint).
        resume: checkpoint to continue from (its model config must equal ``model_config``).
        meta: provenance stored in the checkpoint (command line, data, ...).
        progress: show a progress bar on stderr.
        log: one-line-per-epoch logger (default: print to stderr).

    Returns:
        :class:`TrainResult`.
    """
    t_start = time.perf_counter()
    log = log or (lambda s: print(s, file=sys.stderr, flush=True))
    torch.set_num_threads(max(1, int(config.threads)))
    scenes = list(train_scenes)
    if not scenes:
        raise ConfigError("no training scenes")
    opt = torch.optim.Adam(model.parameters(), lr=config.lr)
    history: list[dict] = []
    start = 0
    if resume is not None:
        ck = read_checkpoint(resume, arch=arch, version=version)
        _same_config(ck.get("config", {}), model_config, str(resume))
        load_into(model, ck["state_dict"], source=str(resume))
        ts = ck.get("train_state")
        if not ts:
            raise CheckpointError(f"{resume}: no 'train_state' (a shipped inference-only "
                                  "checkpoint cannot be resumed)")
        opt.load_state_dict(ts["optimizer"])
        start = int(ts["epoch"])
        history = list(ts.get("history", []))
        log(f"resumed from {resume} after epoch {start}")
    val = list(val_scenes or [])
    if config.val_max_scenes is not None and len(val) > config.val_max_scenes:
        # an evenly spaced subset: files are often grouped by scenario
        step = len(val) / config.val_max_scenes
        val = [val[int(i * step)] for i in range(config.val_max_scenes)]
    ckpt_path = ""
    n_batches = math.ceil(len(scenes) / config.batch_size)
    for epoch in range(start, config.epochs):
        t0 = time.perf_counter()
        rng = np.random.default_rng([config.seed, epoch])
        torch.manual_seed(config.seed + epoch)
        lr = config.lr_at(epoch)
        for group in opt.param_groups:
            group["lr"] = lr
        model.train()
        order = rng.permutation(len(scenes))
        sums: dict[str, float] = {}
        count = 0
        bar = _progress(n_batches, f"epoch {epoch + 1}/{config.epochs}", progress)
        for b in range(n_batches):
            idx = order[b * config.batch_size:(b + 1) * config.batch_size]
            feats = [make_features(scenes[i], rng) for i in idx]
            batch = collate(feats)
            loss, logs = model.loss(batch)
            opt.zero_grad(set_to_none=True)
            if loss.requires_grad:
                loss.backward()
                if config.grad_clip is not None:
                    nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
                opt.step()
            for key, v in logs.items():
                sums[key] = sums.get(key, 0.0) + float(v)
            count += 1
            bar.update(1)
            bar.set_postfix({k: f"{v / count:.3f}" for k, v in sums.items()})
        bar.close()
        rec = {"epoch": epoch + 1, "lr": lr, **{k: v / max(count, 1) for k, v in sums.items()},
               "train_seconds": time.perf_counter() - t0}
        if val and predictor_factory is not None:
            model.eval()
            tv = time.perf_counter()
            metrics = evaluate_predictor(predictor_factory(model), val, k=config.val_k)
            rec.update({f"val_{k}": v for k, v in metrics.items()})
            rec["val_seconds"] = time.perf_counter() - tv
            model.train()
        history.append(rec)
        log(_format_epoch(rec))
        if out is not None:
            ckpt_path = str(save_checkpoint(
                out, arch=arch, version=version, config=model_config,
                state_dict=model.state_dict(),
                meta={**(meta or {}), "epochs": epoch + 1, "train_config": asdict(config)},
                train_state={"epoch": epoch + 1, "optimizer": opt.state_dict(),
                             "history": history},
            ))
    model.eval()
    return TrainResult(epochs=len(history), history=history, checkpoint=ckpt_path,
                       seconds=time.perf_counter() - t_start)


def _format_epoch(rec: dict) -> str:
    keys = [k for k in rec if k not in ("epoch",)]
    parts = [f"epoch {rec['epoch']}"]
    for k in keys:
        v = rec[k]
        parts.append(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}")
    return " ".join(parts)


def _same_config(got: dict, want: dict, source: str, prefix: str = "") -> None:
    """Raise CheckpointError naming the first config key that differs."""
    for key in sorted(set(got) | set(want)):
        name = f"{prefix}{key}"
        if key not in got:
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
