"""Write generated scenes as INTERACTION files, and (re)generate the bundled default data.

Tracks go through :func:`thomas_env.data.interaction.write_case_file` and maps through
:func:`thomas_env.data.osm.write_osm`, so generated data is read back by the same readers as
real INTERACTION data. Output is byte-for-byte reproducible:

* the generator is a pure function of (scenario, cases, seed);
* it runs in worker processes whose numpy has its AVX-512 float64 kernels disabled
  (:data:`DISABLED_CPU_FEATURES`): those round ``sin``/``cos``/... differently in the last bit,
  and highway-env's stop-and-go traffic grows such bits into millimetres (measured: the bundled
  train files of roundabout-v0 and intersection-v0 came out different on about 3,300 lines on
  another machine, while val files matched);
* both writers format numbers canonically (:mod:`thomas_env.data._format`: no negative zero,
  headings wrapped with ``-3.142`` written as ``3.142``);
* ``.csv.gz`` files are compressed with a fixed level (9), no file name and mtime 0.
"""

from __future__ import annotations

import contextlib
import gzip
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from scenarios import (
    DEFAULT_DATA,
    DEFAULT_SCENARIOS,
    REALISTIC_DATA,
    SplitSpec,
    default_data_dir,
)
from scenarios.config import scenario_config
from thomas_env.errors import ConfigError

SPLITS = ("train", "val")
GZIP_LEVEL = 9


def deterministic_gzip(data: bytes) -> bytes:
    """gzip ``data`` reproducibly (level 9, mtime 0, no file name)."""
    return gzip.compress(data, compresslevel=GZIP_LEVEL, mtime=0)


def case_file_path(out: str | Path, scenario: str, split: str, compress: bool = False) -> Path:
    """``out/<split>/<scenario>_<split>.csv[.gz]``."""
    return Path(out) / split / f"{scenario}_{split}.csv{'.gz' if compress else ''}"


def map_path(out: str | Path, scenario: str) -> Path:
    """``out/maps/<scenario>.osm``."""
    return Path(out) / "maps" / f"{scenario}.osm"


def write_cases(scenes, path: str | Path, *, kind: str, compress: bool | None = None) -> int:
    """Write ``scenes`` as a case file (gzip when the name ends in ``.gz``); returns its bytes."""
    from thomas_env.data.interaction import write_case_file

    path = Path(path)
    compress = path.suffix == ".gz" if compress is None else compress
    path.parent.mkdir(parents=True, exist_ok=True)
    if not compress:
        write_case_file(scenes, path, kind=kind)
        return path.stat().st_size
    with tempfile.TemporaryDirectory() as tmp:
        plain = Path(tmp) / path.name.removesuffix(".gz")
        write_case_file(scenes, plain, kind=kind)
        data = deterministic_gzip(plain.read_bytes())
    path.write_bytes(data)
    return len(data)


def write_map(lanes, path: str | Path) -> int:
    """Write a lane graph as a lanelet2 ``.osm`` map; returns its bytes."""
    from thomas_env.data.osm import write_osm

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_osm(lanes, path)
    return path.stat().st_size


def _entry(path: Path, kind: str, nbytes: int, stats: dict | None = None) -> dict:
    d = {"path": str(path), "kind": kind, "bytes": int(nbytes)}
    if stats is not None:
        d.update(stats)
    return d


def _scene_stats(scenes) -> dict:
    return {"cases": len(scenes), "agents": int(sum(s.num_agents for s in scenes)),
            "rows": int(sum(int(s.trajectory.valid.sum()) for s in scenes))}


# --------------------------------------------------------------------------------------------
# generation in worker processes with a pinned numpy


