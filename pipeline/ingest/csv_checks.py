"""Strict CSV reading for the recording formats: every problem names file, line and column.

polars parses fast but its errors say neither the line nor (always) the column, and it turns a
short last line into nulls without complaint. So the fast path reads with an explicit schema and
then checks the result (nulls, NaN/inf); only when something is wrong does a slower diagnosis
re-read the file to find the first bad line and column. Line numbers count the header as line
1, so data row `i` (0-based) is on line `i + 2`.

`CsvChunks` (and `iter_csv_strict` on top of it) does the same for a big file in chunks of whole
lines, so memory is bounded by a chunk rather than the file; it can hash the bytes it reads, so
the provenance hash costs no second read of the file, and it can read the last rows of a chunk
again at the start of the next one (a caller that needs whole groups of rows hands back the
group a chunk cut through, instead of joining frames).
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import polars as pl

from iclpipe.errors import IclpipeError

Kind = Literal["int", "float", "str"]
_TAIL_BYTES = 1 << 16
CHUNK_BYTES = 1 << 20
"""Bytes of CSV parsed at a time by `iter_csv_strict` (rounded up to a whole line)."""
_POLARS = {"int": pl.Int64, "float": pl.Float64, "str": pl.String}


@dataclass(frozen=True)
class Column:
    name: str
    kind: Kind
    nullable: bool = False
    """Only text columns may be empty (e.g. a `;` list with no entry)."""


def columns(spec: str, kinds: dict[str, Kind], default: Kind = "float") -> list[Column]:
    """Columns from a comma-separated header and the kinds that differ from `default`."""
    return [Column(n, kinds.get(n, default)) for n in spec.split(",")]


def line_of(row: int) -> int:
    """File line of 0-based data row `row` (line 1 is the header)."""
    return row + 2


def _fail(path: Path, what: str, fix: str) -> IclpipeError:
    return IclpipeError(f"{path}: {what}", fix)


def _read_header(path: Path) -> list[str]:
    with open(path, "rb") as f:
        head = f.read(_TAIL_BYTES)
    if not head.strip():
        raise _fail(
            path, "line 1: the file is empty (no header line)", "re-export or re-copy the file"
        )
    first = head.split(b"\n", 1)[0].rstrip(b"\r")
    if first.startswith(b"\xef\xbb\xbf"):
        first = first[3:]
    return first.decode("utf-8", errors="replace").split(",")


def check_header(path: Path, expected: Sequence[Column]) -> None:
    names = [c.name for c in expected]
    got = _read_header(path)
    if got == names:
        return
    missing = [n for n in names if n not in got]
    extra = [n for n in got if n not in names]
    if missing and extra and len(got) == len(names):
        i = next(k for k, (a, b) in enumerate(zip(got, names, strict=True)) if a != b)
        what = f"line 1, column {i + 1}: header says {got[i]!r} where {names[i]!r} is expected"
    elif missing:
        what = f"line 1: the header lacks column(s) {', '.join(missing)}"
        if extra:
            what += f" and has unexpected {', '.join(extra)}"
    elif extra:
        what = f"line 1: the header has unexpected column(s) {', '.join(extra)}"
    else:
        i = next(k for k, (a, b) in enumerate(zip(got, names, strict=False)) if a != b)
        what = f"line 1, column {i + 1}: columns are out of order ({got[i]!r} where {names[i]!r} is expected)"
    raise _fail(
        path,
        what,
        f"the file must have exactly these {len(names)} columns in this order: {','.join(names)}",
    )


def _last_line(path: Path) -> tuple[bytes, bool]:
    """The last non-empty line and whether the file ends with a newline."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        f.seek(max(0, size - _TAIL_BYTES))
        tail = f.read()
    ends_nl = tail.endswith(b"\n")
    lines = tail.rstrip(b"\r\n").split(b"\n")
    return lines[-1].rstrip(b"\r"), ends_nl


def _count_lines(path: Path) -> int:
    n = 0
    with open(path, "rb") as f:
        while chunk := f.read(1 << 20):
            n += chunk.count(b"\n")
    return n


