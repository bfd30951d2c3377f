"""Fast CSV reading with errors that name the file, the 1-based line and the column.

Files are read by ``pyarrow.csv`` with every column as a string (multi-threaded), then the
numeric columns are cast in one vectorised call each. Only when a cast fails (a non-numeric
cell) or a check finds a bad value is the slow path taken that finds the offending rows, so a
well-formed file pays nothing for the error reporting.

Line numbers count the header as line 1 and are lines of the decompressed text for ``.csv.gz``
files. A line ends at ``\n``, ``\r\n`` or a bare ``\r`` (as for the CSV reader); a quoted
cell may span lines, and its row is named by the line it starts on. Blank lines are skipped by
the reader and still counted in line numbers (the mapping from data row to line is computed on
the error path only).

Hostile input stays bounded:

* a ``.csv.gz`` file is first decompressed as a stream (constant memory) to check that it is a
  complete gzip file and that its decompressed size is at most :data:`MAX_CSV_BYTES` (2 GiB;
  the environment variable ``THOMAS_ENV_MAX_CSV_BYTES`` or the ``max_bytes`` argument of
  :func:`read_string_table` sets another cap, in bytes), so a small file that inflates to
  gigabytes (a gzip bomb) is a :class:`~thomas_env.errors.DataError` before anything is
  parsed. Only then does ``pyarrow`` read it (the whole table is held in memory, which is what
  real data needs: INTERACTION files are < 100 MB);
* the header line may be at most :data:`MAX_HEADER_BYTES` long;
* a truncated or corrupt gzip file, a file that is not UTF-8 text and any error of the CSV
  parser are one-line :class:`~thomas_env.errors.DataError` messages naming the file (and the
  line where known).

CSV text held in memory (zip members of a submission) is read by
:mod:`thomas_env.data._csv_text` through the same pyarrow call (:func:`arrow_csv`).
"""

from __future__ import annotations

import csv
import gzip
import os
import sys
import zlib
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from thomas_env.errors import ConfigError, DataError


def _pa():
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.csv as pacsv

    return pa, pc, pacsv


CSV_SUFFIXES = (".csv", ".csv.gz")

#: Default cap [bytes] on the decompressed size of a ``.csv.gz`` file (2 GiB).
MAX_CSV_BYTES = 2 * 1024**3
#: Environment variable that overrides :data:`MAX_CSV_BYTES` (an integer number of bytes).
MAX_CSV_BYTES_ENV = "THOMAS_ENV_MAX_CSV_BYTES"
#: Longest header line accepted [bytes] (a real header is about 100 bytes).
MAX_HEADER_BYTES = 1 << 20
#: Longest cell text quoted in an error message [characters].
_QUOTE = 80


def is_csv(path: Path) -> bool:
    """True for ``.csv`` and gzip-compressed ``.csv.gz`` files."""
    return Path(path).name.lower().endswith(CSV_SUFFIXES)


def is_gzip(path: Path) -> bool:
    """True for ``*.gz`` files (read through gzip)."""
    return str(path).lower().endswith(".gz")


def csv_stem(path: Path) -> str:
    """File name without ``.csv`` / ``.csv.gz``: ``X_val.csv.gz`` -> ``X_val``."""
    name = Path(path).name
    for suf in (".csv.gz", ".csv"):
        if name.lower().endswith(suf):
            return name[: -len(suf)]
    return Path(path).stem


def _not_finite(value) -> str:
    """The message for a NaN or infinite cell (a missing value is an empty cell)."""
    return (f"value must be finite, got {float(value)!r} (leave the cell empty where a value is "
            "missing)")


def _hidden(path: Path, folder: Path) -> bool:
    """A dot-file or a file in a dot-folder or ``__MACOSX/`` below ``folder``: the AppleDouble
    ``._X.csv`` companions and resource folders that unpacking a zip on macOS or copying it to
    FAT/exFAT leaves beside the data."""
    parts = path.relative_to(folder).parts
    return any(q.startswith(".") or q == "__MACOSX" for q in parts)


