"""Feature cache: ``thomas-env preprocess`` + ``train --cache`` train exactly as from scenes,
a stale or broken cache is refused with one line, memory does not grow with the cache's size,
and the device/bench options are wired (``bench train``/``gpu`` run on the CPU)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from predictors.common.cache import FeatureCache, build_cache
from predictors.thomas.train import feature_config
from thomas_env.cli import main
from thomas_env.data import load_scenes
from thomas_env.errors import DataError

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _run(capsys, *args):
    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture(scope="module")
def cache32(tmp_path_factory):
    out = tmp_path_factory.mktemp("cache") / "c32"
    build_cache(None, out, feature_config(), split="train", max_scenes=32,
                predictor="thomas-v0", progress=False)
    return out


def _losses(summary):
    return [{k: v for k, v in h.items() if not k.endswith("seconds")}
            for h in summary["history"]]


def test_preprocess_then_train_from_cache_equals_training_from_scenes(tmp_path, capsys):
    cache = tmp_path / "cache"
    code, out, err = _run(capsys, "preprocess", "--out", str(cache), "--max-scenes", "24",
                          "--quiet", "--json")
    assert code == 0, err
    manifest = json.loads(out)
    assert manifest["scenes"] == 24 and manifest["format"] == "thomas-env-feature-cache"
    assert (cache / "manifest.json").is_file() and (cache / "index.npz").is_file()
    common = ["train", "-p", "thomas-v0", "--epochs", "2", "--no-val", "--threads", "1",
              "--quiet", "--json", "--seed", "5", "--batch-size", "8", "--device", "cpu"]
    code, out_scenes, err = _run(capsys, *common, "--max-scenes", "24")
    assert code == 0, err
    code, out_cache, err = _run(capsys, *common, "--cache", str(cache))
    assert code == 0, err
    a, b = json.loads(out_scenes), json.loads(out_cache)
    assert b["train_scenes"] == 24
    assert _losses(a) == _losses(b)  # bit-identical samples -> identical losses
    # with DataLoader worker processes reading the cache: still identical
    code, out_workers, err = _run(capsys, *common, "--cache", str(cache), "--workers", "1")
    assert code == 0, err
    assert _losses(json.loads(out_workers)) == _losses(a)


def test_parallel_preprocess_equals_sequential(tmp_path):
    seq = build_cache(None, tmp_path / "seq", feature_config(), max_scenes=None,
                      progress=False, shard_scenes=256, workers=1, split="val")
    par = build_cache(None, tmp_path / "par", feature_config(), progress=False,
                      shard_scenes=256, workers=2, split="val")
    assert seq["scenes"] == par["scenes"] == 600
    assert seq["feature_hash"] == par["feature_hash"]
    a, b = FeatureCache(tmp_path / "seq"), FeatureCache(tmp_path / "par")
    assert a.scene_ids == b.scene_ids
    for i in (0, 150, 299, 300, 599):
        wa, wb = a.window(i), b.window(i)
        for name in ("hx", "hy", "hyaw", "fxy", "fval", "static", "present", "lane_ctr"):
            np.testing.assert_array_equal(getattr(wa, name), getattr(wb, name))
        pa, pb = a.candidates(i), b.candidates(i)
        np.testing.assert_array_equal(pa[0], pb[0])
        np.testing.assert_array_equal(pa[1], pb[1])


def test_parallel_preprocess_with_max_scenes_encodes_only_what_it_keeps(tmp_path):
    """--max-scenes with --workers: each task encodes at most that many scenes, and the cache
    equals the sequential one (the parallel path used to encode every scene of every file and
    trim afterwards)."""
    from predictors.common.cache import _parallel_parts, cache_sources

    tasks, split_arg = cache_sources(None, "train")
    assert len(tasks) == 4
    totals: list[int] = []

    def on_msg(kind, n):
        if kind == "total":
            totals.append(n)

    out = tmp_path / "parts"
    out.mkdir()
    parts = _parallel_parts(tasks, split_arg, feature_config(), out, 256, 2, on_msg,
                            max_scenes=20)
    assert 2 <= len(parts) <= 4 and all(p is not None for p in parts)
    assert totals and all(t <= 20 for t in totals)
    assert sum(len(p["ids"]) for p in parts) == sum(totals) <= 20 * len(parts)
    seq = build_cache(None, tmp_path / "seq", feature_config(), max_scenes=20,
                      progress=False, workers=1)
    par = build_cache(None, tmp_path / "par", feature_config(), max_scenes=20,
                      progress=False, workers=2)
    assert seq["scenes"] == par["scenes"] == 20
    a, b = FeatureCache(tmp_path / "seq"), FeatureCache(tmp_path / "par")
    assert a.scene_ids == b.scene_ids
    for i in (0, 19):
        np.testing.assert_array_equal(a.window(i).fxy, b.window(i).fxy)


def test_cached_window_equals_the_scene_window(cache32):
    from predictors.common.features import prepared_candidates, training_window

    cache = FeatureCache(cache32)
    scenes = list(load_scenes(None, split="train", max_cases=32))
    for i in (0, 7, 31):
        want = training_window(scenes[i], feature_config())
        got = cache.window(i)
        assert got.scene_id == want.scene_id
        for name in ("hx", "hy", "hv", "fxy", "fval", "static", "lane_ctr", "agent_index"):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name))
        for x, y in zip(cache.candidates(i), prepared_candidates(want), strict=True):
            np.testing.assert_array_equal(x, y)


def test_stale_cache_is_refused_naming_both_hashes(cache32, tmp_path, capsys):
    code, _, err = _run(capsys, "train", "-p", "thomas-v0", "--cache", str(cache32),
                        "--epochs", "1", "--no-val", "--quiet", "--threads", "1",
                        "--model-config", '{"features": {"lane_points": 12}}')
    assert code == 2
    assert "stale feature cache" in err and "lane_points" in err
    assert "thomas-env preprocess" in err
    assert len(err.strip().splitlines()) <= 2
    # feature code changed: a manifest with another hash
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(cache32, copy)
    m = json.loads((copy / "manifest.json").read_text())
    m["feature_hash"] = "0" * 16
    (copy / "manifest.json").write_text(json.dumps(m))
    code, _, err = _run(capsys, "train", "-p", "thomas-v0", "--cache", str(copy),
                        "--epochs", "1", "--no-val", "--quiet", "--threads", "1")
    assert code == 2 and "stale feature cache" in err and "0" * 16 in err
    assert "feature code changed" in err


@pytest.mark.parametrize("damage", ["no_manifest", "bad_json", "missing_shard", "truncated",
                                    "version", "a_file", "missing"])
def test_broken_cache_is_one_line_data_error(cache32, tmp_path, damage):
    import shutil

    c = tmp_path / "c"
    shutil.copytree(cache32, c)
    m = json.loads((c / "manifest.json").read_text())
    if damage == "no_manifest":
        (c / "manifest.json").unlink()
    elif damage == "bad_json":
        (c / "manifest.json").write_text("{oops")
    elif damage == "missing_shard":
        (c / m["shards"][0]).unlink()
    elif damage == "version":
        m["version"] = 99
        (c / "manifest.json").write_text(json.dumps(m))
    elif damage == "a_file":
        c = c / "manifest.json"
    elif damage == "missing":
        c = tmp_path / "nothing-here"
    if damage == "truncated":
        shard = c / m["shards"][0]
        shard.write_bytes(shard.read_bytes()[:2000])
        cache = FeatureCache(c)
        with pytest.raises(DataError, match="truncated"):
            for i in range(len(cache)):
                cache.window(i)
        return
    with pytest.raises(DataError) as e:
        FeatureCache(c)
    assert "\n" not in str(e.value)


def test_preprocess_refuses_to_overwrite_without_force(cache32, tmp_path, capsys):
    import shutil

    c = tmp_path / "c"
    shutil.copytree(cache32, c)
    code, _, err = _run(capsys, "preprocess", "--out", str(c), "--max-scenes", "8", "--quiet")
    assert code == 2 and "--force" in err
    code, _, err = _run(capsys, "preprocess", "--out", str(c), "--max-scenes", "8", "--quiet",
                        "--force", "--json")
    assert code == 0, err
    assert len(FeatureCache(c)) == 8
    code, _, err = _run(capsys, "preprocess", "--out", str(tmp_path / "x"), "--workers", "0")
    assert code == 2 and "--workers" in err


def test_cache_with_a_trainer_that_builds_its_own_samples_is_refused(cache32, capsys):
    code, _, err = _run(capsys, "train", "-p", "thomas-conditional-v0", "--cache",
                        str(cache32), "--epochs", "1", "--no-val", "--quiet")
    assert code == 2 and "feature cache" in err
    code, _, err = _run(capsys, "train", "-p", "thomas-v0", "--cache", str(cache32),
                        "--data", "x", "--epochs", "1")
    assert code == 2 and "--cache replaces --data" in err


def _peak(cache_path, steps=3) -> float:
    from predictors.common.bench_train import measure_memory

    return measure_memory(f"cache:{cache_path}", steps, "cpu", "32")["peak_mib"]


def test_training_memory_does_not_grow_with_the_cache(cache32, tmp_path, monkeypatch):
    """8x the scenes in the cache, same steps: peak memory within 20 % (nothing is held per
    scene but the index)."""
    big = tmp_path / "big"
    build_cache(None, big, feature_config(), split="train", max_scenes=256, workers=1,
                progress=False)
    monkeypatch.setenv("THOMAS_BENCH_THREADS", "1")  # the child processes' torch threads
    small, large = _peak(cache32), _peak(big)
    assert large <= 1.2 * small, (small, large)


def test_device_options_are_wired(capsys):
    code, out, err = _run(capsys, "evaluate", "-p", "constant-velocity-v0", "-p", "thomas-v0",
                          "--max-cases", "4", "--json", "--no-progress", "--device", "auto")
    assert code == 0, err
    obj = json.loads(out)
    assert obj["device"] == "cpu" and "device cpu" in err
    assert obj["settings"]["devices"] == {"constant-velocity-v0": "cpu", "thomas-v0": "cpu"}
    if not torch.cuda.is_available():
        code, _, err = _run(capsys, "evaluate", "-p", "thomas-v0", "--max-cases", "4",
                            "--device", "cuda")
        assert code == 2 and "CUDA" in err and "--device cpu" in err
        code, _, err = _run(capsys, "bench", "thomas", "--device", "cuda:0")
        assert code == 2 and "CUDA" in err
    code, _, err = _run(capsys, "bench", "env", "--device", "cpu")
    assert code == 2 and "does not take --device" in err
    code, _, err = _run(capsys, "evaluate", "-p", "thomas-v0", "--max-cases", "4",
                        "--device", "tpu")
    assert code == 2 and "auto, cpu, cuda" in err


def test_env_predictor_device():
    import thomas_env
    from thomas_env.errors import ConfigError

    env = thomas_env.parallel_env(predictor="thomas-v0", predictor_device="cpu", max_steps=2)
    assert str(env.predictor.device) == "cpu"
    env.reset(seed=0)
    env.close()
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="CUDA"):
            thomas_env.parallel_env(predictor="thomas-v0", predictor_device="cuda")


def test_bench_gpu_and_train_run_on_the_cpu(capsys):
    code, out, err = _run(capsys, "bench", "gpu", "--quick", "--device", "cpu", "--json")
    assert code == 0, err
    r = json.loads(out)
    assert r["device"] == "cpu" and r["gpu"] is None
    assert r["inference"]["device"] == "cpu" and r["inference"]["ms_32"] > 0
    assert r["training"]["cpu_32"]["scenes_per_s"] > 0 and r["speedup_fp32"] is None


def test_a_split_folder_given_itself_is_one_task_per_file(tmp_path):
    """``--data root/train/`` (a flat folder of case files, its maps one folder up) loads file
    by file like the root's split: one task per file, in load order, so preprocess's workers
    share it (it was one task) and train's --max-scenes note counts its files."""
    import shutil

    from predictors.common.cache import cache_sources
    from thomas_env.data import default_data_dir

    src = default_data_dir()
    shutil.copytree(src / "maps", tmp_path / "maps")
    shutil.copytree(src / "train", tmp_path / "train")
    tasks, split_arg = cache_sources(str(tmp_path / "train"), "train")
    root_tasks, _ = cache_sources(str(tmp_path), "train")
    assert split_arg is None and len(tasks) == 4
    assert tasks == root_tasks  # the same files as the root's split folder
    whole = load_scenes(tmp_path / "train", max_cases=40)
    seq = [s for t in tasks for f in t for s in load_scenes(f)][:40]
    assert [s.scene_id for s in whole] == [s.scene_id for s in seq]
    assert all(s.lanes.num_lanelets > 0 for s in seq)  # each file found its map
    par = build_cache(str(tmp_path / "train"), tmp_path / "par", feature_config(),
                      max_scenes=40, progress=False, workers=2)
    assert par["scenes"] == 40
    assert FeatureCache(tmp_path / "par").scene_ids == [s.scene_id for s in whole]


