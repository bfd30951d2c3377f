"""``thomas_env.testing.check_predictor``: passes for the baselines, names the field otherwise."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from predictors.constant_velocity import ConstantVelocityPredictor
from predictors.kinematic import CTRAPredictor
from thomas_env.datatypes import JointPrediction, Snapshot
from thomas_env.errors import PredictorError
from thomas_env.predictor import Predictor, predictor_from_function
from thomas_env.testing import check_predictor, default_check_scenes, synthetic_scene


def _cv(snap: Snapshot) -> JointPrediction:
    return ConstantVelocityPredictor().predict(snap)


class Broken(Predictor):
    """Constant velocity with one deliberate contract violation."""

    num_modes = 1

    def __init__(self, fault: str) -> None:
        self.fault = fault
        self.name = f"broken-{fault}"
        self._calls = 0

    def predict(self, snap: Snapshot) -> JointPrediction:
        good = _cv(snap)
        tr = good.trajectories
        f = self.fault
        if f == "shape":
            return dataclasses.replace(good, trajectories=tr[:, :, :-1], yaw=None)
        if f == "nan":
            bad = tr.copy()
            bad[0, 0, 5, 1] = np.nan
            return dataclasses.replace(good, trajectories=bad)
        if f == "probabilities":
            return dataclasses.replace(good, probabilities=np.array([0.7]))
        if f == "modes":
            return JointPrediction(trajectories=np.concatenate([tr, tr]),
                                   probabilities=np.array([0.5, 0.5]))
        if f == "random":
            self._calls += 1
            return dataclasses.replace(good, trajectories=tr + 1e-3 * self._calls)
        if f == "order":
            return dataclasses.replace(good, trajectories=tr[:, ::-1], yaw=good.yaw[:, ::-1])
        if f == "frame":
            return dataclasses.replace(good, trajectories=tr - tr[:, :, :1])
        if f == "raises":
            raise RuntimeError("model exploded")
        if f == "mutates":
            snap.history.x[:] += 1.0
            return good
        if f == "drops":
            return dataclasses.replace(good, agent_valid=np.zeros(snap.num_agents, bool))
        if f == "type":
            return tr
        raise AssertionError(f)


class BadBatch(Predictor):
    """``predict`` is fine, ``predict_batch`` returns the snapshots' predictions reversed."""

    name = "bad-batch"

    def predict(self, snap):
        return _cv(snap)

    def predict_batch(self, snaps):
        return [self.predict(s) for s in snaps][::-1]


def test_baselines_pass():
    check_predictor(ConstantVelocityPredictor())
    check_predictor(CTRAPredictor())
    check_predictor("kinematic-ctra-v0")
    check_predictor(predictor_from_function(_cv, name="cv-fn"))


def test_default_scenes_cover_the_edge_cases():
    scenes = default_check_scenes()
    for s in scenes:
        s.validate()
    now = [s.trajectory.valid[:, s.current_step] for s in scenes]
    assert any((s.agents.types == "pedestrian").any() for s in scenes)
    assert any((~v).any() for v in now)  # someone absent at the current step
    # someone seen in the history but gone at the current step
    assert any(
        (s.trajectory.valid[:, : s.current_step].any(1) & ~v).any()
        for s, v in zip(scenes, now, strict=True)
    )
    assert any(s.lanes.num_lanelets == 0 for s in scenes)
    assert any(s.num_agents == 1 for s in scenes)


@pytest.mark.parametrize(
    "fault, field",
    [
        ("shape", "trajectories"),
        ("nan", "trajectories"),
        ("probabilities", "probabilities"),
        ("modes", "num_modes"),
        ("random", "trajectories"),
        ("order", "trajectories"),
        ("frame", "trajectories"),
        ("raises", "predict"),
        ("mutates", "snapshot.history.x"),
        ("drops", "agent_valid"),
        ("type", "predict"),
    ],
)
def test_broken_predictor_is_named_with_its_field(fault, field):
    p = Broken(fault)
    with pytest.raises(PredictorError) as info:
        check_predictor(p)
    err = info.value
    assert err.predictor == f"broken-{fault}"
    assert err.field == field
    assert f"broken-{fault}" in str(err) and field in str(err)
    assert err.case is not None


def test_predict_batch_must_agree_with_predict():
    with pytest.raises(PredictorError) as info:
        check_predictor(BadBatch())
    assert info.value.predictor == "bad-batch"
    assert info.value.field in ("trajectories", "agent_valid", "yaw")
    assert "predict_batch" in str(info.value)


def test_custom_scenes_are_used():
    # one agent entering late only: a predictor forecasting nobody passes (nothing to forecast)
    scene = synthetic_scene(num_agents=1, seed=5)
    check_predictor(ConstantVelocityPredictor(), scenes=[scene])
    with pytest.raises(PredictorError, match="trajectories"):
        check_predictor(Broken("nan"), scenes=[scene])


# ------------------------------------------------------------------ what plugin authors return


class _Duck:
    """Not a Predictor subclass, no predict_batch: the docs say an object with predict works."""

    num_modes = 1

    def predict(self, snap: Snapshot) -> JointPrediction:
        return _cv(snap)


