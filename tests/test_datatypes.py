import dataclasses

import numpy as np
import pytest

from thomas_env.datatypes import (
    JointPrediction,
    Snapshot,
    denormalize_scene,
    normalize_scene,
    scene_frame,
)
from thomas_env.errors import DataError, PredictorError
from thomas_env.testing.synthetic import synthetic_scene


def test_synthetic_scene_validates():
    s = synthetic_scene(num_agents=10, seed=3, with_pedestrian=True)
    s.validate()
    assert s.num_agents == 10 and s.num_steps == 40 and s.future_steps == 30
    assert s.lanes.num_lanelets == 12
    assert s.lanes.polygons[0].area == pytest.approx(100 * 3.5)


def test_validate_names_field():
    s = synthetic_scene()
    bad = dataclasses.replace(s.trajectory, yaw=s.trajectory.yaw[:, :5])
    with pytest.raises(DataError, match="yaw"):
        bad.validate()


def test_normalisation_reference_is_nearest_barycentre_and_inverse_exact():
    s = synthetic_scene(num_agents=7, seed=1)
    t = s.current_step
    f = scene_frame(s)
    tr = s.trajectory
    p = tr.valid[:, t]
    xy = np.stack([tr.x[:, t], tr.y[:, t]], -1)
    bary = xy[p].mean(0)
    d = np.where(p, np.hypot(*(xy - bary).T), np.inf)
    assert f.agent == int(np.argmin(d))
    n, f2 = normalize_scene(s)
    # reference agent at the origin heading +x
    assert abs(n.trajectory.x[f.agent, t]) < 1e-9 and abs(n.trajectory.y[f.agent, t]) < 1e-9
    assert abs(n.trajectory.yaw[f.agent, t]) < 1e-9
    back = denormalize_scene(n, f2)
    for name in ("x", "y", "vx", "vy"):
        np.testing.assert_allclose(getattr(back.trajectory, name), getattr(tr, name), atol=1e-9)
    dyaw = np.angle(np.exp(1j * (back.trajectory.yaw - tr.yaw)))
    assert np.abs(dyaw[tr.valid]).max() < 1e-9
    for a, b in zip(back.lanes.left_bounds, s.lanes.left_bounds, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-9)


def test_snapshot_pads_before_log_start():
    s = synthetic_scene()
    snap = Snapshot.from_scene(s, step=3)
    assert snap.history_steps == 10
    assert not snap.history.valid[:, :6].any()
    np.testing.assert_array_equal(snap.history.x[:, 6:], s.trajectory.x[:, :4])


def test_joint_prediction_validation_names_field():
    jp = JointPrediction(trajectories=np.zeros((2, 3, 30, 2)), probabilities=np.array([0.5, 0.5]))
    jp.validate(3, 30, predictor="p")
    with pytest.raises(PredictorError, match="probabilities"):
        JointPrediction(np.zeros((2, 3, 30, 2)), np.array([0.5, 0.6])).validate(3, 30)
    bad = np.zeros((2, 3, 30, 2))
    bad[0, 1, 4, 0] = np.nan
    with pytest.raises(PredictorError, match="trajectories"):
        JointPrediction(bad, np.array([0.5, 0.5])).validate(3, 30, predictor="p", case="c")
    with pytest.raises(PredictorError, match="snapshot has 4"):
        jp.validate(4, 30)


def test_snapshot_shares_memory_but_is_read_only():
    s = synthetic_scene(num_agents=5, seed=4)
    snap = Snapshot.from_scene(s)
    assert np.shares_memory(snap.history.x, s.trajectory.x)  # views, no copy
    for arr in (snap.history.x, snap.history.valid, snap.agents.length, snap.lanes.centerlines,
                snap.tracks_to_predict):
        with pytest.raises(ValueError, match="read-only"):
            arr[...] = arr
    if snap.lanes.left_bounds:
        assert not snap.lanes.left_bounds[0].flags.writeable
    # the scene itself stays writable and unchanged
    assert s.trajectory.x.flags.writeable and s.agents.length.flags.writeable
