"""Metric functions, the name -> metric registry, :func:`compute_metrics` and :func:`aggregate`.

Definitions (``docs/metrics.md``): per case, ``n`` runs over the scored agents,
``k`` over the first ``MetricConfig.k`` valid mode slots, ``t`` over the valid future steps.

* marginal: minADE = mean_n min_k mean_t err; minFDE = mean_n min_k err_T;
  MR = mean_n min_k miss.
* joint: minSADE = min_k mean_{n,t} err; minSFDE = min_k mean_n err_T;
  SMR = min_k (missed agents in k) / N; SCR = (modes with a collision between two scored
  agents) / K; cSMR = SMR over the collision-free modes (1 if none);
  EgoCollisionRate = 1 if every mode has a collision between the ego's ground truth and a
  scored agent's prediction.

All rates are fractions. SCR divides by the number of valid modes of the case (the official
scorer always divides by 6; the two agree when 6 modes are given) and its note says which K
were used. SCR, cSMR and EgoCollisionRate use ``MetricConfig.collision`` and name it in their
note. A case without scored agents or without a valid mode is invalid for every metric; a case
without an ego (or whose ego has no valid future step) is invalid for EgoCollisionRate.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from thomas_env.errors import ConfigError
from thomas_env.geometry.collision import colliding_pairs
from thomas_env.geometry.yaw import estimate_yaw
from thomas_env.metrics.inputs import MetricConfig, MetricInputs, MetricValue
from thomas_env.metrics.miss import miss as miss_test

MetricFn = Callable[[MetricInputs, MetricConfig], MetricValue]

UNITS = ("m", "fraction")
KINDS = ("marginal", "joint")


@dataclass(frozen=True)
class MetricSpec:
    """A registered metric and what the tables, the leaderboard writer and the docs need to
    know about it (the one place these facts live).

    Attributes:
        name: the id (``"SMR"``).
        fn: ``fn(inputs, config) -> MetricValue`` (calling the spec calls it).
        unit: ``"m"`` (a distance) or ``"fraction"`` (a rate in [0, 1], shown in % in the
            human tables).
        kind: ``"marginal"`` (best mode per agent) or ``"joint"`` (best mode per scene).
        direction: ``"lower"`` or ``"higher"`` is better.
        leaderboard: the INTERPRET leaderboard's name, or None if it has none.
        paper: the THOMAS paper's column label (``"mFDE"`` for minSFDE in the joint block), or
            None if the paper does not report it.
        table: shown in the paper's Table 1 layout (``evaluate``'s table).
        description: one line for the docs.
    """

    name: str
    fn: MetricFn
    unit: str
    kind: str
    direction: str = "lower"
    leaderboard: str | None = None
    paper: str | None = None
    table: bool = True
    description: str = ""

    def __call__(self, inputs: MetricInputs, config: MetricConfig) -> MetricValue:
        return self.fn(inputs, config)

    @property
    def is_rate(self) -> bool:
        return self.unit == "fraction"


#: name -> :class:`MetricSpec` (callable as ``METRICS[name](inputs, config)``)
METRICS: dict[str, MetricSpec] = {}

def register_metric(name: str, fn: MetricFn, *, unit: str = "m", kind: str = "joint",
                    direction: str = "lower", leaderboard: str | None = None,
                    paper: str | None = None, table: bool = False, description: str = "",
                    override: bool = False) -> MetricSpec:
    """Register metric ``name``: ``fn(inputs, config) -> MetricValue`` and its metadata (see
    :class:`MetricSpec`). A name that is already registered raises unless ``override``.

    Raises:
        ConfigError: a duplicate name, or an unknown unit / kind / direction.
    """
    name = str(name)
    if name in METRICS and not override:
        raise ConfigError(f"metric {name!r} is already registered; pass override=True to "
                          "replace it")
    if unit not in UNITS or kind not in KINDS or direction not in ("lower", "higher"):
        raise ConfigError(f"metric {name!r}: unit must be one of {UNITS}, kind one of {KINDS}, "
                          f"direction 'lower' or 'higher' (got {unit!r}, {kind!r}, "
                          f"{direction!r})")
    spec = MetricSpec(name, fn, unit, kind, direction, leaderboard, paper, table, description)
    METRICS[name] = spec
    return spec


def metric_names(*, kind: str | None = None, table: bool | None = None,
                 rate: bool | None = None) -> tuple[str, ...]:
    """Registered metric names (registration order) filtered by kind, table and rate."""
    return tuple(n for n, m in METRICS.items()
                 if (kind is None or m.kind == kind) and (table is None or m.table == table)
                 and (rate is None or m.is_rate == rate))


#: key of the intermediates' memo in an inputs object's ``__dict__`` (see :func:`_memo`)
_MEMO = "_metric_memo"


def _memo(inputs: MetricInputs, key: tuple, make: Callable[[], object]):
    """``make()`` once per inputs object and key. The memo lives on the (frozen) inputs
    object, so it is freed with it; :func:`compute_metrics` drops it when done."""
    d = inputs.__dict__.get(_MEMO)
    if d is None:
        d = inputs.__dict__[_MEMO] = {}
    try:
        return d[key]
    except KeyError:
        v = d[key] = make()
        return v


def _forget(inputs: MetricInputs) -> None:
    inputs.__dict__.pop(_MEMO, None)


# ---------------------------------------------------------------- intermediates


def _modes(inputs: MetricInputs, config: MetricConfig) -> tuple[int, np.ndarray]:
    """(Kc, (B, Kc) bool): modes used and their validity."""
    k = config.k

    def make():
        kc = min(k, inputs.num_modes)
        return kc, np.asarray(inputs.mode_valid[:, :kc], bool)

    return _memo(inputs, ("modes", k), make)


def _scored(inputs: MetricInputs) -> np.ndarray:
    """(B, N) bool, scored agents: target and valid at the final step."""
    return _memo(inputs, ("scored",), lambda: inputs.target & inputs.gt_valid[:, :, -1])


def _scored_forecast(inputs: MetricInputs) -> np.ndarray:
    """(B, N) bool, scored agents with a forecast."""
    return _memo(inputs, ("agents",), lambda: _scored(inputs) & inputs.forecast)


def _num_scored_forecast(inputs: MetricInputs) -> np.ndarray:
    """(B,) int, the number of :func:`_scored_forecast` agents per case (shared by the
    displacement metrics)."""
    return _memo(inputs, ("num_agents",), lambda: _scored_forecast(inputs).sum(1))


def _scored_steps(inputs: MetricInputs, config: MetricConfig) -> tuple[np.ndarray, np.ndarray]:
    """((B, N, T) bool valid steps of the scored agents with a forecast, (B, Kc, N, T) their
    errors [m], 0 elsewhere): what minADE and minSADE average."""
    kc, _ = _modes(inputs, config)

    def make():
        step = inputs.gt_valid & _scored_forecast(inputs)[:, :, None]
        return step, _err(inputs, config) * step[:, None]

    return _memo(inputs, ("scored_steps", kc), make)


def _err(inputs: MetricInputs, config: MetricConfig) -> np.ndarray:
    """(B, Kc, N, T) displacement errors [m]."""
    kc, _ = _modes(inputs, config)

    def make():
        d = inputs.pred_xy[:, :kc] - inputs.gt_xy[:, None].astype(inputs.pred_xy.dtype)
        return np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2)

    return _memo(inputs, ("err", kc), make)


def _misses(inputs: MetricInputs, config: MetricConfig) -> np.ndarray:
    """(B, Kc, N) bool, miss per mode and agent (agents without a forecast always miss)."""
    kc, _ = _modes(inputs, config)

    def make():
        gt_t = inputs.gt_xy[:, :, -1]
        speed = np.hypot(inputs.gt_vel[:, :, -1, 0], inputs.gt_vel[:, :, -1, 1])  # (B, N)
        if config.miss_speed == "ego":
            ego_ok = inputs.ego & inputs.gt_valid[:, :, -1]
            has = ego_ok.any(axis=1)
            ego_speed = np.where(ego_ok, speed, 0.0).sum(axis=1) / np.maximum(ego_ok.sum(1), 1)
            speed = np.where(has[:, None], ego_speed[:, None], speed)
        m = miss_test(
            config.miss,
            inputs.pred_xy[:, :kc, :, -1],
            gt_t[:, None],
            inputs.gt_yaw[:, None, :, -1],
            speed[:, None],
        )
        return m | ~inputs.forecast[:, None]

    return _memo(inputs, ("miss", kc, config.miss, config.miss_speed), make)


def _collisions(inputs: MetricInputs, config: MetricConfig) -> tuple[np.ndarray, np.ndarray]:
    """((B, Kc) bool cross collision among scored agents, (B, Kc) bool ego collision).

    Invalid modes never collide (they are excluded before the kernel runs)."""
    kc, mv = _modes(inputs, config)
    key = (
        "coll",
        kc,
        config.collision,
        config.unsized_rule,
        config.unsized_length,
        config.unsized_width,
        config.yaw_min_speed,
        config.dt,
    )

    def make():
        b, _, n, t, _ = inputs.pred_xy.shape
        scored = _scored_forecast(inputs)
        ego = inputs.ego & inputs.gt_valid.any(-1)
        sized = np.asarray(inputs.size_valid, bool)
        dtype = inputs.pred_xy.dtype
        length = np.where(sized, inputs.length, config.unsized_length).astype(dtype)
        width = np.where(sized, inputs.width, config.unsized_width).astype(dtype)
        part = sized | (config.unsized_rule == "nominal")
        scored_c = scored & part
        ego_c = ego & part
        if inputs.pred_yaw is not None:
            yaw = inputs.pred_yaw[:, :kc]
        else:
            yaw = estimate_yaw(
                inputs.pred_xy[:, :kc],
                np.broadcast_to(inputs.current_yaw[:, None], (b, kc, n)),
                np.broadcast_to(inputs.current_xy[:, None], (b, kc, n, 2)),
                dt=config.dt,
                min_speed=config.yaw_min_speed,
            )
        xy = inputs.pred_xy[:, :kc]
        eb, ei = np.nonzero(ego_c)
        if eb.size:
            # the ego takes part with its logged future in every mode (written into copies:
            # the same values as a np.where over every agent)
            xy = xy.copy()
            yaw = np.array(yaw, copy=True)
            xy[eb, :, ei] = inputs.gt_xy[eb, ei].astype(dtype)[:, None]
            yaw[eb, :, ei] = inputs.gt_yaw[eb, ei].astype(yaw.dtype)[:, None]
        valid = ego_c[:, :, None] & inputs.gt_valid
        valid |= scored_c[:, :, None]
        pm = (scored_c | ego_c)[:, :, None] & scored_c[:, None, :]
        vm = valid[:, None]
        if not mv.all():
            # invalid (e.g. padding) modes take no part: every consumer masks them with the
            # mode validity anyway, and a zero-filled padding mode puts every agent at the
            # origin, which would send all of its agent pairs to the exact kernel
            vm = vm & mv[:, :, None, None]
        bb, kk, ii, jj = colliding_pairs(
            xy,
            yaw,
            length,
            width,
            vm,
            pm,
            kernel=config.collision,
            chunk_cases=config.chunk_cases,
        )
        cross = np.zeros((b, kc), bool)
        egoc = np.zeros((b, kc), bool)
        if bb.size == 0:
            return cross, egoc
        both = scored_c[bb, ii] & scored_c[bb, jj]
        cross[bb[both], kk[both]] = True
        with_ego = ego_c[bb, ii] | ego_c[bb, jj]
        egoc[bb[with_ego], kk[with_ego]] = True
        return cross, egoc

    return _memo(inputs, key, make)


def _base_valid(inputs: MetricInputs, config: MetricConfig) -> np.ndarray:
    def make():
        _, mv = _modes(inputs, config)
        return _scored(inputs).any(axis=1) & mv.any(axis=1)

    return _memo(inputs, ("base", config.k), make)


def _min_over_modes(per_mode: np.ndarray, mv: np.ndarray) -> np.ndarray:
    """Min over the mode axis 1 of (B, Kc, ...) ignoring invalid modes (inf if none)."""
    if mv.all():  # nothing to ignore: the same minimum without the masked copy
        return per_mode.min(axis=1)
    m = mv.reshape(mv.shape + (1,) * (per_mode.ndim - 2))
    return np.where(m, per_mode, np.inf).min(axis=1)


def _finish(value: np.ndarray, valid: np.ndarray, note: str = "") -> MetricValue:
    v = np.where(valid, value, 0.0).astype(np.float64, copy=False)
    return MetricValue(value=v, valid=np.asarray(valid, bool), note=note)


# ---------------------------------------------------------------- marginal


def _tail_sum(x: np.ndarray) -> np.ndarray:
    """Sum over the last axis in order (``((x0 + x1) + x2) + ...``).

    Sums over the agent axis use this instead of ``np.sum``: numpy's pairwise summation
    groups the terms by the axis length, so the zeros of padded agents (a batch is padded to
    its largest case) would change a case's value in the last bits with the batch it is in.
    In order, trailing zeros change nothing: per-case values do not depend on batching.
    """
    if x.shape[-1] == 0:
        return np.zeros(x.shape[:-1])
    return np.cumsum(x, axis=-1)[..., -1]


def _agent_mean(best: np.ndarray, agents: np.ndarray, inputs: MetricInputs,
                config: MetricConfig) -> MetricValue:
    """Per case, the mean of ``best`` (B, N) [m] over the ``agents`` (B, N) bool; invalid for a
    case without one (marginal minADE / minFDE)."""
    na = _num_scored_forecast(inputs) if agents is _scored_forecast(inputs) else agents.sum(1)
    val = _tail_sum(np.where(agents, best, 0.0)) / np.maximum(na, 1)
    return _finish(val, _base_valid(inputs, config) & (na > 0))


def min_ade(inputs: MetricInputs, config: MetricConfig) -> MetricValue:
    """minADE_K: mean over scored agents of the best mode's mean error over valid steps [m]."""
    _, mv = _modes(inputs, config)
    agents = _scored_forecast(inputs)
    step, e = _scored_steps(inputs, config)  # (B, N, T), (B, Kc, N, T)
    cnt = step.sum(-1)
    ade = e.sum(-1) / np.maximum(cnt, 1)[:, None]
    return _agent_mean(_min_over_modes(ade, mv), agents, inputs, config)


