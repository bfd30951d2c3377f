"""INTERPRET multi-agent leaderboard files: run a predictor over INTERACTION case files and write
the submission (``thomas-env predict``).

The layout is the one of the `INTERPRET_challenge_multi-agent`_ README: one
``<scenario>_sub.csv`` per scenario (the case file's name without ``_obs`` / ``_val`` /
``_train``), packed into a single zip (``fmt="zip"``) or left as a folder of CSVs
(``fmt="csv-dir"``), with the columns
``case_id,track_id,frame_id,timestamp_ms,track_to_predict,interesting_agent,x1,y1,psi_rad1,...,
x6,y6,psi_rad6``:

* **Rows**: every ``track_to_predict`` agent of every case, the ego (``interesting_agent``) too
  (the README asks for its rows, with as many modes as the others; they are not scored), at the
  ``T = 30`` future frames ``H + 1 .. H + T`` (11..40: frame ``f`` is step ``f - 1``), with
  ``timestamp_ms`` continuing the case's last history timestamp at ``dt`` (100 ms) per frame.
  ``case_id`` is written as the dataset's files write it (``1.0``), the flags as ``0`` / ``1``.
* **Modes**: ordered by decreasing probability
  (:meth:`~thomas_env.datatypes.JointPrediction.sorted_by_probability`; the scorer reads mode
  1 as the most confident), at most :data:`MAX_MODES`. A predictor with fewer modes is written
  with its own number ``K`` (only ``x1,y1,psi_rad1`` for one mode: the format allows it), and the
  summary says so: the official scorer's CrossCollisionRate divides by 6 whatever ``K``. A CSV
  needs the same ``K`` on every row, so one run has one ``K``: ``min(6, predictor.num_modes)``
  (or the first prediction's number of modes when the predictor declares none). A case with
  fewer modes repeats its least probable mode (the min-type metrics are unchanged, the SCR
  denominator is not: counted as ``padded_cases``); a case with more keeps its ``K`` most
  probable ones (``truncated_cases``).
* **Headings**: the prediction's ``yaw`` when given, else the estimate the metrics make for a
  prediction without one (:func:`thomas_env.geometry.estimate_yaw` from the scene's current
  heading and position, the scene's ``dt`` and ``MetricConfig.yaw_min_speed``), so that
  ``thomas-env score`` on the file reproduces ``thomas-env evaluate``; wrapped into [-pi, pi).
* **Numbers**: ``decimals`` decimals (3 by default, as leaderboard files carry; headings the
  same), never a negative zero, a heading that rounds to -pi written as +pi (as
  :mod:`thomas_env.data._format` writes case files). With ``decimals=9`` scoring the file gives
  the scene-level numbers of ``evaluate`` to 1e-6.
* Agents a predictor did not forecast (``agent_valid`` False) still get rows (the format needs
  them), holding the predictor's placeholder values; ``unforecast_agents`` counts them
  (``evaluate`` counts such an agent as missed, ``score`` scores its rows).

**Conditional track** (``conditional=True``; always for the ``test_conditional-multi-agent``
split): every snapshot carries the ego's logged future as its
:class:`~thomas_env.datatypes.Condition`. The ego is the case's ``interesting_agent`` (a
conditional test file holds its rows to frame 40); on train/val files, which carry none, it is
chosen by :func:`thomas_env.evaluation.conditional.conditional_case`, the rule of
``evaluate --conditional`` (cases without an agent logged for the whole horizon are left out of
the submission and counted as ``cases_without_ego``; ``score --conditional`` leaves them out
too). The ego's rows then hold the given path. Only predictors with ``supports_condition`` take
conditions.

**Streaming and resume**: case files are read, predicted and written one scenario at a time
(memory follows the largest scenario). Each finished scenario is a part file in a work folder
beside the output (``<out>.partial/``: ``<scenario>_sub.csv`` and its ``<scenario>_sub.json``
counts), with a ``manifest.json`` of the settings (predictor, checkpoint, input files and their
sizes, split, conditional, decimals, format, batch size). ``resume=True`` keeps the finished
parts of an interrupted run and predicts the rest; it refuses when any setting differs. When
every scenario is done the parts are packed (zip members with a fixed date, so a resumed run's
zip is byte-identical to an uninterrupted one) and the work folder is removed.

.. _INTERPRET_challenge_multi-agent:
   https://github.com/interaction-dataset/INTERPRET_challenge_multi-agent
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from thomas_env.datatypes import FUTURE_STEPS, HISTORY_STEPS, JointPrediction, Scene, Snapshot
from thomas_env.errors import ConfigError, DataError, PredictorError
from thomas_env.evaluation.report import check_writable

#: columns before the modes, in file order
SUB_COLUMNS = ("case_id", "track_id", "frame_id", "timestamp_ms", "track_to_predict",
               "interesting_agent")
#: most modes the format holds (and the scorer reads)
MAX_MODES = 6
# FUTURE_STEPS [steps] predicted frames per case (3 s at 10 Hz) and HISTORY_STEPS [steps]
# history frames per case: the INTERACTION protocol's, from thomas_env.datatypes
#: decimals of the leaderboard files (positions [m] and headings [rad])
DEFAULT_DECIMALS = 3
#: largest ``decimals`` accepted (float64 holds ~15-17 significant digits)
MAX_DECIMALS = 12
#: values of ``fmt``
FORMATS = ("zip", "csv-dir")
#: predictors known to read conditions (``supports_condition``), named in errors
CONDITIONAL_PREDICTORS = ("constant-velocity-v0", "kinematic-ctra-v0", "thomas-conditional-v0")

SUB_SUFFIX = "_sub.csv"
MANIFEST = "manifest.json"
WORK_SUFFIX = ".partial"
_MANIFEST_VERSION = 1
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)  # fixed member dates: reproducible archives
_COPY_CHUNK = 1 << 20


def header(modes: int) -> str:
    """The header line (no newline) of a submission CSV with ``modes`` modes."""
    cols = list(SUB_COLUMNS)
    for m in range(1, modes + 1):
        cols += [f"x{m}", f"y{m}", f"psi_rad{m}"]
    return ",".join(cols)


def submission_scenario(path: str | Path) -> str:
    """Scenario of a case file: ``DR_CHN_Merging_ZS0_obs.csv`` -> ``DR_CHN_Merging_ZS0``."""
    from thomas_env.data.interaction import case_file_scenario

    return case_file_scenario(path)[0]


# ------------------------------------------------------------------------------------------
# one case -> rows


@dataclass(frozen=True)
class CaseRows:
    """The submission rows of one case.

    Attributes:
        lines: one CSV line per (agent, future frame), without line ends, agent by agent in
            scene order, frames in order.
        padded: the prediction had fewer modes than written (its last one repeated).
        truncated: the prediction had more modes than written (the most probable kept).
        unforecast: written agents the prediction marks as not forecast (``agent_valid``).
    """

    lines: list[str]
    padded: bool = False
    truncated: bool = False
    unforecast: int = 0


def _clean(values: np.ndarray, decimals: int, headings: np.ndarray | None = None) -> np.ndarray:
    """``values`` with every entry that would print as a negative zero made +0.0, and (where
    ``headings``) every heading that would print as -pi made +pi (one string each side)."""
    v = np.where(values == 0.0, 0.0, values)  # -0.0 -> 0.0
    tiny = np.flatnonzero((v < 0.0) & (v > -(10.0 ** -decimals)))
    flat = v.reshape(-1)
    for i in tiny.tolist():
        s = f"{flat[i]:.{decimals}f}"
        if not s.strip("-0."):
            flat[i] = 0.0
    if headings is not None:
        neg_pi = "-" + f"{math.pi:.{decimals}f}"
        cand = np.flatnonzero(headings.reshape(-1) & (flat < -math.pi + 10.0 ** -decimals))
        for i in cand.tolist():
            if f"{flat[i]:.{decimals}f}" == neg_pi:
                flat[i] = math.pi
    return v


def case_rows(
    scene: Scene,
    prediction: JointPrediction,
    *,
    modes: int,
    decimals: int = DEFAULT_DECIMALS,
    future_steps: int = FUTURE_STEPS,
    yaw_min_speed: float | None = None,
) -> CaseRows:
    """Submission rows of ``scene`` from its checked ``prediction`` (see the module docstring).

    Args:
        scene: the case, predicted at its ``current_step``.
        prediction: (L, A, T, 2) joint forecast over the scene's agents.
        modes: K written (1..6); a prediction with fewer repeats its last mode.
        decimals: decimals of positions [m] and headings [rad].
        future_steps: T.
        yaw_min_speed: [m/s] heading-hold speed of the yaw estimate (default: the metrics',
            ``MetricConfig.yaw_min_speed``).

    Returns:
        :class:`CaseRows`.
    """
    from thomas_env.geometry.yaw import estimate_yaw

    if yaw_min_speed is None:
        from thomas_env.metrics import MetricConfig

        yaw_min_speed = MetricConfig().yaw_min_speed
    agents = np.flatnonzero(scene.tracks_to_predict)
    srt = prediction.sorted_by_probability()
    n_modes = srt.num_modes
    kk = min(MAX_MODES, n_modes)
    if agents.size == 0:
        return CaseRows([], padded=kk < modes, truncated=kk > modes)
    s = scene.current_step
    tr = scene.trajectory
    t = future_steps
    xy = srt.trajectories[:kk][:, agents, :t]  # (kk, n, T, 2)
    if srt.yaw is not None:
        yaw = srt.yaw[:kk][:, agents, :t]
        yaw = (yaw + np.pi) % (2.0 * np.pi) - np.pi
    else:
        # as thomas_env.metrics.build_inputs estimates them for the metrics
        cur_yaw = tr.yaw[agents, s]
        cur_xy = np.stack([tr.x[agents, s], tr.y[agents, s]], axis=-1)
        yaw = estimate_yaw(xy, np.broadcast_to(cur_yaw, (kk, agents.size)),
                           np.broadcast_to(cur_xy, (kk, agents.size, 2)), dt=scene.dt,
                           min_speed=yaw_min_speed)
    take = np.minimum(np.arange(modes), kk - 1)  # pad: repeat the least probable mode
    xy, yaw = xy[take], yaw[take]
    n = agents.size
    # (n * T, 3 * modes): x1, y1, psi1, x2, ...
    vals = np.empty((n, t, modes, 3))
    vals[..., 0] = xy[..., 0].transpose(1, 2, 0)
    vals[..., 1] = xy[..., 1].transpose(1, 2, 0)
    vals[..., 2] = yaw.transpose(1, 2, 0)
    heading = np.zeros(vals.shape, dtype=bool)
    heading[..., 2] = True
    vals = _clean(vals, decimals, heading).reshape(n * t, modes * 3)
    fmt = ",".join([f"%.{decimals}f"] * (modes * 3))
    body = [fmt % row for row in map(tuple, vals.tolist())]
    ts0 = int(tr.timestamps_ms[s])
    dt_ms = int(round(scene.dt * 1000))
    frames = [s + 2 + j for j in range(t)]
    stamps = [ts0 + dt_ms * (j + 1) for j in range(t)]
    cid = f"{int(scene.source.case_id)}.0"
    ids = scene.agents.ids
    ia = scene.interesting_agent
    lines = []
    for ai, a in enumerate(agents.tolist()):
        head = f"{cid},{ids[a]},"
        tail = f",1,{int(ia[a])},"
        base = ai * t
        lines += [f"{head}{frames[j]},{stamps[j]}{tail}{body[base + j]}" for j in range(t)]
    unforecast = int((~srt.valid_agents[agents]).sum())
    return CaseRows(lines, padded=kk < modes, truncated=kk > modes, unforecast=unforecast)


# ------------------------------------------------------------------------------------------
# inputs


@dataclass(frozen=True)
class CaseFile:
    """One scenario's case file and its map (None: not found; predicted without lanes)."""

    scenario: str
    path: Path
    map: Path | None


