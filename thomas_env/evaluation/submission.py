"""INTERPRET multi-agent submission scoring (``thomas-env score``).

A submission is a directory or a ``.zip`` of ``<scenario>_sub.csv`` files with the columns
``case_id,track_id,frame_id,timestamp_ms,track_to_predict,interesting_agent,x1,y1,psi_rad1,
...,x6,y6,psi_rad6`` in any order (extra columns ignored; ``case_id,track_id,frame_id`` and at
least ``x1,y1`` required; 1 to 6 modes; ``psi_rad<i>`` optional: without it headings are
estimated from the positions, :func:`thomas_env.geometry.yaw.estimate_yaw`). Modes are taken in
column order (mode 1 first) with equal probabilities.

The ground truth is a directory of INTERACTION case files (``<scenario>_val.csv``, or files
with ``track_to_predict,interesting_agent`` columns such as ``<scenario>_gt.csv``), read with
:func:`thomas_env.data.interaction.read_case_file`. Frame ``f`` of a case is step ``f - 1``:
the history is frames 1..10 and the submission must cover frames 11..40 of every scored agent
(``track_to_predict`` and not ``interesting_agent``; files without those columns use the
reader's train/val rule).

Rules:

* The ego (``interesting_agent``) is excluded from every metric except EgoCollisionRate, where
  its logged future is checked against the scored agents' predictions. Rows of the ego in the
  submission are accepted and ignored.
* Missing cases, tracks or frames fail with a list (the first 20 and a count); with
  ``allow_missing`` an agent with any missing frame counts as missed in every mode and is left
  out of the displacement errors and collision checks, and the result says how many.
* Rows matching no scored agent's future frame (other tracks, history frames, unknown cases)
  are counted and listed (first 20) in the result; they do not fail the scoring.
* NaN/inf coordinates, non-numeric cells, duplicate rows, modes missing on some rows but not
  others, files with different numbers of modes, or a ground-truth directory without a matching
  file raise :class:`~thomas_env.errors.SubmissionError` naming the file and the row (CSV line,
  header = 1).
* CrossCollisionRate is (colliding modes) / K: the official scorer divides by 6; with fewer
  modes this divides by K and the result's notes say so. Collisions use the INTERPRET circle
  model unless another kernel is chosen.
"""

from __future__ import annotations

import io
import math
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from thomas_env.datatypes import JointPrediction, Scene
from thomas_env.errors import DataError, SubmissionError
from thomas_env.metrics import (
    MetricConfig,
    aggregate,
    build_inputs,
    compute_metrics,
    concat_values,
)

#: our metric name -> INTERPRET leaderboard name (the keys of ``overall``)
LEADERBOARD = {
    "minSADE": "minJointADE",
    "minSFDE": "minJointFDE",
    "SMR": "minJointMR",
    "SCR": "CrossCollisionRate",
    "cSMR": "ConsistentMinJointMR",
    "EgoCollisionRate": "EgoCollisionRate",
}
MAX_MODES = 6
FUTURE_FRAMES = 30
LIST_LIMIT = 20  # entries shown in missing / extra lists

_SUB_SUFFIX = "_sub.csv"
_GT_SUFFIXES = ("_val", "_gt", "_train", "_test")
_INT_STR = re.compile(r"^[+-]?\d+(\.0*)?$")


# ------------------------------------------------------------------------------------------
# reading the submission


@dataclass(frozen=True, eq=False)
class SubmissionFile:
    """One parsed ``<scenario>_sub.csv``.

    Attributes:
        scenario: scenario name (file name without ``_sub.csv``).
        file: where it came from (path, or ``archive.zip:member``).
        case: (R,) int64 case ids.
        track: (R,) str track ids (``"3"``, ``"P4"``; integral floats normalised).
        frame: (R,) int64 frame ids.
        xy: (R, K, 2) float64 positions [m].
        psi: (R, K) float64 headings [rad], or None when the file has no ``psi_rad`` columns.
        line: (R,) int64 CSV line of each row (header = 1).
    """

    scenario: str
    file: str
    case: np.ndarray
    track: np.ndarray
    frame: np.ndarray
    xy: np.ndarray
    psi: np.ndarray | None
    line: np.ndarray

    @property
    def num_modes(self) -> int:
        return int(self.xy.shape[1])


