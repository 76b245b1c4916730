from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from driving_data import EXID, copy_tree, exid_root_fixture  # noqa: F401

from iclpipe.cli.app import run
from iclpipe.ingest.exid import ExiDIngestParams, ingest_exid
from iclpipe.ingest.exid_format import (
    MULTI_COLUMNS,
    RECORDING_META_COLUMNS,
    TRACKS_COLUMNS,
    TRACKS_META_COLUMNS,
)
from iclpipe.ingest.lanelet2 import project, read_lanelet_map, utm_forward, utm_inverse, utm_zone
from iclpipe.provenance import sha256_tree
from iclpipe.store import Store

REAL_EXID_META = "1,0,25,27.7778,monday,14,554.0400,871,871,0,50.9907,6.9001,352146.6000,5651141.9000,0.10000000000000227"


def _slot0(col: str) -> pl.Expr:
    return pl.col(col).cast(pl.String).str.split(";").list.first()


def _map_for(root: Path, rec: int) -> tuple[object, dict[str, str]]:
    meta = pl.read_csv(root / "data" / f"{rec:02d}_recordingMeta.csv", infer_schema=False).row(
        0, named=True
    )
    path = next((root / "maps" / "lanelet2").glob(f"{meta['locationId']}_*.osm"))
    origin = (float(meta["xUtmOrigin"]), float(meta["yUtmOrigin"]))
    return read_lanelet_map(path, origin, utm_zone(float(meta["lonLocation"]))), meta


def test_files_follow_the_exid_format(exid_root: Path) -> None:
    data = exid_root / "data"
    lines = (data / "00_tracks.csv").read_text().splitlines()
    assert lines[0] == ",".join(TRACKS_COLUMNS) and len(TRACKS_COLUMNS) == 39
    assert (data / "00_tracksMeta.csv").read_text().splitlines()[0] == ",".join(TRACKS_META_COLUMNS)
    rec = (data / "00_recordingMeta.csv").read_text().splitlines()
    assert rec[0] == ",".join(RECORDING_META_COLUMNS)

    # Same cell shapes as the real recording 01 row.
    def shape(c: str) -> str:
        return re.sub(r"\d+", "9", c)

    ours, real = rec[1].split(","), REAL_EXID_META.split(",")
    assert [shape(c) for c in ours[:14]] == [shape(c) for c in real[:14]]
    assert float(ours[14]) == pytest.approx(0.1)
    tracks = pl.read_csv(data / "00_tracks.csv", infer_schema=False)
    meta = pl.read_csv(data / "00_tracksMeta.csv")
    assert meta["trackId"].to_list() == list(range(EXID.vehicles))
    assert int(tracks["frame"].cast(pl.Int64).min()) == 0
    assert (meta["numFrames"] == meta["finalFrame"] - meta["initialFrame"] + 1).all()
    assert tracks["xCenter"].str.contains(r"^-?\d+\.\d{4}$").all()
    assert tracks["laneletId"].str.contains(";").any(), "no multi-lanelet cell in the fixture"
    assert set(meta["class"].to_list()) <= {"car", "van", "truck"}
    assert tracks["leadDV"].cast(pl.Float64).min() == -1000.0


def test_lanelets_offsets_and_flags_are_consistent_with_the_map(exid_root: Path) -> None:
    lmap, _ = _map_for(exid_root, 0)
    t = pl.read_csv(exid_root / "data" / "00_tracks.csv", infer_schema=False)
    lanelet = t.select(_slot0("laneletId").cast(pl.Int64)).to_series().to_numpy()
    offset = t.select(_slot0("latLaneCenterOffset").cast(pl.Float64)).to_series().to_numpy()
    width = t.select(_slot0("laneWidth").cast(pl.Float64)).to_series().to_numpy()
    x, y = t["xCenter"].cast(pl.Float64).to_numpy(), t["yCenter"].cast(pl.Float64).to_numpy()
    assert set(lanelet.tolist()) <= set(lmap.lanelets)  # type: ignore[attr-defined]
    for ll in np.unique(lanelet):
        m = lanelet == ll
        lane = lmap.lanelets[int(ll)]  # type: ignore[attr-defined]
        off, _ = project(np.column_stack([x[m], y[m]]), lane.centre)
        np.testing.assert_allclose(off, offset[m], atol=2e-3)
        w = float(np.hypot(*(lane.left[0] - lane.right[0])))
        np.testing.assert_allclose(width[m], w, atol=2e-3)
    tid = t["trackId"].cast(pl.Int64).to_numpy()
    flag = t["laneChange"].cast(pl.Int64).to_numpy() != 0
    same_track = np.concatenate([[False], tid[1:] == tid[:-1]])
    changed = np.concatenate([[False], lanelet[1:] != lanelet[:-1]]) & same_track
    lateral = np.array(
        [
            bool(c) and int(b) not in lmap.successors.get(int(a), [])  # type: ignore[attr-defined]
            for a, b, c in zip(np.concatenate([[0], lanelet[:-1]]), lanelet, changed, strict=True)
        ]
    )
    assert flag.sum() > 0
    assert (flag == lateral).all()


