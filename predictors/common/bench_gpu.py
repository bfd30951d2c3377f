"""``thomas-env bench gpu``: the GPU figures in one run (under 8 minutes on one GPU).

Prints, on ``--device`` (default ``auto``: the first CUDA GPU; on a machine without one the
run goes on with the CPU and says so in ``gpu``):

* THOMAS inference per scene at 32 and 128 agents, hierarchical decoder and the dense one
  beside it (:mod:`predictors.thomas.bench` on that device: full ``predict`` calls, median of
  7 after a warm-up; the paper reports 20 ms and 31 ms for 32 and 128 agents on its GPU);
* THOMAS training scenes/s on that device with ``precision`` 32 and ``bf16-mixed`` (one epoch
  of 512 bundled train scenes from a feature cache, 2 DataLoader workers on CUDA) beside the
  CPU figure (64 scenes, one torch thread), measured in the same run.

Keys (``--json``): ``device``, ``gpu`` (the GPU's name, or null), ``inference`` (the result of
``bench thomas``), ``training`` (name -> ``{device, precision, scenes, scenes_per_s,
data_share}``), ``speedup_fp32`` and ``speedup_bf16`` (device scenes/s over the CPU's),
``seconds``. ``--quick``: one repetition and 48-scene epochs (a smoke run).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path


def _training(cache, n: int, device: str, precision: str, workers: int) -> dict:
    from predictors.common.bench_train import _epoch

    r = _epoch(cache, device=device, precision=precision, workers=workers)
    return {"device": device, "precision": precision, "scenes": n,
            "scenes_per_s": r["scenes_per_s"], "data_share": r["data_share"],
            "loss": r["loss"]}


def run(quick: bool = False, device: str = "auto", precision: str = "32") -> dict:
    """Measure (see the module docstring); ``precision`` is that of the inference timings
    (training is measured with both)."""
    import torch

    from predictors.common.cache import FeatureCache, build_cache
    from predictors.common.device import check_precision, resolve_device
    from predictors.thomas import bench as thomas_bench
    from predictors.thomas.train import feature_config

    t0 = time.perf_counter()
    dev = resolve_device(device)
    precision = check_precision(precision, dev)
    gpu = torch.cuda.get_device_name(dev) if dev.type == "cuda" else None
    if gpu is None:
        print("bench gpu: no CUDA device used; the figures are the CPU's", file=sys.stderr,
              flush=True)
    out: dict = {"device": str(dev), "gpu": gpu, "quick": bool(quick)}
    print("bench gpu: THOMAS inference", file=sys.stderr, flush=True)
    out["inference"] = thomas_bench.run(quick=quick, device=str(dev), precision=precision)
    n_dev = 48 if quick else 512
    n_cpu = 16 if quick else 64
    with tempfile.TemporaryDirectory(prefix="thomas-bench-gpu-") as tmpdir:
        path = Path(tmpdir) / "cache"
        build_cache(None, path, feature_config(), split="train", max_scenes=n_dev,
                    predictor="thomas-v0", progress=False)
        cache = FeatureCache(path)
        small = FeatureCache(path, limit=n_cpu)
        workers = 2 if dev.type == "cuda" else 0
        runs = {"cpu_32": (small, n_cpu, "cpu", "32", 0)}
        if dev.type == "cuda":
            runs["device_32"] = (cache, n_dev, str(dev), "32", workers)
            bf16 = torch.cuda.is_bf16_supported()
            if bf16:
                runs["device_bf16"] = (cache, n_dev, str(dev), "bf16-mixed", workers)
        out["training"] = {}
        for name, (src, n, d, p, w) in runs.items():
            print(f"bench gpu: training, {name} ({n} scenes)", file=sys.stderr, flush=True)
            out["training"][name] = _training(src, n, d, p, w)
    cpu = out["training"]["cpu_32"]["scenes_per_s"]
    for key, name in (("speedup_fp32", "device_32"), ("speedup_bf16", "device_bf16")):
        r = out["training"].get(name)
        out[key] = None if r is None else r["scenes_per_s"] / cpu
    out["seconds"] = time.perf_counter() - t0
    return out


def format_result(result: dict) -> str:
    """Human-readable summary of :func:`run`'s result."""
    inf = result["inference"]

    def ms(v):
        return "-" if v is None else f"{v:.1f} ms"

    lines = [f"GPU figures on {result['device']}"
             f" ({result['gpu'] or 'no GPU: CPU figures'}), {result['seconds']:.0f} s",
             "",
             "THOMAS inference per scene (paper, its GPU: 20 ms at 32 agents, 31 ms at 128)",
             f"  hierarchical: 32 agents {ms(inf['ms_32'])}, 128 agents {ms(inf['ms_128'])}",
             f"  dense:        32 agents {ms(inf['dense_ms_32'])}, 128 agents "
             f"{ms(inf['dense_ms_128'])}",
             "",
             "THOMAS training"]
    for name, t in result["training"].items():
        lines.append(f"  {name:<12} {t['device']:<8} {t['precision']:<11} "
                     f"{t['scenes_per_s']:8.1f} scenes/s  (waiting for data "
                     f"{100 * t['data_share']:.1f}%)")
    for key in ("speedup_fp32", "speedup_bf16"):
        if result.get(key) is not None:
            lines.append(f"  {key}: {result[key]:.1f}x the CPU")
    return "\n".join(lines)
