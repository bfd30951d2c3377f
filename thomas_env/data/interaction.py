"""INTERACTION v1.2 readers and writers: multi-agent case files and recorded track files.

Case files (``<scenario>_train.csv``, ``<scenario>_val.csv``)::

    case_id,track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width

``case_id`` is written as a float (``1.0``); pedestrians/bicycles (``agent_type``
``pedestrian/bicycle``, track ids ``P<n>``) have empty ``psi_rad``, ``length`` and ``width``.
Each case covers frames 1..40 at 10 Hz: 10 history frames and 30 future frames. Test files
(``<scenario>_obs.csv``) hold frames 1..10 only plus ``track_to_predict,interesting_agent``;
in the conditional track's test files (``test_conditional-multi-agent/``) the
``interesting_agent``'s rows run on to frame 40 (the ego's given future) while every other row
stops at frame 10: such a file gives 40-step scenes in which only the ego is valid after
frame 10.

Recorded track files (``vehicle_tracks_NNN.csv``: the case columns without ``case_id``;
``pedestrian_tracks_NNN.csv``: without ``psi_rad,length,width``) are cut into windows of
``history + future`` frames every ``stride`` frames.

Rules this reader applies (each documented where it matters):

* **Agents** are the track ids as strings (``"3"``, ``"P4"``), in order of first appearance in
  the file. Every row is one (agent, frame) state; frames without a row are ``valid=False``.
* **tracks_to_predict**: the ``track_to_predict`` column when the file has one (test files);
  otherwise (train/val files and cut track windows, which have none) the agents valid at the last
  history frame (frame 10) and at the final frame (frame 40) that are not pedestrians/bicycles.
  ``interesting_agent``: the column when present (at most one track per case), else all False.
* **Headings**: ``heading_valid`` is False for tracks with empty ``psi_rad``; their ``yaw`` is
  estimated from the velocity, ``atan2(vy, vx)``, holding the last estimate while the speed is
  below :data:`YAW_MIN_SPEED` (0.2 m/s) and using the first estimate before the agent first
  moves (0 if it never moves). For cut track windows the estimate runs over the whole track.
* **Sizes**: ``size_valid`` is False for tracks with empty ``length``/``width`` (stored as 0);
  a given length or width must be > 0.
* **Timestamps**: ``timestamps_ms`` (T,) are those of the file; frames where no agent has a row
  are filled at 100 ms per frame.
* **Windows** of track files: agents valid at the window's last history frame are kept (the
  others are left out of that window); windows with no such agent are no case. ``case_id`` is
  the window index (0 = frames ``f0 .. f0+L-1`` with ``f0`` the first frame of the file).
  Windows are cut from the rows, so time and memory follow the number of rows, not the range
  of frame ids.
* **Report**: ``rows_read`` counts data rows; ``rows_loaded`` counts distinct rows that ended up
  in at least one scene (a row in two overlapping windows counts once); ``rows_dropped`` the
  rest, each counted where it is left out (``rows_read == rows_loaded + rows_dropped``, see
  :mod:`thomas_env.data.report`). A file with a header line and no data rows gives no scene
  and a warning ("no data rows").

Bad input raises :class:`~thomas_env.errors.DataError` naming the file, the 1-based line
(header = 1) and the column: missing/renamed columns, non-numeric cells, NaN/inf, empty required
cells, ``case_id``/``frame_id`` beyond :data:`MAX_ID` or ``timestamp_ms`` beyond
:data:`MAX_TIMESTAMP_MS` in magnitude, a length or width <= 0, duplicate (track, frame) rows,
frames going backwards within a track, a track whose type, length, width or heading presence
changes, frames outside 1..40 (1..10 in test files, except the interesting agent's), rows of one frame with different
timestamps, a case with more than one ``interesting_agent`` track. With ``lenient=True`` the
tracks holding such rows are skipped instead (rows whose case or track cannot be told, one by
one; a case with several interesting agents, as a whole), each listed in ``report.skipped``,
with one warning; missing columns, unreadable, corrupt or non-UTF-8 files still raise (see
:mod:`thomas_env.data._csv` for ``.csv.gz`` files and the cap on their decompressed size).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from thomas_env.data._csv import Problems, csv_stem, read_header, read_string_table
from thomas_env.data._format import angle, fixed, fixed_all
from thomas_env.data.report import LoadReport
from thomas_env.datatypes import (
    AGENT_TYPES,
    VULNERABLE_TYPES,
    Agents,
    LaneGraph,
    Scene,
    Source,
    Trajectory,
)
from thomas_env.errors import ConfigError, DataError

#: Columns of multi-agent case files, in file order.
CASE_COLUMNS = (
    "case_id", "track_id", "frame_id", "timestamp_ms", "agent_type",
    "x", "y", "vx", "vy", "psi_rad", "length", "width",
)
#: Extra columns of test (``_obs``) files.
OBS_COLUMNS = ("track_to_predict", "interesting_agent")
#: Columns of ``vehicle_tracks_NNN.csv``.
VEHICLE_COLUMNS = CASE_COLUMNS[1:]
#: Columns of ``pedestrian_tracks_NNN.csv``.
PEDESTRIAN_COLUMNS = CASE_COLUMNS[1:9]

HISTORY_FRAMES = 10  # frames 1..10 are the history of a case
CASE_FRAMES = 40  # frames 1..40 per case (4 s at 10 Hz)
FRAME_MS = 100  # [ms] per frame
YAW_MIN_SPEED = 0.2  # [m/s] below this speed a velocity-estimated heading is held
#: Largest ``case_id`` / ``frame_id`` magnitude accepted (real files stay below 10^6).
MAX_ID = 10**9
#: Largest ``timestamp_ms`` magnitude accepted [ms] (about 31,700 years).
MAX_TIMESTAMP_MS = 10**15

_SPLIT_SUFFIX = {"train": "train", "val": "val", "obs": "test", "test": "test"}
_TRACK_NAME = re.compile(r"^(?P<prefix>.*?)_?(?P<kind>vehicle|pedestrian)_tracks_(?P<num>\d+)$")


# --------------------------------------------------------------------------------------------
# naming helpers


def case_file_scenario(path: str | Path) -> tuple[str, str]:
    """(scenario, split) of a case file name: ``DR_X_val.csv`` -> (``DR_X``, ``val``).

    ``_obs`` files are the ``test`` split; a name without a known suffix gives split ``''``.
    """
    stem = csv_stem(Path(path))
    for suffix, split in _SPLIT_SUFFIX.items():
        if stem.endswith("_" + suffix):
            return stem[: -len(suffix) - 1], split
    return stem, ""


def track_file_scenario(path: str | Path) -> str:
    """Scenario of a track file: ``X_vehicle_tracks_000.csv`` -> ``X``; a bare
    ``vehicle_tracks_000.csv`` takes its folder's name (``recorded_trackfiles/<scenario>/``)."""
    p = Path(path)
    stem = csv_stem(p)
    m = _TRACK_NAME.match(stem)
    if m and m.group("prefix"):
        return m.group("prefix")
    if m:
        return p.parent.name
    return stem


