"""``thomas-env bench train``: THOMAS training speed and memory, from memory and from a cache.

Throughput (same run, same scenes, same process, one after the other): ``N`` scenes of the
bundled train split (512; 48 with ``--quick``) are trained on for one epoch with the shipped
trainer's schedule (batch 16, one torch thread unless ``THOMAS_BENCH_THREADS`` says
otherwise), in four ways:

* ``memory``: the scenes held in memory, samples built in the training process;
* ``memory_workers``: the same with ``W`` DataLoader worker processes building the samples;
* ``cache``: read from a feature cache (:mod:`predictors.common.cache`) of the whole split built
  here in a temporary folder, its first N scenes; samples finished in the training process;
* ``cache_workers``: the cache with ``W`` workers.

``W`` is ``max(1, cores - 1)`` at most 4. Each way reports ``scenes_per_s`` (scenes of the
epoch over its wall time) and ``data_share``: the fraction of the epoch's time the training
loop spent waiting for its next batch (building samples itself, or waiting for a worker).
All four train the same model on the same samples (they are bit-identical), so their losses
agree; ``losses_equal`` says whether they do.

Memory (each in a fresh process, peak resident memory ``VmHWM``, ``S`` optimisation steps of
one epoch: 40, 8 with ``--quick``): training from the feature cache of the whole bundled train
split (6,000 scenes), from those scenes held in memory, and, with ``--data ROOT`` (a data root,
file, or an existing feature cache), from the cache of that larger split; ``memory_ratio`` is
the larger split's peak over the bundled one's. The child processes train with no DataLoader
workers, so that the peak is that of one process holding everything.

Keys (``--json``): ``device``, ``precision``, ``threads``, ``scenes``, ``workers``,
``batch_size``, ``ways`` (name -> ``{scenes_per_s, seconds, data_seconds, data_share, loss}``),
``losses_equal``, ``speed_ratio`` (each other way's scenes/s over ``memory``'s), ``memory``
(name -> ``{scenes, steps, peak_mib}``), ``memory_ratio``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from thomas_env.errors import ConfigError

#: steps of the memory runs
MEMORY_STEPS = 40


def _threads() -> int:
    return int(os.environ.get("THOMAS_BENCH_THREADS", "1"))


def _workers() -> int:
    return max(1, min(4, (os.cpu_count() or 2) - 1))


def _epoch(scenes, *, device: str, precision: str, workers: int) -> dict:
    from predictors.thomas.train import train

    t0 = time.perf_counter()
    summary = train(scenes, epochs=1, out=None, val_scenes=[], threads=_threads(),
                    progress=False, device=device, precision=precision, workers=workers,
                    log=lambda s: None)
    wall = time.perf_counter() - t0
    h = summary["history"][-1]
    n = len(scenes)
    return {"scenes_per_s": n / h["train_seconds"], "seconds": h["train_seconds"],
            "wall_seconds": wall, "data_seconds": h.get("data_seconds"),
            "data_share": (h.get("data_seconds") or 0.0) / h["train_seconds"],
            "loss": h["loss"]}


def memory_child(source: str, steps: int, device: str, precision: str) -> dict:
    """Train THOMAS for ``steps`` steps of one epoch from ``source`` (``cache:PATH`` or
    ``scenes:N``: the first N bundled train scenes in memory); returns the peak memory [MiB].
    Run in a fresh process (:func:`run` starts one per measurement)."""
    from predictors.common.cache import FeatureCache
    from predictors.common.training import training_runtime
    from predictors.thomas.train import train
    from thomas_env.testing.memory import peak_rss_mib

    kind, _, arg = source.partition(":")
    if kind == "cache":
        scenes = FeatureCache(arg)
    else:
        from thomas_env.data import load_scenes

        scenes = list(load_scenes(None, split="train", max_cases=int(arg)))
    with training_runtime(max_steps=steps):
        train(scenes, epochs=1, out=None, val_scenes=[], threads=_threads(), progress=False,
              device=device, precision=precision, workers=0, log=lambda s: None)
    return {"scenes": len(scenes), "steps": steps, "peak_mib": peak_rss_mib()}


def measure_memory(source: str, steps: int, device: str, precision: str) -> dict:
    """:func:`memory_child` of ``source`` in a fresh Python process (so that its peak memory is
    its own); returns the child's dict."""
    cmd = [sys.executable, "-c",
           "import json, sys; from predictors.common.bench_train import memory_child; "
           "print(json.dumps(memory_child(sys.argv[1], int(sys.argv[2]), sys.argv[3], "
           "sys.argv[4])))", source, str(steps), device, precision]
    r = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if r.returncode != 0:
        raise RuntimeError(f"memory run {source} failed: {r.stderr.strip()[-400:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def _cache_of(data: str, tmp: Path, device_free_workers: int) -> str:
    """``data`` itself when it is a feature cache, else its train split preprocessed into
    ``tmp``."""
    from predictors.common.cache import MANIFEST, build_cache
    from predictors.thomas.train import feature_config

    if (Path(data) / MANIFEST).is_file():
        return str(data)
    out = tmp / "big-cache"
    build_cache(data, out, feature_config(), split="train", workers=device_free_workers,
                predictor="thomas-v0", progress=True)
    return str(out)


def run(quick: bool = False, device: str = "cpu", precision: str = "32",
        data: str | None = None) -> dict:
    """Measure (see the module docstring); returns the figures."""
    from predictors.common.cache import FeatureCache, build_cache
    from predictors.common.device import check_precision, resolve_device
    from predictors.thomas.train import feature_config
    from thomas_env.data import load_scenes

    if data is not None and not Path(data).exists():
        raise ConfigError(f"--data {data}: no such file or folder")  # before minutes of work
    dev = resolve_device(device)
    precision = check_precision(precision, dev)
    n = 48 if quick else 512
    steps = 8 if quick else MEMORY_STEPS
    workers = _workers()
    out: dict = {"device": str(dev), "precision": precision, "threads": _threads(),
                 "scenes": n, "workers": workers, "batch_size": 16, "quick": bool(quick)}
    with tempfile.TemporaryDirectory(prefix="thomas-bench-train-") as tmpdir:
        tmp = Path(tmpdir)
        scenes = list(load_scenes(None, split="train", max_cases=n))
        # one cache of the whole bundled train split: its first n scenes (load order, as
        # ``scenes``) for the epochs, all of it for the memory runs
        full = tmp / "full-cache"
        print("bench train: caching the bundled train split", file=sys.stderr, flush=True)
        build_cache(None, full, feature_config(), split="train", workers=workers,
                    predictor="thomas-v0", progress=False)
        cache = FeatureCache(full, limit=n)
        ways = {
            "memory": (scenes, 0),
            "memory_workers": (scenes, workers),
            "cache": (cache, 0),
            "cache_workers": (cache, workers),
        }
        out["ways"] = {}
        for name, (src, w) in ways.items():
            print(f"bench train: one epoch of {n} scenes, {name}", file=sys.stderr, flush=True)
            out["ways"][name] = _epoch(src, device=str(dev), precision=precision, workers=w)
        losses = [w["loss"] for w in out["ways"].values()]
        out["losses_equal"] = all(x == losses[0] for x in losses)
        base = out["ways"]["memory"]["scenes_per_s"]
        out["speed_ratio"] = {name: w["scenes_per_s"] / base
                              for name, w in out["ways"].items() if name != "memory"}
        sources = {"cache_bundled": f"cache:{full}", "scenes_bundled": "scenes:6000"}
        if quick:
            sources["scenes_bundled"] = "scenes:600"
        if data is not None:
            sources["cache_data"] = f"cache:{_cache_of(data, tmp, workers)}"
        out["memory"] = {}
        for name, src in sources.items():
            print(f"bench train: peak memory of {steps} steps, {name}", file=sys.stderr,
                  flush=True)
            out["memory"][name] = measure_memory(src, steps, str(dev), precision)
        if data is not None:
            out["memory"]["cache_data"]["data"] = str(data)
            out["memory_ratio"] = (out["memory"]["cache_data"]["peak_mib"]
                                   / out["memory"]["cache_bundled"]["peak_mib"])
        else:
            out["memory_ratio"] = None
    return out


def format_result(result: dict) -> str:
    """Human-readable table of :func:`run`'s result."""
    lines = [f"THOMAS training, one epoch of {result['scenes']} scenes, batch "
             f"{result['batch_size']}, {result['device']} ({result['precision']}), "
             f"{result['threads']} torch thread(s), {result['workers']} DataLoader worker(s)",
             "",
             f"{'way':<16}{'scenes/s':>10}{'epoch [s]':>11}{'waiting for data':>18}{'loss':>10}"]
    for name, w in result["ways"].items():
        lines.append(f"{name:<16}{w['scenes_per_s']:>10.1f}{w['seconds']:>11.1f}"
                     f"{100 * w['data_share']:>17.1f}%{w['loss']:>10.3f}")
    lines += [f"cache with workers / memory: {result['speed_ratio']['cache_workers']:.2f}x; "
              f"losses equal: "
              f"{result['losses_equal']}", "",
              f"{'peak memory':<16}{'scenes':>10}{'steps':>8}{'peak [MiB]':>12}"]
    for name, m in result["memory"].items():
        lines.append(f"{name:<16}{m['scenes']:>10}{m['steps']:>8}{m['peak_mib']:>12.0f}")
    if result.get("memory_ratio") is not None:
        lines.append(f"larger split / bundled split (both from caches): "
                     f"{result['memory_ratio']:.3f}x")
    return "\n".join(lines)