def resolve_split(data: str | Path | None, split: str) -> tuple[Path, Path | None]:
    """(folder of case files, the v1.2 root or None) for ``data`` and ``split``.

    ``data`` is an INTERACTION v1.2 root (``maps/``, ``val/``, ``test_multi-agent/``, ...; None
    or ``"default"``: the bundled default data) whose ``split`` folder is read
    (:data:`thomas_env.data.SPLIT_FOLDERS`: ``test`` is ``test_multi-agent``,
    ``test_conditional`` is ``test_conditional-multi-agent``, anything else a folder name), or
    a folder of case files itself, or one case file.

    Raises:
        DataError: no such path, or a root without the split's folder.
    """
    from thomas_env.data import (
        SPLIT_FOLDERS,
        av2_scenario_files,
        default_data_dir,
        nested_track_files,
        split_dirs,
    )
    from thomas_env.data._csv import glob_csv, is_csv

    # what an INTERPRET submission is made of, for the data that is something else
    cases_only = ("the INTERPRET submission is made of the multi-agent case files "
                  "(train/val/test_multi-agent/)")
    root = default_data_dir() if data in (None, "", "default") else Path(data)
    if not root.exists():
        raise DataError("no such file or folder", file=root, field="--data")
    if root.is_file():
        if not is_csv(root):
            what = (f" (an Argoverse 2 scenario: {cases_only}; use evaluate for Argoverse 2)"
                    if root.suffix.lower() == ".parquet" else "")
            raise DataError(f"not a case file (.csv or .csv.gz){what}", file=root,
                            field="--data")
        if "vehicle_tracks_" in root.name or "pedestrian_tracks_" in root.name:
            raise DataError(f"a recorded track file, not a case file: {cases_only}; evaluate "
                            "and render read track files", file=root, field="--data")
        return root, None
    names = SPLIT_FOLDERS.get(split, (split,))
    folders = split_dirs(root, split)
    if folders:
        return folders[0], root
    if _case_files(glob_csv(root)):
        # a folder of case files (a maps/ beside them, if any, is found as for one file)
        return root, None
    if glob_csv(root, "*vehicle_tracks_*") or nested_track_files(root):
        raise DataError(f"recorded track files, not case files: {cases_only}; evaluate and "
                        "render read track files", file=root, field="--data")
    if av2_scenario_files(root, split):
        raise DataError(f"Argoverse 2 scenarios: {cases_only}; use evaluate for Argoverse 2",
                        file=root, field="--data")
    have = sorted(p.name for p in root.iterdir() if p.is_dir())
    raise DataError(
        f"no folder for split {split!r} (looked for {', '.join(n + '/' for n in names)}; "
        f"folders here: {', '.join(have) or 'none'}); use --split val, test, "
        "test_multi-agent or test_conditional-multi-agent",
        file=root, field="--split",
    )


