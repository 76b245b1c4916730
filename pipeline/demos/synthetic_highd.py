"""Synthetic highD recordings, byte-compatible with the official CSV format.

Each recording is one run of the IDM/MOBIL model (`iclpipe.demos.traffic`) on two
carriageways: direction 1 (upper lanes, driving towards -x) and direction 2 (lower lanes,
towards +x). The files follow the official layout of the highD dataset's format description
exactly (datasets/README.md lists the files): `NN_recordingMeta.csv`, `NN_tracksMeta.csv`,
`NN_tracks.csv`, 1-based ids and frames, bounding-box upper-left corners in image axes
(y down), floats with 2 decimals, durations like `9.015600e+02`, month text like `09.2017`,
`;`-joined lane markings and 0 as the "no vehicle" sentinel. Neighbour ids, dhw, thw and ttc
are computed from the simulated vehicles in the frame.

One extra file per recording, `NN_drivers.csv`, holds each track's IDM parameters (the time
gap `T` above all) so later work can check that a learned constraint recovers them; the
official files never mention it, so ingest ignores it.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from iclpipe.demos.traffic import (
    TRUCK,
    Road,
    TrafficParams,
    Trajectories,
    lane_neighbours,
    simulate,
)
from iclpipe.errors import IclpipeError
from iclpipe.ingest.highd_format import (
    RECORDING_META_COLUMNS,
    TRACKS_COLUMNS,
    TRACKS_META_COLUMNS,
)
from iclpipe.provenance import code_version
from iclpipe.store.atomic import atomic_dir

FRAME_RATE = 25
_WEEKDAYS = ("Mon", "Tue", "Wed", "Thu", "Fri", "Sat", "Sun")


@dataclass(frozen=True)
class HighDSynthParams:
    """What `iclpipe synth highd` writes."""

    recordings: int = 1
    vehicles: int = 60
    """Vehicles per recording (all are recorded as tracks)."""
    seed: int = 0
    first_recording: int = 1
    lanes_per_direction: int = 3
    time_gap: float = 1.5
    """IDM desired time gap T (s) of every driver (see `time_gap_spread`)."""
    time_gap_spread: float = 0.0
    truck_share: float = 0.2
    flow: float = 1.0
    """Vehicles per second over both directions."""
    car_speed: tuple[float, float] = TrafficParams.car_speed
    """Mean and sd of cars' desired speed v0 (m/s); a low mean makes a congested recording."""
    truck_speed: tuple[float, float] = TrafficParams.truck_speed
    """Mean and sd of trucks' desired speed v0 (m/s)."""
    trucks_in_every_lane: bool = False
    """Trucks enter every lane with equal weight (default: mostly the rightmost lane). With
    slow trucks this holds cars to the trucks' pace in every lane: congested traffic."""
    lane_changes: bool = True
    """False: no vehicle changes lanes. With slow trucks in every lane this makes platoons of
    fast-wanting cars held at the trucks' speed, which keep s0 + v T (times a small free-road
    factor) behind their leaders and are never cut in on: the clearest data for the time gap."""

    def __post_init__(self) -> None:
        if self.recordings < 1 or self.vehicles < 1:
            raise IclpipeError(
                f"recordings={self.recordings}, vehicles={self.vehicles}: both must be >= 1",
                "ask for at least one recording with at least one vehicle",
            )
        if not self.first_recording >= 1 or self.first_recording + self.recordings - 1 > 99:
            raise IclpipeError(
                f"recording ids {self.first_recording}..{self.first_recording + self.recordings - 1}"
                " leave 1..99",
                "highD file names carry two-digit recording ids",
            )
        if self.lanes_per_direction not in (2, 3):
            raise IclpipeError(
                f"lanes_per_direction={self.lanes_per_direction}",
                "highD carriageways have 2 or 3 lanes",
            )
        for name in ("car_speed", "truck_speed"):
            value = tuple(float(v) for v in getattr(self, name))
            object.__setattr__(self, name, value)
            if len(value) != 2 or not (value[0] > 0 and value[1] >= 0):
                raise IclpipeError(
                    f"{name}={value}", "give (mean, sd) in m/s with mean > 0 and sd >= 0"
                )


