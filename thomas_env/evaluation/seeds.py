"""Training-seed tables: several training runs of each model scored on the same cases, as means
with 95 % Student-t intervals over the runs (``thomas-env seeds``).

::

    from thomas_env.evaluation.seeds import parse_group, run_seed_table, seed_markdown

    groups = [parse_group("thomas=thomas-v0=runs/thomas-s*.pt"),
              parse_group("ilvm=ilvm-v0=runs/ilvm-s*.pt"),
              parse_group("constant-velocity-v0")]
    table = run_seed_table(groups, {"bundled val": None}, real=True, diffs=[("thomas", "ilvm")])
    print(seed_markdown(table))

A group is one model: a predictor id and the checkpoints of its training runs (one per seed),
or the predictor's shipped weights (one run, no interval). Every run is scored on every data
set; a group's figure is the mean over its runs with the two-sided 95 % t interval
``mean +- t(0.975, n-1) * sd / sqrt(n)`` over the n runs, cut to the range the figure can
take (rates in [0, 1], distances >= 0). Differences between two groups are
taken seed by seed (the run trained with seed s of one against seed s of the other; seeds are
read from the checkpoints) and given the same t interval over the differences; a group with a
single run (a deterministic baseline, shipped weights) is subtracted from every run of the other.
The interval is over training seeds only: it says how much retraining moves a figure, not how
much another draw of cases would (that is the paired bootstrap of ``thomas-env evaluate``).
"""

from __future__ import annotations

import glob
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from thomas_env.errors import ConfigError

#: the figures of a seed table; distances in metres, rates as fractions
SEED_METRICS = ("minSFDE", "SMR", "cSMR", "SCR", "MR")
#: two-sided 95 % Student-t quantiles t(0.975, df) for df = 1..30
T95 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179,
       2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064,
       2.060, 2.056, 2.052, 2.048, 2.045, 2.042)
#: the name of the real-traffic data set (:func:`thomas_env.data.windows.real_check_scenes`)
REAL = "real windows"


def t95(df: int) -> float:
    """Two-sided 95 % Student-t quantile t(0.975, df): the table for df <= 30, beyond it the
    Cornish-Fisher expansion around z = 1.96 (within 1e-3 of the exact value)."""
    if df < 1:
        raise ValueError(f"degrees of freedom must be >= 1, got {df}")
    if df <= len(T95):
        return T95[df - 1]
    z = 1.959964
    return z + (z ** 3 + z) / (4 * df) + (5 * z ** 5 + 16 * z ** 3 + 3 * z) / (96 * df ** 2)


def t_interval(values: Sequence[float], bounds: tuple[float, float] | None = None) -> dict:
    """Mean and 95 % t interval of ``values`` (NaNs dropped).

    Args:
        values: one figure per run.
        bounds: the range the figure can take (a rate: ``(0, 1)``; a difference of rates:
            ``(-1, 1)``; a distance: ``(0, inf)``). The interval is cut to it: the t interval
            of few runs reaches past it (two runs of SMR 0.10 and 0.20 give -48.5 % to 78.5 %),
            and the cut one covers the mean whenever the uncut one does. ``"clipped"`` then
            says so.

    Returns:
        ``{"mean", "low", "high", "n"}`` (and ``"clipped": True`` where cut); with one value
        low = high = mean, with none all NaN.
    """
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    n = int(v.size)
    if n == 0:
        return {"mean": float("nan"), "low": float("nan"), "high": float("nan"), "n": 0}
    mean = float(v.mean())
    if n < 2:
        return {"mean": mean, "low": mean, "high": mean, "n": n}
    half = t95(n - 1) * float(v.std(ddof=1)) / math.sqrt(n)
    return cut_interval({"mean": mean, "low": mean - half, "high": mean + half, "n": n}, bounds)


def cut_interval(out: dict, bounds: tuple[float, float] | None) -> dict:
    """``out`` (an interval's ``low`` / ``high``) cut to ``bounds`` in place, with
    ``"clipped": True`` where that changed it (see :func:`t_interval`); returns ``out``."""
    if bounds is not None:
        lo, hi = max(out["low"], bounds[0]), min(out["high"], bounds[1])
        if (lo, hi) != (out["low"], out["high"]):
            out.update(low=lo, high=hi, clipped=True)
    return out


