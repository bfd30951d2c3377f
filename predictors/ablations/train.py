"""Trainers of the Table 2 ablations (``thomas-env train --predictor ID``).

* ``scalar-marginal-v0`` / ``scalar-joint-v0``: the whole model (encoder + scalar head +
  trajectory MLP) from scratch.
* ``heatmap-learned-marginal-v0`` / ``heatmap-learned-joint-v0``: only the learned sampler; the
  THOMAS backbone is copied, frozen, from ``thomas_checkpoint`` (default: the shipped
  ``thomas-v0`` checkpoint), so train THOMAS first.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence

from predictors.ablations.learned_sampling import LearnedSamplingConfig, LearnedSamplingModel
from predictors.ablations.predictor import (
    HeatmapLearnedJointPredictor,
    HeatmapLearnedMarginalPredictor,
    ScalarJointPredictor,
    ScalarMarginalPredictor,
)
from predictors.ablations.scalar import ScalarConfig, ScalarModel
from predictors.common.baseline_training import train_baseline
from predictors.common.features import FeatureConfig
from predictors.common.fields import config_from_dict
from predictors.common.training import (
    apply_overrides,
    init_config,
    runtime_options,
    training_runtime,
)
from thomas_env.datatypes import Scene


def _runtime(kw: dict, model_cls, config_cls, config):
    """(runtime options popped from ``kw``, the config: ``config``, else ``init``'s)."""
    rt = runtime_options(kw)
    if rt.get("init") is not None:
        if config is None and kw.get("resume") is None:
            config = init_config(rt["init"], arch=model_cls.arch, version=model_cls.version,
                                 from_dict=lambda d: config_from_dict(config_cls, d))
        rt["init"] = str(rt["init"])
    return rt, config


def _scalar(pid: str, cls, objective: str, scenes, config: ScalarConfig | None, kw) -> dict:
    overrides = kw.pop("config_overrides", None)
    rt, config = _runtime(kw, ScalarModel, ScalarConfig, config)
    cfg = dataclasses.replace(apply_overrides(config or ScalarConfig(), overrides),
                              objective=objective)
    with training_runtime(standard_features=True, **rt):
        return train_baseline(pid, scenes, model_cls=ScalarModel, config_cls=ScalarConfig,
                              config=cfg, predictor_factory=lambda m: cls(model=m), **kw)


def train_scalar_marginal(train_scenes: Sequence[Scene], *, config: ScalarConfig | None = None,
                          **kw) -> dict:
    """Scalar head with the marginal loss; keyword arguments as
    :func:`predictors.common.baseline_training.train_baseline`."""
    return _scalar("scalar-marginal-v0", ScalarMarginalPredictor, "marginal", train_scenes,
                   config, kw)


def train_scalar_joint(train_scenes: Sequence[Scene], *, config: ScalarConfig | None = None,
                       **kw) -> dict:
    """Scalar head with the joint loss."""
    return _scalar("scalar-joint-v0", ScalarJointPredictor, "joint", train_scenes, config, kw)


def _learned(pid: str, cls, objective: str, scenes, thomas_checkpoint, options, kw) -> dict:
    from predictors.thomas.predictor import load_model

    thomas, _ = load_model(thomas_checkpoint)
    rt, cfg = _runtime(kw, LearnedSamplingModel, LearnedSamplingConfig, kw.pop("config", None))
    if cfg is None:
        cfg = LearnedSamplingConfig(thomas=thomas.cfg, objective=objective, **(options or {}))
    cfg = apply_overrides(cfg, kw.pop("config_overrides", None))

    def build(c: LearnedSamplingConfig) -> LearnedSamplingModel:
        model = LearnedSamplingModel(c)
        model.thomas.load_state_dict(thomas.state_dict())
        return model

    meta = dict(kw.pop("meta", None) or {})
    meta["thomas_checkpoint"] = str(thomas_checkpoint or "shipped thomas-v0")
    with training_runtime(standard_features=True, **rt):
        return train_baseline(pid, scenes, model_cls=LearnedSamplingModel,
                              config_cls=LearnedSamplingConfig, config=cfg, build=build,
                              predictor_factory=lambda m: cls(model=m), meta=meta, **kw)


def train_learned_marginal(train_scenes: Sequence[Scene], *,
                           thomas_checkpoint: str | os.PathLike | None = None,
                           options: dict | None = None, **kw) -> dict:
    """Learned sampling with the marginal loss on the frozen THOMAS heatmaps.

    Args:
        train_scenes: scenes of the train split.
        thomas_checkpoint: the THOMAS backbone (default: the shipped ``thomas-v0``).
        options: extra :class:`LearnedSamplingConfig` fields (``cells``, ``hidden``, ...).
        **kw: as :func:`predictors.common.baseline_training.train_baseline`.
    """
    return _learned("heatmap-learned-marginal-v0", HeatmapLearnedMarginalPredictor, "marginal",
                    train_scenes, thomas_checkpoint, options, kw)


def train_learned_joint(train_scenes: Sequence[Scene], *,
                        thomas_checkpoint: str | os.PathLike | None = None,
                        options: dict | None = None, **kw) -> dict:
    """Learned sampling with the joint loss on the frozen THOMAS heatmaps (as
    :func:`train_learned_marginal`)."""
    return _learned("heatmap-learned-joint-v0", HeatmapLearnedJointPredictor, "joint",
                    train_scenes, thomas_checkpoint, options, kw)


def feature_config(predictor_id: str) -> FeatureConfig:
    """The feature config ``thomas-env preprocess --predictor ID`` caches for one of these
    ablations (the scalar models' default, the THOMAS backbone's for the learned ones)."""
    if predictor_id.startswith("scalar-"):
        return ScalarConfig().features
    return LearnedSamplingConfig().thomas.features
