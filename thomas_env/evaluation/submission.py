"""INTERPRET multi-agent submission scoring (``thomas-env score``).

A submission is a directory or a ``.zip`` of ``<scenario>_sub.csv`` files with the columns
``case_id,track_id,frame_id,timestamp_ms,track_to_predict,interesting_agent,x1,y1,psi_rad1,
...,x6,y6,psi_rad6`` in any order (extra columns ignored; ``case_id,track_id,frame_id`` and at
least ``x1,y1`` required; 1 to 6 modes; ``psi_rad<i>`` optional: without it headings are
estimated from the positions, :func:`thomas_env.geometry.yaw.estimate_yaw`). Modes are taken in
column order (mode 1 first) with equal probabilities. The official format has at most 6 modes
(`INTERPRET_challenge_multi-agent`_): a column ``x7``, ``y7``, ``psi_rad7`` or higher (or a
mis-numbered one such as ``x0``, ``x01``) is an error, never silently dropped.

.. _INTERPRET_challenge_multi-agent:
   https://github.com/interaction-dataset/INTERPRET_challenge_multi-agent

The ground truth is a directory of INTERACTION case files (``<scenario>_val.csv`` or
``.csv.gz``, or files with ``track_to_predict,interesting_agent`` columns such as
``<scenario>_gt.csv``), read with :func:`thomas_env.data.interaction.read_case_file`. Frame
``f`` of a case is step ``f - 1``: the history is frames 1..10 and the submission must cover
frames 11..40 of every scored agent (``track_to_predict`` and not ``interesting_agent``; files
without those columns use the reader's train/val rule).

Reading (memory stays bounded for hostile archives; the CSV text is read by the data layer's
in-memory reader, :mod:`thomas_env.data._csv_text`, through the same pyarrow call as the case
files):

* Zip members are streamed (never extracted; member names, ``../`` included, are only used for
  their base name). Stored, deflate, bzip2 and lzma members are read; any other compression
  method, an encrypted member, a bad CRC, a truncated or corrupt archive raise
  :class:`~thomas_env.errors.SubmissionError` naming the archive and the member.
* The decompressed size of the members is capped at ``max_unzipped_bytes`` in total
  (:data:`MAX_UNZIPPED_BYTES`, 128 MiB by default: real test-set submissions are 10-50 MB;
  ``thomas-env score --max-unzipped-mb N`` raises it). A member whose header declares more is
  rejected before reading; the count of bytes actually inflated is checked as they arrive.
* Lines are split in vectorised chunks: empty lines are dropped as they stream in (a file of
  millions of blank lines costs no memory), ``\\n``, ``\\r\\n`` and a lone ``\\r`` end a line,
  a UTF-8 BOM is skipped, cells may be quoted. Line numbers in errors are physical lines of the
  file (the header is the first non-empty line, normally line 1). A quoted cell with a line
  break inside shifts the line numbers of later rows.

Rules:

* The ego (``interesting_agent``) is excluded from every metric except EgoCollisionRate, where
  its logged future is checked against the scored agents' predictions. Rows of the ego in the
  submission are accepted and ignored.
* Missing cases, tracks or frames fail with a list (the first 20 and a count); with
  ``allow_missing`` an agent with any missing frame counts as missed in every mode and is left
  out of the displacement errors and collision checks, and the result says how many.
* Rows matching no scored agent's future frame (other tracks, history frames, unknown cases)
  are counted and listed (first 20) in the result; they do not fail the scoring.
* NaN/inf coordinates or ones of magnitude :data:`MAX_VALUE` or more, non-numeric or
  non-UTF-8 cells, ids that are not integers with ``|id| < 2**53``, track ids longer than 64 characters, duplicate rows, modes missing on some
  rows but not others, files with different numbers of modes, or a ground-truth directory
  without a matching file raise :class:`~thomas_env.errors.SubmissionError` naming the file and
  the row (CSV line, header = 1) and the column.
* CrossCollisionRate is (colliding modes) / K: the official scorer divides by 6; with fewer
  modes this divides by K and the result's notes say so. Collisions use the INTERPRET circle
  model unless another kernel is chosen.
* Conditional track (``conditional=True``, ``thomas-env score --conditional``): the ego's
  future was given to the predictor, and the others' joint predictions are scored. The ego of
  each ground-truth case is its ``interesting_agent``; ground truth without one (INTERACTION
  train/val files) marks it with the rule of ``evaluate --conditional``
  (:func:`thomas_env.evaluation.conditional.choose_ego`), and cases without an agent logged
  for the whole horizon are not scored (``cases_without_ego``). So ``predict --conditional``
  then ``score --conditional`` on the same files gives ``evaluate --conditional``'s numbers.
"""

