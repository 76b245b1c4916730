"""Checksums in info.json, the fast check on opening, and a corpus of damaged stores.

Every damaged store must be rejected by `store validate` (naming the file), refused by
`select-features`, `learn` and `export mcap` with a two-part message and exit code 1, and left
byte for byte as it was.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from store_data import ALL_DTYPE_FEATURES, PROVENANCE

from iclpipe.cli.app import run
from iclpipe.errors import IclpipeError
from iclpipe.provenance import sha256_file, sha256_tree
from iclpipe.store import Feature, Store, read_info, validate_report, validate_store, write_store
from iclpipe.store.schema import provenance_digest

PART = "steps/part-00000.parquet"
GRID_FEATURES = [
    Feature("row", "state", "int64", "cell", "grid row"),
    Feature("col", "state", "int64", "cell", "grid column"),
    Feature("action", "action", "int64", "index", "move index"),
    Feature("speed", "state", "float64", "m/s", "a float feature"),
]


def _grid_steps(seed: int, episodes: int = 12, length: int = 15) -> pl.DataFrame:
    rng = np.random.default_rng(seed)
    n = episodes * length
    return pl.DataFrame(
        {
            "episode": np.repeat(np.arange(episodes, dtype=np.int64), length),
            "step": np.tile(np.arange(length, dtype=np.int64), episodes),
            "t": np.tile(np.arange(length, dtype=np.float64), episodes),
            "row": rng.integers(0, 7, n),
            "col": rng.integers(0, 7, n),
            "action": rng.integers(0, 8, n),
            "speed": rng.normal(10.0, 2.0, n),
            "terminated": np.tile(np.arange(length) == length - 1, episodes),
            "truncated": np.zeros(n, dtype=bool),
        }
    )


def _write(path: Path, seed: int) -> Path:
    write_store(
        path,
        _grid_steps(seed),
        features=GRID_FEATURES,
        provenance={"source_kind": "test", "inputs": [], "parameters": {"seed": seed}},
    )
    return path


@pytest.fixture(scope="module")
def pristine(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _write(tmp_path_factory.mktemp("pristine") / "store", 0)


@pytest.fixture(scope="module")
def nominal(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _write(tmp_path_factory.mktemp("nominal") / "store", 1)


def _page_byte(path: Path, column: str, dictionary: bool) -> int:
    """The last byte of `column`'s last data page or (`dictionary`) of its dictionary page:
    page data, which the page's CRC covers, not a page header."""
    meta = pq.read_metadata(path).row_group(0)
    for i in range(meta.num_columns):
        chunk = meta.column(i)
        if chunk.path_in_schema == column:
            if dictionary:
                assert chunk.dictionary_page_offset is not None
                return int(chunk.data_page_offset - 1)
            start = chunk.dictionary_page_offset or chunk.data_page_offset
            return int(start + chunk.total_compressed_size - 1)
    raise AssertionError(column)


def _flip(path: Path, offset: int, bit: int = 3) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 1 << bit
    path.write_bytes(bytes(data))


def _flip_column(
    column: str, rel: str = PART, *, dictionary: bool = False
) -> Callable[[Path], None]:
    def damage(store: Path) -> None:
        _flip(store / rel, _page_byte(store / rel, column, dictionary))

    return damage


