"""Miss tests on final-step predictions (pure functions, chosen by name).

* ``"interaction"`` (INTERACTION / INTERPRET): the final error is rotated into the frame of the
  ground-truth heading at the final step, ``d = R(-psi_T) (p_T - p_hat_T)``; a miss when
  ``|d_lat| > 1 m`` or ``|d_lon| > Th_lon(v)`` with ``Th_lon = 1 m`` for ``v < 1.4 m/s``,
  ``1 + (v - 1.4) / (11 - 1.4) m`` for ``1.4 <= v <= 11 m/s`` and ``2 m`` above (the
  multi-agent README's ``(v - 11)`` denominator is a typo). ``v`` is each agent's own final
  ground-truth speed by default; pass the ego's speed for the README's literal reading.
* ``"radius2"`` (Argoverse / nuScenes): a miss when the endpoint error exceeds 2 m.

All thresholds are strict: an error exactly at the threshold is a hit.
"""

from __future__ import annotations

import numpy as np

V_LOW = 1.4  # [m/s] below: longitudinal threshold 1 m
V_HIGH = 11.0  # [m/s] above: longitudinal threshold 2 m
LATERAL_THRESHOLD = 1.0  # [m]
RADIUS = 2.0  # [m] Argoverse / nuScenes endpoint radius


def longitudinal_threshold(speed: np.ndarray) -> np.ndarray:
    """INTERACTION longitudinal threshold [m] for ground-truth speeds (...) [m/s]."""
    v = np.asarray(speed, dtype=np.float64)
    return np.clip(1.0 + (v - V_LOW) / (V_HIGH - V_LOW), 1.0, 2.0)


def interaction_miss(
    pred_final: np.ndarray,
    gt_final: np.ndarray,
    gt_yaw_final: np.ndarray,
    speed: np.ndarray,
) -> np.ndarray:
    """INTERACTION miss test.

    Args:
        pred_final: (..., 2) predicted final positions [m].
        gt_final: (..., 2) ground-truth final positions [m] (broadcast against pred_final).
        gt_yaw_final: (...) ground-truth heading at the final step [rad].
        speed: (...) speed for the longitudinal threshold [m/s].

    Returns:
        (...) bool, True for a miss.
    """
    d = np.asarray(pred_final, dtype=np.float64) - np.asarray(gt_final, dtype=np.float64)
    c, s = np.cos(gt_yaw_final), np.sin(gt_yaw_final)
    lon = c * d[..., 0] + s * d[..., 1]
    lat = -s * d[..., 0] + c * d[..., 1]
    return (np.abs(lat) > LATERAL_THRESHOLD) | (np.abs(lon) > longitudinal_threshold(speed))


def radius_miss(
    pred_final: np.ndarray,
    gt_final: np.ndarray,
    gt_yaw_final: np.ndarray | None = None,
    speed: np.ndarray | None = None,
    *,
    radius: float = RADIUS,
) -> np.ndarray:
    """Endpoint-radius miss test: ``||p_T - p_hat_T|| > radius`` (2 m by default).

    ``gt_yaw_final`` and ``speed`` are accepted (and ignored) so both tests share a signature.
    """
    d = np.asarray(pred_final, dtype=np.float64) - np.asarray(gt_final, dtype=np.float64)
    return np.hypot(d[..., 0], d[..., 1]) > radius


#: name -> test(pred_final, gt_final, gt_yaw_final, speed) -> bool miss
MISS_TESTS = {"interaction": interaction_miss, "radius2": radius_miss}


def miss(
    name: str,
    pred_final: np.ndarray,
    gt_final: np.ndarray,
    gt_yaw_final: np.ndarray,
    speed: np.ndarray,
) -> np.ndarray:
    """Apply the miss test ``name`` (``"interaction"`` or ``"radius2"``); see the module doc."""
    try:
        fn = MISS_TESTS[name]
    except KeyError:
        raise ValueError(f"unknown miss test {name!r}; choose one of {tuple(MISS_TESTS)}") from None
    return fn(pred_final, gt_final, gt_yaw_final, speed)
