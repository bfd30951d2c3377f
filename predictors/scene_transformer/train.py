"""Train SceneTransformer (``thomas-env train --predictor scene-transformer-v0``) with THOMAS's
loop and schedule."""

from __future__ import annotations

from collections.abc import Sequence

from predictors.ablations.training import train_baseline
from predictors.scene_transformer.model import SceneTransformerConfig, SceneTransformerModel
from predictors.scene_transformer.predictor import SceneTransformerPredictor
from thomas_env.datatypes import Scene


def train(train_scenes: Sequence[Scene], *, config: SceneTransformerConfig | None = None,
          **kw) -> dict:
    """Train a SceneTransformer; keyword arguments as
    :func:`predictors.ablations.training.train_baseline`."""
    return train_baseline("scene-transformer-v0", train_scenes,
                          model_cls=SceneTransformerModel, config_cls=SceneTransformerConfig,
                          config=config or SceneTransformerConfig(),
                          predictor_factory=lambda m: SceneTransformerPredictor(model=m), **kw)
