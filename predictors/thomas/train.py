"""Train THOMAS (``thomas-env train --predictor thomas-v0``).

One model serves both ``thomas-v0`` and ``thomas-marginal-v0``: the heatmap decoder, the
trajectory MLP and the recombination module are trained together (see
:mod:`predictors.thomas.model`). The schedule is :class:`predictors.common.training.TrainConfig`
(Adam, lr 1e-3 halved at 3/16, 6/16, 9/16, 13/16 of the epochs, at most 8 predicted agents per
training scene, random reference agent), validation metrics per epoch with
``thomas-v0``'s joint forecasts.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from predictors.common.checkpoint import read_checkpoint
from predictors.common.features import training_features
from predictors.common.training import TrainConfig, fit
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
    threads: int = 2,
    lr: float = 1e-3,
    max_agents: int = 8,
    config: ThomasConfig | None = None,
    progress: bool = True,
    meta: dict | None = None,
    log=None,
    val_max_scenes: int | None = None,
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
        threads: torch CPU threads.
        lr: initial learning rate.
        max_agents: predicted agents per training scene.
        config: model configuration (default :class:`ThomasConfig`).
        progress: progress bar on stderr.
        meta: provenance stored in the checkpoint.
        log: per-epoch line logger (default stderr).
        val_max_scenes: validate on the first this-many validation scenes only.

    Returns:
        Summary: ``predictor``, ``epochs``, ``minutes``, ``checkpoint``, ``parameters``,
        ``history`` (per-epoch losses and ``val_*`` metrics), ``final`` (last epoch's record).
    """
    t0 = time.perf_counter()
    if resume is not None and config is None:
        ck = read_checkpoint(resume, arch=ARCH, version=VERSION)
        config = ThomasConfig.from_dict(ck["config"])
    cfg = config or ThomasConfig()
    model = build_model(cfg, seed)
    tc = TrainConfig(epochs=epochs, batch_size=batch_size, lr=lr, seed=seed,
                     max_agents=max_agents, threads=threads, val_max_scenes=val_max_scenes)

    def make_features(scene: Scene, rng: np.random.Generator):
        return training_features(scene, cfg.features, rng, max_agents=tc.max_agents)

    result = fit(
        model,
        train_scenes,
        make_features=make_features,
        arch=ARCH,
        version=VERSION,
        model_config=cfg.to_dict(),
        config=tc,
        val_scenes=val_scenes,
        predictor_factory=lambda m: ThomasPredictor(model=m),
        out=out,
        resume=resume,
        meta={**(meta or {}), "predictor": "thomas-v0", "train_scenes": len(train_scenes)},
        progress=progress,
        log=log,
    )
    return {
        "predictor": "thomas-v0",
        "epochs": result.epochs,
        "minutes": (time.perf_counter() - t0) / 60.0,
        "checkpoint": result.checkpoint,
        "parameters": int(sum(p.numel() for p in model.parameters())),
        "train_scenes": len(train_scenes),
        "val_scenes": len(val_scenes or []),
        "history": result.history,
        "final": result.history[-1] if result.history else {},
    }


def strip_checkpoint(src: str | Path, dst: str | Path) -> Path:
    """Copy of checkpoint ``src`` without its optimizer state (the shipped, inference-only
    form; a few MB)."""
    from predictors.common.checkpoint import save_checkpoint

    ck = read_checkpoint(src, arch=ARCH, version=VERSION)
    meta = dict(ck.get("meta", {}))
    ts = ck.get("train_state") or {}
    if "history" in ts:
        meta["history"] = ts["history"]
    return save_checkpoint(dst, arch=ARCH, version=VERSION, config=ck["config"],
                           state_dict=ck["state_dict"], meta=meta)
