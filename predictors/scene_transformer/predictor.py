"""``scene-transformer-v0``: the SceneTransformer baseline as a predictor plugin."""

from __future__ import annotations

from pathlib import Path

from predictors.common.adapter import CheckpointDevice
from predictors.common.endpoint import CheckpointPredictor
from predictors.scene_transformer.model import SceneTransformerConfig, SceneTransformerModel

#: the checkpoint shipped with the package (trained on the bundled train split; see README)
DEFAULT_CHECKPOINT = Path(__file__).resolve().parent / "checkpoints" / "scene-transformer-v0.pt"
#: ``scene-transformer-realistic-v0``'s weights: the same model trained on the realistic set
REALISTIC_CHECKPOINT = DEFAULT_CHECKPOINT.parent / "scene-transformer-realistic-v0.pt"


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


class SceneTransformerRealisticPredictor(SceneTransformerPredictor):
    """``scene-transformer-realistic-v0``: ``scene-transformer-v0``'s model and recipe trained
    on the realistic generated set (``thomas-env generate --realistic``; 6 epochs, seed 0, as
    ``thomas-realistic-v0``) instead of the bundled scenes; loads :data:`REALISTIC_CHECKPOINT`
    unless ``checkpoint=`` is given."""

    default_checkpoint = REALISTIC_CHECKPOINT
    predictor_id = "scene-transformer-realistic-v0"
    name = "scene-transformer-realistic-v0"