#: numpy CPU features whose float64 kernels for ``sin``, ``cos``, ``tan``, ``arctan`` ... (Intel
#: SVML on AVX-512 machines) round differently in the last bit from the baseline/AVX2 ones.
#: highway-env's traffic amplifies such bits (vehicles creeping at a yield line), so the
#: generator's worker processes run with these kernels disabled: every x86-64 machine then
#: computes the same bits. (Names of numpy 2.x and of numpy 1.x; unknown names are ignored.)
DISABLED_CPU_FEATURES = (
    "X86_V4 AVX512_ICL AVX512_SPR AVX512F AVX512CD AVX512_KNL AVX512_KNM AVX512_SKX "
    "AVX512_CLX AVX512_CNL"
)


@dataclass(frozen=True)
class _Job:
    """One case file to generate (and its scenario's map)."""

    scenario: str
    cases: int
    seed: int
    split: str
    compress: bool
    label: str
    realistic: bool = False
    variant: int = 0
    signals: float = 0.0
    speed_wander: float = 0.0


def _build(job: _Job, queue=None) -> tuple[bytes, bytes, dict]:
    """Generate one case file and its map; returns (map bytes, case file bytes, stats).

    Runs in a worker process (see :func:`_run_jobs`); progress goes to ``queue`` as
    ``(label, done, total)``.
    """
    from scenarios.config import Realism
    from scenarios.highway import generate_scenes

    def progress(done: int, total: int) -> None:
        if queue is not None:
            queue.put((job.label, done, total))

    scenes, lanes = generate_scenes(scenario_config(job.scenario, job.variant), job.cases,
                                    job.seed, split=job.split, progress=progress,
                                    realism=Realism(signal_probability=job.signals,
                                                    speed_wander=job.speed_wander)
                                    if job.realistic else None)
    with tempfile.TemporaryDirectory() as tmp:
        mp = Path(tmp) / "map.osm"
        cp = Path(tmp) / f"cases.csv{'.gz' if job.compress else ''}"
        write_map(lanes, mp)
        write_cases(scenes, cp, kind=job.split, compress=job.compress)
        return mp.read_bytes(), cp.read_bytes(), _scene_stats(scenes)


#: OpenBLAS kernel set of the generator's workers on x86-64 machines with AVX2. numpy's
#: bundled OpenBLAS picks its ``dot`` kernels by CPU (Haswell, SkylakeX, Sapphire Rapids, Zen):
#: they sum in other orders, and highway-env's ``np.linalg.norm``/``dot`` calls then differ in
#: the last bit, which its traffic amplifies (measured: 372 of the first 57,794 lines of the
#: bundled roundabout train file differed on a Sapphire Rapids machine, 0 with this set).
#: Haswell's kernels run on every x86-64 CPU with AVX2 (2013 on); on others (no AVX2, ARM)
#: OpenBLAS chooses and the bundled data may differ in the last digit.
OPENBLAS_CORETYPE = "Haswell"


def pinned_environment() -> dict[str, str]:
    """The environment variables the generator's worker processes start with: numpy without
    :data:`DISABLED_CPU_FEATURES`, one OpenMP/OpenBLAS thread, and OpenBLAS's
    :data:`OPENBLAS_CORETYPE` kernels where the CPU has AVX2."""
    env = {"NPY_DISABLE_CPU_FEATURES": DISABLED_CPU_FEATURES, "OMP_NUM_THREADS": "1",
           "OPENBLAS_NUM_THREADS": "1"}
    if _has_avx2():
        env["OPENBLAS_CORETYPE"] = OPENBLAS_CORETYPE
    return env


def _has_avx2() -> bool:
    import platform

    if platform.machine().lower() not in ("x86_64", "amd64"):
        return False
    import numpy as np

    core = getattr(np, "_core", None) or np.core
    try:
        return bool(core._multiarray_umath.__cpu_features__.get("AVX2", False))
    except AttributeError:
        return False


