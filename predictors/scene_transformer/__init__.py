"""SceneTransformer baseline (THOMAS appendix "Baselines implementations").

``scene-transformer-v0`` -> :class:`predictors.scene_transformer.predictor.SceneTransformerPredictor`.
"""

from predictors.scene_transformer.model import (
    FutureSelfAttention,
    SceneTransformerConfig,
    SceneTransformerModel,
)
from predictors.scene_transformer.predictor import DEFAULT_CHECKPOINT, SceneTransformerPredictor

__all__ = [
    "DEFAULT_CHECKPOINT",
    "FutureSelfAttention",
    "SceneTransformerConfig",
    "SceneTransformerModel",
    "SceneTransformerPredictor",
]
