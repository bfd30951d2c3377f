"""Predictor input (:class:`Snapshot`) and output (:class:`JointPrediction`)."""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass

import numpy as np

from thomas_env.datatypes.scene import DT, Agents, LaneGraph, Scene, Trajectory
from thomas_env.errors import PredictorError

#: Default prediction horizon: 3 s at 10 Hz (INTERACTION).
FUTURE_STEPS = 30
#: Default history: 1 s at 10 Hz (INTERACTION; the current step is the last one).
HISTORY_STEPS = 10
#: Default number of scored modes K (INTERACTION / INTERPRET multi-agent track).
NUM_MODES = 6


@dataclass(frozen=True, eq=False)
class Condition:
    """The given future of one agent: conditional prediction ("what will the others do if the
    ego follows this?"), as in the INTERPRET conditional track and a planner's query.

    Attributes:
        agent: index of the conditioned agent (the ego) in the snapshot's agents.
        xy: (T, 2) its positions [m] in the scene frame at the T future steps (step 1 is ``dt``
            after the current time), T = the snapshot's ``future_steps``.
        yaw: optional (T,) headings [rad] at those steps.
    """

    agent: int
    xy: np.ndarray
    yaw: np.ndarray | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "xy", _readonly_array(np.asarray(self.xy, dtype=np.float64)))
        if self.yaw is not None:
            object.__setattr__(self, "yaw",
                               _readonly_array(np.asarray(self.yaw, dtype=np.float64)))

    @property
    def num_steps(self) -> int:
        return int(self.xy.shape[0])

    def validate(self, num_agents: int, future_steps: int) -> None:
        """Raise :class:`~thomas_env.errors.PredictorError` naming the field unless this is a
        condition for ``future_steps`` steps of one of ``num_agents`` agents, with finite
        values."""
        if isinstance(self.agent, bool) or not isinstance(self.agent, (int, np.integer)) or \
                not 0 <= int(self.agent) < num_agents:
            raise PredictorError(f"condition agent {self.agent!r} is not one of the "
                                 f"{num_agents} agents (an index 0..{num_agents - 1})",
                                 field="condition.agent")
        if self.xy.shape != (future_steps, 2):
            raise PredictorError(f"condition xy has shape {self.xy.shape}, expected "
                                 f"({future_steps}, 2): one position per future step",
                                 field="condition.xy")
        if not np.isfinite(self.xy).all():
            raise PredictorError("condition xy holds non-finite values", field="condition.xy")
        if self.yaw is not None and (self.yaw.shape != (future_steps,)
                                     or not np.isfinite(self.yaw).all()):
            raise PredictorError(f"condition yaw must be ({future_steps},) finite headings, "
                                 f"got shape {self.yaw.shape}", field="condition.yaw")

    @staticmethod
    def from_scene(scene: Scene, agent: int, step: int | None = None,
                   future_steps: int = FUTURE_STEPS) -> Condition:
        """The logged future of ``agent`` after ``step`` (default: the current step).

        Raises:
            PredictorError: the log does not hold the agent for all ``future_steps`` steps.
        """
        step = scene.current_step if step is None else int(step)
        sl = slice(step + 1, step + 1 + future_steps)
        tr = scene.trajectory
        valid = tr.valid[agent, sl]
        if valid.shape[0] != future_steps or not valid.all():
            raise PredictorError(
                f"agent {scene.agents.ids[agent]} is not logged for the {future_steps} steps "
                f"after step {step}: no future to condition on", case=scene.scene_id,
                field="condition")
        return Condition(agent=int(agent), xy=np.stack([tr.x[agent, sl], tr.y[agent, sl]], -1),
                         yaw=tr.yaw[agent, sl].copy())


