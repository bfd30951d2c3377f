"""Hierarchical heatmap decoder: point counts, refinement geometry, teacher forcing, focal loss,
dense variant; recombination: convex combination (soft) and exact selection (hard)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from predictors.common.features import build_features, collate
from predictors.thomas.config import DecoderConfig, ThomasConfig
from predictors.thomas.layers import Recombination, combine, lane_point_features
from predictors.thomas.model import HeatmapDecoder, ThomasModel, focal_loss
from thomas_env.datatypes import Snapshot
from thomas_env.errors import ConfigError
from thomas_env.testing import synthetic_scene

pytestmark = pytest.mark.usefixtures("one_torch_thread")

D = 16


def _decoder(cfg: DecoderConfig | None = None) -> HeatmapDecoder:
    torch.manual_seed(0)
    cfg = cfg or DecoderConfig(hidden=8, lane_geometry=False)
    return HeatmapDecoder(D, D, cfg).eval()


def _inputs(n=3, k=5):
    g = torch.Generator().manual_seed(1)
    agent = torch.randn(n, D, generator=g)
    ctx = torch.randn(n, k, D, generator=g)
    mask = torch.ones(n, k, dtype=torch.bool)
    anchor = torch.tensor([[[10.0, 0.0]]] * n)  # (N, 1, 2) constant-velocity endpoints
    return agent, ctx, mask, anchor


def test_paper_settings_evaluate_1856_points_per_agent():
    cfg = DecoderConfig()  # the paper's: 192 m, 8 m, f = 4, (16, 64)
    assert cfg.points_per_level() == (576, 256, 1024)
    assert cfg.points_evaluated() == 1856
    assert cfg.dense_points == 147456
    assert cfg.final_resolution == 0.5
    dec = _decoder()
    with torch.no_grad():
        heat = dec(*_inputs())
    assert heat.points_evaluated == 1856
    assert [lv.logits.shape[1] for lv in heat.levels] == [576, 256, 1024]
    assert [lv.resolution for lv in heat.levels] == [8.0, 2.0, 0.5]
    centres, mass = heat.final_cells()
    assert centres.shape == (3, 576 - 16 + 256 - 64 + 1024, 2)
    assert (mass >= 0).all()


def test_refinement_counts_are_configurable():
    dec = _decoder()
    with torch.no_grad():
        for n2 in (2, 16, 128):
            heat = dec(*_inputs(), refine=(16, n2))
            assert heat.points_evaluated == 576 + 256 + 16 * n2
    with pytest.raises(ConfigError, match="refine"):
        DecoderConfig(refine=(16, 300))  # only 256 cells exist at the 2 m level


def test_refined_cells_are_children_of_the_best_parents():
    dec = _decoder()
    with torch.no_grad():
        heat = dec(*_inputs(n=2))
    for parent, child in zip(heat.levels[:-1], heat.levels[1:], strict=True):
        for a in range(2):
            chosen = parent.ij[a][parent.refined[a]]
            # the refined cells are the top-N of the parent level
            top = torch.topk(parent.logits[a], int(parent.refined[a].sum())).indices
            assert set(map(tuple, parent.ij[a][top].tolist())) == set(map(tuple, chosen.tolist()))
            # every child lies inside one chosen parent, 4 x 4 children per parent
            par_of_child = torch.div(child.ij[a], 4, rounding_mode="floor")
            assert set(map(tuple, par_of_child.tolist())) == set(map(tuple, chosen.tolist()))
            inside = (child.xy[a][:, None] - parent.xy[a][parent.refined[a]][None]).abs()
            assert (inside.max(-1).values <= parent.resolution / 2 + 1e-5).any(1).all()


def test_teacher_forcing_refines_the_ground_truth_cell():
    dec = _decoder()
    gt = torch.tensor([[-80.3, 70.1], [45.2, -3.3], [0.1, 0.2]])
    with torch.no_grad():
        heat = dec(*_inputs(), gt=gt)
    last = heat.levels[-1]
    for a in range(3):
        d = (last.xy[a] - gt[a]).abs().max(-1).values
        assert d.min() <= 0.25 + 1e-5  # the 0.5 m cell containing the endpoint was scored
    loss = dec.loss(heat, gt)
    assert loss.shape == (3,) and torch.isfinite(loss).all()


def test_focal_loss_prefers_a_peak_at_the_target():
    target = torch.tensor([[0.1, 1.0, 0.1, 0.0]])
    pos = torch.tensor([[False, True, False, False]])
    good = torch.tensor([[-3.0, 3.0, -3.0, -6.0]])
    bad = torch.tensor([[3.0, -3.0, -3.0, 3.0]])
    for red in ("mean", "sum"):
        assert focal_loss(good, target, pos, red) < focal_loss(bad, target, pos, red)
    assert focal_loss(good, target, pos, "sum") == pytest.approx(
        4 * focal_loss(good, target, pos, "mean"))


def test_dense_variant_scores_every_final_point_with_the_same_layers():
    cfg = DecoderConfig(range_m=32.0, coarse_res=8.0, refine=(4, 8), hidden=8, dense_chunk=100,
                        lane_geometry=False)
    dec = _decoder(cfg)
    args = _inputs(n=2)
    with torch.no_grad():
        dense = dec.dense(*args)
        hier = dec(*args)
    assert dense.points_evaluated == cfg.dense_points == 64 * 64
    # the same point at the same level gets the same score in both variants
    last = hier.levels[-1]
    flat = dense.levels[0]
    for a in range(2):
        idx = last.ij[a, :, 1] * 64 + last.ij[a, :, 0]
        torch.testing.assert_close(flat.logits[a, idx], last.logits[a], atol=1e-5, rtol=0)


def _recomb_inputs(b=2, a=3, k=6, seed=0):
    g = torch.Generator().manual_seed(seed)
    ep = torch.randn(b, a, k, 2, generator=g) * 20
    prob = torch.softmax(torch.randn(b, a, k, generator=g), -1)
    agent = torch.randn(b, a, D, generator=g)
    mask = torch.ones(b, a, dtype=torch.bool)
    mask[1, 2] = False
    return ep, prob, agent, mask


def test_recombination_soft_output_is_a_convex_combination():
    torch.manual_seed(0)
    rec = Recombination(D, modes=6, hidden=16, heads=2, layers=2, pos_scale=50.0)
    ep, prob, agent, mask = _recomb_inputs()
    scores, logits = rec(ep, ep, prob, agent, mask)
    assert scores.shape == (2, 6, 3, 6) and logits.shape == (2, 6)
    comb, w = combine(scores, ep)
    assert (w >= 0).all()
    torch.testing.assert_close(w.sum(-1), torch.ones(2, 6, 3))
    torch.testing.assert_close(comb, torch.einsum("blak,bakc->blac", w, ep))
    # inside the bounding box of each agent's samples (a convex combination)
    lo, hi = ep.min(2).values[:, None], ep.max(2).values[:, None]
    assert ((comb >= lo - 1e-4) & (comb <= hi + 1e-4)).all()
    # differentiable: training signal reaches the scene-mode embeddings
    comb.sum().backward()
    assert rec.scene.grad is not None and rec.scene.grad.abs().sum() > 0


def test_recombination_hard_selection_returns_one_input_endpoint():
    torch.manual_seed(0)
    rec = Recombination(D, modes=6, hidden=16, heads=2, layers=1, pos_scale=50.0)
    ep, prob, agent, mask = _recomb_inputs(seed=3)
    with torch.no_grad():
        scores, _ = rec(ep, ep, prob, agent, mask)
    comb, w = combine(scores, ep, hard=True)
    assert set(w.unique().tolist()) <= {0.0, 1.0}
    torch.testing.assert_close(w.sum(-1), torch.ones(2, 6, 3))
    for b in range(2):
        for m in range(6):
            for a in range(3):
                dist = (ep[b, a] - comb[b, m, a]).abs().sum(-1)
                assert dist.min() == 0.0  # exactly one of the samples


def test_model_hard_and_soft_inference_and_marginal_pairing():
    cfg = ThomasConfig().replace(encoder={"hidden": 16, "heads": 2, "a2a_layers": 1},
                                 decoder={"hidden": 8}, recombination={"hidden": 16, "heads": 2})
    torch.manual_seed(0)
    model = ThomasModel(cfg).eval()
    snap = Snapshot.from_scene(synthetic_scene(num_agents=5, seed=2))
    batch = collate([build_features(snap, cfg.features)])
    soft = model.infer(batch)[0]
    hard = model.infer(batch, hard=True)[0]
    marg = model.infer(batch, joint=False)[0]
    assert soft.trajectories.shape == (6, 4, 30, 2)  # 4 present agents
    # hard selection: every scene mode's endpoint is one of the agent's K samples
    ends = marg.marginal_trajectories[:, :, -1]  # (A, K, 2)
    for m in range(6):
        d = np.abs(ends - hard.trajectories[m, :, -1][:, None]).sum(-1).min(1)
        assert np.all(d < 1e-4)
    # the marginal variant pairs the samples by rank: mode k = every agent's k-th sample
    np.testing.assert_allclose(marg.trajectories, marg.marginal_trajectories.transpose(1, 0, 2, 3))
    assert marg.probabilities.sum() == pytest.approx(1.0)


def test_lane_geometry_features():
    # two lanes along +x (y = 0 and y = 3.5), the first cut in two segments
    starts = torch.tensor([[[0.0, 0.0], [10.0, 0.0], [0.0, 3.5]]])
    dirs = torch.tensor([[[1.0, 0.0], [1.0, 0.0], [1.0, 0.0]]])
    length = torch.tensor([[10.0, 0.0, 10.0]])
    mask = torch.ones(1, 3, dtype=torch.bool)
    pts = torch.tensor([[[5.0, 1.0], [5.0, 2.5], [12.0, 0.0], [-3.0, 0.0]]])
    f = lane_point_features(pts, starts, dirs, length, mask, scale=1.0)
    torch.testing.assert_close(f[0, :, 0], torch.tensor([1.0, 1.0, 2.0, 3.0]))  # distances
    torch.testing.assert_close(f[0, :, 1], torch.tensor([1.0, -1.0, 0.0, 0.0]))  # left > 0
    torch.testing.assert_close(f[0, :, 3:], torch.tensor([[1.0, 0.0]] * 4))
    empty = lane_point_features(pts, starts[:, :0], dirs[:, :0], length[:, :0], mask[:, :0])
    assert torch.isfinite(empty).all() and (empty[..., 1:] == 0).all()


@pytest.mark.parametrize("origin", ["corner", "agent"])
def test_grid_origin_places_the_agent_on_a_corner_or_a_final_cell_centre(origin):
    cfg = DecoderConfig(hidden=8, lane_geometry=False, grid_origin=origin)
    dec = _decoder(cfg)
    last = cfg.levels - 1
    ij, ok = dec.cell_of(torch.zeros(1, 2), last)
    assert bool(ok.all())
    centre = dec.centres(ij, last)[0]
    if origin == "corner":  # the paper-implicit layout: the agent on a cell corner
        assert cfg.grid_low == -96.0
        np.testing.assert_allclose(centre.numpy(), [0.25, 0.25])
    else:  # shifted by half a final cell: the agent's position is a cell centre
        assert cfg.grid_low == -96.0 + 0.25
        np.testing.assert_allclose(centre.numpy(), [0.0, 0.0], atol=1e-6)
    # cell_of inverts centres at every level, and the children of a cell lie inside it
    for level in range(cfg.levels):
        r = cfg.resolution(level)
        ij = torch.tensor([[0, 0], [3, 7], [cfg.cells_per_side(level) - 1] * 2])
        back, inside = dec.cell_of(dec.centres(ij, level), level)
        assert torch.equal(back, ij) and bool(inside.all())
        if level < last:
            kids = ij[:, None] * cfg.factor + dec.child[None]
            off = dec.centres(kids, level + 1) - dec.centres(ij, level)[:, None]
            assert float(off.abs().max()) < r / 2
    # the whole square spans W, starting at grid_low
    lo = dec.centres(torch.zeros(1, 2, dtype=torch.long), 0)[0] - cfg.resolution(0) / 2
    np.testing.assert_allclose(lo.numpy(), [cfg.grid_low] * 2)


def test_shipped_thomas_checkpoints_keep_the_corner_grid():
    from predictors.thomas.predictor import ThomasPredictor

    assert DecoderConfig().grid_origin == "corner"
    p = ThomasPredictor()
    assert p.model.cfg.decoder.grid_origin == "corner"
    with pytest.raises(ConfigError, match="grid_origin"):
        DecoderConfig(grid_origin="middle")
