"""Synthetic exiD recordings with a matching Lanelet2 map, in the official file formats.

The location is a straight motorway (heading set per location) with `main_lanes` through lanes
and an acceleration lane on the right that ends halfway: vehicles entering on it must merge
(MOBIL with a mandatory bias), others change lanes at will, so every recording has lane
changes. The road is cut into four 100 m lanelets per lane. Files: `data/NN_tracks.csv`
(39 columns), `data/NN_tracksMeta.csv`, `data/NN_recordingMeta.csv`, `data/NN_drivers.csv`
(IDM parameters, not an official file) and `maps/lanelet2/<locationId>_synthetic.osm`.

Conventions written here (and read back by the ingest): ids and frames 0-based; xCenter/yCenter
are the box centre in UTM minus (xUtmOrigin, yUtmOrigin), y up; heading in degrees [0, 360);
latLaneCenterOffset positive to the left of the lanelet centreline; neighbour ids -1 = none;
leadDV = ego speed - lead speed, -1000 without a lead (leadDHW/leadTHW/leadTTC -1 then, leadTTC
also -1 when not closing in); where the body overlaps a second lanelet, laneletId,
latLaneCenterOffset, laneWidth, lonLaneletPos and laneletLength list both, `;`-joined, own
lanelet first; several alongside vehicles are `;`-joined too; floats have 4 decimals.
"""

from __future__ import annotations

import json
import math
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
from iclpipe.ingest.exid_format import (
    RECORDING_META_COLUMNS,
    TRACKS_COLUMNS,
    TRACKS_META_COLUMNS,
)
from iclpipe.ingest.lanelet2 import utm_forward, utm_inverse, utm_zone
from iclpipe.provenance import code_version
from iclpipe.store.atomic import atomic_dir

FRAME_RATE = 25
_SEGMENT = 100.0
_SEGMENTS = 4
_ACCEL_SEGMENTS = 2
_WEEKDAYS = ("monday", "tuesday", "wednesday", "thursday", "friday", "saturday", "sunday")


@dataclass(frozen=True)
class ExiDSynthParams:
    """What `iclpipe synth exid` writes."""

    recordings: int = 1
    vehicles: int = 40
    seed: int = 0
    first_recording: int = 0
    locations: int = 2
    """Recordings cycle over this many locations (one map each)."""
    main_lanes: int = 3
    time_gap: float = 1.5
    time_gap_spread: float = 0.0
    truck_share: float = 0.15
    ramp_share: float = 0.35
    """Share of vehicles entering on the acceleration lane."""
    flow: float = 0.8

    def __post_init__(self) -> None:
        if self.recordings < 1 or self.vehicles < 1 or self.locations < 1:
            raise IclpipeError(
                f"recordings={self.recordings}, vehicles={self.vehicles}, locations={self.locations}",
                "each must be >= 1",
            )
        if self.first_recording < 0 or self.first_recording + self.recordings - 1 > 99:
            raise IclpipeError(
                "recording ids must stay within 0..99", "exiD file names have two digits"
            )
        if not 2 <= self.main_lanes <= 4:
            raise IclpipeError(f"main_lanes={self.main_lanes}", "use 2 to 4 through lanes")
        if not 0.0 < self.ramp_share < 1.0:
            raise IclpipeError(f"ramp_share={self.ramp_share}", "use a share in (0, 1)")


