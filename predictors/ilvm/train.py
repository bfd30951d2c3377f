"""Train ILVM (``thomas-env train --predictor ilvm-v0``) with THOMAS's loop and schedule."""

from __future__ import annotations

from collections.abc import Sequence

from predictors.common.baseline_training import train_baseline
from predictors.common.features import FeatureConfig
from predictors.common.fields import config_from_dict
from predictors.common.training import (
    apply_overrides,
    init_config,
    runtime_options,
    training_runtime,
)
from predictors.ilvm.config import ILVMConfig
from predictors.ilvm.model import ILVMModel
from predictors.ilvm.predictor import ILVMPredictor
from thomas_env.datatypes import Scene


def train(train_scenes: Sequence[Scene], *, config: ILVMConfig | None = None,
          config_overrides: dict | None = None, **kw) -> dict:
    """Train an ILVM model; keyword arguments as :func:`predictors.common.baseline_training.train_baseline`
    (``epochs`` 16, ``batch_size`` 16, ``seed`` 0, ``out``, ``resume``, ``val_scenes``, ...),
    plus ``device``, ``precision``, ``accumulate``, ``workers``, ``init`` (as
    :func:`predictors.thomas.train.train`) and ``config_overrides``."""
    rt = runtime_options(kw)
    if rt.get("init") is not None and config is None and kw.get("resume") is None:
        config = init_config(rt["init"], arch=ILVMModel.arch, version=ILVMModel.version,
                             from_dict=lambda d: config_from_dict(ILVMConfig, d))
    config = apply_overrides(config or ILVMConfig(), config_overrides)
    if "init" in rt:
        rt["init"] = str(rt["init"])
    with training_runtime(standard_features=True, **rt):
        return train_baseline("ilvm-v0", train_scenes, model_cls=ILVMModel,
                              config_cls=ILVMConfig, config=config,
                              predictor_factory=lambda m: ILVMPredictor(model=m), **kw)


def feature_config(predictor_id: str = "ilvm-v0") -> FeatureConfig:
    """The feature config ``thomas-env preprocess --predictor ilvm-v0`` caches."""
    return ILVMConfig().features
