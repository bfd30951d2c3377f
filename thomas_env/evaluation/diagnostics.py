"""Diagnostics that explain a predictor's scores rather than add new ones.

* :class:`ShuffledModes`: the mode-shuffle test. It wraps a predictor and permutes each agent's
  scene modes independently (seeded per case), which keeps every agent's set of L trajectories
  (so the marginal metrics are unchanged, exactly) and destroys the joint pairing. Scoring it
  beside the original (``thomas-env evaluate --shuffle-modes``) measures what the pairing buys:
  for a model whose scene modes are coordinated, SMR and SCR rise when shuffled; when they do
  not move, the joint metrics are set by each agent's own set of modes.
* :func:`standing_motion`: how far a predictor moves the agents that stood still for their
  whole history (parked and queued cars): the most probable scene mode's displacement at the
  horizon. Real scenes are full of them; a model trained on moving traffic only moves them.
"""

from __future__ import annotations

import dataclasses
import zlib
from collections.abc import Sequence

import numpy as np

from thomas_env.datatypes import JointPrediction, Snapshot
from thomas_env.predictor import Predictor


class ShuffledModes(Predictor):
    """``inner``'s predictions with each agent's modes permuted independently.

    Args:
        inner: the predictor to wrap.
        seed: base seed; the permutation of a case depends only on ``seed``, the case id and
            the step, not on batching or order.
        label_seed: name the row ``<inner>[modes shuffled, seed S]`` (for several draws).

    The scene-mode probabilities are kept as they are (they no longer describe the shuffled
    modes; with K >= L they do not enter the metrics). Yaw, when given, is permuted with the
    positions; marginal trajectories are left alone.
    """

    def __init__(self, inner: Predictor, seed: int = 0, label_seed: bool = False) -> None:
        self.inner = inner
        self.seed = int(seed)
        tag = f"modes shuffled, seed {self.seed}" if label_seed else "modes shuffled"
        self.name = f"{getattr(inner, 'name', type(inner).__name__)}[{tag}]"
        self.num_modes = getattr(inner, "num_modes", 1)

    def predict(self, snapshot: Snapshot) -> JointPrediction:
        return self.predict_batch([snapshot])[0]

    def predict_batch(self, snapshots: Sequence[Snapshot]) -> list[JointPrediction]:
        preds = self.inner.predict_batch(list(snapshots))
        return [self._shuffle(p, s) for p, s in zip(preds, snapshots, strict=True)]

    def _shuffle(self, pred: JointPrediction, snap: Snapshot) -> JointPrediction:
        tr = np.asarray(pred.trajectories)
        modes, agents = tr.shape[:2]
        rng = np.random.default_rng(
            [self.seed, zlib.crc32(str(snap.scene_id).encode()), int(snap.step)])
        perm = np.argsort(rng.random((modes, agents)), axis=0)  # (L, A), a permutation per agent
        tr = np.take_along_axis(tr, perm[:, :, None, None], axis=0)
        yaw = None if pred.yaw is None else np.take_along_axis(np.asarray(pred.yaw),
                                                               perm[:, :, None], axis=0)
        return dataclasses.replace(pred, trajectories=tr, yaw=yaw)


#: an agent "stands" when no position of its history lies further than this from its last one
STANDING_RADIUS = 0.1  # [m]
#: a standing agent counts as "moved" when the top mode ends further than this from it
MOVED_DISTANCE = 1.0  # [m]


def standing_motion(predictor: Predictor, scenes: Sequence, *, still: float = STANDING_RADIUS,
                    moved: float = MOVED_DISTANCE, history_steps: int | None = None,
                    future_steps: int | None = None, batch_size: int = 64) -> dict:
    """How far ``predictor`` moves the scored agents that stood still in their history.

    An agent stands when it is scored (``tracks_to_predict``), valid at the current step and
    at least one earlier step, and none of its valid history positions lies more than
    ``still`` metres from its current one. For each such agent the most probable scene mode's
    position at the last predicted step is compared with the current position.

    Args:
        predictor: any predictor.
        scenes: scenes whose current step is the last history step.
        still: standing radius [m]. moved: displacement that counts as moving it [m].
        history_steps, future_steps: snapshot lengths (default: the snapshot's defaults).
        batch_size: snapshots per ``predict_batch``.

    Returns:
        ``{"agents": n, "mean_m": mean displacement [m] (None when n = 0),
        "moved_share": share displaced more than ``moved`` (0..1, None when n = 0)}``.
    """
    kw = {}
    if history_steps is not None:
        kw["history_steps"] = int(history_steps)
    if future_steps is not None:
        kw["future_steps"] = int(future_steps)
    snaps = [Snapshot.from_scene(sc, **kw) for sc in scenes]
    dist: list[float] = []
    for i in range(0, len(snaps), max(1, int(batch_size))):
        chunk = snaps[i:i + batch_size]
        for snap, pred in zip(chunk, predictor.predict_batch(chunk), strict=True):
            top = int(np.argmax(np.asarray(pred.probabilities)))
            h = snap.history
            scored = np.asarray(snap.tracks_to_predict, dtype=bool)
            for a in np.flatnonzero(scored & h.valid[:, -1]):
                v = h.valid[a]
                if v.sum() < 2:
                    continue
                x, y = h.x[a][v], h.y[a][v]
                if np.hypot(x - x[-1], y - y[-1]).max() > still:
                    continue
                end = np.asarray(pred.trajectories)[top, a, -1]
                dist.append(float(np.hypot(end[0] - x[-1], end[1] - y[-1])))
    d = np.asarray(dist)
    return {"agents": int(d.size), "mean_m": float(d.mean()) if d.size else None,
            "moved_share": float((d > moved).mean()) if d.size else None}
