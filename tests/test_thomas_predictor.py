"""THOMAS plugins: conformance, frames, bad input (checkpoints, oversize scenes, empty maps)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

import thomas_env
from predictors.common.checkpoint import save_checkpoint
from predictors.common.features import build_features, snapshot_frame
from predictors.thomas import (
    DEFAULT_CHECKPOINT,
    ThomasConfig,
    ThomasMarginalPredictor,
    ThomasPredictor,
    load_model,
)
from predictors.thomas.model import ARCH, VERSION, ThomasModel
from thomas_env.datatypes import LaneGraph, Snapshot, scene_frame
from thomas_env.errors import CheckpointError, PredictorError
from thomas_env.testing import check_predictor, synthetic_scene

pytestmark = pytest.mark.usefixtures("one_torch_thread")

TINY = ThomasConfig().replace(
    encoder={"hidden": 16, "heads": 2, "a2a_layers": 1, "lane_layers": 1},
    decoder={"hidden": 8},
    recombination={"hidden": 16, "heads": 2, "layers": 1},
    traj_hidden=32,
)


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return ThomasModel(TINY).eval()


@pytest.fixture
def ckpt(tmp_path, model):
    path = tmp_path / "tiny.pt"
    save_checkpoint(path, arch=ARCH, version=VERSION, config=TINY.to_dict(),
                    state_dict=model.state_dict())
    return path


@pytest.mark.parametrize("cls", [ThomasPredictor, ThomasMarginalPredictor])
def test_check_predictor_passes(cls, model):
    pred = cls(model=model)
    check_predictor(pred)
    assert pred.num_modes == 6


@pytest.mark.parametrize("pid", ["thomas-v0", "thomas-marginal-v0"])
def test_shipped_checkpoint_plugins(pid):
    if not DEFAULT_CHECKPOINT.is_file():
        pytest.skip(f"shipped checkpoint not built yet ({DEFAULT_CHECKPOINT})")
    cls = ThomasPredictor if pid == "thomas-v0" else ThomasMarginalPredictor
    thomas_env.register_predictor(pid, entry_point=f"predictors.thomas:{cls.__name__}")
    pred = thomas_env.make_predictor(pid)
    check_predictor(pred)
    assert DEFAULT_CHECKPOINT.stat().st_size < 8 * 2**20  # a few MB


def test_registered_plugin_loads_any_checkpoint_by_path(ckpt):
    thomas_env.register_predictor("thomas-tiny-test-v0",
                                  entry_point="predictors.thomas:ThomasPredictor", override=True)
    pred = thomas_env.make_predictor("thomas-tiny-test-v0", checkpoint=ckpt)
    assert pred.name == "thomas-tiny-test-v0"
    assert pred.model.cfg == TINY
    check_predictor(pred)


def test_forecasts_are_in_the_original_frame(model):
    scene = synthetic_scene(num_agents=6, seed=5)
    snap = Snapshot.from_scene(scene)
    # the scene frame follows the paper's barycentre rule
    fr = snapshot_frame(snap)
    ref = scene_frame(scene)
    assert fr.agent == ref.agent and np.allclose(fr.origin, ref.origin) and fr.yaw == ref.yaw
    pred = ThomasPredictor(model=model).predict(snap)
    ok = pred.valid_agents
    first = pred.trajectories[:, ok, 0]
    assert np.abs(first - snap.current_xy[ok][None]).max() < 5.0
    # moving the whole scene moves the forecast with it (features are frame-relative)
    shift = np.array([1000.0, -500.0])
    tr = snap.history
    moved_hist = dataclasses.replace(tr, x=np.where(tr.valid, tr.x + shift[0], 0.0),
                                     y=np.where(tr.valid, tr.y + shift[1], 0.0))
    lanes = snap.lanes
    moved_lanes = dataclasses.replace(
        lanes, centerlines=lanes.centerlines + shift,
        left_bounds=tuple(b + shift for b in lanes.left_bounds),
        right_bounds=tuple(b + shift for b in lanes.right_bounds))
    moved = dataclasses.replace(snap, history=moved_hist, lanes=moved_lanes)
    pm = ThomasPredictor(model=model).predict(moved)
    np.testing.assert_allclose(pm.trajectories[:, ok], pred.trajectories[:, ok] + shift, atol=1e-2)


def test_scene_without_lanelets_still_predicts(model):
    scene = dataclasses.replace(synthetic_scene(num_agents=4, seed=1), lanes=LaneGraph.empty())
    snap = Snapshot.from_scene(scene)
    feats = build_features(snap, TINY.features)
    assert feats.num_lanelets == 0 and (feats.lane_nbr == -1).all()
    for cls in (ThomasPredictor, ThomasMarginalPredictor):
        pred = cls(model=model).predict(snap)
        pred.validate(snap.num_agents, snap.future_steps)
        assert pred.valid_agents[snap.present].all()
        assert np.isfinite(pred.trajectories).all()


def test_scene_without_present_agents(model):
    snap = Snapshot.from_scene(synthetic_scene(num_agents=3, seed=0))
    gone = dataclasses.replace(snap, history=dataclasses.replace(
        snap.history, valid=np.zeros_like(snap.history.valid)))
    for cls in (ThomasPredictor, ThomasMarginalPredictor):
        alone = cls(model=model).predict(gone)
        alone.validate(3, 30)
        assert not alone.valid_agents.any()
        both = cls(model=model).predict_batch([gone, snap])
        assert not both[0].valid_agents.any() and both[1].valid_agents[snap.present].all()


def test_oversize_scene_is_split_with_a_warning_or_refused(model):
    snap = Snapshot.from_scene(synthetic_scene(num_agents=9, seed=3, late_entry=False))
    pred = ThomasPredictor(model=model, max_agents=4)
    with pytest.warns(UserWarning, match=r"9 present agents.*max_agents=4.*3 groups"):
        out = pred.predict(snap)
    out.validate(9, 30)
    assert out.valid_agents.all()  # nobody dropped
    assert out.num_modes == 6
    refuse = ThomasPredictor(model=model, max_agents=4, oversize="error")
    with pytest.raises(PredictorError, match=r"9 agents are present.*at most 4"):
        refuse.predict(snap)


def test_bad_snapshots_are_refused_or_adapted(model):
    scene = synthetic_scene(num_agents=4, num_steps=70, history_steps=20, seed=0)
    long_hist = Snapshot.from_scene(scene, history_steps=20, future_steps=30)
    ThomasPredictor(model=model).predict(long_hist).validate(4, 30)  # last 10 steps used
    too_far = Snapshot.from_scene(scene, history_steps=10, future_steps=50)
    with pytest.raises(PredictorError, match="predicts 30 steps, 50 were asked"):
        ThomasPredictor(model=model).predict(too_far)
    short = Snapshot.from_scene(scene, history_steps=10, future_steps=12)
    assert ThomasPredictor(model=model).predict(short).trajectories.shape[2] == 12


def test_checkpoint_of_another_architecture_or_version(tmp_path, model):
    p = tmp_path / "other.pt"
    save_checkpoint(p, arch="ilvm", version=VERSION, config=TINY.to_dict(),
                    state_dict=model.state_dict())
    with pytest.raises(CheckpointError, match=r"'arch' is 'ilvm', expected 'thomas'"):
        ThomasPredictor(checkpoint=p)
    save_checkpoint(p, arch=ARCH, version=VERSION + 7, config=TINY.to_dict(),
                    state_dict=model.state_dict())
    with pytest.raises(CheckpointError, match=rf"'version' is {VERSION + 7}, expected {VERSION}"):
        load_model(p)
    with pytest.raises(CheckpointError, match="not found"):
        load_model(tmp_path / "missing.pt")
    p.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a thomas-env checkpoint"):
        load_model(p)


def test_checkpoint_parameter_mismatch_names_parameter_and_shapes(tmp_path, model):
    sd = dict(model.state_dict())
    key = "decoder.scorer.head.weight"
    sd[key] = torch.zeros(1, 99)
    p = tmp_path / "bad.pt"
    save_checkpoint(p, arch=ARCH, version=VERSION, config=TINY.to_dict(), state_dict=sd)
    with pytest.raises(CheckpointError, match=rf"'{key}' has shape \(1, 99\), model expects "
                                              rf"\(1, 8\)"):
        load_model(p)
    del sd[key]
    save_checkpoint(p, arch=ARCH, version=VERSION, config=TINY.to_dict(), state_dict=sd)
    with pytest.raises(CheckpointError, match=rf"'{key}' missing"):
        load_model(p)
    sd = dict(model.state_dict())
    sd["decoder.extra.bias"] = torch.zeros(3)
    save_checkpoint(p, arch=ARCH, version=VERSION, config=TINY.to_dict(), state_dict=sd)
    with pytest.raises(CheckpointError, match=r"unexpected parameter 'decoder.extra.bias'"):
        load_model(p)
    bad_cfg = TINY.to_dict()
    bad_cfg["decoder"]["no_such_field"] = 1
    save_checkpoint(p, arch=ARCH, version=VERSION, config=bad_cfg, state_dict=model.state_dict())
    with pytest.raises(CheckpointError, match="no_such_field"):
        load_model(p)
