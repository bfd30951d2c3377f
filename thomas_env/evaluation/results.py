"""Evaluation results: per-predictor summaries, per-case values, and their serialisations.

Units: distances (minADE, minFDE, minSADE, minSFDE) in metres; rates (MR, SMR, SCR, cSMR,
EgoCollisionRate) as **fractions** in every machine-readable output (JSON, CSV, ``cases.jsonl``).
Only the human-facing tables (rich and Markdown, :mod:`thomas_env.evaluation.report`) show rates
in percent, and say so in their headers.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from thomas_env.metrics import MetricValue, metric_names

# from the metric registry (thomas_env.metrics.MetricSpec), the built-ins at import:
#: Marginal metrics of the paper's Table 1 (best mode per agent).
MARGINAL = metric_names(kind="marginal", table=True)
#: Joint (scene-level) metrics of the paper's Table 1 (best mode per scene).
JOINT = metric_names(kind="joint", table=True)
#: Metrics whose values are rates (fractions in [0, 1]).
RATES = frozenset(metric_names(rate=True))
#: Keys every JSON result entry carries (the CLI contract).
TABLE_METRICS = MARGINAL + JOINT


def _num(x: float) -> float | None:
    """JSON-safe float: NaN/inf become None."""
    x = float(x)
    return x if math.isfinite(x) else None


def scenario_of(case_id: str) -> str:
    """``"DR_USA_Roundabout_FT/12"`` -> ``"DR_USA_Roundabout_FT"`` (the whole id without ``/``)."""
    return str(case_id).split("/", 1)[0]


@dataclass(frozen=True, eq=False)
class PredictorResult:
    """One predictor scored on B cases.

    Attributes:
        predictor: the predictor's name (registered id).
        case_ids: (B,) ``scenario/case_id`` of each case, in input order.
        values: metric name -> (B,) float64 per-case values (metres or fractions; 0 where
            invalid).
        valid: metric name -> (B,) bool, cases the metric applies to.
        notes: metric name -> protocol remark (kernel, SCR denominator).
        ms_per_case: (B,) inference time [ms] per scene: the wall time of the
            ``predict_batch`` call that produced it divided by the batch's size.
        num_modes: scene modes L returned by the predictor (largest seen).
        num_agents: (B,) agents per case.
        num_targets: (B,) scored agents per case.
        num_unforecast: (B,) of those, the agents the predictor did not forecast
            (``agent_valid`` False): left out of the distance means, counted as misses; None
            where unknown (cases read back from a run folder written before it was recorded).
        predictions: the B predictions (:class:`~thomas_env.datatypes.JointPrediction`, in
            ``case_ids`` order) with ``RunOptions(keep_predictions=True)``, else None. Not
            part of any serialisation.
    """

    predictor: str
    case_ids: tuple[str, ...]
    values: dict[str, np.ndarray]
    valid: dict[str, np.ndarray]
    notes: dict[str, str]
    ms_per_case: np.ndarray
    num_modes: int
    num_agents: np.ndarray
    num_targets: np.ndarray
    predictions: tuple | None = None
    num_unforecast: np.ndarray | None = None

    @property
    def num_cases(self) -> int:
        """Cases scored by at least one metric."""
        if not self.valid:
            return 0
        union = np.zeros(len(self.case_ids), dtype=bool)
        for v in self.valid.values():
            union |= v
        return int(union.sum())

    @property
    def ms_per_scene(self) -> float:
        """Mean inference time per scene [ms]."""
        return float(np.mean(self.ms_per_case)) if len(self.ms_per_case) else float("nan")

    def mean(self, name: str, cases: np.ndarray | None = None) -> float:
        """Average of metric ``name`` over its valid cases (NaN if none or not computed);
        ``cases`` (B,) bool restricts it to those cases."""
        if name not in self.values:
            return float("nan")
        ok = self.valid[name] if cases is None else self.valid[name] & cases
        return float(self.values[name][ok].mean()) if ok.any() else float("nan")

    def summary(self) -> dict[str, float]:
        """metric name -> mean over valid cases, as :func:`thomas_env.metrics.aggregate`."""
        return {name: self.mean(name) for name in self.values}

    def by_scenario(self) -> dict[str, dict[str, float]]:
        """Scenario (the part of the case id before ``/``: an INTERACTION location, a generated
        scenario id) -> ``{"cases": n, metric: mean over that scenario's valid cases}``, in
        first-seen order."""
        groups = np.array([scenario_of(c) for c in self.case_ids], dtype=object)
        out: dict[str, dict[str, float]] = {}
        for g in dict.fromkeys(groups.tolist()):
            sel = groups == g
            out[str(g)] = {"cases": int(sel.sum()),
                           **{name: self.mean(name, sel) for name in self.values}}
        return out


@dataclass(frozen=True, eq=False)
class EvaluationResult:
    """Several predictors scored on the same cases.

    Attributes:
        results: one :class:`PredictorResult` per predictor, in the order given.
        settings: protocol and run settings (``k``, ``collision``, ``miss``, ``miss_speed``,
            ``future_steps``, ``history_steps``, ``scenes``, and whatever the caller adds,
            e.g. ``data`` and ``split``).
    """

    results: tuple[PredictorResult, ...]
    settings: dict = field(default_factory=dict)

    @property
    def kernel(self) -> str:
        """Collision kernel used by SCR, cSMR and EgoCollisionRate."""
        return str(self.settings.get("collision", ""))

    def __getitem__(self, predictor: str) -> PredictorResult:
        for r in self.results:
            if r.predictor == predictor:
                return r
        raise KeyError(predictor)

    def rows(self) -> list[dict]:
        """One summary dict per predictor: the JSON ``results`` entries (fractions)."""
        out = []
        for r in self.results:
            row: dict = {"predictor": r.predictor, "cases": r.num_cases}
            for name in TABLE_METRICS:
                row[name] = _num(r.mean(name))
            for name in r.values:
                if name not in row:
                    row[name] = _num(r.mean(name))
            row.update(
                {
                    "kernel": self.kernel,
                    "k": self.settings.get("k"),
                    "num_modes": r.num_modes,
                    "ms_per_scene": _num(r.ms_per_scene),
                    "notes": dict(r.notes),
                }
            )
            out.append(row)
        return out

    def scenario_rows(self) -> list[dict]:
        """One dict per (predictor, scenario), the ``by_scenario`` entries of
        ``thomas-env evaluate --by-scenario --json`` (fractions)."""
        out = []
        for r in self.results:
            for g, vals in r.by_scenario().items():
                row: dict = {"predictor": r.predictor, "scenario": g, "cases": vals["cases"]}
                row.update({k: _num(v) for k, v in vals.items() if k != "cases"})
                out.append(row)
        return out

    def to_dict(self) -> dict:
        """The JSON object of ``thomas-env evaluate --json``."""
        return {
            "results": self.rows(),
            "kernel": self.kernel,
            "settings": dict(self.settings),
            "units": {"distances": "m", "rates": "fraction", "ms_per_scene": "ms"},
        }

    def to_json(self, indent: int | None = 2) -> str:
        return json.dumps(self.to_dict(), indent=indent, allow_nan=False)

    def case_records(self) -> Iterator[dict]:
        """One dict per (predictor, case): per-case values (None where a metric is invalid)."""
        for r in self.results:
            for i, cid in enumerate(r.case_ids):
                rec: dict = {
                    "predictor": r.predictor,
                    "case": cid,
                    "agents": int(r.num_agents[i]),
                    "targets": int(r.num_targets[i]),
                    "ms": _num(r.ms_per_case[i]),
                }
                if r.num_unforecast is not None:
                    rec["unforecast"] = int(r.num_unforecast[i])
                for name, vals in r.values.items():
                    rec[name] = _num(vals[i]) if r.valid[name][i] else None
                yield rec

    def to_jsonl(self) -> str:
        """``cases.jsonl`` content: one JSON object per line per (predictor, case)."""
        return "".join(json.dumps(rec, allow_nan=False) + "\n" for rec in self.case_records())


@dataclass(frozen=True, eq=False)
class ChunkScores:
    """Scores of one predictor on one batch of scenes (picklable, for worker processes)."""

    values: dict[str, MetricValue]
    ms: np.ndarray  # (n,) [ms] per scene
    num_modes: int
    num_agents: np.ndarray  # (n,)
    num_targets: np.ndarray  # (n,)
    predictions: tuple | None = None  # (n,) JointPrediction, with keep_predictions
    num_unforecast: np.ndarray | None = None  # (n,) scored agents without a forecast
