"""Fast CSV reading with errors that name the file, the 1-based line and the column.

Files are read by ``pyarrow.csv`` with every column as a string (multi-threaded), then the
numeric columns are cast in one vectorised call each. Only when a cast fails (a non-numeric
cell) or a check finds a bad value is the slow path taken that finds the offending rows, so a
well-formed file pays nothing for the error reporting.

Line numbers count the header as line 1. Blank lines are skipped by the reader and still counted
in line numbers (the mapping from data row to line is computed on the error path only).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from thomas_env.errors import DataError


def _pa():
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.csv as pacsv

    return pa, pc, pacsv


CSV_SUFFIXES = (".csv", ".csv.gz")


def is_csv(path: Path) -> bool:
    """True for ``.csv`` and gzip-compressed ``.csv.gz`` files."""
    return Path(path).name.lower().endswith(CSV_SUFFIXES)


def csv_stem(path: Path) -> str:
    """File name without ``.csv`` / ``.csv.gz``: ``X_val.csv.gz`` -> ``X_val``."""
    name = Path(path).name
    for suf in (".csv.gz", ".csv"):
        if name.lower().endswith(suf):
            return name[: -len(suf)]
    return Path(path).stem


def glob_csv(folder: Path, pattern: str = "*") -> list[Path]:
    """Sorted ``pattern.csv`` and ``pattern.csv.gz`` files of ``folder`` (glob ``pattern``)."""
    return sorted({*folder.glob(pattern + ".csv"), *folder.glob(pattern + ".csv.gz")})


def read_header(path: Path) -> list[str]:
    """Column names of the CSV at ``path`` (first line, BOM and whitespace stripped).

    ``.csv.gz`` files are decompressed on the fly (pyarrow does the same for the body).
    """
    import gzip

    opener = gzip.open if str(path).lower().endswith(".gz") else open
    try:
        with opener(path, "rb") as f:
            first = f.readline()
    except (OSError, EOFError) as e:
        raise DataError(f"cannot read file: {e.strerror or e}", file=path) from e
    try:
        text = first.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise DataError("not a UTF-8 text file", file=path, row=1) from e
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
        """Map data rows to file lines (slow path, errors only)."""
        ncols = len(self.header)
        lines: list[int] = []
        bad: list[tuple[int, str]] = []
        with open(self.path, "rb") as f:
            for lineno, raw in enumerate(f, start=1):
                if lineno == 1:
                    continue
                s = raw.rstrip(b"\r\n")
                if not s:
                    continue
                if s.count(b",") + 1 != ncols and b'"' not in s:
                    bad.append((lineno, s.decode("utf-8", "replace")))
                else:
                    lines.append(lineno)
        self._lines = np.asarray(lines, dtype=np.int64)
        self._bad_lines = bad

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
                    vals[i] = float(s)
                except ValueError:
                    bad[i] = True
            py_ref = py

            def msg_bad(i: int) -> str:
                return f"not a number: {py_ref[i]!r}"

            problems.add(bad, column, msg_bad)
        vals = np.asarray(vals, dtype=np.float64)
        if not np.isfinite(vals).all():
            nonfinite = ~np.isfinite(vals)
            vals_ref = vals.copy()

            def msg_nf(i: int) -> str:
                return f"value must be finite, got {vals_ref[i]!r}"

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
            problems.add(bad, column, lambda i: f"value must be finite, got {vals_ref[i]!r}")
        if empty is None and bad is None:
            return vals, np.ones(n, dtype=bool)
        missing = empty if bad is None else bad if empty is None else empty | bad
        return np.where(missing, 0.0, vals), ~missing

    def integers(self, column: str, problems: Problems) -> tuple[np.ndarray, np.ndarray]:
        """Parse ``column`` as integers (written as ``7`` or ``7.0``); returns (values, ok)."""
        pa, pc, _ = _pa()
        arr = self.strings(column)
        if pa.types.is_integer(arr.type) and arr.null_count == 0:
            return arr.to_numpy().astype(np.int64, copy=False), np.ones(len(arr), dtype=bool)
        if pa.types.is_string(arr.type):
            # plain integers without empty cells cast directly; a failing cast is slow on a
            # long column, so probe its head first
            try:
                pc.cast(arr.slice(0, 64), pa.int64())
                vals = pc.cast(arr, pa.int64()).to_numpy(zero_copy_only=False)
                return np.asarray(vals, dtype=np.int64), np.ones(len(arr), dtype=bool)
            except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
                pass
        vals, ok = self.floats(column, problems)
        frac = ok & (np.abs(vals - np.round(vals)) > 1e-9)
        if frac.any():
            vals_ref = vals.copy()
            problems.add(frac, column, lambda i: f"not an integer: {vals_ref[i]!r}")
        ok = ok & ~frac
        return np.where(ok, np.round(vals), 0).astype(np.int64), ok

    def flags(self, column: str, problems: Problems) -> tuple[np.ndarray, np.ndarray]:
        """Parse a 0/1 column (also ``true``/``false``); returns (values, ok)."""
        py = self.strings_np(column)
        low = np.char.lower(np.char.strip(py.astype(str)))
        one = np.isin(low, ["1", "1.0", "true", "yes"])
        zero = np.isin(low, ["0", "0.0", "false", "no"])
        bad = ~(one | zero)
        if bad.any():
            problems.add(bad, column, lambda i: f"expected 0 or 1, got {py[i]!r}")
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


def read_string_table(
    path: str | Path,
    *,
    required: Sequence[str],
    lenient: bool = False,
    report=None,
    numeric: dict | None = None,
) -> StringTable:
    """Read ``path``, checking the header; columns are strings except ``numeric`` ones.

    Args:
        path: CSV file.
        required: columns that must be present (order free).
        numeric: column -> pyarrow type parsed by the reader when every cell of the file is
            valid (empty cells become nulls); if any cell is not, everything is read as strings
            so that :meth:`StringTable.floats` can name the bad cell.
        lenient: malformed rows (wrong number of cells) are skipped and reported instead of
            raising.
        report: optional LoadReport for skipped malformed rows.

    Raises:
        DataError: missing columns (line 1, naming the column and what was found instead),
            malformed rows in strict mode (naming the line), unreadable files.
    """
    pa, _, pacsv = _pa()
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
            f"missing column {missing[0]!r} (found: {', '.join(header)}){hint}",
            file=path,
            row=1,
            field=missing[0],
        )
    bad_rows: list[str] = []

    def on_invalid(row) -> str:
        bad_rows.append(row.text)
        return "skip"

    def read(types: dict):
        return pacsv.read_csv(
            path,
            read_options=pacsv.ReadOptions(column_names=header, skip_rows=1),
            parse_options=pacsv.ParseOptions(invalid_row_handler=on_invalid),
            convert_options=pacsv.ConvertOptions(
                column_types=types,
                null_values=[""],
                strings_can_be_null=False,
                quoted_strings_can_be_null=False,
            ),
        )

    table = None
    if numeric:
        # fast path: let the CSV reader parse the numeric columns; any bad cell makes it fail,
        # and the all-strings read below then finds and names it
        types = {c: pa.string() for c in header}
        types.update({c: t for c, t in numeric.items() if c in types})
        try:
            table = read(types)
        except pa.ArrowInvalid:
            table = None
            bad_rows.clear()
    if table is None:
        try:
            table = read({c: pa.string() for c in header})
        except pa.ArrowInvalid as e:
            raise DataError(f"CSV parse error: {e}", file=path) from e
    st = StringTable(path, header, table, bad_rows)
    if bad_rows:
        lines = st.bad_lines()
        if not lenient:
            line, text = lines[0] if lines else (None, bad_rows[0])
            raise DataError(
                f"expected {len(header)} cells, got {text.count(',') + 1}: {text[:80]!r}",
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
