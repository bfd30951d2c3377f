"""Ablations on top of the THOMAS heatmaps: shared helpers and ``thomas-collision-aware-v0``.

:func:`heatmap_cells` runs a THOMAS model's encoder and hierarchical decoder on a batch and
returns each agent's final heatmap cells (the same cells ``thomas-marginal-v0`` samples from).
:class:`CollisionAwarePredictor` samples them with
:func:`~predictors.ablations.collision_aware.collision_aware_sample` and decodes full
trajectories with the THOMAS trajectory MLP; it loads the shipped ``thomas-v0`` checkpoint (no
training of its own: it is an algorithm on THOMAS's heatmaps).
"""

from __future__ import annotations

import os

import numpy as np
import torch
from torch import Tensor

from predictors.ablations.collision_aware import CollisionAwareConfig, collision_aware_sample
from predictors.common.adapter import OVERSIZE_RULES, SceneOutput, ScenePredictor
from predictors.common.encoder import EncoderOutput
from predictors.common.endpoint import empty_outputs, scene_outputs
from predictors.common.features import Batch, SceneFeatures, collate
from thomas_env.errors import ConfigError
from thomas_env.predictor import Predictor


def heatmap_cells(model, batch: Batch, enc: EncoderOutput, *,
                  refine: tuple[int, ...] | None = None,
                  agent_chunk: int = 32) -> tuple[Tensor, Tensor]:
    """Final heatmap cells of every agent of ``batch``.

    Args:
        model: a :class:`~predictors.thomas.model.ThomasModel`.
        batch: collated features; enc: ``model.encoder(batch)``.
        refine: refinement counts overriding the model's.
        agent_chunk: agents decoded together (bounds memory, not results).

    Returns:
        centres (Na, P, 2) [m] in each agent's frame and mass (Na, P) (heatmap value times the
        cell's area in final-resolution pixels).
    """
    na = batch.num_agents
    sc = model.cfg.sampler
    cs, ms = [], []
    for s in range(0, na, agent_chunk):
        sl = slice(s, min(na, s + agent_chunk))
        heat = model.heatmap(enc, batch, sl, refine=refine)
        # the cells (and unrefined-cell mass rule) THOMAS's own sampler uses
        c, m = heat.final_cells(sc.unrefined_mass)
        cs.append(c)
        ms.append(m)
    return torch.cat(cs, 0), torch.cat(ms, 0)


def footprints(batch: Batch, size_scale: float, nominal: tuple[float, float]
               ) -> tuple[np.ndarray, np.ndarray]:
    """(Na,) lengths and widths [m] from the batch's static features (nominal when unsized)."""
    st = batch.static.detach().cpu().numpy().astype(np.float64)
    sized = st[:, 6] > 0.5
    length = np.where(sized, st[:, 4] * size_scale, nominal[0])
    width = np.where(sized, st[:, 5] * size_scale, nominal[1])
    return np.maximum(length, 1e-3), np.maximum(width, 1e-3)


class CollisionAwarePredictor(ScenePredictor, Predictor):
    """``thomas-collision-aware-v0``: THOMAS heatmaps, collision-aware sampling.

    Args:
        checkpoint: THOMAS checkpoint (default: the shipped ``thomas-v0.pt``).
        model: an in-memory ThomasModel instead of a checkpoint.
        config: cross-agent blocking settings.
        refine: refinement counts overriding the checkpoint's.
        oversize: ``"split"`` (default) or ``"error"`` for scenes with more than
            ``max_agents`` present agents.
        batch_scenes: scenes per forward pass.
        threads: torch CPU threads (default: leave torch's setting).

    Raises:
        CheckpointError: as ``thomas-v0`` (missing file, other architecture, bad parameters).
    """

    name = "thomas-collision-aware-v0"

    def __init__(self, checkpoint: str | os.PathLike | None = None, *, model=None,
                 config: CollisionAwareConfig | None = None,
                 refine: tuple[int, ...] | None = None, oversize: str = "split",
                 batch_scenes: int = 16, threads: int | None = None) -> None:
        from predictors.thomas.predictor import load_model

        if oversize not in OVERSIZE_RULES:
            raise ConfigError(f"oversize must be one of {OVERSIZE_RULES}, got {oversize!r}")
        if model is None:
            model, meta = load_model(checkpoint)
        else:
            meta = {}
        self.model = model.eval()
        self.meta = meta
        self.cfg = model.cfg
        self.sampling = config or CollisionAwareConfig()
        self.refine = None if refine is None else tuple(int(n) for n in refine)
        self.features_cfg = model.cfg.features
        self.max_agents = int(model.cfg.max_agents)
        self.oversize = oversize
        self.batch_scenes = int(batch_scenes)
        self.threads = threads
        self.num_modes = int(model.cfg.sampler.k)

    @torch.no_grad()
    def _run(self, feats: list[SceneFeatures]) -> list[SceneOutput]:
        if self.threads:
            torch.set_num_threads(int(self.threads))
        model = self.model
        cfg = model.cfg
        k = cfg.sampler.k
        batch = collate(feats)
        if batch.num_agents == 0:
            return empty_outputs(batch, k, cfg.features.future_steps)
        enc = model.encoder(batch)
        centres, mass = heatmap_cells(model, batch, enc, refine=self.refine)
        ext = model.extents(batch.speed).cpu().numpy().astype(np.float64)
        length, width = footprints(batch, cfg.features.size_scale,
                                   (self.sampling.unsized_length, self.sampling.unsized_width))
        pose = batch.pose.cpu().numpy().astype(np.float64)
        c_np = centres.cpu().numpy()
        m_np = mass.cpu().numpy()
        ep = np.zeros((batch.num_agents, k, 2))
        probs = np.zeros((batch.num_agents, k))
        offsets = np.cumsum([0] + [f.num_agents for f in feats])
        for i in range(len(feats)):
            sl = slice(int(offsets[i]), int(offsets[i + 1]))
            if sl.stop == sl.start:
                continue
            smp = collision_aware_sample(
                c_np[sl], m_np[sl], ext[sl], pose[sl], length[sl], width[sl], k=k,
                area=cfg.sampler.area, config=self.sampling, max_cells=cfg.sampler.max_cells,
                max_candidates=cfg.sampler.max_candidates)
            ep[sl], probs[sl] = smp.endpoints, smp.probabilities
        ep_t = torch.as_tensor(ep, dtype=torch.float32)
        pr_t = torch.as_tensor(probs, dtype=torch.float32)
        traj = model.trajectory(enc.agent, batch.hist, batch.speed, ep_t)  # (Na, K, T, 2)
        scene_p = torch.stack([pr_t[int(offsets[i]):int(offsets[i + 1])].mean(0)
                               if offsets[i + 1] > offsets[i] else torch.full((k,), 1.0 / k)
                               for i in range(len(feats))])
        return scene_outputs(batch, traj, scene_p, marginal=(traj, pr_t))
