"""Train SceneTransformer (``thomas-env train --predictor scene-transformer-v0``) with THOMAS's
loop and schedule."""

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
from predictors.scene_transformer.model import SceneTransformerConfig, SceneTransformerModel
from predictors.scene_transformer.predictor import SceneTransformerPredictor
from thomas_env.datatypes import Scene


def train(train_scenes: Sequence[Scene], *, config: SceneTransformerConfig | None = None,
          config_overrides: dict | None = None, **kw) -> dict:
    """Train a SceneTransformer; keyword arguments as
    :func:`predictors.common.baseline_training.train_baseline`, plus ``device``, ``precision``,
    ``accumulate``, ``workers``, ``init`` (as :func:`predictors.thomas.train.train`) and
    ``config_overrides``."""
    rt = runtime_options(kw)
    if rt.get("init") is not None and config is None and kw.get("resume") is None:
        config = init_config(rt["init"], arch=SceneTransformerModel.arch,
                             version=SceneTransformerModel.version,
                             from_dict=lambda d: config_from_dict(SceneTransformerConfig, d))
    config = apply_overrides(config or SceneTransformerConfig(), config_overrides)
    if "init" in rt:
        rt["init"] = str(rt["init"])
    with training_runtime(standard_features=True, **rt):
        return train_baseline("scene-transformer-v0", train_scenes,
                              model_cls=SceneTransformerModel,
                              config_cls=SceneTransformerConfig, config=config,
                              predictor_factory=lambda m: SceneTransformerPredictor(model=m),
                              **kw)


def feature_config(predictor_id: str = "scene-transformer-v0") -> FeatureConfig:
    """The feature config ``thomas-env preprocess --predictor scene-transformer-v0`` caches."""
    return SceneTransformerConfig().features