@pytest.mark.parametrize("workers", [1, 2])
def test_preprocess_progress_counts_the_files_read(tmp_path, capsys, workers):
    """The scene total grows as files are read, so the bar also shows finished files of all."""
    build_cache(None, tmp_path / "c", feature_config(), max_scenes=30, workers=workers,
                progress=True)
    err = capsys.readouterr().err
    assert "preprocess" in err and "/4 files" in err


@pytest.mark.parametrize("workers", ["0", "1"])
def test_a_damaged_index_or_record_is_a_data_error_in_training(cache32, tmp_path, capsys,
                                                                workers):
    """A truncated index.npz or a zero-filled shard record was 'internal error (BadZipFile)',
    and with DataLoader workers a DataError came with the worker's 20-line traceback."""
    import shutil

    c = tmp_path / "c"
    shutil.copytree(cache32, c)
    args = ["train", "-p", "thomas-v0", "--cache", str(c), "--epochs", "1", "--no-val",
            "--quiet", "--threads", "1", "--workers", workers]
    idx = c / "index.npz"
    good = idx.read_bytes()
    idx.write_bytes(good[:100])
    code, _, err = _run(capsys, *args)
    assert code == 2 and "cannot read the cache index" in err and "internal error" not in err
    idx.write_bytes(good)
    m = json.loads((c / "manifest.json").read_text())
    shard = c / m["shards"][0]
    raw = bytearray(shard.read_bytes())
    raw[600:3600] = bytes(3000)  # inside the first records
    shard.write_bytes(bytes(raw))
    code, _, err = _run(capsys, *args)
    assert code == 2 and "corrupt cache record" in err and "internal error" not in err
    assert len(err.strip().splitlines()) <= 3 and "Traceback" not in err


