"""A corpus of bad recordings: every case fails with its file, line and column, or is skipped.

Each case damages recording 02 of two synthetic highD recordings and runs the CLI twice:
plainly (exit 1, a two-part message naming the file, line and column, no traceback) and with
`--skip-bad` (exit 0, recording 02 listed as skipped with that reason, recording 01 ingested).
Both times the input bytes are unchanged (sha256 of every file) and nothing is left behind
but the store that --skip-bad writes.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from driving_data import copy_tree, exid_root_fixture, highd_dir_fixture  # noqa: F401

from iclpipe.cli.app import run
from iclpipe.ingest import csv_checks
from iclpipe.provenance import sha256_tree
from iclpipe.store import Store

Damage = Callable[[Path], tuple[str, list[str]]]


def _lines(path: Path) -> list[bytes]:
    return path.read_bytes().split(b"\n")


def _edit_line(path: Path, line_no: int, edit: Callable[[bytes], bytes]) -> None:
    lines = _lines(path)
    lines[line_no - 1] = edit(lines[line_no - 1])
    path.write_bytes(b"\n".join(lines))


def _cell(col: int, value: bytes) -> Callable[[bytes], bytes]:
    def edit(line: bytes) -> bytes:
        cells = line.split(b",")
        cells[col - 1] = value
        return b",".join(cells)

    return edit


def _keep_fields(n: int) -> Callable[[bytes], bytes]:
    return lambda line: b",".join(line.split(b",")[:n])


def _header_only(path: Path) -> None:
    path.write_bytes(_lines(path)[0] + b"\n")


def _truncated(d: Path) -> tuple[str, list[str]]:
    tracks = d / "02_tracks.csv"
    data = tracks.read_bytes()
    tracks.write_bytes(data[: len(data) - 40])
    n_lines = data.count(b"\n")
    return "02_tracks.csv", [f"line {n_lines}", "truncated"]


def _duplicate_frame(d: Path) -> tuple[str, list[str]]:
    tracks = d / "02_tracks.csv"
    lines = _lines(tracks)
    lines.insert(10, lines[9])
    tracks.write_bytes(b"\n".join(lines))
    return "02_tracks.csv", ["line 11, column 1 (frame)", "does not follow"]


CASES: dict[str, Damage] = {
    "missing tracks": lambda d: (
        (d / "02_tracks.csv").unlink(),
        ("02_tracks.csv", ["file not found"]),
    )[1],
    "missing tracksMeta": lambda d: (
        (d / "02_tracksMeta.csv").unlink(),
        ("02_tracksMeta.csv", ["file not found"]),
    )[1],
    "missing recordingMeta": lambda d: (
        (d / "02_recordingMeta.csv").unlink(),
        ("02_recordingMeta.csv", ["file not found"]),
    )[1],
    "truncated line": _truncated,
    "renamed column": lambda d: (
        _edit_line(d / "02_tracks.csv", 1, lambda s: s.replace(b"xVelocity", b"xVel")),
        ("02_tracks.csv", ["line 1, column 7", "xVel"]),
    )[1],
    "non-numeric cell": lambda d: (
        _edit_line(d / "02_tracks.csv", 40, _cell(13, b"abc")),
        ("02_tracks.csv", ["line 40, column 13 (dhw)", "'abc'"]),
    )[1],
    "non-UTF-8 number": lambda d: (
        _edit_line(d / "02_tracks.csv", 31, _cell(3, b"1\xff2")),
        ("02_tracks.csv", ["line 31, column 3", "0xff is not UTF-8"]),
    )[1],
    "non-UTF-8 text": lambda d: (
        _edit_line(d / "02_tracksMeta.csv", 3, _cell(7, b"C\xe4r")),
        ("02_tracksMeta.csv", ["line 3, column 7", "0xe4 is not UTF-8"]),
    )[1],
    "empty tracks": lambda d: (
        (d / "02_tracks.csv").write_bytes(b""),
        ("02_tracks.csv", ["line 1", "empty"]),
    )[1],
    "empty tracksMeta": lambda d: (
        (d / "02_tracksMeta.csv").write_bytes(b""),
        ("02_tracksMeta.csv", ["line 1", "empty"]),
    )[1],
    "empty recordingMeta": lambda d: (
        (d / "02_recordingMeta.csv").write_bytes(b""),
        ("02_recordingMeta.csv", ["line 1", "empty"]),
    )[1],
    "duplicate frame": _duplicate_frame,
    "unknown class": lambda d: (
        _edit_line(d / "02_tracksMeta.csv", 3, _cell(7, b"Bus")),
        ("02_tracksMeta.csv", ["line 3, column 7 (class)", "'Bus' is not Car or Truck"]),
    )[1],
    "NaN cell": lambda d: (
        _edit_line(d / "02_tracks.csv", 40, _cell(7, b"NaN")),
        ("02_tracks.csv", ["line 40, column 7 (xVelocity)", "not finite"]),
    )[1],
    "inf cell": lambda d: (
        _edit_line(d / "02_tracks.csv", 41, _cell(3, b"-inf")),
        ("02_tracks.csv", ["line 41, column 3 (x)", "not finite"]),
    )[1],
    "header-only tracks": lambda d: (
        _header_only(d / "02_tracks.csv"),
        ("02_tracks.csv", ["empty (no data rows)"]),
    )[1],
    "header-only tracksMeta": lambda d: (
        _header_only(d / "02_tracksMeta.csv"),
        ("02_tracksMeta.csv", ["empty (no tracks)"]),
    )[1],
    "header-only recordingMeta": lambda d: (
        _header_only(d / "02_recordingMeta.csv"),
        ("02_recordingMeta.csv", ["holds 0 data rows"]),
    )[1],
    "short row": lambda d: (
        _edit_line(d / "02_tracks.csv", 50, _keep_fields(22)),
        ("02_tracks.csv", ["line 50, column 23 (rightAlongsideId)", "ends after 22 of 25 fields"]),
    )[1],
    "short meta row": lambda d: (
        _edit_line(d / "02_tracksMeta.csv", 4, _keep_fields(13)),
        ("02_tracksMeta.csv", ["line 4, column 14 (minTHW)", "ends after 13 of 16 fields"]),
    )[1],
}


def _flat(text: str) -> str:
    return " ".join(text.split())


@pytest.mark.parametrize("case", list(CASES))
def test_bad_recording_fails_or_is_skipped(
    case: str, highd_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = copy_tree(highd_dir, tmp_path / "data")
    name, fragments = CASES[case](d)
    before = sha256_tree(d)
    out = tmp_path / "store"
    code = run(["ingest", "highd", str(d), "--out", str(out)])
    err = _flat(capsys.readouterr().err)
    assert code == 1, err
    assert f"{d / name}" in err and "what to do:" in err and "Traceback" not in err
    for frag in fragments:
        assert frag in err, (frag, err)
    assert sha256_tree(d) == before
    assert sorted(os.listdir(tmp_path)) == ["data"], "a failed ingest left files behind"

    code = run(["ingest", "highd", str(d), "--out", str(out), "--skip-bad", "--json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    skipped = json.loads(captured.out)["skipped"]
    assert [s["recording"] for s in skipped] == [2]
    reason = _flat(skipped[0]["reason"])
    assert name in reason and all(f in reason for f in fragments), reason
    assert set(Store(out).episodes()["recording_id"].to_list()) == {1}
    assert sha256_tree(d) == before
    assert sorted(os.listdir(tmp_path)) == ["data", "store"]


def test_missing_tracks_with_jobs_is_reported_too(highd_dir: Path, tmp_path: Path, capsys) -> None:
    d = copy_tree(highd_dir, tmp_path / "data")
    (d / "01_tracks.csv").unlink()
    before = sha256_tree(d)
    code = run(["ingest", "highd", str(d), "--out", str(tmp_path / "s"), "--jobs", "2"])
    assert code == 1
    assert "recording 1 lacks 01_tracks.csv" in _flat(capsys.readouterr().err)
    assert sha256_tree(d) == before and sorted(os.listdir(tmp_path)) == ["data"]


def test_exid_recording_missing_its_tracks_is_reported(
    exid_root: Path, tmp_path: Path, capsys
) -> None:
    root = copy_tree(exid_root, tmp_path / "exid")
    tracks = sorted((root / "data").glob("*_tracks.csv"))[-1]
    tracks.unlink()
    before = sha256_tree(root)
    code = run(["ingest", "exid", str(root / "data"), "--out", str(tmp_path / "s")])
    assert code == 1
    assert f"{tracks}: file not found" in _flat(capsys.readouterr().err)
    assert sha256_tree(root) == before and sorted(os.listdir(tmp_path)) == ["exid"]


def test_exid_short_row_names_line_and_column(exid_root: Path, tmp_path: Path, capsys) -> None:
    root = copy_tree(exid_root, tmp_path / "exid")
    tracks = sorted((root / "data").glob("*_tracks.csv"))[-1]
    n = len(_lines(tracks)[0].split(b","))
    _edit_line(tracks, 30, _keep_fields(5))
    before = sha256_tree(root)
    assert run(["ingest", "exid", str(root / "data"), "--out", str(tmp_path / "s")]) == 1
    err = _flat(capsys.readouterr().err)
    assert f"{tracks}: line 30, column 6" in err and f"ends after 5 of {n} fields" in err
    assert sha256_tree(root) == before and sorted(os.listdir(tmp_path)) == ["exid"]


# --- permissions -------------------------------------------------------------------------


def test_read_permission_denied_is_a_two_part_message(
    highd_dir: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """In-process (works as root too): the file's open() fails as it would without read access."""
    d = copy_tree(highd_dir, tmp_path / "data")
    denied = d / "02_tracksMeta.csv"
    real_open = open

    def guarded_open(file: object, *args: object, **kwargs: object) -> object:
        if Path(str(file)) == denied:
            raise PermissionError(13, "Permission denied", str(file))
        return real_open(file, *args, **kwargs)  # type: ignore[call-overload]

    monkeypatch.setattr(csv_checks, "open", guarded_open, raising=False)
    before = sha256_tree(d)
    assert run(["ingest", "highd", str(d), "--out", str(tmp_path / "s")]) == 1
    err = _flat(capsys.readouterr().err)
    assert f"error: {denied}: permission denied" in err and "what to do:" in err
    assert "Traceback" not in err
    assert (
        run(["ingest", "highd", str(d), "--out", str(tmp_path / "s"), "--skip-bad", "--json"]) == 0
    )
    skipped = json.loads(capsys.readouterr().out)["skipped"]
    assert [(s["recording"], s["reason"]) for s in skipped] == [(2, f"{denied}: permission denied")]
    assert sha256_tree(d) == before