@dataclass(frozen=True)
class Site:
    """Geometry of one synthetic location."""

    location: int
    boundaries: np.ndarray
    """Lateral lane edges (m) from the outer edge of the acceleration lane, leftwards."""
    heading: float
    """Road direction (rad) in the recording frame."""
    start: tuple[float, float]
    lat: float
    lon: float
    zone: int
    origin: tuple[float, float]

    @property
    def n_lanes(self) -> int:
        return len(self.boundaries) - 1

    def xy(self, s: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c, sn = math.cos(self.heading), math.sin(self.heading)
        return self.start[0] + s * c - d * sn, self.start[1] + s * sn + d * c

    def lanelet_id(self, lane: np.ndarray, seg: np.ndarray) -> np.ndarray:
        return 1000 + 10 * np.asarray(seg) + np.asarray(lane)

    def lane_exists(self, lane: np.ndarray, seg: np.ndarray) -> np.ndarray:
        return (lane >= 0) & (lane < self.n_lanes) & ((lane > 0) | (seg < _ACCEL_SEGMENTS))


def site(location: int, main_lanes: int) -> Site:
    """The fixed geometry of a location (independent of the seed, like a real site)."""
    widths = [3.5] + [3.75 - 0.05 * ((location + k) % 3) for k in range(main_lanes)]
    bounds = np.round(np.concatenate([[0.0], np.cumsum(widths)]), 4)
    lat, lon = 50.9907 + 0.013 * location, 6.9001 + 0.021 * location
    zone = utm_zone(lon)
    e, n = utm_forward(np.array([lat]), np.array([lon]), zone)
    origin = (round(float(e[0]) - 200.0, 1), round(float(n[0]) + 150.0, 1))
    return Site(
        location,
        bounds,
        math.radians(25.0 + 40.0 * location),
        (40.0, -220.0),
        lat,
        lon,
        zone,
        origin,
    )


def write_map(path: Path, st: Site) -> None:
    """A Lanelet2 OSM file for the site: shared boundary ways, four lanelets per lane."""
    samples = np.arange(0.0, _SEGMENTS * _SEGMENT + 1e-9, 25.0)
    per_seg = round(_SEGMENT / 25.0)
    node_id: dict[tuple[int, int], int] = {}
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        '<osm version="0.6" generator="iclpipe synth exid">',
    ]
    for b in range(st.n_lanes + 1):
        for m, s in enumerate(samples):
            if b == 0 and s > _ACCEL_SEGMENTS * _SEGMENT + 1e-9:
                continue
            x, y = st.xy(np.array([s]), np.array([st.boundaries[b]]))
            lat, lon = utm_inverse(x + st.origin[0], y + st.origin[1], st.zone)
            nid = len(node_id) + 1
            node_id[(b, m)] = nid
            lines.append(
                f'  <node id="{nid}" visible="true" version="1" lat="{lat[0]:.11f}" lon="{lon[0]:.11f}"/>'
            )
    # Way ids restart at 1: node and way ids collide on purpose, as they may in real maps.
    way_id: dict[tuple[int, int], int] = {}
    for b in range(st.n_lanes + 1):
        for k in range(_SEGMENTS):
            if b == 0 and k >= _ACCEL_SEGMENTS:
                continue
            wid = len(way_id) + 1
            way_id[(b, k)] = wid
            refs = [node_id[(b, m)] for m in range(k * per_seg, (k + 1) * per_seg + 1)]
            if b % 2 == 1:
                refs = refs[::-1]  # stored against the driving direction; readers must cope
            outer = b == 0 or b == st.n_lanes or (b == 1 and k >= _ACCEL_SEGMENTS)
            lines.append(f'  <way id="{wid}" visible="true" version="1">')
            lines += [f'    <nd ref="{r}"/>' for r in refs]
            lines.append('    <tag k="type" v="line_thin"/>')
            lines.append(f'    <tag k="subtype" v="{"solid" if outer else "dashed"}"/>')
            lines.append("  </way>")
    for k in range(_SEGMENTS):
        for lane in range(st.n_lanes):
            if not bool(st.lane_exists(np.array(lane), np.array(k))):
                continue
            rid = int(st.lanelet_id(np.array(lane), np.array(k)))
            lines.append(f'  <relation id="{rid}" visible="true" version="1">')
            lines.append(f'    <member type="way" role="left" ref="{way_id[(lane + 1, k)]}"/>')
            lines.append(f'    <member type="way" role="right" ref="{way_id[(lane, k)]}"/>')
            for key, value in (
                ("type", "lanelet"),
                ("subtype", "highway"),
                ("location", "nonurban"),
                ("one_way", "yes"),
                ("speed_limit", "130"),
            ):
                lines.append(f'    <tag k="{key}" v="{value}"/>')
            lines.append("  </relation>")
    lines.append("</osm>")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def _f4(x: np.ndarray) -> np.ndarray:
    out = np.round(np.asarray(x, dtype=float), 4)
    out[out == 0.0] = 0.0
    return out


