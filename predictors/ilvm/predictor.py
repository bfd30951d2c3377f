"""``ilvm-v0``: the ILVM baseline as a predictor plugin (shipped checkpoint by default)."""

from __future__ import annotations

from pathlib import Path

from predictors.common.adapter import CheckpointDevice
from predictors.common.endpoint import CheckpointPredictor
from predictors.ilvm.config import ILVMConfig
from predictors.ilvm.model import ILVMModel

#: the checkpoint shipped with the package (trained on the bundled train split; see README)
DEFAULT_CHECKPOINT = Path(__file__).resolve().parent / "checkpoints" / "ilvm-v0.pt"
#: ``ilvm-realistic-v0``'s weights: the same model trained on the realistic generated set
REALISTIC_CHECKPOINT = DEFAULT_CHECKPOINT.parent / "ilvm-realistic-v0.pt"


class ILVMPredictor(CheckpointDevice, CheckpointPredictor):
    """ILVM: K = 6 joint samples from the latent prior, uniform scene-mode probabilities.

    Args:
        checkpoint: checkpoint path (default: the shipped ``checkpoints/ilvm-v0.pt``).
        oversize: ``"split"`` (default) or ``"error"`` for scenes with more than
            ``max_agents`` present agents.
        batch_scenes: scenes per forward pass.
        device: ``"auto"``, ``"cpu"``, ``"cuda"``, ``"cuda:N"`` (default: the CPU, or where
            ``model`` is; :mod:`predictors.common.device`).
        precision: ``"32"`` (default) or ``"bf16-mixed"``.
    """

    model_cls = ILVMModel
    config_cls = ILVMConfig
    default_checkpoint = DEFAULT_CHECKPOINT
    predictor_id = "ilvm-v0"
    name = "ilvm-v0"


class ILVMRealisticPredictor(ILVMPredictor):
    """``ilvm-realistic-v0``: ``ilvm-v0``'s model and recipe trained on the realistic generated
    set (``thomas-env generate --realistic``; 6 epochs, seed 0, as ``thomas-realistic-v0``)
    instead of the bundled scenes; loads :data:`REALISTIC_CHECKPOINT` unless ``checkpoint=``
    is given."""

    default_checkpoint = REALISTIC_CHECKPOINT
    predictor_id = "ilvm-realistic-v0"
    name = "ilvm-realistic-v0"
