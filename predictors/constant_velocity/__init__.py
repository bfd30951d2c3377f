"""Constant-velocity baseline, registered as ``constant-velocity-v0``."""

from predictors.constant_velocity.predictor import (
    ConstantVelocityConfig,
    ConstantVelocityPredictor,
)

__all__ = ["ConstantVelocityConfig", "ConstantVelocityPredictor"]
