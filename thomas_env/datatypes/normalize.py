"""Scene-centric normalisation (THOMAS appendix, "Dataset processing").

At validation/test time the reference agent is the agent nearest the barycentre of all agents
present at the last history step; the scene is translated to it and rotated so that its heading
points along +x. At training time the reference agent is drawn at random (pass ``reference``).
:func:`denormalize_scene` is the exact inverse (up to float rounding).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from thomas_env.datatypes.scene import LaneGraph, Scene, Trajectory
from thomas_env.geometry.frames import from_frame, rotate_vectors, to_frame, wrap_angle


@dataclass(frozen=True)
class SceneFrame:
    """A rigid frame: ``origin`` (2,) [m] and ``yaw`` [rad] in the source frame; ``agent`` index."""

    origin: np.ndarray
    yaw: float
    agent: int = -1


def scene_frame(scene: Scene, step: int | None = None, reference: int | None = None) -> SceneFrame:
    """Frame of the reference agent at ``step`` (default: the scene's current step).

    Args:
        scene: the scene.
        step: time index; agents valid there are candidates.
        reference: agent index to use; default is the agent closest to the barycentre of the
            agents valid at ``step`` (paper's validation/test rule).
    """
    t = scene.current_step if step is None else step
    tr = scene.trajectory
    present = tr.valid[:, t]
    if not present.any():
        return SceneFrame(origin=np.zeros(2), yaw=0.0, agent=-1)
    xy = np.stack([tr.x[:, t], tr.y[:, t]], -1)
    if reference is None:
        bary = xy[present].mean(axis=0)
        d = np.where(present, np.hypot(*(xy - bary).T), np.inf)
        reference = int(np.argmin(d))
    return SceneFrame(origin=xy[reference].copy(), yaw=float(tr.yaw[reference, t]), agent=reference)


def _transform_traj(tr: Trajectory, frame: SceneFrame, inverse: bool) -> Trajectory:
    xy = np.stack([tr.x, tr.y], -1)
    v = np.stack([tr.vx, tr.vy], -1)
    if inverse:
        xy2 = from_frame(xy, frame.origin, frame.yaw)
        v2 = rotate_vectors(v, frame.yaw)
        yaw = wrap_angle(tr.yaw + frame.yaw)
    else:
        xy2 = to_frame(xy, frame.origin, frame.yaw)
        v2 = rotate_vectors(v, -frame.yaw)
        yaw = wrap_angle(tr.yaw - frame.yaw)
    m = tr.valid
    return dataclasses.replace(
        tr,
        x=np.where(m, xy2[..., 0], 0.0),
        y=np.where(m, xy2[..., 1], 0.0),
        yaw=np.where(m, yaw, 0.0),
        vx=np.where(m, v2[..., 0], 0.0),
        vy=np.where(m, v2[..., 1], 0.0),
    )


def _transform_lanes(lanes: LaneGraph, frame: SceneFrame, inverse: bool) -> LaneGraph:
    f = from_frame if inverse else to_frame

    def g(p):
        return f(p, frame.origin, frame.yaw) if len(p) else p

    return dataclasses.replace(
        lanes,
        centerlines=g(lanes.centerlines) if lanes.num_lanelets else lanes.centerlines,
        left_bounds=tuple(g(b) for b in lanes.left_bounds),
        right_bounds=tuple(g(b) for b in lanes.right_bounds),
    )


def normalize_scene(scene: Scene, frame: SceneFrame | None = None) -> tuple[Scene, SceneFrame]:
    """Scene expressed in ``frame`` (default :func:`scene_frame`); returns (scene, frame)."""
    frame = scene_frame(scene) if frame is None else frame
    out = dataclasses.replace(
        scene,
        trajectory=_transform_traj(scene.trajectory, frame, inverse=False),
        lanes=_transform_lanes(scene.lanes, frame, inverse=False),
    )
    return out, frame


def denormalize_scene(scene: Scene, frame: SceneFrame) -> Scene:
    """Exact inverse of :func:`normalize_scene` for the same ``frame``."""
    return dataclasses.replace(
        scene,
        trajectory=_transform_traj(scene.trajectory, frame, inverse=True),
        lanes=_transform_lanes(scene.lanes, frame, inverse=True),
    )
