"""Trainers of the baselines (``thomas-env train --predictor ID``), on THOMAS's training loop.

Every baseline is trained with the same loop, schedule and defaults as THOMAS
(:func:`predictors.common.training.fit`, :class:`~predictors.common.training.TrainConfig`:
Adam, lr 1e-3 halved at 3/16, 6/16, 9/16 and 13/16 of the run, batches of 16 scenes, at most 8
predicted agents per training scene, a random reference agent, 16 epochs by default), so that
a comparison at equal ``--epochs`` is a comparison at equal data and schedule.

The trainers follow the signature of :mod:`thomas_env.commands.train`; which predictor each
one trains is declared in the predictor registry (the ``trainer`` of each spec in
:data:`thomas_env.predictor.BUILTINS`), so this package never imports the CLI.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch

from predictors.common.checkpoint import read_checkpoint, save_checkpoint
from predictors.common.endpoint import config_to_dict
from predictors.common.features import training_features
from predictors.common.fields import config_from_dict
from predictors.common.training import TrainConfig, fit, training_summary
from thomas_env.datatypes import Scene
from thomas_env.errors import CheckpointError


def train_baseline(
    predictor_id: str,
    train_scenes: Sequence[Scene],
    *,
    model_cls: type,
    config_cls: type,
    config,
    predictor_factory: Callable,
    build: Callable | None = None,
    val_scenes: Sequence[Scene] | None = None,
    epochs: int = 16,
    out: str | Path | None = None,
    resume: str | Path | None = None,
    seed: int = 0,
    batch_size: int = 16,
    threads: int | None = None,
    lr: float = 1e-3,
    max_agents: int = 8,
    progress: bool = True,
    meta: dict | None = None,
    log=None,
    val_max_scenes: int | None = None,
) -> dict:
    """Train one baseline model with the shared loop (see the module docstring).

    Args:
        predictor_id: the plugin id (recorded in the checkpoint's meta).
        train_scenes: scenes of the train split (never the validation split).
        model_cls: the model class (``arch`` and ``version`` class attributes).
        config_cls: its config dataclass.
        config: the config to train (ignored when resuming: the checkpoint's is used).
        predictor_factory: ``model -> predictor`` for the per-epoch validation metrics.
        build: ``config -> model`` (default ``model_cls(config)``), called after seeding.
        val_scenes, epochs, out, resume, seed, batch_size, threads, lr, max_agents, progress,
            meta, log, val_max_scenes: as :func:`predictors.thomas.train.train`.

    Returns:
        Summary: ``predictor``, ``epochs``, ``minutes``, ``checkpoint``, ``parameters``
        (trainable), ``train_scenes``, ``val_scenes``, ``history``, ``final``.
    """
    t0 = time.perf_counter()
    if resume is not None:
        ck = read_checkpoint(resume, arch=model_cls.arch, version=model_cls.version)
        try:
            config = config_from_dict(config_cls, ck.get("config", {}))
        except CheckpointError as e:
            raise CheckpointError(f"{resume}: {e}") from e
    torch.manual_seed(seed)
    model = (build or model_cls)(config)
    tc = TrainConfig(epochs=epochs, batch_size=batch_size, lr=lr, seed=seed,
                     max_agents=max_agents, threads=threads, val_max_scenes=val_max_scenes)
    features = config.features

    def make_features(scene: Scene, rng: np.random.Generator):
        return training_features(scene, features, rng, max_agents=tc.max_agents)

    result = fit(
        model,
        train_scenes,
        make_features=make_features,
        arch=model_cls.arch,
        version=model_cls.version,
        model_config=config_to_dict(config),
        config=tc,
        val_scenes=val_scenes,
        predictor_factory=predictor_factory,
        out=out,
        resume=resume,
        meta={**(meta or {}), "predictor": predictor_id, "train_scenes": len(train_scenes)},
        progress=progress,
        log=log,
    )
    return training_summary(predictor_id, result, model, train_scenes=len(train_scenes),
                            val_scenes=len(val_scenes or []), started=t0)


def strip_checkpoint(src: str | Path, dst: str | Path, *, arch: str, version: int) -> Path:
    """Copy of checkpoint ``src`` without its optimizer state (the shipped, inference-only
    form); the per-epoch history moves into ``meta``."""
    ck = read_checkpoint(src, arch=arch, version=version)
    meta = dict(ck.get("meta", {}))
    ts = ck.get("train_state") or {}
    if "history" in ts:
        meta["history"] = ts["history"]
    return save_checkpoint(dst, arch=arch, version=version, config=ck["config"],
                           state_dict=ck["state_dict"], meta=meta)