@contextlib.contextmanager
def _pinned_pool(workers: int):
    """A pool of ``workers`` spawned processes started with :func:`pinned_environment`; this
    process's environment is restored when the pool closes."""
    import multiprocessing
    import os
    from concurrent.futures import ProcessPoolExecutor

    ctx = multiprocessing.get_context("spawn")
    pinned = pinned_environment()
    saved = {k: os.environ.get(k) for k in (*pinned, "OPENBLAS_CORETYPE")}
    os.environ.pop("OPENBLAS_CORETYPE", None)
    os.environ.update(pinned)
    try:
        with ctx.Manager() as manager, ProcessPoolExecutor(workers, mp_context=ctx) as pool:
            yield pool, manager
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _run_in_worker(fn, args: tuple):
    """``fn(*args)`` in one pinned worker process (see :func:`_pinned_pool`)."""
    with _pinned_pool(1) as (pool, _):
        return pool.submit(fn, *args).result()


def _run_jobs(jobs: list[_Job], workers: int | None,
              progress: Callable[[str, int, int], None] | None) -> list[tuple]:
    """Run ``jobs`` in ``workers`` pinned processes (:func:`_pinned_pool`); results in the
    order of ``jobs``."""
    import queue as queue_mod
    from concurrent.futures import FIRST_COMPLETED, wait

    from thomas_env.threads import available_cores

    if workers is not None and workers < 1:
        raise ConfigError(f"workers must be >= 1, got {workers}")
    n = max(1, min(len(jobs), workers or available_cores()))
    with _pinned_pool(n) as (pool, manager):
        q = manager.Queue()
        # the longest jobs first, so that the workers finish together
        order = sorted(range(len(jobs)), key=lambda i: -jobs[i].cases)
        futs = {pool.submit(_build, jobs[i], q): i for i in order}
        results: dict[int, tuple] = {}
        pending = set(futs)
        while pending:
            done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            while True:
                try:
                    label, k, total = q.get_nowait()
                except queue_mod.Empty:
                    break
                if progress is not None:
                    progress(label, k, total)
            for f in done:
                results[futs[f]] = f.result()
        return [results[i] for i in range(len(jobs))]


def _write(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)


def generate_files(
    scenario: str,
    cases: int,
    seed: int,
    out: str | Path,
    *,
    split: str = "train",
    compress: bool = False,
    progress: Callable[[int, int], None] | None = None,
    realistic: bool = False,
    variant: int = 0,
    signals: float = 0.0,
    speed_wander: float = 0.0,
) -> list[dict]:
    """Generate ``cases`` cases of ``scenario`` and write the map and the case file
    (``realistic``: with :class:`~scenarios.config.Realism`'s traffic, ``signals`` its
    ``signal_probability`` and ``speed_wander`` its ``speed_wander``; ``variant`` >= 1: on
    the scenario's randomised map ``variant``, :func:`~scenarios.config.map_variant`).

    Writes ``out/maps/<name>.osm`` and ``out/<split>/<name>_<split>.csv`` (``.csv.gz`` with
    ``compress``), ``name`` being the scenario id or ``<scenario>-map<variant>``. The
    simulation runs in a worker process with a pinned numpy (:data:`DISABLED_CPU_FEATURES`),
    so the bytes do not depend on the CPU's vector units.

    Returns:
        One dict per file written: ``path``, ``kind`` (``map`` or the split), ``bytes`` and,
        for case files, ``cases``, ``agents`` (summed over cases) and ``rows``.

    Raises:
        ConfigError: unknown scenario or split, negative case count or seed, a scenario
            without map variants or a variant below 0.
    """
    name = scenario_config(scenario, variant).scenario_id
    if split not in SPLITS:
        raise ConfigError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
    if cases < 0:
        raise ConfigError(f"cases must be >= 0, got {cases}")
    if seed < 0:
        raise ConfigError(f"seed must be >= 0, got {seed}")
    _check_traffic(signals, speed_wander, realistic)
    job = _Job(scenario, int(cases), int(seed), split, bool(compress), name,
               bool(realistic), int(variant), float(signals), float(speed_wander))
    cb = None if progress is None else (lambda _label, done, total: progress(done, total))
    (map_bytes, case_bytes, stats), = _run_jobs([job], 1, cb)
    mp = map_path(out, name)
    cp = case_file_path(out, name, split, compress)
    _write(mp, map_bytes)
    _write(cp, case_bytes)
    return [_entry(mp, "map", len(map_bytes)), _entry(cp, split, len(case_bytes), stats)]


