"""Pure metric functions over batched arrays with validity masks, and a name -> metric registry.

Typical use::

    from thomas_env.metrics import MetricConfig, aggregate, build_inputs, compute_metrics

    inputs = build_inputs(scenes, predictions, k=6)
    results = compute_metrics(inputs, MetricConfig(collision="circles"))
    table = aggregate(results)  # {"minADE": ..., ..., "cases": B}

Definitions and protocol choices: :mod:`thomas_env.metrics.core`,
:mod:`thomas_env.metrics.inputs`, :mod:`thomas_env.metrics.miss`.
"""

from thomas_env.metrics import miss
from thomas_env.metrics.core import (
    BUILTIN_METRICS,
    METRICS,
    MetricSpec,
    agent_misses,
    aggregate,
    compute_metrics,
    concat_values,
    metric_names,
    register_metric,
)
from thomas_env.metrics.inputs import MetricConfig, MetricInputs, MetricValue, build_inputs

__all__ = [
    "BUILTIN_METRICS",
    "METRICS",
    "MetricConfig",
    "MetricInputs",
    "MetricSpec",
    "MetricValue",
    "agent_misses",
    "aggregate",
    "build_inputs",
    "compute_metrics",
    "concat_values",
    "metric_names",
    "miss",
    "register_metric",
]