@pytest.fixture
def store(exid_root: Path, tmp_path: Path) -> Store:
    ingest_exid(ExiDIngestParams(str(exid_root / "data")), tmp_path / "store")
    return Store(tmp_path / "store")


def test_lane_change_episodes_match_the_csv(store: Store, exid_root: Path) -> None:
    eps = store.episodes()
    assert eps.height > 5
    steps = store.steps().join(
        eps.select("episode", "recording_id", "track_id", "direction", "change_step"), on="episode"
    )
    for rec in (0, 1):
        t = pl.read_csv(
            exid_root / "data" / f"{rec:02d}_tracks.csv",
            schema_overrides=dict.fromkeys(MULTI_COLUMNS, pl.String),
        )
        flags = t.group_by("trackId").agg((pl.col("laneChange") != 0).sum().alias("n"))
        ours = steps.filter(pl.col("recording_id") == rec)
        singles = set(flags.filter(pl.col("n") == 1)["trackId"].to_list())
        assert set(ours["track_id"].unique().to_list()) <= singles
        j = ours.join(
            t.with_columns(
                _slot0("latLaneCenterOffset").cast(pl.Float64).alias("off0"),
                _slot0("laneWidth").cast(pl.Float64).alias("w0"),
                _slot0("laneletId").cast(pl.Int64).alias("ll0"),
            ),
            left_on=["track_id", "frame"],
            right_on=["trackId", "frame"],
        )
        assert j.height == ours.height
        np.testing.assert_array_equal(j["x"].to_numpy(), j["xCenter"].to_numpy())
        np.testing.assert_array_equal(j["y"].to_numpy(), j["yCenter"].to_numpy())
        np.testing.assert_allclose(j["speed"].to_numpy(), np.hypot(j["xVelocity"], j["yVelocity"]))
        np.testing.assert_allclose(
            j["heading"].to_numpy(), np.radians(j["heading_right"].to_numpy())
        )
        assert (j["lanelet_id"] == j["ll0"]).all()
        after = j.filter(pl.col("step") >= pl.col("change_step"))
        np.testing.assert_allclose(
            after["target_lane_distance"].to_numpy(), after["off0"].to_numpy(), atol=2e-3
        )
        # Before the change the target centreline is half of both lane widths away.
        before = j.filter(pl.col("step") < pl.col("change_step"))
        side = np.where(before["direction"].to_numpy() == "left", 1.0, -1.0)
        w_target = before.join(
            after.group_by("episode").agg(pl.col("w0").first().alias("wt")), on="episode"
        )["wt"].to_numpy()
        want = before["off0"].to_numpy() - side * 0.5 * (before["w0"].to_numpy() + w_target)
        np.testing.assert_allclose(before["target_lane_distance"].to_numpy(), want, atol=2e-3)
        assert (before["target_lane_distance"].to_numpy() * side < 0).all()
        # The lateral velocity integrates to the change of distance.
        for _, ep in j.group_by("episode"):
            ep = ep.sort("step")
            d = ep["target_lane_distance"].to_numpy()
            v = ep["lateral_velocity"].to_numpy()
            np.testing.assert_allclose(np.diff(d), 0.5 * (v[1:] + v[:-1]) / 25.0, atol=3e-3)
            np.testing.assert_allclose(ep["action_lateral_velocity"].to_numpy()[:-1], v[1:])
        # Gaps are null exactly when there is no neighbour; lateral overlap only before the change.
        assert (j["lead_gap"].is_null() == ~j["has_lead"]).all()
        assert (j["rear_gap"].is_null() == ~j["has_rear"]).all()
        assert (j["lead_gap"].drop_nulls() > 0).all() and (j["rear_gap"].drop_nulls() > 0).all()
        assert not after["lateral_overlap"].any()
        lead_after = after["leadId"].to_numpy() >= 0
        np.testing.assert_array_equal(after["has_lead"].to_numpy(), lead_after)
        np.testing.assert_allclose(
            after["lead_gap"].to_numpy()[lead_after],
            after["leadDHW"].to_numpy()[lead_after],
            atol=2e-3,
        )


