"""THOMAS predictor plugins.

* ``thomas-v0`` (:class:`ThomasPredictor`): the full model; its L = 6 joint scene modes are the
  recombined endpoints (soft combination by default, ``hard=True`` for hard selection) with
  their full trajectories, and the scene-mode scores as probabilities.
* ``thomas-marginal-v0`` (:class:`ThomasMarginalPredictor`): the same model before
  recombination; joint mode k pairs every agent's k-th sample (samples are ranked by the
  probability mass they captured), with probability the mean over agents of the k-th samples'
  normalised masses.
* ``thomas-occupancy-aware-v0`` (:class:`ThomasOccupancyAwarePredictor`, not in the paper):
  ``thomas-v0`` with ``sampler="occupancy"``, the opt-in occupancy-aware sampler of
  :mod:`predictors.thomas.sampling` (same weights; picks 2..K avoid the other agents'
  first-pick trajectories).

Both load the shipped checkpoint ``predictors/thomas/checkpoints/thomas-v0.pt`` by default and
any other with ``checkpoint=PATH``; both also return the K per-agent samples as
``marginal_trajectories`` / ``marginal_probabilities``.

Both run on ``device=`` (``"cpu"`` by default for a checkpoint, the given model's device for
``model=``; ``"auto"``, ``"cuda"``, ``"cuda:N"``, see :mod:`predictors.common.device`) with
``precision=`` ``"32"`` (default) or ``"bf16-mixed"``. In an environment::

    thomas_env.parallel_env(predictor=make_predictor("thomas-v0", device="cuda"))
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from predictors.common.adapter import DevicePlacement, SceneOutput, ScenePredictor
from predictors.common.checkpoint import load_checkpoint_model
from predictors.common.features import SceneFeatures, collate
from predictors.thomas.config import ThomasConfig
from predictors.thomas.model import ThomasModel
from thomas_env.errors import CheckpointError, ConfigError
from thomas_env.predictor import Predictor

#: the checkpoint shipped with the package
DEFAULT_CHECKPOINT = Path(__file__).resolve().parent / "checkpoints" / "thomas-v0.pt"
#: ``thomas-realistic-v0``'s weights: the same model trained on the realistic generated set
REALISTIC_CHECKPOINT = DEFAULT_CHECKPOINT.parent / "thomas-realistic-v0.pt"
#: ``thomas-realistic-v1``'s weights: the same recipe with the map-crop augmentation
REALISTIC_V1_CHECKPOINT = DEFAULT_CHECKPOINT.parent / "thomas-realistic-v1.pt"
#: endpoint samplers of :class:`ThomasPredictor` (``"mr"``: the paper's)
SAMPLERS = ("mr", "occupancy")


def load_model(checkpoint: str | os.PathLike | None = None, *,
               default: Path = DEFAULT_CHECKPOINT) -> tuple[ThomasModel, dict]:
    """Build a :class:`ThomasModel` from a checkpoint (``None``: the shipped ``default``).

    Returns:
        (model in eval mode, the checkpoint's ``meta`` dict).

    Raises:
        CheckpointError: one line naming the file: unreadable (missing, a directory, empty,
            truncated, not a safe ``torch.save`` file), other architecture/version, a config
            field of the wrong type or out of its range (named by its path, e.g.
            ``encoder.hidden``, with the allowed range; checked before any tensor is
            allocated), or parameters that do not match (named with both shapes).
    """
    path = Path(checkpoint) if checkpoint is not None else Path(default)
    if checkpoint is None and not path.is_file():
        raise CheckpointError(
            f"{path}: the shipped THOMAS checkpoint is missing; train one with "
            "`thomas-env train --predictor thomas-v0 --out PATH` and pass checkpoint=PATH"
        )
    model, meta = load_checkpoint_model(path, ThomasModel, ThomasConfig,
                                        from_dict=ThomasConfig.from_dict)
    return model, meta


class ThomasPredictor(DevicePlacement, ScenePredictor, Predictor):
    """``thomas-v0``: THOMAS with scene-mode recombination (joint forecasts).

    Args:
        checkpoint: checkpoint path (default: the shipped ``thomas-v0.pt``).
        model: an in-memory :class:`ThomasModel` instead of a checkpoint (training, tests).
        hard: hard selection in the recombination (default: the checkpoint's config, soft).
        refine: refinement counts (N1, N2) overriding the config (the appendix's N sweep).
        dense: use the dense decoder (every 0.5 m point) instead of the hierarchy.
        oversize: ``"split"`` (default; warn and predict in groups of nearby agents) or
            ``"error"`` for scenes with more than ``max_agents`` present agents.
        max_agents: agents per pass (default: the config's, 128).
        batch_scenes: scenes per forward pass.
        threads: torch CPU threads to use (default: leave torch's setting).
        device: ``"auto"``, ``"cpu"``, ``"cuda"``, ``"cuda:N"`` (default: the CPU, or where
            ``model`` is); CUDA where there is none is a ConfigError, never a fallback.
        precision: ``"32"`` (default) or ``"bf16-mixed"`` (the networks under bfloat16
            autocast, :func:`predictors.common.device.autocast_networks`).
        sampler: ``"mr"`` (default: the paper's miss-rate-optimal sampler, unchanged) or
            ``"occupancy"`` (the opt-in occupancy-aware variant, a departure from the paper:
            picks 2..K avoid the other agents' first-pick trajectories;
            :func:`predictors.thomas.sampling.infer_occupancy`).
        occupancy: :class:`~predictors.thomas.sampling.OccupancyConfig` (or a dict of its
            fields) of the variant (default: its defaults).
    """

    name = "thomas-v0"
    joint = True
    #: the sampler used when ``sampler=`` is not given
    default_sampler = "mr"
    #: the checkpoint loaded when neither ``checkpoint=`` nor ``model=`` is given
    default_checkpoint = DEFAULT_CHECKPOINT

    def __init__(self, checkpoint: str | os.PathLike | None = None, *,
                 model: ThomasModel | None = None, hard: bool | None = None,
                 refine: tuple[int, ...] | None = None, dense: bool = False,
                 oversize: str = "split", max_agents: int | None = None,
                 batch_scenes: int = 16, threads: int | None = None,
                 device: str | torch.device | None = None, precision: str | None = None,
                 sampler: str | None = None, occupancy=None) -> None:
        from predictors.thomas.sampling import OccupancyConfig

        sampler = self.default_sampler if sampler is None else sampler
        if sampler not in SAMPLERS:
            raise ConfigError(f"sampler {sampler!r}; choose one of {', '.join(SAMPLERS)}")
        if isinstance(occupancy, dict):
            occupancy = OccupancyConfig(**occupancy)
        self.sampler = sampler
        self.occupancy = occupancy if occupancy is not None else OccupancyConfig()
        self.resolve_for(model, device)  # a bad device fails before the checkpoint is read
        if model is None:
            model, meta = load_model(checkpoint, default=self.default_checkpoint)
        else:
            meta = {}
        self.model = model
        self._place(device, precision)
        self.meta = meta
        cfg = model.cfg
        self.cfg = cfg
        self.features_cfg = cfg.features
        self.hard = hard
        self.refine = None if refine is None else tuple(int(n) for n in refine)
        if self.refine is not None:
            # validates the counts against the grid
            type(cfg.decoder)(**{**cfg.decoder.__dict__, "refine": self.refine})
        self.dense = bool(dense)
        self.oversize = oversize
        self.max_agents = int(max_agents or cfg.max_agents)
        self.batch_scenes = int(batch_scenes)
        self.threads = threads
        self.num_modes = cfg.recombination.modes if self.joint else cfg.sampler.k

    def heatmap(self, snapshot, agent: int) -> dict:
        """THOMAS's final heatmap of one agent (the paper's figures): every cell of the finest
        level evaluated at each location of the hierarchy.

        Args:
            snapshot: the snapshot (as given to :meth:`predict`).
            agent: index of the agent in ``snapshot`` (present at its current step).

        Returns:
            ``{"xy": (P, 2) cell centres [m] in the snapshot's frame, "value": (P,) heatmap
            values (sigmoid of the decoder's logits), "size": (P,) cell sides [m]}``.

        Raises:
            PredictorError: the agent is not present.
        """
        import numpy as np

        from predictors.common.encoder import from_agent_frame
        from predictors.common.features import build_features
        from thomas_env.errors import PredictorError
        from thomas_env.geometry.frames import from_frame

        feat = build_features(snapshot, self.features_cfg)
        rows = np.flatnonzero(feat.agent_index == int(agent))
        if rows.size == 0:
            raise PredictorError(f"agent {agent} is not present at the current step",
                                 predictor=getattr(self, "name", "thomas"),
                                 case=snapshot.scene_id, step=snapshot.step, field="agent")
        i = int(rows[0])
        batch = collate([feat]).to(self.device)
        with self._evaluating(threads=False), self._inference():
            enc = self.model.encoder(batch)
            heat = self.model.heatmap(enc, batch, slice(i, i + 1), refine=self.refine,
                                      dense=self.dense)
        xy, val, size = [], [], []
        for lv in heat.levels:
            keep = ~lv.refined[0]
            xy.append(lv.xy[0][keep])
            val.append(torch.sigmoid(lv.logits[0][keep]))
            size.append(torch.full((int(keep.sum()),), float(lv.resolution)))
        xy_scene = from_agent_frame(torch.cat(xy)[None], batch.pose[i: i + 1])[0]
        fr = feat.frame
        return {"xy": from_frame(xy_scene.double().cpu().numpy(), fr.origin, fr.yaw),
                "value": torch.cat(val).double().cpu().numpy(),
                "size": torch.cat(size).numpy()}

    def _run(self, feats: list[SceneFeatures]) -> list[SceneOutput]:
        with self._evaluating(), self._inference():
            batch = collate(feats).to(self.device)
            if self.sampler == "occupancy":
                from predictors.thomas.sampling import infer_occupancy

                return infer_occupancy(self.model, batch, dense=self.dense, refine=self.refine,
                                       hard=self.hard, joint=self.joint, config=self.occupancy)
            return self.model.infer(batch, dense=self.dense, refine=self.refine, hard=self.hard,
                                    joint=self.joint)


class ThomasMarginalPredictor(ThomasPredictor):
    """``thomas-marginal-v0``: the same model before recombination (samples paired by rank)."""

    name = "thomas-marginal-v0"
    joint = False


class ThomasOccupancyAwarePredictor(ThomasPredictor):
    """``thomas-occupancy-aware-v0``: ``thomas-v0`` (same checkpoint, heatmaps and
    recombination) with the occupancy-aware sampler, ``sampler="occupancy"`` (a departure from
    the paper, see :mod:`predictors.thomas.sampling`)."""

    name = "thomas-occupancy-aware-v0"
    default_sampler = "occupancy"


class ThomasRealisticPredictor(ThomasPredictor):
    """``thomas-realistic-v0``: ``thomas-v0``'s model and recipe trained on the realistic
    generated set (``thomas-env generate --realistic``: randomised maps, parked and queued
    cars, pedestrians and cyclists, tracker noise; 6 epochs, seed 0) instead of the bundled
    scenes; loads :data:`REALISTIC_CHECKPOINT` unless ``checkpoint=`` is given."""

    name = "thomas-realistic-v0"
    default_checkpoint = REALISTIC_CHECKPOINT


class ThomasRealisticV1Predictor(ThomasPredictor):
    """``thomas-realistic-v1``: ``thomas-realistic-v0``'s recipe plus the map-crop augmentation
    (``--augment-map-crop 0.5``: training also sees agents off the lane graph, as recorded maps
    leave them; 6 epochs, seed 0). The crop is for THOMAS only: it does not help ILVM or
    SceneTransformer (README, "Map crop over three seeds"). Loads :data:`REALISTIC_V1_CHECKPOINT` unless
    ``checkpoint=`` is given."""

    name = "thomas-realistic-v1"
    default_checkpoint = REALISTIC_V1_CHECKPOINT