@dataclass(frozen=True, eq=False)
class Snapshot:
    """What a predictor sees at one step: the past only, in the scene frame.

    Attributes:
        agents: metadata of the A agents (ids, types, sizes).
        history: (A, H) states of the last ``H`` steps, the last one being the current time;
            ``history.valid[:, -1]`` tells which agents are present now.
        lanes: the lane graph.
        tracks_to_predict: (A,) bool, the agents the caller needs forecasts for (a predictor may
            forecast every agent; only these are scored).
        interesting_agent: (A,) bool, the case's ego.
        future_steps: number of future steps ``T`` to predict.
        dt: step [s].
        scene_id: provenance string for error messages.
        step: index of the current step in the scene's log.
        condition: optional :class:`Condition`, the given future of one agent (conditional
            prediction); only predictors with ``supports_condition`` accept it. Their forecast
            for the conditioned agent must follow the given positions (the metrics never score
            it: it is the ego).
    """

    agents: Agents
    history: Trajectory
    lanes: LaneGraph
    tracks_to_predict: np.ndarray
    interesting_agent: np.ndarray
    future_steps: int = FUTURE_STEPS
    dt: float = DT
    scene_id: str = ""
    step: int = HISTORY_STEPS - 1
    condition: Condition | None = None

    @property
    def num_agents(self) -> int:
        return self.agents.num_agents

    @property
    def history_steps(self) -> int:
        return self.history.num_steps

    @property
    def current_xy(self) -> np.ndarray:
        """(A, 2) positions at the current step [m]."""
        return np.stack([self.history.x[:, -1], self.history.y[:, -1]], axis=-1)

    @property
    def current_yaw(self) -> np.ndarray:
        """(A,) headings at the current step [rad]."""
        return self.history.yaw[:, -1]

    @property
    def present(self) -> np.ndarray:
        """(A,) bool, agents valid at the current step."""
        return self.history.valid[:, -1]

    @staticmethod
    def from_scene(
        scene: Scene,
        step: int | None = None,
        history_steps: int = HISTORY_STEPS,
        future_steps: int = FUTURE_STEPS,
        condition: Condition | None = None,
    ) -> Snapshot:
        """Cut the snapshot whose current step is ``step`` (default: the scene's current step).

        Steps before the log's start are padded as invalid, so a snapshot always has
        ``history_steps`` steps. ``condition`` is checked
        (:meth:`Condition.validate`) and attached.
        """
        if condition is not None:
            try:
                condition.validate(scene.num_agents, future_steps)
            except PredictorError as e:
                raise PredictorError(e.message, case=scene.scene_id, field=e.field) from None
        if step is None:
            step = scene.current_step
        start = step - history_steps + 1
        traj = scene.trajectory
        if start >= 0:
            hist = traj.slice_time(start, step + 1)
        else:
            pad = -start
            t0 = int(traj.timestamps_ms[0])
            dt_ms = int(round(scene.dt * 1000))
            ts = np.concatenate(
                [t0 - dt_ms * np.arange(pad, 0, -1), traj.timestamps_ms[: step + 1]]
            ).astype(np.int64)
            head = traj.slice_time(0, step + 1)

            def p(a, fill=0.0):
                return np.concatenate(
                    [np.full((a.shape[0], pad), fill, dtype=a.dtype), a], axis=1
                )

            hist = Trajectory(
                x=p(head.x),
                y=p(head.y),
                yaw=p(head.yaw),
                vx=p(head.vx),
                vy=p(head.vy),
                valid=p(head.valid, False),
                timestamps_ms=ts,
            )
        return Snapshot(
            agents=_readonly(scene.agents),
            history=_readonly(hist),
            lanes=_readonly(scene.lanes),
            tracks_to_predict=_readonly_array(scene.tracks_to_predict),
            interesting_agent=_readonly_array(scene.interesting_agent),
            future_steps=future_steps,
            dt=scene.dt,
            scene_id=scene.scene_id,
            step=step,
            condition=condition,
        )


def _readonly_array(a):
    """A read-only view of ``a`` (no copy); other values are returned as they are."""
    if not isinstance(a, np.ndarray):
        return a
    v = a.view()
    v.flags.writeable = False
    return v


def _readonly(obj):
    """A shallow copy of the frozen dataclass ``obj`` whose arrays (and tuples of arrays) are
    read-only views of the original ones: snapshots share the scene's memory, and a predictor
    that wrote into them would silently change the scene (numpy raises instead)."""
    new = copy.copy(obj)
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if isinstance(v, np.ndarray):
            object.__setattr__(new, f.name, _readonly_array(v))
        elif isinstance(v, tuple) and v and all(isinstance(x, np.ndarray) for x in v):
            object.__setattr__(new, f.name, tuple(_readonly_array(x) for x in v))
    return new


#: the real-valued fields of :class:`JointPrediction` (float64 after construction)
_REAL_FIELDS = ("trajectories", "probabilities", "yaw", "marginal_trajectories",
                "marginal_probabilities")