def test_an_empty_split_folder_is_not_read_as_a_flat_folder(tmp_path):
    """A root with an empty val/ and case files of its own: load_scenes refuses it, and the
    cache tasks took the root's own (train) files as val."""
    import shutil

    from predictors.common.cache import cache_sources
    from thomas_env.data import default_data_dir

    (tmp_path / "val").mkdir()
    shutil.copy(default_data_dir() / "train" / "highway-v0_train.csv.gz", tmp_path)
    with pytest.raises(DataError):
        load_scenes(tmp_path, split="val")
    assert cache_sources(str(tmp_path), "val") == ([[str(tmp_path)]], "val")


def test_a_file_without_scenes_is_skipped_as_in_a_whole_folder_load(tmp_path):
    """Per-file tasks loaded each file with load_scenes, which refuses a file that yields no
    scene (header-only): preprocess failed where train --data on the folder worked."""
    import gzip
    import shutil

    from thomas_env.data import default_data_dir

    src = default_data_dir()
    shutil.copytree(src / "maps", tmp_path / "maps")
    (tmp_path / "val").mkdir()
    shutil.copy(src / "val" / "merge-v0_val.csv.gz", tmp_path / "val")
    header = gzip.open(src / "val" / "highway-v0_val.csv.gz", "rt").readline()
    (tmp_path / "val" / "highway-v0_val.csv").write_text(header)
    whole = load_scenes(tmp_path, split="val")
    got = build_cache(str(tmp_path), tmp_path / "c", feature_config(), split="val",
                      progress=False, workers=1)
    assert got["scenes"] == len(whole) > 0
    assert FeatureCache(tmp_path / "c").scene_ids == [s.scene_id for s in whole]


def test_bench_train_checks_its_data_before_any_work(capsys, tmp_path):
    code, out, err = _run(capsys, "bench", "train", "--quick", "--device", "cpu", "--data",
                          str(tmp_path / "missing"))
    assert code == 2 and "no such file or folder" in err and "caching" not in err