def _case_files(paths: Sequence[Path]) -> list[Path]:
    from thomas_env.data._csv import csv_stem

    return [p for p in paths if p.is_file() and not csv_stem(p).endswith("_sub")
            and "pedestrian_tracks" not in p.name and "vehicle_tracks" not in p.name]


def find_case_files(folder: Path, root: Path | None) -> tuple[list[CaseFile], list[str]]:
    """The case files of ``folder`` (or the one file) with their maps, and warnings.

    Maps: ``maps/<scenario>.osm`` (or ``.osm_xy``) of the root, else beside the folder or up to
    two folders above it (as :func:`thomas_env.data.load_scenes` looks them up).

    Raises:
        DataError: no case files, or two for one scenario.
    """
    from thomas_env.data._csv import glob_csv
    from thomas_env.data.osm import MAP_SUFFIXES

    files = [folder] if folder.is_file() else _case_files(glob_csv(folder))
    if not files:
        raise DataError("no case files (<scenario>_obs.csv, _val.csv, _train.csv, or .csv.gz) "
                        "in this folder", file=folder, field="--data")
    near = folder.parent if folder.is_file() else folder
    map_dirs = [root / "maps"] if root is not None else [
        near / "maps", near.parent / "maps", near.parent.parent / "maps"]
    out: list[CaseFile] = []
    seen: dict[str, Path] = {}
    warnings = []
    for p in files:
        sc = submission_scenario(p)
        if sc in seen:
            raise DataError(f"two case files for scenario {sc}: {seen[sc].name} and {p.name}",
                            file=p, field="--data")
        seen[sc] = p
        found = next((d / f"{sc}{suf}" for d in map_dirs for suf in MAP_SUFFIXES
                      if (d / f"{sc}{suf}").is_file()), None)
        if found is None:
            warnings.append(f"no map maps/{sc}.osm found for scenario {sc!r}: it is predicted "
                            "without lanes")
        out.append(CaseFile(sc, p, found))
    return out, warnings


