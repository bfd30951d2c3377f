"""Conformance checks shipped to users, and small synthetic scenes.

* :func:`check_predictor` -- test a predictor plugin against the contract in one call.
* :func:`check_env` -- PettingZoo's API, AEC and render tests plus a multi-step determinism
  check on an env built with your scenes, predictor and options.
* :func:`synthetic_scene` -- a reproducible multi-agent scene on straight lanes.
"""

from thomas_env.testing.env_checks import check_determinism, check_env
from thomas_env.testing.predictor_checks import check_predictor, default_check_scenes
from thomas_env.testing.synthetic import lane_grid, straight_lanes, synthetic_scene

__all__ = [
    "check_determinism",
    "check_env",
    "check_predictor",
    "default_check_scenes",
    "lane_grid",
    "straight_lanes",
    "synthetic_scene",
]
