from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from iclpipe.cli.app import run
from iclpipe.demos.traffic import Road, TrafficParams, lane_neighbours, simulate
from iclpipe.errors import IclpipeError


def test_traffic_has_no_overlaps_and_keeps_its_time_gap() -> None:
    road = Road((0.0, 3.8, 7.6, 11.4), 400.0)
    p = TrafficParams(n_vehicles=60, flow=1.2, time_gap=1.4)
    tr = simulate([road], p, np.random.default_rng(4))
    assert np.unique(tr.vehicle).size == 60
    assert (tr.v >= 0).all() and np.isfinite(tr.s).all()
    lane = np.clip(np.searchsorted(np.asarray(road.boundaries), tr.d, side="right") - 1, 0, 2)
    length = tr.drivers.length[tr.vehicle]
    nb = lane_neighbours(tr.step, lane, tr.s, length, lane)
    has = nb.ahead >= 0
    j = nb.ahead[has]
    gap = tr.s[j] - length[j] / 2 - tr.s[has] - length[has] / 2
    assert gap.min() > 0.0
    # Close followers (IDM interaction range) keep roughly the desired time gap T.
    close = gap < 60.0
    thw = gap[close] / tr.v[has][close]
    assert np.quantile(thw, 0.05) > 0.6 * p.time_gap
    # Lane changes happen and follow a smooth lateral profile.
    assert (np.abs(tr.vd) > 0).mean() > 0.01 and np.abs(tr.vd).max() < 3.0


def test_lane_neighbours_finds_alongside_and_skips_self() -> None:
    frame = np.zeros(4, dtype=np.int64)
    lane = np.array([0, 0, 1, 1])
    s = np.array([10.0, 30.0, 12.0, 50.0])
    length = np.array([4.0, 4.0, 4.0, 4.0])
    own = lane_neighbours(frame, lane, s, length, lane)
    assert own.ahead.tolist() == [1, -1, 3, -1] and own.behind.tolist() == [-1, 0, -1, 2]
    left = lane_neighbours(frame, lane, s, length, np.array([1, 1, -1, -1]))
    assert (
        left.alongside[0, 0] == 2
        and left.ahead[0] == 3
        and left.ahead[1] == 3
        and left.behind[1] == 2
    )


def test_bad_params_raise() -> None:
    with pytest.raises(IclpipeError):
        TrafficParams(n_vehicles=0)
    with pytest.raises(IclpipeError):
        Road((0.0, 3.0, 2.0), 100.0)


def test_synth_commands(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "hd"
    assert (
        run(
            [
                "synth",
                "highd",
                "--out",
                str(out),
                "--count",
                "2",
                "--vehicles",
                "5",
                "--seed",
                "2",
                "--json",
            ]
        )
        == 0
    )
    summary = json.loads(capsys.readouterr().out)
    assert [r["id"] for r in summary["recordings"]] == [1, 2]
    assert (out / "02_tracks.csv").is_file()
    assert run(["synth", "highd", "--out", str(out), "--vehicles", "5"]) == 1
    platoons = tmp_path / "platoons"
    assert (
        run(
            [
                "synth",
                "highd",
                "--out",
                str(platoons),
                "--vehicles",
                "20",
                "--first-recording",
                "3",
                "--flow",
                "2",
                "--truck-speed",
                "20",
                "0",
                "--car-speed",
                "30",
                "0",
                "--trucks-in-every-lane",
                "--no-lane-changes",
                "--json",
            ]
        )
        == 0
    )
    capsys.readouterr()
    drivers = pl.read_csv(platoons / "03_drivers.csv")
    assert set(drivers["v0"].to_list()) <= {20.0, 30.0}
    assert (pl.read_csv(platoons / "03_tracksMeta.csv")["numLaneChanges"] == 0).all()
    manifest = json.loads((platoons / "synthetic.json").read_text())["parameters"]
    assert manifest["lane_changes"] is False and manifest["trucks_in_every_lane"] is True
    assert run(["synth", "highd", "--out", str(tmp_path / "bad"), "--truck-speed", "-1", "1"]) == 1
    ex = tmp_path / "ex"
    assert run(["synth", "exid", "--out", str(ex), "--vehicles", "6", "--time-gap", "1.1"]) == 0
    assert (ex / "data" / "00_tracks.csv").is_file() and (
        ex / "maps" / "lanelet2" / "0_synthetic.osm"
    ).is_file()
    assert (pl.read_csv(ex / "data" / "00_drivers.csv")["T"] == 1.1).all()
    store = tmp_path / "st"
    assert (
        run(["ingest", "highd", str(out), "--out", str(store), "--jobs", "1", "--classes", "car"])
        == 0
    )