def _check_last_line(path: Path, n_cols: int) -> None:
    last, ends_nl = _last_line(path)
    fields = last.count(b",") + 1
    if fields < n_cols:
        line = _count_lines(path) + (0 if ends_nl else 1)
        raise _fail(
            path,
            f"line {line}: the last line is truncated ({fields} of {n_cols} fields"
            f"{'' if ends_nl else ', no final newline'})",
            "the file was cut short (interrupted copy or download): copy it again",
        )


def _field_count_error(
    path: Path, n_cols: int, data: bytes | None = None, row0: int = 0
) -> IclpipeError | None:
    """The first line whose number of fields differs from the header's, in the file or in `data`.

    `data` is a chunk of whole lines whose first line is data row `row0`; unlike the whole file
    it is not allowed blank lines (the chunked reader cannot parse them either).
    """
    if data is None:
        with open(path, "rb") as f:
            for i, raw in enumerate(f, start=1):
                fields = raw.rstrip(b"\r\n").count(b",") + 1
                if fields != n_cols and raw.strip():
                    return _fail(
                        path,
                        f"line {i}: {fields} fields where the header has {n_cols}",
                        "every line needs one value per header column",
                    )
        return None
    lines = data.split(b"\n")
    if lines and not lines[-1]:
        lines.pop()
    for i, raw in enumerate(lines, start=line_of(row0)):
        if not raw.strip():
            return _fail(path, f"line {i}: the line is empty", "remove the empty line")
        fields = raw.rstrip(b"\r").count(b",") + 1
        if fields != n_cols:
            return _fail(
                path,
                f"line {i}: {fields} fields where the header has {n_cols}",
                "every line needs one value per header column",
            )
    return None


def _utf8_error(path: Path, data: bytes | None = None, row0: int = 0) -> IclpipeError | None:
    """The first byte that is not UTF-8 text, by line and column, in the file or in `data`.

    `data` is a chunk of whole lines whose first line is data row `row0`; a multi-byte
    character never spans two chunks, since chunks end at line ends.
    """
    if data is None:
        with open(path, "rb") as f:
            data = f.read()
        first_line = 1
    else:
        first_line = line_of(row0)
    try:
        data.decode("utf-8")
        return None
    except UnicodeDecodeError as e:
        pos = e.start
    start = data.rfind(b"\n", 0, pos) + 1
    line = first_line + data.count(b"\n", 0, pos)
    column = data.count(b",", start, pos) + 1
    return _fail(
        path,
        f"line {line}, column {column}: byte 0x{data[pos]:02x} is not UTF-8 text",
        "the file is damaged or in another encoding; copy it again, or save it as UTF-8",
    )


def _short_line(
    path: Path, cols: Sequence[Column], row: int, data: bytes | None, row0: int
) -> IclpipeError | None:
    """An error for data row `row` (of `data`, else of the file) when it has too few fields.

    polars reads the missing fields of a short line as empty cells; this names the line end.
    """
    line_no = line_of(row0 + row)
    raw: bytes | None = None
    if data is not None:
        lines = data.split(b"\n")
        raw = lines[row] if row < len(lines) else None
    else:
        with open(path, "rb") as f:
            for i, text in enumerate(f, start=1):
                if i == line_no:
                    raw = text
                    break
    if raw is None:
        return None
    fields = raw.rstrip(b"\r\n").count(b",") + 1
    if fields >= len(cols):
        return None
    return _fail(
        path,
        f"line {line_no}, column {fields + 1} ({cols[fields].name}): the line ends after "
        f"{fields} of {len(cols)} fields",
        "every line needs one value per header column; the file is damaged or was edited",
    )


