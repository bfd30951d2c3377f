"""THOMAS-specific layers: the grid-point scorer of the heatmap decoder and the recombination
module.

Grid-point scorer (THOMAS "Hierarchical grid decoder"): for every grid point of an agent, a
2-layer MLP on its coordinates, concatenated with the agent
encoding and passed through a linear layer (computed as ``W_p x + W_a F_a``, the same linear
map split in two so the agent term is computed once per agent), a learned level embedding,
then ``attn_layers`` cross-attention layers to the agent's local lane context, then a linear
layer; the sigmoid of the output is the heatmap value. The lane keys/values are projected once
per agent and reused by every point and level.

Coordinates fed to the MLP (a choice of ours; the paper only says "the point coordinates"):
the point in the agent frame divided by W/2, and its offsets from M per-agent anchor points
divided by ``anchor_scale``, each with sin/cos Fourier features at ``fourier_bands`` octaves.
The anchors are the agent's constant-velocity endpoint (``(v T, 0)`` in the agent frame) and
``learned_anchors`` endpoints regressed from the agent encoding (trained with a
winner-takes-all L1 loss, detached from the heatmap). A 2-layer ReLU MLP on raw coordinates
is very slow to learn a 2 m wide peak whose place depends on the agent; the Fourier features
make sharp bumps cheap to express and the anchors give the decoder motion-aware origins, which
matters with the few thousand scenes and CPU minutes this project trains on. With
``lane_geometry`` (default) the MLP also gets where the point lies relative to the nearest
segment of the agent's local lane context (distance, signed lateral offset, lane direction;
:func:`lane_point_features`): in our measurements on a held-out part of the bundled train
split this cut the marginal MR_6 from 0.40 to 0.18 at equal training (5 epochs, 2,400
scenes), because placing a 2 m wide peak on a lane centreline from attention alone is slow to
learn. The heatmap still covers the whole 192 m grid: these inputs only shape the point
features.

Recombination (THOMAS "Modality recombination"): L learned scene-mode embeddings S_l; K x A
agent-mode vectors A_k^a from a 2-layer MLP on each sampled endpoint (scene-frame and
agent-frame coordinates, and the probability the sampler gave it) concatenated with the stored
agent encoding F_a; cross-attention from the scene modes to the agent modes; matching scores
``c_l^{k,a} = S_l . A_k^a``; the endpoint of agent a in scene mode l is
``sum_k softmax_k(c_l^{k,a}) p_k^a`` (a convex combination) or, with hard selection, the
``argmax_k`` sample. The scores also get a learned (L, K) bias initialised to favour sample
rank l in scene mode l, so training starts from the marginal model's rank pairing (L distinct
modes) rather than from near-identical blends. A linear head on S_l gives the scene-mode scores
(probabilities); the
paper does not say how it scores modes, this head is trained with cross-entropy towards the
winner of the scene-level minSFDE.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from predictors.common.layers import MLP, CrossAttention, PointAttention


class GridPointScorer(nn.Module):
    """Logits of grid points (see the module docstring).

    Args:
        agent_dim: D of the agent encodings.
        ctx_dim: width of the lane context vectors.
        hidden: width of the point features.
        heads: attention heads.
        layers: cross-attention layers.
        levels: number of hierarchy levels (one learned embedding each).
        half_range: W / 2 [m], the coordinate normaliser.
    """

    def __init__(self, agent_dim: int, ctx_dim: int, hidden: int, heads: int, layers: int,
                 levels: int, half_range: float, fourier_bands: int = 5,
                 anchor_scale: float = 20.0, anchors: int = 1, lane_geometry: bool = False
                 ) -> None:
        super().__init__()
        self.lane_geometry = lane_geometry
        self.half_range = half_range
        self.anchor_scale = anchor_scale
        freqs = math.pi * 2.0 ** torch.arange(fourier_bands, dtype=torch.float32)
        self.register_buffer("freqs", freqs, persistent=False)
        n_in = 2 * (1 + anchors) * (1 + 2 * fourier_bands) + (LANE_FEATURES if lane_geometry
                                                               else 0)
        self.coord = MLP(n_in, hidden, hidden, last_relu=True)
        self.fuse_point = nn.Linear(hidden, hidden)
        self.fuse_agent = nn.Linear(agent_dim, hidden, bias=False)
        self.level = nn.Embedding(levels, hidden)
        self.attn = nn.ModuleList([PointAttention(hidden, ctx_dim, heads) for _ in range(layers)])
        self.head = nn.Linear(hidden, 1)
        # focal-loss prior: start every point at sigmoid = 0.01 (RetinaNet / CornerNet)
        nn.init.constant_(self.head.bias, -4.6)

    def context(self, lane_ctx: Tensor) -> list[tuple[Tensor, Tensor]]:
        """Per-layer projected keys/values of (N, K, C) lane contexts."""
        return [layer.project_context(lane_ctx) for layer in self.attn]

    def agent_term(self, agent: Tensor) -> Tensor:
        """(N, D) -> (N, hidden), the agent half of the fused linear layer."""
        return self.fuse_agent(agent)

    def encode(self, pts: Tensor, anchor: Tensor) -> Tensor:
        """(N, P, 2 (1 + M) (1 + 2 B)) coordinate features of ``pts`` (N or 1, P, 2) [m] given
        M anchors per agent ``anchor`` (N, M, 2) [m] (agent frame)."""
        n, m, _ = anchor.shape
        rel = (pts[:, :, None] - anchor[:, None]) / self.anchor_scale  # (N, P, M, 2)
        p = rel.shape[1]
        x = torch.cat([(pts / self.half_range).expand(n, p, 2), rel.reshape(n, p, 2 * m)], -1)
        f = (x[..., None] * self.freqs).flatten(-2)
        return torch.cat([x, torch.sin(f), torch.cos(f)], -1)

    def forward(self, pts: Tensor, level: int, agent_term: Tensor,
                ctx: list[tuple[Tensor, Tensor]], mask: Tensor, anchor: Tensor,
                segments: tuple[Tensor, ...] | None = None) -> Tensor:
        """Logits (N, P) of points ``pts`` (N or 1, P, 2) [m] (agent frame) at ``level``;
        ``anchor`` (N, M, 2) anchor points [m] (agent frame); ``segments`` the local lane
        segments (:func:`predictors.common.encoder.local_lane_segments`) when the scorer
        uses lane geometry."""
        x = self.encode(pts, anchor)
        if self.lane_geometry:
            x = torch.cat([x, lane_point_features(pts, *segments)], -1)
        x = self.fuse_point(self.coord(x))  # (N, P, h)
        x = torch.relu(x + agent_term[:, None] + self.level.weight[level])
        for layer, kv in zip(self.attn, ctx, strict=True):
            x = layer(x, kv, mask)
        return self.head(x)[..., 0]


#: per-point lane geometry features (see :func:`lane_point_features`)
LANE_FEATURES = 5


def lane_point_features(pts: Tensor, starts: Tensor, dirs: Tensor, length: Tensor,
                        mask: Tensor, scale: float = 2.0) -> Tensor:
    """Where each point lies relative to the nearest local lane segment.

    Args:
        pts: (N or 1, P, 2) points [m] (agent frame).
        starts, dirs, length, mask: (N, K, ...) local lane segments (agent frame).
        scale: distances are divided by this [m].

    Returns:
        (N, P, 5): distance to the nearest segment (capped at 10 ``scale``), signed lateral
        offset from it (left positive, capped), ``exp(-distance / scale)``, and the segment's
        direction (cos, sin); a scene without lanes gives (10, 0, 0, 0, 0).
    """
    n, k, _ = starts.shape
    p = pts.shape[1]
    if k == 0 or not bool(mask.any()):
        z = pts.new_zeros((n, p, 5))
        z[..., 0] = 10.0
        return z
    # offsets along / across each segment for all points at once, as one batched matmul:
    # lon = (c - s) . t - L/2 (centred on the segment), lat = t x (c - s)
    tx, ty = dirs[..., 0], dirs[..., 1]
    half = 0.5 * length
    b_lon = starts[..., 0] * tx + starts[..., 1] * ty + half
    b_lat = tx * starts[..., 1] - ty * starts[..., 0]
    w = torch.stack([torch.cat([tx, -ty], -1), torch.cat([ty, tx], -1),
                     torch.cat([-b_lon, -b_lat], -1)], 1)  # (N, 3, 2K)
    c1 = torch.cat([pts.expand(n, p, 2), pts.new_ones((n, p, 1))], -1)  # (N, P, 3)
    lonlat = torch.bmm(c1, w)  # (N, P, 2K)
    lon, lat = lonlat[..., :k], lonlat[..., k:]
    # d2 = lat^2 + relu(|lon| - L/2)^2, in place on fresh buffers: these (N, P, K) passes are
    # the bulk of this function's time (no input here carries a gradient)
    d2 = lon.abs().sub_(half[:, None]).clamp_min_(0.0)
    d2 = d2.mul_(d2).addcmul_(lat, lat)
    d2.masked_fill_(~mask[:, None], float("inf"))
    best, j = d2.min(-1)  # (N, P)
    dist = torch.sqrt(best.clamp(max=1e6)).clamp(max=10 * scale)
    lat_j = torch.gather(lat, -1, j[..., None])[..., 0].clamp(-10 * scale, 10 * scale)
    dir_j = torch.gather(dirs, 1, j.reshape(n, p, 1).expand(n, p, 2))
    near = torch.exp(-dist / scale)
    none = ~mask.any(-1)  # agents whose context has no lane point (their best is inf)
    if bool(none.any()):
        lat_j = lat_j.masked_fill(none[:, None], 0.0)
        dir_j = dir_j.masked_fill(none[:, None, None], 0.0)
        near = near.masked_fill(none[:, None], 0.0)
    return torch.cat([(dist / scale)[..., None], (lat_j / scale)[..., None], near[..., None],
                      dir_j], -1)


class Recombination(nn.Module):
    """Scene-mode recombination (see the module docstring).

    Args:
        agent_dim: D of the agent encodings.
        modes: L.
        hidden: width of the mode vectors.
        heads: attention heads.
        layers: cross-attention layers.
        pos_scale: endpoint coordinates are divided by this [m].
    """

    def __init__(self, agent_dim: int, modes: int, hidden: int, heads: int, layers: int,
                 pos_scale: float, rank_prior: float = 4.0, rank_prior_k: int = 6) -> None:
        super().__init__()
        self.pos_scale = pos_scale
        self.scene = nn.Parameter(torch.randn(modes, hidden) * 0.5)
        self.mode_mlp = MLP(5, hidden, hidden, last_relu=True)
        self.fuse = nn.Linear(hidden + agent_dim, hidden)
        self.attn = nn.ModuleList([CrossAttention(hidden, hidden, heads, ffn=True)
                                   for _ in range(layers)])
        self.score_q = nn.Linear(hidden, hidden)
        self.score_k = nn.Linear(hidden, hidden)
        self.mode_head = nn.Linear(hidden, 1)
        # learned inverse temperature of the matching scores (starts fairly sharp)
        self.logit_scale = nn.Parameter(torch.tensor(math.log(4.0)))
        # learned (L, K) score bias, initialised to favour "scene mode l takes every agent's
        # l-th sample" (the rank pairing of the marginal model): training starts from L distinct
        # scene modes instead of L near-identical blends, which winner-takes-all training would
        # otherwise leave collapsed
        self.rank_prior = nn.Parameter(rank_prior_init(modes, rank_prior_k, rank_prior))

    def forward(self, ep_scene: Tensor, ep_agent: Tensor, prob: Tensor, agent: Tensor,
                mask: Tensor) -> tuple[Tensor, Tensor]:
        """Matching scores and scene-mode logits.

        Args:
            ep_scene: (B, A, K, 2) sampled endpoints [m] in the scene frame.
            ep_agent: (B, A, K, 2) the same endpoints in each agent's frame [m].
            prob: (B, A, K) sampler probabilities.
            agent: (B, A, D) stored agent encodings.
            mask: (B, A) bool, real agents.

        Returns:
            scores (B, L, A, K) ``c_l^{k,a}`` and mode logits (B, L).
        """
        b, a, k, _ = ep_scene.shape
        x = torch.cat([ep_scene / self.pos_scale, ep_agent / self.pos_scale, prob[..., None]], -1)
        am = self.mode_mlp(x)
        am = torch.relu(self.fuse(torch.cat([am, agent[:, :, None].expand(b, a, k, -1)], -1)))
        kv = am.reshape(b, a * k, am.shape[-1])
        kv_mask = mask[:, :, None].expand(b, a, k).reshape(b, a * k)
        # a scene without agents attends to its (zero) padding instead of nothing
        kv_mask = kv_mask | ~kv_mask.any(-1, keepdim=True)
        s = self.scene[None].expand(b, -1, -1)
        for layer in self.attn:
            s = layer(s, kv, kv_mask)
        q = self.score_q(s)  # (B, L, h)
        kk = self.score_k(am)  # (B, A, K, h)
        scores = torch.einsum("blh,bakh->blak", q, kk) * (self.logit_scale.exp()
                                                          / math.sqrt(q.shape[-1]))
        if k == self.rank_prior.shape[1]:
            scores = scores + self.rank_prior[None, :, None, :]
        return scores, self.mode_head(s)[..., 0]


def rank_prior_init(modes: int, k: int, strength: float) -> Tensor:
    """(L, K) bias ``strength`` where ``k == l % K``, 0 elsewhere."""
    b = torch.zeros(modes, k)
    b[torch.arange(modes), torch.arange(modes) % k] = strength
    return b


def combine(scores: Tensor, endpoints: Tensor, hard: bool = False) -> tuple[Tensor, Tensor]:
    """Endpoints per scene mode from matching scores.

    Args:
        scores: (B, L, A, K) matching scores.
        endpoints: (B, A, K, 2) samples (any frame; the combination is per agent).
        hard: one-hot argmax weights instead of the softmax.

    Returns:
        (B, L, A, 2) combined endpoints and the (B, L, A, K) weights used (rows sum to 1).
    """
    if hard:
        w = torch.nn.functional.one_hot(scores.argmax(-1), scores.shape[-1]).to(endpoints.dtype)
    else:
        w = torch.softmax(scores, -1)
    return torch.einsum("blak,bakc->blac", w, endpoints), w
