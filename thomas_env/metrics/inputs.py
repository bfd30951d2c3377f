"""Metric inputs, config and results: the arrays every metric function reads.

Protocol rules fixed here (and relied on by every metric):

* **Scored agents** (``target``): ``tracks_to_predict`` and not the ego (``interesting_agent``)
  and valid in the ground truth at the final future step. INTERACTION targets always have full
  futures; for other data with partial ground truth, ADE-type metrics average over the valid
  steps only and FDE / miss use the final step, which is therefore required.
* **Missing forecasts** (``pred_valid`` False for a target, e.g. ``--allow-missing`` in
  submission scoring or ``JointPrediction.agent_valid`` False): the agent counts as a miss in
  every mode (MR, SMR, cSMR) and is left out of the displacement averages and of the collision
  checks.
* **Modes**: ``K`` slots ordered by decreasing probability; slots with ``mode_valid`` False
  (a predictor with fewer modes) are ignored by every min and by SCR's denominator.
* **Unsized agents** (``size_valid`` False: INTERACTION pedestrians/bicycles):
  ``MetricConfig.unsized_rule = "nominal"`` (default) gives them a nominal
  ``unsized_length`` x ``unsized_width`` footprint (0.5 m x 0.5 m: one circle centre of width
  0.5 m in the circle model, a 0.5 m square in the box model); ``"ignore"`` leaves them out of
  the collision checks.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from thomas_env.datatypes import FUTURE_STEPS, NUM_MODES, JointPrediction, Scene
from thomas_env.errors import ConfigError, PredictorError
from thomas_env.geometry.yaw import estimate_yaw

MISS_RULES = ("interaction", "radius2")
MISS_SPEEDS = ("own", "ego")
COLLISION_KERNELS = ("circles", "boxes")
UNSIZED_RULES = ("nominal", "ignore")


@dataclass(frozen=True, eq=False)
class MetricInputs:
    """Batched, padded arrays for ``B`` cases, ``N`` agents, ``K`` modes, ``T`` future steps.

    All positions are in each case's scene frame [m], headings [rad] counter-clockwise from +x,
    velocities [m/s]. Padding agents have ``gt_valid``, ``target`` and ``ego`` False.

    Attributes:
        pred_xy: (B, K, N, T, 2) predicted positions; mode slots ordered by decreasing
            probability.
        pred_yaw: (B, K, N, T) predicted headings, or None (collision metrics then estimate
            them with :func:`thomas_env.geometry.yaw.estimate_yaw`).
        mode_valid: (B, K) bool, False for empty mode slots.
        mode_prob: (B, K) mode probabilities (0 for empty slots).
        gt_xy: (B, N, T, 2) logged future positions.
        gt_yaw: (B, N, T) logged future headings.
        gt_vel: (B, N, T, 2) logged future velocities.
        gt_valid: (B, N, T) bool, logged future present.
        target: (B, N) bool, scored agents (see the module docstring).
        ego: (B, N) bool, the case's ego (``interesting_agent``); at most one per case.
        length, width: (B, N) footprint [m] (0 where ``size_valid`` is False).
        size_valid: (B, N) bool, False where the data carry no size.
        types: (B, N) agent types (str, or int codes); '' for padding.
        current_xy: (B, N, 2) positions at the prediction time.
        current_yaw: (B, N) headings at the prediction time.
        case_ids: (B,) str case ids (``scenario/case_id``).
        pred_valid: optional (B, N) bool, False for agents without a forecast (default: all
            forecast).
    """

    pred_xy: np.ndarray
    pred_yaw: np.ndarray | None
    mode_valid: np.ndarray
    mode_prob: np.ndarray
    gt_xy: np.ndarray
    gt_yaw: np.ndarray
    gt_vel: np.ndarray
    gt_valid: np.ndarray
    target: np.ndarray
    ego: np.ndarray
    length: np.ndarray
    width: np.ndarray
    size_valid: np.ndarray
    types: np.ndarray
    current_xy: np.ndarray
    current_yaw: np.ndarray
    case_ids: np.ndarray
    pred_valid: np.ndarray | None = None

    @property
    def num_cases(self) -> int:
        return int(self.pred_xy.shape[0])

    @property
    def num_modes(self) -> int:
        return int(self.pred_xy.shape[1])

    @property
    def num_agents(self) -> int:
        return int(self.pred_xy.shape[2])

    @property
    def num_steps(self) -> int:
        return int(self.pred_xy.shape[3])

    @property
    def forecast(self) -> np.ndarray:
        """(B, N) bool, agents with a forecast (``pred_valid`` or all True)."""
        if self.pred_valid is None:
            return np.ones(self.target.shape, dtype=bool)
        return self.pred_valid

    def take(self, idx) -> MetricInputs:
        """The cases ``idx`` (slice, int indices or bool mask)."""
        kw = {}
        for name in self.__dataclass_fields__:
            v = getattr(self, name)
            kw[name] = None if v is None else v[idx]
        return MetricInputs(**kw)

    def validate(self) -> None:
        """Check shapes and finiteness of the scored entries; raise ``ValueError``."""
        b, k, n, t, two = self.pred_xy.shape
        if two != 2:
            raise ValueError(f"pred_xy must be (B, K, N, T, 2), got {self.pred_xy.shape}")
        shapes = {
            "mode_valid": (b, k),
            "mode_prob": (b, k),
            "gt_xy": (b, n, t, 2),
            "gt_yaw": (b, n, t),
            "gt_vel": (b, n, t, 2),
            "gt_valid": (b, n, t),
            "target": (b, n),
            "ego": (b, n),
            "length": (b, n),
            "width": (b, n),
            "size_valid": (b, n),
            "types": (b, n),
            "current_xy": (b, n, 2),
            "current_yaw": (b, n),
            "case_ids": (b,),
        }
        if self.pred_yaw is not None:
            shapes["pred_yaw"] = (b, k, n, t)
        if self.pred_valid is not None:
            shapes["pred_valid"] = (b, n)
        for name, shape in shapes.items():
            got = np.shape(getattr(self, name))
            if got != shape:
                raise ValueError(f"MetricInputs.{name} has shape {got}, expected {shape}")
        for name in ("mode_valid", "gt_valid", "target", "ego", "size_valid"):
            if getattr(self, name).dtype != np.bool_:
                raise ValueError(f"MetricInputs.{name} must be bool")
        scored = self.target & self.forecast
        if not np.isfinite(self.pred_xy.transpose(0, 2, 1, 3, 4)[scored]).all():
            raise ValueError("MetricInputs.pred_xy has NaN/inf for a scored agent")


@dataclass(frozen=True)
class MetricConfig:
    """Which metrics to compute and the protocol options.

    Attributes:
        k: number of modes used (the first ``k`` slots, i.e. the ``k`` most likely) [modes].
        miss: miss test, ``"interaction"`` (1 m lateral, speed-dependent longitudinal, in the
            ground-truth final-heading frame) or ``"radius2"`` (endpoint error > 2 m).
        miss_speed: speed for the INTERACTION longitudinal threshold: ``"own"`` (each agent's
            final ground-truth speed; default) or ``"ego"`` (the ego's final ground-truth speed
            as the README words it; cases without a valid ego fall back to ``"own"``).
        collision: collision kernel for SCR, cSMR and EgoCollisionRate: ``"circles"``
            (INTERPRET scorer; default) or ``"boxes"`` (oriented-box SAT overlap).
        metrics: names to compute, or None for every registered metric.
        unsized_rule: ``"nominal"`` (footprint ``unsized_length`` x ``unsized_width``) or
            ``"ignore"`` (no collision checks) for agents with ``size_valid`` False.
        unsized_length: nominal footprint length [m].
        unsized_width: nominal footprint width [m].
        yaw_min_speed: below this speed the estimated heading of a prediction without yaw holds
            the previous heading [m/s].
        dt: step between future samples [s] (for yaw estimation).
        chunk_cases: cases per chunk of the pairwise collision work (bounds memory).
    """

    k: int = NUM_MODES  # [modes]
    miss: str = "interaction"
    miss_speed: str = "own"
    collision: str = "circles"
    metrics: tuple[str, ...] | None = None
    unsized_rule: str = "nominal"
    unsized_length: float = 0.5  # [m]
    unsized_width: float = 0.5  # [m]
    yaw_min_speed: float = 0.5  # [m/s]
    dt: float = 0.1  # [s]
    chunk_cases: int = 32

    def __post_init__(self) -> None:
        if self.k < 1:
            raise ConfigError(f"k must be >= 1, got {self.k}")
        if isinstance(self.metrics, str):
            raise ConfigError(f"MetricConfig.metrics={self.metrics!r}: give a sequence of "
                              "metric names, not one string")
        if self.metrics is not None:  # a list given: kept as a tuple (the config is frozen)
            object.__setattr__(self, "metrics", tuple(self.metrics))
        for name, allowed in (
            ("miss", MISS_RULES),
            ("miss_speed", MISS_SPEEDS),
            ("collision", COLLISION_KERNELS),
            ("unsized_rule", UNSIZED_RULES),
        ):
            if getattr(self, name) not in allowed:
                raise ConfigError(
                    f"MetricConfig.{name}={getattr(self, name)!r}; choose one of {allowed}"
                )
        if self.chunk_cases < 1:
            raise ConfigError("chunk_cases must be >= 1")


@dataclass(frozen=True, eq=False)
class MetricValue:
    """One metric over ``B`` cases.

    Attributes:
        value: (B,) float64 per-case value (a fraction for rates); 0 where invalid.
        valid: (B,) bool, False for cases the metric does not apply to (no scored agents, no
            valid mode, no ego for EgoCollisionRate).
        note: protocol remark (kernel used, SCR's denominator), '' if none.
    """

    value: np.ndarray
    valid: np.ndarray
    note: str = ""

    def mean(self) -> float:
        """Average over the valid cases (NaN if none)."""
        if not self.valid.any():
            return float("nan")
        return float(self.value[self.valid].mean())


def _clear_unforecast(xy: np.ndarray, yaw: np.ndarray, valid: np.ndarray) -> None:
    """Zero, in place, the (K, A, T, 2) positions ``xy`` and (K, A, T) headings ``yaw`` of the
    agents a prediction did not forecast (``valid`` (A,) False): they "may hold anything",
    NaN included, and a NaN there would reach the masked means (NaN * 0 is NaN) and the
    collision check's pruning scale."""
    if not valid.all():
        xy[:, ~valid] = 0.0
        yaw[:, ~valid] = 0.0


def build_inputs(
    scenes: Sequence[Scene],
    predictions: Sequence[JointPrediction],
    *,
    step: int | None = None,
    future_steps: int = FUTURE_STEPS,
    k: int = NUM_MODES,
    yaw_min_speed: float = 0.5,
) -> MetricInputs:
    """Align each scene's logged future after ``step`` with its prediction.

    Args:
        scenes: B scenes (agent counts may differ; arrays are padded to the largest).
        predictions: B joint predictions, one per scene, over the scene's A agents and
            ``future_steps`` steps (step 1 is ``dt`` after ``step``).
        step: prediction time (index into each scene's log); default each scene's
            ``current_step``. Future steps past the end of the log are invalid.
        future_steps: T.
        k: mode slots kept: the ``k`` most probable modes; predictions with fewer modes get
            ``mode_valid`` False in the remaining slots.
        yaw_min_speed: heading-hold speed for predictions without yaw [m/s].

    Returns:
        MetricInputs with ``target = tracks_to_predict & ~interesting_agent & valid at the
        final future step`` and ``pred_valid`` from ``JointPrediction.agent_valid``.

    Raises:
        PredictorError: a prediction whose shape does not match its scene.
        ValueError: ``scenes`` and ``predictions`` differ in length.
    """
    if len(scenes) != len(predictions):
        raise ValueError(f"{len(scenes)} scenes but {len(predictions)} predictions")
    b = len(scenes)
    n = max([s.num_agents for s in scenes], default=0)
    t = future_steps
    f64 = np.float64
    pred_xy = np.zeros((b, k, n, t, 2), f64)
    pred_yaw = np.zeros((b, k, n, t), f64)
    mode_valid = np.zeros((b, k), bool)
    mode_prob = np.zeros((b, k), f64)
    gt_xy = np.zeros((b, n, t, 2), f64)
    gt_yaw = np.zeros((b, n, t), f64)
    gt_vel = np.zeros((b, n, t, 2), f64)
    gt_valid = np.zeros((b, n, t), bool)
    target = np.zeros((b, n), bool)
    ego = np.zeros((b, n), bool)
    length = np.zeros((b, n), f64)
    width = np.zeros((b, n), f64)
    size_valid = np.zeros((b, n), bool)
    types = np.full((b, n), "", dtype=object)
    current_xy = np.zeros((b, n, 2), f64)
    current_yaw = np.zeros((b, n), f64)
    pred_valid = np.zeros((b, n), bool)
    case_ids = np.empty(b, dtype=object)

    for i, (scene, pred) in enumerate(zip(scenes, predictions, strict=True)):
        a = scene.num_agents
        s = scene.current_step if step is None else int(step)
        tr = scene.trajectory
        dt = scene.dt
        case_ids[i] = scene.scene_id
        if pred.trajectories.ndim != 4 or pred.trajectories.shape[1:] != (a, t, 2):
            raise PredictorError(
                f"expected (L, {a}, {t}, 2) trajectories, got {pred.trajectories.shape}",
                case=scene.scene_id,
                step=s,
                field="trajectories",
            )
        # logged future s+1 .. s+t, padded invalid past the log's end
        lo, hi = s + 1, min(s + 1 + t, tr.num_steps)
        m = max(hi - lo, 0)
        if m:
            gt_xy[i, :a, :m, 0] = tr.x[:, lo:hi]
            gt_xy[i, :a, :m, 1] = tr.y[:, lo:hi]
            gt_yaw[i, :a, :m] = tr.yaw[:, lo:hi]
            gt_vel[i, :a, :m, 0] = tr.vx[:, lo:hi]
            gt_vel[i, :a, :m, 1] = tr.vy[:, lo:hi]
            gt_valid[i, :a, :m] = tr.valid[:, lo:hi]
        ego[i, :a] = scene.interesting_agent
        target[i, :a] = scene.tracks_to_predict & ~scene.interesting_agent & gt_valid[i, :a, -1]
        length[i, :a] = scene.agents.length
        width[i, :a] = scene.agents.width
        size_valid[i, :a] = scene.agents.size_valid
        types[i, :a] = np.asarray(scene.agents.types, dtype=object)
        current_xy[i, :a, 0] = tr.x[:, s]
        current_xy[i, :a, 1] = tr.y[:, s]
        current_yaw[i, :a] = tr.yaw[:, s]
        pred_valid[i, :a] = pred.valid_agents

        srt = pred.sorted_by_probability()
        kk = min(k, srt.num_modes)
        pred_xy[i, :kk, :a] = srt.trajectories[:kk]
        mode_valid[i, :kk] = True
        mode_prob[i, :kk] = srt.probabilities[:kk]
        if srt.yaw is not None:
            pred_yaw[i, :kk, :a] = srt.yaw[:kk]
        else:
            pred_yaw[i, :kk, :a] = estimate_yaw(
                srt.trajectories[:kk],
                np.broadcast_to(current_yaw[i, :a], (kk, a)),
                np.broadcast_to(current_xy[i, :a], (kk, a, 2)),
                dt=dt,
                min_speed=yaw_min_speed,
            )
        _clear_unforecast(pred_xy[i, :kk, :a], pred_yaw[i, :kk, :a], pred.valid_agents)

    return MetricInputs(
        pred_xy=pred_xy,
        pred_yaw=pred_yaw,
        mode_valid=mode_valid,
        mode_prob=mode_prob,
        gt_xy=gt_xy,
        gt_yaw=gt_yaw,
        gt_vel=gt_vel,
        gt_valid=gt_valid,
        target=target,
        ego=ego,
        length=length,
        width=width,
        size_valid=size_valid,
        types=types,
        current_xy=current_xy,
        current_yaw=current_yaw,
        case_ids=case_ids,
        pred_valid=pred_valid,
    )


def _single_case(
    scene: Scene,
    prediction: JointPrediction,
    *,
    step: int,
    future_steps: int = FUTURE_STEPS,
    k: int = NUM_MODES,
    yaw_min_speed: float = 0.5,
) -> MetricInputs:
    """:func:`build_inputs` of one case, with only the prediction's mode slots (at most
    ``k``) instead of ``k`` padded ones: every array holds the values :func:`build_inputs`
    puts there (the same casts into float64 arrays), only the trailing invalid slots are left
    out. The built-in metrics ignore those slots, so they give the same values on both (what
    the env's online scoring relies on when no other metric is registered); a metric that
    reads the number of slots would not. Falls back to :func:`build_inputs` when the
    prediction has no mode or the log ends within ``future_steps``.
    """
    a = scene.num_agents
    tr = scene.trajectory
    t = future_steps
    s = int(step)
    lo, hi = s + 1, s + 1 + t
    srt = None
    if prediction.trajectories.ndim == 4 and prediction.trajectories.shape[1:] == (a, t, 2):
        srt = prediction.sorted_by_probability()
    if srt is None or srt.num_modes < 1 or hi > tr.num_steps:
        return build_inputs([scene], [prediction], step=step, future_steps=future_steps, k=k,
                            yaw_min_speed=yaw_min_speed)
    f64 = np.float64
    kk = min(k, srt.num_modes)
    gt_xy = np.empty((1, a, t, 2), f64)
    gt_xy[0, :, :, 0] = tr.x[:, lo:hi]
    gt_xy[0, :, :, 1] = tr.y[:, lo:hi]
    gt_vel = np.empty((1, a, t, 2), f64)
    gt_vel[0, :, :, 0] = tr.vx[:, lo:hi]
    gt_vel[0, :, :, 1] = tr.vy[:, lo:hi]
    gt_valid = np.array(tr.valid[None, :, lo:hi], bool)
    interesting = np.asarray(scene.interesting_agent)
    current_xy = np.empty((1, a, 2), f64)
    current_xy[0, :, 0] = tr.x[:, s]
    current_xy[0, :, 1] = tr.y[:, s]
    current_yaw = np.array(tr.yaw[None, :, s], f64)
    pred_xy = np.array(srt.trajectories[None, :kk], f64)
    if srt.yaw is not None:
        pred_yaw = np.array(srt.yaw[None, :kk], f64)
    else:
        pred_yaw = estimate_yaw(
            srt.trajectories[:kk],
            np.broadcast_to(current_yaw[0], (kk, a)),
            np.broadcast_to(current_xy[0], (kk, a, 2)),
            dt=scene.dt,
            min_speed=yaw_min_speed,
        ).astype(f64, copy=False)[None]
    _clear_unforecast(pred_xy[0], pred_yaw[0], prediction.valid_agents)
    ag = scene.agents
    return MetricInputs(
        pred_xy=pred_xy,
        pred_yaw=pred_yaw,
        mode_valid=np.ones((1, kk), bool),
        mode_prob=np.array(srt.probabilities[None, :kk], f64),
        gt_xy=gt_xy,
        gt_yaw=np.array(tr.yaw[None, :, lo:hi], f64),
        gt_vel=gt_vel,
        gt_valid=gt_valid,
        target=(np.asarray(scene.tracks_to_predict) & ~interesting & gt_valid[0, :, -1])[None],
        ego=np.array(interesting[None], bool),
        length=np.array(ag.length[None], f64),
        width=np.array(ag.width[None], f64),
        size_valid=np.array(ag.size_valid[None], bool),
        types=np.asarray(ag.types, dtype=object)[None],
        current_xy=current_xy,
        current_yaw=current_yaw,
        case_ids=np.array([scene.scene_id], dtype=object),
        pred_valid=np.array(prediction.valid_agents[None], bool),
    )
