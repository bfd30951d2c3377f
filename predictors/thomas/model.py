"""THOMAS model: GOHOME encoder, hierarchical heatmap decoder, MR-optimal sampling, full
trajectory MLP, scene-mode recombination.

Hierarchical decoder (THOMAS "Hierarchical grid decoder"): in each agent's frame a W = 192 m
square is scored at R0 = 8 m (24 x 24 = 576 points); the N1 = 16 best cells are split f x f =
4 x 4 into 2 m cells (256 points); the N2 = 64 best of those are split again into 0.5 m cells
(1,024 points): 576 + 256 + 1,024 = 1,856 points per agent instead of the 147,456 of the full
0.5 m grid. :meth:`HeatmapDecoder.dense` scores all 147,456 with the same layers (chunked),
for the speed comparison.

Training (one objective, all parts at once):

* heatmap: the appendix's pixel-wise focal loss at every level against a Gaussian target
  (sigma 2 m) centred on the logged endpoint, 1 at the cell containing it. The ground-truth
  cell is always among the refined ones during training (teacher forcing), so the finer
  levels see a positive;
* trajectory MLP: fed the logged endpoint, mean displacement to the logged future;
* recombination: the K samples of each agent (MR-optimal sampling of the teacher-forced
  heatmap, no gradient) recombined into L scene modes, scene-level minSFDE winner-takes-all,
  plus cross-entropy of the scene-mode scores towards the winner.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from predictors.common.adapter import SceneOutput
from predictors.common.encoder import (
    EncoderOutput,
    SceneEncoder,
    from_agent_frame,
    local_lane_segments,
)
from predictors.common.features import Batch
from predictors.common.layers import MLP
from predictors.common.trajectory import TrajectoryMLP, trajectory_loss
from predictors.thomas.config import DecoderConfig, ThomasConfig
from predictors.thomas.layers import GridPointScorer, Recombination, combine
from predictors.thomas.sampling import Samples, miss_extents, sample_endpoints

ARCH = "thomas"
VERSION = 1


@dataclass
class HeatmapLevel:
    """One level of the hierarchy for N agents and P points.

    Attributes:
        resolution: cell size [m].
        ij: (N, P, 2) long cell indices (column along x, row along y) on this level's grid.
        xy: (N, P, 2) cell centres [m] in the agent frame.
        logits: (N, P) scores (sigmoid = heatmap value).
        refined: (N, P) bool, cells split at the next level.
    """

    resolution: float
    ij: Tensor
    xy: Tensor
    logits: Tensor
    refined: Tensor


@dataclass
class Heatmap:
    """Decoder output: the levels, coarse to fine (the dense variant has one level)."""

    levels: list[HeatmapLevel]
    final_resolution: float

    @property
    def points_evaluated(self) -> int:
        """Grid points scored per agent."""
        return int(sum(lv.logits.shape[1] for lv in self.levels))

    def final_cells(self, unrefined: str = "pixel") -> tuple[Tensor, Tensor]:
        """Cells of the final heatmap: each location at the finest level evaluated there.

        Args:
            unrefined: mass of a cell that was not refined: ``"pixel"`` (its value, as one
                final-resolution pixel; default) or ``"area"`` (its value times its area in
                final pixels, as in a nearest-upsampled full-resolution image). The focal loss
                pushes far-away coarse cells only weakly towards 0 (its negative term is
                ~Yhat^3), so their small residual values times a 256-pixel area would outweigh
                the refined peak: ``"pixel"`` keeps the sampling on the refined region and
                uses unrefined cells only once it is exhausted.

        Returns:
            centres (N, Pf, 2) [m] agent frame and mass (N, Pf).
        """
        cs, ms = [], []
        for lv in self.levels:
            n, p = lv.logits.shape
            keep = ~lv.refined
            cnt = int(keep[0].sum()) if n else p - int(lv.refined.sum())
            scale = (lv.resolution / self.final_resolution) ** 2 if unrefined == "area" else 1.0
            val = torch.sigmoid(lv.logits) * scale
            if cnt == p:
                cs.append(lv.xy.expand(n, p, 2))
                ms.append(val)
            else:
                cs.append(lv.xy.expand(n, p, 2)[keep].view(n, cnt, 2))
                ms.append(val[keep].view(n, cnt))
        return torch.cat(cs, 1), torch.cat(ms, 1)


def focal_loss(logits: Tensor, target: Tensor, positive: Tensor, reduction: str) -> Tensor:
    """The appendix's pixel-wise focal loss, per agent.

    ``L = -(1/P) sum_p (Y_p - Yhat_p)^2 f(Y_p, Yhat_p)`` with ``f = log(Yhat)`` where ``Y = 1``
    (``positive``) and ``(1 - Y)^4 log(1 - Yhat)`` elsewhere.

    Args:
        logits: (N, P) scores, ``Yhat = sigmoid(logits)``.
        target: (N, P) Gaussian target ``Y`` in [0, 1].
        positive: (N, P) bool, the cell containing the logged endpoint.
        reduction: ``"mean"`` (the ``1/P``) or ``"sum"``.

    Returns:
        (N,) loss per agent.
    """
    p = torch.sigmoid(logits)
    pos = (1.0 - p) ** 2 * F.logsigmoid(logits)
    neg = (target - p) ** 2 * (1.0 - target) ** 4 * F.logsigmoid(-logits)
    loss = -torch.where(positive, pos, neg)
    return loss.mean(1) if reduction == "mean" else loss.sum(1)


class HeatmapDecoder(nn.Module):
    """Hierarchical (and dense) heatmap decoder; see the module docstring.

    Args:
        agent_dim: D of the agent encodings.
        ctx_dim: width of the lane context.
        cfg: decoder settings.
    """

    def __init__(self, agent_dim: int, ctx_dim: int, cfg: DecoderConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.scorer = GridPointScorer(agent_dim, ctx_dim, cfg.hidden, cfg.heads, cfg.attn_layers,
                                      cfg.levels, cfg.range_m / 2, cfg.fourier_bands,
                                      cfg.anchor_scale, 1 + cfg.learned_anchors,
                                      cfg.lane_geometry)
        n0 = cfg.cells_per_side(0)
        jj, ii = torch.meshgrid(torch.arange(n0), torch.arange(n0), indexing="ij")
        ij0 = torch.stack([ii.reshape(-1), jj.reshape(-1)], -1)  # column = x index
        self.register_buffer("ij0", ij0, persistent=False)
        f = cfg.factor
        vv, uu = torch.meshgrid(torch.arange(f), torch.arange(f), indexing="ij")
        self.register_buffer("child", torch.stack([uu.reshape(-1), vv.reshape(-1)], -1),
                             persistent=False)

    def centres(self, ij: Tensor, level: int) -> Tensor:
        """Cell centres [m] (agent frame) of integer cells ``ij`` at ``level``."""
        r = self.cfg.resolution(level)
        return (ij.to(torch.float32) + 0.5) * r + self.cfg.grid_low

    def cell_of(self, xy: Tensor, level: int) -> tuple[Tensor, Tensor]:
        """Integer cell (N, 2) of points ``xy`` (N, 2) at ``level`` and whether it is in range."""
        r = self.cfg.resolution(level)
        ij = torch.floor((xy - self.cfg.grid_low) / r).long()
        n = self.cfg.cells_per_side(level)
        ok = ((ij >= 0) & (ij < n)).all(-1)
        return ij, ok

    def forward(self, agent: Tensor, lane_ctx: Tensor, lane_mask: Tensor, anchor: Tensor, *,
                gt: Tensor | None = None, refine: tuple[int, ...] | None = None,
                segments: tuple[Tensor, ...] | None = None) -> Heatmap:
        """Hierarchical heatmaps of N agents.

        Args:
            agent: (N, D) encodings.
            lane_ctx: (N, K, C) local lane contexts; lane_mask: (N, K) bool.
            anchor: (N, M, 2) anchor endpoints [m] in the agent frame
                (:meth:`ThomasModel.anchors`).
            gt: optional (N, 2) logged endpoints [m] in the agent frame (training): the cell
                containing it is always refined.
            refine: refinement counts overriding ``cfg.refine`` (same number of levels).
            segments: local lane segments (needed when ``cfg.lane_geometry``).
        """
        cfg = self.cfg
        refine = cfg.refine if refine is None else tuple(refine)
        if len(refine) != len(cfg.refine):
            raise ValueError(f"refine needs {len(cfg.refine)} counts, got {refine}")
        n = agent.shape[0]
        ctx = self.scorer.context(lane_ctx)
        at = self.scorer.agent_term(agent)
        ij = self.ij0[None].expand(n, -1, -1)
        xy = self.centres(self.ij0, 0)[None]
        logits = self.scorer(xy, 0, at, ctx, lane_mask, anchor, segments)
        levels: list[HeatmapLevel] = []
        for li, n_ref in enumerate(refine):
            z = logits.detach()
            if gt is not None:
                g, ok = self.cell_of(gt, li)
                hit = (ij == g[:, None]).all(-1) & ok[:, None]
                z = z.masked_fill(hit, float("inf"))
            n_ref = min(n_ref, z.shape[1])
            sel = torch.topk(z, n_ref, dim=1, sorted=False).indices  # (N, n_ref)
            refined = torch.zeros_like(z, dtype=torch.bool).scatter_(1, sel, True)
            levels.append(HeatmapLevel(cfg.resolution(li), ij, xy.expand(n, -1, -1), logits,
                                       refined))
            parent = torch.gather(ij, 1, sel[..., None].expand(n, n_ref, 2))
            ij = (parent[:, :, None] * cfg.factor + self.child[None, None]).reshape(
                n, n_ref * cfg.factor**2, 2)
            xy = self.centres(ij, li + 1)
            logits = self.scorer(xy, li + 1, at, ctx, lane_mask, anchor, segments)
        levels.append(HeatmapLevel(cfg.resolution(len(refine)), ij, xy.expand(n, -1, -1),
                                   logits, torch.zeros_like(logits, dtype=torch.bool)))
        return Heatmap(levels, cfg.final_resolution)

    def dense(self, agent: Tensor, lane_ctx: Tensor, lane_mask: Tensor, anchor: Tensor,
              segments: tuple[Tensor, ...] | None = None) -> Heatmap:
        """Every final-resolution point (147,456 per agent by default), same layers, chunked."""
        cfg = self.cfg
        last = cfg.levels - 1
        n_side = cfg.cells_per_side(last)
        jj, ii = torch.meshgrid(torch.arange(n_side), torch.arange(n_side), indexing="ij")
        ij = torch.stack([ii.reshape(-1), jj.reshape(-1)], -1).to(agent.device)
        xy = self.centres(ij, last)[None]
        ctx = self.scorer.context(lane_ctx)
        at = self.scorer.agent_term(agent)
        parts = [self.scorer(xy[:, s:s + cfg.dense_chunk], last, at, ctx, lane_mask, anchor,
                             segments)
                 for s in range(0, xy.shape[1], cfg.dense_chunk)]
        logits = torch.cat(parts, 1)
        n = agent.shape[0]
        lv = HeatmapLevel(cfg.final_resolution, ij[None].expand(n, -1, -1),
                          xy.expand(n, -1, -1), logits, torch.zeros_like(logits, dtype=torch.bool))
        return Heatmap([lv], cfg.final_resolution)

    def loss(self, heat: Heatmap, gt: Tensor) -> Tensor:
        """(N,) focal loss summed over the levels against Gaussian targets around ``gt``."""
        cfg = self.cfg
        total = gt.new_zeros(gt.shape[0])
        for li, lv in enumerate(heat.levels):
            d2 = ((lv.xy - gt[:, None]) ** 2).sum(-1)
            target = torch.exp(-d2 / (2.0 * cfg.target_sigma**2))
            g, ok = self.cell_of(gt, li)
            pos = (lv.ij == g[:, None]).all(-1) & ok[:, None]
            target = torch.where(pos, torch.ones_like(target), target)
            total = total + focal_loss(lv.logits, target, pos, cfg.focal_reduction)
        return total


def _pad_by_scene(values: Tensor, scene: Tensor, num_scenes: int) -> tuple[Tensor, Tensor, Tensor]:
    """Scatter (n, ...) rows grouped by non-decreasing ``scene`` ids into (B, A', ...).

    Returns the padded tensor, the (B, A') mask and the (n,) slot of each row.
    """
    n = scene.shape[0]
    counts = torch.bincount(scene, minlength=num_scenes)
    starts = torch.cumsum(counts, 0) - counts
    slot = torch.arange(n, device=scene.device) - starts[scene]
    amax = int(counts.max()) if n else 1
    out = values.new_zeros((num_scenes, max(amax, 1), *values.shape[1:]))
    out[scene, slot] = values
    mask = torch.zeros((num_scenes, max(amax, 1)), dtype=torch.bool, device=scene.device)
    mask[scene, slot] = True
    return out, mask, slot


class ThomasModel(nn.Module):
    """The full THOMAS model (see the module docstring).

    Args:
        cfg: model configuration.
    """

    arch = ARCH
    version = VERSION

    def __init__(self, cfg: ThomasConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.encoder.hidden
        fc = cfg.features
        rc = cfg.recombination
        self.encoder = SceneEncoder(cfg.encoder, fc)
        self.decoder = HeatmapDecoder(d, d, cfg.decoder)
        self.trajectory = TrajectoryMLP.for_features(d, fc, cfg.traj_hidden)
        m = cfg.decoder.learned_anchors
        self.anchor_head = MLP(d, d, 2 * m) if m else None
        self.recombination = Recombination(d, rc.modes, rc.hidden, rc.heads, rc.layers,
                                           fc.pos_scale, rc.rank_prior, cfg.sampler.k)

    # ------------------------------------------------------------------ pieces

    def anchors(self, agent: Tensor, speed: Tensor) -> tuple[Tensor, Tensor]:
        """Anchor endpoints of the decoder's point features (agent frames) [m].

        Returns:
            (N, 1 + M, 2) anchors for the decoder (the constant-velocity endpoint
            ``(v T dt, 0)`` then the M learned ones, detached) and the (N, M, 2) learned
            anchors with gradient (for their regression loss).
        """
        horizon = self.cfg.features.future_steps * 0.1
        cv = torch.stack([speed * horizon, torch.zeros_like(speed)], -1)  # (N, 2)
        m = self.cfg.decoder.learned_anchors
        if m == 0:
            return cv[:, None], cv.new_zeros((cv.shape[0], 0, 2))
        learned = cv[:, None] + self.anchor_head(agent).view(agent.shape[0], m, 2) * 10.0
        return torch.cat([cv[:, None], learned.detach()], 1), learned

    def extents(self, speed: Tensor) -> Tensor:
        sc = self.cfg.sampler
        if sc.area == "box":
            return miss_extents(speed, sc.lateral)
        return torch.full_like(speed, sc.radius)

    def heatmap(self, enc: EncoderOutput, batch: Batch, sel: Tensor | slice | None = None, *,
                gt: Tensor | None = None, refine: tuple[int, ...] | None = None,
                dense: bool = False) -> Heatmap:
        """Heatmaps of the agents ``sel`` (default all) of ``batch``.

        Args:
            enc: ``self.encoder(batch)``.
            batch: the collated features.
            sel: agent indices or slice.
            gt: (n, 2) logged endpoints [m] (agent frame) for teacher-forced refinement.
            refine: refinement counts overriding the config.
            dense: the dense decoder instead of the hierarchy (``gt``/``refine`` ignored).
        """
        idx = slice(None) if sel is None else sel
        agent = enc.agent[idx]
        anchors, _ = self.anchors(agent, batch.speed[idx])
        args = (agent, enc.lane_ctx[idx], enc.lane_mask[idx], anchors)
        seg = None
        if self.cfg.decoder.lane_geometry:
            seg = tuple(t[idx] for t in local_lane_segments(batch))
        if dense:
            return self.decoder.dense(*args, segments=seg)
        return self.decoder(*args, gt=gt, refine=refine, segments=seg)

    def sample(self, heat: Heatmap, speed: Tensor, k: int | None = None) -> Samples:
        sc = self.cfg.sampler
        centres, mass = heat.final_cells(sc.unrefined_mass)
        return sample_endpoints(centres, mass, self.extents(speed), k=k or sc.k, area=sc.area,
                                max_cells=sc.max_cells, max_candidates=sc.max_candidates)

    def recombine(self, batch: Batch, enc: EncoderOutput, sel: Tensor, samples: Samples
                  ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Scores (B, L, A', K), mode logits (B, L), padded agent-frame samples (B, A', K, 2),
        mask (B, A') for the agents ``sel`` grouped by scene."""
        pose = batch.pose[sel]
        ep_agent = samples.endpoints
        ep_scene = from_agent_frame(ep_agent, pose)
        agent = enc.agent[sel]
        if self.cfg.recombination.detach_encoding:
            agent = agent.detach()
        scene = batch.agent_scene[sel]
        b = batch.num_scenes
        ps, mask, _ = _pad_by_scene(ep_scene, scene, b)
        pa, _, _ = _pad_by_scene(ep_agent, scene, b)
        pr, _, _ = _pad_by_scene(samples.probabilities, scene, b)
        ag, _, _ = _pad_by_scene(agent, scene, b)
        scores, logits = self.recombination(ps, pa, pr, ag, mask)
        return scores, logits, pa, mask

    # ------------------------------------------------------------------ training

    def loss(self, batch: Batch) -> tuple[Tensor, dict[str, float]]:
        """Training objective on a batch (agents with ``loss_mask``); returns (loss, logs)."""
        cfg = self.cfg
        lw = cfg.loss
        enc = self.encoder(batch)
        sel = torch.nonzero(batch.loss_mask, as_tuple=False)[:, 0]
        if sel.numel() == 0:
            zero = enc.agent.sum() * 0.0
            return zero, {"loss": 0.0}
        gt = batch.fut[sel, -1]
        heat = self.heatmap(enc, batch, sel, gt=gt, refine=cfg.decoder.train_refine)
        l_heat = self.decoder.loss(heat, gt).mean()
        traj = self.trajectory(enc.agent[sel], batch.hist[sel], batch.speed[sel], gt)
        l_traj = trajectory_loss(traj, batch.fut[sel], batch.fut_valid[sel])
        _, learned = self.anchors(enc.agent[sel], batch.speed[sel])
        if learned.shape[1]:
            l_anchor = (learned - gt[:, None]).abs().sum(-1).min(1).values.mean()
        else:
            l_anchor = l_traj.new_zeros(())

        samples = self.sample(heat, batch.speed[sel])
        scores, logits, pa, mask = self.recombine(batch, enc, sel, samples)
        # combine in the scene frame: the loss is the scene-level minSFDE in metres
        pose = batch.pose[sel]
        scene = batch.agent_scene[sel]
        ps, _, _ = _pad_by_scene(from_agent_frame(samples.endpoints, pose), scene,
                                 batch.num_scenes)
        gts, _, _ = _pad_by_scene(from_agent_frame(gt, pose), scene, batch.num_scenes)
        comb, _ = combine(scores, ps)
        d = torch.sqrt(((comb - gts[:, None]) ** 2).sum(-1) + 1e-6)  # (B, L, A')
        m = mask[:, None].to(d.dtype)
        per_mode = (d * m).sum(-1) / m.sum(-1).clamp(min=1.0)  # (B, L)
        has = mask.any(1)
        best = per_mode.detach().argmin(1)
        l_rec = per_mode.min(1).values[has].mean()
        l_mode = F.cross_entropy(logits[has], best[has])
        loss = (lw.heatmap * l_heat + lw.trajectory * l_traj + lw.recombination * l_rec
                + lw.mode_score * l_mode + lw.anchor * l_anchor)
        with torch.no_grad():
            fde = torch.sqrt(((samples.endpoints - gt[:, None]) ** 2).sum(-1)).min(1).values
        extra = {"anchor": float(l_anchor.detach())} if learned.shape[1] else {}
        logs = {
            "loss": float(loss.detach()),
            "heat": float(l_heat.detach()),
            "traj": float(l_traj.detach()),
            "sfde": float(l_rec.detach()),
            "mode": float(l_mode.detach()),
            "mfde": float(fde.mean()),
            **extra,
        }
        return loss, logs

    # ------------------------------------------------------------------ inference

    @torch.no_grad()
    def infer(self, batch: Batch, *, dense: bool = False, refine: tuple[int, ...] | None = None,
              hard: bool | None = None, joint: bool = True,
              agent_chunk: int | None = None) -> list[SceneOutput]:
        """Forecasts for every agent of every scene of ``batch`` (eval mode, no gradient).

        Args:
            batch: collated features.
            dense: score the full final-resolution grid (speed comparison) instead of the
                hierarchy.
            refine: refinement counts overriding the config (the appendix's N sweep).
            hard: hard selection in recombination (default ``cfg.recombination.hard``).
            joint: run the recombination (False: scene modes are the samples paired by rank,
                the ``thomas-marginal-v0`` output).
            agent_chunk: agents decoded together (bounds memory, not results; default 32, 4
                for the dense decoder).

        Returns:
            One :class:`SceneOutput` per scene, in the scene frame.
        """
        cfg = self.cfg
        hard = cfg.recombination.hard if hard is None else hard
        enc = self.encoder(batch)
        na = batch.num_agents
        ep, probs = self.sample_agents(enc, batch, refine=refine, dense=dense,
                                       agent_chunk=agent_chunk)
        samples = Samples(ep, probs, probs)
        marg = self.trajectory(enc.agent, batch.hist, batch.speed, ep)  # (Na, K, T, 2)
        marg = from_agent_frame(marg, batch.pose)
        jt = mode_p = None
        if joint and na:
            sel = torch.arange(na, device=ep.device)
            scores, logits, pa, _ = self.recombine(batch, enc, sel, samples)
            comb, _ = combine(scores, pa, hard=hard)  # (B, L, A', 2) agent frame
            comb = comb[batch.agent_scene, :, batch.agent_slot]  # (Na, L, 2)
            jt = from_agent_frame(self.trajectory(enc.agent, batch.hist, batch.speed, comb),
                                  batch.pose)  # (Na, L, T, 2)
            mode_p = torch.softmax(logits, -1)  # (B, L)
        return self.scene_outputs(batch, marg, probs, jt, mode_p)

    def sample_agents(self, enc: EncoderOutput, batch: Batch, rows: Tensor | None = None, *,
                      refine: tuple[int, ...] | None = None, dense: bool = False,
                      agent_chunk: int | None = None) -> tuple[Tensor, Tensor]:
        """Decode the heatmaps of the agents ``rows`` (all agents: None) ``agent_chunk`` at a
        time (default 32, 4 for the dense decoder) and sample their K endpoints.

        Returns:
            (Na, K, 2) endpoints [m] in each agent's frame and (Na, K) their probabilities;
            the rows not decoded hold zeros and 1 / K.
        """
        k = self.cfg.sampler.k
        na = batch.num_agents
        agent_chunk = agent_chunk or (4 if dense else 32)
        ep = enc.agent.new_zeros((na, k, 2))
        probs = enc.agent.new_full((na, k), 1.0 / k)
        for s in range(0, na if rows is None else rows.numel(), agent_chunk):
            idx = slice(s, min(na, s + agent_chunk)) if rows is None else rows[s:s + agent_chunk]
            heat = self.heatmap(enc, batch, idx, refine=refine, dense=dense)
            smp = self.sample(heat, batch.speed[idx])
            ep[idx], probs[idx] = smp.endpoints, smp.probabilities
        return ep, probs

    def scene_outputs(self, batch: Batch, marg: Tensor, probs: Tensor, jt: Tensor | None,
                      mode_p: Tensor | None) -> list[SceneOutput]:
        """Per-scene :class:`SceneOutput` from the flat forecasts of :meth:`infer`.

        Args:
            batch: the collated features.
            marg: (Na, K, T, 2) per-agent samples' trajectories [m] (scene frame).
            probs: (Na, K) their probabilities.
            jt: (Na, L, T, 2) joint-mode trajectories [m] (scene frame), or None for the
                marginal output (scene mode k pairs every agent's k-th sample).
            mode_p: (B, L) scene-mode probabilities (with ``jt``).
        """
        cfg = self.cfg
        joint = jt is not None
        k = cfg.sampler.k
        t = cfg.features.future_steps
        outs: list[SceneOutput] = []
        offsets = np.cumsum([0] + [f.num_agents for f in batch.features])
        for i in range(len(batch.features)):
            a0, a1 = int(offsets[i]), int(offsets[i + 1])
            m_traj = marg[a0:a1].cpu().numpy().astype(np.float64)
            m_prob = probs[a0:a1].cpu().numpy().astype(np.float64)
            if joint:
                traj = jt[a0:a1].transpose(0, 1).cpu().numpy().astype(np.float64)
                p = mode_p[i].cpu().numpy().astype(np.float64)
            else:
                traj = np.ascontiguousarray(m_traj.transpose(1, 0, 2, 3))
                p = m_prob.mean(0) if a1 > a0 else np.full(k, 1.0 / k)
            if a1 == a0:
                modes = traj.shape[0] if traj.ndim == 4 and traj.shape[0] else (
                    cfg.recombination.modes if joint else k)
                traj = np.zeros((modes, 0, t, 2))
                p = np.full(modes, 1.0 / modes)
            p = p / p.sum()
            outs.append(SceneOutput(trajectories=traj, probabilities=p,
                                    marginal_trajectories=m_traj, marginal_probabilities=m_prob))
        return outs