#: the real fields a list or tuple is taken for as an array (all but the trajectories)
_LIST_FIELDS = _REAL_FIELDS[1:]


def _castable(dtype: np.dtype) -> bool:
    """Integers and floats other than float64: cast to float64 without loss of meaning."""
    return dtype.kind in "iu" or (dtype.kind == "f" and dtype != np.float64)


def _not_real(value) -> str | None:
    """Why ``value`` is not an array of real numbers (None if it is one)."""
    if isinstance(value, np.ndarray):
        dtype = value.dtype
    else:
        try:
            dtype = np.asarray(value).dtype
        except (TypeError, ValueError):  # ragged nested sequences
            return f"is a {type(value).__name__} that is not an array of numbers"
    if dtype.kind in "iuf":
        return None
    return (f"has dtype {dtype}, expected real numbers (float64; integer and float16/float32 "
            "arrays are cast)")


@dataclass(frozen=True, eq=False)
class JointPrediction:
    """A predictor's joint forecast for one snapshot.

    Attributes:
        trajectories: (L, A, T, 2) future positions [m] in the scene frame for L scene modes,
            the A agents of the snapshot (same order) and T future steps (step 1 is ``dt``
            after the current time); a numpy array. Agents with ``agent_valid`` False may
            hold anything (NaN too: the metrics and the env never read them).
        probabilities: (L,) scene-mode probabilities, >= 0, summing to 1 (a list or tuple is
            taken as an array, as for ``yaw``, ``agent_valid`` and the marginal fields).
        yaw: optional (L, A, T) headings [rad]; when absent, metrics that need headings
            estimate them from positions (:func:`thomas_env.geometry.estimate_yaw`).
        agent_valid: optional (A,) bool, False for agents the predictor did not forecast
            (default: all True; a list is taken as an array).
        marginal_trajectories: optional (A, K, T, 2) per-agent modes before any joint pairing.
        marginal_probabilities: optional (A, K) per-agent mode probabilities, each row summing
            to 1.

    dtypes: the real-valued fields (``trajectories``, ``probabilities``, ``yaw``,
    ``marginal_trajectories``, ``marginal_probabilities``) are float64. An integer (signed or
    unsigned) or other-precision float (float16, float32, ...) array given for one of them is
    cast to float64 on construction (``__post_init__``; a float64 array is kept as it is, not
    copied), so predictors may return, say, int64 grid positions. A bool, complex, object or
    string array is not cast: :meth:`validate` refuses it with a
    :class:`~thomas_env.errors.PredictorError` naming the field.
    """

    trajectories: np.ndarray
    probabilities: np.ndarray
    yaw: np.ndarray | None = None
    agent_valid: np.ndarray | None = None
    marginal_trajectories: np.ndarray | None = None
    marginal_probabilities: np.ndarray | None = None

    def __post_init__(self) -> None:
        # a list or tuple mask, probabilities or yaw is taken as an array (dtypes and shapes
        # are checked by validate; ragged lists stay as they are, for validate to name).
        # trajectories must be an array: a list or a torch tensor there gets validate's error
        for name in ("agent_valid", *_LIST_FIELDS):
            value = getattr(self, name)
            if isinstance(value, (list, tuple)):
                try:
                    object.__setattr__(self, name, np.asarray(value))
                except (TypeError, ValueError):
                    pass
        # frozen: normalise the dtypes in place, as the other frozen datatypes do
        for name in _REAL_FIELDS:
            value = getattr(self, name)
            if isinstance(value, np.ndarray) and _castable(value.dtype):
                object.__setattr__(self, name, value.astype(np.float64))

    @property
    def num_modes(self) -> int:
        return int(self.trajectories.shape[0])

    @property
    def num_agents(self) -> int:
        return int(self.trajectories.shape[1])

    @property
    def num_steps(self) -> int:
        return int(self.trajectories.shape[2])

    @property
    def valid_agents(self) -> np.ndarray:
        """(A,) bool mask of forecast agents."""
        if self.agent_valid is None:
            return np.ones(self.num_agents, dtype=bool)
        return self.agent_valid

    def sorted_by_probability(self) -> JointPrediction:
        """Modes reordered by decreasing probability (stable)."""
        order = np.argsort(-self.probabilities, kind="stable")
        return JointPrediction(
            trajectories=self.trajectories[order],
            probabilities=self.probabilities[order],
            yaw=None if self.yaw is None else self.yaw[order],
            agent_valid=self.agent_valid,
            marginal_trajectories=self.marginal_trajectories,
            marginal_probabilities=self.marginal_probabilities,
        )

    def validate(
        self,
        num_agents: int | None = None,
        future_steps: int | None = None,
        *,
        predictor: str | None = None,
        case: object = None,
        step: object = None,
        atol: float = 1e-4,
    ) -> None:
        """Check the contract; raise :class:`PredictorError` naming predictor, case and field.

        Real-valued fields must hold real numbers: bool, complex, object or string arrays
        are refused (integer and float16/float32 arrays were cast to float64 on
        construction).

        Args:
            num_agents: expected A (the snapshot's), or None to skip.
            future_steps: expected T, or None to skip.
            predictor, case, step: context for the error message.
            atol: tolerance on probabilities summing to one.
        """

        def fail(msg: str, fld: str) -> None:
            raise PredictorError(msg, predictor=predictor, case=case, step=step, field=fld)

        tr = self.trajectories
        if not isinstance(tr, np.ndarray):
            fail(f"must be a numpy array, got {type(tr).__module__}.{type(tr).__name__} "
                 "(np.asarray(...); a torch tensor: .detach().cpu().numpy())", "trajectories")
        if tr.ndim != 4 or tr.shape[-1] != 2:
            fail(f"expected an (L, A, T, 2) array, got shape {np.shape(tr)}", "trajectories")
        for name in _REAL_FIELDS:
            value = getattr(self, name)
            why = None if value is None else _not_real(value)
            if why is not None:
                fail(why, name)
        n_l, n_a, n_t, _ = tr.shape
        if n_l < 1:
            fail("at least one mode is needed", "trajectories")
        if num_agents is not None and n_a != num_agents:
            fail(f"has {n_a} agents, the snapshot has {num_agents}", "trajectories")
        if future_steps is not None and n_t != future_steps:
            fail(f"has {n_t} future steps, {future_steps} were asked for", "trajectories")
        valid = self.valid_agents
        if valid.shape != (n_a,) or valid.dtype != np.bool_:
            fail(f"expected an ({n_a},) bool mask", "agent_valid")
        if not np.isfinite(tr[:, valid]).all():
            fail("contains NaN or inf", "trajectories")
        pr = np.asarray(self.probabilities)
        if pr.shape != (n_l,):
            fail(f"expected shape ({n_l},), got {pr.shape}", "probabilities")
        if not np.isfinite(pr).all() or (pr < 0).any():
            fail("must be finite and non-negative", "probabilities")
        if abs(float(pr.sum()) - 1.0) > atol:
            fail(f"sum to {float(pr.sum()):.6f}, not 1", "probabilities")
        if self.yaw is not None:
            if np.shape(self.yaw) != (n_l, n_a, n_t):
                fail(f"expected shape {(n_l, n_a, n_t)}, got {np.shape(self.yaw)}", "yaw")
            if not np.isfinite(np.asarray(self.yaw)[:, valid]).all():
                fail("contains NaN or inf", "yaw")
        if self.marginal_trajectories is not None:
            mt = np.asarray(self.marginal_trajectories)
            if mt.ndim != 4 or mt.shape[0] != n_a or mt.shape[2] != n_t or mt.shape[3] != 2:
                fail(f"expected (A={n_a}, K, T={n_t}, 2), got {mt.shape}", "marginal_trajectories")
            if not np.isfinite(mt[valid]).all():
                fail("contains NaN or inf", "marginal_trajectories")
            mp = self.marginal_probabilities
            if mp is None:
                fail("marginal trajectories need per-agent probabilities", "marginal_probabilities")
            if np.shape(mp) != mt.shape[:2]:
                fail(f"expected shape {mt.shape[:2]}, got {np.shape(mp)}", "marginal_probabilities")
            sums = np.asarray(mp)[valid].sum(axis=1)
            if not np.isfinite(mp).all() or (np.asarray(mp) < 0).any():
                fail("must be finite and non-negative", "marginal_probabilities")
            if sums.size and np.abs(sums - 1.0).max() > atol:
                fail("rows must sum to 1", "marginal_probabilities")
