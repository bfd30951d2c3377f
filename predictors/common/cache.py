"""Feature cache: the training windows of a data split, built once, read by a DataLoader.

``thomas-env preprocess --data ROOT --split train --out CACHE`` (:func:`build_cache`) reads
the scenes once and writes, for every scene, the frame-independent part of its training
sample (:class:`~predictors.common.features.PreparedScene`: the history and future windows of
the present agents, their static channels, the lane centerlines resampled to the model's P
points). ``thomas-env train --cache CACHE`` (:class:`FeatureCache`) trains from it: the
per-epoch random choices (reference agent, loss agents) and the scene-frame transform are
applied when a sample is read (:meth:`predictors.common.features.TrainingSample.build`), so
the samples are bit-identical to those built from the scenes and an epoch over the cache
equals an epoch over the scenes. Memory stays bounded: nothing is held per scene but a few
integers of the index.

Layout of ``CACHE/`` (format version :data:`CACHE_VERSION`)::

    manifest.json          what the cache holds (written last: a cache without it is
                           incomplete): format, version, feature_hash, feature_config,
                           predictor, data, split, scenes, shards, lane_files, created
    index.npz              per scene i (N scenes): scene_id[i], shard[i] / offset[i] /
                           size[i] (its record: shard file number, byte offset and length of
                           the member's data), lanes[i] / lane_offset[i] / lane_size[i] (its
                           lane record), num_agents[i]; the draw candidates as CSR arrays:
                           present_ptr (N + 1), present (indices of the present agents),
                           cand_ptr (N + 1), cand (present with a logged horizon)
    shard-PPPPP-SSSS.tar   uncompressed tar files; member ``<i>.npz`` is scene i's record:
                           an uncompressed ``numpy.savez`` archive of the PreparedScene arrays
                           (agent_index, last_xy, last_yaw, present, hx, hy, hyaw, hvx, hvy,
                           hv, static, fxy, fval, num_agents_total, scene_id)
    lanes-PPPPP.tar        member ``<sha1>.npz``: lane_ctr (M, P, 2) float64 (original
                           frame) and edges_<relation> (E, 2) int64, one record per distinct
                           lane graph (all scenes of an INTERACTION location share one)

Records are read by seeking to ``offset`` and reading ``size`` bytes, so a shard is never read
whole; ``tar tf`` lists a shard and ``numpy.load`` opens a member extracted from it.

``feature_hash`` (:func:`cache_hash`) hashes the source of the functions between a scene and
a training sample (:data:`predictors.common.features.CACHED_CODE`), of the record encoding
here and the feature config: a cache built by other feature code, or for another feature
config, is refused with both hashes named (rebuild it with ``thomas-env preprocess``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import inspect
import io
import json
import os
import sys
import tarfile
import time
import zipfile
from collections import OrderedDict
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from predictors.common.features import (
    RELATIONS,
    FeatureConfig,
    PreparedScene,
    feature_code_hash,
    prepared_candidates,
    training_window,
)
from thomas_env.errors import ConfigError, DataError

CACHE_FORMAT = "thomas-env-feature-cache"
CACHE_VERSION = 1
MANIFEST = "manifest.json"
INDEX = "index.npz"
#: scenes per shard file
SHARD_SCENES = 512
#: open shard files and decoded lane graphs kept per process (bounds memory)
OPEN_SHARDS = 8
LANE_RECORDS = 32

_SCENE_FIELDS = ("agent_index", "last_xy", "last_yaw", "present", "hx", "hy", "hyaw", "hvx",
                 "hvy", "hv", "static", "fxy", "fval")


def _encode_scene(prep: PreparedScene) -> bytes:
    arrays = {name: getattr(prep, name) for name in _SCENE_FIELDS
              if getattr(prep, name) is not None}
    buf = io.BytesIO()
    np.savez(buf, num_agents_total=np.int64(prep.num_agents_total),
             scene_id=np.str_(prep.scene_id), **arrays)
    return buf.getvalue()


def _encode_lanes(ctr: np.ndarray, edges: dict) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, lane_ctr=ctr, **{f"edges_{r}": edges[r] for r in RELATIONS})
    return buf.getvalue()


def _decode_lanes(data: bytes) -> tuple[np.ndarray, dict]:
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        return z["lane_ctr"], {r: z[f"edges_{r}"] for r in RELATIONS}


def _decode_scene(data: bytes, lanes: tuple[np.ndarray, dict]) -> PreparedScene:
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        kw = {name: (z[name] if name in z.files else None) for name in _SCENE_FIELDS}
        n_total = int(z["num_agents_total"])
        scene_id = str(z["scene_id"])
    ctr, edges = lanes
    return PreparedScene(lane_ctr=ctr, edges=dict(edges), num_agents_total=n_total,
                         scene_id=scene_id, **kw)


def cache_hash(cfg: FeatureConfig) -> str:
    """The ``feature_hash`` of a cache for feature config ``cfg`` built by this code."""
    extra = [inspect.getsource(f) for f in (_encode_scene, _encode_lanes, _decode_lanes,
                                            _decode_scene)]
    return feature_code_hash(cfg, extra=(*extra, f"{CACHE_FORMAT} v{CACHE_VERSION}"))


# ---------------------------------------------------------------------------- writing


class _TarWriter:
    """An uncompressed tar file written member by member, remembering data offsets."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.tar = tarfile.open(path, "w", format=tarfile.USTAR_FORMAT)

    def add(self, name: str, data: bytes) -> tuple[int, int]:
        info = tarfile.TarInfo(name)
        info.size = len(data)
        info.mtime = 0
        header = info.tobuf(self.tar.format, self.tar.encoding, self.tar.errors)
        offset = self.tar.offset + len(header)
        self.tar.addfile(info, io.BytesIO(data))
        return offset, len(data)

    def close(self) -> None:
        self.tar.close()


