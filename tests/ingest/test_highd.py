from __future__ import annotations

import json
import threading
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from driving_data import copy_tree, highd_dir_fixture  # noqa: F401

from iclpipe.cli.app import run
from iclpipe.errors import IclpipeError
from iclpipe.ingest import highd
from iclpipe.ingest.highd import (
    HighDIngestParams,
    convert_recording,
    ingest_highd,
    iter_recording,
    parse_recording_meta,
)
from iclpipe.ingest.highd_format import RECORDING_META_COLUMNS
from iclpipe.ingest.recordings import discover, parse_recording_spec
from iclpipe.provenance import sha256_file, sha256_tree
from iclpipe.store import Store


@pytest.fixture
def store(highd_dir: Path, tmp_path: Path) -> Store:
    ingest_highd(HighDIngestParams(str(highd_dir)), tmp_path / "store")
    return Store(tmp_path / "store")


def test_every_row_matches_the_csv_after_the_documented_transforms(
    store: Store, highd_dir: Path
) -> None:
    steps = store.steps().join(
        store.episodes().select("episode", "recording_id", "track_id"), on="episode"
    )
    for rec in (1, 2):
        csv = pl.read_csv(highd_dir / f"{rec:02d}_tracks.csv")
        meta = pl.read_csv(highd_dir / f"{rec:02d}_tracksMeta.csv")
        marks = pl.read_csv(highd_dir / f"{rec:02d}_recordingMeta.csv", infer_schema=False).row(
            0, named=True
        )
        n_up = len(marks["upperLaneMarkings"].split(";")) - 1
        n_low = len(marks["lowerLaneMarkings"].split(";")) - 1
        csv = csv.join(meta.select("id", "drivingDirection", "initialFrame", "finalFrame"), on="id")
        nxt = csv.select(
            "id",
            (pl.col("frame") - 1).alias("frame"),
            pl.col("xAcceleration").alias("ax1"),
            pl.col("yVelocity").alias("vy1"),
        )
        csv = csv.join(nxt, on=["id", "frame"], how="left")
        ours = steps.filter(pl.col("recording_id") == rec).rename({"track_id": "id"})
        j = ours.join(csv, on=["id", "frame"], how="inner", suffix="_csv")
        # Every CSV row except each track's last frame is in the store, exactly once.
        assert j.height == ours.height == csv.height - meta.height
        sign = np.where(j["drivingDirection"].to_numpy() == 1, -1.0, 1.0)
        xc = j["x_csv"].to_numpy() + j["width"].to_numpy() / 2
        yc = j["y_csv"].to_numpy() + j["height"].to_numpy() / 2
        np.testing.assert_allclose(j["x"].to_numpy(), sign * xc, atol=1e-9)
        np.testing.assert_allclose(j["y"].to_numpy(), -sign * yc, atol=1e-9)
        np.testing.assert_allclose(
            j["speed"].to_numpy(), np.hypot(j["xVelocity"], j["yVelocity"]), atol=1e-9
        )
        assert (j["speed"] >= 0).all()
        np.testing.assert_allclose(
            j["acceleration"].to_numpy(), sign * j["xAcceleration"].to_numpy(), atol=1e-12
        )
        np.testing.assert_allclose(
            j["lateral_velocity"].to_numpy(), -sign * j["yVelocity"].to_numpy(), atol=1e-12
        )
        np.testing.assert_allclose(
            j["action_acceleration"].to_numpy(), sign * j["ax1"].to_numpy(), atol=1e-12
        )
        np.testing.assert_allclose(
            j["action_lateral_velocity"].to_numpy(), -sign * j["vy1"].to_numpy(), atol=1e-12
        )
        lane = np.where(sign < 0, j["laneId"] - 2, n_up + 2 + n_low - j["laneId"].to_numpy())
        assert (j["lane"].to_numpy() == lane).all() and (j["lane_id"] == j["laneId"]).all()
        lanes = j["lane"].to_numpy()
        assert lanes.min() >= 0 and lanes.max() < max(n_up, n_low)
        has = j["precedingId"].to_numpy() != 0
        assert (j["has_front"].to_numpy() == has).all()
        assert (j["gap_front"].is_null().to_numpy() == ~has).all()
        np.testing.assert_array_equal(j["gap_front"].to_numpy()[has], j["dhw"].to_numpy()[has])
        assert (j["gap_front"].drop_nulls() > 0).all()
        np.testing.assert_allclose(
            j["front_speed"].to_numpy()[has], (sign * j["precedingXVelocity"].to_numpy())[has]
        )
        rel = sign * j["precedingXVelocity"].to_numpy() - sign * j["xVelocity"].to_numpy()
        np.testing.assert_allclose(j["relative_speed"].to_numpy()[has], rel[has], atol=1e-9)
        ttc_ok = has & (j["ttc"].to_numpy() > 0)
        assert (j["time_to_collision"].is_null().to_numpy() == ~ttc_ok).all()
        np.testing.assert_array_equal(
            j["time_to_collision"].to_numpy()[ttc_ok], j["ttc"].to_numpy()[ttc_ok]
        )
        thw_ok = has & (j["thw"].to_numpy() > 0)
        np.testing.assert_array_equal(
            j["time_headway"].to_numpy()[thw_ok], j["thw"].to_numpy()[thw_ok]
        )
        np.testing.assert_allclose(
            j["t"].to_numpy(), (j["frame"] - j["initialFrame"]).to_numpy() / 25.0
        )
        assert (j["truncated"].to_numpy() == (j["frame"] == j["finalFrame"] - 1).to_numpy()).all()
        assert not j["terminated"].any()
        # Both directions now drive towards +x.
        assert (
            np.diff(j.filter(pl.col("step") < 2).sort("episode", "step")["x"].to_numpy())[::2] > 0
        ).all()


