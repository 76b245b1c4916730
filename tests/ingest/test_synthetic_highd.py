from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from driving_data import HIGHD, highd_dir_fixture  # noqa: F401

from iclpipe.demos.synthetic_highd import HighDSynthParams, synth_highd
from iclpipe.errors import IclpipeError
from iclpipe.ingest.highd_format import (
    RECORDING_META_COLUMNS,
    TRACKS_COLUMNS,
    TRACKS_META_COLUMNS,
)

# Two recordingMeta rows in the layout of the published highD dataset (datasets/README.md); "..."
# elides totalDrivenDistance and totalDrivenTime.
REAL_META_ROWS = [
    "3,25,2,-1.00,09.2017,Tue,09:54,1.011520e+03,...,914,685,229,8.53;12.49;16.33,21.02;24.98;28.82",
    "17,25,5,-1.00,09.2017,Fri,09:35,9.119200e+02,...,977,793,184,7.68;11.89;15.73,20.53;24.50;28.46",
]
INT = re.compile(r"^-?\d+$")
DEC2 = re.compile(r"^-?\d+\.\d{2}$")


def shape(cell: str) -> str:
    """A token class for a CSV cell, to compare synthetic rows with real ones."""
    for name, pattern in (
        ("int", r"-?\d+"),
        ("dec2", r"-?\d+\.\d{2}"),
        ("month", r"\d{2}\.\d{4}"),
        ("sci", r"\d\.\d{6}e[+-]\d{2}"),
        ("hhmm", r"\d{2}:\d{2}"),
        ("day", r"Mon|Tue|Wed|Thu|Fri|Sat|Sun"),
        ("list2", r"\d+\.\d{2}(;\d+\.\d{2})+"),
    ):
        if re.fullmatch(pattern, cell):
            return name
    return f"other:{cell}"


def test_recording_meta_matches_the_real_rows_shape(highd_dir: Path) -> None:
    lines = (highd_dir / "01_recordingMeta.csv").read_text().splitlines()
    assert lines[0] == ",".join(RECORDING_META_COLUMNS)
    assert len(lines) == 2
    synth = lines[1].split(",")
    for real in REAL_META_ROWS:
        head, tail = real.split(",...,")
        real_cells = head.split(",") + tail.split(",")
        ours = synth[:8] + synth[10:]
        assert [shape(c) for c in ours] == [shape(c) for c in real_cells]
    # The elided pair is written like duration.
    assert shape(synth[8]) == shape(synth[9]) == "sci"
    assert shape(synth[3]) == "dec2"


def test_tracks_files_format(highd_dir: Path) -> None:
    text = (highd_dir / "01_tracks.csv").read_text()
    assert text.endswith("\n") and "\r" not in text
    lines = text.splitlines()
    assert lines[0] == ",".join(TRACKS_COLUMNS)
    ints = {"frame", "id", "laneId"} | {c for c in TRACKS_COLUMNS if c.endswith("Id")}
    for line in lines[1:400]:
        cells = line.split(",")
        assert len(cells) == 25
        for name, cell in zip(TRACKS_COLUMNS, cells, strict=True):
            assert (INT if name in ints else DEC2).match(cell), (name, cell)
            assert cell != "-0.00"
    meta_lines = (highd_dir / "01_tracksMeta.csv").read_text().splitlines()
    assert meta_lines[0] == ",".join(TRACKS_META_COLUMNS)
    for line in meta_lines[1:]:
        cells = dict(zip(TRACKS_META_COLUMNS, line.split(","), strict=True))
        assert cells["class"] in ("Car", "Truck")
        assert cells["drivingDirection"] in ("1", "2")
        for k in (
            "width",
            "height",
            "traveledDistance",
            "minXVelocity",
            "minDHW",
            "minTHW",
            "minTTC",
        ):
            assert DEC2.match(cells[k]), (k, cells[k])