def pedestrian_twin(vehicle_path: str | Path) -> Path | None:
    """The ``pedestrian_tracks_NNN.csv`` beside ``vehicle_tracks_NNN.csv``, if it exists."""
    p = Path(vehicle_path)
    if "vehicle_tracks" not in p.name:
        return None
    q = p.with_name(p.name.replace("vehicle_tracks", "pedestrian_tracks"))
    return q if q.is_file() else None


def _canonical_types(raw: np.ndarray, path: Path, report: LoadReport | None) -> np.ndarray:
    low = np.char.lower(np.char.strip(raw.astype(str)))
    known = np.isin(low, np.asarray(AGENT_TYPES))
    if not known.all():
        unknown = sorted(set(low[~known].tolist()))
        if report is not None:
            report.warn(
                f"{path}: agent types {', '.join(map(repr, unknown))} are not known; "
                "loaded as 'unknown'"
            )
        low = np.where(known, low, "unknown")
    return low.astype("<U24")


def yaw_from_velocity(vx: np.ndarray, vy: np.ndarray, valid: np.ndarray,
                 min_speed: float = YAW_MIN_SPEED) -> np.ndarray:
    """Headings from velocities for agents without ``psi_rad``.

    Args:
        vx, vy: (A, T) velocity [m/s].
        valid: (A, T) bool.
        min_speed: [m/s] below it the last estimate is held.

    Returns:
        (A, T) yaw [rad] = ``atan2(vy, vx)`` where the agent moves at ``min_speed`` or more, the
        last such value while it is slower, the first such value before it first moves, 0 if
        it never moves and 0 where invalid.
    """
    a, t = vx.shape
    if a == 0 or t == 0:
        return np.zeros((a, t))
    moving = valid & (np.hypot(vx, vy) >= min_speed)
    raw = np.arctan2(vy, vx)
    idx = np.where(moving, np.arange(t)[None, :], -1)
    idx = np.maximum.accumulate(idx, axis=1)
    first = np.where(moving.any(axis=1), np.argmax(moving, axis=1), -1)
    idx = np.where(idx < 0, first[:, None], idx)
    yaw = np.where(idx >= 0, np.take_along_axis(raw, np.clip(idx, 0, None), axis=1), 0.0)
    return np.where(valid, yaw, 0.0)


# --------------------------------------------------------------------------------------------
# parsing one file into sorted per-track rows


@dataclass
class _Tracks:
    """Rows of one or more files grouped by (case, track), sorted by group then file order.

    Group-level arrays have shape (G,), row-level arrays (R,) (R = rows kept).
    """

    path: Path
    ids: np.ndarray  # (G,) str
    case: np.ndarray  # (G,) int64 (0 for track files)
    types: np.ndarray  # (G,) str
    length: np.ndarray
    width: np.ndarray
    size_valid: np.ndarray
    heading_valid: np.ndarray
    ttp: np.ndarray | None
    interesting: np.ndarray | None
    g: np.ndarray  # (R,) group of each kept row
    frame: np.ndarray
    ts: np.ndarray
    x: np.ndarray
    y: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    psi: np.ndarray
    rows_read: int  # data rows of the file(s), malformed ones included
    rows_dropped: int = 0  # rows read but not in these tracks (skipped in lenient mode)

    @property
    def num_groups(self) -> int:
        return int(self.ids.shape[0])


