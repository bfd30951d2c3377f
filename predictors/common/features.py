"""From :class:`~thomas_env.datatypes.Snapshot` / :class:`~thomas_env.datatypes.Scene` to arrays.

Frames (THOMAS appendix, "Dataset processing"):

* **original frame**: the snapshot's coordinates.
* **scene frame**: the original frame translated to the reference agent's current position and
  rotated so that its current heading points along +x. The reference agent is drawn at random
  at training time and is the agent nearest the barycentre of the present agents at
  validation/test time (:func:`snapshot_frame`, the rule of
  :func:`thomas_env.datatypes.scene_frame`).
* **agent frame** of agent ``a``: origin at its current position, +x along its current heading
  (both in the scene frame). Histories, future targets, grid points and the lane points an agent
  attends to are expressed in its own frame, so the per-agent networks are invariant to where
  the agent is; the scene frame is what agent-agent interaction and recombination see.

Only agents **present at the current step** (``history.valid[:, -1]``) are encoded and
forecast; :attr:`SceneFeatures.agent_index` maps them back to the snapshot's agents.

:func:`build_features` makes one :class:`SceneFeatures` (numpy); :func:`collate` stacks many
into a :class:`Batch` of torch tensors with flat agent / lanelet axes (graph-batching style,
edges offset per scene) plus a padded ``(B, A_max)`` index for per-scene attention.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from predictors.common.fields import Flag, Int, Real, check_fields
from thomas_env.datatypes import FUTURE_STEPS, HISTORY_STEPS, LaneGraph, Scene, SceneFrame, Snapshot
from thomas_env.geometry import resample_polyline, to_frame, wrap_angle

#: per-step history channels: x, y [m] (agent frame), cos/sin of the heading relative to the
#: current heading, speed [m/s], validity (1 observed, 0 padded)
HISTORY_CHANNELS = 6
#: static channels: 4 type groups (vehicle, large vehicle, vulnerable, other), length, width,
#: size-valid flag
STATIC_CHANNELS = 7
#: lane relations, in this order, as LaneGCN uses them
RELATIONS = ("predecessor", "successor", "left", "right")

_TYPE_GROUP = {
    "car": 0,
    "motorcycle": 0,
    "truck": 1,
    "bus": 1,
    "pedestrian": 2,
    "bicycle": 2,
    "pedestrian/bicycle": 2,
}


@dataclass(frozen=True)
class FeatureConfig:
    """How snapshots become arrays.

    Attributes:
        history_steps: H, history steps the model reads (the last H of the snapshot; shorter
            histories are padded as unobserved at the front) [steps].
        future_steps: T, future steps the model predicts [steps].
        lane_points: P, centerline points per lanelet (<= 10 in the paper) [points].
        lane_neighbors: lane points each agent attends to (its local lane context) [points].
        lane_horizon: the local lane context is the ``lane_neighbors`` lane points nearest the
            segment from the agent's position to its constant-velocity position after this
            time [s] ...
        lane_reach: ... with that segment capped at this length [m].
        pos_scale: positions fed to the networks are divided by this [m].
        speed_scale: speeds fed to the networks are divided by this [m/s].
        size_scale: lengths/widths fed to the networks are divided by this [m].

    Every field's type and range is checked on construction (:data:`FEATURE_RULES`); a bad
    one raises :class:`~predictors.common.fields.ConfigFieldError`.
    """

    history_steps: int = HISTORY_STEPS
    future_steps: int = FUTURE_STEPS
    lane_points: int = 10
    lane_neighbors: int = 32
    lane_horizon: float = 3.0  # [s]
    lane_reach: float = 90.0  # [m]
    pos_scale: float = 50.0  # [m]
    speed_scale: float = 10.0  # [m/s]
    size_scale: float = 5.0  # [m]

    def __post_init__(self) -> None:
        check_fields(self, FEATURE_RULES)


#: type and range of every :class:`FeatureConfig` field (:mod:`predictors.common.fields`)
FEATURE_RULES = {
    "history_steps": Int(1, 100, "[steps]"),
    "future_steps": Int(1, 100, "[steps]"),
    "lane_points": Int(2, 64, "[points]"),
    "lane_neighbors": Int(1, 256, "[points]"),
    "lane_horizon": Real(0.0, 60.0, unit="[s]"),
    "lane_reach": Real(0.0, 1000.0, unit="[m]"),
    "pos_scale": Real(0.0, 1e4, open_lo=True, unit="[m]"),
    "speed_scale": Real(0.0, 1e3, open_lo=True, unit="[m/s]"),
    "size_scale": Real(0.0, 1e3, open_lo=True, unit="[m]"),
}


@dataclass(frozen=True, eq=False)
class SceneFeatures:
    """One snapshot's model inputs (numpy, float32), N present agents, M lanelets.

    Attributes:
        frame: original frame -> scene frame transform.
        num_agents_total: A, the snapshot's agent count.
        agent_index: (N,) indices of the encoded (present) agents in the snapshot.
        pose: (N, 3) current x, y [m], heading [rad] in the scene frame.
        speed: (N,) current speed [m/s].
        hist: (N, H, 6) history in each agent's frame (see :data:`HISTORY_CHANNELS`).
        static: (N, 7) type group one-hot, length/width (scaled), size-valid flag.
        lane_ctr: (M, P, 2) lanelet centerlines [m] in the scene frame.
        edges: relation name -> (E, 2) int64 lanelet index pairs ``(i, j)``: j is i's
            predecessor / successor / left / right neighbour (messages flow j -> i).
        lane_nbr: (N, K) int64 indices into the flattened (M * P) lane points of each agent's
            local lane context, nearest first; -1 pads.
        fut: (N, T, 2) logged future [m] in each agent's frame (zeros at inference).
        fut_valid: (N, T) bool logged future present.
        loss_mask: (N,) bool, agents whose heatmap/trajectory losses are computed.
        scene_id: provenance for error messages.
    """

    frame: SceneFrame
    num_agents_total: int
    agent_index: np.ndarray
    pose: np.ndarray
    speed: np.ndarray
    hist: np.ndarray
    static: np.ndarray
    lane_ctr: np.ndarray
    edges: dict
    lane_nbr: np.ndarray
    fut: np.ndarray
    fut_valid: np.ndarray
    loss_mask: np.ndarray
    scene_id: str = ""

    @property
    def num_agents(self) -> int:
        return int(self.agent_index.shape[0])

    @property
    def num_lanelets(self) -> int:
        return int(self.lane_ctr.shape[0])


def snapshot_frame(snapshot: Snapshot, reference: int | None = None) -> SceneFrame:
    """Scene frame of ``snapshot`` (the rule of :func:`thomas_env.datatypes.scene_frame`).

    Args:
        snapshot: the snapshot (current step = its last history step).
        reference: index of the reference agent; default the present agent nearest the
            barycentre of the present agents (validation/test rule).
    """
    h = snapshot.history
    return _frame(np.stack([h.x[:, -1], h.y[:, -1]], -1), h.yaw[:, -1], h.valid[:, -1],
                  reference)


def _frame(xy: np.ndarray, yaw: np.ndarray, present: np.ndarray,
           reference: int | None) -> SceneFrame:
    """:func:`snapshot_frame` from the (A, 2) current positions, (A,) headings and presence."""
    if not present.any():
        return SceneFrame(origin=np.zeros(2), yaw=0.0, agent=-1)
    if reference is None:
        bary = xy[present].mean(axis=0)
        d = np.where(present, np.hypot(*(xy - bary).T), np.inf)
        reference = int(np.argmin(d))
    return SceneFrame(origin=xy[reference].copy(), yaw=float(yaw[reference]),
                      agent=int(reference))


def _lane_points(lanes: LaneGraph, p: int) -> tuple[np.ndarray, dict]:
    """(M, P, 2) centerlines [m] resampled to ``p`` points (original frame, float64) and the
    relation -> (E, 2) int64 edges: the frame-independent part of the lane arrays."""
    m = lanes.num_lanelets
    if m == 0:
        ctr = np.zeros((0, p, 2))
    else:
        ctr = np.asarray(lanes.centerlines, dtype=np.float64)
        if ctr.shape[1] != p:
            ctr = np.stack([resample_polyline(c, p) for c in ctr])

    def pairs(e):
        return np.asarray(e, dtype=np.int64).reshape(-1, 2)

    edges = {
        "predecessor": pairs(lanes.predecessors),
        "successor": pairs(lanes.successors),
        "left": pairs(lanes.left_neighbours),
        "right": pairs(lanes.right_neighbours),
    }
    return ctr, edges


def _lanes_in_frame(ctr: np.ndarray, frame: SceneFrame) -> np.ndarray:
    """:func:`_lane_points` centerlines in the scene frame (float32)."""
    if ctr.shape[0]:
        ctr = to_frame(ctr, frame.origin, frame.yaw)
    return ctr.astype(np.float32)


def _lane_arrays(lanes: LaneGraph, frame: SceneFrame, p: int) -> tuple[np.ndarray, dict]:
    ctr, edges = _lane_points(lanes, p)
    return _lanes_in_frame(ctr, frame), edges


def _local_lanes(pose: np.ndarray, speed_vec: np.ndarray, lane_ctr: np.ndarray,
                 cfg: FeatureConfig) -> np.ndarray:
    """(N, K) nearest lane points to each agent's constant-velocity segment (-1 pads)."""
    n = pose.shape[0]
    pts = lane_ctr.reshape(-1, 2).astype(np.float64)
    k = cfg.lane_neighbors
    out = np.full((n, k), -1, dtype=np.int64)
    if len(pts) == 0 or n == 0:
        return out
    a = pose[:, :2].astype(np.float64)  # (N, 2)
    reach = speed_vec * cfg.lane_horizon
    ln = np.hypot(reach[:, 0], reach[:, 1])
    reach = reach * np.minimum(1.0, cfg.lane_reach / np.maximum(ln, 1e-9))[:, None]
    d = pts[None] - a[:, None]  # (N, Q, 2)
    seg2 = np.maximum((reach**2).sum(-1), 1e-9)[:, None]
    t = np.clip((d * reach[:, None]).sum(-1) / seg2, 0.0, 1.0)
    closest = d - t[..., None] * reach[:, None]
    dist = np.hypot(closest[..., 0], closest[..., 1])  # (N, Q)
    kk = min(k, len(pts))
    idx = np.argpartition(dist, kk - 1, axis=1)[:, :kk]
    order = np.take_along_axis(dist, idx, 1).argsort(axis=1, kind="stable")
    out[:, :kk] = np.take_along_axis(idx, order, 1)
    return out


