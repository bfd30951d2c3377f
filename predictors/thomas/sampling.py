"""Endpoint sampling by miss-rate optimisation (HOME / GOHOME, used unchanged by THOMAS).

Greedy, batched over agents: for each of K rounds, pick the location whose miss area holds the
most remaining probability, record it, set the probability inside that area to zero, repeat.
The heatmap is given as a set of cells (centre, probability mass) in the agent's frame -- the
hierarchical decoder's final cells, each at the finest resolution evaluated there, or the
dense decoder's full grid. A cell's mass is its predicted value times its area in final-grid
pixels (a coarse cell that was not refined stands for the pixels it covers, as in the
nearest-upsampled 384 x 384 image).

Miss areas, centred on a candidate (``inside(c, j)``: cell j's centre lies in c's area):

* ``"box"`` (INTERACTION): ``|dx| <= lon`` and ``|dy| <= lat`` in the agent frame, i.e. a box
  oriented by the agent's current heading, with ``lat`` = 1 m and ``lon`` the INTERACTION
  longitudinal threshold (1 m to 2 m) at the agent's current speed (the speed at the horizon is
  unknown at prediction time).
* ``"disk"``: ``dx^2 + dy^2 <= r^2``.

Both are symmetric (``inside(a, b) == inside(b, a)``), so "two endpoints inside each other's
miss area" is one test. Guarantees (tested): a location inside an earlier pick's area is never
picked while some probability remains outside every earlier area; each pick's recorded
probability is the mass it removed. When no mass is left, the remaining endpoints are placed
at the best-scoring candidates outside the earlier areas (probability 0), or, if every cell is
covered, repeat the last endpoint with probability 0.

Cost: the area sums run over the ``max_cells`` most probable cells and ``max_candidates``
candidate centres, O(A * C * P) per round instead of O(A * P^2); the most probable remaining
cell is always a candidate, which keeps the guarantee above exact over all cells.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from thomas_env.metrics.miss import longitudinal_threshold


@dataclass
class Samples:
    """K endpoints per agent.

    Attributes:
        endpoints: (N, K, 2) positions [m] in each agent's frame.
        mass: (N, K) probability mass captured by each pick (0 once nothing was left).
        probabilities: (N, K) ``mass`` normalised per agent (uniform if all zero).
    """

    endpoints: Tensor
    mass: Tensor
    probabilities: Tensor


def miss_extents(speed: Tensor, lateral: float = 1.0) -> Tensor:
    """(N, 2) half-extents (longitudinal, lateral) [m] of the INTERACTION miss box."""
    lon = torch.as_tensor(longitudinal_threshold(speed.detach().cpu().double().numpy()),
                          dtype=speed.dtype, device=speed.device)
    return torch.stack([lon, torch.full_like(lon, float(lateral))], -1)


def _inside(a: Tensor, b: Tensor, ext: Tensor, area: str) -> Tensor:
    """(N, Ca, Cb) bool: b's points inside the areas centred on a's points.

    ``a`` (N, Ca, 2), ``b`` (N, Cb, 2); ``ext`` (N, 2) half-extents (box) or (N, 1) radius.
    """
    dx = (a[:, :, None, 0] - b[:, None, :, 0]).abs_()
    dy = (a[:, :, None, 1] - b[:, None, :, 1]).abs_()
    if area == "box":
        return (dx <= ext[:, None, None, 0]) & (dy <= ext[:, None, None, 1])
    r = ext[:, None, None, 0]
    return dx.mul_(dx).add_(dy.mul_(dy)) <= r * r


def sample_endpoints(
    centres: Tensor,
    mass: Tensor,
    extents: Tensor,
    *,
    k: int = 6,
    area: str = "box",
    max_cells: int | None = 384,
    max_candidates: int | None = 64,
) -> Samples:
    """Greedy miss-rate-optimal endpoints (see the module docstring).

    Args:
        centres: (N, P, 2) cell centres [m] in each agent's frame.
        mass: (N, P) probability mass of each cell (>= 0; padding cells hold 0).
        extents: (N, 2) box half-extents (longitudinal, lateral) [m] for ``"box"``, or (N,) /
            (N, 1) radii [m] for ``"disk"``.
        k: endpoints per agent.
        area: ``"box"`` or ``"disk"``.
        max_cells: cells used in the area sums (None: all).
        max_candidates: candidate centres (None: all kept cells).

    Returns:
        :class:`Samples` with (N, K, 2) endpoints in the agent frame.
    """
    with torch.no_grad():
        return _sample(centres, mass.clamp(min=0), extents, k, area, max_cells, max_candidates)


def _sample(centres, mass, ext, k, area, max_cells, max_candidates) -> Samples:
    n, p, _ = centres.shape
    if ext.dim() == 1:
        ext = ext[:, None]
    dev = centres.device
    rows = torch.arange(n, device=dev)
    out = centres.new_zeros((n, k, 2))
    got = mass.new_zeros((n, k))
    if n == 0 or p == 0:
        return Samples(out, got, got)
    # working set: the most probable cells (area sums) and candidate centres
    pk = p if max_cells is None else min(p, max_cells)
    keep = torch.topk(mass, pk, dim=1, sorted=True).indices  # most probable first
    kc = pk if max_candidates is None else min(pk, max_candidates)
    cxy = torch.gather(centres, 1, keep[..., None].expand(n, pk, 2))
    cand = cxy[:, :kc]
    inside = _inside(cand, cxy, ext, area).to(mass.dtype)  # (N, C, Pk)
    m_all = mass.clone()
    m_keep = torch.gather(m_all, 1, keep)
    first_score = (inside @ m_keep[..., None])[..., 0]  # (N, C) initial area sums
    covered_c = torch.zeros((n, kc), dtype=torch.bool, device=dev)
    covered_all = torch.zeros((n, p), dtype=torch.bool, device=dev)
    last = centres[:, 0]
    for i in range(k):
        score = (inside @ m_keep[..., None])[..., 0]
        score = score.masked_fill(covered_c, -1.0)
        best_c = score.argmax(1)
        best_c_score = score[rows, best_c]
        # the most probable remaining cell, over all cells (exactness of the guarantee)
        j = m_all.argmax(1)
        jxy = centres[rows, j]  # (N, 2)
        j_score = (_inside(jxy[:, None], centres, ext, area)[:, 0].to(mass.dtype)
                   * m_all).sum(1)
        has_mass = m_all[rows, j] > 0
        use_j = has_mass & (j_score > best_c_score)
        pick = torch.where(use_j[:, None], jxy, cand[rows, best_c])
        # nothing left: best not-yet-covered candidate by its initial score, else repeat
        empty = ~has_mass
        if empty.any():
            fs = first_score.masked_fill(covered_c, -1.0)
            fb = fs.argmax(1)
            free = fs[rows, fb] >= 0
            alt_all = torch.where(covered_all, -1.0, mass)
            ab = alt_all.argmax(1)
            free_all = alt_all[rows, ab] >= 0
            fallback = torch.where(free[:, None], cand[rows, fb],
                                   torch.where(free_all[:, None], centres[rows, ab], last))
            pick = torch.where(empty[:, None], fallback, pick)
        out[:, i] = pick
        last = pick
        # zero the picked area; record exactly the mass removed (over all cells)
        hit_all = _inside(pick[:, None], centres, ext, area)[:, 0]  # (N, P)
        got[:, i] = (m_all * hit_all).sum(1)
        covered_all |= hit_all
        m_all = m_all.masked_fill(hit_all, 0.0)
        m_keep = torch.gather(m_all, 1, keep)
        covered_c |= _inside(pick[:, None], cand, ext, area)[:, 0]
    total = got.sum(1, keepdim=True)
    probs = torch.where(total > 0, got / total.clamp(min=1e-12),
                        torch.full_like(got, 1.0 / k))
    return Samples(out, got, probs)
