"""A third-party predictor plugin: every agent stays where it is (one mode)."""

from __future__ import annotations

import numpy as np

from thomas_env.datatypes import JointPrediction, Snapshot
from thomas_env.predictor import Predictor


class StationaryPredictor(Predictor):
    """Forecasts every present agent at its current position for ``future_steps`` steps."""

    num_modes = 1

    def __init__(self, jitter: float = 0.0) -> None:
        self.jitter = float(jitter)  # [m] constant offset along x, to test keyword arguments

    def predict(self, snapshot: Snapshot) -> JointPrediction:
        xy = snapshot.current_xy + np.array([self.jitter, 0.0])
        present = snapshot.present.copy()
        xy = np.where(present[:, None], xy, 0.0)
        traj = np.repeat(xy[None, :, None, :], snapshot.future_steps, axis=2)
        return JointPrediction(trajectories=traj, probabilities=np.ones(1), agent_valid=present)