def glob_csv(folder: Path, pattern: str = "*") -> list[Path]:
    """Sorted ``pattern.csv`` and ``pattern.csv.gz`` files of ``folder`` (glob ``pattern``; the
    suffix in any letter case), without hidden files (:func:`_hidden`).

    Raises:
        DataError: a file given twice, as ``X.csv`` and ``X.csv.gz`` in one folder (both would
            be read: every case twice).
    """
    folder = Path(folder)
    # the suffix in any case (X.CSV, X.csv.GZ), as a single file given by name is read
    found = sorted(f for f in folder.glob(pattern) if is_csv(f) and not _hidden(f, folder))
    seen: dict[tuple[Path, str], Path] = {}
    for f in found:
        key = (f.parent, csv_stem(f))
        if key in seen:
            raise DataError(f"{seen[key].name} and {f.name} are the same file twice (plain and "
                            "gzip-compressed): keep one of them", file=f.parent, field="path")
        seen[key] = f
    return found


def one_line(text: object, limit: int = 200) -> str:
    """``text`` as one printable line of at most ``limit`` characters (for error messages)."""
    s = str(text)
    s = s.encode("unicode_escape").decode("ascii") if not s.isprintable() else s
    return s if len(s) <= limit else s[: limit - 3] + "..."


def _cut(text: str, limit: int = _QUOTE) -> str:
    """``text`` cut to ``limit`` characters (``...`` marks the cut)."""
    return text if len(text) <= limit else text[: limit - 3] + "..."


def max_csv_bytes(max_bytes: int | None = None) -> int:
    """The decompressed-size cap [bytes] for ``.csv.gz`` files.

    Args:
        max_bytes: an explicit cap; ``None`` takes ``$THOMAS_ENV_MAX_CSV_BYTES`` when set,
            else :data:`MAX_CSV_BYTES`.

    Raises:
        ConfigError: a cap (or the environment variable) that is not a positive integer.
    """
    if max_bytes is None:
        env = os.environ.get(MAX_CSV_BYTES_ENV, "").strip()
        if not env:
            return MAX_CSV_BYTES
        try:
            max_bytes = int(env)
        except ValueError:
            raise ConfigError(
                f"{MAX_CSV_BYTES_ENV} must be a positive integer (bytes), got {env!r}"
            ) from None
    if int(max_bytes) != max_bytes or max_bytes < 1:
        raise ConfigError(f"max_bytes must be a positive integer (bytes), got {max_bytes!r}")
    return int(max_bytes)


def _gzip_error(e: BaseException, path: Path) -> DataError:
    """A one-line DataError for an exception of open / the gzip module / zlib."""
    if isinstance(e, EOFError):
        msg = "gzip data ends early: the file is truncated"
    elif isinstance(e, gzip.BadGzipFile):
        msg = f"not a valid gzip file: {one_line(e)}"
    elif isinstance(e, zlib.error):
        msg = f"corrupt gzip data: {one_line(e)}"
    else:
        msg = f"cannot read file: {one_line(getattr(e, 'strerror', None) or e)}"
    return DataError(msg, file=path)


def check_gzip(path: str | Path, max_bytes: int | None = None) -> int:
    """Decompress ``path`` as a stream (constant memory) and check it.

    Args:
        path: a ``.gz`` file (one or more gzip members, as ``cat a.gz b.gz`` gives).
        max_bytes: cap on the decompressed size [bytes] (see :func:`max_csv_bytes`).

    Returns:
        The decompressed size [bytes].

    Raises:
        DataError: not a gzip file, truncated or corrupt data, bytes after the gzip data
            (naming the decompressed line reached), or more than ``max_bytes`` bytes once
            decompressed.
    """
    path = Path(path)
    cap = max_csv_bytes(max_bytes)
    total = 0
    lines = 0
    step = 1 << 20  # [bytes] of output per call: memory stays bounded whatever the ratio

    def fail(msg: str) -> DataError:
        if total == 0:
            return DataError(msg, file=path)
        return DataError(f"{msg} (after {lines:,} decompressed lines)", file=path,
                         row=lines + 1)

    def count(out: bytes) -> None:
        nonlocal total, lines
        total += len(out)
        lines += out.count(b"\n")
        if total > cap:
            raise DataError(f"decompressed data exceeds {cap:,} bytes (the cap for .csv.gz "
                            f"files; set {MAX_CSV_BYTES_ENV} to raise it)", file=path)

    try:
        with open(path, "rb") as f:
            d = zlib.decompressobj(wbits=31)
            started = False
            while True:
                data = f.read(1 << 16)
                if not data:
                    break
                while data:
                    if d.eof:
                        # another gzip member, or bytes that are none
                        if data[:2] != b"\x1f\x8b":
                            raise fail("not a valid gzip file: unexpected bytes after the "
                                       "gzip data")
                        d = zlib.decompressobj(wbits=31)
                    if not started and data[:2] != b"\x1f\x8b":
                        raise fail("not a gzip file (no gzip header)")
                    started = True
                    count(d.decompress(data, step))
                    data = d.unconsumed_tail if not d.eof else d.unused_data
            if not started:
                raise fail("empty file (no gzip data)")
            while not d.eof:
                out = d.decompress(b"", step)
                if not out:
                    raise fail("gzip data ends early: the file is truncated")
                count(out)
    except zlib.error as e:
        raise fail(f"corrupt gzip data: {one_line(e)}") from None
    except OSError as e:
        raise DataError(f"cannot read file: {one_line(e.strerror or e)}", file=path) from None
    return total


