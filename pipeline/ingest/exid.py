"""`ingest exid`: exiD lane changes into a trajectory store, one episode per lane change.

A track qualifies when it has exactly one frame with a non-zero laneChange flag and the lanelet
before that frame and the lanelet from it are lateral neighbours in the Lanelet2 map (directly,
or through a successor/predecessor when the change happens at a lanelet joint). Its episode runs
from its first frame (in the start lane) to its last (in the target lane), minus the last frame,
whose action (the next frame's value) is unknown.

The target lane is the chain of lanelets made of the side neighbours of the lanelets driven
before the change followed by the lanelets driven after it; its joined centreline gives
`target_lane_distance` (signed, positive when the vehicle is left of it) and the lane direction
for `lateral_velocity`. `lead_gap`/`rear_gap` are bumper gaps along that direction to the
vehicles exiD names as lead/rear in the target lane (leftLeadId/rightLeadId before the change,
leadId after it); `lateral_overlap` says a vehicle is alongside in the target lane. Multi-valued
`;` cells are read as text whatever a file's dtype would infer, and slot 0 is used.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from functools import lru_cache, partial
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from iclpipe import progress
from iclpipe.errors import IclpipeError
from iclpipe.ingest.csv_checks import Column, columns, error_at, float_lists, read_csv_strict
from iclpipe.ingest.exid_format import (
    MULTI_COLUMNS,
    RECORDING_META_COLUMNS,
    TRACKS_COLUMNS,
    TRACKS_META_COLUMNS,
)
from iclpipe.ingest.highd import Converted, check_tracks, ingest_recordings
from iclpipe.ingest.lanelet2 import LaneletMap, project, read_lanelet_map, utm_zone
from iclpipe.ingest.recordings import RecordingFiles, discover
from iclpipe.provenance import file_records
from iclpipe.store import EpisodeColumn, Feature, StoreInfo, write_store
from iclpipe.store.atomic import check_target, input_paths
from iclpipe.workers import parallel_workers

_INT_TRACK_COLS = [
    "recordingId",
    "trackId",
    "frame",
    "trackLifetime",
    "laneChange",
    "leadId",
    "rearId",
    "leftLeadId",
    "leftRearId",
    "rightLeadId",
    "rightRearId",
    "odrRoadId",
    "odrSectionNo",
    "odrLaneId",
]
_kinds: dict[str, Any] = dict.fromkeys(_INT_TRACK_COLS, "int")
_kinds.update(dict.fromkeys(MULTI_COLUMNS, "str"))
TRACKS = [
    Column(c.name, c.kind, nullable=c.name in MULTI_COLUMNS)
    for c in columns(",".join(TRACKS_COLUMNS), _kinds)
]
TRACKS_META = columns(
    ",".join(TRACKS_META_COLUMNS),
    {
        "recordingId": "int",
        "trackId": "int",
        "initialFrame": "int",
        "finalFrame": "int",
        "numFrames": "int",
        "class": "str",
    },
)
RECORDING_META = columns(
    ",".join(RECORDING_META_COLUMNS),
    {
        "recordingId": "int",
        "locationId": "int",
        "weekday": "str",
        "numTracks": "int",
        "numVehicles": "int",
        "numVRUs": "int",
    },
)


@dataclass(frozen=True)
class ExiDIngestParams:
    """Parameters of `iclpipe ingest exid`."""

    data_dir: str = field(metadata={"input": True})
    """Folder with NN_tracks.csv, NN_tracksMeta.csv and NN_recordingMeta.csv."""
    maps_dir: str | None = field(default=None, metadata={"input": True})
    """Folder of Lanelet2 maps `<locationId>_*.osm`; None = data_dir/maps/lanelet2 or data_dir/../maps/lanelet2."""
    recordings: tuple[int, ...] | None = None
    jobs: int = 1
    classes: tuple[str, ...] | None = None
    """Vehicle classes to keep (exiD class names, lowercase); None = all."""
    min_duration: float = 0.0
    skip_bad: bool = False

    def __post_init__(self) -> None:
        if self.jobs < 1:
            raise IclpipeError(f"jobs={self.jobs}", "use --jobs 1 or more")
        if self.min_duration < 0:
            raise IclpipeError(f"min_duration={self.min_duration}", "use a duration >= 0 s")


def _f(name: str, role: str, dtype: str, unit: str, desc: str, nullable: bool = False) -> Feature:
    return Feature(name, role, dtype, unit, desc, nullable)  # type: ignore[arg-type]


FEATURES = [
    _f(
        "target_lane_distance",
        "state",
        "float64",
        "m",
        "signed lateral distance to the target-lane centreline, positive when left of it",
    ),
    _f(
        "lateral_velocity",
        "state",
        "float64",
        "m/s",
        "velocity across the target lane, positive to the left",
    ),
    _f("speed", "state", "float64", "m/s", "speed, hypot(xVelocity, yVelocity)"),
    _f(
        "acceleration",
        "state",
        "float64",
        "m/s^2",
        "longitudinal acceleration in the vehicle frame (lonAcceleration)",
    ),
    _f(
        "lead_gap",
        "state",
        "float64",
        "m",
        "bumper gap to the lead vehicle in the target lane, along the lane; null when none",
        True,
    ),
    _f("has_lead", "state", "bool", "", "a lead vehicle exists in the target lane"),
    _f(
        "rear_gap",
        "state",
        "float64",
        "m",
        "bumper gap to the rear vehicle in the target lane, along the lane; null when none",
        True,
    ),
    _f("has_rear", "state", "bool", "", "a rear vehicle exists in the target lane"),
    _f(
        "lateral_overlap",
        "state",
        "bool",
        "",
        "a vehicle in the target lane is alongside (left/rightAlongsideId on the target side, before the change)",
    ),
    _f(
        "x",
        "state",
        "float64",
        "m",
        "bounding-box centre (xCenter), recording frame (UTM minus origin)",
    ),
    _f("y", "state", "float64", "m", "bounding-box centre (yCenter), recording frame, y up"),
    _f("heading", "state", "float64", "rad", "heading (exiD degrees converted to radians)"),
    _f("action_lateral_velocity", "action", "float64", "m/s", "next frame's lateral_velocity"),
    _f(
        "action_acceleration",
        "action",
        "float64",
        "m/s^2",
        "next frame's longitudinal acceleration",
    ),
    _f("lanelet_id", "context", "int64", "", "laneletId slot 0 (the lanelet the vehicle is on)"),
    _f(
        "lat_lane_center_offset",
        "context",
        "float64",
        "m",
        "latLaneCenterOffset slot 0 (offset from the own lanelet's centreline)",
    ),
    _f("lane_width", "context", "float64", "m", "laneWidth slot 0"),
    _f("frame", "context", "int64", "", "exiD frame number (0-based, 25 Hz)"),
]
EPISODE_COLUMNS = [
    EpisodeColumn("recording_id", "int64", "exiD recording id"),
    EpisodeColumn("track_id", "int64", "exiD track id within the recording"),
    EpisodeColumn("class", "string", "exiD vehicle class (car, van, truck, ...)"),
    EpisodeColumn("direction", "string", "lane change direction: left or right"),
    EpisodeColumn("start_lanelet", "int64", "lanelet before the change"),
    EpisodeColumn("target_lanelet", "int64", "lanelet after the change"),
    EpisodeColumn("change_step", "int64", "step of the episode at which laneChange is flagged"),
]


def maps_folder(params: ExiDIngestParams) -> Path:
    if params.maps_dir is not None:
        folder = Path(params.maps_dir)
        if not folder.is_dir():
            raise IclpipeError(
                f"{folder}: no such maps folder",
                "pass --maps with the folder of <locationId>_*.osm files",
            )
        return folder
    data = Path(params.data_dir)
    for folder in (data / "maps" / "lanelet2", data.parent / "maps" / "lanelet2"):
        if folder.is_dir():
            return folder
    raise IclpipeError(
        f"no Lanelet2 maps next to {data} (looked in maps/lanelet2 and ../maps/lanelet2)",
        "pass --maps with the folder of <locationId>_*.osm files",
    )


def map_file(folder: Path, location: int) -> Path:
    found = sorted(folder.glob(f"{location}_*.osm"))
    if len(found) != 1:
        raise IclpipeError(
            f"{folder}: {len(found)} maps match {location}_*.osm for location {location}",
            "keep exactly one Lanelet2 map per location id in the maps folder",
        )
    return found[0]


@lru_cache(maxsize=8)
def _load_map(path: str, origin: tuple[float, float], zone: int) -> LaneletMap:
    return read_lanelet_map(path, origin, zone)


def _ints(df: pl.DataFrame, name: str, path: Path) -> np.ndarray:
    """Slot 0 of a `;` id column as int64 (-1 when the cell is empty)."""
    k = TRACKS_COLUMNS.index(name) + 1
    first = float_lists(df, name, path, k).list.first().fill_null(-1.0)
    return first.cast(pl.Int64).to_numpy()


def _floats(df: pl.DataFrame, name: str, path: Path) -> np.ndarray:
    k = TRACKS_COLUMNS.index(name) + 1
    return float_lists(df, name, path, k).list.first().fill_null(np.nan).to_numpy()


def _bumper_gap(
    rows: np.ndarray,
    ahead: bool,
    pts: np.ndarray,
    u: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    length_row: np.ndarray,
    own_len: float,
) -> np.ndarray:
    """Bumper gap along the lane direction `u` to the vehicles at `rows` (NaN where -1)."""
    j = np.maximum(rows, 0)
    d = (x[j] - pts[:, 0]) * u[:, 0] + (y[j] - pts[:, 1]) * u[:, 1]
    g = (d if ahead else -d) - 0.5 * (length_row[j] + own_len)
    return np.where(rows >= 0, g, np.nan)


def convert_recording(files: RecordingFiles, params: ExiDIngestParams, maps: Path) -> Converted:
    files.require()
    rm = read_csv_strict(files.recording_meta, RECORDING_META)
    if rm.height != 1:
        raise IclpipeError(
            f"{files.recording_meta}: holds {rm.height} data rows where one is expected",
            "a recordingMeta file has a header and one row",
        )
    rec = rm.row(0, named=True)
    fps = float(rec["frameRate"])
    if fps <= 0:
        raise error_at(
            files.recording_meta, 0, 3, "frameRate", f"{fps} is not positive", "fix the cell"
        )
    meta = read_csv_strict(files.tracks_meta, TRACKS_META)
    tracks = read_csv_strict(files.tracks, TRACKS)
    tracks = check_tracks(tracks, meta, files.tracks, files.tracks_meta, "trackId", "frame")
    mp = map_file(maps, int(rec["locationId"]))
    lmap = _load_map(
        str(mp),
        (float(rec["xUtmOrigin"]), float(rec["yUtmOrigin"])),
        utm_zone(float(rec["lonLocation"])),
    )

    tid = tracks["trackId"].to_numpy()
    frame = tracks["frame"].to_numpy()
    lanelet = _ints(tracks, "laneletId", files.tracks)
    flags = tracks["laneChange"].to_numpy() != 0
    x, y = tracks["xCenter"].to_numpy(), tracks["yCenter"].to_numpy()
    vx, vy = tracks["xVelocity"].to_numpy(), tracks["yVelocity"].to_numpy()
    lon_acc = tracks["lonAcceleration"].to_numpy()
    heading = np.radians(tracks["heading"].to_numpy())
    offset0 = _floats(tracks, "latLaneCenterOffset", files.tracks)
    width0 = _floats(tracks, "laneWidth", files.tracks)
    ids = {
        n: tracks[n].to_numpy()
        for n in ("leadId", "rearId", "leftLeadId", "leftRearId", "rightLeadId", "rightRearId")
    }
    along = {n: _ints(tracks, n, files.tracks) for n in ("leftAlongsideId", "rightAlongsideId")}
    # Row of (track, frame): tracks are grouped and consecutive (checked), so it is arithmetic.
    m_ids = meta["trackId"].to_numpy()
    m_first = meta["initialFrame"].to_numpy()
    m_n = meta["numFrames"].to_numpy()
    starts = np.flatnonzero(np.concatenate([[True], tid[1:] != tid[:-1]]))
    start_of = dict(zip(tid[starts].tolist(), starts.tolist(), strict=True))
    first_of = dict(zip(m_ids.tolist(), m_first.tolist(), strict=True))
    n_of = dict(zip(m_ids.tolist(), m_n.tolist(), strict=True))
    length_of = dict(zip(m_ids.tolist(), meta["length"].to_list(), strict=True))
    length_row = np.array([length_of[int(t)] for t in tid[starts]]).repeat(
        np.diff(np.append(starts, tid.size))
    )
    cls_of = dict(zip(m_ids.tolist(), meta["class"].str.to_lowercase().to_list(), strict=True))
    keep_cls = None if params.classes is None else {c.lower() for c in params.classes}

    def rows_of(other: np.ndarray, frames: np.ndarray, name: str, at: np.ndarray) -> np.ndarray:
        """Row indices of vehicles `other` at `frames` (-1 where other == -1)."""
        out = np.full(other.size, -1)
        for k in np.flatnonzero(other >= 0):
            o = int(other[k])
            f = int(frames[k])
            if o not in start_of or not first_of[o] <= f < first_of[o] + n_of[o]:
                r = int(at[k])
                raise error_at(
                    files.tracks,
                    r,
                    TRACKS_COLUMNS.index(name) + 1,
                    name,
                    f"track {o} is not in the recording at frame {f}",
                    "neighbour ids must name tracks present in the same frame",
                )
            out[k] = start_of[o] + f - first_of[o]
        return out

    steps: list[pl.DataFrame] = []
    episodes: list[dict[str, Any]] = []
    counts = np.diff(np.append(starts, tid.size))
    for s0, n in zip(starts.tolist(), counts.tolist(), strict=True):
        sl = slice(s0, s0 + n)
        track = int(tid[s0])
        if n < 2 or (keep_cls is not None and cls_of[track] not in keep_cls):
            continue
        fl = np.flatnonzero(flags[sl])
        if fl.size != 1 or fl[0] == 0:
            continue
        c = int(fl[0])
        a_ll, b_ll = int(lanelet[s0 + c - 1]), int(lanelet[s0 + c])
        if a_ll not in lmap.lanelets or b_ll not in lmap.lanelets:
            continue
        if b_ll in lmap.side_neighbours(a_ll, +1):
            side = 1
        elif b_ll in lmap.side_neighbours(a_ll, -1):
            side = -1
        else:
            continue  # not a change between adjacent lanes
        if (n - 1) / fps < params.min_duration:
            continue
        table = lmap.left_of if side > 0 else lmap.right_of
        chain: list[int] = []
        for ll in lanelet[s0 : s0 + c].tolist():
            if ll in table and table[ll] not in chain:
                chain.append(table[ll])
        for ll in lanelet[s0 + c : s0 + n].tolist():
            if ll in lmap.lanelets and ll not in chain:
                chain.append(ll)
        line = lmap.polyline(chain)
        pts = np.column_stack([x[sl], y[sl]])
        dist, u = project(pts, line)
        lat_v = -vx[sl] * u[:, 1] + vy[sl] * u[:, 0]
        before = np.arange(n) < c
        prefix = "left" if side > 0 else "right"
        rows = np.arange(s0, s0 + n)
        lead = np.where(before, ids[f"{prefix}LeadId"][sl], ids["leadId"][sl])
        rear = np.where(before, ids[f"{prefix}RearId"][sl], ids["rearId"][sl])
        lead_rows = rows_of(lead, frame[sl], f"{prefix}LeadId", rows)
        rear_rows = rows_of(rear, frame[sl], f"{prefix}RearId", rows)
        lead_gap = _bumper_gap(lead_rows, True, pts, u, x, y, length_row, length_of[track])
        rear_gap = _bumper_gap(rear_rows, False, pts, u, x, y, length_row, length_of[track])
        overlap = before & (along[f"{prefix}AlongsideId"][sl] >= 0)
        ep = pl.DataFrame(
            {
                "step": np.arange(n),
                "t": np.arange(n) / fps,
                "target_lane_distance": dist,
                "lateral_velocity": lat_v,
                "speed": np.hypot(vx[sl], vy[sl]),
                "acceleration": lon_acc[sl],
                "lead_gap": lead_gap,
                "has_lead": lead_rows >= 0,
                "rear_gap": rear_gap,
                "has_rear": rear_rows >= 0,
                "lateral_overlap": overlap,
                "x": x[sl],
                "y": y[sl],
                "heading": heading[sl],
                "action_lateral_velocity": np.append(lat_v[1:], np.nan),
                "action_acceleration": np.append(lon_acc[sl][1:], np.nan),
                "lanelet_id": lanelet[sl],
                "lat_lane_center_offset": offset0[sl],
                "lane_width": width0[sl],
                "frame": frame[sl],
            }
        ).head(n - 1)
        ep = ep.with_columns(pl.col("lead_gap", "rear_gap").fill_nan(None))
        e = len(episodes)
        steps.append(
            ep.with_columns(
                pl.lit(e, pl.Int64).alias("episode"),
                pl.lit(False).alias("terminated"),
                (pl.col("step") == n - 2).alias("truncated"),
            )
        )
        episodes.append(
            {
                "episode": e,
                "source": f"exid/{files.recording}/track/{track}",
                "recording_id": files.recording,
                "track_id": track,
                "class": cls_of[track],
                "direction": "left" if side > 0 else "right",
                "start_lanelet": a_ll,
                "target_lanelet": b_ll,
                "change_step": c,
            }
        )
    order = ["episode", "step", "t", *[f.name for f in FEATURES], "terminated", "truncated"]
    if steps:
        all_steps = pl.concat(steps).select(order)
        ep_df = pl.DataFrame(episodes)
    else:
        all_steps = pl.DataFrame()
        ep_df = pl.DataFrame({"episode": []})
    return Converted(files.recording, all_steps, ep_df, file_records([*files.paths(), mp]))


def ingest_exid(params: ExiDIngestParams, out: Path, *, force: bool = False) -> StoreInfo:
    """Write the store at `out` from the exiD recordings in `params.data_dir`."""
    files = discover(Path(params.data_dir), params.recordings, "exiD")
    maps = maps_folder(params)
    # Refused before any recording is read (the maps found are an input too).
    check_target(out, replace=force, kind="store", inputs=[*input_paths(params), maps])
    inputs: list[dict[str, Any]] = []
    skipped: list[dict[str, Any]] = []
    # The writer keeps these list objects in its provenance and serialises them at the end.
    provenance = {
        "source_kind": "exid",
        "inputs": inputs,
        "parameters": asdict(params),
        "skipped": skipped,
    }
    with progress.task("ingest exiD", len(files), "recordings") as bar:
        batches = ingest_recordings(
            files,
            partial(convert_recording, params=params, maps=maps),
            parallel_workers(params.jobs),
            params.skip_bad,
            inputs,
            skipped,
            bar,
        )
        return write_store(
            out,
            batches,
            features=FEATURES,
            provenance=provenance,
            has_reward=False,
            has_cost=False,
            episode_columns=EPISODE_COLUMNS,
            force=force,
        )
