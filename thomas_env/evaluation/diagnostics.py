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
* :func:`error_bands`: minFDE by speed, by distance from the lane graph and by what the agent
  did next.
* :func:`miss_groups`: which scored agents SMR's best scene mode misses (standing, slow,
  moving), against those that every mode misses: whether a gap is marginal coverage or the
  combination of the agents' modes into scene modes.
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


def standing_motion(predictor: Predictor | None, scenes: Sequence, *,
                    still: float = STANDING_RADIUS, moved: float = MOVED_DISTANCE,
                    history_steps: int | None = None, future_steps: int | None = None,
                    batch_size: int = 64, predictions: Sequence | None = None) -> dict:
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
        predictions: the predictor's predictions of ``scenes`` (one per scene, made from
            these snapshots) to use instead of predicting again; then ``predictor`` may be
            None.

    Returns:
        ``{"agents": n, "mean_m": mean displacement [m] (None when n = 0),
        "moved_share": share displaced more than ``moved`` (0..1, None when n = 0)}``.
    """
    snaps, preds = _predicted(predictor, scenes, history_steps, future_steps, batch_size,
                              predictions)
    dist: list[float] = []
    for snap, pred in zip(snaps, preds, strict=True):
        top = int(np.argmax(np.asarray(pred.probabilities)))
        h = snap.history
        scored = np.asarray(snap.tracks_to_predict, dtype=bool)
        for a in np.flatnonzero(scored & h.valid[:, -1]):
            if not _stands(h, a, still):
                continue
            end = np.asarray(pred.trajectories)[top, a, -1]
            dist.append(float(np.hypot(end[0] - h.x[a, -1], end[1] - h.y[a, -1])))
    d = np.asarray(dist)
    return {"agents": int(d.size), "mean_m": float(d.mean()) if d.size else None,
            "moved_share": float((d > moved).mean()) if d.size else None}


def _stands(h, a: int, still: float) -> bool:
    """Whether agent ``a`` of history ``h`` stood still: present at the current step and at
    least one earlier step, no present position further than ``still`` [m] from the current
    one (:func:`standing_motion`, :func:`miss_groups`)."""
    v = h.valid[a]
    if not v[-1] or v.sum() < 2:
        return False
    x, y = h.x[a][v], h.y[a][v]
    return bool(np.hypot(x - x[-1], y - y[-1]).max() <= still)


#: [m/s] speed bands of :func:`error_bands` (the last observed step's speed)
SPEED_BANDS = (0.0, 0.5, 3.0, 8.0, float("inf"))
#: [m] bands of the distance from an agent's current position to the nearest lane centerline
LANE_BANDS = (0.0, 2.0, 5.0, 15.0, float("inf"))
#: bands of an agent's logged progress: the distance it covers by the horizon over the distance
#: at its current speed (below 0.8: it brakes; 0.8 to 1.2: steady; above 1.2: it speeds up)
PROGRESS_BANDS = (0.0, 0.8, 1.2, float("inf"))
#: [m/s] agents slower than this at the current step are left out of the progress bands
PROGRESS_MIN_SPEED = 1.0


def lane_distance(lanes, xy: np.ndarray) -> np.ndarray:
    """(N,) distance [m] from each point of ``xy`` (N, 2) to the nearest segment of any lane
    centerline of ``lanes`` (a :class:`~thomas_env.datatypes.LaneGraph`); inf without lanes."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    segs = [np.stack([c[:-1], c[1:]], 1) for c in lanes.centerlines if len(c) >= 2]
    singles = [c for c in lanes.centerlines if len(c) == 1]
    if singles:
        segs.append(np.stack([np.concatenate(singles)] * 2, 1))
    if not segs or xy.shape[0] == 0:
        return np.full(xy.shape[0], np.inf)
    s = np.concatenate(segs).astype(np.float64)  # (S, 2, 2)
    a, d = s[:, 0], s[:, 1] - s[:, 0]
    rel = xy[:, None] - a[None]  # (N, S, 2)
    t = np.clip((rel * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-12), 0.0, 1.0)
    near = rel - t[..., None] * d
    return np.hypot(near[..., 0], near[..., 1]).min(axis=1)