def is_conditional_split(folder: Path, split: str) -> bool:
    """Whether the split read is the conditional track's test split."""
    from thomas_env.data import SPLIT_FOLDERS

    return split == "test_conditional" or folder.name in SPLIT_FOLDERS["test_conditional"]


def _is_unconditional_test(folder: Path, split: str) -> bool:
    from thomas_env.data import SPLIT_FOLDERS

    return split == "test" or folder.name in SPLIT_FOLDERS["test"]


def check_conditional(predictor, name: str) -> None:
    """Raise :class:`~thomas_env.errors.PredictorError` unless ``predictor`` reads conditions
    (``supports_condition``); the message names the predictors that do."""
    if getattr(predictor, "supports_condition", False):
        return
    from thomas_env.predictor import list_predictors

    known = set(list_predictors())
    ok = [p for p in CONDITIONAL_PREDICTORS if p in known]
    raise PredictorError(
        "does not support conditional prediction (supports_condition is False): --conditional "
        "and the test_conditional-multi-agent split give each case's ego future, which it "
        f"cannot take; use one that does: {', '.join(ok) or 'none registered'}",
        predictor=name, field="condition")


# ------------------------------------------------------------------------------------------
# the run


@dataclass
class ScenarioStats:
    """Counts of one scenario's part file (kept beside it in the work folder)."""

    scenario: str
    cases: int = 0
    rows: int = 0
    modes: int = 0
    cases_without_ego: int = 0
    padded_cases: int = 0
    truncated_cases: int = 0
    unforecast_agents: int = 0