@dataclass(frozen=True, eq=False)
class PreparedScene:
    """The frame-independent part of one snapshot's features (what a feature cache stores).

    :func:`finish_features` turns it into :class:`SceneFeatures` for a reference agent with the
    same operations, in the same order, as :func:`build_features` (which is
    ``finish_features(prepare_features(...))``), so features from a cache are bit-identical
    to features built from the scene. A agents in the snapshot, N present, H history steps,
    M lanelets of P points, T' future steps.

    Attributes:
        agent_index: (N,) int64 indices of the present agents in the snapshot.
        last_xy: (A, 2) current positions [m] (original frame); last_yaw: (A,) headings
            [rad]; present: (A,) bool (the scene-frame rule needs every agent).
        hx, hy, hyaw, hvx, hvy: (N, H) float64 history of the present agents (original
            frame, front-padded with zeros); hv: (N, H) bool observed.
        static: (N, 7) float32 static channels (see :data:`STATIC_CHANNELS`).
        lane_ctr: (M, P, 2) float64 centerlines [m], original frame, resampled to P points.
        edges: relation -> (E, 2) int64 lanelet pairs.
        fxy: (N, T', 2) logged future [m] (original frame) or None; fval: (N, T') bool.
        num_agents_total: A.
        scene_id: provenance.
    """

    agent_index: np.ndarray
    last_xy: np.ndarray
    last_yaw: np.ndarray
    present: np.ndarray
    hx: np.ndarray
    hy: np.ndarray
    hyaw: np.ndarray
    hvx: np.ndarray
    hvy: np.ndarray
    hv: np.ndarray
    static: np.ndarray
    lane_ctr: np.ndarray
    edges: dict
    fxy: np.ndarray | None
    fval: np.ndarray | None
    num_agents_total: int
    scene_id: str = ""


