"""--force replaces only what iclpipe made, never an input; failed writes leave no debris.

Each refusal is checked on the whole folder tree: every file's sha256 (inputs included) and the
set of entries are the same before and after, so nothing was changed, deleted or left behind.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from store_data import ALL_DTYPE_FEATURES, random_steps

from iclpipe.cli.app import run
from iclpipe.demos.synthetic_highd import HighDSynthParams, synth_highd
from iclpipe.errors import IclpipeError
from iclpipe.ingest.highd import HighDIngestParams, ingest_highd
from iclpipe.store import Store, write_store
from iclpipe.store.atomic import (
    OUTPUT_MARKER,
    atomic_dir,
    check_target,
    output_kinds,
    remove_stale,
    write_text_atomic,
)

PROVENANCE = {"source_kind": "test", "inputs": [], "parameters": {}}


def tree(root: Path) -> dict[str, str]:
    """Relative path -> sha256 of every file, link and folder under `root` (folders: "dir")."""
    out: dict[str, str] = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            rel = p.relative_to(root).as_posix()
            if p.is_symlink():
                out[rel] = "link:" + os.readlink(p)
            elif p.is_dir():
                out[rel] = "dir"
            else:
                out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def _dead_pid() -> int:
    proc = subprocess.Popen(["true"])
    proc.wait()
    return proc.pid


def _store(path: Path, seed: int = 1) -> Path:
    steps = random_steps(np.random.default_rng(seed), np.full(3, 4))
    write_store(path, steps, features=ALL_DTYPE_FEATURES, provenance=PROVENANCE)
    return path


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two small synthetic highD recordings (read-only: copy before changing anything)."""
    out = tmp_path_factory.mktemp("highd") / "DATA"
    synth_highd(HighDSynthParams(recordings=2, vehicles=12, seed=4), out)
    return out


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


# --- the cases of the issue, through the CLI ------------------------------------------------


def _refused(
    args: list[str], root: Path, capsys: pytest.CaptureFixture[str], *fragments: str
) -> str:
    before = tree(root)
    code = run(args)
    err = capsys.readouterr().err
    assert code == 1, err
    assert "Traceback" not in err and "what to do" in err
    flat = " ".join(err.split())
    for f in fragments:
        assert f in flat, (f, flat)
    assert tree(root) == before, "a refused command changed, removed or left files"
    return flat


def test_ingest_onto_its_own_input_folder(data: Path, tmp_path: Path, capsys) -> None:
    d = _copy(data, tmp_path / "DATA")
    _refused(
        ["ingest", "highd", str(d), "--out", str(d), "--force"],
        tmp_path,
        capsys,
        f"the output {d} is the input",
        "outside every input",
    )


def test_ingest_onto_the_parent_of_its_input(data: Path, tmp_path: Path, capsys) -> None:
    parent = tmp_path / "project"
    d = _copy(data, parent / "DATA")
    (parent / "notes.txt").write_text("field notes\n")
    _refused(
        ["ingest", "highd", str(d), "--out", str(parent), "--force"],
        tmp_path,
        capsys,
        f"the output {parent} contains the input",
    )


def test_ingest_into_its_input_folder(data: Path, tmp_path: Path, capsys) -> None:
    d = _copy(data, tmp_path / "DATA")
    _refused(
        ["ingest", "highd", str(d), "--out", str(d / "store")],
        tmp_path,
        capsys,
        "lies inside the input",
    )


def test_force_onto_unrelated_files(data: Path, tmp_path: Path, capsys) -> None:
    thesis = tmp_path / "thesis"
    thesis.mkdir()
    (thesis / "chapter1.tex").write_text("\\chapter{Introduction}\n")
    (thesis / "refs.bib").write_text("@book{x}\n")
    csv = tmp_path / "results.csv"
    csv.write_text("a,b\n1,2\n")
    _refused(
        ["ingest", "highd", str(data), "--out", str(thesis), "--force"],
        tmp_path,
        capsys,
        str(thesis),
        "a folder of 2 entries (chapter1.tex, refs.bib) that iclpipe did not write",
        "replaces only a trajectory store",
    )
    _refused(
        ["ingest", "highd", str(data), "--out", str(csv), "--force"],
        tmp_path,
        capsys,
        str(csv),
        "a file of 8 bytes that iclpipe did not write",
    )


def test_force_onto_a_link_is_refused(data: Path, tmp_path: Path, capsys) -> None:
    real = _store(tmp_path / "real")
    link = tmp_path / "link"
    link.symlink_to(real)
    _refused(
        ["ingest", "highd", str(data), "--out", str(link), "--force"],
        tmp_path,
        capsys,
        f"{link} holds a symbolic link to {real}",
    )


def test_select_features_onto_its_own_expert(tmp_path: Path, capsys) -> None:
    s, n = _store(tmp_path / "S", 1), _store(tmp_path / "N", 2)
    _refused(
        ["select-features", "--expert", str(s), "--nominal", str(n), "--out", str(s), "--force"],
        tmp_path,
        capsys,
        f"the output {s} is the input",
    )