def error_bands(predictor: Predictor | None, scenes: Sequence, *, k: int = 6,
                speed_bands: Sequence[float] = SPEED_BANDS,
                lane_bands: Sequence[float] = LANE_BANDS,
                progress_bands: Sequence[float] = PROGRESS_BANDS,
                history_steps: int | None = None, future_steps: int | None = None,
                batch_size: int = 64, predictions: Sequence | None = None) -> dict:
    """Each scored agent's marginal minFDE over the ``k`` most probable scene modes, grouped
    by its speed at the current step, by its distance from the lane graph and by what it did
    next: where a predictor loses (standing, slow or fast agents; agents on the lanes or off
    the map; agents that brake, keep their speed or speed up).

    An agent counts when it is scored, valid at the current step and logged at the last
    predicted step. Its progress is the straight-line distance it covers from the current
    step to the horizon in the log, over its current speed times the horizon [s]; only agents
    at :data:`PROGRESS_MIN_SPEED` or faster get one (the progress bands hold those). Bands are
    half-open ``[low, high)``.

    Args:
        predictor: any predictor.
        scenes: scenes whose current step is the last history step, with the logged future.
        k: modes taken, most probable first.
        speed_bands: band edges [m/s]; lane_bands: band edges [m]; progress_bands: band
            edges (ratios).
        history_steps, future_steps: snapshot lengths (default: the snapshot's defaults).
        batch_size: snapshots per ``predict_batch``.
        predictions: as for :func:`standing_motion`.

    Returns:
        ``{"agents": n, "minFDE": mean [m], "speed": [{"low", "high", "agents", "minFDE"}],
        "lane_distance": [...], "progress": [...]}`` (minFDE None for an empty band, high
        None for the unbounded last band).
    """
    snaps, preds = _predicted(predictor, scenes, history_steps, future_steps, batch_size,
                              predictions)
    rows: list[tuple[float, float, float, float]] = []  # (speed, lane dist., minFDE, progress)
    for sc, snap, pred in zip(scenes, snaps, preds, strict=True):
        tr = np.asarray(pred.trajectories)
        order = np.argsort(-np.asarray(pred.probabilities), kind="stable")[:k]
        horizon = tr.shape[2]
        t_end = snap.step + horizon
        if t_end >= sc.num_steps:
            continue
        h = snap.history
        log = sc.trajectory
        scored = np.asarray(snap.tracks_to_predict, dtype=bool) & h.valid[:, -1]
        agents = np.flatnonzero(scored & np.asarray(log.valid[:, t_end], dtype=bool))
        if agents.size == 0:
            continue
        here = np.stack([h.x[agents, -1], h.y[agents, -1]], -1)
        lane_d = lane_distance(snap.lanes, here)
        seconds = horizon * float(sc.dt)
        for j, a in enumerate(agents):
            end = tr[order, a, -1]  # (k, 2)
            fde = np.hypot(end[:, 0] - log.x[a, t_end], end[:, 1] - log.y[a, t_end]).min()
            speed = float(np.hypot(h.vx[a, -1], h.vy[a, -1]))
            moved = float(np.hypot(log.x[a, t_end] - here[j, 0], log.y[a, t_end] - here[j, 1]))
            progress = moved / (speed * seconds) if speed >= PROGRESS_MIN_SPEED else np.nan
            rows.append((speed, float(lane_d[j]), float(fde), progress))
    r = np.asarray(rows, dtype=np.float64).reshape(-1, 4)

    def bands(col: int, edges: Sequence[float]) -> list[dict]:
        out = []
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            sel = (r[:, col] >= lo) & (r[:, col] < hi)  # NaN (no progress) is in no band
            out.append({"low": float(lo), "high": float(hi) if np.isfinite(hi) else None,
                        "agents": int(sel.sum()),
                        "minFDE": float(r[sel, 2].mean()) if sel.any() else None})
        return out

    return {"agents": int(r.shape[0]), "minFDE": float(r[:, 2].mean()) if r.size else None,
            "speed": bands(0, speed_bands), "lane_distance": bands(1, lane_bands),
            "progress": bands(3, progress_bands)}


#: [m/s] scored agents slower than this at the current step (and not standing) are "slow"
SLOW_SPEED = 1.0
#: the groups of :func:`miss_groups`, in output order
MISS_GROUPS = ("standing", "slow", "moving")