@dataclass
class PredictSummary:
    """What :meth:`LeaderboardJob.run` wrote.

    Attributes:
        out: the submission (zip file or folder).
        format: ``zip`` or ``csv-dir``.
        files: ``<scenario>_sub.csv`` files written (one per scenario).
        scenarios: scenarios predicted.
        cases: cases written.
        rows: data rows written.
        modes: K per row.
        decimals: decimals of the numbers.
        predictor: predictor name.
        split: the folder read.
        conditional: conditional track (the ego's future given).
        seconds: [s] wall time of this call (a resumed run counts only its own part).
        resumed_scenarios: scenarios taken from an interrupted run's finished parts.
        cases_without_ego, padded_cases, truncated_cases, unforecast_agents: see the module
            docstring.
        notes: remarks (fewer than 6 modes, missing maps, ...).
    """

    out: str
    format: str
    files: list[str]
    scenarios: int
    cases: int
    rows: int
    modes: int
    decimals: int
    predictor: str
    split: str
    conditional: bool
    seconds: float
    resumed_scenarios: int = 0
    cases_without_ego: int = 0
    padded_cases: int = 0
    truncated_cases: int = 0
    unforecast_agents: int = 0
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return asdict(self)


class Progress:
    """Progress callbacks of :meth:`LeaderboardJob.run` (this base class does nothing)."""

    def scenario(self, name: str, index: int, total: int, cases: int) -> None:
        """Scenario ``index`` (0-based) of ``total`` starts, with ``cases`` cases."""

    def advance(self, cases: int) -> None:
        """``cases`` more cases predicted and written."""


def _is_submission_dir(p: Path) -> bool:
    """A folder that holds only ``*_sub.csv`` files (safe to replace with ``force``)."""
    return all(c.is_file() and c.name.endswith(SUB_SUFFIX) for c in p.iterdir())


def _atomic_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