from __future__ import annotations

import bz2
import io
import lzma
import math
import re
import struct
import zipfile
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from thomas_env.data._csv import csv_stem, glob_csv, is_csv
from thomas_env.data._csv_text import (
    CsvLines,
    TextTable,
    one_line_error,
    read_header_line,
    short_repr,
    split_lines,
)
from thomas_env.datatypes import FUTURE_STEPS, NUM_MODES, JointPrediction, Scene
from thomas_env.errors import DataError, SubmissionError
from thomas_env.metrics import (
    METRICS,
    MetricConfig,
    aggregate,
    build_inputs,
    compute_metrics,
    concat_values,
)

#: our metric name -> INTERPRET leaderboard name (the keys of ``overall``)
LEADERBOARD = {n: m.leaderboard for n, m in METRICS.items() if m.leaderboard}
MAX_MODES = 6
FUTURE_FRAMES = FUTURE_STEPS  # frames of a case's future in a submission
LIST_LIMIT = 20  # entries shown in missing / extra lists
#: default cap [bytes] on the decompressed size of a zip submission's members, in total
MAX_UNZIPPED_BYTES = 128 * 2**20
#: ids (case_id, frame_id) must be integers with |id| below this (exact in float64)
MAX_ID = 2**53
#: mode cells (x, y [m], psi_rad [rad]) must be below this in magnitude: larger finite values
#: would overflow the squared distances of the metrics into inf
MAX_VALUE = 1e7
#: longest accepted track id [characters]
MAX_TRACK_ID_CHARS = 64
MAX_HEADER_BYTES = 64 * 1024  # a real header is ~200 bytes