def _diagnose(
    path: Path, cols: Sequence[Column], polars_error: str, data: bytes | None = None, row0: int = 0
) -> IclpipeError:
    """Re-read as text to find the first cell that does not parse; slow, only on failure.

    Reads the file, or only `data` (whole lines starting at data row `row0`) when given.
    """
    found_utf8 = _utf8_error(path, data, row0)
    if found_utf8 is not None:
        return found_utf8
    try:
        if data is None:
            raw = pl.read_csv(path, infer_schema=False, has_header=True, glob=False)
        else:
            raw = pl.read_csv(
                data, schema=dict.fromkeys((c.name for c in cols), pl.String), has_header=False
            )
    except pl.exceptions.PolarsError:
        found = _field_count_error(path, len(cols), data, row0)
        if found is not None:
            return found
        return _fail(path, f"cannot be read as CSV ({polars_error})", "check the file's format")
    best: tuple[int, int, str, str] | None = None
    for k, c in enumerate(cols):
        if c.kind == "str":
            continue
        text = raw[c.name]
        parsed = text.str.strip_chars().cast(_POLARS[c.kind], strict=False)
        bad = (parsed.is_null() & text.is_not_null()).arg_true()
        if bad.len() and (best is None or int(bad[0]) < best[0]):
            row = int(bad[0])
            best = (row, k, c.name, str(text[row]))
    if best is None:
        found = _field_count_error(path, len(cols), data, row0)
        if found is not None:
            return found
        return _fail(path, f"cannot be read as CSV ({polars_error})", "check the file's format")
    row, k, name, value = best
    kind = "an integer" if cols[k].kind == "int" else "a number"
    return _fail(
        path,
        f"line {line_of(row0 + row)}, column {k + 1} ({name}): {value!r} is not {kind}",
        f"fix or remove that line; column {name} holds {kind.split(' ', 1)[1]}s",
    )


def _require_file(path: str | Path) -> Path:
    path = Path(path)
    if not path.is_file():
        raise IclpipeError(
            f"{path}: file not found",
            "every recording needs its tracks, tracksMeta and recordingMeta files; copy the missing one",
        )
    return path


def _value_error(
    df: pl.DataFrame, cols: Sequence[Column], path: Path, row0: int = 0, data: bytes | None = None
) -> IclpipeError | None:
    """The first empty cell or short line (by line), else the first non-finite float (by
    column), if any.

    Null counts are kept with the columns, and a float column is finite when its sum is (NaN
    and inf propagate through a sum; the sum is one pass over the parsed chunks, where numpy
    would first copy them into one array), so a good frame costs little; only a failing column
    is searched for its first bad row.
    """
    nulls = {c.name: df[c.name].null_count() for c in cols}
    first: tuple[int, int, str] | None = None
    for k, c in enumerate(cols):
        if nulls[c.name] and not c.nullable:
            row = int(df[c.name].is_null().arg_true()[0])
            if first is None or row < first[0]:
                first = (row, k, c.name)
    if first is not None:
        row, k, name = first
        short = _short_line(path, cols, row, data, row0)
        if short is not None:
            return short
        return _fail(
            path,
            f"line {line_of(row0 + row)}, column {k + 1} ({name}): the cell is empty",
            "every cell needs a value; the official files use 0, -1 or -1000 for 'none'",
        )
    for k, c in enumerate(cols):
        if c.kind != "float":
            continue
        col = df[c.name]
        total = col.sum()
        # A finite sum proves every value finite; a sum that overflowed is checked value by value.
        if math.isfinite(total) or bool(col.is_finite().fill_null(True).all()):
            continue
        row = int((~col.is_finite()).fill_null(False).arg_true()[0])
        return _fail(
            path,
            f"line {line_of(row0 + row)}, column {k + 1} ({c.name}): {col[row]} is not finite",
            "NaN and infinite values are not valid here; fix the cell",
        )
    return None


def read_csv_strict(path: str | Path, cols: Sequence[Column]) -> pl.DataFrame:
    """Read `path` with exactly `cols`; raise IclpipeError naming line and column on bad input."""
    path = _require_file(path)
    check_header(path, cols)
    _check_last_line(path, len(cols))
    schema = {c.name: _POLARS[c.kind] for c in cols}
    try:
        df = pl.read_csv(path, schema=schema, has_header=True, glob=False)
    except pl.exceptions.PolarsError as e:
        raise _diagnose(path, cols, str(e).split("\n", 1)[0]) from None
    err = _value_error(df, cols, path)
    if err is not None:
        raise err
    return df


