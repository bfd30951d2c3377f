"""Train ``thomas-conditional-v0`` (``thomas-env train --predictor thomas-conditional-v0``).

The recipe of ``thomas-v0`` (:mod:`predictors.thomas.train`: the shared loop
:func:`predictors.common.training.fit`, Adam, lr 1e-3 halved at 3/16, 6/16, 9/16 and 13/16 of
the epochs, batches of 16 scenes, at most 8 predicted agents per scene drawn at random, a
random reference agent), with one change to the training sample
(:func:`conditional_training_features`): each case is conditioned on one agent's logged
future, and that agent is left out of every loss (it is given, not predicted).

Which agent (the bundled data and INTERACTION's train/val files have no interesting agent):

* with probability ``1 - random_ego - drop`` (``ConditionConfig``; 0.7 by default) the ego of
  the evaluation rule, :func:`thomas_env.evaluation.conditional.choose_ego` (the case's
  interesting agent, else the ``tracks_to_predict`` agent logged for the whole horizon with
  the most such agents within 30 m), so training sees the question evaluation asks;
* with probability ``random_ego`` (0.2) a random present agent logged for the whole horizon
  (augmentation: a planner may ask about any agent, and it gives more varied ego-other pairs);
* with probability ``drop`` (0.1) no condition, every agent with a logged endpoint in the
  losses as for ``thomas-v0``, so that the model also forecasts unconditionally.

A case with no agent logged for the whole horizon gets no condition. The per-epoch validation
metrics are conditional: each validation case is marked with its ``choose_ego`` ego (left out
of the metrics) whose logged future is the condition, as ``thomas-env evaluate
--conditional`` does.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from predictors.common.baseline_training import strip_checkpoint as strip_baseline_checkpoint
from predictors.common.checkpoint import read_checkpoint
from predictors.common.features import build_features, training_future
from predictors.common.training import TrainConfig, _same_config, fit, training_summary
from predictors.thomas.conditional import (
    ARCH,
    VERSION,
    ConditionalSceneFeatures,
    ConditionalThomasConfig,
    ConditionalThomasModel,
    ThomasConditionalPredictor,
    with_condition,
)
from thomas_env.datatypes import Condition, Scene, Snapshot
from thomas_env.errors import CheckpointError
from thomas_env.predictor import Predictor

PREDICTOR_ID = "thomas-conditional-v0"


def conditional_training_features(scene: Scene, cfg: ConditionalThomasConfig,
                                  rng: np.random.Generator, *, max_agents: int = 8
                                  ) -> ConditionalSceneFeatures:
    """Training sample of ``scene`` at its current step (module docstring).

    The reference agent is drawn at random among the present agents, then the conditioned
    agent (evaluation rule, random, or none), then at most ``max_agents`` other agents with a
    logged position at the horizon for the losses; every present agent is encoded.
    """
    from thomas_env.evaluation.conditional import choose_ego

    fc = cfg.features
    t = fc.future_steps
    snap = Snapshot.from_scene(scene, history_steps=fc.history_steps, future_steps=t)
    fxy, fval = training_future(scene, t)
    present = snap.present
    ref = int(rng.choice(np.flatnonzero(present))) if present.any() else None
    cc = cfg.condition
    u = rng.random()
    ego = None
    full = np.flatnonzero(present & fval.all(1))
    if u >= cc.drop and full.size:
        if u < cc.drop + cc.random_ego:
            ego = int(rng.choice(full))
        else:
            ego = choose_ego(scene, t)
    cand = present & fval[:, -1]
    if ego is not None:
        cand[ego] = False
    cand = np.flatnonzero(cand)
    if len(cand) > max_agents:
        cand = rng.choice(cand, size=max_agents, replace=False)
    loss_agents = np.zeros(scene.num_agents, dtype=bool)
    loss_agents[cand] = True
    feat = build_features(snap, fc, reference=ref, future=(fxy, fval), loss_agents=loss_agents)
    return with_condition(feat, ego, None if ego is None else fxy[ego])


class _ConditionedOnLog(Predictor):
    """Validation wrapper: conditions each snapshot on its case's logged ego future."""

    def __init__(self, inner: ThomasConditionalPredictor, conditions: dict) -> None:
        self.inner = inner
        self.conditions = conditions
        self.name = inner.name
        self.num_modes = inner.num_modes
        self.supports_condition = True

    def predict_batch(self, snapshots):
        snaps = [dataclasses.replace(s, condition=self.conditions.get(s.scene_id))
                 for s in snapshots]
        return self.inner.predict_batch(snaps)

    def predict(self, snapshot):
        return self.predict_batch([snapshot])[0]