def min_fde(inputs: MetricInputs, config: MetricConfig) -> MetricValue:
    """minFDE_K: mean over scored agents of the best mode's final error [m]."""
    _, mv = _modes(inputs, config)
    agents = _scored_forecast(inputs)
    return _agent_mean(_min_over_modes(_err(inputs, config)[..., -1], mv), agents, inputs,
                       config)


def miss_rate(inputs: MetricInputs, config: MetricConfig) -> MetricValue:
    """MR_K: fraction of scored agents missed by every mode."""
    _, mv = _modes(inputs, config)
    agents = _scored(inputs)
    m = _misses(inputs, config)
    hit_any = (~m & mv[:, :, None]).any(axis=1)  # (B, N)
    na = agents.sum(1)
    val = (agents & ~hit_any).sum(1) / np.maximum(na, 1)
    return _finish(val, _base_valid(inputs, config), f"miss={config.miss}")


# ---------------------------------------------------------------- joint


def _smr_per_mode(inputs: MetricInputs, config: MetricConfig) -> np.ndarray:
    """(B, Kc) fraction of the scored agents that mode k misses (SMR, cSMR)."""
    kc, _ = _modes(inputs, config)

    def make():
        agents = _scored(inputs)
        m = _misses(inputs, config) & agents[:, None]
        return m.sum(-1) / np.maximum(agents.sum(1), 1)[:, None]

    return _memo(inputs, ("smr", kc, config.miss, config.miss_speed), make)