class CsvChunks:
    """`read_csv_strict` in chunks of whole lines, read in file order by `next_chunk`.

    Every check of `read_csv_strict` holds, with the same line and column in its message; a bad
    cell is found when its chunk is read, so chunks before it have been handed out already (a
    caller that must not act on part of a bad file collects the chunks first). `hasher`
    (e.g. hashlib.sha256()) is fed every byte of the file once, in order, header included.

    A chunk is one read of exactly its lines (`os.pread` from the line end found past
    chunk_bytes): no joining of a carried tail and no readline, so each chunk costs one
    buffer, not three. Fresh buffers of this size are page-faulted in by the kernel on every
    chunk, which costs more CPU time than copying into them.
    """

    _PROBE = 1 << 16
    """Bytes read at a time when looking for a line end."""

    def __init__(
        self,
        path: str | Path,
        cols: Sequence[Column],
        *,
        chunk_bytes: int = CHUNK_BYTES,
        hasher: Any = None,
    ) -> None:
        self.path = _require_file(path)
        check_header(self.path, cols)
        _check_last_line(self.path, len(cols))
        self.cols = list(cols)
        self.chunk_bytes = max(1, chunk_bytes)
        self.hasher = hasher
        self._schema = {c.name: _POLARS[c.kind] for c in cols}
        self._fd: int | None = os.open(self.path, os.O_RDONLY)
        self._size = os.fstat(self._fd).st_size
        header_end = self._line_end(0)
        if hasher is not None:
            hasher.update(os.pread(self._fd, header_end, 0))
        self._hashed = header_end
        """File offset up to which the hasher has been fed."""
        self._start = header_end
        """File offset of the next chunk's first line."""
        self._end = header_end
        """File offset just past the chunk last returned (past its last line end)."""
        self._data = b""
        self._rows = 0
        self.row0 = 0
        """Data row (0-based) of the first row of the chunk last returned."""
        self.at_end = header_end >= self._size
        """Whether the chunk last returned reaches the end of the file."""

    def hand_back(self, rows: int) -> None:
        """Read the last `rows` rows of the chunk last returned again, at the start of the next one.

        Re-read rows are parsed again with the next chunk rather than joined to it as frames: a
        caller keeping back an incomplete group of rows costs a re-parse of those few lines, not
        a copy of every column of the chunk. The chunk's bytes are let go here.
        """
        if not 0 <= rows <= self._rows:
            raise ValueError(f"hand_back({rows}) of a chunk of {self._rows} rows")
        self._start = self._end - self._tail_bytes(rows)
        self._data = b""
        self.row0 += self._rows - rows
        self._rows = 0

    def next_chunk(self) -> pl.DataFrame | None:
        """The next chunk (after any rows handed back), or None at the end of the file."""
        if self._rows:
            self.hand_back(0)
        if self._fd is None or self._start >= self._size:
            self.close()
            return None
        # chunk_bytes more than the last chunk, up to the end of the line there (handed-back
        # rows come on top, so a track longer than a chunk still grows it by chunk_bytes).
        end = self._line_end(self._end + self.chunk_bytes - 1)
        data = os.pread(self._fd, end - self._start, self._start)
        if len(data) != end - self._start:
            raise _fail(
                self.path,
                "the file changed while it was read",
                "read it again when nothing writes to it",
            )
        if self.hasher is not None and end > self._hashed:
            # A view of the new bytes: a hasher that works in the background keeps the chunk
            # alive (it is alive for the parse anyway) rather than a copy of it.
            self.hasher.update(memoryview(data)[self._hashed - self._start :])
            self._hashed = end
        self._end = end
        self.at_end = end >= self._size
        try:
            df = pl.read_csv(data, schema=self._schema, has_header=False)
        except pl.exceptions.PolarsError as e:
            raise _diagnose(
                self.path, self.cols, str(e).split("\n", 1)[0], data, self.row0
            ) from None
        err = _value_error(df, self.cols, self.path, self.row0, data)
        if err is not None:
            raise err
        # Rows map to lines one to one (messages, re-reading) unless a quoted field holds a line
        # break; only then are the lines counted (a search for '"' is cheaper).
        if b'"' in data:
            lines = data.count(b"\n") + (0 if data.endswith(b"\n") else 1)
            if df.height != lines:
                found = _field_count_error(self.path, len(self.cols), data, self.row0)
                if found is not None:
                    raise found
                raise _fail(
                    self.path,
                    f"lines {line_of(self.row0)}-{line_of(self.row0) + lines - 1} hold {df.height} rows "
                    f"in {lines} lines (a quoted field with a line break?)",
                    "every line of the file must be one row; remove the quotes and line breaks inside cells",
                )
        self._data, self._rows = data, df.height
        return df

    def _line_end(self, pos: int) -> int:
        """File offset just past the first line end at or after `pos` (the file size if none)."""
        assert self._fd is not None
        while pos < self._size:
            probe = os.pread(self._fd, self._PROBE, pos)
            i = probe.find(b"\n")
            if i >= 0:
                return pos + i + 1
            if not probe:
                break
            pos += len(probe)
        return self._size

    def _tail_bytes(self, rows: int) -> int:
        """Length in bytes of the last `rows` lines of the chunk last returned."""
        if rows == 0:
            return 0
        data = self._data
        if rows == self._rows:
            return len(data)
        # Lines end with \n (the file's last one may not); step back over `rows` line ends.
        pos = len(data) - 1 if data.endswith(b"\n") else len(data)
        for _ in range(rows):
            pos = data.rfind(b"\n", 0, pos)
        return len(data) - (pos + 1)

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def iter_csv_strict(
    path: str | Path, cols: Sequence[Column], *, chunk_bytes: int = CHUNK_BYTES, hasher: Any = None
) -> Iterator[tuple[int, pl.DataFrame]]:
    """`CsvChunks` as an iterator of (first data row, frame) in file order."""
    chunks = CsvChunks(path, cols, chunk_bytes=chunk_bytes, hasher=hasher)
    try:
        while (df := chunks.next_chunk()) is not None:
            yield chunks.row0, df
    finally:
        chunks.close()


