"""``thomas-env bench thomas``: inference time of THOMAS per scene, hierarchical vs dense decoder.

Both decoders run in the same process on the same scenes (a synthetic 5-lane road with 32 and
128 agents, all present; :func:`thomas_env.testing.synthetic_scene`) with the same weights
(the shipped checkpoint when present, else a seeded random initialisation: speed does not
depend on the weight values). A timing is the full ``predict(snapshot)`` call: features,
encoder, decoder, MR-optimal sampling, trajectories, recombination, back to the original frame.
Reported: the median over repetitions, after one warm-up call. torch runs on one CPU thread by
default (``THOMAS_BENCH_THREADS`` overrides it): on a shared machine two OpenMP threads stall
whenever another process takes a core, which makes timings swing by an order of magnitude.

Keys of the result (``--json``): ``points_evaluated`` (grid points scored per agent by the
hierarchical decoder, 1,856 with the paper's settings), ``dense_points`` (147,456), ``ms_32``,
``ms_128`` (hierarchical), ``dense_ms_32``, ``dense_ms_128``, the ratios ``ratio_128_32``,
``dense_ratio_32`` and ``dense_ratio_128`` (dense / hierarchical), ``per_agent_ms`` and
``scene_ms`` (the line ``t(n) = scene_ms + n per_agent_ms`` through the two hierarchical
timings: the shared per-scene work and the decoder's per-agent work), ``threads``, ``device``,
``weights``, ``repeats``. ``--quick`` times one repetition and skips the dense 128-agent run
(``dense_ms_128`` is then null).
"""

from __future__ import annotations

import os
import statistics
import time

import numpy as np
import torch

from thomas_env.datatypes import Snapshot
from thomas_env.testing.synthetic import synthetic_scene

SIZES = (32, 128)


def _model():
    from predictors.thomas.predictor import DEFAULT_CHECKPOINT, load_model
    from predictors.thomas.train import build_model

    if DEFAULT_CHECKPOINT.is_file():
        model, _ = load_model()
        return model, "shipped checkpoint"
    return build_model(seed=0).eval(), "random initialisation (no shipped checkpoint)"


def _time(pred, snap: Snapshot, repeats: int) -> float:
    pred.predict(snap)  # warm-up
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        pred.predict(snap)
        ts.append(time.perf_counter() - t0)
    return 1000.0 * statistics.median(ts)


def run(quick: bool = False, device: str = "cpu", precision: str = "32") -> dict:
    """Time both decoders (see the module docstring) on ``device`` (``"cpu"``, ``"cuda"``,
    ``"cuda:N"``, ``"auto"``) with ``precision`` (``"32"`` or ``"bf16-mixed"``); returns the
    figures."""
    from predictors.common.device import check_precision, describe, resolve_device
    from predictors.thomas.predictor import ThomasPredictor

    dev = resolve_device(device)
    precision = check_precision(precision, dev)

    threads = int(os.environ.get("THOMAS_BENCH_THREADS", "1"))
    old_threads = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        model, weights = _model()
        hier = ThomasPredictor(model=model, device=dev, precision=precision)
        dense = ThomasPredictor(model=hier.model, dense=True, device=dev, precision=precision)
        snaps = {n: Snapshot.from_scene(synthetic_scene(num_agents=n, seed=0, num_lanes=5,
                                                        late_entry=False)) for n in SIZES}
        rep = 1 if quick else 7
        drep = 1 if quick else 2
        out: dict = {
            "points_evaluated": model.cfg.decoder.points_evaluated(),
            "dense_points": model.cfg.decoder.dense_points,
        }
        for n in SIZES:
            out[f"ms_{n}"] = _time(hier, snaps[n], rep)
        for n in SIZES:
            if quick and n != SIZES[0]:
                out[f"dense_ms_{n}"] = None
                continue
            out[f"dense_ms_{n}"] = _time(dense, snaps[n], drep)
    finally:
        torch.set_num_threads(old_threads)

    def ratio(a, b):
        return None if a is None or b is None or b <= 0 else float(a / b)

    out["ratio_128_32"] = ratio(out["ms_128"], out["ms_32"])
    # t(n) = scene_ms + n * per_agent_ms through the two hierarchical timings: the ratio target
    # (128 / 32 <= 3.2) holds exactly when scene_ms >= 11.6 per_agent_ms
    lo, hi = SIZES
    per_agent = (out[f"ms_{hi}"] - out[f"ms_{lo}"]) / (hi - lo)
    out["per_agent_ms"] = per_agent
    out["scene_ms"] = out[f"ms_{lo}"] - lo * per_agent
    out["dense_ratio_32"] = ratio(out["dense_ms_32"], out["ms_32"])
    out["dense_ratio_128"] = ratio(out["dense_ms_128"], out["ms_128"])
    out.update({
        "refine": list(model.cfg.decoder.refine),
        "threads": threads,
        "device": str(dev),
        "device_name": describe(dev),
        "precision": precision,
        "weights": weights,
        "repeats": rep,
        "dense_repeats": drep,
        "quick": bool(quick),
        "targets": {"points_evaluated": 1856, "dense_ratio_min": 20.0, "ratio_128_32_max": 3.2},
    })
    return {k: (float(np.round(v, 3)) if isinstance(v, float) else v) for k, v in out.items()}


def format_result(result: dict) -> str:
    """Human-readable table of :func:`run`'s result."""

    def ms(v):
        return "-" if v is None else f"{v:9.1f}"

    def rt(v):
        return "-" if v is None else f"{v:.2f}x"

    lines = [
        f"THOMAS inference per scene ({result.get('device_name', 'cpu')}, precision "
        f"{result.get('precision', '32')}, {result['threads']} CPU threads, {result['weights']})",
        f"grid points per agent: hierarchical {result['points_evaluated']} "
        f"(refine {tuple(result['refine'])}), dense {result['dense_points']}",
        "",
        f"{'decoder':<14}{'32 agents [ms]':>16}{'128 agents [ms]':>17}{'128/32':>9}",
        f"{'hierarchical':<14}{ms(result['ms_32']):>16}{ms(result['ms_128']):>17}"
        f"{rt(result['ratio_128_32']):>9}",
        f"{'dense':<14}{ms(result['dense_ms_32']):>16}{ms(result['dense_ms_128']):>17}"
        f"{rt(None if result['dense_ms_128'] is None else result['dense_ms_128'] / result['dense_ms_32']):>9}",
        f"{'dense/hier':<14}{rt(result['dense_ratio_32']):>16}{rt(result['dense_ratio_128']):>17}",
        "",
        f"linear fit t(n) = {result['scene_ms']:.1f} ms + n x {result['per_agent_ms']:.2f} ms "
        "(128/32 <= 3.2 needs the per-scene part >= 11.6 x the per-agent part)",
        "targets: points 1856, dense >= 20x slower, 128/32 <= 3.2",
    ]
    return "\n".join(lines)