def min_sade(inputs: MetricInputs, config: MetricConfig) -> MetricValue:
    """minSADE_K [minJointADE]: best mode's mean error over scored agents and valid steps [m]."""
    _, mv = _modes(inputs, config)
    step, e = _scored_steps(inputs, config)  # (B, N, T), (B, K, N, T)
    cnt = step.sum((1, 2))
    per = _tail_sum(e.reshape(*e.shape[:2], -1)) / np.maximum(cnt, 1)[:, None]
    return _finish(
        _min_over_modes(per, mv), _base_valid(inputs, config) & (_num_scored_forecast(inputs) > 0)
    )


def min_sfde(inputs: MetricInputs, config: MetricConfig) -> MetricValue:
    """minSFDE_K [minJointFDE]: best mode's mean final error over scored agents [m]."""
    _, mv = _modes(inputs, config)
    agents = _scored_forecast(inputs)
    na = _num_scored_forecast(inputs)
    per = _tail_sum(_err(inputs, config)[..., -1] * agents[:, None]) / np.maximum(na, 1)[:, None]
    return _finish(_min_over_modes(per, mv), _base_valid(inputs, config) & (na > 0))


def agent_misses(inputs: MetricInputs, config: MetricConfig | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The per-agent misses that MR, SMR and cSMR count (for diagnostics).

    Returns:
        ``(miss, mode_valid, scored)``: (B, Kc, N) bool, mode k misses scored agent n (an
        agent without a forecast misses in every mode; False for agents that are not scored);
        (B, Kc) bool, which of the first Kc = min(``config.k``, K) mode slots are valid;
        (B, N) bool, the scored agents. SMR of case b is ``min`` over its valid modes of
        ``miss[b, k].sum() / scored[b].sum()``.
    """
    config = MetricConfig() if config is None else config
    try:
        _, mv = _modes(inputs, config)
        scored = _scored(inputs)
        return _misses(inputs, config) & scored[:, None], mv, scored
    finally:
        _forget(inputs)


def scene_miss_rate(inputs: MetricInputs, config: MetricConfig) -> MetricValue:
    """SMR_K [minJointMR]: min over modes of the fraction of scored agents missed."""
    _, mv = _modes(inputs, config)
    val = _min_over_modes(_smr_per_mode(inputs, config), mv)
    return _finish(val, _base_valid(inputs, config), f"miss={config.miss}")


def _k_note(mv: np.ndarray, valid: np.ndarray) -> str:
    ks = sorted(set(mv.sum(1)[valid].tolist()))
    if not ks or ks == [6]:
        return "divided by K=6"
    return (
        f"divided by the case's number of modes K={','.join(map(str, ks))} "
        "(the official scorer divides by 6)"
    )


def scene_collision_rate(inputs: MetricInputs, config: MetricConfig) -> MetricValue:
    """SCR [CrossCollisionRate]: fraction of modes with a collision between two scored agents."""
    _, mv = _modes(inputs, config)
    cross, _ = _collisions(inputs, config)
    val = (cross & mv).sum(1) / np.maximum(mv.sum(1), 1)
    valid = _base_valid(inputs, config)
    return _finish(val, valid, f"kernel={config.collision}; {_k_note(mv, valid)}")


def consistent_smr(inputs: MetricInputs, config: MetricConfig) -> MetricValue:
    """cSMR [ConsistentMinJointMR]: SMR over collision-free modes; 1 if every mode collides."""
    _, mv = _modes(inputs, config)
    cross, _ = _collisions(inputs, config)
    val = _min_over_modes(_smr_per_mode(inputs, config), mv & ~cross)
    val = np.where(np.isinf(val), 1.0, val)
    return _finish(
        val, _base_valid(inputs, config), f"kernel={config.collision}; miss={config.miss}"
    )


def ego_collision_rate(inputs: MetricInputs, config: MetricConfig) -> MetricValue:
    """EgoCollisionRate: 1 if in every mode the ego's logged future hits a scored prediction."""
    _, mv = _modes(inputs, config)
    _, egoc = _collisions(inputs, config)
    val = (egoc | ~mv).all(1).astype(np.float64)
    has_ego = (inputs.ego & inputs.gt_valid.any(-1)).any(1)
    return _finish(val, _base_valid(inputs, config) & has_ego, f"kernel={config.collision}")


for _name, _fn, _unit, _kind, _lb, _paper, _table, _desc in (
    ("minADE", min_ade, "m", "marginal", None, "mADE", True,
     "mean over agents of the best mode's mean displacement"),
    ("minFDE", min_fde, "m", "marginal", None, "mFDE", True,
     "mean over agents of the best mode's final displacement"),
    ("MR", miss_rate, "fraction", "marginal", None, "MR", True,
     "fraction of agents missed by every mode (INTERACTION miss test)"),
    ("minSADE", min_sade, "m", "joint", "minJointADE", None, True,
     "the best scene mode's mean displacement over agents and steps"),
    ("minSFDE", min_sfde, "m", "joint", "minJointFDE", "mFDE", True,
     "the best scene mode's mean final displacement over agents"),
    ("SMR", scene_miss_rate, "fraction", "joint", "minJointMR", "MR", True,
     "the best scene mode's fraction of missed agents"),
    ("SCR", scene_collision_rate, "fraction", "joint", "CrossCollisionRate", "SCR", True,
     "fraction of scene modes in which two scored agents collide"),
    ("cSMR", consistent_smr, "fraction", "joint", "ConsistentMinJointMR", "cMR", True,
     "SMR over the collision-free modes (1 when every mode collides); the ranking metric"),
    ("EgoCollisionRate", ego_collision_rate, "fraction", "joint", "EgoCollisionRate", None,
     False, "1 when every mode collides with the ego's logged future"),
):
    register_metric(_name, _fn, unit=_unit, kind=_kind, leaderboard=_lb, paper=_paper,
                    table=_table, description=_desc)

#: the built-in metric names, in table order
BUILTIN_METRICS = tuple(METRICS)
#: the functions of the built-in metrics (a name re-registered with another function is not)
_BUILTIN_FNS = {n: METRICS[n].fn for n in BUILTIN_METRICS}


def _only_builtin_metrics() -> bool:
    """True while every registered metric is a built-in one (nothing registered or replaced)."""
    return len(METRICS) == len(_BUILTIN_FNS) and all(
        spec.fn is _BUILTIN_FNS.get(name) for name, spec in METRICS.items())


def _used_modes(inputs: MetricInputs) -> MetricInputs:
    """``inputs`` without its trailing mode slots that are invalid in every case (padding of
    predictors with fewer modes than ``k``; at least one slot is kept), or ``inputs`` itself.

    The built-in metrics ignore invalid slots (every min skips them, SCR divides by the valid
    ones, EgoCollisionRate counts them as colliding), so their values are the same on both,
    bit for bit; they are computed on the shorter one, which saves their work on the padding
    (the env's constant-velocity predictor has 1 mode of the 6 slots)."""
    mv = np.asarray(inputs.mode_valid, bool)
    k = inputs.num_modes
    if k <= 1 or mv.shape != (inputs.num_cases, k):
        return inputs
    used = np.flatnonzero(mv.any(axis=0))
    keep = max(int(used[-1]) + 1 if used.size else 1, 1)
    if keep == k:
        return inputs
    return dataclasses.replace(
        inputs,
        pred_xy=inputs.pred_xy[:, :keep],
        pred_yaw=None if inputs.pred_yaw is None else inputs.pred_yaw[:, :keep],
        mode_valid=inputs.mode_valid[:, :keep],
        mode_prob=inputs.mode_prob[:, :keep],
    )


def compute_metrics(
    inputs: MetricInputs, config: MetricConfig | None = None
) -> dict[str, MetricValue]:
    """Compute the metrics ``config.metrics`` (default: every registered one).

    Args:
        inputs: batched cases (:func:`thomas_env.metrics.build_inputs`).
        config: protocol options; default :class:`MetricConfig` ().

    Returns:
        name -> MetricValue with per-case ``value`` (B,) float64 and ``valid`` (B,) bool.

    Raises:
        ConfigError: an unknown metric name.
    """
    config = MetricConfig() if config is None else config
    names = tuple(METRICS) if config.metrics is None else tuple(config.metrics)
    unknown = [n for n in names if n not in METRICS]
    if unknown:
        raise ConfigError(f"unknown metric(s) {unknown}; registered: {', '.join(METRICS)}")
    short = _used_modes(inputs)
    try:
        return {n: METRICS[n](short if METRICS[n].fn is _BUILTIN_FNS.get(n) else inputs, config)
                for n in names}
    finally:
        _forget(inputs)
        _forget(short)


def aggregate(results: Mapping[str, MetricValue]) -> dict[str, float]:
    """Average each metric over its valid cases (NaN if none).

    Adds ``cases``: the number of cases valid for at least one of the metrics.
    """
    out: dict[str, float] = {}
    union = None
    for name, mv in results.items():
        out[name] = mv.mean()
        union = mv.valid.copy() if union is None else union | mv.valid
    out["cases"] = int(union.sum()) if union is not None else 0
    return out


def concat_values(parts: list[dict[str, MetricValue]]) -> dict[str, MetricValue]:
    """Concatenate per-chunk results (same metric names) along the case axis."""
    if not parts:
        return {}
    out = {}
    for name in parts[0]:
        out[name] = MetricValue(
            value=np.concatenate([p[name].value for p in parts]),
            valid=np.concatenate([p[name].valid for p in parts]),
            note=parts[-1][name].note,
        )
    return out