class LeaderboardJob:
    """A checked request to write a submission; :meth:`run` does the work.

    Every check that needs no predictor runs in the constructor, before any work: ``decimals``
    in 0..:data:`MAX_DECIMALS`, the format, the output (an existing one needs ``force``; its
    folder must be writable), the split folder and its case files (a scenario without a map is
    a warning), an interrupted run's work folder (needs ``resume`` or ``force``) and, with
    ``resume``, that its settings are these.

    Args:
        data: v1.2 root, folder of case files or one case file (None: the bundled data).
        split: split name or folder (see :func:`resolve_split`).
        out: the zip file or folder to write.
        fmt: ``zip`` or ``csv-dir``; None: ``zip`` when ``out`` ends in ``.zip``, else
            ``csv-dir``.
        decimals: decimals of positions [m] and headings [rad].
        conditional: conditional track (forced on for the conditional test split).
        batch_size: [cases] per ``predict_batch`` call.
        resume: continue the interrupted run of ``out`` (its work folder).
        force: replace an existing output (and discard an interrupted run, unless ``resume``).
        settings: extra entries of the manifest that must match on resume (the CLI puts the
            predictor id and the checkpoint here).

    Raises:
        ConfigError: bad options, an existing output without ``force``, an interrupted run
            without ``resume``/``force``, or one with other settings.
        DataError: no split folder or no case files.
    """

    def __init__(
        self,
        *,
        data: str | Path | None,
        split: str,
        out: str | Path,
        fmt: str | None = None,
        decimals: int = DEFAULT_DECIMALS,
        conditional: bool = False,
        batch_size: int = 64,
        resume: bool = False,
        force: bool = False,
        settings: dict | None = None,
    ) -> None:
        if isinstance(decimals, bool) or not isinstance(decimals, int) or \
                not 0 <= decimals <= MAX_DECIMALS:
            raise ConfigError(f"--decimals must be an integer in 0..{MAX_DECIMALS}, got "
                              f"{decimals!r}")
        if batch_size < 1:
            raise ConfigError(f"--batch-size must be >= 1, got {batch_size}")
        self.out = Path(out)
        if fmt is None:
            fmt = "zip" if self.out.name.lower().endswith(".zip") else "csv-dir"
        if fmt not in FORMATS:
            raise ConfigError(f"--format must be one of {', '.join(FORMATS)}, got {fmt!r}")
        if fmt == "csv-dir" and self.out.name.lower().endswith(".zip"):
            raise ConfigError(f"--out {self.out}: --format csv-dir writes a folder; give a "
                              "folder name (or --format zip)")
        self.fmt = fmt
        self.decimals = decimals
        self.batch_size = int(batch_size)
        self.force = force
        self.resume = resume
        self.notes: list[str] = []
        if self.out.exists():
            if not force:
                raise ConfigError(f"--out {self.out}: already exists; add --force to "
                                  "replace it")
            if fmt == "zip" and self.out.is_dir():
                raise ConfigError(f"--out {self.out}: is a folder; --format zip writes a file")
            if fmt == "csv-dir" and not self.out.is_dir():
                raise ConfigError(f"--out {self.out}: is a file; --format csv-dir writes a "
                                  "folder")
            if fmt == "csv-dir" and not _is_submission_dir(self.out):
                raise ConfigError(f"--out {self.out}: holds files other than *{SUB_SUFFIX}; "
                                  "not replacing it, even with --force")
        self.work = self.out.with_name(self.out.name + WORK_SUFFIX)
        folder = self.out.parent if str(self.out.parent) else Path(".")
        check_writable(folder, f"--out {out}: cannot write in {folder}")

        self.folder, self.root = resolve_split(data, split)
        self.files, self.warnings = find_case_files(self.folder, self.root)
        self.split = split
        forced = is_conditional_split(self.folder, split)
        if conditional and not forced and _is_unconditional_test(self.folder, split):
            raise ConfigError(
                f"--conditional: the {self.folder.name}/ files hold no ego futures (frames "
                "1..10 only); conditional submissions are made on "
                "test_conditional-multi-agent (or train/val files)")
        self.conditional = conditional or forced
        if forced and not conditional:
            self.notes.append(f"{self.folder.name}/ is the conditional track's split: the "
                              "ego's given future goes to the predictor")
        self.manifest = {
            "version": _MANIFEST_VERSION,
            **(settings or {}),
            "data": str(self.folder.resolve()),
            "split": split,
            "inputs": [[f.path.name, f.path.stat().st_size] for f in self.files],
            "maps": [None if f.map is None else f.map.name for f in self.files],
            "conditional": self.conditional,
            "decimals": decimals,
            "format": fmt,
            "batch_size": self.batch_size,
            "future_steps": FUTURE_STEPS,
        }
        self.done: dict[str, ScenarioStats] = {}
        self._check_work()

    # -- work folder ---------------------------------------------------------------------

    def _check_work(self) -> None:
        w = self.work
        if not w.exists():
            if self.resume:
                self.notes.append(f"nothing to resume in {w}: starting from the beginning")
            return
        if not w.is_dir():
            raise ConfigError(f"{w}: is a file where the work folder of --out {self.out} goes; "
                              "remove it")
        if not self.resume:
            if self.force:
                return  # discarded when the run starts
            raise ConfigError(f"{w}: an interrupted run of --out {self.out} is there; add "
                              "--resume to continue it, or --force to start over")
        if not (w / MANIFEST).exists() and not list(w.glob("*_sub.json")):
            return  # killed before anything was written: nothing to keep
        try:
            old = json.loads((w / MANIFEST).read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:
            raise ConfigError(f"{w / MANIFEST}: cannot resume, the manifest is unreadable "
                              f"({type(e).__name__}); start over with --force") from None
        diff = [k for k in sorted(set(old) | set(self.manifest))
                if old.get(k) != self.manifest.get(k)]
        if diff:
            k = diff[0]
            raise ConfigError(
                f"cannot resume {w}: it was started with other settings ({', '.join(diff)}; "
                f"{k} was {_short(old.get(k))}, now {_short(self.manifest.get(k))}); rerun "
                "with the same settings, or start over with --force (without --resume)")
        for f in self.files:
            stats = w / f"{f.scenario}_sub.json"
            part = w / f"{f.scenario}{SUB_SUFFIX}"
            if stats.is_file() and part.is_file():
                try:
                    self.done[f.scenario] = ScenarioStats(
                        **json.loads(stats.read_text(encoding="utf-8")))
                except (OSError, ValueError, TypeError):
                    continue  # redo it

    def _start_work(self) -> None:
        w = self.work
        if w.exists() and (not self.resume or not (w / MANIFEST).exists()):
            shutil.rmtree(w)
        w.mkdir(parents=True, exist_ok=True)
        if not (w / MANIFEST).is_file():
            _atomic_text(w / MANIFEST, json.dumps(self.manifest, indent=1) + "\n")

    # -- the run -------------------------------------------------------------------------

    def check_predictor(self, predictor, name: str) -> None:
        """Fail before the work when ``predictor`` cannot make this submission (a conditional
        one needs ``supports_condition``)."""
        if self.conditional:
            check_conditional(predictor, name)

    def run(self, predictor, name: str | None = None, *,
            progress: Progress | None = None,
            log: Callable[[str], None] | None = None) -> PredictSummary:
        """Predict every scenario not finished yet, then pack the submission.

        Args:
            predictor: a :class:`~thomas_env.predictor.Predictor`.
            name: its name in errors and the summary (default: its ``name``).
            progress: optional :class:`Progress`.
            log: optional callable(str) for remarks (missing maps, fewer modes).

        Returns:
            :class:`PredictSummary`.

        Raises:
            PredictorError: the predictor raised or returned a malformed prediction (the
                finished scenarios stay in the work folder: fix and rerun with ``resume``;
                where none is finished, the work folder is removed).
            DataError: a bad case file (named with its line; likewise).
        """
        t0 = time.perf_counter()
        name = name or str(getattr(predictor, "name", type(predictor).__name__))
        progress = progress or Progress()
        log = log or (lambda _m: None)
        self.check_predictor(predictor, name)
        for w in self.warnings:
            log(f"warning: {w}")
        for n in self.notes:
            log(f"note: {n}")
        self._start_work()
        declared = getattr(predictor, "num_modes", None)
        modes = min(MAX_MODES, int(declared)) if isinstance(declared, (int, np.integer)) and \
            not isinstance(declared, bool) and declared >= 1 else None
        if self.done:
            modes = next(iter(self.done.values())).modes or modes
            log(f"resuming: {len(self.done)} of {len(self.files)} scenario(s) already done")
        from thomas_env.data.interaction import read_case_file
        from thomas_env.data.osm import read_osm
        from thomas_env.datatypes import LaneGraph

        stats: dict[str, ScenarioStats] = dict(self.done)
        try:
            for i, f in enumerate(self.files):
                if f.scenario in self.done:
                    progress.scenario(f.scenario, i, len(self.files),
                                      self.done[f.scenario].cases)
                    progress.advance(self.done[f.scenario].cases)
                    continue
                lanes = read_osm(f.map) if f.map is not None else LaneGraph.empty()
                scenes = read_case_file(f.path, lanes=lanes,
                                        map_file="" if f.map is None else str(f.map))
                progress.scenario(f.scenario, i, len(self.files), len(scenes))
                st, modes = self._scenario(predictor, name, f, scenes, modes, progress)
                stats[f.scenario] = st
                del scenes, lanes
        except BaseException:
            # a run that stops before any scenario is finished leaves nothing to resume: its
            # work folder (the manifest alone) would only make the rerun ask for --resume or
            # --force
            if not list(self.work.glob("*_sub.json")):
                shutil.rmtree(self.work, ignore_errors=True)
            raise
        final = [stats[f.scenario] for f in self.files]
        k = modes or 1
        for st in final:
            st.modes = st.modes or k
        self._pack()
        summary = PredictSummary(
            out=str(self.out), format=self.fmt,
            files=[f"{f.scenario}{SUB_SUFFIX}" for f in self.files],
            scenarios=len(self.files), cases=sum(s.cases for s in final),
            rows=sum(s.rows for s in final), modes=k, decimals=self.decimals, predictor=name,
            split=self._split_name(), conditional=self.conditional,
            seconds=round(time.perf_counter() - t0, 3), resumed_scenarios=len(self.done),
            cases_without_ego=sum(s.cases_without_ego for s in final),
            padded_cases=sum(s.padded_cases for s in final),
            truncated_cases=sum(s.truncated_cases for s in final),
            unforecast_agents=sum(s.unforecast_agents for s in final),
            notes=list(self.notes) + list(self.warnings),
        )
        summary.notes += self._remarks(summary)
        return summary

    def _split_name(self) -> str:
        """The split folder's name; for one case file, the split its name gives
        (``X_val.csv``: ``val``), else ``--split``."""
        if self.folder.is_dir():
            return self.folder.name
        from thomas_env.data.interaction_layout import case_file_scenario

        return case_file_scenario(self.folder)[1] or self.split

    def _remarks(self, s: PredictSummary) -> list[str]:
        out = []
        if s.rows == 0:
            out.append(f"the submission has no rows: none of the {s.cases} case(s) has a track "
                       "to predict (its track_to_predict column, or in a file without one, a "
                       "vehicle logged at frames 10 and 40), so score has nothing to score")
        if s.modes < MAX_MODES:
            cols = "x1,y1,psi_rad1" if s.modes == 1 else f"modes 1..{s.modes}"
            out.append(f"the predictor gives {s.modes} mode(s): the files hold {cols} "
                       f"only (allowed); the official CrossCollisionRate divides by "
                       f"{MAX_MODES} whatever K (thomas-env score divides by K={s.modes})")
        if s.cases_without_ego:
            out.append(f"conditional: {s.cases_without_ego} case(s) have no agent logged for "
                       "the whole horizon to condition on and are not in the submission "
                       "(score --conditional leaves them out too)")
        if s.padded_cases:
            out.append(f"{s.padded_cases} case(s) had fewer than {s.modes} modes: their least "
                       "probable mode is repeated (SCR counts it again)")
        if s.truncated_cases:
            out.append(f"{s.truncated_cases} case(s) had more than {s.modes} modes: the "
                       f"{s.modes} most probable are written")
        if s.unforecast_agents:
            out.append(f"{s.unforecast_agents} written agent(s) were not forecast by the "
                       "predictor (agent_valid False): their rows hold its placeholder values")
        return out

    def _snapshots(self, scenes: list[Scene], f: CaseFile) -> tuple[list[Scene], list, int]:
        """(scenes to predict (the ego marked when conditional), their snapshots, cases
        left out for want of an ego)."""
        if not self.conditional:
            return scenes, [Snapshot.from_scene(s, history_steps=HISTORY_STEPS,
                                                future_steps=FUTURE_STEPS) for s in scenes], 0
        from thomas_env.evaluation.conditional import conditional_case

        kept, snaps, without = [], [], 0
        for s in scenes:
            ia = np.flatnonzero(s.interesting_agent)
            case = conditional_case(s, FUTURE_STEPS)
            if ia.size and (case is None or not case[0].interesting_agent[ia[0]]):
                raise DataError(
                    f"case {s.source.case_id}: its interesting_agent {s.agents.ids[ia[0]]} is "
                    f"not logged at frames {HISTORY_STEPS + 1}..{HISTORY_STEPS + FUTURE_STEPS}: "
                    "no ego future to condition on (conditional runs need "
                    "test_conditional-multi-agent files, or train/val files)",
                    file=f.path, field="interesting_agent")
            if case is None:
                without += 1
                continue
            marked, cond = case
            kept.append(marked)
            snaps.append(Snapshot.from_scene(marked, history_steps=HISTORY_STEPS,
                                             future_steps=FUTURE_STEPS, condition=cond))
        return kept, snaps, without

    def _scenario(self, predictor, name, f: CaseFile, scenes, modes, progress):
        from thomas_env.predictor import checked_predict_batch

        scenes, snaps, without = self._snapshots(scenes, f)
        st = ScenarioStats(f.scenario, cases_without_ego=without)
        if without:
            progress.advance(without)
        part = self.work / f"{f.scenario}{SUB_SUFFIX}"
        tmp = part.with_name(part.name + ".tmp")
        fh = None
        try:
            for lo in range(0, len(scenes), self.batch_size):
                chunk = scenes[lo: lo + self.batch_size]
                preds = checked_predict_batch(predictor, snaps[lo: lo + self.batch_size], name)
                if modes is None:
                    modes = min(MAX_MODES, max(p.num_modes for p in preds))
                if fh is None:
                    fh = open(tmp, "w", encoding="utf-8", newline="\n")  # noqa: SIM115
                    fh.write(header(modes) + "\n")
                lines: list[str] = []
                for sc, p in zip(chunk, preds, strict=True):
                    rows = case_rows(sc, p, modes=modes, decimals=self.decimals)
                    lines += rows.lines
                    st.padded_cases += rows.padded
                    st.truncated_cases += rows.truncated
                    st.unforecast_agents += rows.unforecast
                st.cases += len(chunk)
                st.rows += len(lines)
                if lines:
                    fh.write("\n".join(lines) + "\n")
                progress.advance(len(chunk))
            if fh is None:  # no case to predict: a header-only file
                fh = open(tmp, "w", encoding="utf-8", newline="\n")  # noqa: SIM115
                fh.write(header(modes or 1) + "\n")
        finally:
            if fh is not None:
                fh.close()
        st.modes = modes or 0
        os.replace(tmp, part)
        _atomic_text(self.work / f"{f.scenario}_sub.json", json.dumps(asdict(st)) + "\n")
        return st, modes

    def _pack(self) -> None:
        parts = [self.work / f"{f.scenario}{SUB_SUFFIX}" for f in self.files]
        if self.fmt == "zip":
            tmp = self.out.with_name(f".{self.out.name}.tmp-{os.getpid()}")
            try:
                with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
                    for p in parts:
                        info = zipfile.ZipInfo(p.name, date_time=_ZIP_DATE)
                        info.compress_type = zipfile.ZIP_DEFLATED
                        info.external_attr = 0o644 << 16
                        with open(p, "rb") as src, zf.open(info, "w") as dst:
                            shutil.copyfileobj(src, dst, _COPY_CHUNK)
                os.replace(tmp, self.out)
            finally:
                if tmp.exists():
                    tmp.unlink()
        else:
            tmp = self.out.with_name(f".{self.out.name}.tmp-{os.getpid()}")
            if tmp.exists():
                shutil.rmtree(tmp)
            tmp.mkdir()
            for p in parts:
                os.replace(p, tmp / p.name)
            if self.out.exists():
                shutil.rmtree(self.out)
            os.replace(tmp, self.out)
        shutil.rmtree(self.work)


def _short(v: object, n: int = 60) -> str:
    r = json.dumps(v)
    return r if len(r) <= n else r[: n - 3] + "..."


__all__ = [
    "DEFAULT_DECIMALS",
    "FORMATS",
    "MAX_DECIMALS",
    "MAX_MODES",
    "SUB_COLUMNS",
    "CaseFile",
    "CaseRows",
    "LeaderboardJob",
    "PredictSummary",
    "Progress",
    "ScenarioStats",
    "case_rows",
    "check_conditional",
    "find_case_files",
    "header",
    "resolve_split",
]