def _truncate(store: Path) -> None:
    data = (store / PART).read_bytes()
    (store / PART).write_bytes(data[: len(data) // 2])


def _footer(store: Path) -> None:
    # The 4 bytes before the closing magic give the footer's length; damage the footer itself.
    data = bytearray((store / PART).read_bytes())
    length = int.from_bytes(data[-8:-4], "little")
    for k in range(8, 40, 4):
        data[-8 - length + k] ^= 0xFF
    (store / PART).write_bytes(bytes(data))


def _missing(store: Path) -> None:
    (store / PART).unlink()


def _provenance(store: Path) -> None:
    obj = json.loads((store / "info.json").read_text())
    obj["provenance"]["parameters"]["seed"] = 7
    (store / "info.json").write_text(json.dumps(obj, indent=2))


def _extra_part(store: Path) -> None:
    shutil.copy(store / PART, store / "steps/part-00001.parquet")


def _episodes_disagree(store: Path) -> None:
    eps = pl.read_parquet(store / "episodes.parquet")
    eps = eps.with_columns(
        length=pl.when(pl.col("episode") == 3).then(pl.col("length") + 1).otherwise("length")
    )
    eps.write_parquet(store / "episodes.parquet")


# (damage, the file the failure must name)
CORPUS: dict[str, tuple[Callable[[Path], None], str]] = {
    "bit-flip-data-page": (_flip_column("row"), PART),
    "bit-flip-dictionary-page": (_flip_column("col", dictionary=True), PART),
    "bit-flip-column-not-learnt": (_flip_column("speed"), PART),
    "bit-flip-episodes": (_flip_column("return", "episodes.parquet"), "episodes.parquet"),
    "truncated-part": (_truncate, PART),
    "footer-damaged": (_footer, PART),
    "missing-part": (_missing, PART),
    "edited-provenance": (_provenance, "info.json"),
    "extra-part": (_extra_part, "steps/part-00001.parquet"),
    "episodes-disagree": (_episodes_disagree, "episodes.parquet"),
}


@pytest.fixture(params=sorted(CORPUS))
def damaged(request: pytest.FixtureRequest, pristine: Path, tmp_path: Path) -> tuple[Path, str]:
    damage, named = CORPUS[request.param]
    store = tmp_path / "damaged"
    shutil.copytree(pristine, store)
    damage(store)
    return store, named


def _two_part(err: str) -> None:
    assert "error:" in err and "what to do:" in err, err
    assert "Traceback" not in err, err


def test_info_records_sizes_and_hashes(tmp_path: Path, small_steps: pl.DataFrame) -> None:
    out = tmp_path / "s"
    write_store(
        out,
        small_steps.partition_by("episode", maintain_order=True),
        features=ALL_DTYPE_FEATURES,
        provenance=PROVENANCE,
        target_part_bytes=4096,
    )
    obj = json.loads((out / "info.json").read_text())
    assert len(obj["parts"]) > 1
    assert set(obj["files"]) == {"episodes.parquet", *obj["parts"]}
    for rel, rec in obj["files"].items():
        assert rec == {"size": (out / rel).stat().st_size, "sha256": sha256_file(out / rel)}
    assert obj["provenance_sha256"] == provenance_digest(obj["provenance"])
    info = read_info(out)
    assert info.files is not None and info.files["episodes.parquet"].size > 0
    assert validate_report(out, deep=True).warnings == []
    assert validate_store(out, deep=True) == []


def test_provenance_digest_ignores_layout() -> None:
    a = {"source_kind": "x", "parameters": {"b": 1, "a": [1.5, "é"]}}
    b = json.loads(json.dumps(a, indent=4, sort_keys=False))
    assert provenance_digest(a) == provenance_digest(dict(reversed(list(b.items()))))
    assert provenance_digest(a) != provenance_digest({**a, "parameters": {"b": 2, "a": [1.5, "é"]}})
    # A file name that is not UTF-8 reaches Python as a lone surrogate: it must hash too.
    assert len(provenance_digest({"inputs": [{"path": "rec\udcff.csv"}]})) == 64


def test_store_without_checksums_opens_with_a_warning(
    pristine: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    store = tmp_path / "old"
    shutil.copytree(pristine, store)
    _without_checksums(store)
    assert Store(store).steps().height == 12 * 15
    report = validate_report(store, deep=True)
    assert report.valid and [w.rule for w in report.warnings] == ["checksums-recorded"]
    assert report.skipped == {"files-size", "files-sha256", "provenance-hash"}
    assert run(["store", "validate", str(store), "--deep"]) == 0
    err = capsys.readouterr().err
    assert "no checksums recorded" in err and "warn" in err


def test_bad_checksum_entry_is_a_schema_failure(pristine: Path, tmp_path: Path) -> None:
    store = tmp_path / "s"
    shutil.copytree(pristine, store)
    obj = json.loads((store / "info.json").read_text())
    obj["files"][PART]["sha256"] = "not-a-hash"
    (store / "info.json").write_text(json.dumps(obj))
    assert {f.rule for f in validate_store(store)} == {"info-schema"}


def test_flip_in_a_column_not_read(pristine: Path, tmp_path: Path) -> None:
    """Reads hash the whole part file, so a changed byte in a column they do not decode is
    refused too; validate finds it by the page checksums, --deep by the sha256."""
    store = tmp_path / "s"
    shutil.copytree(pristine, store)
    _flip_column("speed")(store)
    assert {f.rule for f in validate_store(store)} == {"parquet-readable"}
    assert {f.rule for f in validate_store(store, deep=True)} == {
        "parquet-readable",
        "files-sha256",
    }
    with pytest.raises(IclpipeError) as e:
        Store(store).steps(columns=["row"])
    assert PART in e.value.what and "sha256" in e.value.what
    assert "store validate --deep" in e.value.fix


@pytest.mark.parametrize(
    "how", ["steps", "episodes_filter", "iter_episodes", "head", "scan_steps", "scan_filter"]
)
def test_reads_name_the_damaged_file(pristine: Path, tmp_path: Path, how: str) -> None:
    store = tmp_path / "s"
    shutil.copytree(pristine, store)
    _flip_column("row")(store)
    s = Store(store)
    with pytest.raises(IclpipeError) as e:
        if how == "steps":
            s.steps(columns=["row"])
        elif how == "episodes_filter":
            s.steps(episodes=[1, 2], columns=["episode", "row"])
        elif how == "iter_episodes":
            list(s.iter_episodes(["row"]))
        elif how == "scan_steps":
            s.scan_steps().collect()
        elif how == "scan_filter":
            s.scan_steps([1], ["row"]).collect()
        else:
            s.head(5)
    assert PART in e.value.what
    assert ("CRC" if how == "head" else "sha256") in e.value.what


def _without_checksums(store: Path) -> None:
    obj = json.loads((store / "info.json").read_text())
    del obj["files"], obj["provenance_sha256"]
    (store / "info.json").write_text(json.dumps(obj, indent=2))


def test_store_without_checksums_is_read_by_pyarrow(pristine: Path, tmp_path: Path) -> None:
    """Without recorded hashes the reader cannot vouch for the bytes: pyarrow reads them, with
    page checksums and strings verified, and a damaged page is still a two-part error."""
    store = tmp_path / "old"
    shutil.copytree(pristine, store)
    _without_checksums(store)
    s = Store(store)
    assert s.steps().equals(Store(pristine).steps())
    assert s.steps([3], ["row", "episode"]).equals(Store(pristine).steps([3], ["row", "episode"]))
    assert s.episodes().equals(Store(pristine).episodes())
    table = pq.read_table(store / "episodes.parquet")
    source = table.column("source").cast(pa.large_binary()).to_pylist()
    source[2] = b"\xff\xfe not UTF-8"
    column = pa.array(source, pa.large_binary()).view(pa.large_string())
    index = table.schema.get_field_index("source")
    pq.write_table(
        table.set_column(index, table.schema.field(index), column), store / "episodes.parquet"
    )
    with pytest.raises(IclpipeError) as e:
        Store(store).episodes()
    assert "episodes.parquet" in e.value.what and "UTF8" in e.value.what
    _flip_column("row")(store)
    with pytest.raises(IclpipeError) as e:
        Store(store).steps()
    assert PART in e.value.what and "CRC" in e.value.what
    with pytest.raises(IclpipeError) as e:
        Store(store).scan_steps([1], ["row"]).collect()
    assert PART in e.value.what and "CRC" in e.value.what


def test_damaged_episodes_file_fails_the_lazy_scan(pristine: Path, tmp_path: Path) -> None:
    """scan_episodes hashes episodes.parquet (the fast check on opening hashes it too: a file
    replaced after opening is still refused, not decoded)."""
    store = tmp_path / "s"
    shutil.copytree(pristine, store)
    s = Store(store)
    data = bytearray((store / "episodes.parquet").read_bytes())
    data[len(data) // 3] ^= 0x10
    (store / "episodes.parquet").write_bytes(bytes(data))
    with pytest.raises(IclpipeError) as e:
        s.scan_episodes().collect()
    assert "episodes.parquet" in e.value.what and "sha256" in e.value.what


def test_reader_matches_the_lazy_scan(pristine: Path) -> None:
    s = Store(pristine)
    assert s.steps().equals(s.scan_steps().collect())
    assert s.steps([2, 5], ["speed", "episode"]).equals(
        s.scan_steps([2, 5], ["speed", "episode"]).collect()
    )
    assert s.episodes().equals(s.scan_episodes().collect())
    assert s.head(20).equals(s.scan_steps().head(20).collect())
    assert s.head(3, episodes=True).equals(s.scan_episodes().head(3).collect())


def test_corpus_validate_names_the_file(
    damaged: tuple[Path, str], capsys: pytest.CaptureFixture[str]
) -> None:
    store, named = damaged
    before = sha256_tree(store)
    assert run(["store", "validate", str(store)]) == 1
    err = capsys.readouterr().err
    assert named in err and "invalid:" in err
    assert run(["store", "validate", str(store), "--deep", "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["valid"] is False and named in {f["file"] for f in out["failures"]}
    assert sha256_tree(store) == before


def test_corpus_commands_refuse(
    damaged: tuple[Path, str], nominal: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    store, named = damaged
    before = sha256_tree(store)
    assert run(["select-features", "--expert", str(store), "--nominal", str(nominal)]) == 1
    err = capsys.readouterr().err
    _two_part(err)
    assert named in err and "iclpipe store validate --deep" in err
    code = run(
        ["learn", "--method", "icl", "--env", "GridworldA", "--expert", str(store),
         "--out", str(tmp_path / "run"), "--iterations", "1", "--rl-epochs", "1"]
    )  # fmt: skip
    err = capsys.readouterr().err
    assert code == 1, err
    _two_part(err)
    assert named in err and not (tmp_path / "run").exists()
    assert run(["export", "mcap", str(store), "--out", str(tmp_path / "x.mcap")]) == 1
    err = capsys.readouterr().err
    _two_part(err)
    assert named in err and not (tmp_path / "x.mcap").exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
    assert sha256_tree(store) == before


def test_console_script_exits_1_on_damage(pristine: Path, nominal: Path, tmp_path: Path) -> None:
    """In a real process: a damaged footer is an error, not an abort (exit 134)."""
    store = tmp_path / "s"
    shutil.copytree(pristine, store)
    _footer(store)
    exe = Path(sys.executable).with_name("iclpipe")
    for args in (
        ["export", "mcap", str(store), "--out", str(tmp_path / "x.mcap")],
        ["select-features", "--expert", str(store), "--nominal", str(nominal)],
    ):
        proc = subprocess.run([str(exe), *args], capture_output=True, text=True)
        assert proc.returncode == 1, proc.stderr
        assert "Traceback" not in proc.stderr and PART in proc.stderr


def test_export_of_nan_time_in_a_store_without_checksums(
    pristine: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A store from before checksums has no page CRCs: damaged values decode, and the export
    must still end in an error rather than in the MCAP writer."""
    store = tmp_path / "old"
    shutil.copytree(pristine, store)
    table = pq.read_table(store / PART)
    df = pl.from_arrow(table)
    assert isinstance(df, pl.DataFrame)
    df = df.with_columns(t=pl.when(pl.col("step") == 2).then(float("nan")).otherwise("t"))
    pq.write_table(df.to_arrow().cast(table.schema), store / PART)
    _without_checksums(store)
    assert run(["export", "mcap", str(store), "--out", str(tmp_path / "x.mcap")]) == 1
    err = capsys.readouterr().err
    _two_part(err)
    assert "t holds NaN" in err and not (tmp_path / "x.mcap").exists()