def test_an_object_with_predict_only_is_checked_and_evaluated():
    from thomas_env.evaluation import RunOptions, evaluate
    from thomas_env.predictor import make_predictor, register_predictor

    check_predictor(_Duck())
    register_predictor("duck-test-v0", entry_point=_Duck, override=True)
    check_predictor("duck-test-v0")
    assert make_predictor("duck-test-v0").name == "duck-test-v0"
    scenes = [s for s in default_check_scenes() if s.future_steps >= 30][:2]
    res = evaluate(["duck-test-v0", _Duck()], scenes, run=RunOptions(progress=False))
    assert len(res.results) == 2


def test_agent_valid_given_as_a_list_and_nan_in_agents_not_forecast():
    class Partial(Predictor):
        num_modes = 1
        name = "partial"

        def predict(self, snap):
            good = _cv(snap)
            mask = [True] * snap.num_agents
            mask[-1] = False
            tr = good.trajectories.copy()
            tr[:, -1] = np.nan  # an agent not forecast "may hold anything"
            return dataclasses.replace(good, trajectories=tr, yaw=None, agent_valid=mask)

    snap_scenes = [s for s in default_check_scenes() if s.num_agents > 1][:2]
    check_predictor(Partial(), snap_scenes)  # list mask taken as an array; NaN == NaN there


def test_a_trajectory_that_is_not_an_array_says_so():
    tr = np.zeros((1, 2, 30, 2))
    pred = JointPrediction(trajectories=tr.tolist(), probabilities=np.ones(1))
    with pytest.raises(PredictorError, match="must be a numpy array, got builtins.list"):
        pred.validate()


def test_scored_agents_not_forecast_are_counted_and_noted(tmp_path, capsys):
    """A predictor that forecasts only some scored agents gets distance means over those
    alone (they count as misses): evaluate says how many, in the notes, the case records, the
    resumed run and on stderr, so that rows are not compared unawares."""
    from thomas_env.cli import main
    from thomas_env.data import load_scenes
    from thomas_env.evaluation import RunOptions, evaluate
    from thomas_env.predictor import register_predictor

    class FirstOnly(Predictor):
        num_modes = 1
        name = "first-only"

        def predict(self, snap):
            good = _cv(snap)
            mask = np.zeros(snap.num_agents, bool)
            mask[int(np.flatnonzero(snap.present)[0])] = True
            return dataclasses.replace(good, agent_valid=mask)

    scenes = load_scenes(None, split="val", max_cases=4)
    res = evaluate([FirstOnly(), ConstantVelocityPredictor()], scenes,
                   run=RunOptions(progress=False))
    part, full = res.results
    assert full.num_unforecast.sum() == 0 and "not forecast" not in full.notes.get("minADE", "")
    assert 0 < part.num_unforecast.sum() < part.num_targets.sum()
    assert "not forecast" in part.notes["minADE"] and "not forecast" in part.notes["minSFDE"]
    assert "not forecast" not in part.notes.get("SMR", "")
    recs = [r for r in res.case_records() if r["predictor"] == "first-only"]
    assert sum(r["unforecast"] for r in recs) == part.num_unforecast.sum()
    # a resumed run reads the counts back
    out = tmp_path / "run"
    evaluate([FirstOnly()], scenes, run=RunOptions(progress=False, out_dir=str(out)))
    again = evaluate([FirstOnly()], scenes, run=RunOptions(progress=False, out_dir=str(out),
                                                          resume=True))
    np.testing.assert_array_equal(again.results[0].num_unforecast, part.num_unforecast)
    register_predictor("first-only-test-v0", entry_point=FirstOnly, override=True)
    assert main(["evaluate", "-p", "first-only-test-v0", "--max-cases", "4",
                 "--no-progress"]) == 0
    assert "did not forecast" in capsys.readouterr().err


def test_probabilities_and_yaw_given_as_lists_are_taken_as_arrays():
    """They passed validate() and then failed inside the scoring and the env with an internal
    TypeError (-list, list[order])."""
    import thomas_env
    from thomas_env.datatypes import Snapshot
    from thomas_env.metrics import build_inputs, compute_metrics
    from thomas_env.testing.synthetic import synthetic_scene

    sc = synthetic_scene(num_agents=3, seed=4)
    snap = Snapshot.from_scene(sc)
    xy = np.repeat(snap.current_xy[None, :, None], snap.future_steps, axis=2)

    def predict(s):
        return JointPrediction(trajectories=np.repeat(s.current_xy[None, :, None],
                                                      s.future_steps, axis=2),
                               probabilities=[1.0],
                               yaw=np.zeros((1, s.num_agents, s.future_steps)).tolist())

    pred = predict(snap)
    pred.validate(snap.num_agents, snap.future_steps)
    assert isinstance(pred.probabilities, np.ndarray) and pred.yaw.dtype == np.float64
    assert np.array_equal(pred.sorted_by_probability().trajectories, xy)
    res = compute_metrics(build_inputs([sc], [pred]))
    assert bool(res["minADE"].valid[0])
    env = thomas_env.parallel_env(scenes=[sc], predictor=predict, max_steps=2)
    env.reset(seed=0)
    env.step({a: np.zeros(2, np.float32) for a in env.agents})