def prepare_features(
    snapshot: Snapshot,
    cfg: FeatureConfig,
    *,
    future: tuple[np.ndarray, np.ndarray] | None = None,
) -> PreparedScene:
    """The frame-independent arrays of :func:`build_features` (see :class:`PreparedScene`)."""
    hlen = cfg.history_steps
    h = snapshot.history
    present = h.valid[:, -1].copy()
    idx = np.flatnonzero(present)

    # history: last H steps of the snapshot, front-padded as unobserved
    def last(a, fill):
        a = np.asarray(a)[idx]
        if a.shape[1] >= hlen:
            return a[:, a.shape[1] - hlen:]
        pad = np.full((a.shape[0], hlen - a.shape[1]), fill, dtype=a.dtype)
        return np.concatenate([pad, a], axis=1)

    ag = snapshot.agents
    n = len(idx)
    static = np.zeros((n, STATIC_CHANNELS), dtype=np.float32)
    groups = np.asarray([_TYPE_GROUP.get(str(t), 3) for t in np.asarray(ag.types)[idx]],
                        dtype=np.int64)
    static[np.arange(n), groups] = 1.0
    sv = np.asarray(ag.size_valid)[idx]
    static[:, 4] = np.where(sv, np.asarray(ag.length)[idx] / cfg.size_scale, 0.0)
    static[:, 5] = np.where(sv, np.asarray(ag.width)[idx] / cfg.size_scale, 0.0)
    static[:, 6] = sv

    lane_ctr, edges = _lane_points(snapshot.lanes, cfg.lane_points)
    fxy = fval = None
    if future is not None:
        fxy, fval = future
        fxy = np.asarray(fxy)[idx, :cfg.future_steps]
        fval = np.asarray(fval)[idx, :cfg.future_steps]
    return PreparedScene(
        agent_index=idx,
        last_xy=np.stack([h.x[:, -1], h.y[:, -1]], -1),
        last_yaw=np.asarray(h.yaw[:, -1]).copy(),
        present=present,
        hx=last(h.x, 0.0), hy=last(h.y, 0.0), hyaw=last(h.yaw, 0.0),
        hvx=last(h.vx, 0.0), hvy=last(h.vy, 0.0), hv=last(h.valid, False),
        static=static,
        lane_ctr=lane_ctr,
        edges=edges,
        fxy=fxy,
        fval=fval,
        num_agents_total=snapshot.num_agents,
        scene_id=snapshot.scene_id,
    )


def finish_features(
    prep: PreparedScene,
    cfg: FeatureConfig,
    *,
    reference: int | None = None,
    loss_agents: np.ndarray | None = None,
) -> SceneFeatures:
    """:class:`SceneFeatures` of a prepared snapshot in the frame of ``reference`` (arguments
    as :func:`build_features`)."""
    idx = prep.agent_index
    frame = _frame(prep.last_xy, prep.last_yaw, prep.present, reference)
    hx, hy, hyaw = prep.hx, prep.hy, prep.hyaw
    hvx, hvy, hv = prep.hvx, prep.hvy, prep.hv
    xy_s = to_frame(np.stack([hx, hy], -1), frame.origin, frame.yaw)  # (N, H, 2) scene frame
    yaw_s = wrap_angle(hyaw - frame.yaw)
    c = np.cos(frame.yaw)
    s = np.sin(frame.yaw)
    v_s = np.stack([c * hvx + s * hvy, -s * hvx + c * hvy], -1)
    pose = np.concatenate([xy_s[:, -1], yaw_s[:, -1:]], -1)  # (N, 3)
    speed = np.hypot(hvx[:, -1], hvy[:, -1])

    ca, sa = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    d = xy_s - pose[:, None, :2]
    lx = ca[:, None] * d[..., 0] + sa[:, None] * d[..., 1]
    ly = -sa[:, None] * d[..., 0] + ca[:, None] * d[..., 1]
    dyaw = yaw_s - pose[:, None, 2]
    m = hv.astype(np.float64)
    hist = np.stack(
        [
            lx / cfg.pos_scale * m,
            ly / cfg.pos_scale * m,
            np.cos(dyaw) * m,
            np.sin(dyaw) * m,
            np.hypot(hvx, hvy) / cfg.speed_scale * m,
            m,
        ],
        -1,
    ).astype(np.float32)

    n = len(idx)
    lane_ctr = _lanes_in_frame(prep.lane_ctr, frame)
    lane_nbr = _local_lanes(pose, v_s[:, -1], lane_ctr, cfg)

    t = cfg.future_steps
    fut = np.zeros((n, t, 2), dtype=np.float32)
    fut_valid = np.zeros((n, t), dtype=bool)
    if prep.fxy is not None:
        fxy, fval = prep.fxy, prep.fval
        tt = fxy.shape[1]
        fs = to_frame(fxy, frame.origin, frame.yaw) - pose[:, None, :2]
        fa = np.stack([ca[:, None] * fs[..., 0] + sa[:, None] * fs[..., 1],
                       -sa[:, None] * fs[..., 0] + ca[:, None] * fs[..., 1]], -1)
        fut[:, :tt] = np.where(fval[..., None], fa, 0.0)
        fut_valid[:, :tt] = fval
    if loss_agents is None:
        loss_mask = fut_valid[:, -1].copy()
    else:
        loss_mask = np.asarray(loss_agents, dtype=bool)[idx] & fut_valid[:, -1]
    return SceneFeatures(
        frame=frame,
        num_agents_total=prep.num_agents_total,
        agent_index=idx,
        pose=pose.astype(np.float32),
        speed=speed.astype(np.float32),
        hist=hist,
        static=prep.static,
        lane_ctr=lane_ctr,
        edges=prep.edges,
        lane_nbr=lane_nbr,
        fut=fut,
        fut_valid=fut_valid,
        loss_mask=loss_mask,
        scene_id=prep.scene_id,
    )