_SUB_SUFFIX = "_sub.csv"
_GT_SUFFIXES = ("_val", "_gt", "_train", "_test")
_INT_STR = re.compile(r"^[+-]?[0-9]+(\.0*)?$")
_MODE_COL = re.compile(r"^(x|y|psi_rad)([0-9]+)$")
_CONTROL = re.compile(r"[\x00-\x1f\x7f]")
_CHUNK = 1 << 20  # [bytes] decompressed bytes per read
_RAW_CHUNK = 1 << 16  # [bytes] compressed bytes per read (bzip2 / lzma members)
_ZIP_METHODS = {
    zipfile.ZIP_STORED: "stored",
    zipfile.ZIP_DEFLATED: "deflate",
    zipfile.ZIP_BZIP2: "bzip2",
    zipfile.ZIP_LZMA: "lzma",
}
# everything the zip / zlib / bz2 / lzma stack raises for damaged data
_ZIP_ERRORS = (
    zipfile.BadZipFile,
    zipfile.LargeZipFile,
    NotImplementedError,
    RuntimeError,
    zlib.error,
    EOFError,
    lzma.LZMAError,
    OSError,
    ValueError,
    struct.error,
    IndexError,
    KeyError,
)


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
        track_code: (R,) int64 index of each row's track in ``track_names`` (computed from
            ``track`` when not given).
        track_names: (U,) sorted distinct track ids.
    """

    scenario: str
    file: str
    case: np.ndarray
    track: np.ndarray
    frame: np.ndarray
    xy: np.ndarray
    psi: np.ndarray | None
    line: np.ndarray
    track_code: np.ndarray | None = None
    track_names: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.track_code is None or self.track_names is None:
            names, code = np.unique(np.asarray([str(t) for t in self.track], dtype=object),
                                    return_inverse=True)
            object.__setattr__(self, "track_names", names)
            object.__setattr__(self, "track_code", code.astype(np.int64).reshape(-1))

    @property
    def num_modes(self) -> int:
        return int(self.xy.shape[1])


def _norm_id(s: str) -> str:
    s = s.strip()
    if _INT_STR.match(s):
        return str(int(s.split(".", 1)[0]))
    return s


def _read_table(lines: CsvLines, name: str) -> TextTable:
    """The id and mode columns of one submission CSV (the header checked first: at most
    :data:`MAX_MODES` modes, named ``x<i>``, ``y<i>``, ``psi_rad<i>``)."""
    header, hline = read_header_line(lines, name, max_bytes=MAX_HEADER_BYTES)
    for c in header:
        m = _MODE_COL.match(c)
        if m is None:
            continue
        num = int(m.group(2))
        if num > MAX_MODES:
            raise SubmissionError(
                f"column {c}: at most {MAX_MODES} modes are allowed and scored (x1,y1,psi_rad1 "
                f"... x{MAX_MODES},y{MAX_MODES},psi_rad{MAX_MODES}; the INTERPRET format has at "
                f"most {MAX_MODES}): drop the extra modes",
                file=name, row=hline,
            )
        if c != f"{m.group(1)}{num}" or num < 1:
            raise SubmissionError(
                f"column {c}: mode columns are named x1..x{MAX_MODES}, y1..y{MAX_MODES}, "
                f"psi_rad1..psi_rad{MAX_MODES}", file=name, row=hline,
            )
    used = [c for c in header if c in ("case_id", "track_id", "frame_id") or _MODE_COL.match(c)]
    return TextTable(lines, name, header, hline, used)


def _ids(table: TextTable, col: str) -> np.ndarray:
    """Integer id column (case_id, frame_id) as int64; bad values name the row and column."""
    name, line = table.name, table.line
    vals, _, cells = table.floats(col)
    checks = (
        (~np.isfinite(vals), "is not a finite number"),
        (np.abs(np.where(np.isfinite(vals), vals, 0.0)) >= MAX_ID,
         "is out of range (ids are integers with |id| < 2**53)"),
        (vals != np.round(vals), "is not an integer"),
    )
    for bad, what in checks:
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise SubmissionError(f"{col}: {short_repr(cells[i].as_py())} {what}", file=name,
                                  row=int(line[i]))
    return vals.astype(np.int64)


def _tracks(table: TextTable):
    """(track (R,) object, code (R,) int64, names (U,) object) of the track_id column."""
    import pyarrow as pa
    import pyarrow.compute as pc

    name, line = table.name, table.line
    arr = table.text("track_id")
    if isinstance(arr, pa.ChunkedArray):
        arr = arr.combine_chunks()
    enc = pc.dictionary_encode(arr)
    idx = np.asarray(enc.indices.to_numpy(zero_copy_only=False), dtype=np.int64)
    raw = enc.dictionary.to_pylist()
    norm = []
    for u, s in enumerate(raw):
        problem = ("empty cell" if not s else
                   f"{short_repr(s)} is longer than {MAX_TRACK_ID_CHARS} characters"
                   if len(s) > MAX_TRACK_ID_CHARS else
                   f"{short_repr(s)} contains control characters" if _CONTROL.search(s) else None)
        if problem:
            i = int(np.flatnonzero(idx == u)[0])
            raise SubmissionError(f"track_id: {problem}", file=name, row=int(line[i]))
        norm.append(_norm_id(s))
    names, inv = np.unique(np.asarray(norm, dtype=object), return_inverse=True)
    code = np.asarray(inv, dtype=np.int64).reshape(-1)[idx] if idx.size else idx
    return names[code] if idx.size else np.zeros(0, object), code, names


class _RowIndex:
    """Rows by (case, track code, frame) with no arithmetic overflow: every part is replaced by
    its dense code (``np.unique``) before the parts are combined into one sortable key."""

    def __init__(self, case: np.ndarray, tcode: np.ndarray, ntracks: int, frame: np.ndarray):
        self.cases, cc = np.unique(case, return_inverse=True)
        self.frames, fc = np.unique(frame, return_inverse=True)
        self.nt = max(int(ntracks), 1)
        pair = cc.reshape(-1) * self.nt + tcode
        self.pairs, pc_ = np.unique(pair, return_inverse=True)
        key = pc_.reshape(-1) * len(self.frames) + fc.reshape(-1)
        self.order = np.argsort(key, kind="stable")
        self.skey = key[self.order]

    def duplicate(self) -> tuple[int, int] | None:
        """(first row, repeated row) of the repeat that comes first in the file, or None."""
        d = np.flatnonzero(self.skey[1:] == self.skey[:-1])
        if not d.size:
            return None
        later = self.order[d + 1]
        k = int(np.argmin(later))
        first = int(np.searchsorted(self.skey, self.skey[d[k] + 1], side="left"))
        return int(self.order[first]), int(later[k])

    def lookup(self, case: int, tcode: int | None, frames: np.ndarray) -> np.ndarray:
        """Row index per frame, -1 where absent."""
        none = np.full(frames.shape, -1, dtype=np.int64)
        if tcode is None or not self.skey.size:
            return none
        ci = int(np.searchsorted(self.cases, case))
        if ci >= len(self.cases) or self.cases[ci] != case:
            return none
        pair = ci * self.nt + tcode
        pi = int(np.searchsorted(self.pairs, pair))
        if pi >= len(self.pairs) or self.pairs[pi] != pair:
            return none
        fi = np.searchsorted(self.frames, frames).clip(0, len(self.frames) - 1)
        ok = self.frames[fi] == frames
        q = pi * len(self.frames) + fi
        pos = np.searchsorted(self.skey, q).clip(0, len(self.skey) - 1)
        hit = ok & (self.skey[pos] == q)
        return np.where(hit, self.order[pos], -1)


def _parse_lines(lines: CsvLines, name: str, scenario: str) -> SubmissionFile:
    try:
        return _parse_table(lines, name, scenario)
    except DataError as e:  # from the CSV reader: the column named in the message
        msg = f"{e.field}: {e.message}" if e.field else e.message
        raise SubmissionError(msg, file=e.file, row=e.row) from None


def _parse_table(lines: CsvLines, name: str, scenario: str) -> SubmissionFile:
    table = _read_table(lines, name)
    header, hline, line = table.header, table.header_line, table.line
    cols = set(header)
    missing = [c for c in ("case_id", "track_id", "frame_id", "x1", "y1") if c not in cols]
    if missing:
        raise SubmissionError(f"missing columns {missing} (header: {short_repr(header, 300)})",
                              file=name, row=hline)
    k = 0
    while k < MAX_MODES and f"x{k + 1}" in cols:
        k += 1
    for i in range(1, MAX_MODES + 1):
        if (f"x{i}" in cols) != (f"y{i}" in cols):
            raise SubmissionError(f"x{i} and y{i} must both be present", file=name, row=hline)
        if i > k and f"x{i}" in cols:
            raise SubmissionError(f"x{i} present but x{k + 1} missing", file=name, row=hline)
        if i > k and f"psi_rad{i}" in cols:
            raise SubmissionError(f"psi_rad{i} present but x{i} missing", file=name, row=hline)
    has_psi = [f"psi_rad{i}" in cols for i in range(1, k + 1)]
    if any(has_psi) and not all(has_psi):
        raise SubmissionError(
            f"psi_rad columns for some modes only ({[i + 1 for i, h in enumerate(has_psi) if h]})",
            file=name,
            row=hline,
        )
    n = table.num_rows
    case = _ids(table, "case_id")
    frame = _ids(table, "frame_id")
    track, tcode, tnames = _tracks(table)
    xy = np.zeros((n, k, 2))
    psi = np.zeros((n, k)) if all(has_psi) and k else None
    present = np.zeros((n, k), bool)
    for m in range(k):
        cells = [f"x{m + 1}", f"y{m + 1}"] + ([f"psi_rad{m + 1}"] if psi is not None else [])
        got = []
        for c in cells:
            v, p, _ = table.floats(c, allow_empty=True)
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
            col = cells[int(np.flatnonzero(~np.isfinite(vals[i]))[0])]
            raise SubmissionError(
                f"{col}: non-finite value in mode {m + 1} ({', '.join(cells)})", file=name,
                row=int(line[i]),
            )
        big = present[:, m, None] & (np.abs(vals) >= MAX_VALUE)
        if big.any():
            i, c = (int(v[0]) for v in np.nonzero(big))
            raise SubmissionError(
                f"{cells[c]}: {vals[i, c]:g} is out of range (|value| < {MAX_VALUE:g}: "
                "positions in metres, headings in radians)", file=name, row=int(line[i]),
            )
    del table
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
        dup = _RowIndex(case, tcode, len(tnames), frame).duplicate()
        if dup is not None:
            i, j = dup
            raise SubmissionError(
                f"duplicate row for case {case[j]} track {track[j]} frame {frame[j]} "
                f"(first at line {int(line[i])})",
                file=name,
                row=int(line[j]),
            )
    return SubmissionFile(scenario, name, case, track, frame, xy, psi, line, tcode, tnames)


def parse_submission_csv(data: bytes, name: str, scenario: str) -> SubmissionFile:
    """Parse one submission CSV (bytes) into a :class:`SubmissionFile`.

    Raises:
        SubmissionError: missing columns, more than 6 modes, non-numeric, non-UTF-8 or
            non-finite cells, ids out of range, modes missing on some rows, duplicate
            (case, track, frame) rows; naming the file and the line.
    """
    return _parse_lines(split_lines(data), name, scenario)


# ---- zip members


class _Budget:
    """Decompressed bytes allowed for the rest of an archive."""

    def __init__(self, cap: int) -> None:
        self.cap = int(cap)
        self.used = 0

    def message(self, what: str) -> str:
        before = " with the members before it" if self.used else ""
        return (
            f"{what} more than {self.cap / 2**20:g} MiB{before}, the limit on decompressed "
            "submission data (against zip bombs); to score a real submission this large, "
            "raise it with --max-unzipped-mb N (max_unzipped_bytes in Python)"
        )


def _raw_member(path: Path, info: zipfile.ZipInfo) -> Iterator[bytes]:
    """Decompressed chunks (<= ``_CHUNK`` bytes each) of a bzip2 / lzma member.

    zipfile inflates these methods without an output limit (4 KiB of bzip2 can be gigabytes),
    so the compressed bytes are read here and decompressed with ``max_length``.
    """
    with open(path, "rb") as fh:
        fh.seek(info.header_offset)
        hdr = fh.read(30)
        if len(hdr) < 30 or hdr[:4] != b"PK\x03\x04":
            raise zipfile.BadZipFile("bad local file header")
        name_len, extra_len = struct.unpack("<HH", hdr[26:30])
        fh.seek(info.header_offset + 30 + name_len + extra_len)
        left = info.compress_size
        if info.compress_type == zipfile.ZIP_LZMA:
            pre = fh.read(4)
            if len(pre) < 4:
                raise EOFError("lzma member ends in its header")
            (psize,) = struct.unpack("<H", pre[2:4])
            props = fh.read(psize)
            left -= 4 + psize
            if len(props) < 5 or props[0] >= 9 * 5 * 5:
                raise lzma.LZMAError("bad lzma properties")
            d = props[0]
            filt = {"id": lzma.FILTER_LZMA1, "lc": d % 9, "lp": (d // 9) % 5, "pb": d // 45,
                    "dict_size": int.from_bytes(props[1:5], "little")}
            dec = lzma.LZMADecompressor(lzma.FORMAT_RAW, filters=[filt])
        else:
            dec = bz2.BZ2Decompressor()
        while not dec.eof:
            if dec.needs_input:
                if left <= 0:
                    break
                data = fh.read(min(_RAW_CHUNK, left))
                if not data:
                    raise EOFError("the archive ends inside this member")
                left -= len(data)
            else:
                data = b""
            out = dec.decompress(data, max_length=_CHUNK)
            if out:
                yield out
        if info.compress_type == zipfile.ZIP_BZIP2 and not dec.eof:
            raise EOFError("the compressed data ends early")


def _member_chunks(zf: zipfile.ZipFile, path: Path, info: zipfile.ZipInfo) -> Iterator[bytes]:
    if info.compress_type in (zipfile.ZIP_BZIP2, zipfile.ZIP_LZMA):
        crc = size = 0
        for chunk in _raw_member(path, info):
            crc = zlib.crc32(chunk, crc)
            size += len(chunk)
            if size > info.file_size:
                raise zipfile.BadZipFile(
                    f"inflates beyond its declared size of {info.file_size} bytes")
            yield chunk
        if size != info.file_size:
            raise zipfile.BadZipFile(f"{size} bytes inflated, {info.file_size} declared")
        if crc != info.CRC:
            raise zipfile.BadZipFile("Bad CRC-32")
        return
    with zf.open(info) as f:  # stored / deflate: zipfile bounds each read and checks the CRC
        while True:
            chunk = f.read(_CHUNK)
            if not chunk:
                return
            yield chunk


def _read_member(zf: zipfile.ZipFile, path: Path, info: zipfile.ZipInfo,
                 budget: _Budget) -> CsvLines:
    where = f"{path}:{info.filename}"
    if info.flag_bits & 0x1:
        raise SubmissionError("encrypted (password-protected) member: zip the files without a "
                              "password", file=where)
    if info.compress_type not in _ZIP_METHODS:
        raise SubmissionError(
            f"compression method {info.compress_type} is not supported (stored, deflate, bzip2 "
            "or lzma are)", file=where,
        )
    left = budget.cap - budget.used
    if info.file_size > left:
        raise SubmissionError(budget.message(f"declares {info.file_size} bytes unzipped:"),
                              file=where)
    lines = CsvLines()
    size = 0
    chunks = _member_chunks(zf, path, info)
    try:
        while True:
            try:
                chunk = next(chunks)
            except StopIteration:
                break
            except SubmissionError:
                raise
            except _ZIP_ERRORS as e:
                raise SubmissionError(
                    f"cannot unzip this member ({_ZIP_METHODS[info.compress_type]}): "
                    f"{one_line_error(e)} (corrupt or truncated archive)", file=where,
                ) from None
            size += len(chunk)
            if size > left:
                raise SubmissionError(budget.message("unzips to"), file=where)
            lines.feed(chunk)
    finally:
        chunks.close()
    budget.used += size
    return lines.finish()


def _is_zip(path: Path) -> bool:
    if path.suffix.lower() == ".zip":
        return True
    try:
        with open(path, "rb") as f:
            magic = f.read(4)
    except OSError:
        return False
    return magic in (b"PK\x03\x04", b"PK\x05\x06", b"PK\x07\x08") or zipfile.is_zipfile(path)


def _read_plain(p: Path) -> CsvLines:
    lines = CsvLines()
    try:
        with open(p, "rb") as f:
            while chunk := f.read(_CHUNK):
                lines.feed(chunk)
    except OSError as e:
        raise SubmissionError(f"cannot read: {one_line_error(e)}", file=p) from None
    return lines.finish()


def _base_name(member: str) -> str:
    return re.split(r"[/\\]", member)[-1]


def read_submission(
    path: str | Path, *, max_unzipped_bytes: int = MAX_UNZIPPED_BYTES
) -> dict[str, SubmissionFile]:
    """Read every ``<scenario>_sub.csv`` of a directory (recursively) or a ``.zip`` (or one
    such file).

    Args:
        path: the directory, zip archive or CSV file.
        max_unzipped_bytes: cap [bytes] on the decompressed size of a zip's submission
            members, in total (default :data:`MAX_UNZIPPED_BYTES`, 128 MiB).

    Returns:
        scenario -> :class:`SubmissionFile`.

    Raises:
        SubmissionError: no submission files, the same scenario twice, files with different
            numbers of modes, a corrupt, truncated, encrypted or too large zip (naming the
            member), or any parse error (see :func:`parse_submission_csv`).
    """
    path = Path(path)
    if int(max_unzipped_bytes) < 1:
        raise SubmissionError(f"max_unzipped_bytes must be positive, got {max_unzipped_bytes}")
    sources: list[tuple[str, str, Callable[[], CsvLines]]] = []
    zf: zipfile.ZipFile | None = None
    if path.is_dir():
        for p in sorted(path.rglob(f"*{_SUB_SUFFIX}")):
            if _CONTROL.search(p.name):
                raise SubmissionError(f"file name {ascii(p.name)} contains control characters",
                                      file=ascii(str(p.parent)))
            if p.is_file():
                sources.append((p.name[: -len(_SUB_SUFFIX)], str(p),
                                lambda p=p: _read_plain(p)))
    elif path.is_file() and path.name.endswith(_SUB_SUFFIX):
        sources.append((path.name[: -len(_SUB_SUFFIX)], str(path), lambda: _read_plain(path)))
    elif path.is_file() and _is_zip(path):
        try:
            zf = zipfile.ZipFile(path)
            infos = zf.infolist()
        except _ZIP_ERRORS as e:
            raise SubmissionError(
                f"truncated or corrupt zip archive: {one_line_error(e)}", file=path
            ) from None
        budget = _Budget(max_unzipped_bytes)
        for info in sorted(infos, key=lambda i: i.filename):
            base = _base_name(info.filename)
            if info.is_dir() or not base.endswith(_SUB_SUFFIX) or base.startswith("._"):
                continue
            if _CONTROL.search(info.filename):
                raise SubmissionError(f"member name {ascii(info.filename)} contains control "
                                      "characters", file=path)
            sources.append((base[: -len(_SUB_SUFFIX)], f"{path}:{info.filename}",
                            lambda info=info: _read_member(zf, path, info, budget)))
    elif path.is_file():
        raise SubmissionError(
            f"not a directory, a zip archive or a *{_SUB_SUFFIX} file", file=path
        )
    else:
        raise SubmissionError("no such file or directory", file=path)
    try:
        if not sources:
            raise SubmissionError(f"no *{_SUB_SUFFIX} files found", file=path)
        seen: dict[str, str] = {}
        for scenario, name, _ in sources:
            if scenario in seen:
                raise SubmissionError(f"scenario {scenario} also in {seen[scenario]}", file=name)
            seen[scenario] = name
        out: dict[str, SubmissionFile] = {}
        for scenario, name, read in sources:
            out[scenario] = _parse_lines(read(), name, scenario)
    finally:
        if zf is not None:
            zf.close()
    ks = {s.num_modes for s in out.values() if s.case.size}
    if len(ks) > 1:
        first = next(s for s in out.values() if s.case.size)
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
    """Scenario of a ground-truth file name: ``X_val.csv`` / ``X_val.csv.gz`` / ``X_gt.csv`` /
    ``X.csv`` -> X."""
    stem = csv_stem(Path(path))
    for suf in _GT_SUFFIXES:
        if stem.endswith(suf):
            return stem[: -len(suf)]
    return stem


def find_ground_truth(gt_dir: str | Path) -> dict[str, Path]:
    """scenario -> ground-truth case file (``*.csv`` or ``*.csv.gz``, recursively) in ``gt_dir``
    (``_obs`` and ``_sub`` files are not ground truth), or of ``gt_dir`` itself where it is one
    case file."""
    gt_dir = Path(gt_dir)
    if not gt_dir.exists():
        raise SubmissionError("no such file or folder", file=gt_dir)
    if gt_dir.is_file():
        # one case file, as predict --data takes one
        if not is_csv(gt_dir) or csv_stem(gt_dir).endswith(("_obs", "_sub")):
            raise SubmissionError("ground truth must be a case file (*.csv, *.csv.gz; not an "
                                  "_obs or _sub file) or a folder of them", file=gt_dir)
        return {gt_scenario(gt_dir): gt_dir}
    if not gt_dir.is_dir():
        raise SubmissionError("ground truth must be a directory of case files", file=gt_dir)
    if (gt_dir / "maps").is_dir() and (gt_dir / "val").is_dir():
        # a whole v1.2 root holds every split: its train files would clash with val's
        raise SubmissionError("this is an INTERACTION root (maps/, val/, ...): give its val/ "
                              "folder (the split the submission predicts) as the ground truth",
                              file=gt_dir)
    out: dict[str, Path] = {}
    for p in glob_csv(gt_dir, "**/*"):
        stem = csv_stem(p)
        if not p.is_file() or stem.endswith(("_obs", "_sub")):
            continue
        sc = gt_scenario(p)
        if sc in out:
            raise SubmissionError(f"two ground-truth files for scenario {sc}: {out[sc]}", file=p)
        out[sc] = p
    if not out:
        obs = [p for p in glob_csv(gt_dir, "**/*") if csv_stem(p).endswith("_obs")]
        why = (f": its {len(obs)} *_obs file(s) hold the history only (a test split has no "
               "ground truth)") if obs else ""
        raise SubmissionError(f"no ground-truth case files (*.csv, *.csv.gz) found{why}",
                              file=gt_dir)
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
        conditional: scored as the conditional track (the ego given, see the module docstring).
        cases_without_ego: conditional only: ground-truth cases left out because no agent of
            theirs could be the ego.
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
    conditional: bool = False
    cases_without_ego: int = 0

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
            "conditional": self.conditional,
            "cases_without_ego": self.cases_without_ego,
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
        index = _RowIndex(sub.case, sub.track_code, len(sub.track_names), sub.frame)
        tindex = {t: i for i, t in enumerate(sub.track_names.tolist())}
        cases_present = set(index.cases.tolist())
    else:
        index, tindex, cases_present = None, {}, set()

    def lookup(case: int, track: str, frames: np.ndarray) -> np.ndarray:
        """Row index per frame, -1 where absent."""
        if index is None:
            return np.full(frames.shape, -1, dtype=np.int64)
        return index.lookup(case, tindex.get(track), frames)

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
    k: int = NUM_MODES,
    allow_missing: bool = False,
    config: MetricConfig | None = None,
    progress=None,
    max_unzipped_bytes: int = MAX_UNZIPPED_BYTES,
    conditional: bool = False,
) -> SubmissionScore:
    """Score an INTERPRET submission against ground-truth case files.

    Args:
        submission: directory or zip (or the result of :func:`read_submission`).
        ground_truth: directory of case files (or scenario -> scenes).
        k: modes used: the first ``min(k, K)`` columns of the submission.
        allow_missing: count agents with missing rows as missed instead of failing.
        config: metric options (``k`` is overridden; default circles, own-speed miss test).
        progress: optional callable(str) for progress lines.
        max_unzipped_bytes: cap [bytes] on the decompressed size of a zip submission
            (:func:`read_submission`; default :data:`MAX_UNZIPPED_BYTES`).
        conditional: score the conditional track: each case's ego (its
            ``interesting_agent``, else :func:`~thomas_env.evaluation.conditional.choose_ego`)
            is marked and left out; cases without one are not scored.

    Returns:
        :class:`SubmissionScore`.

    Raises:
        SubmissionError: bad files (named with the row), a corrupt or too large zip, a
            submission scenario without ground truth, or missing rows without
            ``allow_missing``.
    """
    if k < 1 or k > MAX_MODES:
        raise SubmissionError(f"--k must be in 1..{MAX_MODES}, got {k}")
    subs = submission if isinstance(submission, dict) else read_submission(
        submission, max_unzipped_bytes=max_unzipped_bytes
    )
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
            f"{unknown[0]}{{{','.join(_GT_SUFFIXES)}}}.csv[.gz]; have: "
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
    missing_agents = extra_rows = ego_rows = without_ego = 0
    extra: list[str] = []
    for scenario in sorted(gt_files):
        scenes = gt_scenes[scenario] if gt_scenes is not None else read_ground_truth(
            gt_files[scenario]
        )
        if conditional:
            scenes, n_without = _conditional_scenes(scenes)
            without_ego += n_without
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
    if conditional:
        notes.append(
            "conditional: the ego (interesting_agent, else the agent chosen by the rule of "
            "evaluate --conditional) was given and is left out of every metric"
            + (f"; {without_ego} case(s) without an agent logged for the whole horizon are "
               "not scored" if without_ego else "")
        )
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
        conditional=conditional,
        cases_without_ego=without_ego,
    )


def _conditional_scenes(scenes: list[Scene]) -> tuple[list[Scene], int]:
    """(the scenes with their ego marked as interesting_agent, number left out for want of an
    ego), by :func:`thomas_env.evaluation.conditional.conditional_case`."""
    from thomas_env.evaluation.conditional import conditional_case

    out, without = [], 0
    for sc in scenes:
        if sc.future_steps < FUTURE_FRAMES:
            out.append(sc)  # too short to score: _match_scenario says so
            continue
        case = conditional_case(sc, FUTURE_FRAMES)
        if case is None:
            without += 1
        else:
            out.append(case[0])
    return out, without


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