def _conditional_val(val_scenes: Sequence[Scene], future_steps: int
                     ) -> tuple[list[Scene], dict[str, Condition]]:
    from thomas_env.evaluation.conditional import conditional_case

    scenes, conds = [], {}
    for s in val_scenes:
        case = conditional_case(s, future_steps)
        if case is not None:
            scenes.append(case[0])
            conds[case[0].scene_id] = case[1]
    return scenes, conds


def train(
    train_scenes: Sequence[Scene],
    *,
    val_scenes: Sequence[Scene] | None = None,
    epochs: int = 16,
    out: str | Path | None = None,
    resume: str | Path | None = None,
    seed: int = 0,
    batch_size: int = 16,
    threads: int | None = None,
    lr: float = 1e-3,
    max_agents: int = 8,
    config: ConditionalThomasConfig | None = None,
    progress: bool = True,
    meta: dict | None = None,
    log=None,
    val_max_scenes: int | None = None,
) -> dict:
    """Train a conditional THOMAS model; the trainer behind ``thomas-env train --predictor
    thomas-conditional-v0`` (the signature of :func:`predictors.thomas.train.train`).

    Args:
        train_scenes: scenes of the train split.
        val_scenes: scenes for per-epoch conditional validation metrics (never fitted).
        epochs: training epochs (the shipped checkpoint: 6).
        out: checkpoint written after each epoch (with optimizer state, resumable).
        resume: checkpoint to continue from (its config is used; ``config`` must then be None
            or equal).
        seed: seed of the initialisation, shuffling and sampling.
        batch_size: scenes per step.
        threads: torch CPU threads (None: the machine's default, as ``TrainConfig``'s).
        lr: initial learning rate.
        max_agents: predicted (loss) agents per training scene, the ego not counted.
        config: model configuration (default :class:`ConditionalThomasConfig`).
        progress: progress bar on stderr.
        meta: provenance stored in the checkpoint.
        log: per-epoch line logger (default stderr).
        val_max_scenes: validate on this many validation scenes only (evenly spaced).

    Returns:
        Summary: ``predictor``, ``epochs``, ``minutes``, ``checkpoint``, ``parameters``,
        ``train_scenes``, ``val_scenes``, ``history`` (per-epoch losses and ``val_*``
        metrics), ``final`` (last epoch's record).
    """
    t0 = time.perf_counter()
    if resume is not None:
        ck = read_checkpoint(resume, arch=ARCH, version=VERSION)
        if config is not None:
            _same_config(ck.get("config", {}), dataclasses.asdict(config), str(resume))
        try:
            config = ConditionalThomasConfig.from_dict(ck.get("config", {}))
        except CheckpointError as e:
            raise CheckpointError(f"{resume}: {e}") from e
    config = config or ConditionalThomasConfig()
    torch.manual_seed(seed)
    model = ConditionalThomasModel(config)
    tc = TrainConfig(epochs=epochs, batch_size=batch_size, lr=lr, seed=seed,
                     max_agents=max_agents, threads=threads, val_max_scenes=val_max_scenes)
    val, conds = _conditional_val(val_scenes or [], config.features.future_steps)

    def make_features(scene: Scene, rng: np.random.Generator):
        return conditional_training_features(scene, config, rng, max_agents=tc.max_agents)

    result = fit(
        model,
        train_scenes,
        make_features=make_features,
        arch=ARCH,
        version=VERSION,
        model_config=dataclasses.asdict(config),
        config=tc,
        val_scenes=val,
        predictor_factory=lambda m: _ConditionedOnLog(ThomasConditionalPredictor(model=m),
                                                      conds),
        out=out,
        resume=resume,
        meta={**(meta or {}), "predictor": PREDICTOR_ID, "train_scenes": len(train_scenes)},
        progress=progress,
        log=log,
    )
    return training_summary(PREDICTOR_ID, result, model, train_scenes=len(train_scenes),
                            val_scenes=len(val), started=t0)


def strip_checkpoint(src: str | Path, dst: str | Path) -> Path:
    """Copy of checkpoint ``src`` without its optimizer state (the shipped, inference-only
    form); the per-epoch history moves into ``meta``."""
    return strip_baseline_checkpoint(src, dst, arch=ARCH, version=VERSION)