def build_features(
    snapshot: Snapshot,
    cfg: FeatureConfig,
    *,
    reference: int | None = None,
    future: tuple[np.ndarray, np.ndarray] | None = None,
    loss_agents: np.ndarray | None = None,
) -> SceneFeatures:
    """Arrays for one snapshot (see :class:`SceneFeatures`).

    Args:
        snapshot: the history view (original frame).
        cfg: feature settings.
        reference: reference agent for the scene frame (training draws it at random);
            default the barycentre rule.
        future: optional ``(xy (A, T', 2) [m] original frame, valid (A, T') bool)`` logged
            future for the training targets (T' >= T; the first T steps are used).
        loss_agents: optional (A,) bool, the snapshot agents whose losses count (default:
            every present agent with a valid final future step).
    """
    return finish_features(prepare_features(snapshot, cfg, future=future), cfg,
                           reference=reference, loss_agents=loss_agents)


def training_future(scene: Scene, t: int) -> tuple[np.ndarray, np.ndarray]:
    """(A, t, 2) logged future [m] after the current step and (A, t) validity, padded as
    unobserved past the end of the log."""
    s = scene.current_step
    tr = scene.trajectory
    fxy = np.stack([tr.x, tr.y], -1)[:, s + 1: s + 1 + t]
    fval = tr.valid[:, s + 1: s + 1 + t]
    if fxy.shape[1] < t:  # short log: pad as unobserved
        pad = t - fxy.shape[1]
        fxy = np.concatenate([fxy, np.zeros((fxy.shape[0], pad, 2))], 1)
        fval = np.concatenate([fval, np.zeros((fval.shape[0], pad), bool)], 1)
    return fxy, fval


def training_window(scene: Scene, cfg: FeatureConfig) -> PreparedScene:
    """The frame-independent part of a training sample of ``scene`` (history and future
    window, lanes): what :func:`training_features` draws from and a feature cache stores."""
    snap = Snapshot.from_scene(scene, history_steps=cfg.history_steps,
                               future_steps=cfg.future_steps)
    return prepare_features(snap, cfg, future=training_future(scene, cfg.future_steps))


def draw_candidates(scene: Scene, cfg: FeatureConfig) -> tuple[np.ndarray, np.ndarray]:
    """What :func:`training_draw` draws from: the (int64) indices of the agents present at the
    current step and of those that also have a logged position at the horizon."""
    s = scene.current_step
    tr = scene.trajectory
    present = tr.valid[:, s]
    t = cfg.future_steps
    fval = tr.valid[:, s + 1: s + 1 + t]
    horizon = fval[:, -1] if fval.shape[1] == t else np.zeros(scene.num_agents, dtype=bool)
    return np.flatnonzero(present), np.flatnonzero(present & horizon)


def prepared_candidates(prep: PreparedScene) -> tuple[np.ndarray, np.ndarray]:
    """:func:`draw_candidates` of a prepared training window."""
    horizon = np.zeros(prep.num_agents_total, dtype=bool)
    if prep.fval is not None and prep.fval.shape[1]:
        horizon[prep.agent_index] = prep.fval[:, -1]
    return np.flatnonzero(prep.present), np.flatnonzero(prep.present & horizon)


def training_draw(present: np.ndarray, candidates: np.ndarray, rng: np.random.Generator, *,
                  max_agents: int = 8, random_reference: bool = True
                  ) -> tuple[int | None, np.ndarray]:
    """The random choices of a training sample, in :func:`training_features`' order.

    Args:
        present: (n,) indices of the present agents; candidates: (c,) indices of those with a
            logged position at the horizon (:func:`draw_candidates`).
        rng: the epoch's generator (consumed exactly as :func:`training_features` does).
        max_agents, random_reference: as :func:`training_features`.

    Returns:
        (reference agent or None, indices of the loss agents).
    """
    ref = None
    if random_reference and len(present):
        ref = int(rng.choice(present))
    cand = candidates
    if len(cand) > max_agents:
        cand = rng.choice(cand, size=max_agents, replace=False)
    return ref, cand


def loss_mask_of(num_agents: int, loss_idx: np.ndarray) -> np.ndarray:
    """(A,) bool with ``loss_idx`` set."""
    loss_agents = np.zeros(num_agents, dtype=bool)
    loss_agents[loss_idx] = True
    return loss_agents


def training_features(
    scene: Scene,
    cfg: FeatureConfig,
    rng: np.random.Generator,
    *,
    max_agents: int = 8,
    random_reference: bool = True,
) -> SceneFeatures:
    """Training sample of ``scene`` at its current step (paper's recipe).

    The reference agent is drawn at random among the present agents (``random_reference``),
    and at most ``max_agents`` agents with a logged position at the horizon are drawn at random
    for the losses; every present agent is still encoded as context.
    """
    prep = training_window(scene, cfg)
    present, cand = prepared_candidates(prep)
    ref, loss_idx = training_draw(present, cand, rng, max_agents=max_agents,
                                  random_reference=random_reference)
    return finish_features(prep, cfg, reference=ref,
                           loss_agents=loss_mask_of(scene.num_agents, loss_idx))


# ---------------------------------------------------------------------------- augmentation


