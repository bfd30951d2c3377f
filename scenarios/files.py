"""Write generated scenes as INTERACTION files, and (re)generate the bundled default data.

Tracks go through :func:`thomas_env.data.interaction.write_case_file` and maps through
:func:`thomas_env.data.osm.write_osm`, so generated data is read back by the same readers as
real INTERACTION data. Output is byte-for-byte reproducible: the generator is deterministic,
both writers format numbers deterministically, and ``.csv.gz`` files are compressed with a
fixed level (9), no file name and mtime 0 in the gzip header.
"""

from __future__ import annotations

import gzip
import tempfile
from collections.abc import Callable
from pathlib import Path

from scenarios import DEFAULT_DATA, DEFAULT_SCENARIOS, SplitSpec, default_data_dir
from scenarios.config import get_scenario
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


def _entry(path: Path, kind: str, nbytes: int, scenes=None) -> dict:
    d = {"path": str(path), "kind": kind, "bytes": int(nbytes)}
    if scenes is not None:
        d["cases"] = len(scenes)
        d["agents"] = int(sum(s.num_agents for s in scenes))
        d["rows"] = int(sum(int(s.trajectory.valid.sum()) for s in scenes))
    return d


def generate_files(
    scenario: str,
    cases: int,
    seed: int,
    out: str | Path,
    *,
    split: str = "train",
    compress: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> list[dict]:
    """Generate ``cases`` cases of ``scenario`` and write the map and the case file.

    Writes ``out/maps/<scenario>.osm`` and ``out/<split>/<scenario>_<split>.csv`` (``.csv.gz``
    with ``compress``).

    Returns:
        One dict per file written: ``path``, ``kind`` (``map`` or the split), ``bytes`` and,
        for case files, ``cases``, ``agents`` (summed over cases) and ``rows``.

    Raises:
        ConfigError: unknown scenario or split, negative case count.
    """
    get_scenario(scenario)
    if split not in SPLITS:
        raise ConfigError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
    from scenarios.highway import generate_scenes

    scenes, lanes = generate_scenes(scenario, cases, seed, split=split, progress=progress)
    mp = map_path(out, scenario)
    cp = case_file_path(out, scenario, split, compress)
    files = [_entry(mp, "map", write_map(lanes, mp))]
    files.append(_entry(cp, split, write_cases(scenes, cp, kind=split, compress=compress),
                        scenes))
    return files


def generate_split(spec: SplitSpec, out: str | Path | None = None,
                   progress: Callable[[int, int], None] | None = None) -> list[dict]:
    """(Re)generate one bundled case file (and its scenario's map) under ``out``."""
    out = default_data_dir() if out is None else Path(out)
    return generate_files(spec.scenario, spec.cases, spec.seed, out, split=spec.split,
                          compress=True, progress=progress)


def generate_default(
    out: str | Path | None = None,
    *,
    progress: Callable[[SplitSpec, int, int], None] | None = None,
) -> list[dict]:
    """Regenerate the whole bundled default data (:data:`scenarios.DEFAULT_DATA`) under ``out``
    (default: :func:`scenarios.default_data_dir`, in place); returns the files written, each
    map once."""
    out = default_data_dir() if out is None else Path(out)
    files: list[dict] = []
    seen_maps: set[str] = set()
    for spec in DEFAULT_DATA:
        cb = None if progress is None else (lambda done, total, s=spec: progress(s, done, total))
        for f in generate_split(spec, out, progress=cb):
            if f["kind"] == "map":
                if f["path"] in seen_maps:
                    continue
                seen_maps.add(f["path"])
            files.append(f)
    return files


__all__ = [
    "DEFAULT_SCENARIOS",
    "case_file_path",
    "deterministic_gzip",
    "generate_default",
    "generate_files",
    "generate_split",
    "map_path",
    "write_cases",
    "write_map",
]
