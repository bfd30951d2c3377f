"""Known-answer tests for every metric, the registry, config options and build_inputs."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from thomas_env.datatypes import JointPrediction
from thomas_env.errors import ConfigError, PredictorError
from thomas_env.geometry.collision import SQRT_3_8
from thomas_env.metrics import (
    BUILTIN_METRICS,
    METRICS,
    MetricConfig,
    MetricInputs,
    MetricValue,
    aggregate,
    build_inputs,
    compute_metrics,
    register_metric,
)
from thomas_env.testing.synthetic import synthetic_scene

T = 5


def make_inputs(gt_xy, pred_xy, *, ego=None, target=None, gt_yaw=None, speed=5.0,
                length=4.5, width=1.8, size_valid=True, mode_valid=None, pred_valid=None,
                pred_yaw=None, gt_valid=None):
    """One-case-per-row MetricInputs from (B, N, T, 2) ground truth and (B, K, N, T, 2) modes.

    Ground-truth headings default to +x and velocities to ``speed`` m/s along the heading.
    """
    gt_xy = np.asarray(gt_xy, float)
    pred_xy = np.asarray(pred_xy, float)
    b, k, n, t, _ = pred_xy.shape
    gt_yaw = np.zeros((b, n, t)) if gt_yaw is None else np.broadcast_to(gt_yaw, (b, n, t))
    sp = np.broadcast_to(np.asarray(speed, float), (b, n))[..., None]
    vel = np.stack([np.cos(gt_yaw) * sp, np.sin(gt_yaw) * sp], -1)
    ego = np.zeros((b, n), bool) if ego is None else np.asarray(ego, bool)
    target = ~ego if target is None else np.asarray(target, bool)
    full = lambda v, dt=float: np.broadcast_to(np.asarray(v, dt), (b, n)).copy()  # noqa: E731
    return MetricInputs(
        pred_xy=pred_xy,
        pred_yaw=None if pred_yaw is None else np.broadcast_to(pred_yaw, (b, k, n, t)).copy(),
        mode_valid=np.ones((b, k), bool) if mode_valid is None else np.asarray(mode_valid),
        mode_prob=np.full((b, k), 1.0 / k),
        gt_xy=gt_xy,
        gt_yaw=np.array(gt_yaw),
        gt_vel=vel,
        gt_valid=np.ones((b, n, t), bool) if gt_valid is None else np.asarray(gt_valid),
        target=target,
        ego=ego,
        length=full(length),
        width=full(width),
        size_valid=full(size_valid, bool),
        types=np.full((b, n), "car", dtype=object),
        current_xy=gt_xy[:, :, 0] - (gt_xy[:, :, 1] - gt_xy[:, :, 0]),
        current_yaw=gt_yaw[:, :, 0].copy(),
        case_ids=np.array([f"case/{i}" for i in range(b)], dtype=object),
        pred_valid=None if pred_valid is None else np.asarray(pred_valid, bool),
    )


def lane_gt(ys, speed=5.0, x0=None):
    """(1, N, T, 2) agents driving along +x at ``speed`` m/s, one per lateral offset ``ys``."""
    n = len(ys)
    x0 = np.zeros(n) if x0 is None else np.asarray(x0, float)
    t = np.arange(1, T + 1) * 0.1
    x = x0[:, None] + speed * t[None]
    y = np.broadcast_to(np.asarray(ys, float)[:, None], (n, T))
    return np.stack([x, y], -1)[None]


def run(inputs, **cfg):
    return {k: v.value[0] for k, v in compute_metrics(inputs, MetricConfig(**cfg)).items()}


# ------------------------------------------------------------------ displacement


def test_ade_fde_known_answer():
    gt = lane_gt([0.0, 20.0])
    pred = np.repeat(gt[:, None], 2, axis=1)  # (1, 2, 2, T, 2)
    pred[0, 0, 0, :, 1] += 1.0  # mode 0: agent 0 off by 1 m at every step
    pred[0, 1, 1, -1, 0] += 3.0  # mode 1: agent 1 off by 3 m at the final step only
    r = run(make_inputs(gt, pred))
    # marginal: agent 0's best mode is 1 (0 m), agent 1's is 0 (0 m)
    assert r["minADE"] == pytest.approx(0.0)
    assert r["minFDE"] == pytest.approx(0.0)
    # joint: mode 0 ADE = (1 + 0) / 2 = 0.5, mode 1 ADE = (0 + 3/5) / 2 = 0.3
    assert r["minSADE"] == pytest.approx(0.3)
    # mode 0 FDE = 0.5, mode 1 FDE = 1.5
    assert r["minSFDE"] == pytest.approx(0.5)
    # misses: mode 0 agent 0 lateral 1.0 m is not > 1 (hit); mode 1 agent 1 lon 3 m miss
    assert r["MR"] == 0.0
    assert r["SMR"] == 0.0


def test_ade_masks_invalid_steps_and_k_limits_modes():
    gt = lane_gt([0.0])
    pred = np.repeat(gt[:, None], 2, axis=1)
    pred[0, 0, 0, :2, 1] += 4.0  # mode 0 off by 4 m on steps 1-2 (logged only at steps 3-5)
    pred[0, 1, 0, :, 1] += 0.5
    gv = np.ones((1, 1, T), bool)
    gv[0, 0, :2] = False
    inp = make_inputs(gt, pred, gt_valid=gv)
    r = run(inp)
    assert r["minADE"] == pytest.approx(0.0)  # mode 0 exact on the valid steps
    r1 = run(inp, k=1)
    assert r1["minADE"] == pytest.approx(0.0)
    # without the mask mode 0 would average 4 * 2 / 5
    r1 = run(dataclasses.replace(inp, gt_valid=np.ones((1, 1, T), bool)), k=1)
    assert r1["minADE"] == pytest.approx(1.6)
    assert r1["minFDE"] == pytest.approx(0.0)


# ------------------------------------------------------------------ miss rates


@pytest.mark.parametrize(
    ("dlat", "dlon", "speed", "missed"),
    [
        (0.99, 0.0, 5.0, False),
        (1.01, 0.0, 5.0, True),
        (0.0, 0.99, 1.0, False),
        (0.0, 1.01, 1.0, True),
        (0.0, 1.49, 6.2, False),
        (0.0, 1.51, 6.2, True),
        (0.0, 1.99, 12.0, False),
        (0.0, 2.01, 12.0, True),
    ],
)
def test_mr_smr_interaction_thresholds(dlat, dlon, speed, missed):
    yaw = 0.4  # ground truth heading: errors are rotated into this frame
    gt = lane_gt([0.0, 30.0])
    c, s = np.cos(yaw), np.sin(yaw)
    pred = np.repeat(gt[:, None], 1, axis=1).copy()
    pred[0, 0, 0, -1] += dlon * np.array([c, s]) + dlat * np.array([-s, c])
    r = run(make_inputs(gt, pred, gt_yaw=yaw, speed=speed))
    assert r["MR"] == pytest.approx(0.5 if missed else 0.0)
    assert r["SMR"] == pytest.approx(0.5 if missed else 0.0)


@pytest.mark.parametrize(("err", "missed"), [(1.99, False), (2.01, True)])
def test_radius2_miss(err, missed):
    gt = lane_gt([0.0])
    pred = gt[:, None].copy()
    pred[0, 0, 0, -1] += err * np.array([0.6, -0.8])
    r = run(make_inputs(gt, pred), miss="radius2")
    assert r["MR"] == float(missed)


def test_miss_speed_own_versus_ego():
    # target at 1 m/s (threshold 1 m), ego at 11 m/s (threshold 2 m); error 1.5 m along
    gt = lane_gt([0.0, 30.0])
    pred = gt[:, None].copy()
    pred[0, 0, 0, -1, 0] += 1.5
    inp = make_inputs(gt, pred, ego=[[False, True]], speed=[[1.0, 11.0]])
    assert run(inp)["MR"] == 1.0
    assert run(inp, miss_speed="ego")["MR"] == 0.0


def test_smr_is_a_fraction_and_mr_needs_all_modes_to_miss():
    gt = lane_gt([0.0, 10.0, 20.0])
    pred = np.repeat(gt[:, None], 2, axis=1).copy()
    pred[0, 0, 0, -1, 1] += 3.0  # mode 0 misses agents 0 and 1
    pred[0, 0, 1, -1, 1] += 3.0
    pred[0, 1, 1, -1, 1] += 3.0  # mode 1 misses agent 1 only
    r = run(make_inputs(gt, pred))
    assert r["SMR"] == pytest.approx(1 / 3)
    assert r["MR"] == pytest.approx(1 / 3)  # agent 1 is missed by both modes
    assert run(make_inputs(gt, pred), k=1)["SMR"] == pytest.approx(2 / 3)


def test_missing_forecast_counts_as_miss():
    gt = lane_gt([0.0, 10.0])
    pred = gt[:, None].copy()
    pred[0, 0, 1] = 1e6  # junk where no forecast was given
    r = run(make_inputs(gt, pred, pred_valid=[[True, False]]))
    assert r["MR"] == 0.5 and r["SMR"] == 0.5
    assert r["minADE"] == 0.0 and r["minSFDE"] == 0.0  # left out of the displacement averages


# ------------------------------------------------------------------ collisions


def side_by_side(gap, modes=1):
    """Two parallel cars (4.5 x 1.8) ``gap`` m apart laterally, predicted exactly."""
    gt = lane_gt([0.0, gap])
    return gt, np.repeat(gt[:, None], modes, axis=1).copy()


@pytest.mark.parametrize(("delta", "collides"), [(-1e-4, True), (1e-4, False)])
@pytest.mark.parametrize("kernel_gap", [("circles", 3.6 / SQRT_3_8), ("boxes", 1.8)])
def test_scr_threshold_just_inside_and_outside(delta, collides, kernel_gap):
    kernel, gap = kernel_gap
    gt, pred = side_by_side(gap + delta)
    res = compute_metrics(make_inputs(gt, pred), MetricConfig(collision=kernel, k=1))
    assert res["SCR"].value[0] == float(collides)
    assert f"kernel={kernel}" in res["SCR"].note
    assert res["cSMR"].value[0] == (1.0 if collides else 0.0)


def test_scr_counts_colliding_modes_over_k():
    gt, pred = side_by_side(3.0, modes=6)
    for m in (1, 4):  # two of six modes squeeze agent 1 onto agent 0
        pred[0, m, 1, 2:, 1] = 0.5
    res = compute_metrics(make_inputs(gt, pred))
    assert res["SCR"].value[0] == pytest.approx(2 / 6)
    assert "K=6" in res["SCR"].note
    # with 3 valid modes SCR divides by 3 and says so
    mv = np.array([[True, True, False, False, True, False]])
    res = compute_metrics(make_inputs(gt, pred, mode_valid=mv))
    assert res["SCR"].value[0] == pytest.approx(2 / 3)
    assert "K=3" in res["SCR"].note and "official scorer divides by 6" in res["SCR"].note


def test_invalid_padding_modes_never_reach_the_collision_kernel(monkeypatch):
    # a 2-mode prediction padded to K=6: the padding modes hold zeros (every agent at the
    # origin); they must not count as collisions nor be sent to the exact kernel
    gt, pred = side_by_side(3.0, modes=6)
    pred[0, 1, 1, 2:, 1] = 0.5  # mode 1 squeezes agent 1 onto agent 0
    pred[0, 2:] = 0.0
    mv = np.array([[True, True, False, False, False, False]])
    import thomas_env.geometry.collision as coll
    from thomas_env.metrics import core

    seen = []
    exact = coll._EXACT["circles"]
    monkeypatch.setitem(coll._EXACT, "circles",
                        lambda *a: seen.append(np.size(a[1])) or exact(*a))
    inputs = make_inputs(gt, pred, mode_valid=mv)
    cross, _ = core._collisions(inputs, MetricConfig())
    np.testing.assert_array_equal(cross[0], [False, True, False, False, False, False])
    assert sum(seen) <= 2 * T  # at most the pair-steps of the two valid modes
    assert compute_metrics(inputs)["SCR"].value[0] == pytest.approx(1 / 2)


def test_csmr_skips_the_colliding_mode_with_the_best_smr():
    # A and B side by side 2 m apart (no collision), C far ahead
    gt = lane_gt([0.0, 2.0, 0.0], x0=[0.0, 0.0, 40.0])
    pred = np.repeat(gt[:, None], 2, axis=1).copy()
    pred[0, 0, 0, :, 1] += 0.5  # mode 0: A drifts 0.5 m towards B: a hit, but a collision
    pred[0, 1, 2, -1, 0] += 5.0  # mode 1: collision-free, misses C
    r = run(make_inputs(gt, pred))
    assert r["SMR"] == 0.0  # mode 0
    assert r["SCR"] == pytest.approx(0.5)
    assert r["cSMR"] == pytest.approx(1 / 3)  # mode 1
    # when every mode collides cSMR is 1
    pred[0, 1, 0, :, 1] += 0.5
    assert run(make_inputs(gt, pred))["cSMR"] == 1.0


def test_ego_collision_rate_and_ego_exclusion():
    # ego (agent 0) 1.5 m beside target 1: every mode puts the target on the ego
    gt = lane_gt([0.0, 5.0, 30.0])
    pred = np.repeat(gt[:, None], 3, axis=1).copy()
    pred[0, :, 0] += 100.0  # the ego's own forecast is ignored by every metric
    for m in range(3):
        pred[0, m, 1, :, 1] = 1.0
    ego = [[True, False, False]]
    inp = make_inputs(gt, pred, ego=ego)
    r = run(inp)
    assert r["EgoCollisionRate"] == 1.0
    assert r["SCR"] == 0.0  # the ego is not part of the cross collisions
    assert r["SMR"] == pytest.approx(0.5)  # target 1 missed laterally (4 m), target 2 fine
    assert r["minADE"] == pytest.approx(4.0 / 2)
    # one collision-free mode is enough to clear the case
    pred[0, 2, 1] = gt[0, 1]
    assert run(make_inputs(gt, pred, ego=ego))["EgoCollisionRate"] == 0.0
    # no ego: the metric does not apply
    res = compute_metrics(make_inputs(gt, pred, target=[[True, True, True]]))
    assert not res["EgoCollisionRate"].valid[0] and res["SMR"].valid[0]


def test_unsized_rule_nominal_and_ignore():
    # a pedestrian (no size) 1.16 m beside a car with the nominal 0.5 m footprint:
    # circles threshold (1.8 + 0.5) / sqrt(3.8) = 1.18 m, boxes touch at 0.9 + 0.25 = 1.15 m
    gt, pred = side_by_side(1.16)
    size = np.array([[True, False]])
    inp = make_inputs(gt, pred, size_valid=size, length=[[4.5, 0.0]], width=[[1.8, 0.0]])
    assert run(inp)["SCR"] == 1.0
    assert run(inp, collision="boxes")["SCR"] == 0.0
    assert run(inp, unsized_width=0.6, collision="boxes")["SCR"] == 1.0
    assert run(inp, unsized_rule="ignore")["SCR"] == 0.0


def test_collisions_use_estimated_yaw_when_prediction_has_none():
    # two cars driving north (yaw estimated +pi/2), 2.2 m apart along x: side by side -> no hit;
    # if headings were taken as +x they would overlap end to end
    t = np.arange(1, T + 1) * 0.1
    gt = np.zeros((1, 2, T, 2))
    gt[0, :, :, 1] = 10.0 * t
    gt[0, 1, :, 0] = 2.2
    pred = gt[:, None].copy()
    inp = make_inputs(gt, pred, gt_yaw=np.pi / 2)
    assert inp.pred_yaw is None
    assert run(inp, collision="boxes")["SCR"] == 0.0
    inp = make_inputs(gt, pred, gt_yaw=np.pi / 2, pred_yaw=0.0)
    assert run(inp, collision="boxes")["SCR"] == 1.0


# ------------------------------------------------------------------ registry, batching


def test_registry_names_and_custom_metric():
    assert BUILTIN_METRICS == ("minADE", "minFDE", "MR", "minSADE", "minSFDE", "SMR", "SCR",
                               "cSMR", "EgoCollisionRate")
    gt = lane_gt([0.0, 10.0])
    inp = make_inputs(gt, gt[:, None] + 0.3)

    def max_k(inputs, config):
        return MetricValue(value=inputs.mode_valid.sum(1).astype(float),
                           valid=np.ones(inputs.num_cases, bool))

    register_metric("numModes", max_k)
    try:
        res = compute_metrics(inp, MetricConfig(metrics=("numModes", "minFDE")))
        assert list(res) == ["numModes", "minFDE"]
        assert res["numModes"].value[0] == 1.0
    finally:
        METRICS.pop("numModes")
    with pytest.raises(ConfigError, match="unknown metric"):
        compute_metrics(inp, MetricConfig(metrics=("minXDE",)))
    with pytest.raises(ConfigError):
        MetricConfig(collision="spheres")


def test_batch_equals_cases_one_by_one_and_aggregate():
    rng = np.random.default_rng(0)
    b, k, n = 6, 4, 5
    gt = np.concatenate([lane_gt(rng.uniform(-6, 6, n), x0=rng.uniform(0, 20, n))
                         for _ in range(b)])
    pred = gt[:, None] + rng.normal(scale=1.0, size=(b, k, n, T, 2))
    target = rng.random((b, n)) > 0.3
    target[0] = False  # a case without scored agents is invalid
    ego = np.zeros((b, n), bool)
    ego[:, 0] = True
    target &= ~ego
    inp = make_inputs(gt, pred, ego=ego, target=target)
    res = compute_metrics(inp)
    for name, mv in res.items():
        assert mv.value.dtype == np.float64 and mv.value.shape == (b,)
        assert not mv.valid[0]
        for i in range(b):
            one = compute_metrics(inp.take(slice(i, i + 1)), MetricConfig(metrics=(name,)))
            assert one[name].valid[0] == mv.valid[i]
            assert one[name].value[0] == pytest.approx(mv.value[i])
    agg = aggregate(res)
    assert agg["cases"] == b - 1
    assert agg["minADE"] == pytest.approx(res["minADE"].value[1:].mean())
    assert 0.0 <= agg["SMR"] <= agg["cSMR"] <= 1.0


# ------------------------------------------------------------------ build_inputs


def test_build_inputs_from_scenes():
    scenes = [synthetic_scene(num_agents=6, seed=1), synthetic_scene(num_agents=9, seed=2)]
    preds = []
    for sc in scenes:
        fut = sc.trajectory.xy[:, 10:40]
        preds.append(JointPrediction(trajectories=np.stack([fut + 2.5, fut]),
                                     probabilities=np.array([0.2, 0.8])))
    inp = build_inputs(scenes, preds, k=6)
    inp.validate()
    assert inp.pred_xy.shape == (2, 6, 9, 30, 2)
    np.testing.assert_array_equal(inp.mode_valid[:, :3], [[True, True, False]] * 2)
    np.testing.assert_allclose(inp.mode_prob[:, :2], [[0.8, 0.2]] * 2)  # sorted
    assert not inp.target[0, 6:].any() and not inp.gt_valid[0, 6:].any()
    for i, sc in enumerate(scenes):
        a = sc.num_agents
        np.testing.assert_array_equal(
            inp.target[i, :a],
            sc.tracks_to_predict & ~sc.interesting_agent & sc.trajectory.valid[:, -1])
        assert list(inp.case_ids)[i] == sc.scene_id
        np.testing.assert_allclose(inp.current_xy[i, :a], sc.trajectory.xy[:, 9])
    # the most likely mode is exact
    r = compute_metrics(inp, MetricConfig(k=1))
    for name in ("minADE", "minFDE", "MR", "minSADE", "minSFDE", "SMR"):
        np.testing.assert_allclose(r[name].value, 0.0, atol=1e-12)
    # yaw estimated from positions: the lane-keeping agents drive along +x
    keep = inp.target[0].copy()
    keep[1] = False  # the lane changer
    assert np.abs(inp.pred_yaw[0, 0][keep]).max() < 1e-6
    # a prediction of the wrong shape names the field
    bad = JointPrediction(trajectories=np.zeros((1, 3, 30, 2)), probabilities=np.ones(1))
    with pytest.raises(PredictorError, match="trajectories"):
        build_inputs(scenes[:1], [bad])


def test_build_inputs_step_and_truncated_future():
    sc = synthetic_scene(num_agents=5, seed=3)
    step = 25  # 14 logged future steps remain
    fut = np.zeros((1, 5, 30, 2))
    fut[0, :, :14] = sc.trajectory.xy[:, 26:40]
    inp = build_inputs([sc], [JointPrediction(fut, np.ones(1))], step=step, k=1)
    assert inp.gt_valid[0, :, 14:].sum() == 0
    assert not inp.target.any()  # no agent is valid at the final future step
    assert not compute_metrics(inp)["minADE"].valid[0]


def test_metric_registry_carries_the_metadata_and_refuses_duplicates():
    from thomas_env.evaluation.paper import JOINT_COLUMNS, MARGINAL_COLUMNS, RATE_KEYS
    from thomas_env.evaluation.results import JOINT, MARGINAL, RATES
    from thomas_env.evaluation.submission import LEADERBOARD

    spec = METRICS["cSMR"]
    assert (spec.unit, spec.kind, spec.direction, spec.leaderboard, spec.paper) == (
        "fraction", "joint", "lower", "ConsistentMinJointMR", "cMR")
    assert MARGINAL == ("minADE", "minFDE", "MR")
    assert JOINT == ("minSADE", "minSFDE", "SMR", "SCR", "cSMR")
    assert RATES == RATE_KEYS == {"MR", "SMR", "SCR", "cSMR", "EgoCollisionRate"}
    assert MARGINAL_COLUMNS == (("mADE", "minADE"), ("mFDE", "minFDE"), ("MR", "MR"))
    assert JOINT_COLUMNS == (("mFDE", "minSFDE"), ("MR", "SMR"), ("SCR", "SCR"), ("cMR", "cSMR"))
    assert LEADERBOARD["SMR"] == "minJointMR" and "minADE" not in LEADERBOARD
    with pytest.raises(ConfigError, match="already registered"):
        register_metric("SMR", METRICS["SMR"].fn)
    with pytest.raises(ConfigError, match="unit"):
        register_metric("bad-unit", METRICS["SMR"].fn, unit="inches")
    assert "bad-unit" not in METRICS


@pytest.mark.parametrize("single_case", [False, True])
def test_nan_in_an_agent_not_forecast_changes_no_metric(single_case):
    """An agent with agent_valid False "may hold anything": NaN there gave NaN minSADE and
    minSFDE and pruned every collision pair (SCR 0 instead of 1)."""
    from thomas_env.metrics.inputs import _single_case

    sc = synthetic_scene(num_agents=4, seed=3)
    t = sc.current_step
    a = sc.num_agents
    # every agent drives to one point: the forecast agents collide with each other
    xy = np.zeros((1, a, 30, 2))
    xy[..., 0] = sc.trajectory.x[:, t + 30].mean()
    xy[..., 1] = sc.trajectory.y[:, t + 30].mean()
    valid = np.ones(a, bool)
    valid[-1] = False
    out = {}
    for fill in (0.0, np.nan):
        tr = xy.copy()
        tr[:, -1] = fill
        pred = JointPrediction(trajectories=tr, probabilities=np.ones(1), agent_valid=valid)
        pred.validate()
        inputs = (_single_case(sc, pred, step=t, future_steps=30, k=6) if single_case
                  else build_inputs([sc], [pred], k=6))
        out[fill] = {n: (float(v.value[0]), bool(v.valid[0]))
                     for n, v in compute_metrics(inputs, MetricConfig(k=6)).items()}
    assert out[0.0] == out[np.nan]
    assert out[0.0]["SCR"] == (1.0, True) and np.isfinite(out[0.0]["minSADE"][0])


def test_colliding_pairs_ignore_nan_of_masked_agents():
    from thomas_env.geometry.collision import colliding_pairs

    xy = np.zeros((1, 1, 3, 2, 2))  # (B, K, N, T, 2): 3 agents, 2 steps
    xy[0, 0, 1] = [[0.5, 0.0], [0.5, 0.0]]  # agents 0 and 1 overlap at both steps
    xy[0, 0, 2] = np.nan                     # agent 2 masked
    yaw = np.zeros((1, 1, 3, 2))
    size = (np.full((1, 3), 4.5), np.full((1, 3), 1.8))
    valid = np.ones((1, 3, 2), bool)
    valid[0, 2] = False
    got = colliding_pairs(xy, yaw, *size, valid)
    xy[0, 0, 2] = 0.0
    ref = colliding_pairs(xy, yaw, *size, valid)
    assert [g.tolist() for g in got] == [r.tolist() for r in ref] and len(ref[0]) == 1
