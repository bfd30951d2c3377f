"""THOMAS training: a tiny overfit run drives the loss down; seeded runs are reproducible and a
resumed run equals the uninterrupted one; the training sample follows the paper's recipe."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from predictors.common.features import collate, training_features
from predictors.common.training import TrainConfig, _same_config
from predictors.thomas.config import ThomasConfig
from predictors.thomas.model import ThomasModel
from predictors.thomas.train import strip_checkpoint, train
from thomas_env.errors import CheckpointError
from thomas_env.testing import synthetic_scene

pytestmark = pytest.mark.usefixtures("one_torch_thread")

TINY = ThomasConfig().replace(
    encoder={"hidden": 16, "heads": 2, "a2a_layers": 1, "lane_layers": 1},
    decoder={"hidden": 16, "refine": (8, 16)},
    recombination={"hidden": 16, "heads": 2, "layers": 1},
    traj_hidden=32,
)


@pytest.fixture(scope="module")
def scenes():
    return [synthetic_scene(num_agents=5, seed=i) for i in range(3)]


def _quiet(_msg):
    pass


def test_tiny_overfit_drives_the_training_loss_down(scenes):
    torch.manual_seed(0)
    model = ThomasModel(TINY)
    rng = np.random.default_rng(0)
    batch = collate([training_features(s, TINY.features, rng) for s in scenes])
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    first = None
    for _ in range(40):
        loss, logs = model.loss(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        first = first if first is not None else logs
    _, last = model.loss(batch)
    assert last["loss"] < 0.6 * first["loss"]
    assert last["heat"] < 0.5 * first["heat"]  # the heatmap peaks at the logged endpoints
    assert last["traj"] < 0.5 * first["traj"]  # the trajectory MLP fits the logged paths


def test_training_sample_follows_the_recipe(scenes):
    scene = synthetic_scene(num_agents=14, seed=7, late_entry=False)
    refs, counts = set(), set()
    for seed in range(12):
        f = training_features(scene, TINY.features, np.random.default_rng(seed), max_agents=8)
        counts.add(int(f.loss_mask.sum()))
        refs.add(f.frame.agent)
        assert f.fut_valid[f.loss_mask, -1].all()  # only agents with a logged horizon
    assert counts == {8}  # at most 8 predicted agents, drawn at random
    assert len(refs) > 3  # random reference agent


def test_seeded_training_is_reproducible_and_resumable(tmp_path, scenes):
    kw = {"batch_size": 2, "threads": 1, "progress": False, "log": _quiet, "config": TINY,
          "seed": 3}
    a = train(scenes, epochs=2, out=tmp_path / "a.pt", **kw)
    train(scenes, epochs=1, out=tmp_path / "b.pt", **kw)  # interrupted after epoch 1
    c = train(scenes, epochs=2, out=tmp_path / "c.pt", resume=tmp_path / "b.pt", **kw)
    assert a["epochs"] == 2 and c["epochs"] == 2
    sa = torch.load(tmp_path / "a.pt", weights_only=True)["state_dict"]
    sc = torch.load(tmp_path / "c.pt", weights_only=True)["state_dict"]
    for key in sa:
        assert torch.equal(sa[key], sc[key]), key
    assert a["history"][-1]["loss"] == pytest.approx(c["history"][-1]["loss"], rel=0, abs=0)
    # the shipped form has no optimizer state and cannot be resumed
    small = strip_checkpoint(tmp_path / "a.pt", tmp_path / "small.pt")
    assert small.stat().st_size < (tmp_path / "a.pt").stat().st_size
    with pytest.raises(CheckpointError, match="train_state"):
        train(scenes, epochs=3, resume=small, **kw)


def test_resume_with_another_config_names_the_key(tmp_path, scenes):
    with pytest.raises(CheckpointError, match=r"config 'decoder.hidden' is 16 .* 32"):
        _same_config(TINY.to_dict(), TINY.replace(decoder={"hidden": 32}).to_dict(), "ck.pt")
    kw = {"batch_size": 2, "threads": 1, "progress": False, "log": _quiet}
    train(scenes[:1], epochs=1, out=tmp_path / "a.pt", config=TINY, **kw)
    with pytest.raises(CheckpointError, match=r"config 'decoder.hidden' is 16 .* 32"):
        train(scenes[:1], epochs=2, resume=tmp_path / "a.pt",
              config=TINY.replace(decoder={"hidden": 32}), **kw)


def test_learning_rate_halves_at_the_paper_epochs():
    assert TrainConfig(epochs=16).milestones() == [3, 6, 9, 13]
    assert TrainConfig(epochs=8).milestones() == [2, 3, 4, 6]
    cfg = TrainConfig(epochs=16, lr=1e-3)
    assert [cfg.lr_at(e) for e in (0, 2, 3, 5, 6, 13, 15)] == [
        1e-3, 1e-3, 5e-4, 5e-4, 2.5e-4, 6.25e-5, 6.25e-5]