def _load_part(sources: Sequence[str], split: str | None, report=None) -> list:
    # load_dataset, not load_scenes: a task's file that yields no scene (a header-only file,
    # tracks shorter than the window) is skipped, as in a load of the whole folder; a cache of
    # no scene at all is refused by _merge
    from thomas_env.data import load_dataset

    scenes = []
    for src in sources:
        kw = {} if split is None else {"split": split}
        got, rep = load_dataset(src, **kw)
        if report is not None:
            report.merge(rep)
        scenes.extend(got)
    return scenes


def _write_part(part: int, sources: Sequence[str], split: str | None, cfg: FeatureConfig,
                out: str, shard_scenes: int, max_scenes: int | None, queue=None) -> dict:
    """Write the records of ``sources`` (one task) into ``out``; returns the part's index."""
    from thomas_env.data import LoadReport

    out_dir = Path(out)
    report = LoadReport()
    scenes = _load_part(sources, split, report)
    if max_scenes is not None:
        scenes = scenes[:max_scenes]
    if queue is not None:
        queue.put(("total", len(scenes)))
    lanes_writer: _TarWriter | None = None
    lane_key: dict[str, int] = {}
    lane_pos: list[tuple[int, int]] = []
    shards: list[str] = []
    writer: _TarWriter | None = None
    rows = {k: [] for k in ("shard", "offset", "size", "lane", "num_agents")}
    ids, present, cand = [], [], []
    for j, scene in enumerate(scenes):
        prep = training_window(scene, cfg)
        if j % shard_scenes == 0:
            if writer is not None:
                writer.close()
            shards.append(f"shard-{part:05d}-{len(shards):04d}.tar")
            writer = _TarWriter(out_dir / shards[-1])
        lanes_blob = _encode_lanes(prep.lane_ctr, prep.edges)
        key = hashlib.sha1(lanes_blob).hexdigest()
        if key not in lane_key:
            if lanes_writer is None:
                lanes_writer = _TarWriter(out_dir / f"lanes-{part:05d}.tar")
            lane_key[key] = len(lane_pos)
            lane_pos.append(lanes_writer.add(f"{key}.npz", lanes_blob))
        off, size = writer.add(f"{j}.npz", _encode_scene(prep))
        rows["shard"].append(len(shards) - 1)
        rows["offset"].append(off)
        rows["size"].append(size)
        rows["lane"].append(lane_key[key])
        rows["num_agents"].append(prep.num_agents_total)
        ids.append(prep.scene_id)
        p, c = prepared_candidates(prep)
        present.append(p.astype(np.int32))
        cand.append(c.astype(np.int32))
        if queue is not None and (j + 1) % 64 == 0:
            queue.put(("done", 64))
    if writer is not None:
        writer.close()
    if lanes_writer is not None:
        lanes_writer.close()
    if queue is not None and len(scenes) % 64:
        queue.put(("done", len(scenes) % 64))
    return {"part": part, "shards": shards,
            "lane_file": f"lanes-{part:05d}.tar" if lane_pos else None,
            "lane_pos": lane_pos, "rows": rows, "ids": ids, "present": present, "cand": cand,
            "missing_maps": list(report.missing_maps)}