def _r2(x: np.ndarray) -> np.ndarray:
    """Round to the file's 2 decimals without ever writing -0.00."""
    out = np.round(np.asarray(x, dtype=float), 2)
    out[out == 0.0] = 0.0
    return out


def _markings(rng: np.random.Generator, n_lanes: int, start: float) -> np.ndarray:
    widths = rng.uniform(3.75, 4.15, n_lanes)
    return np.round(start + np.concatenate([[0.0], np.cumsum(widths)]), 2)


def recording_rows(rec_id: int, p: HighDSynthParams) -> dict[str, Any]:
    """Simulate one recording and return its three tables plus driver parameters."""
    rng = np.random.default_rng([p.seed, rec_id])
    n = p.lanes_per_direction
    upper = _markings(rng, n, float(np.round(rng.uniform(7.5, 9.0), 2)))
    lower = _markings(rng, n, float(np.round(upper[-1] + rng.uniform(4.0, 5.0), 2)))
    length = float(np.round(rng.uniform(400.0, 420.0), 1))
    car_w = (0.3, 0.4, 0.3) if n == 3 else (0.5, 0.5)
    truck_w = (0.85, 0.15, 0.0) if n == 3 else (0.9, 0.1)
    lanes: dict[str, Any] = {"car_lane_weights": car_w, "truck_lane_weights": truck_w}
    if p.trucks_in_every_lane:
        # Trucks enter like cars, and every lane is open to them (the model's rule keeps them
        # out of the left lane).
        lanes.update(truck_lane_weights=car_w, truck_lanes=n)
    roads = [
        # direction 1 (upper): outer edge is the top marking, d grows with image y
        Road(tuple(upper - upper[0]), length, **lanes),
        # direction 2 (lower): outer edge is the bottom marking, d grows against image y
        Road(tuple(lower[-1] - lower[::-1]), length, **lanes),
    ]
    tp = TrafficParams(
        n_vehicles=p.vehicles,
        flow=p.flow,
        truck_share=p.truck_share,
        time_gap=p.time_gap,
        time_gap_spread=p.time_gap_spread,
        car_speed=p.car_speed,
        truck_speed=p.truck_speed,
        lane_changes=p.lane_changes,
    )
    tr = simulate(roads, tp, rng)
    return _tables(rec_id, tr, roads, upper, lower, rng)