#: seed-table figures that are distances [m] (>= 0); the others of SEED_METRICS are rates
DISTANCE_METRICS = ("minSFDE",)


def metric_bounds(metric: str, *, difference: bool = False) -> tuple[float, float] | None:
    """The range of a seed-table figure: rates (fractions) in [0, 1], distances in [0, inf);
    a difference of two rates in [-1, 1], of two distances unbounded. None (no cut) for a
    name that is neither."""
    if metric in DISTANCE_METRICS:
        return (-math.inf, math.inf) if difference else (0.0, math.inf)
    if metric in SEED_METRICS:
        return (-1.0, 1.0) if difference else (0.0, 1.0)
    return None


@dataclass(frozen=True)
class SeedGroup:
    """One model of a seed table.

    Attributes:
        name: the label in the table.
        predictor: registered predictor id.
        checkpoints: one checkpoint file per training run; empty: the predictor as it is made
            (its shipped weights, or no weights), one run.
    """

    name: str
    predictor: str
    checkpoints: tuple[str, ...] = ()


def parse_group(spec: str) -> SeedGroup:
    """``[NAME=]PREDICTOR[=GLOB]`` -> :class:`SeedGroup`.

    ``thomas-v0`` (shipped weights, named thomas-v0), ``thomas-v0=runs/thomas-s*.pt`` (its
    runs, named thomas-v0) and ``thomas-real=thomas-v0=runs/t-real-s*.pt``. Where two parts
    are given, the first is the predictor id when it is registered and the second names files;
    otherwise the first is the name.

    Raises:
        ConfigError: an unknown predictor id, a pattern that matches no file, an empty part.
    """
    from thomas_env.predictor import list_predictors

    parts = spec.split("=")
    if any(not p for p in parts) or len(parts) > 3:
        raise ConfigError(f"group {spec!r}: write [NAME=]PREDICTOR[=CHECKPOINTS], e.g. "
                          "thomas=thomas-v0='runs/thomas-s*.pt'")
    known = set(list_predictors())
    if len(parts) == 3:
        name, pid, pattern = parts
    elif len(parts) == 2:
        if parts[0] in known:
            pid, pattern = parts
            name = pid
        else:
            (name, pid), pattern = parts, None
    else:
        name = pid = parts[0]
        pattern = None
    if pid not in known:
        raise ConfigError(f"group {spec!r}: unknown predictor {pid!r} (thomas-env list shows "
                          "the registered ids)")
    files: tuple[str, ...] = ()
    if pattern is not None:
        files = tuple(sorted(f for f in glob.glob(pattern) if Path(f).is_file()))
        if not files:
            if Path(pattern).is_dir():
                raise ConfigError(f"group {spec!r}: {pattern!r} is a folder; give checkpoint "
                                  f"files, e.g. '{pattern.rstrip('/')}/*.pt'")
            raise ConfigError(f"group {spec!r}: no checkpoint file matches {pattern!r}")
    return SeedGroup(name=name, predictor=pid, checkpoints=files)


def checkpoint_seed(path: str) -> int | None:
    """The training seed stored in a checkpoint written by ``thomas-env train`` (None: not
    recorded). Read with torch's safe loader (``weights_only=True``, as every checkpoint
    here; the library may not import ``predictors``, so not through
    :func:`predictors.common.checkpoint.checkpoint_meta`).

    Raises:
        ConfigError: a file that is not a readable checkpoint."""
    import torch

    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unreadable file is the user's input
        raise ConfigError(f"{path}: not a readable checkpoint ({type(e).__name__}: "
                          f"{str(e).splitlines()[0] if str(e) else ''})") from None
    meta = ckpt.get("meta", {}) if isinstance(ckpt, dict) else {}
    seed = ((meta if isinstance(meta, dict) else {}).get("train_config") or {}).get("seed")
    return None if seed is None else int(seed)