def test_episodes_and_metadata(store: Store, highd_dir: Path) -> None:
    eps = store.episodes()
    meta = pl.concat(
        [
            pl.read_csv(highd_dir / f"0{r}_tracksMeta.csv").with_columns(pl.lit(r).alias("rec"))
            for r in (1, 2)
        ]
    )
    assert eps.height == meta.height
    assert eps["episode"].to_list() == list(range(eps.height))
    assert set(eps["class"].to_list()) == {"car", "truck"}
    assert eps["source"][0] == f"highd/1/track/{eps['track_id'][0]}"
    j = eps.join(meta, left_on=["recording_id", "track_id"], right_on=["rec", "id"])
    assert (j["driving_direction"] == j["drivingDirection"]).all()
    assert (j["length"] == j["numFrames"] - 1).all()
    assert (j["vehicle_length"] == j["width"]).all() and (j["vehicle_width"] == j["height"]).all()
    info = json.loads((store.path / "info.json").read_text())
    for f in info["features"]:
        assert f["unit"] is not None and f["description"].strip()
    names = {f["name"] for f in info["features"]}
    assert {
        "x",
        "y",
        "speed",
        "acceleration",
        "lateral_velocity",
        "lane",
        "gap_front",
        "has_front",
        "front_speed",
        "relative_speed",
        "time_headway",
        "time_to_collision",
        "action_acceleration",
        "action_lateral_velocity",
    } <= names
    prov = info["provenance"]
    assert prov["source_kind"] == "highd" and prov["skipped"] == []
    assert len(prov["inputs"]) == 6 and all(len(r["sha256"]) == 64 for r in prov["inputs"])