def float_lists(df: pl.DataFrame, name: str, path: Path, column_no: int) -> pl.Series:
    """Parse a `;`-joined text column into List[Float64]; the first bad token names its line."""
    text = df[name].str.strip_chars()
    parts = text.str.split(";")
    parsed = parts.list.eval(pl.element().str.strip_chars().cast(pl.Float64, strict=False))
    bad_tokens = parsed.list.eval(pl.element().is_null()).list.any()
    bad = (bad_tokens.fill_null(False) & text.is_not_null() & (text != "")).arg_true()
    if bad.len():
        row = int(bad[0])
        raise _fail(
            path,
            f"line {line_of(row)}, column {column_no} ({name}): {df[name][row]!r} is not a ';'-joined "
            "list of numbers",
            "fix the cell; list entries are numbers joined by ';' without spaces",
        )
    finite = parsed.list.eval(pl.element().is_finite()).list.all()
    badf = (~finite.fill_null(True)).arg_true()
    if badf.len():
        row = int(badf[0])
        raise _fail(
            path,
            f"line {line_of(row)}, column {column_no} ({name}): {df[name][row]!r} holds NaN or inf",
            "fix the cell",
        )
    return parsed.alias(name)


def first_slot(lists: pl.Series) -> pl.Series:
    """Slot 0 of each list (what most code uses), null for empty cells."""
    return lists.list.first()


def error_at(path: Path, row: int, column_no: int, name: str, what: str, fix: str) -> IclpipeError:
    """An error about one data cell."""
    return _fail(path, f"line {line_of(row)}, column {column_no} ({name}): {what}", fix)
