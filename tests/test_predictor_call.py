"""The one checked predictor call (thomas_env.predictor.checked_predict_batch) and the
registry's refusal of bare predict functions."""

from __future__ import annotations

import numpy as np
import pytest

import thomas_env
from thomas_env.datatypes import JointPrediction, Snapshot
from thomas_env.errors import ConfigError, PredictorError
from thomas_env.predictor import checked_predict_batch, predictor_from_function, registry
from thomas_env.testing.synthetic import synthetic_scene


def _stay(snapshot):
    xy = np.repeat(snapshot.current_xy[None, :, None], snapshot.future_steps, axis=2)
    return JointPrediction(trajectories=xy, probabilities=np.ones(1))


def test_a_bare_function_is_refused_with_the_fix():
    with pytest.raises(ConfigError, match="predictor_from_function"):
        thomas_env.register_predictor("bare-stay-v0", entry_point=_stay)
    assert "bare-stay-v0" not in registry
    # a factory without required arguments is fine
    thomas_env.register_predictor("factory-stay-v0",
                                  entry_point=lambda: predictor_from_function(_stay))
    try:
        assert thomas_env.make_predictor("factory-stay-v0").predict
    finally:
        registry.pop("factory-stay-v0", None)


def test_a_bare_function_named_by_a_string_entry_point_is_refused_when_made():
    # the pyproject entry-point route is always a 'module:attr' string: the function is only
    # seen when imported, and was called as a factory (an internal TypeError)
    thomas_env.register_predictor("bare-str-v0", entry_point="tests.test_predictor_call:_stay")
    try:
        with pytest.raises(ConfigError, match="predictor_from_function"):
            thomas_env.make_predictor("bare-str-v0")
        thomas_env.register_predictor("obj-str-v0", entry_point="thomas_env.predictor:registry")
        with pytest.raises(ConfigError, match="is a dict, not a Predictor class or factory"):
            thomas_env.make_predictor("obj-str-v0")
    finally:
        registry.pop("bare-str-v0", None)
        registry.pop("obj-str-v0", None)


def test_a_predictor_instance_as_entry_point_is_refused():
    obj = predictor_from_function(_stay)
    with pytest.raises(ConfigError, match="instance: pass the class or a factory"):
        thomas_env.register_predictor("inst-stay-v0", entry_point=obj)
    assert "inst-stay-v0" not in registry


def _snaps(n=3):
    return [Snapshot.from_scene(synthetic_scene(num_agents=3, seed=i)) for i in range(n)]


def test_failures_name_the_case():
    snaps = _snaps()
    bad = snaps[1].scene_id

    def boom(snap):
        if snap.scene_id == bad:
            raise RuntimeError("kaput")
        return _stay(snap)

    p = predictor_from_function(boom, name="boom-v0")
    with pytest.raises(PredictorError, match="kaput") as e:
        checked_predict_batch(p, snaps)
    assert e.value.case == bad and e.value.predictor == "boom-v0"
    with pytest.raises(PredictorError, match="kaput") as e:
        checked_predict_batch(p, [snaps[1]], batch=False)
    assert e.value.case == bad and e.value.step == snaps[1].step


def test_return_type_count_and_shapes_are_checked():
    snaps = _snaps(2)
    wrong_type = predictor_from_function(lambda s: "x", name="str-v0")
    with pytest.raises(PredictorError, match="not a JointPrediction"):
        checked_predict_batch(wrong_type, snaps)

    class Short(thomas_env.Predictor):
        def predict_batch(self, snapshots):
            return [_stay(s) for s in snapshots][:1]

    with pytest.raises(PredictorError, match="1 predictions for 2 snapshots"):
        checked_predict_batch(Short(), snaps)

    def short_horizon(s):
        return JointPrediction(trajectories=np.zeros((1, s.num_agents, 5, 2)),
                               probabilities=np.ones(1))

    with pytest.raises(PredictorError) as e:
        checked_predict_batch(predictor_from_function(short_horizon), snaps)
    assert e.value.field == "trajectories"
    assert len(checked_predict_batch(predictor_from_function(_stay), snaps)) == 2
