"""``check_predictor``: test a predictor plugin against the contract in one call.

::

    from thomas_env.testing import check_predictor
    check_predictor(MyPredictor())          # raises PredictorError naming the field, or passes

What is checked, on a handful of synthetic scenes (or the scenes you pass):

1. ``predict`` returns a :class:`~thomas_env.datatypes.JointPrediction` that passes
   :meth:`JointPrediction.validate` for the snapshot's A agents and T future steps (shapes,
   finiteness, probabilities summing to one, marginal fields when present);
2. the number of scene modes equals the predictor's declared ``num_modes``;
3. every agent that is a track to predict and present at the current step is forecast
   (``agent_valid`` True);
4. agent order is kept: each forecast agent's first predicted point lies within
   ``max_first_step`` metres of that agent's own current position (a predictor that reorders
   agents, or answers in another frame, fails this on the scenes whose agents are listed in
   reverse order);
5. two calls on the same snapshot give identical arrays (determinism);
6. ``predict_batch`` returns one prediction per snapshot, in order, equal to ``predict``'s up to
   ``batch_atol`` metres;
7. the snapshot is left unchanged (no in-place writes into its arrays).

The default scenes cover: a pedestrian without size or heading, an agent absent at the current
step (one entering after the history, one leaving before the current step), a scene without
lanelets, a one-agent scene, and a scene whose agents are listed in reverse order. Nothing is
assumed about the predictor's accuracy or its equivariance under moving the scene.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence

import numpy as np

from thomas_env.datatypes import JointPrediction, LaneGraph, Scene, Snapshot, Trajectory
from thomas_env.errors import PredictorError
from thomas_env.predictor import Predictor, make_predictor, with_predict_batch
from thomas_env.testing.synthetic import synthetic_scene

_ARRAY_FIELDS = (
    "trajectories",
    "probabilities",
    "yaw",
    "agent_valid",
    "marginal_trajectories",
    "marginal_probabilities",
)


def _drop_out(scene: Scene, agent: int, from_step: int) -> Scene:
    """``scene`` with ``agent`` unobserved from ``from_step`` on (its values zeroed)."""
    tr = scene.trajectory
    valid = tr.valid.copy()
    valid[agent, from_step:] = False
    z = valid.astype(np.float64)
    new = Trajectory(
        x=tr.x * z, y=tr.y * z, yaw=tr.yaw * z, vx=tr.vx * z, vy=tr.vy * z, valid=valid,
        timestamps_ms=tr.timestamps_ms,
    )
    ttp = scene.tracks_to_predict & valid[:, scene.current_step] & valid[:, -1]
    return dataclasses.replace(scene, trajectory=new, tracks_to_predict=ttp)


def default_check_scenes() -> list[Scene]:
    """The synthetic scenes :func:`check_predictor` uses by default (see module docstring)."""
    base = synthetic_scene(num_agents=8, seed=0, with_pedestrian=True)  # ped 2, late agent 7
    leaving = _drop_out(synthetic_scene(num_agents=6, seed=1), agent=3, from_step=7)
    no_lanes = dataclasses.replace(synthetic_scene(num_agents=5, seed=2), lanes=LaneGraph.empty())
    single = synthetic_scene(num_agents=1, seed=3)
    rev = synthetic_scene(num_agents=7, seed=4, with_pedestrian=True)
    reversed_order = rev.take_agents(np.arange(rev.num_agents)[::-1])
    return [base, leaving, no_lanes, single, reversed_order]


def _snapshot_arrays(s: Snapshot) -> dict[str, np.ndarray]:
    h = s.history
    out = {f"history.{n}": getattr(h, n) for n in ("x", "y", "yaw", "vx", "vy", "valid")}
    out["agents.length"] = s.agents.length
    out["agents.width"] = s.agents.width
    out["tracks_to_predict"] = s.tracks_to_predict
    out["lanes.centerlines"] = s.lanes.centerlines
    return {k: np.array(v, copy=True) for k, v in out.items()}


def _compare(a: JointPrediction, b: JointPrediction, atol: float) -> str | None:
    """Name of the first field where ``a`` and ``b`` differ (None if they agree)."""
    for name in _ARRAY_FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        if (x is None) != (y is None):
            return name
        if x is None:
            continue
        x, y = np.asarray(x), np.asarray(y)
        if x.shape != y.shape:
            return name
        # NaN equals NaN here: entries of agents not forecast may hold anything
        nan_ok = bool(np.issubdtype(x.dtype, np.floating))
        if atol == 0.0:
            if not np.array_equal(x, y, equal_nan=nan_ok):
                return name
        elif not np.allclose(x, y, atol=atol, rtol=0.0, equal_nan=nan_ok):
            return name
    return None


def check_predictor(
    predictor: Predictor | str,
    scenes: Sequence[Scene] | None = None,
    *,
    max_first_step: float = 10.0,
    batch_atol: float = 1e-4,
) -> None:
    """Check ``predictor`` against the predictor contract; raise on the first violation.

    Args:
        predictor: a :class:`~thomas_env.predictor.Predictor` (or a registered id).
        scenes: scenes to cut snapshots from (at each scene's current step); default
            :func:`default_check_scenes`.
        max_first_step: [m] bound on the distance between an agent's current position and its
            first predicted point (checks that agent order and frame are kept).
        batch_atol: [m] tolerance between ``predict_batch`` and ``predict`` outputs.

    Raises:
        PredictorError: naming the predictor, the case, the step and the field at fault.
    """
    if isinstance(predictor, str):
        predictor = make_predictor(predictor)
    predictor = with_predict_batch(predictor)
    name = str(getattr(predictor, "name", type(predictor).__name__))
    if not callable(getattr(predictor, "predict", None)):
        raise PredictorError("has no predict() method", predictor=name, field="predict")
    scenes = list(default_check_scenes() if scenes is None else scenes)
    # writable deep copies: the env and the runner hand out read-only views (a write raises
    # there), the check lets a write happen so that it can name the array written to
    snaps = [copy.deepcopy(Snapshot.from_scene(s)) for s in scenes]
    declared = getattr(predictor, "num_modes", None)

    singles: list[JointPrediction] = []
    for snap in snaps:
        where = {"predictor": name, "case": snap.scene_id, "step": snap.step}
        before = _snapshot_arrays(snap)
        pred = _call(predictor.predict, snap, where, "predict")
        if not isinstance(pred, JointPrediction):
            raise PredictorError(
                f"predict returned {type(pred).__name__}, not JointPrediction",
                field="predict", **where,
            )
        after = _snapshot_arrays(snap)
        for key, arr in before.items():
            if not np.array_equal(arr, after[key]):
                raise PredictorError("the predictor modified its input in place",
                                     field=f"snapshot.{key}", **where)
        pred.validate(snap.num_agents, snap.future_steps, **where)
        if declared is not None and pred.num_modes != declared:
            raise PredictorError(
                f"returned {pred.num_modes} scene modes but declares num_modes={declared}",
                field="num_modes", **where,
            )
        need = snap.tracks_to_predict & snap.present & ~pred.valid_agents
        if need.any():
            ids = ", ".join(snap.agents.ids[need].tolist())
            raise PredictorError(
                f"agent_valid is False for tracks to predict present now (ids {ids})",
                field="agent_valid", **where,
            )
        _check_order(pred, snap, max_first_step, where)
        again = _call(predictor.predict, snap, where, "predict")
        if not isinstance(again, JointPrediction):
            raise PredictorError("second call did not return a JointPrediction",
                                 field="predict", **where)
        diff = _compare(pred, again, atol=0.0)
        if diff is not None:
            raise PredictorError(
                "two calls on the same snapshot differ (predictions must be deterministic)",
                field=diff, **where,
            )
        singles.append(pred)

    where = {"predictor": name, "case": "batch"}
    batch = _call(predictor.predict_batch, snaps, where, "predict_batch")
    if not isinstance(batch, Sequence) or len(batch) != len(snaps):
        n = len(batch) if isinstance(batch, Sequence) else type(batch).__name__
        raise PredictorError(f"predict_batch returned {n} predictions for {len(snaps)} snapshots",
                             field="predict_batch", **where)
    for snap, one, many in zip(snaps, singles, batch, strict=True):
        w = {"predictor": name, "case": snap.scene_id, "step": snap.step}
        if not isinstance(many, JointPrediction):
            raise PredictorError(f"predict_batch item is {type(many).__name__}",
                                 field="predict_batch", **w)
        try:
            many.validate(snap.num_agents, snap.future_steps, **w)
        except PredictorError as e:
            raise PredictorError(f"predict_batch item: {e.message}", field=e.field, **w) from e
        diff = _compare(one, many, atol=batch_atol)
        if diff is not None:
            raise PredictorError(
                "predict_batch disagrees with predict (wrong order or batching bug)",
                field=diff, **w,
            )


def _call(fn, arg, where: dict, what: str):
    try:
        return fn(arg)
    except PredictorError:
        raise
    except Exception as e:
        raise PredictorError(f"{what} raised {type(e).__name__}: {e}", field=what,
                             **where) from e


def _check_order(pred: JointPrediction, snap: Snapshot, max_first_step: float,
                 where: dict) -> None:
    ok = pred.valid_agents & snap.present
    if not ok.any():
        return
    first = pred.trajectories[:, ok, 0, :]  # (L, n, 2)
    d = np.linalg.norm(first - snap.current_xy[ok][None], axis=-1).max(axis=0)  # (n,)
    worst = int(np.argmax(d))
    if d[worst] > max_first_step:
        aid = snap.agents.ids[ok][worst]
        raise PredictorError(
            f"agent {aid}'s forecast starts {d[worst]:.1f} m from its current position "
            f"(more than {max_first_step} m): is agent order kept, and the scene frame used?",
            field="trajectories", **where,
        )
