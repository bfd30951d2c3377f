"""Strict JSON output shared by the commands (``--json`` and the files they write).

Not in the package's ``__init__``: its submodule ``list`` (the ``list`` command) would
shadow the builtin there once imported."""

from __future__ import annotations


def finite_or_none(o):
    """``o`` with every non-finite float (NaN, inf; Python or numpy) of its dicts, lists and
    tuples replaced by None, for strict JSON (``json.dumps(..., allow_nan=False)``)."""
    if isinstance(o, dict):
        return {k: finite_or_none(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [finite_or_none(v) for v in o]
    import math

    import numpy as np

    if isinstance(o, (float, np.floating)):
        return float(o) if math.isfinite(o) else None
    return o