def _unprivileged() -> list[str]:
    """A command prefix that runs without the right to ignore file permissions."""
    if os.geteuid() != 0:
        return []
    setpriv = shutil.which("setpriv")
    if setpriv is None:
        pytest.skip("running as root without setpriv: file permissions cannot be tested")
    caps = "-dac_override,-dac_read_search"
    prefix = [setpriv, f"--inh-caps={caps}", f"--bounding-set={caps}"]
    if subprocess.run([*prefix, "true"], capture_output=True).returncode != 0:
        pytest.skip("setpriv cannot drop capabilities here")
    return prefix


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    code = "from iclpipe.cli.app import main; main()"
    return subprocess.run(
        [*_unprivileged(), sys.executable, "-c", code, *args],
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_real_permissions_on_read_and_write(highd_dir: Path, tmp_path: Path) -> None:
    d = copy_tree(highd_dir, tmp_path / "data")
    tracks = d / "02_tracks.csv"
    before = sha256_tree(d)
    tracks.chmod(0)
    try:
        r = _cli("ingest", "highd", str(d), "--out", str(tmp_path / "s"), "--jobs", "2")
        assert r.returncode == 1, r.stderr
        err = _flat(r.stderr)
        assert f"error: {tracks}: permission denied" in err and "Traceback" not in err
        r = _cli("ingest", "highd", str(d), "--out", str(tmp_path / "s"), "--skip-bad", "--json")
        assert r.returncode == 0, r.stderr
        assert [s["recording"] for s in json.loads(r.stdout)["skipped"]] == [2]
    finally:
        tracks.chmod(0o644)
    assert sha256_tree(d) == before
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        r = _cli("ingest", "highd", str(d), "--out", str(locked / "s"))
        assert r.returncode == 1
        err = _flat(r.stderr)
        assert f"error: {locked / 's'}: permission denied" in err and "Traceback" not in err
        assert os.listdir(locked) == []
    finally:
        locked.chmod(0o755)
    d.chmod(0o311)
    try:
        r = _cli("ingest", "highd", str(d), "--out", str(tmp_path / "t"))
        assert r.returncode == 1
        assert f"error: {d}: permission denied" in _flat(r.stderr)
    finally:
        d.chmod(0o755)
    assert sha256_tree(d) == before
    assert sorted(os.listdir(tmp_path)) == ["data", "locked", "s"]