def test_episode_metadata_and_provenance(store: Store, exid_root: Path) -> None:
    eps = store.episodes()
    assert (
        set(eps["direction"].to_list()) <= {"left", "right"}
        and "left" in eps["direction"].to_list()
    )
    assert eps["source"][0].startswith("exid/0/track/")
    prov = store.info.provenance
    names = {Path(r["path"]).name for r in prov["inputs"]}
    assert {"00_tracks.csv", "0_synthetic.osm", "1_synthetic.osm"} <= names
    assert len([n for n in names if n.endswith(".osm")]) == 2
    info = json.loads((store.path / "info.json").read_text())
    wanted = {
        "target_lane_distance",
        "lead_gap",
        "rear_gap",
        "lateral_overlap",
        "speed",
        "action_lateral_velocity",
    }
    assert wanted <= {f["name"] for f in info["features"]}
    assert all(f["description"] for f in info["features"])


def test_multi_valued_cells_parse_whatever_the_file_infers(exid_root: Path, tmp_path: Path) -> None:
    root = copy_tree(exid_root, tmp_path / "root")
    path = root / "data" / "00_tracks.csv"
    t = pl.read_csv(path, infer_schema=False)
    # Recording 00 without any ';' (the columns would infer as numbers), recording 01 unchanged.
    t = t.with_columns([_slot0(c).alias(c) for c in MULTI_COLUMNS])
    t.write_csv(path)
    assert pl.read_csv(path).schema["laneletId"] == pl.Int64
    ingest_exid(ExiDIngestParams(str(root / "data")), tmp_path / "a")
    ingest_exid(ExiDIngestParams(str(exid_root / "data")), tmp_path / "b")
    a, b = Store(tmp_path / "a").steps(), Store(tmp_path / "b").steps()
    assert a.equals(b)


def test_bad_exid_inputs(
    exid_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = copy_tree(exid_root, tmp_path / "root")
    path = root / "data" / "01_tracks.csv"
    lines = path.read_text().split("\n")
    cells = lines[9].split(",")
    cells[TRACKS_COLUMNS.index("laneletId")] = "1001;x"
    lines[9] = ",".join(cells)
    path.write_text("\n".join(lines))
    before = sha256_tree(root)
    out = tmp_path / "s"
    assert run(["ingest", "exid", str(root / "data"), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert (
        "01_tracks.csv" in err
        and "line 10" in err
        and f"column {TRACKS_COLUMNS.index('laneletId') + 1}" in err
    )
    assert not out.exists() and sha256_tree(root) == before
    code = run(["ingest", "exid", str(root / "data"), "--out", str(out), "--skip-bad", "--json"])
    assert code == 0
    assert [s["recording"] for s in json.loads(capsys.readouterr().out)["skipped"]] == [1]
    # No map for the location.
    for osm in (root / "maps" / "lanelet2").glob("*.osm"):
        osm.unlink()
    assert run(["ingest", "exid", str(root / "data"), "--out", str(tmp_path / "s2")]) == 1
    assert "0_*.osm" in capsys.readouterr().err


def test_reader_handles_reversed_ways_and_colliding_ids(exid_root: Path) -> None:
    lmap, _ = _map_for(exid_root, 0)
    text = next((exid_root / "maps" / "lanelet2").glob("0_*.osm")).read_text()
    assert 'node id="1"' in text and 'way id="1"' in text
    ll = lmap.lanelets  # type: ignore[attr-defined]
    for lane in ll.values():
        d = lane.centre[-1] - lane.centre[0]
        assert (
            np.dot(lane.left[-1] - lane.left[0], d) > 0
            and np.dot(lane.right[-1] - lane.right[0], d) > 0
        )
        off, _ = project(lane.left, lane.centre)
        assert (off > 0).all()
    assert lmap.left_of[1001] == 1002 and lmap.right_of[1002] == 1001  # type: ignore[attr-defined]
    assert lmap.successors[1001] == [1011] and lmap.predecessors[1011] == [1001]  # type: ignore[attr-defined]
    assert 1020 not in ll and 1021 in ll  # the acceleration lane ends after two lanelets


def test_utm_round_trip() -> None:
    lat, lon = np.array([50.99, 50.5, 51.3]), np.array([6.90, 6.1, 11.7])
    e, n = utm_forward(lat, lon, 32)
    lat2, lon2 = utm_inverse(e, n, 32)
    np.testing.assert_allclose(lat2, lat, atol=1e-10)
    np.testing.assert_allclose(lon2, lon, atol=1e-10)
    assert utm_zone(6.9) == 32