def generate_default(
    out: str | Path | None = None,
    *,
    specs: tuple[SplitSpec, ...] | None = None,
    workers: int | None = None,
    progress: Callable[[SplitSpec, int, int], None] | None = None,
    realistic: bool = False,
    signals: float = 0.0,
    speed_wander: float = 0.0,
) -> list[dict]:
    """Regenerate the bundled default data (:data:`scenarios.DEFAULT_DATA`, or ``specs`` of
    it) under ``out`` (default: :func:`scenarios.default_data_dir`, in place); with
    ``realistic``, the realistic data set instead (:data:`scenarios.REALISTIC_DATA` unless
    ``specs`` are given; ``out`` is then required), ``signals`` being its
    ``Realism.signal_probability`` and ``speed_wander`` its ``Realism.speed_wander`` (0: the
    documented set).

    The files are generated in ``workers`` processes (default: the available cores), each with
    a pinned numpy (:data:`DISABLED_CPU_FEATURES`); the bytes do not depend on the number of
    workers. Returns the files written, each map once (a scenario's train and val files share
    its map, which is written once).
    """
    if realistic and out is None:
        raise ConfigError("the realistic data set is not bundled: give an output folder")
    out = default_data_dir() if out is None else Path(out)
    _check_traffic(signals, speed_wander, realistic)
    specs = (REALISTIC_DATA if realistic else DEFAULT_DATA) if specs is None else tuple(specs)
    jobs = [_Job(s.scenario, s.cases, s.seed, s.split, True, s.relpath, bool(realistic),
                 s.variant, float(signals), float(speed_wander)) for s in specs]
    by_label = {s.relpath: s for s in specs}
    cb = None if progress is None else (
        lambda label, done, total: progress(by_label[label], done, total))
    results = _run_jobs(jobs, workers, cb)
    files: list[dict] = []
    maps: dict[str, bytes] = {}
    for spec, (map_bytes, case_bytes, stats) in zip(specs, results, strict=True):
        mp = map_path(out, spec.name)
        if spec.name in maps:
            if maps[spec.name] != map_bytes:  # the map does not depend on the seed
                raise ConfigError(f"{spec.name}: train and val runs gave different maps")
        else:
            maps[spec.name] = map_bytes
            _write(mp, map_bytes)
            files.append(_entry(mp, "map", len(map_bytes)))
        cp = out / spec.relpath
        _write(cp, case_bytes)
        files.append(_entry(cp, spec.split, len(case_bytes), stats))
    return files


def _check_traffic(signals: float, speed_wander: float, realistic: bool) -> None:
    """The realistic traffic's options: a signals share in [0, 1], a wander >= 0, and
    neither without ``realistic``.

    Raises:
        ConfigError: otherwise."""
    if not 0.0 <= float(signals) <= 1.0:
        raise ConfigError(f"signals must be a share in [0, 1], got {signals}")
    if not float(speed_wander) >= 0.0:
        raise ConfigError(f"speed wander must be >= 0, got {speed_wander}")
    if signals and not realistic:
        raise ConfigError("traffic signals are part of the realistic traffic: give realistic")
    if speed_wander and not realistic:
        raise ConfigError("the speed wander is part of the realistic traffic: give realistic")


def generate_split(spec: SplitSpec, out: str | Path | None = None,
                   progress: Callable[[int, int], None] | None = None) -> list[dict]:
    """(Re)generate one bundled case file (and its scenario's map) under ``out``."""
    cb = None if progress is None else (lambda _spec, done, total: progress(done, total))
    return generate_default(out, specs=(spec,), workers=1, progress=cb)


__all__ = [
    "DEFAULT_SCENARIOS",
    "DISABLED_CPU_FEATURES",
    "case_file_path",
    "deterministic_gzip",
    "generate_default",
    "generate_files",
    "generate_split",
    "map_path",
    "write_cases",
    "write_map",
]