def cache_sources(data: str | None, split: str) -> tuple[list[list[str]], str | None]:
    """The independent loading tasks of ``data`` / ``split`` and the ``split`` to pass to
    :func:`thomas_env.data.load_scenes` for each (None: the task is a file or a scenario).

    An INTERACTION-layout root gives one task per case/track file of its split folder, the
    Argoverse 2 scenarios that :func:`thomas_env.data.av2_scenario_files` finds (those of the
    split's folder of an Argoverse 2 root, never the other splits) one task per 64 scenarios,
    a folder of INTERACTION case or track files (e.g. a split folder itself;
    :func:`thomas_env.data.flat_folder_files`) one task per file; anything else one task. The
    scenes come out in the order :func:`thomas_env.data.load_scenes` gives them.
    """
    from thomas_env.data import (
        av2_scenario_files,
        flat_folder_files,
        nested_track_files,
        split_dirs,
    )
    from thomas_env.data._csv import glob_csv

    if data in (None, "", "default"):
        from thomas_env.data import default_data_dir

        root = Path(default_data_dir())
    else:
        root = Path(data)
    if not root.exists():
        raise DataError("no such file or folder", file=root, field="--data")
    if root.is_dir():
        folders = split_dirs(root, split)
        if folders:
            files = glob_csv(folders[0])
            if files:
                return [[str(f)] for f in files], None
        parquets = av2_scenario_files(root, split)
        if parquets:
            return [[str(q) for q in parquets[i:i + 64]]
                    for i in range(0, len(parquets), 64)], None
        if not folders and not ((root / "maps").is_dir() and nested_track_files(root)):
            # a flat folder (a split folder given itself, or files gathered in one folder; an
            # empty split folder is load_scenes' error, below):
            # the files that thomas_env.data.load_scenes reads there, in its order, each a
            # task; a file finds its map as when the folder is read whole
            files = flat_folder_files(root)
            if files:
                return [[str(f)] for f in files], None
    return [[str(root)]], split