def _first_appearance_codes(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Codes 0.. in order of first appearance; returns (codes (N,), first index per code).

    Fast path (no sort over the rows) when each value occupies one contiguous run, as cases and
    tracks do in INTERACTION files.
    """
    n = len(values)
    if n == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    change = np.empty(n, dtype=bool)
    change[0] = True
    np.not_equal(values[1:], values[:-1], out=change[1:])
    starts = np.flatnonzero(change)
    if len(np.unique(values[starts])) == len(starts):
        return np.cumsum(change, dtype=np.int64) - 1, starts
    uniq, first, inv = np.unique(values, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty(len(uniq), dtype=np.int64)
    rank[order] = np.arange(len(uniq))
    return rank[inv.reshape(-1)], first[order]


def _parse(
    path: Path,
    layout: str,
    *,
    lenient: bool,
    report: LoadReport,
) -> _Tracks:
    """Read and check one file. ``layout`` in {"case", "obs", "vehicle", "pedestrian"}."""
    import pyarrow as pa
    import pyarrow.compute as pc

    required = {
        "case": CASE_COLUMNS,
        "obs": CASE_COLUMNS + OBS_COLUMNS,
        "vehicle": VEHICLE_COLUMNS,
        "pedestrian": PEDESTRIAN_COLUMNS,
    }[layout]
    # parsed by the CSV reader when the whole file is clean (see read_string_table)
    numeric = {c: pa.float64() for c in ("case_id", "x", "y", "vx", "vy", "psi_rad", "length",
                                           "width")}
    numeric.update(frame_id=pa.int64(), timestamp_ms=pa.int64())
    st = read_string_table(path, required=required, lenient=lenient, report=report,
                           numeric=numeric)
    pr = Problems(st, lenient)
    n = st.num_rows
    is_case = layout in ("case", "obs")

    if n == 0 and st.num_malformed:
        report.warn(f"{path}: no well-formed data rows ({st.num_malformed} malformed rows "
                    "skipped): no cases")
    elif n == 0:
        report.warn(f"{path}: no data rows (a header line only): no cases")
    if is_case:
        case, case_ok = st.integers("case_id", pr, max_abs=MAX_ID)
    else:
        case, case_ok = np.zeros(n, dtype=np.int64), np.ones(n, dtype=bool)
    tid_arr = pc.utf8_trim_whitespace(st.strings("track_id"))
    tid_empty = st.nonempty_strings("track_id", pr)
    # a control character (NUL: numpy strings drop trailing ones) makes no usable agent id
    ctrl = np.asarray(pc.match_substring_regex(tid_arr, r"[\x00-\x1f\x7f]")
                      .to_numpy(zero_copy_only=False), dtype=bool) & ~tid_empty
    if ctrl.any():
        pr.add(ctrl, "track_id", lambda i: f"track_id {tid_arr[i].as_py()[:40]!r} holds a "
               "control character")
        tid_empty = tid_empty | ctrl
    frame, frame_ok = st.integers("frame_id", pr, max_abs=MAX_ID)
    ts, _ = st.integers("timestamp_ms", pr, max_abs=MAX_TIMESTAMP_MS)
    st.nonempty_strings("agent_type", pr)
    x, _ = st.floats("x", pr)
    y, _ = st.floats("y", pr)
    vx, _ = st.floats("vx", pr)
    vy, _ = st.floats("vy", pr)
    zeros = np.zeros(n)
    absent = np.zeros(n, dtype=bool)
    psi, psi_p = st.floats("psi_rad", pr, allow_empty=True) if st.has("psi_rad") else (zeros, absent)
    length, len_p = st.floats("length", pr, allow_empty=True) if st.has("length") else (zeros, absent)
    width, wid_p = st.floats("width", pr, allow_empty=True) if st.has("width") else (zeros, absent)
    for col, vals, pres in (("length", length, len_p), ("width", width, wid_p)):
        nonpos = pres & (vals <= 0)
        if nonpos.any():
            pr.add(nonpos, col, lambda i, col=col, vals=vals: f"{col} must be > 0 [m], got "
                   f"{vals[i]:g} (leave the cell empty for an unsized agent)")
    has_masks = st.has("track_to_predict") and st.has("interesting_agent")
    if has_masks:
        ttp_r, _ = st.flags("track_to_predict", pr)
        ia_r, _ = st.flags("interesting_agent", pr)
    if is_case:
        fr = frame
        if layout == "obs":
            # conditional test files: the interesting agent's rows run to frame 40 (its given
            # future); every other row stops at the last history frame
            ego_row = ia_r
            last_row = np.where(ego_row, CASE_FRAMES, HISTORY_FRAMES)
            out = frame_ok & ((frame < 1) | (frame > last_row))

            def msg_out(i: int) -> str:
                if ego_row[i]:
                    return (f"frame {fr[i]} outside 1..{CASE_FRAMES} of the interesting_agent "
                            "of a test case")
                return (f"frame {fr[i]} outside 1..{HISTORY_FRAMES} of a test case (only the "
                        f"interesting_agent's rows may run to frame {CASE_FRAMES}, in "
                        "conditional test files)")
        else:
            out = frame_ok & ((frame < 1) | (frame > CASE_FRAMES))

            def msg_out(i: int) -> str:
                return f"frame {fr[i]} outside 1..{CASE_FRAMES} of a case"

        if out.any():
            pr.add(out, "frame_id", msg_out)

    # rows whose case or track cannot be identified are dropped one by one (lenient only)
    keyed_bad = np.zeros(n, dtype=bool)
    if pr.rows:
        for i, (fld, _) in pr.rows.items():
            if fld in ("case_id", "track_id"):
                keyed_bad[i] = True
    keyed_bad |= tid_empty | ~case_ok

    # group codes in order of first appearance
    tid_enc = pc.dictionary_encode(tid_arr)
    tid_code = np.asarray(tid_enc.indices.to_numpy(zero_copy_only=False), dtype=np.int64)
    tid_dict = np.asarray(tid_enc.dictionary.to_pylist(), dtype=object)
    case_code, _ = _first_appearance_codes(case) if n else (np.zeros(0, np.int64), None)
    key = case_code * (len(tid_dict) + 1) + tid_code
    key = np.where(keyed_bad, -1, key)
    g_all, g_first = _first_appearance_codes(key) if n else (np.zeros(0, np.int64), np.zeros(0))
    if keyed_bad.any():
        # the code of key -1 (if any) is a pseudo group of unidentifiable rows
        bad_code = g_all[np.flatnonzero(keyed_bad)[0]]
    else:
        bad_code = -1

    order = np.argsort(g_all, kind="stable")
    gs = g_all[order]
    same = gs[1:] == gs[:-1]
    if bad_code >= 0:
        same &= gs[1:] != bad_code

    def flag_pairs(mask_pairs: np.ndarray, column: str, describe) -> None:
        if not mask_pairs.any():
            return
        later = order[1:][mask_pairs]
        earlier = order[:-1][mask_pairs]
        m = np.zeros(n, dtype=bool)
        m[later] = True
        prev_of = dict(zip(later.tolist(), earlier.tolist(), strict=True))
        pr.add(m, column, lambda i: describe(i, prev_of[i]))

    def track_name(i: int) -> str:
        t = tid_dict[tid_code[i]]
        return f"track {t} of case {case[i]}" if is_case else f"track {t}"

    # duplicates: equal frames of one track anywhere in the file (the later row is named)
    fmin = int(frame.min()) if n else 0
    span = int(frame.max()) - fmin + 1 if n else 1
    order_f = np.argsort(g_all * span + (frame - fmin), kind="stable")
    gf, ff = g_all[order_f], frame[order_f]
    dup = (gf[1:] == gf[:-1]) & (ff[1:] == ff[:-1])
    if bad_code >= 0:
        dup &= gf[1:] != bad_code
    if dup.any():
        later = order_f[1:][dup]
        earlier = order_f[:-1][dup]
        m = np.zeros(n, dtype=bool)
        m[later] = True
        first_of = dict(zip(later.tolist(), earlier.tolist(), strict=True))
        pr.add(m, "frame_id",
               lambda i: f"duplicate row for {track_name(i)} at frame {frame[i]} "
               f"(first at line {st.line(first_of[i])})")
    fs = frame[order]
    df = fs[1:] - fs[:-1]
    flag_pairs(same & (df < 0), "frame_id",
               lambda i, j: f"frames go backwards in {track_name(i)}: frame {frame[i]} after "
               f"frame {frame[j]} (line {st.line(j)})")
    type_arr = st.strings("agent_type")
    type_code = np.asarray(pc.dictionary_encode(type_arr).indices.to_numpy(zero_copy_only=False),
                           dtype=np.int64)
    tc = type_code[order]
    flag_pairs(same & (tc[1:] != tc[:-1]), "agent_type",
               lambda i, j: f"agent_type of {track_name(i)} changes from "
               f"{type_arr[j].as_py()!r} to {type_arr[i].as_py()!r}")
    for col, vals, pres in (("length", length, len_p), ("width", width, wid_p)):
        vs, ps = vals[order], pres[order]
        ch = same & ((vs[1:] != vs[:-1]) | (ps[1:] != ps[:-1]))

        def desc(i, j, col=col, vals=vals, pres=pres):
            a = f"{vals[j]:g}" if pres[j] else "empty"
            b = f"{vals[i]:g}" if pres[i] else "empty"
            return f"{col} of {track_name(i)} changes from {a} to {b} (line {st.line(j)})"

        flag_pairs(ch, col, desc)
    ps = psi_p[order]
    flag_pairs(same & (ps[1:] != ps[:-1]), "psi_rad",
               lambda i, j: f"psi_rad of {track_name(i)} is empty on some rows and set on "
               f"others (line {st.line(j)} vs line {st.line(i)})")
    if has_masks:
        for col, vals in (("track_to_predict", ttp_r), ("interesting_agent", ia_r)):
            vs = vals[order]
            flag_pairs(same & (vs[1:] != vs[:-1]), col,
                       lambda i, j, col=col: f"{col} of {track_name(i)} changes within the track")
    # one timestamp per (case, frame): scatter the rows into a (case, frame) grid and compare
    if n:
        ncase = int(case_code.max()) + 1
        fkey = case_code * span + (frame - fmin)
        ok_rows = ~keyed_bad
        mism = None
        if ncase * span <= 8 * n + 1_000_000:  # memory follows the rows, not the frame range
            grid = np.zeros(ncase * span, dtype=np.int64)
            sel = fkey[ok_rows]
            # the first row of each (case, frame) wins: assign in reverse order
            grid[sel[::-1]] = ts[ok_rows][::-1]
            mism = ok_rows & (ts != grid[np.where(ok_rows, fkey, 0)])
        if mism is None or mism.any():
            fk = np.where(keyed_bad, -1, fkey)
            _, ffirst, finv = np.unique(fk, return_index=True, return_inverse=True)
            ref = ffirst[finv.reshape(-1)]
            mism = (ts != ts[ref]) & ok_rows
        if mism.any():
            pr.add(mism, "timestamp_ms",
                   lambda i: f"timestamp {ts[i]} differs from {ts[ref[i]]} of the same frame "
                   f"{frame[i]} at line {st.line(int(ref[i]))}")

    # lenient: drop bad rows / tracks
    num_groups = len(g_first)
    bad_group = np.zeros(num_groups, dtype=bool)
    if bad_code >= 0:
        bad_group[bad_code] = True
    rows_dropped = st.num_malformed  # skipped by read_string_table (lenient), each reported
    lines_dropped = 0
    if pr.rows:
        first_problem: dict[int, tuple[int, str, str]] = {}
        for i in sorted(pr.rows):
            fld, msg = pr.rows[i]
            gi = int(g_all[i])
            if keyed_bad[i]:
                line = st.line(i)
                report.skip(f"line {line}", path, f"{fld}: {msg}", row=line, field=fld)
                lines_dropped += 1
                continue
            if gi not in first_problem:
                first_problem[gi] = (i, fld, msg)
        names = []
        for gi, (i, fld, msg) in first_problem.items():
            bad_group[gi] = True
            line = st.line(i)
            t = tid_dict[tid_code[i]]
            elem = f"case {case[i]} track {t}" if is_case else f"track {t}"
            names.append(elem)
            report.skip(elem, path, f"line {line}, {fld}: {msg}", row=line, field=fld)
        n_rows_skipped = int(np.isin(g_all, np.asarray(list(first_problem), np.int64)).sum())
        rows_dropped += n_rows_skipped + lines_dropped
        report.warn(
            f"{path}: skipped {len(names)} bad track(s) ({n_rows_skipped} rows)"
            + (f": {', '.join(names[:20])}" + (" ..." if len(names) > 20 else "") if names else "")
            + (f"; and {lines_dropped} row(s) whose case or track cannot be told"
               if lines_dropped else "")
        )
    if has_masks and num_groups:
        rows_dropped += _check_interesting(path, st, lenient, report, ia_r, case, g_all,
                                           g_first, bad_group, tid_dict, tid_code)

    keep_group = ~bad_group
    remap = np.cumsum(keep_group) - 1
    kept_rows = order[keep_group[gs]] if n else order
    first_rows = g_first[keep_group].astype(np.int64)

    first_types = np.asarray(st.strings("agent_type").take(first_rows).to_pylist(), dtype=object)
    types = _canonical_types(first_types, path, report)
    return _Tracks(
        path=path,
        ids=np.asarray(tid_dict[tid_code[first_rows]], dtype=str) if len(first_rows)
        else np.zeros(0, dtype="<U1"),
        case=case[first_rows],
        types=types,
        length=np.where(len_p[first_rows], length[first_rows], 0.0),
        width=np.where(wid_p[first_rows], width[first_rows], 0.0),
        size_valid=len_p[first_rows] & wid_p[first_rows],
        heading_valid=psi_p[first_rows].copy(),
        ttp=ttp_r[first_rows].copy() if has_masks else None,
        interesting=ia_r[first_rows].copy() if has_masks else None,
        g=remap[g_all[kept_rows]] if n else np.zeros(0, np.int64),
        frame=frame[kept_rows],
        ts=ts[kept_rows],
        x=x[kept_rows],
        y=y[kept_rows],
        vx=vx[kept_rows],
        vy=vy[kept_rows],
        psi=psi[kept_rows],
        rows_read=n + st.num_malformed,
        rows_dropped=rows_dropped,
    )


def _check_interesting(path, st, lenient, report, ia_r, case, g_all, g_first, bad_group,
                       tid_dict, tid_code) -> int:
    """At most one ``interesting_agent`` track per case: strict raises, lenient skips the case
    (its groups are set in ``bad_group`` in place). Returns the number of rows dropped."""
    cand = ia_r[g_first] & ~bad_group
    if not cand.any():
        return 0
    gcase = case[g_first]
    uniq, cnt = np.unique(gcase[cand], return_counts=True)
    many = uniq[cnt > 1]
    if many.size == 0:
        return 0
    dropped = 0
    skipped = []
    # cases in file order
    for c in sorted(many.tolist(), key=lambda c: int(np.flatnonzero(gcase == c)[0])):
        groups = np.flatnonzero(cand & (gcase == c))
        names = [str(tid_dict[tid_code[int(g_first[gi])]]) for gi in groups]
        line = st.line(int(g_first[groups[1]]))
        msg = (f"case {c} has {len(groups)} interesting_agent tracks ({', '.join(names[:10])}"
               f"{' ...' if len(names) > 10 else ''}); a test case has at most one")
        if not lenient:
            raise DataError(msg, file=path, row=line, field="interesting_agent")
        in_case = (gcase == c) & ~bad_group
        dropped += int(np.isin(g_all, np.flatnonzero(in_case)).sum())
        bad_group[in_case] = True
        skipped.append(f"case {c}")
        report.skip(f"case {c}", path, f"line {line}, interesting_agent: {msg}", row=line,
                    field="interesting_agent")
    report.warn(f"{path}: skipped {len(skipped)} case(s) with more than one interesting_agent "
                f"track ({dropped} rows): {', '.join(skipped[:20])}"
                + (" ..." if len(skipped) > 20 else ""))
    return dropped


def _grid(tr: _Tracks, col: np.ndarray, num_steps: int) -> dict[str, np.ndarray]:
    """Scatter rows into (G, T) arrays; ``col`` (R,) is each row's time index."""
    gcount = tr.num_groups
    out = {}
    for name in ("x", "y", "vx", "vy", "psi"):
        a = np.zeros((gcount, num_steps))
        a[tr.g, col] = getattr(tr, name)
        out[name] = a
    valid = np.zeros((gcount, num_steps), dtype=bool)
    valid[tr.g, col] = True
    out["valid"] = valid
    yaw = out.pop("psi")
    est = ~tr.heading_valid
    if est.any():
        yaw[est] = yaw_from_velocity(out["vx"][est], out["vy"][est], valid[est])
    out["yaw"] = yaw
    return out


def _fill_timestamps(known: np.ndarray, ts: np.ndarray) -> np.ndarray:
    """(C, T) timestamps: ``ts`` where ``known``, else 100 ms per frame from the nearest known."""
    c, t = ts.shape
    out = ts.astype(np.int64).copy()
    if known.all():
        return out
    steps = np.arange(t)
    for i in np.flatnonzero(~known.all(axis=1)):
        k = np.flatnonzero(known[i])
        if k.size == 0:
            out[i] = steps * FRAME_MS
            continue
        # nearest known step for each step, then extrapolate at FRAME_MS per step
        pos = np.searchsorted(k, steps).clip(0, k.size - 1)
        prev = np.clip(pos - 1, 0, k.size - 1)
        near = np.where(np.abs(k[pos] - steps) < np.abs(k[prev] - steps), k[pos], k[prev])
        out[i] = np.where(known[i], ts[i], ts[i, near] + (steps - near) * FRAME_MS)
    return out


def _vulnerable(types: np.ndarray) -> np.ndarray:
    return np.isin(types, np.asarray(sorted(VULNERABLE_TYPES)))


def _default_masks(vulnerable: np.ndarray, valid: np.ndarray, history: int) -> np.ndarray:
    """tracks_to_predict rule of train/val files: valid at the last history and final step,
    not a pedestrian/bicycle (``vulnerable`` (A,) bool)."""
    return valid[:, history - 1] & valid[:, -1] & ~vulnerable


def _agents(tr: _Tracks, idx: np.ndarray) -> Agents:
    return Agents(
        ids=tr.ids[idx],
        types=tr.types[idx],
        length=tr.length[idx],
        width=tr.width[idx],
        size_valid=tr.size_valid[idx],
        heading_valid=tr.heading_valid[idx],
    )


# --------------------------------------------------------------------------------------------
# public readers


def read_case_file(
    path: str | Path,
    *,
    lanes: LaneGraph | None = None,
    map_file: str = "",
    lenient: bool = False,
    report: LoadReport | None = None,
    max_cases: int | None = None,
) -> list[Scene]:
    """Read an INTERACTION multi-agent case file (``_train``/``_val``/``_obs.csv``).

    Args:
        path: the CSV file. A file with ``track_to_predict,interesting_agent`` columns whose name
            ends in ``_obs`` is a test file: frames 1..10 only, 10-step scenes; in a
            conditional test file (``test_conditional-multi-agent``) the interesting agent's
            rows run to frame 40 (its given future), and the file gives 40-step scenes in which
            only that agent is valid after frame 10.
        lanes: lane graph of the scenario's map (default: an empty graph).
        map_file: path of that map, recorded in each scene's source.
        lenient: skip bad tracks (listed in ``report``) instead of raising.
        report: optional :class:`LoadReport` updated in place.
        max_cases: build only the first ``max_cases`` cases of the file (in file order).

    Returns:
        One :class:`Scene` per case, in order of first appearance: 40 steps (10 for test
        files without ego futures), ``history_steps = 10``, agents in order of first appearance, positions [m] in
        the map frame, ``source = Source("interaction", file, map_file, scenario, case_id,
        split)``.

    Raises:
        DataError: naming the file, the line and the column (see the module docstring).
    """
    path = Path(path)
    rep = LoadReport()
    scenario, split = case_file_scenario(path)
    layout = "obs" if split == "test" else "case"
    if layout == "obs":
        if not {"track_to_predict", "interesting_agent"} <= set(read_header(path)):
            layout = "case"
    tr = _parse(path, layout, lenient=lenient, report=rep)
    # a test file whose interesting agents run past the history is a conditional one: its
    # scenes have the full 40 steps, the others valid for the first 10 only
    conditional = layout == "obs" and bool(tr.frame.size) and int(tr.frame.max()) > HISTORY_FRAMES
    num_steps = HISTORY_FRAMES if layout == "obs" and not conditional else CASE_FRAMES
    lanes = lanes if lanes is not None else LaneGraph.empty()
    col = tr.frame - 1
    grid = _grid(tr, col, num_steps)
    # cases in order of first appearance; groups of one case are contiguous after this sort
    case_code, case_first = _first_appearance_codes(tr.case) if tr.num_groups else (
        np.zeros(0, np.int64), np.zeros(0, np.int64))
    gorder = np.argsort(case_code, kind="stable")
    counts = np.bincount(case_code, minlength=len(case_first)) if len(case_first) else np.zeros(0)
    bounds = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    # per-case timestamps
    ncases = len(case_first)
    ts_grid = np.zeros((ncases, num_steps), dtype=np.int64)
    known = np.zeros((ncases, num_steps), dtype=bool)
    rc = case_code[tr.g] if tr.num_groups else np.zeros(0, np.int64)
    ts_grid[rc, col] = tr.ts
    known[rc, col] = True
    ts_grid = _fill_timestamps(known, ts_grid)

    g = {k: v[gorder] for k, v in grid.items()}
    vul = _vulnerable(tr.types)
    scenes = []
    loaded = 0
    limit = ncases if max_cases is None else min(ncases, max(0, int(max_cases)))
    rows_per_case = np.bincount(rc, minlength=ncases) if ncases else np.zeros(0, np.int64)
    for c in range(limit):
        lo, hi = int(bounds[c]), int(bounds[c + 1])
        idx = gorder[lo:hi]
        valid = g["valid"][lo:hi]
        traj = Trajectory(
            x=g["x"][lo:hi], y=g["y"][lo:hi], yaw=g["yaw"][lo:hi], vx=g["vx"][lo:hi],
            vy=g["vy"][lo:hi], valid=valid, timestamps_ms=ts_grid[c],
        )
        if tr.ttp is not None:
            ttp = tr.ttp[idx].copy()
            ia = tr.interesting[idx].copy()
        else:
            ttp = _default_masks(vul[idx], valid, HISTORY_FRAMES)
            ia = np.zeros(hi - lo, dtype=bool)
        scenes.append(
            Scene(
                agents=_agents(tr, idx),
                trajectory=traj,
                lanes=lanes,
                tracks_to_predict=ttp,
                interesting_agent=ia,
                history_steps=HISTORY_FRAMES,
                source=Source(
                    format="interaction", file=str(path), map_file=str(map_file),
                    scenario=scenario, case_id=int(tr.case[idx[0]]), split=split,
                ),
            )
        )
        loaded += int(valid.sum())
    if limit < ncases:
        rep.warn(f"{path}: max_cases={limit}: built {limit} of {ncases} cases")
    rep.set_format("interaction")
    rep.add_file(path)
    rep.rows_read += tr.rows_read
    rep.rows_loaded += loaded
    rep.rows_dropped += tr.rows_dropped + int(rows_per_case[limit:].sum())
    rep.add_scenario(scenario)
    rep.add_scenes(scenes)
    if report is not None:
        report.merge(rep)
    return scenes


def read_track_files(
    vehicle_path: str | Path,
    pedestrian_path: str | Path | None = None,
    *,
    history: int = HISTORY_FRAMES,
    future: int = CASE_FRAMES - HISTORY_FRAMES,
    stride: int = 10,
    lanes: LaneGraph | None = None,
    map_file: str = "",
    lenient: bool = False,
    report: LoadReport | None = None,
    max_cases: int | None = None,
) -> list[Scene]:
    """Read recorded track files and cut them into cases.

    Args:
        vehicle_path: ``vehicle_tracks_NNN.csv`` (a file without ``psi_rad,length,width``
            columns is read with the pedestrian layout).
        pedestrian_path: optional ``pedestrian_tracks_NNN.csv`` of the same recording.
        history, future: frames per window (10 + 30 as INTERACTION's cases).
        stride: frames between window starts.
        lanes, map_file, lenient, report, max_cases: as :func:`read_case_file`.

    Returns:
        One scene per window holding at least one agent valid at its last history frame:
        ``history + future`` steps, ``history_steps = history``,
        ``source = Source("interaction-tracks", vehicle_path, map_file, scenario, window)``.

    Raises:
        DataError: as :func:`read_case_file`, and for a track id found in both files.
        ConfigError: non-positive ``history``/``future``/``stride``.
    """
    for name, v in (("history", history), ("future", future), ("stride", stride)):
        if int(v) != v or v < (0 if name == "future" else 1):
            raise ConfigError(f"{name} must be a positive integer, got {v!r}")
    vehicle_path = Path(vehicle_path)
    rep = LoadReport()
    parts = []
    vh = read_header(vehicle_path)
    vlayout = "vehicle" if ({"psi_rad", "length", "width"} & set(vh)) else "pedestrian"
    parts.append(_parse(vehicle_path, vlayout, lenient=lenient, report=rep))
    if pedestrian_path is not None:
        parts.append(_parse(Path(pedestrian_path), "pedestrian", lenient=lenient, report=rep))
    tr = _concat(parts)
    scenario = track_file_scenario(vehicle_path)
    lanes = lanes if lanes is not None else LaneGraph.empty()
    length = int(history) + int(future)
    hist, stride = int(history), int(stride)
    scenes: list[Scene] = []
    rows_read = sum(p.rows_read for p in parts)
    rows_kept = int(tr.frame.size)
    covered = np.zeros(rows_kept, dtype=bool)  # rows in at least one scene
    if rows_kept:
        # windows are cut from the rows directly (no tracks x frames grid), so memory and time
        # follow the number of rows, not the frame range (frame ids 1 and 10^9 are two rows)
        f0 = int(tr.frame.min())
        num_frames = int(tr.frame.max()) - f0 + 1
        col = tr.frame - f0
        yaw = _row_yaw(tr)
        # frames with rows and their timestamps (the last row of a frame wins)
        known, last = np.unique(col[::-1], return_index=True)
        known_ts = tr.ts[::-1][last]
        vul = _vulnerable(tr.types)
        nwin = (num_frames - length) // stride + 1 if num_frames >= length else 0
        if nwin == 0:
            rep.warn(
                f"{vehicle_path}: {num_frames} frames, fewer than history + future = {length}: "
                "no case cut"
            )
        # the only windows that can hold an agent: a row at their last history frame
        hcol = col - (hist - 1)
        at_end = (hcol >= 0) & (hcol % stride == 0) & (hcol // stride < nwin)
        windows = np.unique(hcol[at_end] // stride).tolist()
        by_col = np.argsort(col, kind="stable")
        col_sorted = col[by_col]
        if max_cases is not None and max_cases <= 0 and nwin:
            rep.warn(f"{vehicle_path}: max_cases={max_cases}: stopped at window 0 of {nwin}")
            windows = []
        for w in windows:
            s = w * stride
            lo, hi = np.searchsorted(col_sorted, [s, s + length])
            rows = by_col[lo:hi]
            idx = np.unique(tr.g[rows[col[rows] == s + hist - 1]])
            rows = rows[np.isin(tr.g[rows], idx)]
            covered[rows] = True
            a_of = np.searchsorted(idx, tr.g[rows])
            t_of = col[rows] - s
            arrays = {}
            for name, src in (("x", tr.x), ("y", tr.y), ("yaw", yaw), ("vx", tr.vx),
                              ("vy", tr.vy)):
                g = np.zeros((idx.size, length))
                g[a_of, t_of] = src[rows]
                arrays[name] = g
            v = np.zeros((idx.size, length), dtype=bool)
            v[a_of, t_of] = True
            traj = Trajectory(
                **arrays, valid=v,
                timestamps_ms=_timestamps_at(known, known_ts, np.arange(s, s + length)),
            )
            scenes.append(
                Scene(
                    agents=_agents(tr, idx),
                    trajectory=traj,
                    lanes=lanes,
                    tracks_to_predict=_default_masks(vul[idx], v, hist),
                    interesting_agent=np.zeros(idx.size, dtype=bool),
                    history_steps=hist,
                    source=Source(
                        format="interaction-tracks", file=str(vehicle_path),
                        map_file=str(map_file), scenario=scenario, case_id=w, split="",
                    ),
                )
            )
            if max_cases is not None and len(scenes) >= max_cases:
                if w + 1 < nwin:
                    rep.warn(f"{vehicle_path}: max_cases={max_cases}: stopped at window "
                             f"{w + 1} of {nwin}")
                break
    loaded = int(covered.sum())
    rep.set_format("interaction-tracks")
    for p in parts:
        rep.add_file(p.path)
    rep.rows_read += rows_read
    rep.rows_loaded += loaded
    rep.rows_dropped += tr.rows_dropped + (rows_kept - loaded)
    rep.add_scenario(scenario)
    rep.add_scenes(scenes)
    if report is not None:
        report.merge(rep)
    return scenes


def _row_yaw(tr: _Tracks) -> np.ndarray:
    """(R,) heading [rad] of each row: ``psi`` for tracks with headings, else the
    :func:`yaw_from_velocity` rule run over the track's rows (rows of a track are contiguous and in
    frame order, so this is the estimate over the whole track)."""
    yaw = tr.psi.astype(np.float64, copy=True)
    est_row = ~tr.heading_valid[tr.g]
    if not est_row.any():
        return yaw
    r = tr.g.size
    pos = np.arange(r)
    moving = est_row & (np.hypot(tr.vx, tr.vy) >= YAW_MIN_SPEED)
    raw = np.arctan2(tr.vy, tr.vx)
    start = np.zeros(tr.num_groups, dtype=np.int64)
    first_of = np.flatnonzero(np.r_[True, tr.g[1:] != tr.g[:-1]]) if r else pos
    start[tr.g[first_of]] = first_of
    last = np.maximum.accumulate(np.where(moving, pos, -1))
    has_last = last >= start[tr.g]
    first_moving = np.full(tr.num_groups, -1, dtype=np.int64)
    mv = np.flatnonzero(moving)
    ug, fi = np.unique(tr.g[mv], return_index=True)
    first_moving[ug] = mv[fi]
    src = np.where(has_last, last, first_moving[tr.g])
    est = np.where(src >= 0, raw[np.clip(src, 0, None)], 0.0)
    return np.where(est_row, est, yaw)


def _timestamps_at(known: np.ndarray, known_ts: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """Timestamps [ms] at ``steps``: those of the file at ``known`` steps (sorted, with
    ``known_ts``), elsewhere 100 ms per step from the nearest known step (the earlier one on a
    tie), as :func:`_fill_timestamps`."""
    k = known
    pos = np.searchsorted(k, steps).clip(0, k.size - 1)
    prev = np.clip(pos - 1, 0, k.size - 1)
    near = np.where(np.abs(k[pos] - steps) < np.abs(k[prev] - steps), pos, prev)
    return (known_ts[near] + (steps - k[near]) * FRAME_MS).astype(np.int64)


def _concat(parts: list[_Tracks]) -> _Tracks:
    if len(parts) == 1:
        return parts[0]
    a, b = parts
    common = np.intersect1d(a.ids, b.ids)
    if common.size:
        raise DataError(
            f"track id {common[0]!r} is also in {a.path}", file=b.path, field="track_id"
        )

    def cat(name):
        return np.concatenate([getattr(a, name), getattr(b, name)])

    return _Tracks(
        path=a.path,
        ids=np.concatenate([a.ids.astype(object), b.ids.astype(object)]).astype(str),
        case=cat("case"),
        types=np.concatenate([a.types, b.types]),
        length=cat("length"),
        width=cat("width"),
        size_valid=cat("size_valid"),
        heading_valid=cat("heading_valid"),
        ttp=None,
        interesting=None,
        g=np.concatenate([a.g, b.g + a.num_groups]),
        frame=cat("frame"),
        ts=cat("ts"),
        x=cat("x"),
        y=cat("y"),
        vx=cat("vx"),
        vy=cat("vy"),
        psi=cat("psi"),
        rows_read=a.rows_read + b.rows_read,
        rows_dropped=a.rows_dropped + b.rows_dropped,
    )


# --------------------------------------------------------------------------------------------
# writer


def write_case_file(scenes, path: str | Path, *, kind: str = "train") -> None:
    """Write scenes as an INTERACTION v1.2 case file.

    Args:
        scenes: iterable of :class:`Scene` with 40 steps (``kind`` train/val/obs_conditional)
            or at least 10 (``kind="obs"``: frames 1..10 only, with
            ``track_to_predict,interesting_agent``), ``history_steps = 10`` and distinct
            ``source.case_id``.
        path: output CSV.
        kind: ``"train"``, ``"val"``, ``"obs"`` or ``"obs_conditional"``: a test file of the
            conditional track (``test_conditional-multi-agent/<scenario>_obs.csv``), the
            ``obs`` layout in which the scene's single ``interesting_agent`` (the ego) also has
            its rows of frames 11..40 (its given future, which it must be logged for), while
            every other agent stops at frame 10. :func:`read_case_file` reads it back as
            40-step scenes in which only the ego is valid after frame 10.

    The layout is the official one: ``case_id`` as a float (``1.0``), ``frame_id`` = step + 1,
    the scene's timestamps, positions/velocities/headings/sizes with 3 decimals (the dataset's
    precision; canonical, :mod:`thomas_env.data._format`: no negative zero, headings wrapped
    into [-pi, pi) with ``-3.142`` written as ``3.142``), empty ``psi_rad`` where ``heading_valid`` is False and empty ``length,width``
    where ``size_valid`` is False. Only valid (agent, step) states are written, agent by agent
    in scene order, so :func:`read_case_file` gives the scenes back to file precision (train/val
    files carry no masks: ``tracks_to_predict`` comes back by the train/val rule and
    ``interesting_agent`` as all False).

    Raises:
        ConfigError: unknown ``kind``.
        DataError: a scene of the wrong length, duplicate case ids, a track id with a comma;
            for ``obs_conditional`` a scene without exactly one ``interesting_agent`` or whose
            ego is not logged at frames 11..40.
    """
    kinds = ("train", "val", "obs", "obs_conditional")
    if kind not in kinds:
        raise ConfigError(f"kind must be one of {', '.join(map(repr, kinds))}, got {kind!r}")
    cond = kind == "obs_conditional"
    obs = kind == "obs" or cond
    header = list(CASE_COLUMNS) + (list(OBS_COLUMNS) if obs else [])
    out = [",".join(header)]
    seen: set[int] = set()
    for s in scenes:
        cid = int(s.source.case_id)
        where = f"scene {s.scene_id}"
        if cid in seen:
            raise DataError(f"duplicate case_id {cid}", file=path, row=where, field="case_id")
        seen.add(cid)
        if s.history_steps != HISTORY_FRAMES:
            raise DataError(
                f"INTERACTION cases have {HISTORY_FRAMES} history steps, got {s.history_steps}",
                file=path, row=where, field="history_steps",
            )
        steps = HISTORY_FRAMES if kind == "obs" else CASE_FRAMES
        if (kind == "obs" and s.num_steps < steps) or (kind != "obs" and s.num_steps != steps):
            raise DataError(
                f"{kind} cases have {steps} steps, got {s.num_steps}", file=path, row=where,
                field="num_steps",
            )
        tr = s.trajectory
        ag = s.agents
        ids = [str(i) for i in ag.ids.tolist()]
        for i in ids:
            if "," in i or not i.strip():
                raise DataError(f"track id {i!r} cannot be written", file=path, row=where,
                                field="track_id")
        valid = tr.valid[:, :steps]
        if cond:
            ego = np.flatnonzero(s.interesting_agent)
            if ego.size != 1:
                raise DataError(
                    f"a conditional test case needs exactly one interesting_agent, got "
                    f"{ego.size}", file=path, row=where, field="interesting_agent")
            if not valid[ego[0], HISTORY_FRAMES:].all():
                raise DataError(
                    f"the interesting_agent {ids[ego[0]]} is not logged at every frame "
                    f"{HISTORY_FRAMES + 1}..{CASE_FRAMES}: no future to give", file=path,
                    row=where, field="valid")
            # everyone's history, and the ego's future
            valid = valid.copy()
            valid[np.arange(len(ids)) != ego[0], HISTORY_FRAMES:] = False
        a_idx, t_idx = np.nonzero(valid)
        ts = tr.timestamps_ms[:steps].tolist()
        xs = tr.x[:, :steps][valid].tolist()
        ys = tr.y[:, :steps][valid].tolist()
        vxs = tr.vx[:, :steps][valid].tolist()
        vys = tr.vy[:, :steps][valid].tolist()
        yaws = tr.yaw[:, :steps][valid].tolist()
        hv = ag.heading_valid.tolist()
        sv = ag.size_valid.tolist()
        size = [
            f"{fixed(ln, 3)},{fixed(w, 3)}" if ok else ","
            for ln, w, ok in zip(ag.length.tolist(), ag.width.tolist(), sv, strict=True)
        ]
        types = ag.types.tolist()
        extra = (
            [f",{int(a)},{int(b)}" for a, b in
             zip(s.tracks_to_predict.tolist(), s.interesting_agent.tolist(), strict=True)]
            if obs else [""] * len(ids)
        )
        c = f"{cid}.0"
        cols = [fixed_all(v, 3) for v in (xs, ys, vxs, vys)]
        for a, t, x, y, vx, vy, yaw in zip(a_idx.tolist(), t_idx.tolist(), *cols, yaws,
                                           strict=True):
            psi = angle(yaw, 3) if hv[a] else ""
            out.append(
                f"{c},{ids[a]},{t + 1},{ts[t]},{types[a]},{x},{y},{vx},{vy},{psi},{size[a]}"
                f"{extra[a]}"
            )
    Path(path).write_text("\n".join(out) + "\n", encoding="utf-8")