def _norm_id(s: str) -> str:
    s = s.strip()
    if _INT_STR.match(s):
        return str(int(float(s)))
    return s


def _read_csv_bytes(data: bytes, name: str):
    import pyarrow as pa
    import pyarrow.csv as pacsv

    text = data.lstrip(b"\xef\xbb\xbf")
    first = text.split(b"\n", 1)[0].decode("utf-8", "replace").strip("\r")
    header = [c.strip() for c in first.split(",")]
    if not first.strip():
        raise SubmissionError("empty file or empty header line", file=name, row=1)
    if len(set(header)) != len(header):
        dup = sorted({c for c in header if header.count(c) > 1})
        raise SubmissionError(f"duplicate columns {dup}", file=name, row=1)
    try:
        table = pacsv.read_csv(
            pa.BufferReader(text),
            read_options=pacsv.ReadOptions(column_names=header, skip_rows=1),
            convert_options=pacsv.ConvertOptions(
                column_types={c: pa.string() for c in header}, strings_can_be_null=False
            ),
        )
    except pa.ArrowInvalid as e:
        raise SubmissionError(f"cannot parse CSV: {e}", file=name) from e
    # data row -> file line (blank lines are skipped by the reader)
    lines = []
    for lineno, raw in enumerate(text.split(b"\n"), start=1):
        if lineno > 1 and raw.strip(b"\r"):
            lines.append(lineno)
    line = np.asarray(lines[: table.num_rows], dtype=np.int64)
    return header, table, line


def _strings(table, col: str) -> np.ndarray:
    return np.asarray(table.column(col).to_pylist(), dtype=object)


def _floats(table, col: str, name: str, line: np.ndarray, allow_empty: bool = False):
    """(values float64, present bool); non-numeric -> SubmissionError naming the row."""
    import pyarrow as pa
    import pyarrow.compute as pc

    arr = pc.utf8_trim_whitespace(table.column(col))
    empty = np.asarray(pc.equal(arr, "").to_numpy(zero_copy_only=False), dtype=bool)
    if empty.any() and not allow_empty:
        i = int(np.flatnonzero(empty)[0])
        raise SubmissionError(f"empty {col}", file=name, row=int(line[i]))
    filled = pc.if_else(pc.equal(arr, ""), "0", arr)
    try:
        vals = np.asarray(pc.cast(filled, pa.float64()).to_numpy(zero_copy_only=False), float)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        for i, v in enumerate(filled.to_pylist()):
            try:
                float(v)
            except ValueError:
                raise SubmissionError(
                    f"{col}: {v!r} is not a number", file=name, row=int(line[i])
                ) from None
        raise
    return vals, ~empty


