"""Train THOMAS (``thomas-env train --predictor thomas-v0``).

One model serves both ``thomas-v0`` and ``thomas-marginal-v0``: the heatmap decoder, the
trajectory MLP and the recombination module are trained together (see
:mod:`predictors.thomas.model`). The schedule is :class:`predictors.common.training.TrainConfig`
(Adam, lr 1e-3 halved at 3/16, 6/16, 9/16, 13/16 of the epochs, at most 8 predicted agents per
training scene, random reference agent), validation metrics per epoch with
``thomas-v0``'s joint forecasts.

Where and how it runs (:class:`predictors.common.training.Runtime`): ``device`` (``"cpu"`` by
default in Python, ``--device auto`` on the command line), ``precision`` (``"32"`` or
``"bf16-mixed"``), ``accumulate`` (gradient accumulation), ``workers`` (DataLoader processes),
``init`` (fine-tune from a checkpoint's weights); ``train_scenes`` may be a
:class:`~predictors.common.cache.FeatureCache`; under ``torchrun`` it trains with
DistributedDataParallel.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch

from predictors.common.baseline_training import strip_checkpoint as strip_baseline_checkpoint
from predictors.common.baseline_training import train_baseline
from predictors.common.checkpoint import read_checkpoint
from predictors.common.features import FeatureConfig
from predictors.common.training import (
    _same_config,
    apply_overrides,
    init_config,
    training_runtime,
)
from predictors.thomas.config import ThomasConfig
from predictors.thomas.model import ARCH, VERSION, ThomasModel
from predictors.thomas.predictor import ThomasPredictor
from thomas_env.datatypes import Scene


def build_model(config: ThomasConfig | None = None, seed: int = 0) -> ThomasModel:
    """A freshly initialised model (initialisation seeded by ``seed``)."""
    torch.manual_seed(seed)
    return ThomasModel(config or ThomasConfig())


def train(
    train_scenes: Sequence[Scene],
    *,
    val_scenes: Sequence[Scene] | None = None,
    epochs: int = 16,
    out: str | Path | None = None,
    resume: str | Path | None = None,
    seed: int = 0,
    batch_size: int = 16,
    threads: int | None = None,
    lr: float = 1e-3,
    max_agents: int = 8,
    config: ThomasConfig | None = None,
    progress: bool = True,
    meta: dict | None = None,
    log=None,
    val_max_scenes: int | None = None,
    device: str | None = None,
    precision: str | None = None,
    accumulate: int | None = None,
    workers: int | None = None,
    init: str | Path | None = None,
    config_overrides: dict | None = None,
) -> dict:
    """Train a THOMAS model; the trainer behind ``thomas-env train --predictor thomas-v0``.

    Args:
        train_scenes: scenes of the train split.
        val_scenes: scenes for per-epoch validation metrics (never used for fitting).
        epochs: training epochs.
        out: checkpoint written after each epoch (with optimizer state, resumable).
        resume: checkpoint to continue from (its config is used; ``config`` must then be None
            or equal).
        seed: seed of the initialisation, shuffling and sampling.
        batch_size: scenes per step.
        threads: torch CPU threads (None: the machine's default, as ``TrainConfig``'s).
        lr: initial learning rate.
        max_agents: predicted agents per training scene.
        config: model configuration (default :class:`ThomasConfig`).
        progress: progress bar on stderr.
        meta: provenance stored in the checkpoint.
        log: per-epoch line logger (default stderr).
        val_max_scenes: validate on the first this-many validation scenes only.
        device: ``"cpu"``, ``"auto"``, ``"cuda"``, ``"cuda:N"`` (default: the current
            :class:`~predictors.common.training.Runtime`'s, the CPU).
        precision: ``"32"`` or ``"bf16-mixed"``.
        accumulate: micro-batches per optimisation step.
        workers: DataLoader worker processes building the samples.
        init: start from this checkpoint's weights (and, without ``config``, its config)
            with a fresh optimizer and schedule.
        config_overrides: nested dict merged into the config (``{"encoder": {"hidden":
            64}}``, :func:`~predictors.common.training.apply_overrides`).

    Returns:
        Summary: ``predictor``, ``epochs``, ``minutes``, ``checkpoint``, ``parameters``,
        ``history`` (per-epoch losses and ``val_*`` metrics), ``final`` (last epoch's record).
    """
    if init is not None and config is None and resume is None:
        config = init_config(init, arch=ARCH, version=VERSION, from_dict=ThomasConfig.from_dict)
    if config_overrides:
        config = apply_overrides(config or ThomasConfig(), config_overrides)
    if resume is not None and config is not None:
        # the shared loop resumes with the checkpoint's config: a config given here must be it
        ck = read_checkpoint(resume, arch=ARCH, version=VERSION)
        _same_config(ck.get("config", {}), config.to_dict(), str(resume))
    options = {"device": device, "precision": precision, "accumulate": accumulate,
               "workers": workers, "init": None if init is None else str(init)}
    with training_runtime(standard_features=True,
                          **{k: v for k, v in options.items() if v is not None}):
        return train_baseline(
            "thomas-v0", train_scenes, model_cls=ThomasModel, config_cls=ThomasConfig,
            config=config or ThomasConfig(), predictor_factory=lambda m: ThomasPredictor(model=m),
            val_scenes=val_scenes, epochs=epochs, out=out, resume=resume, seed=seed,
            batch_size=batch_size, threads=threads, lr=lr, max_agents=max_agents,
            progress=progress, meta=meta, log=log, val_max_scenes=val_max_scenes)


def feature_config(predictor_id: str = "thomas-v0") -> FeatureConfig:
    """The feature config ``thomas-env preprocess --predictor thomas-v0`` caches (the
    default model's)."""
    return ThomasConfig().features


def strip_checkpoint(src: str | Path, dst: str | Path) -> Path:
    """Copy of checkpoint ``src`` without its optimizer state (the shipped, inference-only
    form; a few MB)."""
    return strip_baseline_checkpoint(src, dst, arch=ARCH, version=VERSION)
