"""Ego-centred observations, built for all observed agents at once (vectorised).

Every observation is a fixed-size :class:`gymnasium.spaces.Dict` of float32 arrays, expressed
in the observing agent's frame at the current step (origin at its position, +x along its
heading; positions [m], velocities [m/s]). Sizes come from
:class:`~thomas_env.env.config.ObservationConfig`: H history steps, N neighbours, M lanelets of
P points, L scene modes, F predicted steps, R route points.

=========================== ================ ===================================================
key                         shape            content
=========================== ================ ===================================================
``ego_history``             (H, 6)           own ``x, y, cos(dyaw), sin(dyaw), vx, vy`` per step,
                                             oldest first, the last row is the current step
``ego_history_mask``        (H,)             1 where the agent was present
``ego_state``               (4,)             ``speed [m/s], length [m], width [m],`` distance
                                             from its logged path [m]
``route``                   (R, 2)           its logged path ahead, every ``route_spacing`` m
``route_mask``              (R,)             1 on the logged path, 0 on its straight extension
``neighbours``              (N, H, 6)        the N nearest present agents (within
                                             ``neighbour_radius``), nearest first, same features
``neighbours_mask``         (N, H)           1 where the neighbour exists and was present
``neighbours_size``         (N, 2)           ``length, width`` [m]
``lanes``                   (M, P, 2)        the M nearest lanelet centerlines (within
                                             ``lane_radius``), nearest first, driving direction
``lanes_mask``              (M,)             1 for real lanelets
``predictions``             (L, 1 + N, F, 2) the step's joint prediction for the agent itself
                                             (slot 0) and its neighbours (slots 1..N) in the top
                                             L scene modes, most likely first
``predictions_mask``        (L, 1 + N)       1 where the mode exists and the agent is forecast
``prediction_probabilities`` (L,)            the modes' probabilities (0 for missing modes)
=========================== ================ ===================================================

Everything absent is 0 with mask 0, never NaN.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from thomas_env.datatypes import JointPrediction
from thomas_env.env.config import ObservationConfig
from thomas_env.env.paths import points_at
from thomas_env.geometry.frames import hypot_min

FEATURES = 6  # x, y, cos(dyaw), sin(dyaw), vx, vy


def observation_space(config: ObservationConfig) -> spaces.Dict:
    """The Dict space of one agent's observation (build once and cache)."""
    h, n, m, p = config.history_steps, config.num_neighbours, config.num_lanes, config.lane_points
    lm, f, r = config.num_modes, config.prediction_steps, config.route_points
    f32 = np.float32

    def box(*shape):
        return spaces.Box(-np.inf, np.inf, shape=shape, dtype=f32)

    def unit(*shape):
        return spaces.Box(0.0, 1.0, shape=shape, dtype=f32)

    return spaces.Dict({
        "ego_history": box(h, FEATURES),
        "ego_history_mask": unit(h),
        "ego_state": box(4),
        "route": box(r, 2),
        "route_mask": unit(r),
        "neighbours": box(n, h, FEATURES),
        "neighbours_mask": unit(n, h),
        "neighbours_size": box(n, 2),
        "lanes": box(m, p, 2),
        "lanes_mask": unit(m),
        "predictions": box(lm, 1 + n, f, 2),
        "predictions_mask": unit(lm, 1 + n),
        "prediction_probabilities": unit(lm),
    })


def empty_observation(space: spaces.Dict) -> dict[str, np.ndarray]:
    """All-zero observation (every mask 0) of ``space``."""
    return {k: np.zeros(s.shape, dtype=s.dtype) for k, s in space.spaces.items()}


def _window(arr: np.ndarray, t: int, h: int) -> np.ndarray:
    """Columns ``t - h + 1 .. t`` of (A, T) ``arr``, front-padded with 0 / False."""
    lo = t - h + 1
    if lo >= 0:
        return arr[:, lo: t + 1]
    pad = np.zeros((arr.shape[0], -lo), dtype=arr.dtype)
    return np.concatenate([pad, arr[:, : t + 1]], axis=1)