def _tables(
    rec_id: int,
    tr: Trajectories,
    roads: list[Road],
    upper: np.ndarray,
    lower: np.ndarray,
    rng: np.random.Generator,
) -> dict[str, Any]:
    dr = tr.drivers
    veh = tr.vehicle
    road = dr.road[veh]
    direction = road + 1  # road 0 = direction 1 (upper), road 1 = direction 2 (lower)
    sign = np.where(direction == 2, 1.0, -1.0)
    length_m, width_m = dr.length[veh], dr.width[veh]
    sec_len = roads[0].length
    # Track ids in order of appearance, as in the official files.
    first_step = np.full(dr.road.size, np.iinfo(np.int64).max)
    np.minimum.at(first_step, veh, tr.step)
    seen = np.unique(veh)
    order = seen[np.lexsort((seen, first_step[seen]))]
    track_id = np.zeros(dr.road.size, dtype=np.int64)
    track_id[order] = np.arange(1, order.size + 1)
    tid = track_id[veh]

    xc = np.where(direction == 2, tr.s, sec_len - tr.s)
    yc = np.where(direction == 1, upper[0] + tr.d, lower[-1] - tr.d)
    bounds = [np.asarray(r.boundaries) for r in roads]
    lane_idx = np.empty(veh.size, dtype=np.int64)
    for r in (0, 1):
        m = road == r
        lane_idx[m] = np.clip(
            np.searchsorted(bounds[r], tr.d[m], side="right") - 1, 0, roads[r].n_lanes - 1
        )
    n_up, n_low = roads[0].n_lanes, roads[1].n_lanes
    lane_id = np.where(direction == 1, 2 + lane_idx, n_up + 2 + n_low - lane_idx)

    frame = tr.step + 1
    glane = road * 8 + lane_idx
    n_lanes_row = np.where(road == 0, n_up, n_low)
    own = lane_neighbours(frame, glane, tr.s, length_m, glane)
    left = lane_neighbours(
        frame, glane, tr.s, length_m, np.where(lane_idx + 1 < n_lanes_row, glane + 1, -1)
    )
    right = lane_neighbours(frame, glane, tr.s, length_m, np.where(lane_idx > 0, glane - 1, -1))

    def ids(rows: np.ndarray) -> np.ndarray:
        return np.where(rows >= 0, tid[np.maximum(rows, 0)], 0)

    pre = own.ahead
    has_pre = pre >= 0
    pj = np.maximum(pre, 0)
    x_vel = _r2(sign * tr.v)
    dhw = np.where(has_pre, tr.s[pj] - length_m[pj] / 2 - tr.s - length_m / 2, 0.0)
    thw = np.where(has_pre & (tr.v > 0), dhw / np.maximum(tr.v, 1e-9), 0.0)
    closing = tr.v - tr.v[pj]
    ttc = np.where(has_pre & (closing > 0), dhw / np.maximum(closing, 1e-9), 0.0)
    tracks = pl.DataFrame(
        {
            "frame": frame,
            "id": tid,
            "x": _r2(xc - length_m / 2),
            "y": _r2(yc - width_m / 2),
            "width": _r2(length_m),
            "height": _r2(width_m),
            "xVelocity": x_vel,
            "yVelocity": _r2(np.where(direction == 1, tr.vd, -tr.vd)),
            "xAcceleration": _r2(sign * tr.a),
            "yAcceleration": _r2(np.where(direction == 1, tr.ad, -tr.ad)),
            "frontSightDistance": _r2(np.maximum(sec_len - tr.s - length_m / 2, 0.0)),
            "backSightDistance": _r2(np.maximum(tr.s - length_m / 2, 0.0)),
            "dhw": _r2(dhw),
            "thw": _r2(thw),
            "ttc": _r2(ttc),
            "precedingXVelocity": np.where(has_pre, x_vel[pj], 0.0),
            "precedingId": ids(pre),
            "followingId": ids(own.behind),
            "leftPrecedingId": ids(left.ahead),
            "leftAlongsideId": ids(left.alongside[:, 0]),
            "leftFollowingId": ids(left.behind),
            "rightPrecedingId": ids(right.ahead),
            "rightAlongsideId": ids(right.alongside[:, 0]),
            "rightFollowingId": ids(right.behind),
            "laneId": lane_id,
        }
    ).sort(["id", "frame"])
    meta = _tracks_meta(tracks, dr, order)
    n_frames = int(frame.max())
    is_truck = dr.cls[order] == TRUCK
    speed_limit = float(rng.choice([-1.0, 33.33, 36.11]))
    hour, minute = int(rng.integers(7, 18)), int(rng.integers(0, 60))
    rec_meta = {
        "id": str(rec_id),
        "frameRate": str(FRAME_RATE),
        "locationId": str(int(rng.integers(1, 7))),
        "speedLimit": f"{speed_limit:.2f}",
        "month": f"{int(rng.integers(9, 13)):02d}.2017",
        "weekDay": _WEEKDAYS[int(rng.integers(0, 7))],
        "startTime": f"{hour:02d}:{minute:02d}",
        "duration": f"{n_frames / FRAME_RATE:.6e}",
        "totalDrivenDistance": f"{float(meta['traveledDistance'].sum()):.6e}",
        "totalDrivenTime": f"{float(meta['numFrames'].sum()) / FRAME_RATE:.6e}",
        "numVehicles": str(order.size),
        "numCars": str(int((~is_truck).sum())),
        "numTrucks": str(int(is_truck.sum())),
        "upperLaneMarkings": ";".join(f"{m:.2f}" for m in upper),
        "lowerLaneMarkings": ";".join(f"{m:.2f}" for m in lower),
    }
    drivers = pl.DataFrame(
        {
            "id": np.arange(1, order.size + 1),
            "class": np.where(is_truck, "Truck", "Car"),
            "v0": np.round(dr.v0[order], 4),
            "T": np.round(dr.T[order], 4),
            "aMax": np.round(dr.a_max[order], 4),
            "b": np.round(dr.b[order], 4),
            "s0": np.round(dr.s0[order], 4),
        }
    )
    return {"tracks": tracks, "tracks_meta": meta, "recording_meta": rec_meta, "drivers": drivers}


