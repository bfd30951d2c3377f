"""Predictor plugins of the Table 2 ablations.

======================================  ====================================================
id                                      model
======================================  ====================================================
``scalar-marginal-v0``                  scalar head, marginal loss (:mod:`.scalar`)
``scalar-joint-v0``                     scalar head, joint loss
``heatmap-learned-marginal-v0``         THOMAS heatmap + learned sampling, marginal loss
                                        (:mod:`.learned_sampling`)
``heatmap-learned-joint-v0``            THOMAS heatmap + learned sampling, joint loss
``thomas-collision-aware-v0``           THOMAS heatmap + collision-aware algorithmic sampling
                                        (:mod:`.heatmap`, :mod:`.collision_aware`)
======================================  ====================================================

("Heat / Algo / Marg" is ``thomas-marginal-v0`` and "Heat / Combi / Joint" is ``thomas-v0``.)
Each trained plugin loads its shipped checkpoint ``predictors/ablations/checkpoints/<id>.pt``
by default, or any checkpoint by path; a checkpoint of another architecture, or trained with
the other objective, raises :class:`~thomas_env.errors.CheckpointError`.
"""

from __future__ import annotations

from pathlib import Path

from predictors.ablations.heatmap import CollisionAwarePredictor
from predictors.ablations.learned_sampling import LearnedSamplingConfig, LearnedSamplingModel
from predictors.ablations.scalar import ScalarConfig, ScalarModel
from predictors.common.adapter import CheckpointDevice
from predictors.common.endpoint import CheckpointPredictor
from thomas_env.errors import CheckpointError

CHECKPOINT_DIR = Path(__file__).resolve().parent / "checkpoints"


class _ObjectivePredictor(CheckpointDevice, CheckpointPredictor):
    """A trained ablation (``device=`` / ``precision=`` as
    :class:`~predictors.common.adapter.CheckpointDevice`)."""

    objective = "marginal"

    def __init__(self, checkpoint=None, **kw) -> None:
        super().__init__(checkpoint, **kw)
        got = self.model.cfg.objective
        if got != self.objective:
            where = self.checkpoint or "the given model"
            raise CheckpointError(
                f"{where}: config 'objective' is {got!r}, {self.predictor_id} expects "
                f"{self.objective!r} (checkpoint of the other ablation)")


class ScalarMarginalPredictor(_ObjectivePredictor):
    """Scalar multimodal head trained with the marginal loss (K = 6 modes paired by rank)."""

    model_cls = ScalarModel
    config_cls = ScalarConfig
    predictor_id = name = "scalar-marginal-v0"
    default_checkpoint = CHECKPOINT_DIR / "scalar-marginal-v0.pt"
    objective = "marginal"


class ScalarJointPredictor(_ObjectivePredictor):
    """Scalar multimodal head trained with the joint (scene-level) loss."""

    model_cls = ScalarModel
    config_cls = ScalarConfig
    predictor_id = name = "scalar-joint-v0"
    default_checkpoint = CHECKPOINT_DIR / "scalar-joint-v0.pt"
    objective = "joint"


class _BackboneHeatmap:
    """``heatmap(snapshot, agent)`` of the frozen THOMAS backbone whose heatmap the learned
    sampler draws its endpoints from (``thomas-env render --heatmap``, as for thomas-v0)."""

    def heatmap(self, snapshot, agent: int) -> dict:
        """:meth:`predictors.thomas.predictor.ThomasPredictor.heatmap` of ``self.model.thomas``
        (same arguments and returns)."""
        from predictors.thomas.predictor import ThomasPredictor

        backbone = ThomasPredictor(model=self.model.thomas,
                                   precision=getattr(self, "precision", None))
        backbone.name = self.name
        return backbone.heatmap(snapshot, agent)


class HeatmapLearnedMarginalPredictor(_BackboneHeatmap, _ObjectivePredictor):
    """THOMAS heatmap + learned sampling trained with the marginal loss."""

    model_cls = LearnedSamplingModel
    config_cls = LearnedSamplingConfig
    predictor_id = name = "heatmap-learned-marginal-v0"
    default_checkpoint = CHECKPOINT_DIR / "heatmap-learned-marginal-v0.pt"
    objective = "marginal"


class HeatmapLearnedJointPredictor(_BackboneHeatmap, _ObjectivePredictor):
    """THOMAS heatmap + learned sampling trained with the joint loss."""

    model_cls = LearnedSamplingModel
    config_cls = LearnedSamplingConfig
    predictor_id = name = "heatmap-learned-joint-v0"
    default_checkpoint = CHECKPOINT_DIR / "heatmap-learned-joint-v0.pt"
    objective = "joint"


__all__ = [
    "CHECKPOINT_DIR",
    "CollisionAwarePredictor",
    "HeatmapLearnedJointPredictor",
    "HeatmapLearnedMarginalPredictor",
    "ScalarJointPredictor",
    "ScalarMarginalPredictor",
]