def test_ids_frames_and_counts(highd_dir: Path) -> None:
    tracks = pl.read_csv(highd_dir / "01_tracks.csv")
    meta = pl.read_csv(highd_dir / "01_tracksMeta.csv")
    rec = pl.read_csv(highd_dir / "01_recordingMeta.csv", infer_schema=False)
    assert meta["id"].to_list() == list(range(1, HIGHD.vehicles + 1))
    assert tracks["frame"].min() == 1
    assert int(rec["numVehicles"][0]) == meta.height
    assert int(rec["numCars"][0]) + int(rec["numTrucks"][0]) == meta.height
    got = tracks.group_by("id").agg(
        pl.len().alias("n"), pl.col("frame").min().alias("f0"), pl.col("frame").max().alias("f1")
    )
    j = meta.join(got, on="id")
    assert (j["numFrames"] == j["n"]).all()
    assert (j["initialFrame"] == j["f0"]).all() and (j["finalFrame"] == j["f1"]).all()
    assert (j["numFrames"] == j["finalFrame"] - j["initialFrame"] + 1).all()
    # Both carriageways, both classes and some lane changes.
    assert set(meta["drivingDirection"].to_list()) == {1, 2}
    assert set(meta["class"].to_list()) == {"Car", "Truck"}
    assert meta["numLaneChanges"].sum() > 0
    # Direction 1 drives towards -x, direction 2 towards +x.
    d = tracks.join(meta.select("id", "drivingDirection"), on="id")
    assert (d.filter(pl.col("drivingDirection") == 1)["xVelocity"] < 0).all()
    assert (d.filter(pl.col("drivingDirection") == 2)["xVelocity"] > 0).all()


def test_neighbours_and_headways_come_from_the_vehicles(highd_dir: Path) -> None:
    tracks = pl.read_csv(highd_dir / "02_tracks.csv")
    meta = pl.read_csv(highd_dir / "02_tracksMeta.csv").select("id", "drivingDirection")
    df = tracks.join(meta, on="id")
    other = df.select(
        "frame",
        pl.col("id").alias("precedingId"),
        pl.col("x").alias("px"),
        pl.col("width").alias("pw"),
        pl.col("laneId").alias("plane"),
        pl.col("xVelocity").alias("pv"),
    )
    with_pre = df.filter(pl.col("precedingId") > 0).join(
        other, on=["frame", "precedingId"], how="left"
    )
    assert with_pre["px"].null_count() == 0, "precedingId names a vehicle absent from the frame"
    assert (with_pre["plane"] == with_pre["laneId"]).all()
    gap = (
        pl.when(pl.col("drivingDirection") == 2)
        .then(pl.col("px") - pl.col("x") - pl.col("width"))
        .otherwise(pl.col("x") - pl.col("px") - pl.col("pw"))
    )
    err = with_pre.select((gap - pl.col("dhw")).abs().max()).item()
    assert err < 0.03
    assert (with_pre["dhw"] > 0).all(), "a simulated vehicle overlaps its leader"
    assert (with_pre["precedingXVelocity"] == with_pre["pv"]).all()
    thw = with_pre.select(
        (pl.col("dhw") / pl.col("xVelocity").abs() - pl.col("thw")).abs().max()
    ).item()
    assert thw < 0.01
    none = df.filter(pl.col("precedingId") == 0)
    assert (none["dhw"] == 0).all() and (none["thw"] == 0).all() and (none["ttc"] == 0).all()
    # Left/right neighbours are in the adjacent lane (left = towards the median).
    left = df.filter(pl.col("leftPrecedingId") > 0).join(
        other.rename({"precedingId": "leftPrecedingId"}), on=["frame", "leftPrecedingId"]
    )
    step = pl.when(pl.col("drivingDirection") == 1).then(1).otherwise(-1)
    assert left.height > 0
    assert (left["plane"] == left["laneId"] + left.select(step).to_series()).all()


def test_lane_ids_match_the_markings(highd_dir: Path) -> None:
    rec = pl.read_csv(highd_dir / "01_recordingMeta.csv", infer_schema=False).row(0, named=True)
    upper = [float(v) for v in rec["upperLaneMarkings"].split(";")]
    lower = [float(v) for v in rec["lowerLaneMarkings"].split(";")]
    tracks = pl.read_csv(highd_dir / "01_tracks.csv")
    yc = (tracks["y"] + tracks["height"] / 2).to_numpy()
    marks = np.array(upper + lower)
    # laneId k covers (marks[k-2], marks[k-1]) in the highD numbering over both carriageways;
    # rounding to 2 decimals may move a centre that sits on a marking across it.
    lane = np.searchsorted(marks, yc) + 1
    assert np.mean(lane == tracks["laneId"].to_numpy()) > 0.999


