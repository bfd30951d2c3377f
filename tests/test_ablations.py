"""Table 2 ablations: collision-aware sampler, scalar marginal/joint losses, learned sampling,
plugin contracts and bad input."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from predictors.ablations.collision_aware import (  # noqa: E402
    CollisionAwareConfig,
    blocks,
    cell_headings,
    collision_aware_sample,
)
from predictors.ablations.learned_sampling import LearnedSamplingModel  # noqa: E402
from predictors.ablations.predictor import (  # noqa: E402
    CHECKPOINT_DIR,
    CollisionAwarePredictor,
    HeatmapLearnedJointPredictor,
    HeatmapLearnedMarginalPredictor,
    ScalarJointPredictor,
    ScalarMarginalPredictor,
)
from predictors.ablations.scalar import ScalarConfig, ScalarModel  # noqa: E402
from predictors.common.encoder import EncoderConfig  # noqa: E402
from predictors.common.endpoint import rank_pairing  # noqa: E402
from predictors.common.features import collate, training_features  # noqa: E402
from predictors.thomas.config import DecoderConfig, ThomasConfig  # noqa: E402
from predictors.thomas.model import ThomasModel  # noqa: E402
from predictors.thomas.sampling import sample_endpoints  # noqa: E402
from thomas_env.errors import CheckpointError, ConfigError  # noqa: E402
from thomas_env.testing import check_predictor  # noqa: E402
from thomas_env.testing.synthetic import synthetic_scene  # noqa: E402

ENC = EncoderConfig(hidden=16, heads=2, lane_layers=1, a2a_layers=1)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


# ------------------------------------------------------------------ collision-aware sampler


def crowded_heatmaps(seed: int = 0, n: int = 4):
    """``n`` agents close together whose heatmaps all peak on the same few scene points."""
    rng = np.random.default_rng(seed)
    pose = np.zeros((n, 3))
    pose[:, 0] = rng.uniform(-12, 0, n)
    pose[:, 1] = rng.choice([0.0, 3.5], n) + rng.normal(0, 0.3, n)
    pose[:, 2] = rng.normal(0, 0.05, n)
    gx, gy = np.meshgrid(np.arange(-6.0, 40.0, 1.0), np.arange(-6.0, 8.0, 1.0))
    cells = np.stack([gx.ravel(), gy.ravel()], -1)  # agent frame
    peaks = np.array([[25.0, 0.5], [22.0, 3.5], [30.0, 1.5]])  # scene frame
    centres = np.broadcast_to(cells, (n, *cells.shape)).copy()
    mass = np.zeros((n, len(cells)))
    for a in range(n):
        c, s = np.cos(pose[a, 2]), np.sin(pose[a, 2])
        xy = np.stack([c * cells[:, 0] - s * cells[:, 1] + pose[a, 0],
                       s * cells[:, 0] + c * cells[:, 1] + pose[a, 1]], -1)
        for w, pk in zip(rng.uniform(0.5, 1.0, 3), peaks, strict=True):
            mass[a] += w * np.exp(-((xy - pk) ** 2).sum(-1) / (2 * 1.5**2))
    length = rng.uniform(4.0, 5.0, n)
    width = rng.uniform(1.7, 2.0, n)
    ext = np.stack([np.full(n, 1.5), np.full(n, 1.0)], -1)  # miss box (lon, lat) [m]
    return centres, mass, ext, pose, length, width


@pytest.mark.parametrize("cross", ["footprint", "disk"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_no_two_endpoints_of_a_mode_inside_each_others_area(cross, seed):
    centres, mass, ext, pose, length, width = crowded_heatmaps(seed)
    cfg = CollisionAwareConfig(cross_area=cross, radius=3.0)
    s = collision_aware_sample(centres, mass, ext, pose, length, width, k=6, config=cfg,
                               max_cells=None, max_candidates=None)
    n = len(pose)
    assert not s.unblocked.any()  # mass is left everywhere: the guarantee applies
    for k in range(6):
        for a in range(n):
            for b in range(n):
                if a == b:
                    continue
                hit = blocks(cfg, s.endpoints_scene[a, k], s.headings[a, k], length[a],
                             width[a], s.endpoints_scene[b, k][None], np.array([s.headings[b, k]]),
                             np.array([length[b]]), np.array([width[b]]))
                assert not hit[0], (k, a, b)


def test_plain_sampling_collides_on_the_same_heatmaps():
    # the test above is not vacuous: without the cross-agent zeroing endpoints do collide
    cfg = CollisionAwareConfig()
    hits = 0
    for seed in range(3):
        centres, mass, ext, pose, length, width = crowded_heatmaps(seed)
        plain = sample_endpoints(torch.as_tensor(centres), torch.as_tensor(mass),
                                 torch.as_tensor(ext), k=6, max_cells=None,
                                 max_candidates=None).endpoints.numpy()
        c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
        scene = np.stack([c[:, None] * plain[..., 0] - s[:, None] * plain[..., 1] + pose[:, None, 0],
                          s[:, None] * plain[..., 0] + c[:, None] * plain[..., 1] + pose[:, None, 1]],
                         -1)
        yaw = cell_headings(plain, pose[:, 2], cfg.heading_min_dist)
        for k in range(6):
            for a in range(len(pose)):
                for b in range(a + 1, len(pose)):
                    hits += bool(blocks(cfg, scene[a, k], yaw[a, k], length[a], width[a],
                                        scene[b, k][None], yaw[b, k][None], length[b][None],
                                        width[b][None])[0])
    assert hits > 0


def test_first_agent_samples_as_the_plain_sampler_and_own_areas_are_kept():
    centres, mass, ext, pose, length, width = crowded_heatmaps(0)
    s = collision_aware_sample(centres, mass, ext, pose, length, width, k=6,
                               max_cells=None, max_candidates=None)
    plain = sample_endpoints(torch.as_tensor(centres), torch.as_tensor(mass),
                             torch.as_tensor(ext), k=6, max_cells=None, max_candidates=None)
    # agent 0 picks first in every mode: nothing blocks it
    assert np.allclose(s.endpoints[0], plain.endpoints[0].numpy())
    # every agent: no pick inside an earlier own miss area (the plain sampler's rule)
    for a in range(len(pose)):
        for i in range(6):
            for j in range(i):
                d = np.abs(s.endpoints[a, i] - s.endpoints[a, j])
                assert not (d[0] <= ext[a, 0] and d[1] <= ext[a, 1]), (a, i, j)
    assert np.allclose(s.probabilities.sum(1), 1.0)
    assert (s.mass[:, 0] > 0).all()


def test_fully_blocked_agent_falls_back_and_says_so():
    # two agents at the same place with one-cell heatmaps on the same spot
    centres = np.zeros((2, 1, 2))
    centres[:, 0] = [20.0, 0.0]
    mass = np.ones((2, 1))
    pose = np.zeros((2, 3))
    s = collision_aware_sample(centres, mass, np.ones((2, 2)), pose, np.full(2, 4.5),
                               np.full(2, 1.8), k=2)
    assert not s.unblocked[0].any()
    assert s.unblocked[1].all()
    assert np.isfinite(s.endpoints).all()


def test_collision_aware_config_validates():
    with pytest.raises(ConfigError):
        CollisionAwareConfig(cross_area="square")
    with pytest.raises(ConfigError):
        CollisionAwareConfig(radius=0.0)


# ------------------------------------------------------------------ scalar head losses


def _batch(features, n=3, agents=5, seed=0):
    rng = np.random.default_rng(seed)
    scenes = [synthetic_scene(num_agents=agents, seed=i) for i in range(n)]
    return collate([training_features(s, features, rng) for s in scenes])


@pytest.mark.parametrize("objective", ["marginal", "joint"])
def test_scalar_losses_are_marginal_or_scene_winner_takes_all(objective):
    torch.manual_seed(0)
    cfg = ScalarConfig(encoder=ENC, objective=objective, head_hidden=32, traj_hidden=32)
    model = ScalarModel(cfg)
    batch = _batch(cfg.features)
    _, logs = model.loss(batch)
    with torch.no_grad():
        enc = model.encoder(batch)
        ep, _ = model.endpoints(enc.agent, batch.speed)
    sel = batch.loss_mask
    d = torch.sqrt(((ep[sel] - batch.fut[sel, -1][:, None]) ** 2).sum(-1) + 1e-6)
    if objective == "marginal":
        expect = d.min(1).values.mean()
    else:
        scene = batch.agent_scene[sel]
        expect = torch.stack([d[scene == b].mean(0).min() for b in scene.unique()]).mean()
    assert logs["reg"] == pytest.approx(float(expect), rel=1e-5)


def test_rank_pairing_sorts_each_agent_by_its_own_probability():
    batch = _batch(ScalarConfig().features, n=2, agents=3)
    na = batch.num_agents
    ep = torch.arange(na * 3 * 2, dtype=torch.float32).view(na, 3, 2)
    logits = torch.randn(na, 3)
    sep, sp, scene_p = rank_pairing(ep, logits, batch)
    p = torch.softmax(logits, -1)
    for i in range(na):
        order = torch.argsort(p[i], descending=True)
        assert torch.equal(sep[i], ep[i, order])
        assert (sp[i, :-1] >= sp[i, 1:]).all()
    assert torch.allclose(scene_p.sum(-1), torch.ones(batch.num_scenes))


def test_scalar_plugins_reject_the_other_objective(tmp_path):
    from predictors.common.checkpoint import save_checkpoint
    from predictors.common.endpoint import config_to_dict

    cfg = ScalarConfig(encoder=ENC, objective="joint", head_hidden=32, traj_hidden=32)
    model = ScalarModel(cfg)
    path = tmp_path / "joint.pt"
    save_checkpoint(path, arch=ScalarModel.arch, version=ScalarModel.version,
                    config=config_to_dict(cfg), state_dict=model.state_dict())
    ScalarJointPredictor(path)  # loads
    with pytest.raises(CheckpointError, match="objective"):
        ScalarMarginalPredictor(path)
    check_predictor(ScalarJointPredictor(model=model))


# ------------------------------------------------------------------ learned sampling

TINY_THOMAS = ThomasConfig(encoder=ENC, decoder=DecoderConfig(hidden=16, heads=2, attn_layers=1),
                           traj_hidden=32)


@pytest.mark.parametrize("objective", ["marginal", "joint"])
def test_learned_sampling_trains_only_the_sampler(objective):
    torch.manual_seed(0)
    thomas = ThomasModel(TINY_THOMAS)
    model = LearnedSamplingModel.from_thomas(thomas, objective=objective, hidden=16, heads=2)
    batch = _batch(TINY_THOMAS.features, n=2)
    loss, logs = model.loss(batch)
    loss.backward()
    assert all(p.grad is None for p in model.thomas.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.sampler.parameters())
    model.train()
    assert not model.thomas.training  # frozen backbone stays in eval mode
    outs = model.eval().infer(batch)
    assert all(o.trajectories.shape[0] == 6 for o in outs)
    for k, v in thomas.state_dict().items():
        assert torch.equal(model.thomas.state_dict()[k], v)


# ------------------------------------------------------------------ shipped plugins

SHIPPED = [
    (ScalarMarginalPredictor, "scalar-marginal-v0"),
    (ScalarJointPredictor, "scalar-joint-v0"),
    (HeatmapLearnedMarginalPredictor, "heatmap-learned-marginal-v0"),
    (HeatmapLearnedJointPredictor, "heatmap-learned-joint-v0"),
]


@pytest.mark.parametrize(("cls", "pid"), SHIPPED)
def test_shipped_ablations_pass_check_predictor(cls, pid):
    path = CHECKPOINT_DIR / f"{pid}.pt"
    assert path.is_file(), f"shipped checkpoint missing: {path}"
    p = cls()
    assert p.num_modes == 6
    check_predictor(p)


def test_collision_aware_plugin_passes_check_predictor():
    from predictors.thomas.predictor import DEFAULT_CHECKPOINT

    if not DEFAULT_CHECKPOINT.is_file():
        pytest.skip(f"THOMAS checkpoint not shipped yet ({DEFAULT_CHECKPOINT})")
    p = CollisionAwarePredictor()
    assert p.num_modes == 6
    check_predictor(p)


def test_collision_aware_plugin_on_an_untrained_model_and_bad_input(tmp_path):
    torch.manual_seed(0)
    p = CollisionAwarePredictor(model=ThomasModel(TINY_THOMAS))
    from thomas_env.datatypes import LaneGraph, Snapshot

    scene = dataclasses.replace(synthetic_scene(num_agents=4, seed=3), lanes=LaneGraph.empty())
    pred = p.predict(Snapshot.from_scene(scene))  # empty map: still predicts
    pred.validate(4, 30)
    with pytest.raises(CheckpointError):
        CollisionAwarePredictor(tmp_path / "missing.pt")
    with pytest.raises(ConfigError):
        CollisionAwarePredictor(model=ThomasModel(TINY_THOMAS), oversize="truncate")
