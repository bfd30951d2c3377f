"""Kinematic baselines: constant turn rate and acceleration (``kinematic-ctra-v0``)."""

from predictors.kinematic.predictor import DEFAULT_MODES, CTRAConfig, CTRAPredictor

__all__ = ["DEFAULT_MODES", "CTRAConfig", "CTRAPredictor"]