def build_cache(
    data: str | None,
    out: str | os.PathLike,
    cfg: FeatureConfig,
    *,
    split: str = "train",
    workers: int = 1,
    predictor: str = "",
    shard_scenes: int = SHARD_SCENES,
    max_scenes: int | None = None,
    force: bool = False,
    progress: bool = True,
) -> dict:
    """Write the feature cache of ``data``'s ``split`` into ``out`` (see the module docstring).

    Args:
        data: what :func:`thomas_env.data.load_scenes` reads (None: the bundled data).
        out: the cache folder (created; an existing cache is replaced only with ``force``).
        cfg: the feature config of the model to train.
        split: split folder.
        workers: processes loading and encoding the files in parallel.
        predictor: recorded in the manifest (provenance).
        shard_scenes: scenes per shard file.
        max_scenes: keep only the first this-many scenes (in load order).
        force: replace an existing cache in ``out``.
        progress: progress bar on stderr.

    Returns:
        The manifest (plus ``seconds``).

    Raises:
        ConfigError: ``out`` is a file, or a non-empty folder (without ``force``), bad counts.
        DataError: as :func:`thomas_env.data.load_scenes`; no scenes.
    """
    from tqdm.auto import tqdm

    t0 = time.perf_counter()
    if workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    if shard_scenes < 1:
        raise ConfigError(f"shard size must be >= 1, got {shard_scenes}")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: is a file; give a folder for the cache")
    if out.is_dir() and any(out.iterdir()):
        if not force:
            what = "a feature cache" if (out / MANIFEST).exists() else "files"
            raise ConfigError(f"--out {out}: already holds {what}; pass --force to replace "
                              "it, or choose an empty folder")
        for f in out.iterdir():
            if f.is_file() and (f.name in (MANIFEST, INDEX) or f.suffix == ".tar"):
                f.unlink()
    out.mkdir(parents=True, exist_ok=True)
    tasks, split_arg = cache_sources(data, split)
    # one process per task at most; the parts are merged in task order
    parts: list[dict] = [None] * len(tasks)  # type: ignore[list-item]
    # the scene total is known file by file (it grows as files are read), so the bar also
    # counts the finished tasks (files, or groups of 64 Argoverse 2 scenarios) out of all
    bar = tqdm(total=0, desc="preprocess", unit="scene", file=sys.stderr,
               disable=not progress, dynamic_ncols=True)
    unit = "files" if split_arg is None and len(tasks) > 1 and all(
        len(t) == 1 for t in tasks) else "tasks"
    tasks_done = 0

    def on_msg(kind: str, n: int) -> None:
        nonlocal tasks_done
        if kind == "total":
            bar.total = (bar.total or 0) + n
            bar.refresh()
        elif kind == "task":
            tasks_done += n
            bar.set_postfix_str(f"{tasks_done}/{len(tasks)} {unit}")
        else:
            bar.update(n)

    try:
        if workers == 1 or len(tasks) == 1:
            q = _InlineQueue(on_msg)
            remaining = max_scenes
            for i, srcs in enumerate(tasks):
                if remaining is not None and remaining <= 0:
                    parts = parts[:i]
                    break
                parts[i] = _write_part(i, srcs, split_arg, cfg, str(out), shard_scenes,
                                       remaining, q)
                on_msg("task", 1)
                if remaining is not None:
                    remaining -= len(parts[i]["ids"])
        else:
            parts = _parallel_parts(tasks, split_arg, cfg, out, shard_scenes, workers, on_msg,
                                    max_scenes)
            if max_scenes is not None:
                parts = _trim_parts(parts, max_scenes, out)
    finally:
        bar.close()
    from thomas_env.data.report import missing_map_note

    missing = missing_map_note(sorted({m for p in parts for m in p["missing_maps"]}))
    if missing is not None:
        print(missing, file=sys.stderr, flush=True)
    manifest = _merge(parts, out, cfg, predictor=predictor, data=data, split=split)
    manifest["seconds"] = time.perf_counter() - t0
    return manifest


class _InlineQueue:
    def __init__(self, fn: Callable[[str, int], None]) -> None:
        self.fn = fn

    def put(self, msg) -> None:
        self.fn(*msg)


def _parallel_parts(tasks, split_arg, cfg, out, shard_scenes, workers, on_msg,
                    max_scenes: int | None = None) -> list[dict]:
    """The parts of ``tasks`` (in task order), written by ``workers`` processes.

    With ``max_scenes`` no task encodes more than that many scenes, at most ``workers`` tasks
    run at a time, and no further task starts once the finished tasks at the front of the
    order hold ``max_scenes`` scenes: the parts of the tasks that ran are returned (those past
    the first ``max_scenes`` scenes are for :func:`_trim_parts` to drop). Without it every task
    is submitted at once.
    """
    import multiprocessing as mp
    import queue as queue_mod
    from concurrent.futures import ProcessPoolExecutor

    ctx = mp.get_context("spawn")
    in_flight = len(tasks) if max_scenes is None else workers
    parts: list[dict | None] = [None] * len(tasks)
    with ctx.Manager() as manager:
        q = manager.Queue()
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            futs: dict = {}
            nxt = front = front_scenes = 0

            def fill() -> None:
                nonlocal nxt
                while (nxt < len(tasks) and len(futs) < in_flight
                       and (max_scenes is None or front_scenes < max_scenes)):
                    futs[nxt] = pool.submit(_write_part, nxt, tasks[nxt], split_arg, cfg,
                                            str(out), shard_scenes, max_scenes, q)
                    nxt += 1

            fill()
            while futs:
                try:
                    on_msg(*q.get(timeout=0.2))
                except queue_mod.Empty:
                    pass
                for i in [i for i, f in futs.items() if f.done()]:
                    parts[i] = futs.pop(i).result()
                    on_msg("task", 1)
                while front < nxt and parts[front] is not None:
                    front_scenes += len(parts[front]["ids"])
                    front += 1
                fill()
            while True:
                try:
                    on_msg(*q.get_nowait())
                except queue_mod.Empty:
                    break
    return parts[:nxt]  # type: ignore[return-value]


