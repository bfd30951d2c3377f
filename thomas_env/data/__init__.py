"""Scene data layer: INTERACTION v1.2 / Argoverse 2 / generated files to :class:`Scene` objects.

Entry points:

* :func:`load_scenes` / :func:`load_dataset` -- any supported path (or the bundled default data)
  to scenes (plus a :class:`~thomas_env.data.report.LoadReport`).
* :mod:`thomas_env.data.interaction` -- case files (``read_case_file`` / ``write_case_file``) and
  recorded track files (``read_track_files``).
* :mod:`thomas_env.data.osm` -- lanelet2 maps (``read_osm`` / ``write_osm``), projected with
  :mod:`thomas_env.data.utm`.
* :mod:`thomas_env.data.av2` -- Argoverse 2 scenarios (``read_av2_scenario``).

What a path may be (``format="auto"`` decides by name and header):

* an INTERACTION case file ``<scenario>_{train,val,obs}.csv`` (has a ``case_id`` column);
* a recorded track file ``[<scenario>_]vehicle_tracks_NNN.csv`` (no ``case_id``; its
  ``pedestrian_tracks_NNN.csv`` twin beside it is read too), cut into 10 + 30 frame windows;
* an INTERACTION v1.2 root (``maps/``, ``train/``, ``val/``, ``test_multi-agent/``,
  ``test_conditional-multi-agent/``): ``split`` picks the folder (:data:`SPLIT_FOLDERS`:
  ``test`` is ``test_multi-agent``, ``test_conditional`` is ``test_conditional-multi-agent``,
  any other value is a folder name) and each ``<scenario>_<split>.csv`` gets
  ``maps/<scenario>.osm`` (or ``.osm_xy``); a root with ``maps/`` and recorded track files one
  or two folders down (``recorded_trackfiles/<scenario>/vehicle_tracks_NNN.csv``) instead of
  split folders; a folder of case files or of track files;
* an Argoverse 2 scenario folder or ``scenario_<id>.parquet``, a folder of scenario folders,
  or an Argoverse 2 root (``train/``, ``val/``, ``test/`` of scenario folders): ``split``
  picks the folder, as for INTERACTION (:func:`av2_scenario_files`);
* a map alone (``.osm`` / ``.osm_xy``): no scenes, the report counts its lanelets;
* ``None``: the bundled default data (``scenarios.default_data_dir()``, same layout as a v1.2
  root).

Without ``map=``, a case or track file looks for ``maps/<scenario>.osm`` (or ``.osm_xy``) in
its folder and up to two folders above (``tracks/`` and ``maps/`` side by side, as in the v1.2
download); the map used is listed in ``report.maps``, a missing one is a warning (the scenes get
an empty lane graph).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from thomas_env.data._csv import glob_csv
from thomas_env.data.interaction import (
    case_file_scenario,
    pedestrian_twin,
    read_case_file,
    read_track_files,
    track_file_scenario,
    write_case_file,
)
from thomas_env.data.osm import MAP_SUFFIXES, read_osm, write_osm
from thomas_env.data.report import LoadReport
from thomas_env.datatypes import FUTURE_STEPS, HISTORY_STEPS, LaneGraph, Scene
from thomas_env.errors import ConfigError, DataError

__all__ = [
    "FORMATS",
    "SPLIT_FOLDERS",
    "LoadReport",
    "av2_folder_files",
    "av2_scenario_files",
    "load_av2_spread",
    "default_data_dir",
    "flat_folder_files",
    "load_dataset",
    "load_scenes",
    "nested_track_files",
    "read_case_file",
    "read_osm",
    "read_track_files",
    "select_scenes",
    "split_dirs",
    "spread_subset",
    "write_case_file",
    "write_osm",
]

#: Values of ``format``.
FORMATS = ("auto", "interaction", "interaction-tracks", "av2")

#: split -> folder names of an INTERACTION v1.2 root, in order of preference.
SPLIT_FOLDERS = {
    "train": ("train",),
    "val": ("val", "validation"),
    "test": ("test_multi-agent", "test_multi_agent", "test"),
    "test_conditional": ("test_conditional-multi-agent", "test_conditional_multi-agent",
                         "test_conditional_multi_agent", "test_conditional"),
}


def split_dirs(root: str | Path, split: str) -> list[Path]:
    """The folders of ``root`` that :data:`SPLIT_FOLDERS` names for ``split`` and that exist,
    in order of preference (:func:`load_scenes` reads the first)."""
    root = Path(root)
    return [root / n for n in SPLIT_FOLDERS.get(split, (split,)) if (root / n).is_dir()]


def nested_track_files(root: str | Path) -> list[Path]:
    """Recorded track files one or two folders below ``root`` (``recorded_trackfiles/
    <scenario>/vehicle_tracks_NNN.csv`` of a v1.x root, or a folder of
    ``<scenario>_vehicle_tracks_NNN.csv``), which :func:`load_scenes` reads with ``root``'s
    ``maps/``; sorted, one level after the other."""
    root = Path(root)
    return glob_csv(root, "*/*vehicle_tracks_*") + glob_csv(root, "*/*/*vehicle_tracks_*")


def flat_folder_files(folder: str | Path) -> list[Path]:
    """The files :func:`load_scenes` reads one by one from a folder that has no split folder
    to read (and, beside a ``maps/``, no recorded track files below it): its recorded vehicle
    track files, else its case files (``pedestrian_tracks`` twins are read with their
    vehicle file); sorted, ``[]`` when it has none. Each file finds its map as a single file
    does (``maps/`` beside it, or up to two folders above)."""
    folder = Path(folder)
    return glob_csv(folder, "*vehicle_tracks_*") or [
        f for f in glob_csv(folder) if "pedestrian_tracks" not in f.name]


def _has_scenarios(folder: Path) -> bool:
    return next(folder.rglob("scenario_*.parquet"), None) is not None


def av2_scenario_files(root: str | Path, split: str = "val", *,
                       csv_wins: bool = True) -> list[Path]:
    """The Argoverse 2 scenario files that :func:`load_scenes` reads from folder ``root`` for
    ``split``, in load order (sorted paths); ``[]`` when it reads none there.

    * ``scenario_<id>.parquet`` directly in ``root`` (a scenario folder): those;
    * ``root`` has the split's folder (``val/``, ``train/``, ``test/``; :data:`SPLIT_FOLDERS`):
      the scenarios anywhere below it (the layout of the Argoverse 2 download), unless
      ``csv_wins`` and it holds ``.csv`` files (an INTERACTION root: ``[]``);
    * otherwise every scenario below ``root`` (a folder of scenario folders), unless ``root``
      has split folders of other splits that hold scenarios (an Argoverse 2 root without this
      split: an error, never every split at once).

    Raises:
        DataError: an Argoverse 2 root without a folder for ``split``.
    """
    root = Path(root)
    direct = sorted(root.glob("scenario_*.parquet"))
    if direct:
        return direct
    dirs = split_dirs(root, split)
    if dirs:
        if csv_wins and glob_csv(dirs[0]):
            return []
        return sorted(dirs[0].rglob("scenario_*.parquet"))
    others = sorted({d.name for name in SPLIT_FOLDERS for d in split_dirs(root, name)
                     if _has_scenarios(d)})
    if others:
        raise DataError(
            f"an Argoverse 2 root without a folder for split {split!r} (looked for "
            f"{', '.join(SPLIT_FOLDERS.get(split, (split,)))}; it has {', '.join(others)}): "
            "pass --split with one of those", file=root, field="split")
    return sorted(root.rglob("scenario_*.parquet"))


def av2_folder_files(path: str | Path | None, split: str) -> list[Path]:
    """:func:`av2_scenario_files` for any ``path`` (None: the bundled data): the scenario files
    that :func:`load_scenes` reads when ``path`` is a folder read as Argoverse 2 data, ``[]``
    otherwise and where the folder is refused (loading it raises the reason)."""
    if path is None or not Path(path).is_dir():
        return []
    try:
        return av2_scenario_files(path, split)
    except DataError:
        return []


def load_av2_spread(files: Sequence[Path], n: int,
                    report: LoadReport | None = None) -> list[Scene]:
    """The scenes of ``n`` of the Argoverse 2 scenario ``files`` (:func:`av2_folder_files`),
    evenly spread, reading only those. One scene per file, in file order: the files that
    :func:`spread_subset` picks are the scenes it would pick from loading them all."""
    return [load_scenes(f, report=report)[0] for f in spread_subset(files, n)]


def spread_subset(scenes, n: int) -> list[Scene]:
    """``n`` of ``scenes`` evenly spread over the sequence (``max(1, n)``; all when ``n`` is at
    least their number). Every scenario of a split sorted by scenario is represented, unlike the
    first ``n`` cases (on the bundled data, the first 150 are all highway)."""
    import numpy as np

    scenes = list(scenes)
    n = max(1, int(n))
    if n >= len(scenes):
        return scenes
    idx = np.unique(np.linspace(0, len(scenes) - 1, n).round().astype(int))
    return [scenes[i] for i in idx]


def select_scenes(
    data: str | Path | None = None,
    *,
    split: str = "val",
    max_cases: int | None = None,
    scenes=None,
    progress: bool = False,
    report: LoadReport | None = None,
    lenient: bool = False,
) -> list[Scene]:
    """The one way the commands, the benchmark and the studies pick their cases: ``scenes``
    when given, else :func:`load_scenes` of ``data`` (None, ``""`` or ``"default"``: the
    bundled default data), then at most ``max_cases`` of them evenly spread over the split
    (:func:`spread_subset`: every scenario is represented, not just the first file's). From a
    folder of Argoverse 2 scenarios only the picked scenarios' files are read. ``progress``:
    a progress bar over the files read, on stderr; ``report``, ``lenient``: as for
    :func:`load_scenes`.

    Raises:
        ConfigError: ``max_cases`` below 1.
        DataError: as :func:`load_scenes`.
    """
    if max_cases is not None and (isinstance(max_cases, bool) or int(max_cases) < 1):
        raise ConfigError(f"max_cases must be >= 1, got {max_cases!r}")
    if scenes is None:
        path = None if data in (None, "", "default") else data
        files = av2_folder_files(path, split)
        if files and max_cases is not None and max_cases < len(files):
            return load_av2_spread(files, max_cases, report=report)
        scenes = load_scenes(path, split=split, progress=progress, report=report,
                             lenient=lenient)
    scenes = list(scenes)
    return spread_subset(scenes, max_cases) if max_cases is not None else scenes


#: entry-point group through which a package registers the bundled data folders
#: (``default``: the generated default data; ``real_check``: the real-traffic check)
DATA_ENTRY_POINT_GROUP = "thomas_env.data"


def registered_data_dir(name: str) -> Path:
    """The data folder registered as ``name`` in the :data:`DATA_ENTRY_POINT_GROUP` entry-point
    group (this project's ``pyproject.toml`` registers the ``scenarios`` package's folders), so
    that the data layer finds the bundled data without importing the package that holds it.

    Raises:
        DataError: nothing registered under ``name`` (the package is not installed), or the
            registered function fails.
    """
    from importlib import metadata

    eps = [ep for ep in metadata.entry_points(group=DATA_ENTRY_POINT_GROUP) if ep.name == name]
    if not eps:
        raise DataError(f"no data folder {name!r} is registered (entry-point group "
                        f"{DATA_ENTRY_POINT_GROUP!r}; install the package with pip install -e .)"
                        "; pass a path", field="path")
    try:
        return Path(eps[0].load()())
    except (ImportError, AttributeError) as e:
        raise DataError(f"the registered data folder {name!r} ({eps[0].value}) cannot be "
                        f"loaded: {e}; pass a path", field="path") from e


def default_data_dir() -> Path:
    """The bundled default data (registered as ``default``: ``scenarios.default_data_dir()``)."""
    return registered_data_dir("default")


def load_scenes(
    path: str | Path | None = None,
    *,
    split: str = "val",
    map: str | Path | None = None,  # noqa: A002
    format: str = "auto",  # noqa: A002
    lenient: bool = False,
    max_cases: int | None = None,
    progress: bool = False,
    report: LoadReport | None = None,
    **kwargs,
) -> list[Scene]:
    """Load scenes from ``path`` (see the module docstring); the report is dropped.

    Args:
        path: file or folder; None (or ``"default"``, as on the command line) for the bundled
            default data.
        split: ``train``, ``val`` or ``test`` (or a folder name) for INTERACTION roots.
        map: a ``.osm``/``.osm_xy`` map for every scene, instead of looking one up.
        format: ``auto``, ``interaction``, ``interaction-tracks`` or ``av2``.
        lenient: skip bad tracks and unbuildable references (reported) instead of raising.
        max_cases: stop after this many scenes.
        progress: a progress bar over the files of a folder, on stderr (folders of more than
            one file).
        report: a :class:`LoadReport` that the load's figures are merged into (e.g. to tell
            the user about :attr:`LoadReport.missing_maps`); None: dropped.
        **kwargs: ``history``, ``future``, ``stride`` for track files.

    Returns:
        The scenes, in file order.

    Raises:
        DataError: as :func:`load_dataset`, and when nothing loads from a path that is not a
            map (a header-only file, a window longer than every track): the message gives the
            report's warnings.
    """
    scenes, got = load_dataset(path, split=split, map=map, format=format, lenient=lenient,
                               max_cases=max_cases, progress=progress, **kwargs)
    if report is not None:
        report.merge(got)
    report = got
    if not scenes and not (path is not None and Path(path).suffix.lower() in MAP_SUFFIXES):
        why = "; ".join(report.warnings) or "no cases in the files read"
        raise DataError(f"no scenes loaded: {why}", file=path if path is not None else
                        default_data_dir(), field="path")
    return scenes


def load_dataset(
    path: str | Path | None = None,
    *,
    split: str = "val",
    map: str | Path | None = None,  # noqa: A002
    format: str = "auto",  # noqa: A002
    lenient: bool = False,
    max_cases: int | None = None,
    history: int = HISTORY_STEPS,
    future: int = FUTURE_STEPS,
    stride: int = 10,
    progress: bool = False,
) -> tuple[list[Scene], LoadReport]:
    """Like :func:`load_scenes`, also returning the :class:`LoadReport`.

    Raises:
        DataError: missing path, unknown file type, bad data (naming file, row and field).
        ConfigError: unknown ``format``.
    """
    if format not in FORMATS:
        raise ConfigError(f"format must be one of {', '.join(FORMATS)}, got {format!r}")
    if max_cases is not None and (isinstance(max_cases, bool) or not isinstance(max_cases, int)
                                  or max_cases < 1):
        raise ConfigError(f"max_cases must be an integer >= 1 (or None for all), got "
                          f"{max_cases!r}")
    loader = _Loader(split=split, fmt=format, lenient=lenient, max_cases=max_cases,
                     track_kw={"history": history, "future": future, "stride": stride},
                     progress=progress)
    if path is None or path == "default":
        path = default_data_dir()
    p = Path(path)
    if not p.exists():
        raise DataError("no such file or folder", file=p, field="path")
    if map is not None:
        loader.override = read_osm(map, lenient=lenient, report=loader.report)
        loader.override_file = str(map)
    if p.is_dir():
        loader.load_dir(p)
    else:
        loader.load_file(p)
    return loader.scenes, loader.report


class _Loader:
    def __init__(self, *, split, fmt, lenient, max_cases, track_kw, progress=False) -> None:
        self.split = split
        self.progress = progress
        self.fmt = fmt
        self.lenient = lenient
        self.max_cases = max_cases
        self.track_kw = track_kw
        self.report = LoadReport()
        self.scenes: list[Scene] = []
        self.override: LaneGraph | None = None
        self.override_file = ""
        self._maps: dict[str, tuple[LaneGraph, str]] = {}

    # -- helpers -------------------------------------------------------------------------

    def each(self, files: list[Path], unit: str = "file"):
        """``files``, through a progress bar on stderr when asked for (more than one)."""
        if not self.progress or len(files) < 2:
            return files
        import sys

        from tqdm.auto import tqdm

        return tqdm(files, desc="loading", unit=unit, file=sys.stderr, leave=False,
                    dynamic_ncols=True)

    @property
    def remaining(self) -> int | None:
        if self.max_cases is None:
            return None
        return max(0, int(self.max_cases) - len(self.scenes))

    def full(self) -> bool:
        return self.remaining == 0

    def _want(self, fmt: str, path: Path) -> None:
        if self.fmt not in ("auto", fmt):
            raise DataError(f"this is {fmt} data, but format={self.fmt!r} was asked for",
                            file=path, field="format")

    def lanes_for(self, scenario: str, near: Path, maps_dir: Path | None = None):
        """(lanes, map file) for ``scenario``: the override, or maps/<scenario>.osm[_xy]."""
        if self.override is not None:
            return self.override, self.override_file
        if scenario in self._maps:
            return self._maps[scenario]
        dirs = [maps_dir] if maps_dir is not None else [
            near / "maps", near.parent / "maps", near.parent.parent / "maps"]
        for d in dirs:
            for suffix in MAP_SUFFIXES:
                f = d / f"{scenario}{suffix}"
                if f.is_file():
                    lanes = read_osm(f, lenient=self.lenient, report=self.report)
                    self._maps[scenario] = (lanes, str(f))
                    return self._maps[scenario]
        self.report.warn(f"no map maps/{scenario}.osm found for scenario {scenario!r}: "
                         "its scenes have an empty lane graph")
        if scenario not in self.report.missing_maps:
            self.report.missing_maps.append(scenario)
        self._maps[scenario] = (LaneGraph.empty(), "")
        return self._maps[scenario]

    # -- files ---------------------------------------------------------------------------

    def load_file(self, p: Path) -> None:
        from thomas_env.data._csv import is_csv

        suffix = ".csv" if is_csv(p) else p.suffix.lower()
        if suffix == ".parquet":
            self._want("av2", p)
            self.load_av2([p])
        elif suffix == ".csv":
            from thomas_env.data._csv import read_header

            header = read_header(p)
            if self.fmt == "av2":
                raise DataError("a CSV file is not Argoverse 2 data", file=p, field="format")
            if self.fmt == "interaction" or (self.fmt == "auto" and "case_id" in header):
                self.load_case_file(p)
            elif self.fmt == "interaction-tracks" or "track_id" in header:
                self.load_track_file(p)
            else:
                raise DataError(
                    "not an INTERACTION case file (no case_id column) nor a track file "
                    f"(no track_id column); columns: {', '.join(header)}",
                    file=p, row=1, field="track_id",
                )
        elif suffix in MAP_SUFFIXES:
            read_osm(p, lenient=self.lenient, report=self.report)
            self.report.set_format("lanelet2")
        else:
            raise DataError(
                f"unknown file type {suffix or '(no suffix)'!r}: expected an INTERACTION .csv, "
                "an Argoverse 2 scenario .parquet (or folder), or a .osm/.osm_xy map",
                file=p, field="suffix",
            )

    def load_case_file(self, p: Path, maps_dir: Path | None = None) -> None:
        if self.full():
            return
        self._want("interaction", p)
        scenario, _ = case_file_scenario(p)
        lanes, map_file = self.lanes_for(scenario, p.parent, maps_dir)
        self.scenes += read_case_file(p, lanes=lanes, map_file=map_file, lenient=self.lenient,
                                      report=self.report, max_cases=self.remaining)

    def load_track_file(self, p: Path, maps_dir: Path | None = None) -> None:
        if self.full():
            return
        self._want("interaction-tracks", p)
        scenario = track_file_scenario(p)
        lanes, map_file = self.lanes_for(scenario, p.parent, maps_dir)
        self.scenes += read_track_files(
            p, pedestrian_twin(p), lanes=lanes, map_file=map_file, lenient=self.lenient,
            report=self.report, max_cases=self.remaining, **self.track_kw,
        )

    def load_av2(self, parquets: list[Path]) -> None:
        from thomas_env.data.av2 import read_av2_scenario

        for q in self.each(parquets, "scenario"):
            if self.full():
                break
            self.scenes.append(read_av2_scenario(q, report=self.report))
        self.report.set_format("av2")

    # -- folders -------------------------------------------------------------------------

    def split_folder(self, root: Path) -> Path | None:
        dirs = split_dirs(root, self.split)
        return dirs[0] if dirs else None

    def load_dir(self, p: Path) -> None:
        if self.fmt in ("auto", "av2"):
            # an INTERACTION root's split folder of .csv files wins over Argoverse 2 scenarios
            # further down (a folder may hold both, e.g. scenarios in a sub-folder beside val/);
            # an Argoverse 2 root's split folder is read alone, never the other splits
            parquets = av2_scenario_files(p, self.split, csv_wins=self.fmt == "auto")
            if parquets:
                self.load_av2(parquets)
                return
            if self.fmt == "av2":
                where = self.split_folder(p)
                raise DataError("no scenario_<id>.parquet in this folder",
                                file=where if where is not None else p, field="path")
        maps_dir = p / "maps" if (p / "maps").is_dir() else None
        folder = self.split_folder(p)
        if folder is not None:
            files = glob_csv(folder)
            if not files:
                also = "" if self.fmt == "interaction" else " nor Argoverse 2 scenarios"
                raise DataError(f"no .csv case files{also} in the {folder.name}/ folder",
                                file=folder, field="split")
            for f in self.each(files):
                self.load_case_file(f, maps_dir)
            return
        if maps_dir is not None:
            # recorded track files below maps/'s folder: recorded_trackfiles/<scenario>/
            # vehicle_tracks_NNN.csv (v1.x), or a folder of <scenario>_vehicle_tracks_NNN.csv
            tracks = nested_track_files(p)
            if tracks:
                for f in self.each(tracks):
                    self.load_track_file(f, maps_dir)
                return
        files = flat_folder_files(p)
        if files:
            # the folder's own track or case files (their maps/ beside them, if any)
            for f in self.each(files):
                if "vehicle_tracks_" in f.name:
                    self.load_track_file(f)
                else:
                    self.load_file(f)
            return
        if maps_dir is not None:
            has = sorted(d.name for d in p.iterdir() if d.is_dir() and d.name != "maps"
                         and not d.name.startswith("."))
            raise DataError(
                f"an INTERACTION root without a folder for split {self.split!r} (looked for "
                f"{', '.join(SPLIT_FOLDERS.get(self.split, (self.split,)))}; it has "
                f"{', '.join(has) or 'no other folder'} beside maps/, and no case or track "
                "files of its own)",
                file=p, field="split",
            )
        raise DataError(
            "no INTERACTION case or track files, INTERACTION v1.2 root (maps/, train/, val/) "
            "or Argoverse 2 scenarios in this folder", file=p, field="path",
        )
