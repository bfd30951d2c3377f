"""The bundled default data (scenarios/data): present, small enough, large enough, readable by
the INTERACTION readers, and reproduced byte for byte by the generator."""

from __future__ import annotations

import gzip
from pathlib import Path

import pytest

import scenarios
from scenarios import DEFAULT_DATA, default_data_dir
from scenarios.files import case_file_path, map_path

DATA = default_data_dir()
REGENERATE = "regenerate it with `thomas-env generate --default`"


def _need_data() -> None:
    missing = [s.relpath for s in DEFAULT_DATA if not (DATA / s.relpath).is_file()]
    assert not missing, f"bundled data missing in {DATA}: {missing}; {REGENERATE}"


def _plain_copy(spec, tmp_path: Path) -> Path:
    """The case file decompressed under its INTERACTION name (``<scenario>_<split>.csv``)."""
    out = tmp_path / f"{spec.scenario}_{spec.split}.csv"
    out.write_bytes(gzip.decompress((DATA / spec.relpath).read_bytes()))
    return out


def test_layout_and_size():
    _need_data()
    assert default_data_dir().name == "data" and DATA.parent.name == "scenarios"
    for sid in scenarios.DEFAULT_SCENARIOS:
        assert map_path(DATA, sid).is_file()
    for spec in DEFAULT_DATA:
        assert DATA / spec.relpath == case_file_path(DATA, spec.scenario, spec.split, True)
    total = sum(p.stat().st_size for p in DATA.rglob("*") if p.is_file())
    assert total < 20 * 2**20, f"bundled data is {total / 2**20:.1f} MiB"
    train = sum(s.cases for s in DEFAULT_DATA if s.split == "train")
    val = sum(s.cases for s in DEFAULT_DATA if s.split == "val")
    assert train >= 2000 and val >= 500


def test_every_file_reads_back(tmp_path):
    from thomas_env.data.interaction import read_case_file
    from thomas_env.data.osm import read_osm
    from thomas_env.data.report import LoadReport

    _need_data()
    maps = {sid: read_osm(map_path(DATA, sid)) for sid in scenarios.DEFAULT_SCENARIOS}
    for sid, g in maps.items():
        assert g.num_lanelets > 0 and len(g.successors) > 0, sid
    for spec in DEFAULT_DATA:
        report = LoadReport()
        scenes = read_case_file(_plain_copy(spec, tmp_path), lanes=maps[spec.scenario],
                                report=report)
        assert len(scenes) == spec.cases, spec.relpath
        assert report.rows_read == report.rows_loaded
        assert [s.source.case_id for s in scenes] == list(range(1, spec.cases + 1))
        for s in scenes:
            assert s.num_steps == 40 and s.history_steps == 10
            assert s.trajectory.valid.all(axis=1).sum() >= 2
            assert s.tracks_to_predict.sum() >= 2
        assert {s.source.scenario for s in scenes} == {spec.scenario}


def test_load_scenes_reads_the_default_data():
    """``load_scenes()`` without a path is the bundled data (needs ``.csv.gz`` support)."""
    from thomas_env.data import load_scenes

    _need_data()
    val = load_scenes(None, split="val")
    assert len(val) == sum(s.cases for s in DEFAULT_DATA if s.split == "val")
    assert all(s.lanes.num_lanelets > 0 for s in val)


@pytest.mark.slow
@pytest.mark.parametrize("spec", DEFAULT_DATA, ids=lambda s: s.relpath)
def test_regenerating_every_file_is_byte_identical(spec, tmp_path):
    """Every bundled case file (and its map) comes back byte for byte from
    ``generate --default`` (one file per test, so the files run in parallel under xdist)."""
    pytest.importorskip("highway_env")
    from scenarios.files import generate_split

    _need_data()
    files = generate_split(spec, tmp_path)
    assert {f["kind"] for f in files} == {"map", spec.split}
    for rel in (spec.relpath, f"maps/{spec.scenario}.osm"):
        new, old = (tmp_path / rel).read_bytes(), (DATA / rel).read_bytes()
        if new != old and rel.endswith(".gz"):
            a = gzip.decompress(new).decode().splitlines()
            b = gzip.decompress(old).decode().splitlines()
            bad = [i for i, (x, y) in enumerate(zip(a, b, strict=False)) if x != y]
            first = (f"; first at line {bad[0] + 1}: {a[bad[0]]!r} vs shipped {b[bad[0]]!r}"
                     if bad else "")
            pytest.fail(f"{rel}: {len(bad)} lines differ ({len(a)} vs {len(b)} lines){first}; "
                        f"{REGENERATE}")
        assert new == old, f"{rel} differs from the shipped file; {REGENERATE}"


def test_generator_workers_run_without_avx512_kernels():
    """The generator's worker processes start numpy with the AVX-512 kernels disabled (they
    round sin/cos differently), whatever this process has."""
    import os

    from scenarios.files import DISABLED_CPU_FEATURES, _run_in_worker

    env = _run_in_worker(_numpy_features, ())
    assert env["NPY_DISABLE_CPU_FEATURES"] == DISABLED_CPU_FEATURES
    assert env["OMP_NUM_THREADS"] == "1" and env["OPENBLAS_NUM_THREADS"] == "1"
    if env["features"].get("AVX2"):  # OpenBLAS pinned to one kernel set on x86-64 with AVX2
        assert env["OPENBLAS_CORETYPE"] == "Haswell"
    # numpy's dispatch targets among the disabled names are off (``__cpu_features__`` also
    # reports plain CPU flags such as AVX512F, which stay True on an AVX-512 machine)
    targets = set(env["dispatch"]) & set(DISABLED_CPU_FEATURES.split())
    assert targets, env["dispatch"]
    assert not any(env["features"].get(t) for t in targets), {
        t: env["features"].get(t) for t in targets}
    # this process is left as it was
    assert os.environ.get("NPY_DISABLE_CPU_FEATURES") != DISABLED_CPU_FEATURES


def _numpy_features():
    import os

    import numpy as np

    core = getattr(np, "_core", None) or np.core
    feats = dict(core._multiarray_umath.__cpu_features__)
    keys = ("NPY_DISABLE_CPU_FEATURES", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
            "OPENBLAS_CORETYPE")
    return {"features": feats, "dispatch": list(core._multiarray_umath.__cpu_dispatch__),
            **{k: os.environ.get(k) for k in keys}}