def _tracks_meta(tracks: pl.DataFrame, dr: Any, order: np.ndarray) -> pl.DataFrame:
    cls = np.where(dr.cls[order] == TRUCK, "Truck", "Car")
    agg = tracks.group_by("id", maintain_order=True).agg(
        pl.col("width").first(),
        pl.col("height").first(),
        pl.col("frame").min().alias("initialFrame"),
        pl.col("frame").max().alias("finalFrame"),
        pl.len().cast(pl.Int64).alias("numFrames"),
        (pl.col("x").last() - pl.col("x").first()).abs().alias("traveledDistance"),
        pl.col("xVelocity").abs().min().alias("minXVelocity"),
        pl.col("xVelocity").abs().max().alias("maxXVelocity"),
        pl.col("xVelocity").abs().mean().alias("meanXVelocity"),
        pl.col("dhw").filter(pl.col("precedingId") > 0).min().alias("minDHW"),
        pl.col("thw")
        .filter((pl.col("precedingId") > 0) & (pl.col("thw") > 0))
        .min()
        .alias("minTHW"),
        pl.col("ttc")
        .filter((pl.col("precedingId") > 0) & (pl.col("ttc") > 0))
        .min()
        .alias("minTTC"),
        (pl.col("laneId").diff().fill_null(0) != 0).sum().cast(pl.Int64).alias("numLaneChanges"),
    )
    agg = agg.with_columns(
        pl.Series("class", cls), pl.Series("drivingDirection", dr.road[order] + 1)
    ).sort("id")
    floats = [
        "traveledDistance",
        "minXVelocity",
        "maxXVelocity",
        "meanXVelocity",
        "minDHW",
        "minTHW",
        "minTTC",
    ]
    agg = agg.with_columns(
        [pl.col(c).fill_null(-1.0).round(2).cast(pl.Float64) for c in floats]
        + [pl.col("drivingDirection").cast(pl.Int64)]
    )
    return agg.select(TRACKS_META_COLUMNS)


def write_recording(folder: Path, rec_id: int, tables: dict[str, Any]) -> list[Path]:
    """Write one recording's files into `folder`; returns the paths written."""
    stem = f"{rec_id:02d}"
    paths = {
        "tracks": folder / f"{stem}_tracks.csv",
        "tracks_meta": folder / f"{stem}_tracksMeta.csv",
        "recording_meta": folder / f"{stem}_recordingMeta.csv",
        "drivers": folder / f"{stem}_drivers.csv",
    }
    tables["tracks"].select(TRACKS_COLUMNS).write_csv(paths["tracks"], float_precision=2)
    tables["tracks_meta"].write_csv(paths["tracks_meta"], float_precision=2)
    rm = tables["recording_meta"]
    with open(paths["recording_meta"], "w", encoding="utf-8", newline="\n") as f:
        f.write(",".join(RECORDING_META_COLUMNS) + "\n")
        f.write(",".join(rm[c] for c in RECORDING_META_COLUMNS) + "\n")
    tables["drivers"].write_csv(paths["drivers"], float_precision=4)
    return list(paths.values())


def synth_highd(params: HighDSynthParams, out: Path, *, force: bool = False) -> dict[str, Any]:
    """Write `params.recordings` synthetic highD recordings into the folder `out`."""
    out = Path(out)
    summary: dict[str, Any] = {"format": "highD", "out": str(out), "recordings": []}
    with atomic_dir(out, replace=force, kind="synthetic") as tmp:
        for k in range(params.recordings):
            rec_id = params.first_recording + k
            tables = recording_rows(rec_id, params)
            write_recording(tmp, rec_id, tables)
            summary["recordings"].append(
                {
                    "id": rec_id,
                    "tracks": tables["tracks_meta"].height,
                    "rows": tables["tracks"].height,
                }
            )
        manifest = {
            "generator": "iclpipe synth highd",
            "code_version": code_version(),
            "parameters": asdict(params),
            "note": "IDM/MOBIL traffic; per-track IDM parameters in NN_drivers.csv",
        }
        (tmp / "synthetic.json").write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    return summary