def _text(values: np.ndarray, fmt: str) -> pl.Series:
    """Values as text: `%d` for ids, `%.4f` for floats (fixed 4 decimals, vectorised)."""
    if fmt == "%d":
        return pl.Series(np.asarray(values, dtype=np.int64)).cast(pl.String)
    scaled = np.rint(np.asarray(values, dtype=float) * 1e4).astype(np.int64)
    df = pl.DataFrame({"v": scaled})
    return df.select(
        pl.format(
            "{}{}.{}",
            pl.when(pl.col("v") < 0).then(pl.lit("-")).otherwise(pl.lit("")),
            (pl.col("v").abs() // 10000).cast(pl.String),
            (pl.col("v").abs() % 10000).cast(pl.String).str.zfill(4),
        )
    ).to_series()


def _join(slots: list[tuple[np.ndarray, np.ndarray]], fmt: str) -> pl.Series:
    """`;`-join per row the values of the slots whose mask is set (slot 0 always is)."""
    parts = [_text(slots[0][1], fmt)]
    for mask, values in slots[1:]:
        text = _text(values, fmt)
        parts.append(
            pl.select(
                pl.when(pl.Series(mask)).then(pl.lit(";") + text).otherwise(pl.lit(""))
            ).to_series()
        )
    return pl.select(pl.concat_str(parts)).to_series()


def recording_tables(rec_id: int, p: ExiDSynthParams) -> dict[str, Any]:
    rng = np.random.default_rng([p.seed, rec_id, 7])
    location = (rec_id - p.first_recording) % p.locations
    st = site(location, p.main_lanes)
    n = st.n_lanes
    acc_end = _ACCEL_SEGMENTS * _SEGMENT
    car_w = (p.ramp_share, *((1.0 - p.ramp_share) / (n - 1) for _ in range(n - 1)))
    truck_w = (p.ramp_share, 1.0 - p.ramp_share) + (0.0,) * (n - 2)
    road = Road(
        tuple(float(b) for b in st.boundaries),
        _SEGMENTS * _SEGMENT,
        lane_ends=(acc_end,) + (None,) * (n - 1),
        car_lane_weights=car_w,
        truck_lane_weights=truck_w,
        truck_lanes=min(3, n),
    )
    tp = TrafficParams(
        n_vehicles=p.vehicles,
        flow=p.flow,
        truck_share=p.truck_share,
        time_gap=p.time_gap,
        time_gap_spread=p.time_gap_spread,
    )
    tr = simulate([road], tp, rng)
    tables = _tables(rec_id, st, tr)
    tables["site"] = st
    return tables


def _tables(rec_id: int, st: Site, tr: Trajectories) -> dict[str, Any]:
    dr, veh = tr.drivers, tr.vehicle
    first = np.full(dr.road.size, np.iinfo(np.int64).max)
    np.minimum.at(first, veh, tr.step)
    seen = np.unique(veh)
    order = seen[np.lexsort((seen, first[seen]))]
    tid_of = np.zeros(dr.road.size, dtype=np.int64)
    tid_of[order] = np.arange(order.size)
    tid = tid_of[veh]
    length, width = dr.length[veh], dr.width[veh]
    b = st.boundaries
    seg = np.clip((tr.s // _SEGMENT).astype(np.int64), 0, _SEGMENTS - 1)
    lane = np.clip(np.searchsorted(b, tr.d, side="right") - 1, 0, st.n_lanes - 1)
    lane = np.where(st.lane_exists(lane, seg), lane, 1)
    centre = 0.5 * (b[:-1] + b[1:])
    lane_w = np.diff(b)
    x, y = st.xy(tr.s, tr.d)
    c, sn = math.cos(st.heading), math.sin(st.heading)
    vx, vy = tr.v * c - tr.vd * sn, tr.v * sn + tr.vd * c
    ax, ay = tr.a * c - tr.ad * sn, tr.a * sn + tr.ad * c
    hdg = np.arctan2(vy, vx)
    hx, hy = np.cos(hdg), np.sin(hdg)
    frame = tr.step
    new_track = np.concatenate([[True], tid[1:] != tid[:-1]])
    start_idx = np.maximum.accumulate(np.where(new_track, np.arange(tid.size), 0))
    speed = np.hypot(vx, vy)
    step_len = speed / FRAME_RATE
    before = np.cumsum(step_len) - step_len  # distance driven before this row, over all rows
    dist = before - before[start_idx]

    glane = lane
    own = lane_neighbours(frame, glane, tr.s, length, glane)
    left = lane_neighbours(
        frame, glane, tr.s, length, np.where(lane + 1 < st.n_lanes, lane + 1, -1)
    )
    right = lane_neighbours(frame, glane, tr.s, length, np.where(lane - 1 >= 0, lane - 1, -1))

    def ids(rows: np.ndarray) -> np.ndarray:
        return np.where(rows >= 0, tid[np.maximum(rows, 0)], -1)

    def along(nb: Any) -> pl.Series:
        cols = nb.alongside
        slots = [(cols[:, 0] >= 0, ids(cols[:, 0]))]
        slots += [(cols[:, k] >= 0, ids(cols[:, k])) for k in range(1, cols.shape[1])]
        return _join(slots, "%d")

    lead = own.ahead
    has_lead = lead >= 0
    lj = np.maximum(lead, 0)
    gap = tr.s[lj] - length[lj] / 2 - tr.s - length / 2
    dv = tr.v - tr.v[lj]
    lead_dhw = np.where(has_lead, gap, -1.0)
    lead_dv = np.where(has_lead, dv, -1000.0)
    lead_thw = np.where(has_lead & (tr.v > 0), gap / np.maximum(tr.v, 1e-9), -1.0)
    lead_ttc = np.where(has_lead & (dv > 0), gap / np.maximum(dv, 1e-9), -1.0)

    # Lanelets the body overlaps besides its own: left first, then right.
    ov_left = (tr.d + width / 2 > b[np.minimum(lane + 1, st.n_lanes)]) & st.lane_exists(
        lane + 1, seg
    )
    ov_right = (tr.d - width / 2 < b[lane]) & st.lane_exists(lane - 1, seg)
    ll, lr = np.minimum(lane + 1, st.n_lanes - 1), np.maximum(lane - 1, 0)
    lon_pos = tr.s - seg * _SEGMENT

    def multi(own_v: np.ndarray, left_v: np.ndarray, right_v: np.ndarray, fmt: str) -> pl.Series:
        return _join(
            [(np.ones(own_v.size, bool), own_v), (ov_left, left_v), (ov_right, right_v)], fmt
        )

    lane_change = np.concatenate([[0], (lane[1:] != lane[:-1]) & ~new_track[1:]]).astype(np.int64)
    seg_len = np.full(tid.size, _SEGMENT)
    tracks = pl.DataFrame(
        {
            "recordingId": np.full(tid.size, rec_id),
            "trackId": tid,
            "frame": frame,
            "trackLifetime": frame - frame[start_idx],
            "xCenter": _f4(x),
            "yCenter": _f4(y),
            "heading": _f4(np.degrees(hdg) % 360.0),
            "width": _f4(width),
            "length": _f4(length),
            "xVelocity": _f4(vx),
            "yVelocity": _f4(vy),
            "xAcceleration": _f4(ax),
            "yAcceleration": _f4(ay),
            "lonVelocity": _f4(speed),
            "latVelocity": _f4(np.zeros(tid.size)),
            "lonAcceleration": _f4(ax * hx + ay * hy),
            "latAcceleration": _f4(-ax * hy + ay * hx),
            "traveledDistance": _f4(dist),
            "latLaneCenterOffset": multi(
                _f4(tr.d - centre[lane]), _f4(tr.d - centre[ll]), _f4(tr.d - centre[lr]), "%.4f"
            ),
            "laneWidth": multi(_f4(lane_w[lane]), _f4(lane_w[ll]), _f4(lane_w[lr]), "%.4f"),
            "laneletId": multi(
                st.lanelet_id(lane, seg), st.lanelet_id(ll, seg), st.lanelet_id(lr, seg), "%d"
            ),
            "laneChange": lane_change,
            "lonLaneletPos": multi(_f4(lon_pos), _f4(lon_pos), _f4(lon_pos), "%.4f"),
            "laneletLength": multi(seg_len, seg_len, seg_len, "%.4f"),
            "leadDHW": _f4(lead_dhw),
            "leadDV": _f4(lead_dv),
            "leadTHW": _f4(lead_thw),
            "leadTTC": _f4(lead_ttc),
            "leadId": ids(lead),
            "rearId": ids(own.behind),
            "leftLeadId": ids(left.ahead),
            "leftRearId": ids(left.behind),
            "leftAlongsideId": along(left),
            "rightLeadId": ids(right.ahead),
            "rightRearId": ids(right.behind),
            "rightAlongsideId": along(right),
            "odrRoadId": np.ones(tid.size, dtype=np.int64),
            "odrSectionNo": seg,
            "odrLaneId": -(st.n_lanes - lane),
        }
    ).sort(["trackId", "frame"])
    truck = dr.cls[order] == TRUCK
    cls = np.where(truck, "truck", np.where(dr.length[order] > 5.0, "van", "car"))
    meta = (
        tracks.group_by("trackId", maintain_order=True)
        .agg(
            pl.col("frame").min().alias("initialFrame"),
            pl.col("frame").max().alias("finalFrame"),
            pl.len().cast(pl.Int64).alias("numFrames"),
            pl.col("width").first(),
            pl.col("length").first(),
        )
        .sort("trackId")
        .with_columns(pl.lit(rec_id, pl.Int64).alias("recordingId"), pl.Series("class", cls))
        .select(TRACKS_META_COLUMNS)
    )
    n_frames = int(frame.max()) + 1
    rng = np.random.default_rng([rec_id, 11])
    rec_meta = {
        "recordingId": str(rec_id),
        "locationId": str(st.location),
        "frameRate": str(FRAME_RATE),
        "speedLimit": f"{130 / 3.6:.4f}",
        "weekday": _WEEKDAYS[int(rng.integers(0, 7))],
        "startTime": str(int(rng.integers(7, 19))),
        "duration": f"{n_frames / FRAME_RATE:.4f}",
        "numTracks": str(order.size),
        "numVehicles": str(order.size),
        "numVRUs": "0",
        "latLocation": f"{st.lat:.4f}",
        "lonLocation": f"{st.lon:.4f}",
        "xUtmOrigin": f"{st.origin[0]:.4f}",
        "yUtmOrigin": f"{st.origin[1]:.4f}",
        "orthoPxToMeter": repr(0.1 + 2.27e-15),
    }
    drivers = pl.DataFrame(
        {
            "trackId": np.arange(order.size),
            "class": cls,
            "v0": np.round(dr.v0[order], 4),
            "T": np.round(dr.T[order], 4),
            "aMax": np.round(dr.a_max[order], 4),
            "b": np.round(dr.b[order], 4),
            "s0": np.round(dr.s0[order], 4),
        }
    )
    return {"tracks": tracks, "tracks_meta": meta, "recording_meta": rec_meta, "drivers": drivers}


def write_recording(data: Path, rec_id: int, tables: dict[str, Any]) -> list[Path]:
    stem = f"{rec_id:02d}"
    paths = [
        data / f"{stem}_{name}.csv" for name in ("tracks", "tracksMeta", "recordingMeta", "drivers")
    ]
    tables["tracks"].select(TRACKS_COLUMNS).write_csv(paths[0], float_precision=4)
    tables["tracks_meta"].write_csv(paths[1], float_precision=4)
    rm = tables["recording_meta"]
    with open(paths[2], "w", encoding="utf-8", newline="\n") as f:
        f.write(",".join(RECORDING_META_COLUMNS) + "\n")
        f.write(",".join(rm[c] for c in RECORDING_META_COLUMNS) + "\n")
    tables["drivers"].write_csv(paths[3], float_precision=4)
    return paths


def synth_exid(params: ExiDSynthParams, out: Path, *, force: bool = False) -> dict[str, Any]:
    """Write synthetic exiD recordings (out/data) and their maps (out/maps/lanelet2)."""
    out = Path(out)
    summary: dict[str, Any] = {"format": "exiD", "out": str(out), "recordings": []}
    with atomic_dir(out, replace=force, kind="synthetic") as tmp:
        data = tmp / "data"
        maps = tmp / "maps" / "lanelet2"
        data.mkdir()
        maps.mkdir(parents=True)
        written: set[int] = set()
        for k in range(params.recordings):
            rec_id = params.first_recording + k
            tables = recording_tables(rec_id, params)
            st: Site = tables["site"]
            if st.location not in written:
                write_map(maps / f"{st.location}_synthetic.osm", st)
                written.add(st.location)
            write_recording(data, rec_id, tables)
            changes = int((tables["tracks"]["laneChange"] != 0).sum())
            summary["recordings"].append(
                {
                    "id": rec_id,
                    "tracks": tables["tracks_meta"].height,
                    "rows": tables["tracks"].height,
                    "lane_changes": changes,
                }
            )
        manifest = {
            "generator": "iclpipe synth exid",
            "code_version": code_version(),
            "parameters": asdict(params),
            "note": "IDM/MOBIL traffic with an acceleration lane; per-track IDM parameters in data/NN_drivers.csv",
        }
        (tmp / "synthetic.json").write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    return summary
