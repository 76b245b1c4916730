from __future__ import annotations

import hashlib
from pathlib import Path

import polars as pl
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from iclpipe.errors import IclpipeError
from iclpipe.ingest.csv_checks import CsvChunks, columns, iter_csv_strict, read_csv_strict
from iclpipe.provenance import sha256_file

COLS = columns("id,x,y", {"id": "int"})


def _write(path: Path, rows: list[tuple[int, float, float]], eol: str, final_eol: bool) -> Path:
    lines = ["id,x,y", *(f"{i},{x:.2f},{y:.3e}" for i, x, y in rows)]
    path.write_bytes((eol.join(lines) + (eol if final_eol else "")).encode())
    return path


rows_st = st.lists(
    st.tuples(st.integers(0, 10**6), st.floats(-1e4, 1e4), st.floats(-1e4, 1e4)),
    min_size=1,
    max_size=300,
)


@settings(max_examples=40, deadline=None)
@given(
    rows=rows_st,
    chunk=st.integers(1, 400),
    eol=st.sampled_from(["\n", "\r\n"]),
    final_eol=st.booleans(),
)
def test_chunks_are_the_whole_file_in_order(
    tmp_path_factory: pytest.TempPathFactory,
    rows: list[tuple[int, float, float]],
    chunk: int,
    eol: str,
    final_eol: bool,
) -> None:
    path = _write(tmp_path_factory.mktemp("csv") / "a.csv", rows, eol, final_eol)
    h = hashlib.sha256()
    parts = list(iter_csv_strict(path, COLS, chunk_bytes=chunk, hasher=h))
    assert [r0 for r0, _ in parts] == [
        sum(df.height for _, df in parts[:k]) for k in range(len(parts))
    ]
    assert pl.concat([df for _, df in parts]).equals(read_csv_strict(path, COLS))
    assert h.hexdigest() == sha256_file(path)


@settings(max_examples=25, deadline=None)
@given(n=st.integers(5, 200), data=st.data(), chunk=st.integers(8, 300))
def test_a_bad_cell_in_any_chunk_names_its_line_and_column(
    tmp_path_factory: pytest.TempPathFactory, n: int, data: st.DataObject, chunk: int
) -> None:
    bad_row = data.draw(st.integers(0, n - 2))  # not the last line: that one is checked up front
    kind = data.draw(st.sampled_from(["text", "empty", "extra_field", "nan", "blank_line"]))
    lines = ["id,x,y", *(f"{i},{i / 7:.2f},1.5" for i in range(n))]
    cells = lines[bad_row + 1].split(",")
    if kind == "text":
        cells[1] = "abc"
    elif kind == "empty":
        cells[2] = ""
    elif kind == "extra_field":
        cells.append("9")
    elif kind == "nan":
        cells[2] = "nan"
    lines[bad_row + 1] = "" if kind == "blank_line" else ",".join(cells)
    path = tmp_path_factory.mktemp("csv") / "b.csv"
    path.write_text("\n".join(lines) + "\n")
    for reader in (
        lambda: list(iter_csv_strict(path, COLS, chunk_bytes=chunk)),
        lambda: read_csv_strict(path, COLS),
    ):
        with pytest.raises(IclpipeError) as e:
            reader()
        assert f"line {bad_row + 2}" in e.value.what, (kind, e.value.what)
        assert str(path) in e.value.what
        if kind in ("text", "empty", "nan"):
            assert f"column {2 if kind == 'text' else 3}" in e.value.what, e.value.what


@settings(max_examples=40, deadline=None)
@given(
    rows=rows_st,
    chunk=st.integers(1, 400),
    eol=st.sampled_from(["\n", "\r\n"]),
    final_eol=st.booleans(),
    data=st.data(),
)
def test_rows_handed_back_are_read_again_first(
    tmp_path_factory: pytest.TempPathFactory,
    rows: list[tuple[int, float, float]],
    chunk: int,
    eol: str,
    final_eol: bool,
    data: st.DataObject,
) -> None:
    # A caller keeping back the last rows of each chunk gets them again at the start of the next
    # one, with the right first row; what it keeps is the file, in order, each row once.
    path = _write(tmp_path_factory.mktemp("csv") / "a.csv", rows, eol, final_eol)
    h = hashlib.sha256()
    chunks = CsvChunks(path, COLS, chunk_bytes=chunk, hasher=h)
    kept: list[pl.DataFrame] = []
    expected_row0 = 0
    while (df := chunks.next_chunk()) is not None:
        assert chunks.row0 == expected_row0
        back = 0 if chunks.at_end else data.draw(st.integers(0, df.height))
        kept.append(df.head(df.height - back))
        expected_row0 += df.height - back
        chunks.hand_back(back)
    whole = read_csv_strict(path, COLS)
    assert pl.concat(kept).equals(whole)
    assert expected_row0 == whole.height
    assert h.hexdigest() == sha256_file(path)


def test_handing_back_more_rows_than_the_chunk_is_an_error(tmp_path: Path) -> None:
    path = _write(tmp_path / "a.csv", [(1, 1.0, 2.0), (2, 3.0, 4.0)], "\n", True)
    chunks = CsvChunks(path, COLS, chunk_bytes=1)
    df = chunks.next_chunk()
    assert df is not None and df.height == 1
    with pytest.raises(ValueError, match="hand_back"):
        chunks.hand_back(2)
    chunks.close()


def test_a_line_break_inside_quotes_is_reported(tmp_path: Path) -> None:
    # polars would read the quoted line break as one row of two lines; row numbers would drift.
    path = tmp_path / "q.csv"
    path.write_text('id,x,y\n1,2.0,3.0\n2,"4.0\n",5.0\n3,6.0,7.0\n')
    with pytest.raises(IclpipeError) as e:
        list(iter_csv_strict(path, COLS))
    assert str(path) in e.value.what and "line 3" in e.value.what


def test_huge_finite_values_are_read(tmp_path: Path) -> None:
    # Their sum overflows (the cheap finiteness test fails), the value-by-value test passes.
    path = _write(tmp_path / "h.csv", [(1, 1.5e308, 1.0), (2, 1.5e308, -1.7e308)], "\n", True)
    df = pl.concat([d for _, d in iter_csv_strict(path, COLS)])
    assert df["x"].to_list() == [1.5e308, 1.5e308] and df.equals(read_csv_strict(path, COLS))