def test_select_features_onto_another_kind_of_output(tmp_path: Path, capsys) -> None:
    s, n, other = _store(tmp_path / "S", 1), _store(tmp_path / "N", 2), _store(tmp_path / "O", 3)
    _refused(
        [
            "select-features",
            "--expert",
            str(s),
            "--nominal",
            str(n),
            "--out",
            str(other),
            "--force",
        ],
        tmp_path,
        capsys,
        f"{other} holds a trajectory store",
        "replaces only a feature ranking",
    )


def test_synth_onto_a_documents_folder(tmp_path: Path, capsys) -> None:
    docs = tmp_path / "mydocs"
    docs.mkdir()
    (docs / "notes.txt").write_text("do not lose me\n")
    _refused(
        ["synth", "highd", "--out", str(docs), "--force"],
        tmp_path,
        capsys,
        f"{docs} holds a folder of 1 entry (notes.txt)",
        "replaces only synthetic recordings",
    )


def test_each_command_replaces_its_own_output(data: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "store"
    args = ["ingest", "highd", str(data), "--out", str(out), "--recordings", "1"]
    assert run(args) == 0 and run([*args, "--force"]) == 0
    syn = tmp_path / "syn"
    synth = ["synth", "highd", "--out", str(syn), "--vehicles", "4"]
    assert run(synth) == 0 and run([*synth, "--force"]) == 0
    assert json.loads((syn / OUTPUT_MARKER).read_text())["kind"] == "synthetic"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["store", "syn"]
    capsys.readouterr()


# --- the rules of atomic_dir / check_target -------------------------------------------------


@pytest.mark.parametrize(
    ("kind", "make"),
    [
        ("store", lambda p: _store(p)),
        ("run", lambda p: (p.mkdir(), (p / "lineage.json").write_text('{"stage": "learn"}'))),
        (
            "ranking",
            lambda p: (
                p.mkdir(),
                (p / "ranking.json").write_text('{"method": "ks2st", "ranking": []}'),
            ),
        ),
        (
            "synthetic",
            lambda p: (
                p.mkdir(),
                (p / "synthetic.json").write_text('{"generator": "iclpipe synth highd"}'),
            ),
        ),
        (
            "aggregate",
            lambda p: (
                p.mkdir(),
                (p / "table.json").write_text('{"tables": []}'),
                (p / "table.md").write_text(""),
            ),
        ),
        (
            "summary",
            lambda p: (
                p.mkdir(),
                (p / "summary.json").write_text('{"figures": []}'),
                (p / "summary.md").write_text(""),
            ),
        ),
    ],
)
def test_outputs_written_before_marker_files_are_still_recognised(
    tmp_path: Path, kind: str, make
) -> None:
    target = tmp_path / "out"
    make(target)
    assert kind in output_kinds(target)
    with atomic_dir(target, replace=True, kind=kind) as tmp:
        (tmp / "new.txt").write_text("new")
        if kind == "run":
            (tmp / "lineage.json").write_text("{}")
    assert (target / "new.txt").read_text() == "new"
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


def test_a_marker_is_written_and_recognised(tmp_path: Path) -> None:
    target = tmp_path / "rank"
    with atomic_dir(target, kind="ranking") as tmp:
        (tmp / "x").write_text("1")
    assert output_kinds(target) == {"ranking"}
    with pytest.raises(IclpipeError, match="replaces only synthetic recordings"):
        check_target(target, replace=True, kind="synthetic")
    check_target(target, replace=True, kind="ranking")


def test_a_mislabelled_json_file_is_not_an_output(tmp_path: Path) -> None:
    target = tmp_path / "notes"
    target.mkdir()
    (target / "info.json").write_text('{"format": "my-own-notes"}')
    (target / "lineage.json").write_text("not json")
    (target / "ranking.json").write_text("[1, 2]")
    assert output_kinds(target) == frozenset()


def test_the_default_kind_comes_from_what_is_written(tmp_path: Path) -> None:
    """write_store's call names no kind: an existing ranking is not replaced by a store."""
    target = tmp_path / "rank"
    with atomic_dir(target, kind="ranking") as tmp:
        (tmp / "ranking.json").write_text("{}")
    before = tree(tmp_path)
    steps = random_steps(np.random.default_rng(1), np.full(2, 3))
    with pytest.raises(IclpipeError, match="replaces only a trajectory store"):
        write_store(target, steps, features=ALL_DTYPE_FEATURES, provenance=PROVENANCE, force=True)
    assert tree(tmp_path) == before
    store = _store(tmp_path / "s")
    write_store(store, steps, features=ALL_DTYPE_FEATURES, provenance=PROVENANCE, force=True)
    assert Store(store).info.episodes == 2


def test_an_empty_folder_may_be_replaced(tmp_path: Path) -> None:
    (tmp_path / "out").mkdir()
    with atomic_dir(tmp_path / "out", replace=True, kind="ranking") as tmp:
        (tmp / "x").write_text("1")
    assert (tmp_path / "out" / "x").is_file()


@pytest.mark.parametrize("relation", ["is", "contains", "lies inside"])
def test_outputs_overlapping_inputs_are_refused_even_through_links(
    tmp_path: Path, relation: str
) -> None:
    data = tmp_path / "data"
    data.mkdir()
    (data / "01_tracks.csv").write_text("frame\n1\n")
    link = tmp_path / "alias"
    link.symlink_to(data)
    target = {"is": link, "contains": tmp_path, "lies inside": link / "sub"}[relation]
    before = tree(tmp_path)
    with (
        pytest.raises(IclpipeError, match=f"{relation} the input"),
        atomic_dir(target, replace=True, kind="store", inputs=[data]),
    ):
        raise AssertionError("the block must not run")
    assert tree(tmp_path) == before


def test_leftovers_of_dead_writers_are_removed_by_the_next_write(tmp_path: Path) -> None:
    dead, live = _dead_pid(), os.getpid()
    target = tmp_path / "out.csv"
    target.write_text("mine\n")
    # What a killed `--force` over a regular file, or a killed folder writer, leaves behind.
    (tmp_path / f".out.csv.tmp-{dead}-0badc0de").write_text("half a copy")
    (tmp_path / f".out.csv.old-{dead}-0badc0de").mkdir()
    (tmp_path / f".out.csv.old-{dead}-0badc0de" / "x").write_text("old")
    (tmp_path / f".out.csv.tmp-{live}-0badc0de").write_text("being written now")
    (tmp_path / f".other.tmp-{dead}-0badc0de").write_text("someone else's")
    write_text_atomic(target, "new\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        f".other.tmp-{dead}-0badc0de",
        f".out.csv.tmp-{live}-0badc0de",
        "out.csv",
    ]
    assert target.read_text() == "new\n"


def test_a_refused_force_over_a_regular_file_leaves_no_copy(tmp_path: Path) -> None:
    target = tmp_path / "report.pdf"
    target.write_bytes(b"%PDF-1.4 thesis")
    before = tree(tmp_path)
    with (
        pytest.raises(IclpipeError, match="a file of 15 bytes that iclpipe did not write"),
        atomic_dir(target, replace=True, kind="ranking") as tmp,
    ):
        (tmp / "ranking.json").write_text("{}")
    assert tree(tmp_path) == before


def test_matrix_names_with_brackets_get_their_leftovers_removed(tmp_path: Path) -> None:
    dead = _dead_pid()
    target = tmp_path / "learn[seed=1]"
    (tmp_path / f".learn[seed=1].tmp-{dead}-0badc0de").mkdir()
    remove_stale(target)
    assert list(tmp_path.iterdir()) == []


def test_a_failed_block_leaves_the_previous_output(tmp_path: Path) -> None:
    target = tmp_path / "rank"
    with atomic_dir(target, kind="ranking") as tmp:
        (tmp / "ranking.json").write_text('{"v": 1}')
    before = tree(tmp_path)
    with pytest.raises(RuntimeError), atomic_dir(target, replace=True, kind="ranking") as tmp:
        (tmp / "ranking.json").write_text('{"v": 2}')
        raise RuntimeError("stage broke")
    assert tree(tmp_path) == before


def test_write_permission_denied_is_a_two_part_message(tmp_path: Path, monkeypatch) -> None:
    def deny(self: Path, *args: object, **kwargs: object) -> None:
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "mkdir", deny)
    with (
        pytest.raises(IclpipeError) as info,
        atomic_dir(tmp_path / "x" / "out", kind="ranking"),
    ):
        raise AssertionError("the block must not run")
    assert info.value.what == f"{tmp_path / 'x' / 'out'}: permission denied"
    assert "permissions" in info.value.fix


def test_ingest_refuses_before_reading_any_recording(data: Path, tmp_path: Path) -> None:
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "a.txt").write_text("x")
    params = HighDIngestParams(str(tmp_path / "no-such-folder"))
    # The output is checked first: the missing input folder is not even looked at.
    with pytest.raises(IclpipeError, match="a folder of 1 entry"):
        ingest_highd(params, docs, force=True)


def test_mcap_export_replaces_only_an_earlier_export(tmp_path: Path) -> None:
    from iclpipe.ingest.mcap_export import McapExportParams, export_mcap

    store = _store(tmp_path / "s")
    params = McapExportParams(str(store))
    recording = tmp_path / "drive.mcap"
    recording.write_bytes(b"\x89MCAP0\r\n a recording of someone else")
    before = tree(tmp_path)
    with pytest.raises(IclpipeError, match="replaces only an MCAP file exported by iclpipe"):
        export_mcap(params, recording, force=True)
    with pytest.raises(IclpipeError, match="lies inside the input"):
        export_mcap(params, store / "export.mcap")
    assert tree(tmp_path) == before
    out = tmp_path / "export.mcap"
    export_mcap(params, out)
    export_mcap(params, out, force=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["drive.mcap", "export.mcap", "s"]