def _runs(group: SeedGroup, threads: int | None) -> list[tuple[int | None, str | None, object]]:
    """(seed, checkpoint, predictor object) per training run of ``group``, named
    ``NAME/sSEED`` (the shipped weights: seed and checkpoint None, named ``NAME/shipped``)."""
    from thomas_env.predictor import make_predictor

    if not group.checkpoints:
        p = make_predictor(group.predictor)
        _rename(p, f"{group.name}/shipped")
        return [(None, None, p)]
    out, seen = [], set()
    for i, path in enumerate(group.checkpoints):
        seed = checkpoint_seed(path)
        seed = i if seed is None else seed
        if seed in seen:
            raise ConfigError(f"group {group.name!r}: two checkpoints of seed {seed} "
                              f"({path}); give one run per seed")
        seen.add(seed)
        kwargs = {"checkpoint": path}
        if threads is not None:
            kwargs["threads"] = threads
        try:
            p = make_predictor(group.predictor, **kwargs)
        except TypeError:
            kwargs.pop("threads", None)
            try:
                p = make_predictor(group.predictor, **kwargs)
            except TypeError as e:  # the constructor (or its config) has no checkpoint=
                if "checkpoint" not in str(e):
                    raise
                raise ConfigError(f"group {group.name!r}: {group.predictor} has no weights to "
                                  f"load (it takes no checkpoint=), but {path} was given; "
                                  "give checkpoints to a learned predictor") from None
        _rename(p, f"{group.name}/s{seed}")
        out.append((seed, path, p))
    return out


def _rename(p, name: str) -> None:
    try:
        p.name = name
    except AttributeError:
        raise ConfigError(f"predictor {type(p).__name__} has a read-only name; a seed table "
                          "needs to label each run") from None


def run_seed_table(groups: Sequence[SeedGroup], datasets: Mapping[str, Sequence | None], *,
                   real: bool = True, diffs: Sequence[tuple[str, str]] = (), config=None,
                   run=None, note=None) -> dict:
    """Score every training run of every group on every data set.

    Args:
        groups: the models (distinct names).
        datasets: data set name -> its scenes (``None``: the bundled val split).
        real: also score the real-traffic windows (:data:`REAL`), with the standing-agent
            diagnostic (:func:`thomas_env.evaluation.diagnostics.standing_motion`).
        diffs: (name A, name B) pairs: A - B seed by seed.
        config: :class:`~thomas_env.evaluation.EvaluationConfig` (None: the defaults, K = 6).
        run: :class:`~thomas_env.evaluation.RunOptions` (its ``progress``, ``threads``,
            ``workers`` are used).
        note: optional callable(str) for progress lines.

    Returns:
        ``{"datasets": {name: {"cases": B, "groups": {group: {"runs": [{"seed", "checkpoint",
        metric...}], metric: {"mean", "low", "high", "n"}}}, "diffs": {"A - B": {metric:
        interval}}}}, "metrics": SEED_METRICS, "groups": [...]}``; rates are fractions,
        distances metres. On the real windows each run also has ``standing_moved_share``.

    Raises:
        ConfigError: no groups, duplicate names, a diff naming an unknown group, or two runs
            of one group with the same seed.
    """
    from thomas_env.evaluation.benchmark import run_real_check
    from thomas_env.evaluation.runner import EvaluationConfig, RunOptions, evaluate

    if not groups:
        raise ConfigError("give at least one group (a predictor id, or NAME=PREDICTOR=GLOB)")
    names = [g.name for g in groups]
    if len(set(names)) != len(names):
        raise ConfigError(f"group names must differ, got {names}; name them NAME=PREDICTOR=...")
    for a, b in diffs:
        for x in (a, b):
            if x not in names:
                raise ConfigError(f"--diff {a},{b}: {x!r} is not a group ({', '.join(names)})")
    if not datasets and not real:
        raise ConfigError("nothing to score: give a data set or keep the real windows")
    config = EvaluationConfig() if config is None else config
    run = RunOptions(progress=False) if run is None else run
    say = note or (lambda _msg: None)
    runs = {g.name: _runs(g, run.threads) for g in groups}
    objs = [p for g in groups for _, _, p in runs[g.name]]
    out: dict = {"metrics": list(SEED_METRICS),
                 "groups": [{"name": g.name, "predictor": g.predictor,
                             "checkpoints": list(g.checkpoints)} for g in groups],
                 "k": config.metric.k, "datasets": {}}
    todo = list(datasets.items()) + ([(REAL, "real")] if real else [])
    for ds_name, scenes in todo:
        say(f"{ds_name}: {len(objs)} run(s) of {len(groups)} model(s)")
        if isinstance(scenes, str):
            res = run_real_check(objs, config, run)
            if "skipped" in res:
                out["datasets"][ds_name] = {"skipped": res["skipped"]}
                continue
            rows = {r["predictor"]: r for r in res["results"]}
            cases = res["cases"]
        else:
            if scenes is None:
                from thomas_env.data import select_scenes

                scenes = select_scenes(split="val")
            res = evaluate(objs, scenes, config, run)
            rows = {r["predictor"]: r for r in res.rows()}
            cases = len(scenes)
        ds: dict = {"cases": cases, "groups": {}, "diffs": {}}
        for g in groups:
            gr = []
            for seed, path, p in runs[g.name]:
                row = rows[p.name]
                rec = {"seed": seed, "checkpoint": path,
                       **{m: row.get(m) for m in SEED_METRICS}}
                if "standing_moved_share" in row:
                    rec["standing_moved_share"] = row["standing_moved_share"]
                gr.append(rec)
            ds["groups"][g.name] = {"runs": gr, **{
                m: t_interval([_nan(r[m]) for r in gr], metric_bounds(m))
                for m in SEED_METRICS}}
            if any("standing_moved_share" in r for r in gr):
                ds["groups"][g.name]["standing_moved_share"] = t_interval(
                    [_nan(r.get("standing_moved_share")) for r in gr], (0.0, 1.0))
        for a, b in diffs:
            ds["diffs"][f"{a} - {b}"] = _diff(ds["groups"][a]["runs"], ds["groups"][b]["runs"])
        out["datasets"][ds_name] = ds
    return out


