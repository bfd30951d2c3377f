"""Evaluation runner, results and report tables.

::

    from thomas_env.evaluation import EvaluationConfig, RunOptions, evaluate, write_result
    from thomas_env.metrics import MetricConfig

    result = evaluate(["constant-velocity-v0", "kinematic-ctra-v0"], scenes,
                      EvaluationConfig(metric=MetricConfig(k=6)), RunOptions(progress=False))
    print(result.to_json())           # fractions; see thomas_env.evaluation.results
    write_result(result, "out/")     # results.md / .csv / .json and cases.jsonl

Modules: :mod:`~thomas_env.evaluation.runner` (:func:`evaluate`, its :class:`EvaluationConfig`
and :class:`RunOptions`), :mod:`~thomas_env.evaluation.results` (what it returns),
:mod:`~thomas_env.evaluation.report` (tables and the writers of report folders),
:mod:`~thomas_env.evaluation.paper` (the THOMAS paper's table rows and published numbers),
:mod:`~thomas_env.evaluation.tables` (those tables laid out),
:mod:`~thomas_env.evaluation.benchmark` (:func:`run_benchmark`: the tables rerun),
:mod:`~thomas_env.evaluation.seeds` (several training runs per model: means with t intervals).
"""

from thomas_env.evaluation.benchmark import BenchmarkConfig, run_benchmark
from thomas_env.evaluation.diagnostics import ShuffledModes
from thomas_env.evaluation.report import (
    rich_table,
    scenario_table,
    to_csv,
    to_markdown,
    write_report,
    write_result,
)
from thomas_env.evaluation.results import (
    JOINT,
    MARGINAL,
    RATES,
    TABLE_METRICS,
    EvaluationResult,
    PredictorResult,
)
from thomas_env.evaluation.runner import (
    BACKENDS,
    EvaluationConfig,
    RunOptions,
    evaluate,
    predict_scenes,
    score_chunk,
)

__all__ = [
    "BACKENDS",
    "JOINT",
    "MARGINAL",
    "RATES",
    "TABLE_METRICS",
    "BenchmarkConfig",
    "EvaluationConfig",
    "EvaluationResult",
    "PredictorResult",
    "RunOptions",
    "ShuffledModes",
    "evaluate",
    "predict_scenes",
    "rich_table",
    "run_benchmark",
    "scenario_table",
    "score_chunk",
    "to_csv",
    "to_markdown",
    "write_report",
    "write_result",
]