@dataclass(frozen=True)
class Augmentation:
    """Opt-in training augmentation of a :class:`TrainingSample`; every option is off by
    default, and with all of them off training is bit-identical to training without this
    class (no random number is drawn for it).

    It is applied by :func:`augment_window` to the frame-independent window of a sample
    (:class:`PreparedScene`, from the scene or from a feature cache) before the scene-frame
    transform (:func:`finish_features`), so one feature cache serves plain and augmented runs.
    Its random draws come from one seed per sample, drawn from the epoch's generator by
    :meth:`TrainingSample.draw` right after the reference and loss agents.

    Attributes:
        rotate: turn the scene frame by a uniform angle in [-pi, pi) [rad] about the reference
            agent's current position, so that the reference agent no longer heads along +x.
            Rotating the logged scene itself would be a no-op for every model trained on
            :class:`TrainingSample` (THOMAS, ILVM, SceneTransformer, the ablations): their
            scene frame is the reference agent's (:func:`snapshot_frame`) and turns with the
            scene. Turning the frame changes the scene-frame inputs (``pose``, ``lane_ctr``:
            what the lane encoder's shape and placement features see); the agent-frame ones
            (``hist``, ``fut``, the lane points an agent attends to and the relative poses of
            the agent-agent attention) are invariant, up to rounding.
        reflect: probability [0, 1] of mirroring the sample: y -> -y, yaw -> -yaw, vy -> -vy
            of the histories and futures, lane centerlines mirrored (their direction of
            travel kept), the left and right lane-neighbour relations swapped. The result is
            the mirror image about the reference agent's heading line; right-hand traffic
            becomes left-hand traffic.
        agent_dropout: probability [0, 1] of removing each context agent (present at the
            current step, neither the reference agent nor a loss agent) from the sample.
        history_noise: std [m] of the Gaussian noise added to x and to y of every observed
            past history step. The current step is kept exact: it is the origin of the
            agent's frame, in which the future targets are expressed, so the targets
            (``fut``, ``fut_valid``, ``loss_mask``) never change.
        heading_noise: std [rad] of the Gaussian noise added to the heading of every
            observed past history step (the current heading kept, as for ``history_noise``).
        map_crop: probability [0, 1] of cropping the map the way recorded maps are cropped
            (an Argoverse 2 log map ends some tens of metres from the AV's path; parking lots
            and driveways have no lanes): a half-plane of uniform direction is removed whose
            edge lies :data:`MAP_CROP_DEPTH` (uniform) behind a uniformly chosen loss agent, so
            that agent is left off the lane graph; every lanelet whose centerline lies wholly
            inside the half-plane goes, with its relations. A crop that would remove every
            lanelet is not applied. Not in the paper (its training maps are complete).

    Every field's type and range is checked on construction (:data:`AUGMENT_RULES`); a bad
    one raises :class:`~predictors.common.fields.ConfigFieldError` (a ``ConfigError``).
    """

    rotate: bool = False
    reflect: float = 0.0  # probability
    agent_dropout: float = 0.0  # probability per context agent
    history_noise: float = 0.0  # [m]
    heading_noise: float = 0.0  # [rad]
    map_crop: float = 0.0  # probability
    speed_trend: float = 0.0  # probability per moving agent

    def __post_init__(self) -> None:
        check_fields(self, AUGMENT_RULES)

    @property
    def active(self) -> bool:
        """Whether any option is on (else samples are exactly the plain ones)."""
        return bool(self.rotate or self.reflect > 0 or self.agent_dropout > 0
                    or self.history_noise > 0 or self.heading_noise > 0 or self.map_crop > 0
                    or self.speed_trend > 0)

    def describe(self) -> str:
        """``"rotate, reflect=0.5, agent_dropout=0.1"``: the options that are on ('off')."""
        parts = ["rotate"] if self.rotate else []
        parts += [f"{f.name}={getattr(self, f.name):g}" for f in dataclasses.fields(self)
                  if f.name != "rotate" and getattr(self, f.name) > 0]
        return ", ".join(parts) or "off"


#: type and range of every :class:`Augmentation` field (:mod:`predictors.common.fields`)
AUGMENT_RULES = {
    "rotate": Flag(),
    "reflect": Real(0.0, 1.0, unit="(probability)"),
    "agent_dropout": Real(0.0, 1.0, unit="(probability)"),
    "history_noise": Real(0.0, 100.0, unit="[m]"),
    "heading_noise": Real(0.0, math.pi, unit="[rad]"),
    "map_crop": Real(0.0, 1.0, unit="(probability)"),
    "speed_trend": Real(0.0, 1.0, unit="(probability)"),
}
#: [m] range of how far behind the crop's edge the chosen agent lies (:attr:`Augmentation.map_crop`)
MAP_CROP_DEPTH = (0.0, 30.0)
#: [m/s2] range of the extra acceleration of :attr:`Augmentation.speed_trend` (about the
#: gentle braking and pulling away of urban traffic, below the 3 m/s2 of a firm stop)
SPEED_TREND_ACCEL = (-2.0, 1.5)
#: [m/s] agents slower than this on average over their observed history keep their motion
#: (standing and parked agents stay standing)
SPEED_TREND_MIN_SPEED = 1.0
#: [s] time step of the windows the trend is applied to (the INTERACTION 10 Hz rate)
SPEED_TREND_DT = 0.1

#: the left/right relations swapped by a reflection
_MIRRORED = {"left": "right", "right": "left"}


def augmentation_seed(rng: np.random.Generator) -> int:
    """The per-sample augmentation seed, one draw from the epoch's generator."""
    return int(rng.integers(np.iinfo(np.int64).max))


