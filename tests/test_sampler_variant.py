"""Occupancy-aware sampler variant (``thomas-occupancy-aware-v0``, opt-in, not the paper's):
the default sampler is unchanged, the variant is valid, keeps the first picks and moves
secondary picks off other agents' most likely occupancy."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import thomas_env
from predictors.common.features import collate
from predictors.thomas import DEFAULT_CHECKPOINT, ThomasPredictor
from predictors.thomas.predictor import ThomasOccupancyAwarePredictor
from predictors.thomas.sampling import (
    OccupancyConfig,
    infer_occupancy,
    miss_extents,
    occupancy_weights,
    prior_paths,
    sample_endpoints,
)
from thomas_env.datatypes import Snapshot
from thomas_env.errors import ConfigError
from thomas_env.geometry.collision import circles_collide
from thomas_env.geometry.yaw import estimate_yaw
from thomas_env.testing import check_predictor

pytestmark = pytest.mark.usefixtures("one_torch_thread")

VARIANT = "thomas-occupancy-aware-v0"


def _need_checkpoint():
    if not DEFAULT_CHECKPOINT.is_file():
        pytest.skip(f"shipped checkpoint not built yet ({DEFAULT_CHECKPOINT})")


@pytest.fixture(scope="module")
def snaps():
    """A few bundled val cases, one or two per scenario."""
    from envkit import bundled_or_skip

    scenes = list(bundled_or_skip())
    pick = [0, 1, 150, 151, 300, 301, 450, 451]
    return [Snapshot.from_scene(scenes[i]) for i in pick if i < len(scenes)]


@pytest.fixture(scope="module")
def paper():
    _need_checkpoint()
    torch.set_num_threads(1)
    return thomas_env.make_predictor("thomas-v0")


def _same(pa, pb):
    for a, b in zip(pa, pb, strict=True):
        assert np.array_equal(a.trajectories, b.trajectories)
        assert np.array_equal(a.probabilities, b.probabilities)


# ------------------------------------------------------------------ default unchanged


def test_weight_none_and_ones_are_the_paper_sampler_bit_for_bit():
    rng = np.random.default_rng(3)
    c = torch.tensor(rng.uniform(-20, 20, (3, 500, 2)))
    m = torch.tensor(rng.uniform(0, 1, (3, 500)) ** 8)
    ext = miss_extents(torch.tensor([1.0, 6.0, 12.0], dtype=torch.float64))
    a = sample_endpoints(c, m, ext)
    b = sample_endpoints(c, m, ext, weight=torch.ones_like(m))
    for x, y in [(a.endpoints, b.endpoints), (a.mass, b.mass), (a.probabilities,
                                                               b.probabilities)]:
        assert torch.equal(x, y)
    with pytest.raises(ValueError):
        sample_endpoints(c, m, ext, weight=torch.zeros_like(m))


def test_default_predictor_is_unchanged(paper, snaps):
    ref = paper.predict_batch(snaps)
    _same(ref, ThomasPredictor().predict_batch(snaps))
    _same(ref, ThomasPredictor(sampler="mr").predict_batch(snaps))
    # and equal to the model's own inference (the code path before the option existed)
    feats = [_feat(paper, s) for s in snaps]
    with torch.no_grad():
        direct = paper.model.infer(collate(feats))
    for o, r in zip(paper._run(feats), direct, strict=True):
        assert np.array_equal(o.trajectories, r.trajectories)
        assert np.array_equal(o.probabilities, r.probabilities)
        assert np.array_equal(o.marginal_trajectories, r.marginal_trajectories)
    # a variant whose penalty is 1 changes nothing: the variant differs only by its weights
    _same(ref, ThomasOccupancyAwarePredictor(occupancy={"penalty": 1.0}).predict_batch(snaps))


def _feat(pred, snap):
    from predictors.common.features import build_features

    return build_features(snap, pred.features_cfg)


def test_bad_sampler_is_a_config_error():
    with pytest.raises(ConfigError, match="sampler"):
        ThomasPredictor(sampler="nope")
    with pytest.raises(ConfigError):
        OccupancyConfig(penalty=0.0)


# ------------------------------------------------------------------ the variant


def test_variant_predictions_are_valid_and_keep_first_picks(paper, snaps):
    var = thomas_env.make_predictor(VARIANT)
    assert var.name == VARIANT and var.sampler == "occupancy"
    preds = var.predict_batch(snaps)
    ref = paper.predict_batch(snaps)
    differ = 0
    for p, r in zip(preds, ref, strict=True):
        assert p.trajectories.shape == r.trajectories.shape
        assert np.isfinite(p.trajectories).all() and np.isfinite(p.probabilities).all()
        assert p.probabilities.shape == (6,) and (p.probabilities >= 0).all()
        assert abs(p.probabilities.sum() - 1.0) < 1e-6
        differ += not np.array_equal(p.trajectories, r.trajectories)
    assert differ > 0  # it does change something on these cases
    # first picks are the paper sampler's; the paper pass is the model's own sampler
    batch = collate([_feat(var, s) for s in snaps])
    _, s0, s1 = infer_occupancy(var.model, batch, return_samples=True)
    assert torch.equal(s1.endpoints[:, 0], s0.endpoints[:, 0])
    assert torch.equal(s1.mass[:, 0], s0.mass[:, 0])
    model = var.model
    with torch.no_grad():
        enc = model.encoder(batch)
        heat = model.heatmap(enc, batch, slice(0, min(32, batch.num_agents)))
        own = model.sample(heat, batch.speed[: min(32, batch.num_agents)])
    assert torch.equal(own.endpoints, s0.endpoints[: own.endpoints.shape[0]])
    assert not torch.equal(s1.endpoints[:, 1:], s0.endpoints[:, 1:])


def test_variant_passes_the_predictor_checks():
    _need_checkpoint()
    check_predictor(thomas_env.make_predictor(VARIANT))


def _blob(centre, peak, half=2.0, step=0.5):
    g = np.arange(-half, half + 1e-9, step)
    xy = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2) + centre
    d2 = ((xy - centre) ** 2).sum(-1)
    return xy, peak * np.exp(-d2 / 1.0)


def test_secondary_picks_move_off_another_agents_first_pick():
    """Agent A (origin, +x, 5 m/s) has its main mode ahead in its lane and a second mode on
    the next lane, where agent B (fast, from behind) will be at the horizon; a third, weaker
    mode is on the other side. The paper picks the colliding second mode second; the variant
    keeps the first pick and moves the second pick off B."""
    xs, ms = zip(_blob(np.array([15.0, 0.0]), 1.0), _blob(np.array([15.0, 3.5]), 0.6),
                 _blob(np.array([15.0, -3.5]), 0.3), strict=True)
    cells, mass = np.concatenate(xs), np.concatenate(ms)
    # B: left lane, 7 m/s, from x = -5 to x = 16 over 3 s: level with A's left-lane mode
    t = np.arange(1, 31) * 0.1
    b_xy = np.stack([-5.0 + 7.0 * t, np.full(30, 3.5)], -1)
    pose = np.array([[0.0, 0.0, 0.0], [-5.0, 3.5, 0.0]])
    occ_xy = np.stack([prior_paths(np.array([[15.0, 0.0]]), 5.0, 30)[0], b_xy])
    occ_yaw = estimate_yaw(occ_xy, pose[:, 2], pose[:, :2])
    length, width = np.array([4.5, 4.5]), np.array([1.8, 1.8])
    w = occupancy_weights(cells[None], mass[None], pose, np.array([5.0, 7.0]), length, width,
                          np.array([0, 0]), np.array([0]), occ_xy, occ_yaw)
    assert w.min() == OccupancyConfig().penalty and w.max() == 1.0
    c_t, m_t = torch.tensor(cells[None]), torch.tensor(mass[None])
    ext = miss_extents(torch.tensor([5.0], dtype=torch.float64))
    plain = sample_endpoints(c_t, m_t, ext, k=3)
    occ = sample_endpoints(c_t, m_t, ext, k=3, weight=torch.tensor(w))
    assert torch.equal(plain.endpoints[0, 0], occ.endpoints[0, 0])

    def collides(e):
        path = prior_paths(np.asarray(e)[None], 5.0, 30)[0]
        yaw = estimate_yaw(path, 0.0, np.zeros(2))
        return bool(circles_collide(path, yaw, 4.5, 1.8, b_xy, occ_yaw[1], 4.5, 1.8).any())

    assert abs(float(plain.endpoints[0, 1, 1]) - 3.5) < 1.0 and collides(plain.endpoints[0, 1])
    assert abs(float(occ.endpoints[0, 1, 1]) - 3.5) > 2.0
    assert not collides(occ.endpoints[0, 1])
    # the recorded masses are the heatmap's (unweighted) and stay normalised
    assert torch.allclose(occ.probabilities.sum(1), torch.ones(1, dtype=torch.float64))
    assert float(occ.mass[0, 1]) > 0


# ------------------------------------------------------------------ registry


def test_registry_lists_the_variant(capsys):
    import json

    from thomas_env.cli import main
    from thomas_env.predictor import BUILTINS

    spec = BUILTINS[VARIANT]
    assert spec.tables == () and spec.trainer is None
    assert spec.checkpoint == BUILTINS["thomas-v0"].checkpoint
    assert "not in the paper" in spec.description
    capsys.readouterr()
    assert main(["list", "--json"]) == 0
    rows = {r["id"]: r for r in json.loads(capsys.readouterr().out)}
    assert rows[VARIANT]["builtin"] is True and rows[VARIANT]["tables"] == []