def _open_binary(path: Path):
    return gzip.open(path, "rb") if is_gzip(path) else open(path, "rb")


def physical_lines(path: Path) -> Iterator[bytes]:
    """The lines of ``path`` (decompressed for ``.gz``) without their line ends; a line ends at
    ``\n``, ``\r\n`` or a bare ``\r``, as for the CSV reader."""
    with _open_binary(path) as f:
        for raw in f:
            if raw.endswith(b"\n"):
                raw = raw[:-1]
            if raw.endswith(b"\r"):
                raw = raw[:-1]
            if b"\r" in raw:
                yield from raw.split(b"\r")
            else:
                yield raw


def read_header(path: Path) -> list[str]:
    """Column names of the CSV at ``path`` (first line, BOM and whitespace stripped).

    ``.csv.gz`` files are decompressed on the fly (pyarrow does the same for the body).

    Raises:
        DataError: unreadable or corrupt file, an empty or over-long first line, not UTF-8.
    """
    path = Path(path)
    try:
        with _open_binary(path) as f:
            first = f.readline(MAX_HEADER_BYTES + 1)
    except (OSError, EOFError, zlib.error) as e:
        raise _gzip_error(e, path) from None
    if len(first) > MAX_HEADER_BYTES:
        raise DataError(f"the header line is longer than {MAX_HEADER_BYTES:,} bytes: not a CSV "
                        "file?", file=path, row=1)
    try:
        text = first.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise DataError("not a UTF-8 text file", file=path, row=1) from e
    text = text.split("\r")[0] if "\r" in text.rstrip("\r\n") else text
    text = text.strip("\r\n")
    if not text.strip():
        raise DataError("empty file or empty header line", file=path, row=1)
    return [c.strip() for c in text.split(",")]


@dataclass
class Problems:
    """Bad rows found by the checks.

    In strict mode the first problem raises :class:`DataError` at once; in lenient mode every
    problem is kept (first one per row) and the reader skips the tracks holding them.
    """

    table: StringTable
    lenient: bool
    rows: dict = field(default_factory=dict)  # data row index -> (field, message)

    def add(self, mask: np.ndarray, column: str, message) -> None:
        """Flag the rows where ``mask`` is True; ``message(i)`` describes row ``i``."""
        idx = np.flatnonzero(mask)
        if idx.size == 0:
            return
        if not self.lenient:
            i = int(idx[0])
            raise DataError(message(i), file=self.table.path, row=self.table.line(i), field=column)
        for i in idx.tolist():
            if i not in self.rows:
                self.rows[i] = (column, message(i))

    def add_rows(self, idx: Sequence[int], column: str, message) -> None:
        m = np.zeros(self.table.num_rows, dtype=bool)
        m[np.asarray(idx, dtype=np.int64)] = True
        self.add(m, column, message)

    def mask(self) -> np.ndarray:
        m = np.zeros(self.table.num_rows, dtype=bool)
        if self.rows:
            m[np.fromiter(self.rows.keys(), dtype=np.int64)] = True
        return m