# Exactness. The arithmetic is the elementwise one of the straightforward formulation
# (``np.stack([c * dx + s * dy, -s * dx + c * dy], -1)`` in float64, masked to 0, cast to
# float32), reorganised for speed only: values are gathered with ``np.take``, computed in
# float64 (in place, in scratch arrays reused from step to step) and cast into the float32
# outputs by ``np.copyto`` / ``out=`` with ``casting="same_kind"`` (the same rounding as
# ``astype``); ``-s * dx + c * dy`` is computed as ``c * dy - s * dx`` (IEEE negation and
# multiplication commute exactly, ``-a + b == b - a``). Every value is the same bit for bit
# (tests/test_env_speedups.py compares whole episodes with the former implementation's).


def _take_rows(a2: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """``np.take_along_axis(a2, idx, 1)`` for (R, M) ``a2`` and (R, J) ``idx`` (flat take)."""
    r, m = a2.shape
    return np.take(a2.reshape(-1), idx + (np.arange(r) * m)[:, None])


class _Workspace:
    """Scratch arrays of :func:`build_observations`, reused from step to step (an env keeps
    one; not shared between envs or threads). Only intermediates live here, never an
    observation: the returned arrays are new at every step."""

    def __init__(self) -> None:
        self._arrays: dict[str, np.ndarray] = {}

    def __call__(self, name: str, shape: tuple, dtype=np.float64) -> np.ndarray:
        arr = self._arrays.get(name)
        if arr is None or arr.shape != shape or arr.dtype != dtype:
            arr = self._arrays[name] = np.empty(shape, dtype)
        return arr


def _rotate_into(out: np.ndarray, dx: np.ndarray, dy: np.ndarray, c, s, t1: np.ndarray,
                 t2: np.ndarray) -> None:
    """``out[..., 0], out[..., 1] = c dx + s dy, c dy - s dx``, cast to ``out``'s dtype.

    ``dx`` and ``dy`` are overwritten; ``t1``, ``t2``: scratch of their shape."""
    np.multiply(dx, c, out=t1)
    np.multiply(dy, s, out=t2)
    t1 += t2
    np.copyto(out[..., 0], t1, casting="same_kind")
    np.multiply(dy, c, out=t1)
    dx *= s
    t1 -= dx
    np.copyto(out[..., 1], t1, casting="same_kind")


def build_observations(state, rows: np.ndarray, prediction: JointPrediction | None,
                       config: ObservationConfig, *, workspace: _Workspace | None = None
                       ) -> dict[str, np.ndarray]:
    """Observations of agents ``rows`` (C,) at ``state.t``, batched: each value (C, ...).

    Args:
        state: :class:`thomas_env.env.core.State`.
        rows: agent indices to observe.
        prediction: the step's joint prediction for the whole scene (None: no predictor; the
            prediction entries are then 0 with mask 0).
        config: sizes.
        workspace: scratch arrays kept between calls (internal: the env passes its own).

    The (C, ...) values may be views of larger arrays (each agent's ``value[j]`` is
    contiguous).
    """
    ws = _Workspace() if workspace is None else workspace
    rows = np.asarray(rows, dtype=np.int64)
    c_n = rows.size
    t = state.t
    h, n, m = config.history_steps, config.num_neighbours, config.num_lanes
    st = state.statics
    a = state.num_agents
    f32 = np.float32
    out: dict[str, np.ndarray] = {}

    px, py = state.x[:, t], state.y[:, t]
    ox, oy, yaw0 = px[rows], py[rows], state.yaw[rows, t]
    c, s = np.cos(yaw0), np.sin(yaw0)

    # nearest neighbours at t (chosen first: their histories are gathered with the agent's own)
    dist = np.hypot(px[None] - ox[:, None], py[None] - oy[:, None])  # (C, A)
    ok = state.valid[:, t][None] & (dist <= config.neighbour_radius)
    ok[np.arange(c_n), rows] = False
    dist = np.where(ok, dist, np.inf)
    k = min(n, a)
    if k < a:
        part = np.ascontiguousarray(np.argpartition(dist, k - 1, axis=1)[:, :k])
        pd = _take_rows(dist, part)
    else:
        part, pd = None, dist
    order = np.argsort(pd, axis=1, kind="stable")
    nb = order if part is None else _take_rows(part, order)  # (C, k)
    nb_ok = np.isfinite(_take_rows(pd, order))
    # slot 0: the agent itself, slots 1..N: its neighbours (missing ones: agent 0, masked)
    who = np.zeros((c_n, 1 + n), np.int64)
    who[:, 0] = rows
    who[:, 1: 1 + k] = nb
    who_ok = np.zeros((c_n, 1 + n), bool)
    who_ok[:, 0] = True
    who_ok[:, 1: 1 + k] = nb_ok

    # histories of the agent (slot 0) and its neighbours, in the agent's frame: one
    # (C, 1 + N, H, 6) array, of which ego_history and neighbours are views
    win = np.stack([_window(v, t, h) for v in (state.x, state.y, state.yaw, state.vx,
                                                state.vy)])  # (5, A, H)
    g = np.take(win, who, axis=1, out=ws("g", (5, c_n, 1 + n, h)), mode="wrap")
    hm = np.take(_window(state.valid, t, h), who, axis=0,
                 out=ws("hm", (c_n, 1 + n, h), bool), mode="wrap")  # (C, 1 + N, H)
    hm &= who_ok[..., None]
    e3 = (slice(None), None, None)
    cc, ss = c[e3], s[e3]
    hist = np.empty((c_n, 1 + n, h, FEATURES), f32)
    dx, dy, dyaw = g[0], g[1], g[2]
    dx -= ox[e3]
    dy -= oy[e3]
    dyaw -= yaw0[e3]
    np.cos(dyaw, out=hist[..., 2], casting="same_kind")
    np.sin(dyaw, out=hist[..., 3], casting="same_kind")
    t1, t2 = ws("h1", dx.shape), ws("h2", dx.shape)
    _rotate_into(hist[..., 0:2], dx, dy, cc, ss, t1, t2)
    _rotate_into(hist[..., 4:6], g[3], g[4], cc, ss, t1, t2)
    hist[~hm] = 0.0
    out["ego_history"] = hist[:, 0]
    out["ego_history_mask"] = hm[:, 0].astype(f32)
    es = np.empty((c_n, 4), f32)
    np.abs(state.speed[rows], out=es[:, 0], casting="same_kind")
    es[:, 1] = st.length[rows]
    es[:, 2] = st.width[rows]
    es[:, 3] = state.route_offset[rows]
    out["ego_state"] = es

    # route ahead along the logged path
    r = config.route_points
    sq = state.path_s[rows, None] + config.route_spacing * np.arange(1, r + 1)[None]
    rx, ry = points_at(st.paths, rows, sq, planar=True)
    route = np.empty((c_n, r, 2), f32)
    rx -= ox[:, None]
    ry -= oy[:, None]
    _rotate_into(route, rx, ry, c[:, None], s[:, None], np.empty_like(rx), np.empty_like(rx))
    out["route"] = route
    out["route_mask"] = (sq <= st.paths.length[rows, None]).astype(f32)

    out["neighbours"] = hist[:, 1:]
    out["neighbours_mask"] = hm[:, 1:].astype(f32)
    size = np.zeros((c_n, n, 2), f32)
    wo = who_ok[:, 1:]
    nbi = who[:, 1:]
    np.copyto(size[..., 0], np.take(st.length, nbi), casting="same_kind", where=wo)
    np.copyto(size[..., 1], np.take(st.width, nbi), casting="same_kind", where=wo)
    out["neighbours_size"] = size

    # nearest lanelets
    clx, cly = st.centerline_xy  # (Mtot, P) each
    p = config.lane_points
    lanes = np.zeros((c_n, m, p, 2), f32)
    lmask = np.zeros((c_n, m), f32)
    mt = clx.shape[0]
    if mt and c_n:
        shape = (c_n, mt, p)
        ldx = np.subtract(clx[None], ox[:, None, None], out=ws("ldx", shape))  # (C, Mtot, P)
        ldy = np.subtract(cly[None], oy[:, None, None], out=ws("ldy", shape))
        d, _ = hypot_min(ldx, ldy)  # (C, Mtot) distance to each lanelet's nearest point
        d = np.where(d <= config.lane_radius, d, np.inf)
        km = min(m, mt)
        if km < mt:
            lp = np.ascontiguousarray(np.argpartition(d, km - 1, axis=1)[:, :km])
            dl = _take_rows(d, lp)
            lo = np.argsort(dl, axis=1, kind="stable")
            li = _take_rows(lp, lo)
        else:
            dl = d
            lo = li = np.argsort(d, axis=1, kind="stable")
        lok = np.isfinite(_take_rows(dl, lo))
        fi = li + (np.arange(c_n) * mt)[:, None]
        shape = (c_n, km, p)
        gx = np.take(ldx.reshape(c_n * mt, p), fi, axis=0, out=ws("lgx", shape), mode="wrap")
        gy = np.take(ldy.reshape(c_n * mt, p), fi, axis=0, out=ws("lgy", shape), mode="wrap")
        sel = lanes[:, :km]
        _rotate_into(sel, gx, gy, c[:, None, None], s[:, None, None], ws("l1", shape),
                     ws("l2", shape))
        sel[~lok] = 0.0
        lmask[:, :km] = lok
    out["lanes"] = lanes
    out["lanes_mask"] = lmask

    # predictions of self + neighbours, top L modes
    lm, f = config.num_modes, config.prediction_steps
    preds = np.zeros((c_n, lm, 1 + n, f, 2), f32)
    pmask = np.zeros((c_n, lm, 1 + n), f32)
    probs = np.zeros((c_n, lm), f32)
    if prediction is not None and c_n:
        pr = np.asarray(prediction.probabilities, dtype=np.float64)
        top = np.argsort(-pr, kind="stable")[:lm]
        kl = top.size
        traj = np.asarray(prediction.trajectories)[top][:, :, :f]  # (kl, A, f, 2)
        fv = prediction.valid_agents[who] & who_ok  # (C, 1+N)
        if not config.self_prediction:
            fv[:, 0] = False
        # (kl, C, 1+N, f) in the agent's frame, written into (C, kl, 1+N, f, 2)
        shape = (kl, c_n, 1 + n, f)
        gx = np.take(np.ascontiguousarray(traj[..., 0]), who, axis=1, out=ws("pgx", shape),
                     mode="wrap")
        gy = np.take(np.ascontiguousarray(traj[..., 1]), who, axis=1, out=ws("pgy", shape),
                     mode="wrap")
        e4 = (None, slice(None), None, None)
        gx -= ox[e4]
        gy -= oy[e4]
        sel = preds[:, :kl].transpose(1, 0, 2, 3, 4)  # (kl, C, 1+N, f, 2) view
        _rotate_into(sel, gx, gy, c[e4], s[e4], ws("p1", shape), ws("p2", shape))
        preds[~fv[:, None, :].repeat(lm, 1)] = 0.0
        pmask[:, :kl] = fv[:, None, :]
        # validation allows a sum of 1 +- 1e-4: a lone mode of 1.00005 stays in the Box(0, 1)
        probs[:, :kl] = np.minimum(pr[top], 1.0)[None]
    out["predictions"] = preds
    out["predictions_mask"] = pmask
    out["prediction_probabilities"] = probs
    return out