def test_driver_time_gap_is_recorded(tmp_path: Path) -> None:
    p = HighDSynthParams(recordings=1, vehicles=8, seed=1, time_gap=1.2)
    synth_highd(p, tmp_path / "r")
    drivers = pl.read_csv(tmp_path / "r" / "01_drivers.csv")
    assert drivers.height == 8 and (drivers["T"] == 1.2).all()
    assert "time_gap" in (tmp_path / "r" / "synthetic.json").read_text()


def test_desired_speeds_of_cars_and_trucks(tmp_path: Path) -> None:
    p = HighDSynthParams(
        recordings=1,
        vehicles=40,
        seed=2,
        truck_share=0.5,
        car_speed=(22.0, 0.0),
        truck_speed=(20.0, 0.0),
    )
    synth_highd(p, tmp_path / "r")
    drivers = pl.read_csv(tmp_path / "r" / "01_drivers.csv")
    trucks = drivers.filter(pl.col("class") == "Truck")
    assert trucks.height > 5 and (trucks["v0"] == 20.0).all()
    assert (drivers.filter(pl.col("class") == "Car")["v0"] == 22.0).all()
    # Trucks keep to the right-hand lanes unless asked to enter every lane.
    tracks = pl.read_csv(tmp_path / "r" / "01_tracks.csv").join(
        drivers.select("id", "class"), on="id"
    )
    meta = pl.read_csv(tmp_path / "r" / "01_tracksMeta.csv")
    spread = HighDSynthParams(**{**p.__dict__, "trucks_in_every_lane": True})
    synth_highd(spread, tmp_path / "every")
    every = pl.read_csv(tmp_path / "every" / "01_tracks.csv").join(
        pl.read_csv(tmp_path / "every" / "01_drivers.csv").select("id", "class"), on="id"
    )
    lanes = [t.filter(pl.col("class") == "Truck")["laneId"].n_unique() for t in (tracks, every)]
    assert lanes[1] > lanes[0] and meta.height == 40
    for name in ("car_speed", "truck_speed"):
        with pytest.raises(IclpipeError, match=name):
            HighDSynthParams(**{name: (-1.0, 1.0)})  # type: ignore[arg-type]


def test_same_seed_same_bytes(tmp_path: Path) -> None:
    p = HighDSynthParams(recordings=1, vehicles=6, seed=9)
    synth_highd(p, tmp_path / "a")
    synth_highd(p, tmp_path / "b")
    synth_highd(HighDSynthParams(recordings=1, vehicles=6, seed=10), tmp_path / "c")
    for name in ("01_tracks.csv", "01_tracksMeta.csv", "01_recordingMeta.csv"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    assert (tmp_path / "a" / "01_tracks.csv").read_bytes() != (
        tmp_path / "c" / "01_tracks.csv"
    ).read_bytes()


def test_without_lane_changes_cars_keep_the_time_gap_behind_slow_trucks(tmp_path: Path) -> None:
    base = HighDSynthParams(
        recordings=1,
        vehicles=60,
        seed=4,
        flow=2.0,
        truck_speed=(20.0, 0.5),
        trucks_in_every_lane=True,
    )
    synth_highd(base, tmp_path / "mobil")
    synth_highd(HighDSynthParams(**{**base.__dict__, "lane_changes": False}), tmp_path / "idm")
    meta = {k: pl.read_csv(tmp_path / k / "01_tracksMeta.csv") for k in ("mobil", "idm")}
    assert meta["mobil"]["numLaneChanges"].sum() > 0
    assert meta["idm"]["numLaneChanges"].sum() == 0
    # Cars held at the trucks' pace follow at s0 + v T over a small free-road factor
    # 1 / sqrt(1 - (v / v0)^4): never below T, and close to it.
    tracks = pl.read_csv(tmp_path / "idm" / "01_tracks.csv").filter(
        (pl.col("precedingId") > 0) & ((pl.col("xVelocity").abs() - 20.0).abs() < 1.0)
    )
    thw = tracks["thw"].to_numpy()
    assert thw.size > 500
    assert thw.min() >= base.time_gap and np.median(thw) < 1.25 * base.time_gap
