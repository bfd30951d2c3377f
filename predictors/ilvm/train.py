"""Train ILVM (``thomas-env train --predictor ilvm-v0``) with THOMAS's loop and schedule."""

from __future__ import annotations

from collections.abc import Sequence

from predictors.ablations.training import train_baseline
from predictors.ilvm.config import ILVMConfig
from predictors.ilvm.model import ILVMModel
from predictors.ilvm.predictor import ILVMPredictor
from thomas_env.datatypes import Scene


def train(train_scenes: Sequence[Scene], *, config: ILVMConfig | None = None, **kw) -> dict:
    """Train an ILVM model; keyword arguments as :func:`predictors.ablations.training.train_baseline`
    (``epochs`` 16, ``batch_size`` 16, ``seed`` 0, ``out``, ``resume``, ``val_scenes``, ...)."""
    return train_baseline("ilvm-v0", train_scenes, model_cls=ILVMModel, config_cls=ILVMConfig,
                          config=config or ILVMConfig(),
                          predictor_factory=lambda m: ILVMPredictor(model=m), **kw)