def _meta_file(folder: Path, rec: int, row: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / f"{rec:02d}_recordingMeta.csv"
    p.write_text(",".join(RECORDING_META_COLUMNS) + "\n" + row + "\n")
    return p


@pytest.mark.parametrize(
    ("row", "rec", "upper", "lower", "duration"),
    [
        # totalDrivenDistance / totalDrivenTime are elided in the reference; values filled in here.
        (
            "3,25,2,-1.00,09.2017,Tue,09:54,1.011520e+03,2.361456e+05,9.015410e+03,914,685,229,8.53;12.49;16.33,21.02;24.98;28.82",
            3,
            [8.53, 12.49, 16.33],
            [21.02, 24.98, 28.82],
            1011.52,
        ),
        (
            "17,25,5,-1.00,09.2017,Fri,09:35,9.119200e+02,2.572911e+05,1.008250e+04,977,793,184,7.68;11.89;15.73,20.53;24.50;28.46",
            17,
            [7.68, 11.89, 15.73],
            [20.53, 24.50, 28.46],
            911.92,
        ),
    ],
)
def test_real_meta_rows_parse_exactly(
    tmp_path: Path, row: str, rec: int, upper: list[float], lower: list[float], duration: float
) -> None:
    meta = parse_recording_meta(_meta_file(tmp_path, rec, row))
    assert meta["id"] == rec and meta["frame_rate"] == 25.0
    assert meta["month"] == "09.2017"
    assert meta["speed_limit"] is None
    assert meta["upper_lane_markings"] == upper and meta["lower_lane_markings"] == lower
    assert meta["duration"] == duration
    assert meta["start_time"] == row.split(",")[6]


def _bad(folder: Path, tmp_path: Path, *extra: str) -> tuple[int, str]:
    out = tmp_path / "bad-store"
    code = run(["ingest", "highd", str(folder), "--out", str(out), *extra])
    assert not out.exists(), "a store was written despite bad input"
    return code, ""


def _edit_line(path: Path, line_no: int, edit: object) -> None:
    lines = path.read_text().split("\n")
    lines[line_no - 1] = edit(lines[line_no - 1])  # type: ignore[operator]
    path.write_text("\n".join(lines))


def _set_cell(line: str, col: int, value: str) -> str:
    cells = line.split(",")
    cells[col - 1] = value
    return ",".join(cells)


def _damage(kind: str, d: Path) -> tuple[str, list[str]]:
    """Damage recording 02 in folder d; return the file name and fragments the message must hold."""
    tracks, meta, rec = d / "02_tracks.csv", d / "02_tracksMeta.csv", d / "02_recordingMeta.csv"
    if kind == "missing_tracks_meta":
        meta.unlink()
        return "02_tracksMeta.csv", ["not found"]
    if kind == "missing_recording_meta":
        rec.unlink()
        return "02_recordingMeta.csv", ["not found"]
    if kind == "header_missing_column":
        _edit_line(tracks, 1, lambda s: s.replace(",thw", ""))
        return "02_tracks.csv", ["line 1", "thw"]
    if kind == "header_renamed_column":
        _edit_line(tracks, 1, lambda s: s.replace("xVelocity", "xVel"))
        return "02_tracks.csv", ["line 1", "column 7", "xVel"]
    if kind == "non_numeric":
        _edit_line(tracks, 40, lambda s: _set_cell(s, 13, "abc"))
        return "02_tracks.csv", ["line 40", "column 13", "dhw", "abc"]
    if kind == "non_integer_id":
        _edit_line(tracks, 55, lambda s: _set_cell(s, 17, "3.5"))
        return "02_tracks.csv", ["line 55", "column 17", "precedingId"]
    if kind == "truncated_last_line":
        data = tracks.read_bytes()
        n_lines = data.count(b"\n")
        tracks.write_bytes(data[: len(data) - 40])
        return "02_tracks.csv", [f"line {n_lines}", "truncated"]
    if kind == "unknown_track":
        _edit_line(tracks, 30, lambda s: _set_cell(s, 2, "999"))
        return "02_tracks.csv", ["line 30", "column 2", "999"]
    if kind == "frames_not_consecutive":
        _edit_line(tracks, 20, lambda s: _set_cell(s, 1, str(int(s.split(",")[0]) + 5)))
        return "02_tracks.csv", ["line 20", "column 1", "frame"]
    if kind == "empty_recording":
        tracks.write_text(tracks.read_text().split("\n", 1)[0] + "\n")
        return "02_tracks.csv", ["empty"]
    if kind == "empty_cell":
        _edit_line(tracks, 70, lambda s: _set_cell(s, 3, ""))
        return "02_tracks.csv", ["line 70", "column 3", "empty"]
    if kind == "tracks_not_grouped":
        # The first track's rows moved to the end: the file is no longer grouped by increasing id.
        header, *rows = tracks.read_text().splitlines()
        first = [r for r in rows if r.split(",")[1] == "1"]
        rest = [r for r in rows if r.split(",")[1] != "1"]
        tracks.write_text("\n".join([header, *rest, *first]) + "\n")
        return "02_tracks.csv", [f"line {len(rest) + 2}", "column 2", "not grouped"]
    if kind == "meta_track_without_rows":
        header, *rows = tracks.read_text().splitlines()
        tracks.write_text("\n".join([header, *(r for r in rows if r.split(",")[1] != "3")]) + "\n")
        line = next(
            i
            for i, r in enumerate(meta.read_text().splitlines(), start=1)
            if r.split(",")[0] == "3"
        )
        return "02_tracksMeta.csv", [f"line {line}", "numFrames", "no rows"]
    raise AssertionError(kind)


BAD_KINDS = [
    "missing_tracks_meta",
    "missing_recording_meta",
    "header_missing_column",
    "header_renamed_column",
    "non_numeric",
    "non_integer_id",
    "truncated_last_line",
    "unknown_track",
    "frames_not_consecutive",
    "empty_recording",
    "empty_cell",
    "tracks_not_grouped",
    "meta_track_without_rows",
]


@pytest.mark.parametrize("chunk_bytes", [None, 2048])
@pytest.mark.parametrize("kind", BAD_KINDS)
def test_bad_input_names_file_line_and_column(
    kind: str,
    chunk_bytes: int | None,
    highd_dir: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    if chunk_bytes is not None:
        # Small chunks put the damaged lines (20-70) in later chunks than the first.
        monkeypatch.setattr(highd, "CHUNK_BYTES", chunk_bytes)
        monkeypatch.setattr(highd, "BATCH_ROWS", 10)
    d = copy_tree(highd_dir, tmp_path / "data")
    name, fragments = _damage(kind, d)
    before = sha256_tree(d)
    code, _ = _bad(d, tmp_path)
    err = capsys.readouterr().err
    assert code == 1
    assert name in err, err
    for frag in fragments:
        assert frag in err, (frag, err)
    assert "what to do" in err
    assert sha256_tree(d) == before


def test_skip_bad_ingests_the_good_recordings(
    highd_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = copy_tree(highd_dir, tmp_path / "data")
    _damage("non_numeric", d)
    out = tmp_path / "store"
    code = run(["ingest", "highd", str(d), "--out", str(out), "--skip-bad", "--json"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert [s["recording"] for s in summary["skipped"]] == [2]
    assert "line 40" in summary["skipped"][0]["reason"]
    store = Store(out)
    assert set(store.episodes()["recording_id"].to_list()) == {1}
    prov = store.info.provenance
    assert prov["skipped"][0]["recording"] == 2
    assert {Path(r["path"]).name for r in prov["inputs"]} == {
        "01_tracks.csv",
        "01_tracksMeta.csv",
        "01_recordingMeta.csv",
    }


def test_same_inputs_same_steps_and_jobs_do_not_matter(highd_dir: Path, tmp_path: Path) -> None:
    before = sha256_tree(highd_dir)
    ingest_highd(HighDIngestParams(str(highd_dir)), tmp_path / "a")
    ingest_highd(HighDIngestParams(str(highd_dir)), tmp_path / "b")
    ingest_highd(HighDIngestParams(str(highd_dir), jobs=2), tmp_path / "c")
    a, b, c = (Store(tmp_path / k) for k in "abc")
    assert a.steps().equals(b.steps()) and a.steps().equals(c.steps())
    assert a.episodes().equals(c.episodes())
    assert sha256_tree(highd_dir) == before


def test_workers_spill_and_give_the_same_store(
    highd_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With cores to spare, `--jobs 2` runs two workers that hand each recording over as an
    Arrow file in a temporary folder, removed afterwards; the store equals the streamed one."""
    import tempfile
    from functools import partial

    import iclpipe.workers as workers

    monkeypatch.setenv("ICLPIPE_CPUS", "8")
    assert workers.parallel_workers(2) == 2 and workers.parallel_workers(20) == 7
    monkeypatch.setenv("ICLPIPE_CPUS", "2")
    assert workers.parallel_workers(2) == 1
    monkeypatch.setenv("ICLPIPE_CPUS", "x")
    with pytest.raises(IclpipeError, match="ICLPIPE_CPUS"):
        workers.available_cores()
    monkeypatch.setenv("ICLPIPE_CPUS", "8")
    spills = lambda: set(Path(tempfile.gettempdir()).glob("iclpipe-ingest-*"))  # noqa: E731
    before = spills()
    ingest_highd(HighDIngestParams(str(highd_dir)), tmp_path / "a")
    ingest_highd(HighDIngestParams(str(highd_dir), jobs=2), tmp_path / "b")
    a, b = Store(tmp_path / "a"), Store(tmp_path / "b")
    assert a.steps().equals(b.steps()) and a.episodes().equals(b.episodes())
    assert spills() == before
    convert = partial(highd.convert_recording, params=HighDIngestParams(str(highd_dir)))
    rec = discover(highd_dir, None, "highD")[0]
    done = highd.spill(convert, str(tmp_path), rec)
    assert done.steps().equals(convert(rec).steps)


def test_filters_and_recording_selection(highd_dir: Path, tmp_path: Path) -> None:
    info = ingest_highd(
        HighDIngestParams(str(highd_dir), recordings=(2,), classes=("truck",), min_duration=8.0),
        tmp_path / "s",
    )
    eps = Store(tmp_path / "s").episodes()
    meta = pl.read_csv(highd_dir / "02_tracksMeta.csv")
    want = meta.filter((pl.col("class") == "Truck") & (pl.col("numFrames") / 25 >= 8.0))
    assert info.episodes == eps.height == want.height > 0
    assert eps["track_id"].to_list() == want["id"].to_list()
    assert set(eps["recording_id"].to_list()) == {2}


def test_existing_store_needs_force(
    highd_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "s"
    args = ["ingest", "highd", str(highd_dir), "--out", str(out), "--recordings", "1"]
    assert run(args) == 0
    assert run(args) == 1
    assert "already exists" in capsys.readouterr().err
    assert run([*args, "--force"]) == 0


def test_recording_spec() -> None:
    assert parse_recording_spec("1,3-5") == (1, 3, 4, 5)
    assert parse_recording_spec(" 7, 2 ,2") == (2, 7)
    for bad in ("a", "5-3", ","):
        with pytest.raises(IclpipeError):
            parse_recording_spec(bad)


def test_unknown_recording_is_reported(
    highd_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = run(
        ["ingest", "highd", str(highd_dir), "--out", str(tmp_path / "s"), "--recordings", "1,9"]
    )
    assert code == 1
    assert "09_tracks.csv" in capsys.readouterr().err.replace("\n", "")


@pytest.mark.parametrize(
    ("chunk_bytes", "batch_rows"), [(1500, 0), (7000, 900), (1 << 30, 1 << 30)]
)
def test_streamed_chunks_equal_the_whole_recording(
    highd_dir: Path, chunk_bytes: int, batch_rows: int
) -> None:
    # Chunks smaller than one track (carried across many chunks), a few tracks, the whole file.
    params = HighDIngestParams(str(highd_dir))
    for rec in discover(highd_dir, None, "highD"):
        whole = convert_recording(rec, params)
        stream = iter_recording(
            rec, params, episode_offset=5, batch_rows=batch_rows, chunk_bytes=chunk_bytes
        )
        batches = list(stream)
        assert len(batches) > (1 if chunk_bytes < 1 << 20 else 0)
        steps = pl.concat([b.steps for b in batches])
        assert steps.with_columns(pl.col("episode") - 5).equals(whole.steps)
        for b in batches:
            # Each batch holds whole episodes and exactly their episode rows.
            assert b.episodes is not None
            assert (
                b.episodes["episode"].to_list()
                == b.steps["episode"].unique(maintain_order=True).to_list()
            )
            assert (
                b.steps.group_by("episode").agg(pl.col("truncated").sum())["truncated"] == 1
            ).all()
        eps = pl.concat([b.episodes for b in batches if b.episodes is not None])
        assert eps.with_columns(pl.col("episode") - 5).equals(whole.episodes)


def test_small_chunks_and_every_path_write_the_same_store(
    highd_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    ingest_highd(HighDIngestParams(str(highd_dir)), tmp_path / "default")
    ingest_highd(HighDIngestParams(str(highd_dir), skip_bad=True), tmp_path / "whole")
    monkeypatch.setattr(highd, "CHUNK_BYTES", 3000)
    monkeypatch.setattr(highd, "BATCH_ROWS", 700)
    ingest_highd(HighDIngestParams(str(highd_dir)), tmp_path / "small")
    ref = Store(tmp_path / "default")
    for other in ("whole", "small"):
        s = Store(tmp_path / other)
        assert s.steps().equals(ref.steps()) and s.episodes().equals(ref.episodes())
    # The streamed tracks.csv hash is the file's hash.
    for r in Store(tmp_path / "small").info.provenance["inputs"]:
        assert r["sha256"] == sha256_file(r["path"]) and r["size"] == Path(r["path"]).stat().st_size
    assert ref.info.provenance["inputs"] == Store(tmp_path / "whole").info.provenance["inputs"]


def test_a_failed_stream_leaves_no_reader_or_hash_thread(
    highd_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Recording 01 streams several batches first; the bad cell of 02 stops the ingest.
    monkeypatch.setattr(highd, "CHUNK_BYTES", 3000)
    monkeypatch.setattr(highd, "BATCH_ROWS", 10)
    d = copy_tree(highd_dir, tmp_path / "data")
    _damage("non_numeric", d)
    with pytest.raises(IclpipeError, match="line 40"):
        ingest_highd(HighDIngestParams(str(d)), tmp_path / "s")
    alive = [t.name for t in threading.enumerate() if t.name.startswith("iclpipe-")]
    assert alive == []
    assert not (tmp_path / "s").exists()
