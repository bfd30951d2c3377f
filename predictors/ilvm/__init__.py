"""ILVM baseline (implicit latent variable model, THOMAS appendix "Baselines implementations").

``ilvm-v0`` -> :class:`predictors.ilvm.predictor.ILVMPredictor`.
"""

from predictors.ilvm.config import ILVMConfig
from predictors.ilvm.model import ILVMModel, gaussian_kl
from predictors.ilvm.predictor import DEFAULT_CHECKPOINT, ILVMPredictor

__all__ = ["DEFAULT_CHECKPOINT", "ILVMConfig", "ILVMModel", "ILVMPredictor", "gaussian_kl"]