def miss_groups(predictor: Predictor | None, scenes: Sequence, *, k: int = 6,
                miss: str = "interaction", miss_speed: str = "own",
                still: float = STANDING_RADIUS, slow: float = SLOW_SPEED,
                history_steps: int | None = None, future_steps: int | None = None,
                batch_size: int = 64, predictions: Sequence | None = None) -> dict:
    """The scored agents that the best scene mode misses, by group, beside those that every
    mode misses.

    Per case the best scene mode is the one SMR takes: the valid mode (of the first ``k``,
    most probable first) with the fewest missed scored agents, the more probable one on a tie.
    Misses are SMR's own (:func:`thomas_env.metrics.agent_misses`: the ``miss`` test at the
    horizon, an agent without a forecast always missed). A scored agent is ``standing`` when it
    is present at the current step and at least one earlier history step, none further than
    ``still`` [m] from its current position (as :func:`standing_motion`), else ``slow`` below ``slow`` [m/s] at the current
    step, else ``moving``. An agent missed by the best mode but not by every mode is one the
    predictor had in some mode and the scene-level combination dropped.

    Args:
        predictor, predictions, history_steps, future_steps, batch_size: as for
            :func:`standing_motion`.
        scenes: scenes whose current step is the last history step, with the logged future.
        k, miss, miss_speed: the metric protocol (:class:`~thomas_env.metrics.MetricConfig`).
        still: standing radius [m]. slow: speed below which a moving agent is slow [m/s].

    Returns:
        ``{"cases": scored cases, "agents": scored agents, "SMR": mean of the cases' best-mode
        miss fractions (equal to the SMR metric), "groups": {group: {"agents",
        "best_mode_missed", "all_modes_missed"}}}`` with the groups of :data:`MISS_GROUPS`.
    """
    from thomas_env.datatypes.prediction import FUTURE_STEPS
    from thomas_env.metrics import MetricConfig, agent_misses, build_inputs

    snaps, preds = _predicted(predictor, scenes, history_steps, future_steps, batch_size,
                              predictions)
    fs = FUTURE_STEPS if future_steps is None else int(future_steps)
    groups = {g: {"agents": 0, "best_mode_missed": 0, "all_modes_missed": 0}
              for g in MISS_GROUPS}
    fractions: list[float] = []
    if scenes:
        inputs = build_inputs(list(scenes), list(preds), future_steps=fs, k=k)
        m, mv, scored = agent_misses(inputs, MetricConfig(k=k, miss=miss,
                                                          miss_speed=miss_speed))
        for b, snap in enumerate(snaps):
            agents = np.flatnonzero(scored[b])
            if agents.size == 0 or not mv[b].any():
                continue
            mb = m[b][mv[b]][:, agents]  # (valid modes, scored agents)
            best = int(np.argmin(mb.sum(1)))
            fractions.append(float(mb[best].mean()))
            h = snap.history
            for j, a in enumerate(agents):
                if _stands(h, a, still):
                    g = "standing"
                elif np.hypot(h.vx[a, -1], h.vy[a, -1]) < slow:
                    g = "slow"
                else:
                    g = "moving"
                groups[g]["agents"] += 1
                groups[g]["best_mode_missed"] += int(mb[best, j])
                groups[g]["all_modes_missed"] += int(mb[:, j].all())
    return {"cases": len(fractions), "agents": sum(g["agents"] for g in groups.values()),
            "SMR": float(np.mean(fractions)) if fractions else None, "groups": groups}


def _predicted(predictor, scenes: Sequence, history_steps: int | None,
               future_steps: int | None, batch_size: int, given: Sequence | None
               ) -> tuple[list[Snapshot], list[JointPrediction]]:
    """The scenes' snapshots and ``given`` (checked to be one per snapshot) or
    ``predictor``'s predictions of them, in batches."""
    kw = {}
    if history_steps is not None:
        kw["history_steps"] = int(history_steps)
    if future_steps is not None:
        kw["future_steps"] = int(future_steps)
    snaps = [Snapshot.from_scene(sc, **kw) for sc in scenes]
    return snaps, _predictions(predictor, snaps, batch_size, given)


def _predictions(predictor, snaps: Sequence[Snapshot], batch_size: int,
                 given: Sequence | None) -> list[JointPrediction]:
    """``given`` (checked to be one per snapshot) or ``predictor``'s, in batches."""
    if given is not None:
        given = list(given)
        if len(given) != len(snaps):
            raise ValueError(f"predictions: {len(given)} for {len(snaps)} scenes")
        return given
    if predictor is None:
        raise ValueError("give a predictor or its predictions")
    out: list[JointPrediction] = []
    step = max(1, int(batch_size))
    for i in range(0, len(snaps), step):
        out.extend(predictor.predict_batch(list(snaps[i:i + step])))
    return out