def _trim_parts(parts: list[dict], max_scenes: int, out: Path) -> list[dict]:
    kept, n = [], 0
    for p in parts:
        if n >= max_scenes:
            for s in p["shards"]:
                (out / s).unlink(missing_ok=True)
            if p["lane_file"]:
                (out / p["lane_file"]).unlink(missing_ok=True)
            continue
        take = min(len(p["ids"]), max_scenes - n)
        if take < len(p["ids"]):
            p = dict(p)
            p["rows"] = {k: v[:take] for k, v in p["rows"].items()}
            for k in ("ids", "present", "cand"):
                p[k] = p[k][:take]
        kept.append(p)
        n += take
    return kept


def _csr(arrays: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    ptr = np.zeros(len(arrays) + 1, dtype=np.int64)
    ptr[1:] = np.cumsum([len(a) for a in arrays])
    flat = np.concatenate(arrays).astype(np.int32) if arrays else np.zeros(0, np.int32)
    return ptr, flat


def _merge(parts: list[dict], out: Path, cfg: FeatureConfig, *, predictor: str, data, split
           ) -> dict:
    shards: list[str] = []
    lane_files: list[str] = []
    cols = {k: [] for k in ("shard", "offset", "size", "lanes", "lane_offset", "lane_size",
                            "num_agents")}
    ids, present, cand = [], [], []
    for p in parts:
        base = len(shards)
        shards.extend(p["shards"])
        lf = None
        if p["lane_file"]:
            lf = len(lane_files)
            lane_files.append(p["lane_file"])
        r = p["rows"]
        cols["shard"].extend(base + s for s in r["shard"])
        cols["offset"].extend(r["offset"])
        cols["size"].extend(r["size"])
        cols["num_agents"].extend(r["num_agents"])
        for li in r["lane"]:
            off, size = p["lane_pos"][li]
            cols["lanes"].append(lf)
            cols["lane_offset"].append(off)
            cols["lane_size"].append(size)
        ids.extend(p["ids"])
        present.extend(p["present"])
        cand.extend(p["cand"])
    n = len(ids)
    if n == 0:
        raise DataError("no scenes to cache", file=data or "the bundled data", field="--data")
    present_ptr, present_flat = _csr(present)
    cand_ptr, cand_flat = _csr(cand)
    np.savez(out / INDEX, scene_id=np.asarray(ids, dtype=np.str_),
             shard=np.asarray(cols["shard"], np.int32),
             offset=np.asarray(cols["offset"], np.int64),
             size=np.asarray(cols["size"], np.int64),
             lanes=np.asarray(cols["lanes"], np.int32),
             lane_offset=np.asarray(cols["lane_offset"], np.int64),
             lane_size=np.asarray(cols["lane_size"], np.int64),
             num_agents=np.asarray(cols["num_agents"], np.int32),
             present_ptr=present_ptr, present=present_flat, cand_ptr=cand_ptr, cand=cand_flat)
    manifest = {
        "format": CACHE_FORMAT,
        "version": CACHE_VERSION,
        "feature_hash": cache_hash(cfg),
        "feature_config": dataclasses.asdict(cfg),
        "predictor": predictor,
        # absolute, so that train --cache finds the data (its val split) from any folder
        "data": str(Path(data).resolve()) if data not in (None, "", "bundled", "default")
        else "bundled",
        "split": split,
        "scenes": n,
        "shards": shards,
        "lane_files": lane_files,
        "lane_graphs": sum(len(p["lane_pos"]) for p in parts),
        "bytes": int(sum((out / f).stat().st_size for f in [*shards, *lane_files, INDEX])),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    tmp = out / (MANIFEST + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=1) + "\n")
    os.replace(tmp, out / MANIFEST)
    return manifest


# ---------------------------------------------------------------------------- reading


class FeatureCache:
    """A feature cache folder, opened for reading (see the module docstring).

    Behaves as a sequence of scenes for the trainer (``len``); :meth:`window` reads scene
    ``i``'s :class:`~predictors.common.features.PreparedScene`, :meth:`candidates` its draw
    candidates (from the index, no file access). File handles are opened lazily and per
    process (safe in DataLoader worker processes).

    Args:
        path: the cache folder.
        limit: use only the first ``limit`` scenes (``train --max-scenes``).

    Raises:
        DataError: one line naming the file: no such folder, a file, no ``manifest.json``
            (not a cache, or an unfinished one), unreadable or malformed manifest or index,
            another format or version, a missing shard file.
    """

    def __init__(self, path: str | os.PathLike, *, limit: int | None = None) -> None:
        self.path = Path(path)
        p = self.path
        if not p.exists():
            raise DataError("no such feature cache folder (build one with thomas-env "
                            "preprocess --out FOLDER)", file=p, field="--cache")
        if not p.is_dir():
            raise DataError("is a file, not a feature cache folder", file=p, field="--cache")
        mf = p / MANIFEST
        if not mf.is_file():
            raise DataError(f"not a feature cache: no {MANIFEST} (an unfinished preprocess "
                            "leaves none; rerun thomas-env preprocess)", file=p,
                            field="--cache")
        try:
            manifest = json.loads(mf.read_text())
        except (OSError, UnicodeDecodeError) as e:
            raise DataError(f"cannot read the manifest ({e})", file=mf) from None
        except json.JSONDecodeError as e:
            raise DataError(f"the manifest is not valid JSON ({e.msg})", file=mf,
                            row=e.lineno) from None
        if not isinstance(manifest, dict) or manifest.get("format") != CACHE_FORMAT:
            raise DataError(f"not a thomas-env feature cache manifest (format "
                            f"{manifest.get('format') if isinstance(manifest, dict) else None!r})",
                            file=mf, field="format")
        if manifest.get("version") != CACHE_VERSION:
            raise DataError(f"cache format version {manifest.get('version')!r}, this code reads "
                            f"{CACHE_VERSION}; rebuild it with thomas-env preprocess", file=mf,
                            field="version")
        for key in ("feature_hash", "feature_config", "shards", "lane_files", "scenes"):
            if key not in manifest:
                raise DataError(f"the manifest has no {key!r}", file=mf, field=key)
        self.manifest = manifest
        try:
            with np.load(p / INDEX, allow_pickle=False) as z:
                self._index = {k: z[k] for k in z.files}
        except FileNotFoundError:
            raise DataError(f"the cache has no {INDEX}", file=p / INDEX) from None
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as e:
            raise DataError(f"cannot read the cache index ({type(e).__name__}: {e}); rebuild "
                            "it with thomas-env preprocess --force", file=p / INDEX) from None
        n = len(self._index.get("scene_id", ()))
        if n != manifest["scenes"]:
            raise DataError(f"the index holds {n} scenes, the manifest {manifest['scenes']}",
                            file=p / INDEX, field="scenes")
        for f in [*manifest["shards"], *manifest["lane_files"]]:
            if not (p / f).is_file():
                raise DataError("shard file listed in the manifest is missing", file=p / f)
        self._n = n if limit is None else min(n, int(limit))
        self._pid = None
        self._files: OrderedDict = OrderedDict()
        self._lanes: OrderedDict = OrderedDict()

    # -- what the trainer needs ----------------------------------------------------------

    def __len__(self) -> int:
        return self._n

    @property
    def feature_hash(self) -> str:
        return str(self.manifest["feature_hash"])

    @property
    def feature_config(self) -> dict:
        return dict(self.manifest["feature_config"])

    @property
    def scene_ids(self) -> list[str]:
        return [str(s) for s in self._index["scene_id"][: self._n]]

    @property
    def all_scene_ids(self) -> list[str]:
        """Every scene id of the cache, also beyond ``limit``."""
        return [str(s) for s in self._index["scene_id"]]

    def check(self, cfg: FeatureConfig) -> None:
        """Refuse a stale cache: one built by other feature code or for another config.

        Raises:
            DataError: naming both hashes, and the first differing config field if any.
        """
        want = cache_hash(cfg)
        if want == self.feature_hash:
            return
        have = self.feature_config
        now = dataclasses.asdict(cfg)
        diff = [k for k in sorted(set(have) | set(now)) if have.get(k) != now.get(k)]
        why = (f"the feature config differs ({diff[0]}: {have.get(diff[0])!r} in the cache, "
               f"{now.get(diff[0])!r} for this model)" if diff
               else "the feature code changed since it was built")
        raise DataError(f"stale feature cache: built with feature hash {self.feature_hash}, "
                        f"this code and config hash to {want} ({why}); rebuild it with "
                        "thomas-env preprocess --force", file=self.path / MANIFEST,
                        field="feature_hash")

    def candidates(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(present, candidates) agent indices of scene ``i`` (int64)."""
        z = self._index
        p = z["present"][z["present_ptr"][i]: z["present_ptr"][i + 1]].astype(np.int64)
        c = z["cand"][z["cand_ptr"][i]: z["cand_ptr"][i + 1]].astype(np.int64)
        return p, c

    def window(self, i: int) -> PreparedScene:
        """Scene ``i``'s prepared training window."""
        if not 0 <= i < self._n:
            raise IndexError(i)
        z = self._index
        shard = self.manifest["shards"][int(z["shard"][i])]
        data = self._read(shard, int(z["offset"][i]), int(z["size"][i]))
        key = (int(z["lanes"][i]), int(z["lane_offset"][i]))
        lanes = self._lanes.get(key)
        if lanes is None:
            lane_file = self.manifest["lane_files"][key[0]]
            raw = self._read(lane_file, key[1], int(z["lane_size"][i]))
            lanes = self._decoded(_decode_lanes, lane_file, key[1], raw)
            self._lanes[key] = lanes
            while len(self._lanes) > LANE_RECORDS:
                self._lanes.popitem(last=False)
        else:
            self._lanes.move_to_end(key)
        return self._decoded(_decode_scene, shard, int(z["offset"][i]), data, lanes)

    def _decoded(self, decode, name: str, offset: int, *args):
        """``decode(*args)`` of the record at ``offset`` of file ``name``; a corrupt record (a
        damaged file: bad zip data or CRC) is a DataError naming the file, not a bug."""
        try:
            return decode(*args)
        except (zipfile.BadZipFile, ValueError, KeyError, EOFError, OSError) as e:
            raise DataError(f"corrupt cache record at byte {offset} ({type(e).__name__}: {e}); "
                            "rebuild the cache with thomas-env preprocess --force",
                            file=self.path / name) from None

    # -- files ----------------------------------------------------------------------------

    def _read(self, name: str, offset: int, size: int) -> bytes:
        if self._pid != os.getpid():  # a forked DataLoader worker: its own handles
            self._files = OrderedDict()
            self._lanes = OrderedDict()
            self._pid = os.getpid()
        f = self._files.get(name)
        if f is None:
            try:
                f = open(self.path / name, "rb")  # noqa: SIM115 -- kept open (LRU)
            except OSError as e:
                raise DataError(f"cannot open cache shard ({e.strerror})",
                                file=self.path / name) from None
            self._files[name] = f
            while len(self._files) > OPEN_SHARDS:
                self._files.popitem(last=False)[1].close()
        else:
            self._files.move_to_end(name)
        f.seek(offset)
        data = f.read(size)
        if len(data) != size:
            raise DataError(f"cache shard is truncated (record at byte {offset} needs {size} "
                            f"bytes, {len(data)} left)", file=self.path / name)
        return data

    def close(self) -> None:
        for f in self._files.values():
            f.close()
        self._files.clear()
        self._lanes.clear()

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_files"] = OrderedDict()
        state["_lanes"] = OrderedDict()
        state["_pid"] = None
        return state


__all__ = [
    "CACHE_FORMAT",
    "CACHE_VERSION",
    "FeatureCache",
    "build_cache",
    "cache_hash",
    "cache_sources",
]