def augment_window(prep: PreparedScene, aug: Augmentation, seed: int, *,
                   reference: int | None, loss_idx: np.ndarray) -> PreparedScene:
    """``prep`` with the augmentation ``aug`` drawn from ``seed`` (a pure function: new
    arrays, ``prep`` untouched, so cached windows and lane graphs can be shared).

    Each option draws from its own stream (``SeedSequence(seed).spawn``), so turning one on
    or off leaves the others' draws unchanged. Order: the speed trend (on the logged
    histories and futures), history noise, reflection, rotation, agent dropout (the rows of
    the dropped agents removed), then the map crop (in the original frame, which rotation
    and reflection do not change for the lanes' relation to the agents).

    Args:
        prep: the window (original frame; N present agents, H history steps).
        aug: the options.
        seed: the draw's seed (:func:`augmentation_seed`).
        reference: the snapshot index of the reference agent (kept by dropout; None: none).
        loss_idx: (L,) snapshot indices of the loss agents (kept by dropout).

    Returns:
        The augmented window; ``agent_index`` / ``present`` lose the dropped agents.
    """
    if not aug.active:
        return prep
    g_noise, g_reflect, g_rotate, g_drop, g_crop, g_trend = (
        np.random.default_rng(s) for s in np.random.SeedSequence(int(seed)).spawn(6))
    n, h = prep.hx.shape
    hx, hy, hyaw, hvy = prep.hx, prep.hy, prep.hyaw, prep.hvy
    last_xy, last_yaw, lane_ctr, edges, fxy = (prep.last_xy, prep.last_yaw, prep.lane_ctr,
                                               prep.edges, prep.fxy)
    past = np.zeros((n, h), dtype=bool)
    past[:, :-1] = prep.hv[:, :-1]  # observed steps before the current one
    hvx = prep.hvx
    if aug.speed_trend > 0 and fxy is not None:
        hx, hy, hvx, hvy, fxy = _speed_trend(prep, aug.speed_trend, g_trend)
    if aug.history_noise > 0:
        noise = g_noise.standard_normal((2, n, h)) * aug.history_noise
        hx = np.where(past, hx + noise[0], hx)
        hy = np.where(past, hy + noise[1], hy)
    if aug.heading_noise > 0:
        hyaw = np.where(past, hyaw + g_noise.standard_normal((n, h)) * aug.heading_noise, hyaw)
    if aug.reflect > 0 and g_reflect.random() < aug.reflect:
        hy, hyaw, hvy = -hy, -hyaw, -hvy
        last_xy = last_xy * np.array([1.0, -1.0])
        last_yaw = -last_yaw
        lane_ctr = lane_ctr * np.array([1.0, -1.0])
        edges = {_MIRRORED.get(r, r): e for r, e in edges.items()}
        if fxy is not None:
            fxy = fxy * np.array([1.0, -1.0])
    if aug.rotate:
        # the scene frame's heading is the reference agent's last_yaw (which nothing else
        # reads): offsetting it turns the frame, and so every scene-frame array
        last_yaw = last_yaw + g_rotate.uniform(-np.pi, np.pi)
    out = dataclasses.replace(prep, hx=hx, hy=hy, hyaw=hyaw, hvx=hvx, hvy=hvy, last_xy=last_xy,
                              last_yaw=last_yaw, lane_ctr=lane_ctr, edges=edges, fxy=fxy)
    if aug.agent_dropout > 0:
        idx = prep.agent_index
        keep = np.isin(idx, np.asarray(loss_idx, dtype=np.int64))
        if reference is not None:
            keep |= idx == reference
        keep |= g_drop.random(n) >= aug.agent_dropout
        if not keep.all():
            present = prep.present.copy()
            present[idx[~keep]] = False
            rows = {name: getattr(out, name)[keep] for name in
                    ("agent_index", "hx", "hy", "hyaw", "hvx", "hvy", "hv", "static")}
            if out.fxy is not None:
                rows.update(fxy=out.fxy[keep], fval=out.fval[keep])
            out = dataclasses.replace(out, present=present, **rows)
    if aug.map_crop > 0 and g_crop.random() < aug.map_crop:
        out = _crop_map(out, g_crop, loss_idx)
    return out


def _speed_trend(prep: PreparedScene, p: float, rng: np.random.Generator
                 ) -> tuple[np.ndarray, ...]:
    """``(hx, hy, hvx, hvy, fxy)`` of ``prep`` with :attr:`Augmentation.speed_trend`: each
    moving agent, with probability ``p``, re-timed along its own logged path.

    An agent's path is the polyline through its observed history and logged future (both
    contiguous, else it is left as it is); ``s(k)`` its arc length at step ``k`` (step 0 the
    current one, ``dt`` = :data:`SPEED_TREND_DT`). With extra acceleration ``a`` its step
    lengths become ``max(ds_k + a dt^2 (k + 1/2), 0)`` (that of ``s(k) + a (k dt)^2 / 2``,
    never backwards) and its positions are those at the new arc lengths, on the path (on
    the straight extension of its end segments beyond them); its velocity at each history
    step is scaled to ``max(v_k + a k dt, 0)``. The current position and velocity do not
    change, nor do the headings.
    """
    n, h = prep.hx.shape
    hx, hy, hvx, hvy = prep.hx.copy(), prep.hy.copy(), prep.hvx.copy(), prep.hvy.copy()
    fxy = prep.fxy.copy()
    t_f = fxy.shape[1]
    pick = rng.random(n) < p
    accel = rng.uniform(*SPEED_TREND_ACCEL, size=n)
    dt = SPEED_TREND_DT
    for i in np.flatnonzero(pick):
        hv, fv = prep.hv[i], prep.fval[i]
        nh = int(hv[::-1].argmin()) if not hv.all() else h  # last observed run, current incl.
        nf = int(fv.argmin()) if not fv.all() else t_f  # first logged run of the future
        if nh < 2 or hv[: h - nh].any() or fv[nf:].any():
            continue  # a gap in the history, or a future that comes back after a gap
        v = np.hypot(hvx[i, h - nh:], hvy[i, h - nh:])
        if v.mean() < SPEED_TREND_MIN_SPEED:
            continue
        pts = np.concatenate([np.stack([hx[i, h - nh:], hy[i, h - nh:]], -1), fxy[i, :nf]])
        k = np.arange(-(nh - 1), nf + 1, dtype=np.float64)  # step of each point (0: now)
        seg = np.diff(pts, axis=0)
        ds = np.hypot(seg[:, 0], seg[:, 1])
        if ds.sum() <= 0.0:
            continue
        s = np.concatenate([[0.0], np.cumsum(ds)])
        s0 = s[nh - 1]
        a = accel[i]
        ds_new = np.maximum(ds + a * dt * dt * (k[:-1] + 0.5), 0.0)
        s_new = np.concatenate([[0.0], np.cumsum(ds_new)])
        s_new += s0 - s_new[nh - 1]  # the current point stays where it is
        new = _along(pts, s, s_new)
        new[nh - 1] = pts[nh - 1]
        hx[i, h - nh:], hy[i, h - nh:] = new[:nh, 0], new[:nh, 1]
        fxy[i, :nf] = new[nh:]
        scale = np.where(v > 1e-9, np.maximum(v + a * k[:nh] * dt, 0.0) / np.maximum(v, 1e-9),
                         1.0)
        scale[-1] = 1.0
        hvx[i, h - nh:] *= scale
        hvy[i, h - nh:] *= scale
    return hx, hy, hvx, hvy, fxy


