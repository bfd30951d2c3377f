"""MR-optimal endpoint sampler: exact greedy oracle, the no-overlap guarantee, disk areas."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from predictors.thomas.sampling import miss_extents, sample_endpoints

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _inside_np(c, pts, ext, area):
    d = np.abs(pts - c)
    if area == "box":
        return (d[:, 0] <= ext[0]) & (d[:, 1] <= ext[1])
    return (d**2).sum(-1) <= ext[0] ** 2


def _oracle(centres, mass, ext, k, area):
    """Brute-force greedy: every cell is a candidate, O(P^2) per round."""
    m = mass.copy()
    picks, got = [], []
    covered = np.zeros(len(m), bool)
    for _ in range(k):
        scores = np.array([m[_inside_np(c, centres, ext, area)].sum() for c in centres])
        scores[covered] = -1.0
        i = int(np.argmax(scores))
        picks.append(centres[i])
        got.append(scores[i])
        hit = _inside_np(centres[i], centres, ext, area)
        m[hit] = 0.0
        covered |= hit
    return np.array(picks), np.array(got)


def _random_heatmap(rng, n_agents, p):
    """Cells on a 0.5 m lattice around a few Gaussian blobs (like a refined heatmap)."""
    centres = np.zeros((n_agents, p, 2))
    mass = np.zeros((n_agents, p))
    for a in range(n_agents):
        blobs = rng.normal(0, 8, size=(rng.integers(1, 5), 2))
        pts = blobs[rng.integers(0, len(blobs), p)] + rng.normal(0, 2.0, (p, 2))
        pts = np.round(pts * 2) / 2 + 0.25
        pts = np.unique(pts, axis=0)
        extra = rng.uniform(-90, 90, size=(p - len(pts), 2))  # far, low-mass cells
        pts = np.concatenate([pts, extra])
        d = np.min([np.hypot(*(pts - b).T) for b in blobs], axis=0)
        val = np.exp(-(d**2) / 8.0) * rng.uniform(0.5, 1.0, p) + rng.uniform(0, 1e-3, p)
        centres[a], mass[a] = pts, val
    return centres, mass


@pytest.mark.parametrize("area", ["box", "disk"])
def test_matches_brute_force_greedy(area):
    rng = np.random.default_rng(0)
    c, m = _random_heatmap(rng, 4, 150)
    speed = np.array([0.5, 5.0, 12.0, 8.0])
    ext = miss_extents(torch.tensor(speed)).numpy() if area == "box" else np.full((4, 1), 2.0)
    out = sample_endpoints(torch.tensor(c), torch.tensor(m), torch.tensor(ext), k=6, area=area,
                           max_cells=None, max_candidates=None)
    for a in range(4):
        ref_pts, ref_got = _oracle(c[a], m[a], ext[a], 6, area)
        np.testing.assert_allclose(out.endpoints[a].numpy(), ref_pts, atol=1e-9)
        np.testing.assert_allclose(out.mass[a].numpy(), ref_got, atol=1e-9)
        assert out.probabilities[a].sum().item() == pytest.approx(1.0)


@pytest.mark.parametrize("area", ["box", "disk"])
def test_never_two_endpoints_in_each_others_area_while_mass_remains(area):
    rng = np.random.default_rng(1)
    n = 24
    c, m = _random_heatmap(rng, n, 600)
    m[:4, 40:] = 0.0  # some agents with little mass: the fallback path is exercised too
    speed = rng.uniform(0, 20, n)
    ext = miss_extents(torch.tensor(speed)).numpy() if area == "box" else np.full((n, 1), 2.0)
    out = sample_endpoints(torch.tensor(c), torch.tensor(m), torch.tensor(ext), k=6, area=area,
                           max_cells=64, max_candidates=16)  # small working set: stress it
    ep = out.endpoints.numpy()
    for a in range(n):
        covered = np.zeros(c.shape[1], bool)
        for i in range(6):
            remaining = m[a][~covered].sum()
            if remaining > 0:
                for j in range(i):
                    assert not _inside_np(ep[a, j], ep[a, i][None], ext[a], area)[0], (a, i, j)
                # the recorded mass is exactly what the pick removed
                hit = _inside_np(ep[a, i], c[a], ext[a], area) & ~covered
                assert out.mass[a, i].item() == pytest.approx(m[a][hit].sum(), abs=1e-9)
            else:
                assert out.mass[a, i].item() == 0.0
            covered |= _inside_np(ep[a, i], c[a], ext[a], area)


def test_box_is_oriented_by_heading_and_speed():
    # two blobs 1.6 m apart along the heading (+x): one box at speed 12 m/s (2 m half-length)
    # covers both; across the heading (y) the 1 m half-width separates them
    pts = np.array([[0.0, 0.0], [1.6, 0.0], [30.0, 1.6], [30.0, 0.0]])
    mass = np.array([1.0, 0.9, 0.8, 0.7])
    c = torch.tensor(pts)[None]
    out = sample_endpoints(c, torch.tensor(mass)[None], miss_extents(torch.tensor([12.0])), k=3,
                           max_cells=None, max_candidates=None)
    first = out.endpoints[0, 0].numpy()
    assert np.allclose(first, [0.0, 0.0]) or np.allclose(first, [1.6, 0.0])
    assert out.mass[0, 0].item() == pytest.approx(1.9)
    # the two points 1.6 m apart laterally are two separate picks
    later = {tuple(p) for p in out.endpoints[0, 1:].numpy().round(3)}
    assert later == {(30.0, 1.6), (30.0, 0.0)}


def test_empty_heatmap_gives_finite_endpoints():
    c = torch.zeros((2, 5, 2))
    c[:, :, 0] = torch.arange(5) * 10.0
    out = sample_endpoints(c, torch.zeros((2, 5)), miss_extents(torch.tensor([3.0, 3.0])), k=6)
    assert torch.isfinite(out.endpoints).all()
    assert torch.allclose(out.probabilities, torch.full((2, 6), 1 / 6, dtype=out.mass.dtype))