class StringTable:
    """A CSV file read with every column as strings (or, when the whole file parses, with the
    numeric columns already typed).

    Attributes:
        path: the file.
        header: column names as in the file.
        num_rows: number of data rows parsed (malformed rows excluded).
        bad_lines: 1-based line numbers of malformed rows (wrong number of cells), with text.
    """

    def __init__(self, path: Path, header: list[str], table, bad_rows: list[str]) -> None:
        self.path = path
        self.header = header
        self._table = table
        self.num_rows = int(table.num_rows)
        self._bad_rows_text = bad_rows
        self._lines: np.ndarray | None = None
        self._bad_lines: list[tuple[int, str]] | None = None
        self._cols: dict = {}

    @property
    def num_malformed(self) -> int:
        return len(self._bad_rows_text)

    def _scan_lines(self) -> None:
        """Map data rows to file lines (slow path, errors only).

        Rows are split as the CSV reader splits them (quoted cells may hold commas and line
        ends); a row is named by the line it starts on. Lines of ``.csv.gz`` files are lines of
        the decompressed text.
        """
        self._lines, self._bad_lines, _ = scan_rows(self.path, len(self.header))

    def line(self, i: int) -> int:
        """1-based file line of data row ``i`` (header = line 1)."""
        if self._lines is None:
            self._scan_lines()
        assert self._lines is not None
        if 0 <= i < len(self._lines):
            return int(self._lines[i])
        return i + 2

    def lines(self, idx: np.ndarray) -> np.ndarray:
        if self._lines is None:
            self._scan_lines()
        assert self._lines is not None
        idx = np.asarray(idx, dtype=np.int64)
        if len(self._lines) == self.num_rows:
            return self._lines[idx]
        return idx + 2

    def bad_lines(self) -> list[tuple[int, str]]:
        """(line, text) of malformed rows."""
        if not self._bad_rows_text:
            return []
        if self._bad_lines is None:
            self._scan_lines()
        assert self._bad_lines is not None
        return self._bad_lines

    def has(self, column: str) -> bool:
        return column in self.header

    def strings(self, column: str):
        """The column as one pyarrow array (strings, or the type the reader parsed)."""
        if column not in self._cols:
            self._cols[column] = self._table.column(column).combine_chunks()
        return self._cols[column]

    def strings_np(self, column: str) -> np.ndarray:
        """The column as a numpy array of Python str (object dtype)."""
        return np.asarray(self.strings(column).to_pylist(), dtype=object)

    # -- typed views ---------------------------------------------------------------------

    def floats(
        self, column: str, problems: Problems, *, allow_empty: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        """Parse ``column`` as float64.

        Returns:
            (values, present): (N,) float64 (0 where empty or bad) and (N,) bool, False for
            empty cells (only allowed with ``allow_empty``) and bad cells (lenient mode).

        Raises:
            DataError: naming file, line and column for a non-numeric cell, NaN or inf, or an
                empty cell in a required column (strict mode).
        """
        pa, pc, _ = _pa()
        arr = self.strings(column)
        n = len(arr)
        if pa.types.is_floating(arr.type) or pa.types.is_integer(arr.type):
            return self._typed_floats(column, arr, problems, allow_empty)
        lens = pc.utf8_length(arr)
        has_empty = n > 0 and pc.min(lens).as_py() == 0
        if has_empty:
            empty_mask = pc.equal(lens, 0)
            arr_c = pc.if_else(empty_mask, pa.scalar(None, pa.string()), arr)
            empty = empty_mask.to_numpy(zero_copy_only=False)
        else:
            arr_c = arr
            empty = None
        bad = None
        try:
            cast = pc.cast(arr_c, pa.float64())
            if has_empty:
                cast = cast.fill_null(0.0)
            vals = cast.to_numpy(zero_copy_only=False)
        except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
            # slow path: find the cells that are not numbers
            py = arr.to_pylist()
            vals = np.zeros(n, dtype=np.float64)
            bad = np.zeros(n, dtype=bool)
            for i, s in enumerate(py):
                if not s:
                    continue
                try:
                    if "_" in s:  # Python's float() takes "1_0"; no CSV writer means 10
                        raise ValueError(s)
                    vals[i] = float(s)
                except ValueError:
                    bad[i] = True
            py_ref = py

            def msg_bad(i: int) -> str:
                return f"not a number: {_cut(py_ref[i])!r}"

            problems.add(bad, column, msg_bad)
        vals = np.asarray(vals, dtype=np.float64)
        if not np.isfinite(vals).all():
            nonfinite = ~np.isfinite(vals)
            vals_ref = vals.copy()

            def msg_nf(i: int) -> str:
                return _not_finite(vals_ref[i])

            problems.add(nonfinite if bad is None else nonfinite & ~bad, column, msg_nf)
            bad = nonfinite if bad is None else bad | nonfinite
        if empty is not None and not allow_empty:
            problems.add(empty, column, lambda i: "empty cell (a number is required)")
        if empty is None and bad is None:
            return vals, np.ones(n, dtype=bool)
        missing = empty if bad is None else bad if empty is None else empty | bad
        present = ~missing
        return np.where(present, vals, 0.0), present

    def _typed_floats(self, column, arr, problems, allow_empty):
        n = len(arr)
        if arr.null_count:
            empty = arr.is_null().to_numpy(zero_copy_only=False)
            vals = arr.fill_null(0).to_numpy(zero_copy_only=False).astype(np.float64)
            if not allow_empty:
                problems.add(empty, column, lambda i: "empty cell (a number is required)")
        else:
            empty = None
            vals = arr.to_numpy(zero_copy_only=False).astype(np.float64, copy=False)
        bad = None
        if not np.isfinite(vals).all():
            bad = ~np.isfinite(vals)
            vals_ref = vals.copy()
            problems.add(bad, column, lambda i: _not_finite(vals_ref[i]))
        if empty is None and bad is None:
            return vals, np.ones(n, dtype=bool)
        missing = empty if bad is None else bad if empty is None else empty | bad
        return np.where(missing, 0.0, vals), ~missing

    def integers(
        self, column: str, problems: Problems, *, max_abs: int = 2**62
    ) -> tuple[np.ndarray, np.ndarray]:
        """Parse ``column`` as integers (written as ``7`` or ``7.0``).

        Args:
            column: the column.
            problems: where bad cells go.
            max_abs: largest magnitude accepted; a cell beyond it (``1e20`` would not even fit
                int64) is a problem "out of range", never a wrapped-around value.

        Returns:
            (values, ok): (N,) int64 (0 where bad) and (N,) bool.
        """
        pa, pc, _ = _pa()
        arr = self.strings(column)
        n = len(arr)
        vals = None
        if pa.types.is_integer(arr.type) and arr.null_count == 0:
            vals = arr.to_numpy().astype(np.int64, copy=False)
        elif pa.types.is_string(arr.type):
            # plain integers without empty cells cast directly; a failing cast is slow on a
            # long column, so probe its head first
            try:
                pc.cast(arr.slice(0, 64), pa.int64())
                vals = np.asarray(pc.cast(arr, pa.int64()).to_numpy(zero_copy_only=False),
                                  dtype=np.int64)
            except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
                pass
        if vals is not None:
            big = (vals > max_abs) | (vals < -max_abs)
            if not big.any():
                return vals, np.ones(n, dtype=bool)
            ok = ~big
            vals_ref = vals.copy()
            problems.add(big, column, lambda i: f"{column} {vals_ref[i]} is out of range "
                         f"(at most {max_abs:,} in magnitude)")
            return np.where(ok, vals, 0), ok
        fl, ok = self.floats(column, problems)
        big = ok & (np.abs(fl) > max_abs)
        if big.any():
            fl_ref = fl.copy()
            problems.add(big, column, lambda i: f"{column} {fl_ref[i]:g} is out of range "
                         f"(at most {max_abs:,} in magnitude)")
            ok = ok & ~big
        frac = ok & (np.abs(fl - np.round(fl)) > 1e-9)
        if frac.any():
            fl_ref = fl.copy()
            problems.add(frac, column, lambda i: f"not an integer: {fl_ref[i]!r}")
        ok = ok & ~frac
        return np.where(ok, np.round(fl), 0).astype(np.int64), ok

    def flags(self, column: str, problems: Problems) -> tuple[np.ndarray, np.ndarray]:
        """Parse a 0/1 column (also ``true``/``false``); returns (values, ok)."""
        py = self.strings_np(column)
        low = np.char.lower(np.char.strip(py.astype(str)))
        one = np.isin(low, ["1", "1.0", "true", "yes"])
        zero = np.isin(low, ["0", "0.0", "false", "no"])
        bad = ~(one | zero)
        if bad.any():
            problems.add(bad, column, lambda i: f"expected 0 or 1, got {_cut(py[i])!r}")
        return one, ~bad

    def nonempty_strings(self, column: str, problems: Problems) -> np.ndarray:
        """The column as (N,) str; empty cells are problems."""
        _, pc, _ = _pa()
        arr = self.strings(column)
        empty = pc.equal(pc.utf8_length(pc.utf8_trim_whitespace(arr)), 0).to_numpy(
            zero_copy_only=False
        )
        if empty.any():
            problems.add(empty, column, lambda i: "empty cell")
        return empty


def scan_rows(path: Path, ncols: int) -> tuple[np.ndarray, list[tuple[int, str]], int | None]:
    """Split the data rows of ``path`` as the CSV reader does, keeping their line numbers.

    Args:
        path: the CSV file (``.gz`` is decompressed).
        ncols: cells per row (the header's).

    Returns:
        ``(lines, bad, non_utf8)``: (R,) int64 start line of each well-formed data row (header =
        line 1), ``(line, text)`` of each malformed row (wrong number of cells) and the first
        line that is not UTF-8 (``None`` if all are).
    """
    state = {"line": 1, "non_utf8": None}

    def texts():
        it = physical_lines(path)
        next(it, None)  # the header: the CSV reader skips one physical line
        for raw in it:
            state["line"] += 1
            try:
                text = raw.decode("utf-8")
            except UnicodeDecodeError:
                if state["non_utf8"] is None:
                    state["non_utf8"] = state["line"]
                text = raw.decode("utf-8", "replace")
            yield text + "\n"

    lines: list[int] = []
    bad: list[tuple[int, str]] = []
    old_limit = csv.field_size_limit()
    csv.field_size_limit(2**31 - 1)
    try:
        reader = csv.reader(texts())
        start = 2
        try:
            for row in reader:
                if row:
                    if len(row) == ncols:
                        lines.append(start)
                    else:
                        bad.append((start, ",".join(row).rstrip("\n")))
                start = reader.line_num + 2
        except csv.Error:
            pass  # the rest cannot be split (the reader's own error is reported instead)
    finally:
        csv.field_size_limit(old_limit)
    return np.asarray(lines, dtype=np.int64), bad, state["non_utf8"]


def arrow_csv(source, header: list[str], column_types: dict, *, include: Sequence[str] = (),
              invalid_row_handler=None, threads: bool = True):
    """The one pyarrow CSV read behind both readers (files here, text in memory in
    :mod:`thomas_env.data._csv_text`).

    Args:
        source: a path (``.gz`` is decompressed) or a pyarrow buffer.
        header: the column names; the first line (the header, read by the caller) is skipped.
        column_types: column -> pyarrow type.
        include: the columns to keep (all when empty).
        invalid_row_handler: pyarrow's handler for rows with the wrong number of cells (None:
            such a row is an error).
        threads: parse in parallel (pyarrow names the row of an error only without).

    Returns:
        The pyarrow table: empty cells are nulls in typed columns and empty strings (never
        nulls) in string and binary columns.

    Raises:
        pyarrow.ArrowException, OSError, ValueError: as ``pyarrow.csv.read_csv``.
    """
    _, _, pacsv = _pa()
    return pacsv.read_csv(
        source,
        read_options=pacsv.ReadOptions(column_names=header, skip_rows=1, use_threads=threads),
        parse_options=pacsv.ParseOptions(invalid_row_handler=invalid_row_handler),
        convert_options=pacsv.ConvertOptions(
            column_types=column_types,
            include_columns=list(include),
            null_values=[""],
            strings_can_be_null=False,
            quoted_strings_can_be_null=False,
        ),
    )


def read_string_table(
    path: str | Path,
    *,
    required: Sequence[str],
    lenient: bool = False,
    report=None,
    numeric: dict | None = None,
    max_bytes: int | None = None,
) -> StringTable:
    """Read ``path``, checking the header; columns are strings except ``numeric`` ones.

    Args:
        path: CSV file (``.csv.gz`` is decompressed).
        required: columns that must be present (order free).
        numeric: column -> pyarrow type parsed by the reader when every cell of the file is
            valid (empty cells become nulls); if any cell is not, everything is read as strings
            so that :meth:`StringTable.floats` can name the bad cell.
        lenient: malformed rows (wrong number of cells) are skipped and reported instead of
            raising.
        report: optional LoadReport for skipped malformed rows.
        max_bytes: cap on the decompressed size of a ``.csv.gz`` file [bytes] (default
            ``$THOMAS_ENV_MAX_CSV_BYTES`` or :data:`MAX_CSV_BYTES`).

    Raises:
        DataError: missing columns (line 1, naming the column and what was found instead),
            malformed rows in strict mode (naming the line), unreadable, truncated or corrupt
            files, a ``.csv.gz`` file over the cap, text that is not UTF-8 (naming the line).
    """
    pa, _, _ = _pa()
    path = Path(path)
    header = read_header(path)
    dupes = sorted({c for c in header if header.count(c) > 1})
    if dupes:
        raise DataError(f"duplicate column {dupes[0]!r}", file=path, row=1, field=dupes[0])
    missing = [c for c in required if c not in header]
    if missing:
        extra = [c for c in header if c not in required]
        hint = f"; unexpected columns: {', '.join(extra)}" if extra else ""
        raise DataError(
            one_line(f"missing column {missing[0]!r} (found: {', '.join(header)}){hint}", 400),
            file=path,
            row=1,
            field=missing[0],
        )
    if is_gzip(path):
        # a complete gzip file below the cap (constant memory), before pyarrow inflates it
        check_gzip(path, max_bytes)
    bad_rows: list[str] = []

    def on_invalid(row) -> str:
        bad_rows.append(row.text)  # pyarrow decodes it first: see _quiet_undecodable_rows
        return "skip"

    def read(types: dict):
        with _quiet_undecodable_rows():
            return _read(types)

    def _read(types: dict):
        # pyarrow infers the compression from a lower-case ".gz" only: X.csv.GZ is opened as gzip
        # here (a new stream per read)
        src = pa.input_stream(str(path), compression="gzip") if is_gzip(path) else path
        return arrow_csv(src, header, types, invalid_row_handler=on_invalid)

    table = None
    if numeric:
        # fast path: let the CSV reader parse the numeric columns; any bad cell makes it fail,
        # and the all-strings read below then finds and names it
        types = {c: pa.string() for c in header}
        types.update({c: t for c, t in numeric.items() if c in types})
        try:
            table = read(types)
        except (pa.ArrowException, OSError, ValueError):
            table = None
            bad_rows.clear()  # the all-strings read below collects them again
    if table is None:
        try:
            table = read({c: pa.string() for c in header})
        except (pa.ArrowException, OSError, ValueError) as e:
            raise _parse_error(e, path, len(header)) from None
    st = StringTable(path, header, table, bad_rows)
    if bad_rows:
        lines = st.bad_lines()
        if not lenient:
            line, text = lines[0] if lines else (None, bad_rows[0])
            raise DataError(
                f"expected {len(header)} cells, got {text.count(',') + 1}: "
                f"{_cut(text)!r}",
                file=path,
                row=line,
                field="(row)",
            )
        if report is not None:
            for line, text in lines:
                report.skip(
                    f"line {line}", path, f"expected {len(header)} cells, got "
                    f"{text.count(',') + 1}", row=line
                )
    return st


def _parse_error(e: BaseException, path: Path, ncols: int) -> DataError:
    """A one-line DataError for a failed CSV read, naming the line where it can be found."""
    try:
        _, bad, non_utf8 = scan_rows(path, ncols)
    except (OSError, EOFError, zlib.error):
        bad, non_utf8 = [], None
    if non_utf8 is not None:
        return DataError("not UTF-8 text", file=path, row=non_utf8)
    if isinstance(e, OSError) and is_gzip(path):
        return DataError(f"cannot decompress: {one_line(e)}", file=path)
    if bad:
        line, text = bad[0]
        return DataError(f"expected {ncols} cells, got {text.count(',') + 1}: "
                         f"{_cut(text)!r}", file=path, row=line, field="(row)")
    return DataError(f"CSV parse error: {one_line(str(e).removeprefix('CSV parse error: '))}",
                     file=path)


@contextmanager
def _quiet_undecodable_rows():
    """Swallow the UnicodeDecodeError pyarrow hits (and prints as "Exception ignored") when
    it decodes a malformed row that is not UTF-8 for the invalid-row handler; the read then
    fails and :func:`_parse_error` names the line."""
    prev = sys.unraisablehook

    def hook(u) -> None:
        if isinstance(u.exc_value, UnicodeDecodeError):
            return
        prev(u)

    sys.unraisablehook = hook
    try:
        yield
    finally:
        sys.unraisablehook = prev