def parse_submission_csv(data: bytes, name: str, scenario: str) -> SubmissionFile:
    """Parse one submission CSV (bytes) into a :class:`SubmissionFile`.

    Raises:
        SubmissionError: missing columns, non-numeric or non-finite cells, modes missing on
            some rows, duplicate (case, track, frame) rows; naming the file and the line.
    """
    header, table, line = _read_csv_bytes(data, name)
    cols = set(header)
    missing = [c for c in ("case_id", "track_id", "frame_id", "x1", "y1") if c not in cols]
    if missing:
        raise SubmissionError(f"missing columns {missing} (header: {header})", file=name, row=1)
    k = 0
    while k < MAX_MODES and f"x{k + 1}" in cols:
        k += 1
    for i in range(1, MAX_MODES + 1):
        if (f"x{i}" in cols) != (f"y{i}" in cols):
            raise SubmissionError(f"x{i} and y{i} must both be present", file=name, row=1)
        if i > k and f"x{i}" in cols:
            raise SubmissionError(f"x{i} present but x{k + 1} missing", file=name, row=1)
    has_psi = [f"psi_rad{i}" in cols for i in range(1, k + 1)]
    if any(has_psi) and not all(has_psi):
        raise SubmissionError(
            f"psi_rad columns for some modes only ({[i + 1 for i, h in enumerate(has_psi) if h]})",
            file=name,
            row=1,
        )
    n = table.num_rows
    case_f, _ = _floats(table, "case_id", name, line)
    frame_f, _ = _floats(table, "frame_id", name, line)
    for arr, col in ((case_f, "case_id"), (frame_f, "frame_id")):
        bad = ~np.isfinite(arr) | (arr != np.round(arr))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise SubmissionError(f"{col} {arr[i]!r} is not an integer", file=name,
                                  row=int(line[i]))
    track = np.asarray([_norm_id(s) for s in _strings(table, "track_id")], dtype=object)
    if n and (track == "").any():
        i = int(np.flatnonzero(track == "")[0])
        raise SubmissionError("empty track_id", file=name, row=int(line[i]))
    xy = np.zeros((n, k, 2))
    psi = np.zeros((n, k)) if all(has_psi) and k else None
    present = np.zeros((n, k), bool)
    for m in range(k):
        cells = [f"x{m + 1}", f"y{m + 1}"] + ([f"psi_rad{m + 1}"] if psi is not None else [])
        got = []
        for c in cells:
            v, p = _floats(table, c, name, line, allow_empty=True)
            got.append((v, p))
        ps = np.stack([p for _, p in got], axis=1)
        partial = ps.any(1) & ~ps.all(1)
        if partial.any():
            i = int(np.flatnonzero(partial)[0])
            raise SubmissionError(
                f"mode {m + 1} is incomplete ({', '.join(cells)} must all be given)",
                file=name,
                row=int(line[i]),
            )
        present[:, m] = ps[:, 0]
        xy[:, m, 0], xy[:, m, 1] = got[0][0], got[1][0]
        if psi is not None:
            psi[:, m] = got[2][0]
        vals = np.stack([v for v, _ in got], axis=1)
        bad = present[:, m] & ~np.isfinite(vals).all(1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise SubmissionError(
                f"non-finite value in mode {m + 1} ({', '.join(cells)})", file=name,
                row=int(line[i]),
            )
    counts = present.sum(1)
    # modes must be filled from mode 1 on, and every row must have the same number
    gaps = (present[:, 1:] & ~present[:, :-1]).any(1) if k > 1 else np.zeros(n, bool)
    if gaps.any():
        i = int(np.flatnonzero(gaps)[0])
        raise SubmissionError("a mode is given after an empty one", file=name, row=int(line[i]))
    if n:
        if (counts == 0).any():
            i = int(np.flatnonzero(counts == 0)[0])
            raise SubmissionError("row without any mode", file=name, row=int(line[i]))
        kf = int(counts[0])
        diff = counts != kf
        if diff.any():
            i = int(np.flatnonzero(diff)[0])
            raise SubmissionError(
                f"row has {int(counts[i])} modes, line {int(line[0])} has {kf}: every agent "
                "needs the same number of modes",
                file=name,
                row=int(line[i]),
            )
        xy = xy[:, :kf]
        psi = None if psi is None else psi[:, :kf]
    case = case_f.astype(np.int64)
    frame = frame_f.astype(np.int64)
    # duplicates
    if n:
        _, tcode = np.unique(track.astype(str), return_inverse=True)
        key = (case - case.min()) * (int(tcode.max()) + 1) * 10_000 + tcode * 10_000 + (
            frame - frame.min()
        )
        order = np.argsort(key, kind="stable")
        dup = np.flatnonzero(key[order][1:] == key[order][:-1])
        if dup.size:
            i, j = int(order[dup[0]]), int(order[dup[0] + 1])
            raise SubmissionError(
                f"duplicate row for case {case[j]} track {track[j]} frame {frame[j]} "
                f"(first at line {int(line[i])})",
                file=name,
                row=int(line[j]),
            )
    return SubmissionFile(scenario, name, case, track, frame, xy, psi, line)


def read_submission(path: str | Path) -> dict[str, SubmissionFile]:
    """Read every ``<scenario>_sub.csv`` of a directory (recursively) or a ``.zip`` (or one
    such file).

    Returns:
        scenario -> :class:`SubmissionFile`.

    Raises:
        SubmissionError: no submission files, the same scenario twice, files with different
            numbers of modes, or any parse error (see :func:`parse_submission_csv`).
    """
    path = Path(path)
    files: list[tuple[str, str, bytes]] = []
    if path.is_dir():
        for p in sorted(path.rglob(f"*{_SUB_SUFFIX}")):
            files.append((p.name[: -len(_SUB_SUFFIX)], str(p), p.read_bytes()))
    elif path.is_file() and zipfile.is_zipfile(path):
        with zipfile.ZipFile(path) as zf:
            for info in sorted(zf.infolist(), key=lambda i: i.filename):
                base = info.filename.rsplit("/", 1)[-1]
                if info.is_dir() or not base.endswith(_SUB_SUFFIX) or base.startswith("._"):
                    continue
                files.append((base[: -len(_SUB_SUFFIX)], f"{path}:{info.filename}",
                              zf.read(info)))
    elif path.is_file() and path.name.endswith(_SUB_SUFFIX):
        files.append((path.name[: -len(_SUB_SUFFIX)], str(path), path.read_bytes()))
    elif path.is_file():
        raise SubmissionError(
            f"not a directory, a zip archive or a *{_SUB_SUFFIX} file", file=path
        )
    else:
        raise SubmissionError("no such file or directory", file=path)
    if not files:
        raise SubmissionError(f"no *{_SUB_SUFFIX} files found", file=path)
    out: dict[str, SubmissionFile] = {}
    for scenario, name, data in files:
        if scenario in out:
            raise SubmissionError(
                f"scenario {scenario} also in {out[scenario].file}", file=name
            )
        out[scenario] = parse_submission_csv(data, name, scenario)
    ks = {s.num_modes for s in out.values() if s.case.size}
    if len(ks) > 1:
        first = next(iter(out.values()))
        for s in out.values():
            if s.case.size and s.num_modes != first.num_modes:
                raise SubmissionError(
                    f"{s.num_modes} modes, {first.file} has {first.num_modes}: every agent "
                    "needs the same number of modes",
                    file=s.file,
                    row=int(s.line[0]),
                )
    return out


# ------------------------------------------------------------------------------------------
# ground truth


def gt_scenario(path: Path) -> str:
    """Scenario of a ground-truth file name: ``X_val.csv`` / ``X_gt.csv`` / ``X.csv`` -> X."""
    stem = path.stem
    for suf in _GT_SUFFIXES:
        if stem.endswith(suf):
            return stem[: -len(suf)]
    return stem


def find_ground_truth(gt_dir: str | Path) -> dict[str, Path]:
    """scenario -> ground-truth case file in ``gt_dir`` (``_obs`` files are not ground truth)."""
    gt_dir = Path(gt_dir)
    if not gt_dir.is_dir():
        raise SubmissionError("ground truth must be a directory of case files", file=gt_dir)
    out: dict[str, Path] = {}
    for p in sorted(gt_dir.rglob("*.csv")):
        if p.stem.endswith("_obs") or p.name.endswith(_SUB_SUFFIX):
            continue
        sc = gt_scenario(p)
        if sc in out:
            raise SubmissionError(f"two ground-truth files for scenario {sc}: {out[sc]}", file=p)
        out[sc] = p
    if not out:
        raise SubmissionError("no ground-truth case files (*.csv) found", file=gt_dir)
    return out


def read_ground_truth(path: Path) -> list[Scene]:
    """Scenes of one ground-truth case file (:func:`read_case_file`)."""
    from thomas_env.data.interaction import read_case_file

    try:
        return read_case_file(path)
    except DataError as e:
        raise SubmissionError(f"bad ground truth: {e.message}", file=e.file or path,
                              row=e.row) from e


# ------------------------------------------------------------------------------------------
# scoring


@dataclass
class SubmissionScore:
    """Result of :func:`score_submission`.

    Attributes:
        overall: leaderboard metrics over every case (fractions) and ``cases``.
        per_scenario: scenario -> the same keys.
        marginal: minADE / minFDE / MR over every case (fractions), for reference.
        modes: K used.
        kernel: collision kernel.
        missing_agents: scored agents counted as missed because rows were missing.
        missing: the first entries of what is missing, and ``missing_count``.
        extra_rows: rows matching no scored agent's future frame; ``extra`` the first ones.
        ego_rows: rows of the ego (accepted, not scored).
        notes: protocol remarks.
    """

    overall: dict
    per_scenario: dict
    marginal: dict
    modes: int
    kernel: str
    missing_agents: int = 0
    missing: list = field(default_factory=list)
    missing_count: int = 0
    extra_rows: int = 0
    extra: list = field(default_factory=list)
    ego_rows: int = 0
    notes: list = field(default_factory=list)

    def to_dict(self) -> dict:
        def clean(d):
            return {k: (None if isinstance(v, float) and math.isnan(v) else v)
                    for k, v in d.items()}

        return {
            "overall": clean(self.overall),
            "per_scenario": {k: clean(v) for k, v in self.per_scenario.items()},
            "marginal": clean(self.marginal),
            "modes": self.modes,
            "kernel": self.kernel,
            "missing_agents": self.missing_agents,
            "missing_count": self.missing_count,
            "missing": self.missing,
            "extra_rows": self.extra_rows,
            "extra": self.extra,
            "ego_rows": self.ego_rows,
            "notes": self.notes,
        }


def _leaderboard(agg: dict) -> dict:
    out = {LEADERBOARD[k]: agg[k] for k in LEADERBOARD}
    out["cases"] = agg["cases"]
    return out


def _frames_text(frames: list[int]) -> str:
    runs, start, prev = [], None, None
    for f in frames:
        if start is None:
            start = prev = f
        elif f == prev + 1:
            prev = f
        else:
            runs.append((start, prev))
            start = prev = f
    if start is not None:
        runs.append((start, prev))
    return ",".join(f"{a}" if a == b else f"{a}-{b}" for a, b in runs)


def _match_scenario(scenes: list[Scene], sub: SubmissionFile | None, k: int, scenario: str):
    """JointPredictions for ``scenes`` from ``sub``; missing entries, extra/ego row counts."""
    missing: list[str] = []
    missing_agents = 0
    used = np.zeros(0 if sub is None else sub.case.size, bool)
    ego_rows = np.zeros_like(used)
    if sub is not None and sub.case.size:
        tracks, tcode = np.unique(sub.track.astype(str), return_inverse=True)
        tindex = {t: i for i, t in enumerate(tracks.tolist())}
        fmin = int(sub.frame.min())
        span = int(sub.frame.max()) - fmin + 1
        cmin = int(sub.case.min())
        key = ((sub.case - cmin) * len(tracks) + tcode) * span + (sub.frame - fmin)
        order = np.argsort(key)
        skey = key[order]
        cases_present = set(np.unique(sub.case).tolist())
    else:
        tindex, cases_present = {}, set()

    def lookup(case: int, track: str, frames: np.ndarray) -> np.ndarray:
        """Row index per frame, -1 where absent."""
        if track not in tindex:
            return np.full(frames.shape, -1)
        f = frames - fmin
        ok = (f >= 0) & (f < span)
        c = case - cmin
        q = ((c * len(tindex) + tindex[track]) * span + np.where(ok, f, 0)).astype(np.int64)
        pos = np.searchsorted(skey, q).clip(0, len(skey) - 1)
        hit = ok & (skey[pos] == q)
        return np.where(hit, order[pos], -1)

    preds = []
    for sc in scenes:
        a = sc.num_agents
        frames = np.arange(sc.history_steps, sc.history_steps + FUTURE_FRAMES) + 1
        traj = np.zeros((k, a, FUTURE_FRAMES, 2))
        yaw = np.zeros((k, a, FUTURE_FRAMES))
        have = np.zeros(a, bool)
        case = int(sc.source.case_id)
        scored = sc.tracks_to_predict & ~sc.interesting_agent
        if sc.future_steps < FUTURE_FRAMES:
            raise SubmissionError(
                f"ground-truth case {case} has {sc.future_steps} future frames, "
                f"{FUTURE_FRAMES} are needed",
                file=sc.source.file,
            )
        if case not in cases_present and scored.any():
            missing.append(f"{scenario} case {case}")
            missing_agents += int(scored.sum())
        for i in range(a):
            tid = str(sc.agents.ids[i])
            if sc.interesting_agent[i] and sub is not None:
                rows = lookup(case, tid, np.arange(1, sc.num_steps + 1))
                ego_rows[rows[rows >= 0]] = True
                continue
            if not scored[i] or sub is None:
                continue
            rows = lookup(case, tid, frames)
            found = rows >= 0
            used[rows[found]] = True
            if found.all():
                traj[:, i] = sub.xy[rows, :k].transpose(1, 0, 2)
                if sub.psi is not None:
                    yaw[:, i] = sub.psi[rows, :k].T
                have[i] = True
            elif case in cases_present:
                missing_agents += 1
                if not found.any():
                    missing.append(f"{scenario} case {case} track {tid}")
                else:
                    missing.append(
                        f"{scenario} case {case} track {tid} frames "
                        f"{_frames_text(frames[~found].tolist())}"
                    )
        preds.append(
            JointPrediction(
                trajectories=traj,
                probabilities=np.full(k, 1.0 / k),
                yaw=None if sub is None or sub.psi is None else yaw,
                agent_valid=have,
            )
        )
    extra_idx = np.flatnonzero(~used & ~ego_rows)
    extra = []
    if sub is not None:
        for i in extra_idx[:LIST_LIMIT].tolist():
            extra.append(
                f"{sub.file} line {int(sub.line[i])}: case {int(sub.case[i])} track "
                f"{sub.track[i]} frame {int(sub.frame[i])}"
            )
    return preds, missing, missing_agents, int(extra_idx.size), extra, int(ego_rows.sum())


def score_submission(
    submission: str | Path | dict[str, SubmissionFile],
    ground_truth: str | Path | dict[str, list[Scene]],
    *,
    k: int = 6,
    allow_missing: bool = False,
    config: MetricConfig | None = None,
    progress=None,
) -> SubmissionScore:
    """Score an INTERPRET submission against ground-truth case files.

    Args:
        submission: directory or zip (or the result of :func:`read_submission`).
        ground_truth: directory of case files (or scenario -> scenes).
        k: modes used: the first ``min(k, K)`` columns of the submission.
        allow_missing: count agents with missing rows as missed instead of failing.
        config: metric options (``k`` is overridden; default circles, own-speed miss test).
        progress: optional callable(str) for progress lines.

    Returns:
        :class:`SubmissionScore`.

    Raises:
        SubmissionError: bad files (named with the row), a submission scenario without ground
            truth, or missing rows without ``allow_missing``.
    """
    if k < 1 or k > MAX_MODES:
        raise SubmissionError(f"--k must be in 1..{MAX_MODES}, got {k}")
    subs = submission if isinstance(submission, dict) else read_submission(submission)
    if isinstance(ground_truth, dict):
        gt_scenes = ground_truth
        gt_files = {sc: None for sc in ground_truth}
        gt_where = "the ground truth"
    else:
        gt_files = find_ground_truth(ground_truth)
        gt_scenes = None
        gt_where = str(ground_truth)
    unknown = sorted(set(subs) - set(gt_files))
    if unknown:
        s = subs[unknown[0]]
        raise SubmissionError(
            f"no ground-truth file for scenario {unknown[0]} in {gt_where} (looked for "
            f"{unknown[0]}{{{','.join(_GT_SUFFIXES)}}}.csv; have: "
            f"{', '.join(sorted(gt_files)) or 'none'})",
            file=s.file,
        )
    file_k = max((s.num_modes for s in subs.values() if s.case.size), default=1)
    kk = min(k, file_k)
    cfg = MetricConfig() if config is None else config
    import dataclasses

    cfg = dataclasses.replace(cfg, k=kk, metrics=None)
    notes = []
    if kk < k:
        notes.append(f"the submission has {file_k} modes; scored with K={kk} (asked for {k})")
    if kk < MAX_MODES:
        notes.append(
            f"CrossCollisionRate divided by K={kk} (the official scorer divides by 6)"
        )
    if any(s.psi is None for s in subs.values()):
        notes.append("no psi_rad columns: headings estimated from the predicted positions")

    per_values = {}
    per_scenario = {}
    missing: list[str] = []
    missing_agents = extra_rows = ego_rows = 0
    extra: list[str] = []
    for scenario in sorted(gt_files):
        scenes = gt_scenes[scenario] if gt_scenes is not None else read_ground_truth(
            gt_files[scenario]
        )
        if progress is not None:
            progress(f"scoring {scenario}: {len(scenes)} cases")
        sub = subs.get(scenario)
        if sub is not None and sub.num_modes != file_k and sub.case.size:
            raise SubmissionError(f"{sub.num_modes} modes, other files have {file_k}",
                                  file=sub.file)
        preds, miss, n_miss, n_extra, ex, n_ego = _match_scenario(scenes, sub, kk, scenario)
        missing += miss
        missing_agents += n_miss
        extra_rows += n_extra
        ego_rows += n_ego
        extra += ex
        if not scenes:
            continue
        inputs = build_inputs(scenes, preds, k=kk, future_steps=FUTURE_FRAMES,
                              yaw_min_speed=cfg.yaw_min_speed)
        vals = compute_metrics(inputs, cfg)
        per_values[scenario] = vals
        per_scenario[scenario] = _leaderboard(aggregate(vals))
    if missing and not allow_missing:
        shown = "; ".join(missing[:LIST_LIMIT])
        more = f" (first {LIST_LIMIT} of {len(missing)})" if len(missing) > LIST_LIMIT else ""
        raise SubmissionError(
            f"{len(missing)} missing entries ({missing_agents} scored agents){more}: {shown}. "
            "Use --allow-missing to count missing agents as misses."
        )
    if missing_agents:
        notes.append(f"{missing_agents} scored agents had missing rows and count as misses")
    if extra_rows:
        notes.append(f"{extra_rows} rows match no scored agent's future frame (ignored)")
    allv = concat_values(list(per_values.values()))
    agg = aggregate(allv) if allv else {n: float("nan") for n in list(LEADERBOARD) + [
        "minADE", "minFDE", "MR"]} | {"cases": 0}
    return SubmissionScore(
        overall=_leaderboard(agg),
        per_scenario=per_scenario,
        marginal={"minADE": agg["minADE"], "minFDE": agg["minFDE"], "MR": agg["MR"]},
        modes=kk,
        kernel=cfg.collision,
        missing_agents=missing_agents,
        missing=missing[:LIST_LIMIT],
        missing_count=len(missing),
        extra_rows=extra_rows,
        extra=extra[:LIST_LIMIT],
        ego_rows=ego_rows,
        notes=notes,
    )


def format_score(score: SubmissionScore) -> str:
    """Text table: overall and per-scenario leaderboard metrics (rates as fractions)."""
    keys = list(LEADERBOARD.values())
    heads = ["scenario", *keys, "cases"]
    rows = [["overall"] + [score.overall[k] for k in keys] + [score.overall["cases"]]]
    for sc, d in score.per_scenario.items():
        rows.append([sc] + [d[k] for k in keys] + [d["cases"]])

    def cell(v):
        if isinstance(v, float):
            return "nan" if math.isnan(v) else f"{v:.4f}"
        return str(v)

    table = [heads] + [[cell(v) for v in r] for r in rows]
    widths = [max(len(r[i]) for r in table) for i in range(len(heads))]
    out = io.StringIO()
    for j, r in enumerate(table):
        out.write("  ".join(c.ljust(w) if i == 0 else c.rjust(w)
                            for i, (c, w) in enumerate(zip(r, widths, strict=True))).rstrip())
        out.write("\n")
        if j == 0:
            out.write("  ".join("-" * w for w in widths) + "\n")
    out.write(
        f"K={score.modes}, collision kernel: {score.kernel}; marginal minADE "
        f"{cell(score.marginal['minADE'])}, minFDE {cell(score.marginal['minFDE'])}, MR "
        f"{cell(score.marginal['MR'])}\n"
    )
    for n in score.notes:
        out.write(f"note: {n}\n")
    if score.missing:
        out.write(f"missing ({score.missing_count}): {'; '.join(score.missing)}\n")
    if score.extra:
        out.write(f"extra rows ({score.extra_rows}), first: {'; '.join(score.extra)}\n")
    return out.getvalue().rstrip("\n")