def _nan(x) -> float:
    return float("nan") if x is None else float(x)


def _diff(ra: list[dict], rb: list[dict]) -> dict:
    """A - B per metric: seed by seed over common seeds, or against B's (A's) single run."""
    if len(rb) == 1 or len(ra) == 1:
        pairs = [(x, y) for x in ra for y in rb]
    else:
        by_seed = {r["seed"]: r for r in rb}
        pairs = [(x, by_seed[x["seed"]]) for x in ra if x["seed"] in by_seed]
    if not pairs:
        return {"note": "no common seeds"} | {m: t_interval([]) for m in SEED_METRICS}
    return {"pairs": len(pairs), **{
        m: t_interval([_nan(x[m]) - _nan(y[m]) for x, y in pairs],
                      metric_bounds(m, difference=True)) for m in SEED_METRICS}}


def _cell(iv: dict, metric: str, *, signed: bool = False) -> str:
    scale = 1.0 if metric == "minSFDE" else 100.0
    digits = 2 if metric == "minSFDE" else 1
    if not iv.get("n"):
        return "-"
    fmt = f"{{:{'+' if signed else ''}.{digits}f}}"
    m = fmt.format(iv["mean"] * scale)
    if iv["n"] < 2:
        return m
    return f"{m} [{fmt.format(iv['low'] * scale)}, {fmt.format(iv['high'] * scale)}]"


def seed_markdown(table: dict) -> str:
    """The seed table as Markdown: one table per data set (minSFDE in m, rates in %, mean
    [95 % t interval over the runs]), then the seed-by-seed differences."""
    lines: list[str] = []
    metrics = table["metrics"]
    for ds_name, ds in table["datasets"].items():
        if "skipped" in ds:
            lines += [f"**{ds_name}**: skipped ({ds['skipped']})", ""]
            continue
        lines += [f"**{ds_name}** ({ds['cases']} cases, K = {table['k']}; mean [95 % t interval "
                  "over training runs, cut to the range a figure can take]; minSFDE in m, "
                  "rates in %)", ""]
        standing = any("standing_moved_share" in g for g in ds["groups"].values())
        head = ["model", "runs", *(f"{m}{' [%]' if m != 'minSFDE' else ' [m]'}" for m in metrics)]
        if standing:
            head.append("standing moved > 1 m [%]")
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for name, g in ds["groups"].items():
            cells = [name, str(len(g["runs"])), *(_cell(g[m], m) for m in metrics)]
            if standing:
                cells.append(_cell(g.get("standing_moved_share", {}), "SMR"))
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
        if ds["diffs"]:
            lines += ["| difference | pairs | " + " | ".join(metrics) + " |",
                      "|" + "---|" * (len(metrics) + 2)]
            for key, d in ds["diffs"].items():
                lines.append(f"| {key} | {d.get('pairs', 0)} | " + " | ".join(
                    _cell(d[m], m, signed=True) for m in metrics) + " |")
            lines.append("")
    return "\n".join(lines).rstrip() + "\n"