def _along(pts: np.ndarray, s: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(Q, 2) points at arc lengths ``q`` (Q,) along the polyline ``pts`` (K, 2) whose
    cumulative lengths are ``s`` (K,), continued straight beyond both ends (zero-length
    segments are skipped)."""
    keep = np.concatenate([[True], np.diff(s) > 0])
    pts, s = pts[keep], s[keep]
    if len(s) == 1:
        return np.repeat(pts, len(q), axis=0)
    out = np.stack([np.interp(q, s, pts[:, 0]), np.interp(q, s, pts[:, 1])], -1)
    u0 = (pts[1] - pts[0]) / (s[1] - s[0])
    u1 = (pts[-1] - pts[-2]) / (s[-1] - s[-2])
    lo, hi = q < s[0], q > s[-1]
    out[lo] = pts[0] + (q[lo] - s[0])[:, None] * u0
    out[hi] = pts[-1] + (q[hi] - s[-1])[:, None] * u1
    return out


def _crop_map(out: PreparedScene, rng: np.random.Generator,
              loss_idx: np.ndarray) -> PreparedScene:
    """``out`` without the lanelets wholly inside a random half-plane that holds a loss
    agent (:attr:`Augmentation.map_crop`), in ``out``'s original frame (a reflection mirrors
    its positions and lanes alike)."""
    m = out.lane_ctr.shape[0]
    cand = np.asarray(loss_idx, dtype=np.int64)
    if m == 0 or cand.size == 0:
        return out
    agent = int(cand[rng.integers(cand.size)])
    theta = rng.uniform(-np.pi, np.pi)
    depth = rng.uniform(*MAP_CROP_DEPTH)
    u = np.array([np.cos(theta), np.sin(theta)])
    # the half-plane {p : (p - a) . u > -depth}: the agent lies depth inside it
    inside = ((out.lane_ctr - out.last_xy[agent]) @ u > -depth).all(axis=1)  # (M,)
    if inside.all() or not inside.any():
        return out
    keep = ~inside
    new_index = np.cumsum(keep) - 1
    edges = {}
    for rel, e in out.edges.items():
        e = np.asarray(e, dtype=np.int64).reshape(-1, 2)
        ok = keep[e[:, 0]] & keep[e[:, 1]]
        edges[rel] = new_index[e[ok]].astype(np.int64).reshape(-1, 2)
    return dataclasses.replace(out, lane_ctr=out.lane_ctr[keep], edges=edges)


@dataclass(frozen=True)
class TrainingSample:
    """The ``make_features`` of :func:`predictors.common.training.fit` for models trained on
    :func:`training_features`, in its three parts, so that the trainer can draw an epoch's
    random choices up front and build the samples elsewhere (DataLoader worker processes,
    one share per ``torch.distributed`` rank, from a feature cache).

    ``sample(scene, rng)`` is
    ``sample.build(sample.window(scene), *sample.draw(*draw_candidates(scene, cfg), rng))``,
    bit for bit; without augmentation (the default) it is also ``training_features(scene, cfg,
    rng, max_agents=..., random_reference=...)``, bit for bit, and consumes ``rng`` as it does.

    Attributes:
        cfg: the model's feature settings.
        max_agents: loss agents per scene [agents].
        random_reference: draw the reference agent (else the barycentre rule).
        augment: training augmentation (:class:`Augmentation`; default off).
    """

    cfg: FeatureConfig
    max_agents: int = 8
    random_reference: bool = True
    augment: Augmentation = Augmentation()

    def __call__(self, scene: Scene, rng: np.random.Generator) -> SceneFeatures:
        if not self.augment.active:
            return training_features(scene, self.cfg, rng, max_agents=self.max_agents,
                                     random_reference=self.random_reference)
        prep = self.window(scene)
        return self.build(prep, *self.draw(*prepared_candidates(prep), rng))

    def window(self, scene: Scene) -> PreparedScene:
        """:func:`training_window` of ``scene``."""
        return training_window(scene, self.cfg)

    def candidates(self, scene: Scene) -> tuple[np.ndarray, np.ndarray]:
        """:func:`draw_candidates` of ``scene`` (cheap: two columns of the validity mask)."""
        return draw_candidates(scene, self.cfg)

    def draw(self, present: np.ndarray, candidates: np.ndarray, rng: np.random.Generator
             ) -> tuple[int | None, np.ndarray, int | None]:
        """:func:`training_draw` with this sample's settings, then, with augmentation on, the
        sample's augmentation seed (:func:`augmentation_seed`; None when off, and then
        nothing more is drawn from ``rng``).

        Returns:
            (reference agent or None, loss agent indices, augmentation seed or None).
        """
        ref, loss_idx = training_draw(present, candidates, rng, max_agents=self.max_agents,
                                      random_reference=self.random_reference)
        return ref, loss_idx, augmentation_seed(rng) if self.augment.active else None

    def build(self, prep: PreparedScene, reference: int | None, loss_idx: np.ndarray,
              aug_seed: int | None = None) -> SceneFeatures:
        """The sample of a prepared window for the drawn reference and loss agents,
        augmented (:func:`augment_window`) when ``aug_seed`` is given and augmentation is on.
        """
        if aug_seed is not None and self.augment.active:
            if reference is None:  # the barycentre rule, fixed before dropout removes agents
                agent = _frame(prep.last_xy, prep.last_yaw, prep.present, None).agent
                reference = agent if agent >= 0 else None
            prep = augment_window(prep, self.augment, aug_seed, reference=reference,
                                  loss_idx=loss_idx)
        return finish_features(prep, self.cfg, reference=reference,
                               loss_agents=loss_mask_of(prep.num_agents_total, loss_idx))


#: the functions whose source (with the feature config) versions a feature cache
#: (:func:`feature_code_hash`): everything between a Scene and a training sample. The
#: augmentation (:func:`augment_window`) is not among them: it is applied to a window after it
#: is read, the same way from a cache as from a scene, and no cache holds its output.
CACHED_CODE = ("snapshot_frame", "_frame", "_lane_points", "_lanes_in_frame", "_local_lanes",
               "prepare_features", "finish_features", "training_future", "training_window",
               "draw_candidates", "prepared_candidates", "training_draw", "loss_mask_of",
               "PreparedScene", "SceneFeatures")


def feature_code_hash(cfg: FeatureConfig, extra: Sequence[str] = ()) -> str:
    """A 16-hex-digit hash of the source of :data:`CACHED_CODE`, of
    :meth:`thomas_env.datatypes.Snapshot.from_scene`, of ``extra`` strings and of ``cfg``'s
    values: a feature cache built under another hash is stale."""
    import dataclasses
    import hashlib
    import inspect
    import json
    import sys

    mod = sys.modules[__name__]
    h = hashlib.sha256()
    for name in CACHED_CODE:
        h.update(inspect.getsource(getattr(mod, name)).encode())
    h.update(inspect.getsource(Snapshot.from_scene).encode())
    for e in extra:
        h.update(e.encode())
    h.update(json.dumps(dataclasses.asdict(cfg), sort_keys=True).encode())
    return h.hexdigest()[:16]


@dataclass
class Batch:
    """Many :class:`SceneFeatures` stacked (torch tensors; ``Na`` agents, ``Nl`` lanelets).

    Attributes:
        hist: (Na, H, 6), static: (Na, 7), pose: (Na, 3), speed: (Na,) as in SceneFeatures.
        agent_scene: (Na,) long, scene of each agent.
        scene_agents: (B, A_max) long indices into the agent axis (0 where padded).
        scene_mask: (B, A_max) bool, real entries of ``scene_agents``.
        agent_slot: (Na,) long, each agent's column in ``scene_agents``.
        lane_ctr: (Nl, P, 2) centerlines [m], scene frame of their scene.
        lane_scene: (Nl,) long scene of each lanelet.
        edges: relation -> (E, 2) long global lanelet index pairs.
        lane_nbr: (Na, K) long global flat lane-point indices (-1 pads).
        fut: (Na, T, 2), fut_valid: (Na, T) bool, loss_mask: (Na,) bool targets.
        features: the per-scene inputs (frames, agent indices) for decoding outputs.
    """

    hist: object
    static: object
    pose: object
    speed: object
    agent_scene: object
    scene_agents: object
    scene_mask: object
    agent_slot: object
    lane_ctr: object
    lane_scene: object
    edges: dict
    lane_nbr: object
    fut: object
    fut_valid: object
    loss_mask: object
    features: list = field(default_factory=list)

    @property
    def num_scenes(self) -> int:
        return len(self.features)

    @property
    def num_agents(self) -> int:
        return int(self.hist.shape[0])

    def to(self, device, non_blocking: bool = False) -> Batch:
        """Copy of the batch on ``device`` (the same tensors where they already are there)."""
        kw = {}
        for name in self.__dataclass_fields__:
            v = getattr(self, name)
            if name == "edges":
                v = {k: e.to(device, non_blocking=non_blocking) for k, e in v.items()}
            elif hasattr(v, "to"):
                v = v.to(device, non_blocking=non_blocking)
            kw[name] = v
        return Batch(**kw)

    def pin_memory(self) -> Batch:
        """Copy with every tensor in page-locked memory (what a CUDA ``DataLoader`` with
        ``pin_memory=True`` calls), so that ``to(cuda, non_blocking=True)`` overlaps."""
        kw = {}
        for name in self.__dataclass_fields__:
            v = getattr(self, name)
            if name == "edges":
                v = {k: e.pin_memory() for k, e in v.items()}
            elif hasattr(v, "pin_memory"):
                v = v.pin_memory()
            kw[name] = v
        return Batch(**kw)


def collate(items: Sequence[SceneFeatures]) -> Batch:
    """Stack scenes into one :class:`Batch` (offsets lanelet edges and lane-point indices)."""
    import torch

    b = len(items)
    counts = [it.num_agents for it in items]
    amax = max([1, *counts])
    scene_agents = np.zeros((b, amax), dtype=np.int64)
    scene_mask = np.zeros((b, amax), dtype=bool)
    agent_scene, agent_slot = [], []
    off = 0
    for i, c in enumerate(counts):
        scene_agents[i, :c] = np.arange(off, off + c)
        scene_mask[i, :c] = True
        agent_scene.append(np.full(c, i, dtype=np.int64))
        agent_slot.append(np.arange(c, dtype=np.int64))
        off += c
    p = items[0].lane_ctr.shape[1] if items else 10
    lane_off = 0
    edges = {r: [] for r in RELATIONS}
    nbrs, lane_scene = [], []
    for i, it in enumerate(items):
        for r in RELATIONS:
            edges[r].append(it.edges[r] + lane_off)
        nb = it.lane_nbr.copy()
        nb[nb >= 0] += lane_off * p
        nbrs.append(nb)
        lane_scene.append(np.full(it.num_lanelets, i, dtype=np.int64))
        lane_off += it.num_lanelets

    def cat(name, dtype=None):
        arrs = [getattr(it, name) for it in items]
        out = np.concatenate(arrs, axis=0) if arrs else np.zeros(0)
        return torch.from_numpy(np.ascontiguousarray(out if dtype is None else out.astype(dtype)))

    def cat_list(arrs, shape_tail, dtype):
        if not arrs:
            return torch.zeros((0, *shape_tail), dtype=dtype)
        return torch.from_numpy(np.ascontiguousarray(np.concatenate(arrs, axis=0)))

    k = items[0].lane_nbr.shape[1] if items else 0
    return Batch(
        hist=cat("hist"),
        static=cat("static"),
        pose=cat("pose"),
        speed=cat("speed"),
        agent_scene=cat_list(agent_scene, (), torch.long),
        scene_agents=torch.from_numpy(scene_agents),
        scene_mask=torch.from_numpy(scene_mask),
        agent_slot=cat_list(agent_slot, (), torch.long),
        lane_ctr=cat("lane_ctr"),
        lane_scene=cat_list(lane_scene, (), torch.long),
        edges={r: cat_list(edges[r], (2,), torch.long) for r in RELATIONS},
        lane_nbr=cat_list(nbrs, (k,), torch.long),
        fut=cat("fut"),
        fut_valid=cat("fut_valid"),
        loss_mask=cat("loss_mask"),
        features=list(items),
    )
