"""``scene-transformer-v0``: the SceneTransformer baseline as a predictor plugin."""

from __future__ import annotations

from pathlib import Path

from predictors.common.adapter import CheckpointDevice
from predictors.common.endpoint import CheckpointPredictor
from predictors.scene_transformer.model import SceneTransformerConfig, SceneTransformerModel

#: the checkpoint shipped with the package (trained on the bundled train split; see README)
DEFAULT_CHECKPOINT = Path(__file__).resolve().parent / "checkpoints" / "scene-transformer-v0.pt"


class SceneTransformerPredictor(CheckpointDevice, CheckpointPredictor):
    """SceneTransformer: F = 6 futures decoded with per-future agent self-attention; scene-mode
    probabilities from the per-future score head.

    Args:
        checkpoint: checkpoint path (default: the shipped one).
        oversize: ``"split"`` (default) or ``"error"`` for scenes with more than
            ``max_agents`` present agents.
        batch_scenes: scenes per forward pass.
        device: ``"auto"``, ``"cpu"``, ``"cuda"``, ``"cuda:N"`` (default: the CPU, or where
            ``model`` is; :mod:`predictors.common.device`).
        precision: ``"32"`` (default) or ``"bf16-mixed"``.
    """

    model_cls = SceneTransformerModel
    config_cls = SceneTransformerConfig
    default_checkpoint = DEFAULT_CHECKPOINT
    predictor_id = "scene-transformer-v0"
    name = "scene-transformer-v0"
