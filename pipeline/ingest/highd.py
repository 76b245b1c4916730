"""`ingest highd`: highD recordings into a trajectory store, one episode per vehicle track.

Transforms (each is checked row by row against the CSV in tests/ingest/test_highd.py):
- positions are bounding-box centres: x + width/2, y + height/2 (highD `width` is the length);
- both driving directions travel towards +x in a right-handed frame with y to the driver's left:
  direction 2 (lower lanes) keeps x and negates image y, direction 1 (upper lanes) negates x and
  keeps image y; velocities and accelerations change sign with their axis;
- `lane` counts drivable lanes from the outer (right) lane, 0-based, from the lane markings;
- the sentinels 0 (dhw, thw, ttc, precedingXVelocity, precedingId) become nulls with the
  presence flag `has_front`; thw and ttc of 0 or less (invalid) are null too;
- actions are the next frame's acceleration and lateral velocity, so a policy maps state_t to
  action_t. The last frame of a track has no next frame and is dropped: an episode has
  numFrames - 1 steps, its last step is `truncated` (the vehicle left the recorded section).

With `--jobs 1` each recording's tracks.csv streams through in chunks of whole tracks
(`iclpipe.ingest.highd_tracks`) in three overlapping stages (`_stream_recordings`): reading,
parsing and checking; converting into batches of about BATCH_ROWS steps; writing the store. The
provenance hash of tracks.csv runs on a thread of its own. This needs tracks.csv grouped by track
in increasing id order, as the official files are; a file that is not is reported (line and
column) rather than sorted.
"""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Callable, Generator, Iterable, Iterator
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from iclpipe import progress
from iclpipe.errors import IclpipeError
from iclpipe.ingest.csv_checks import (
    CsvChunks,
    columns,
    error_at,
    float_lists,
    read_csv_strict,
)
from iclpipe.ingest.highd_format import (
    RECORDING_META_COLUMNS,
    TRACKS_COLUMNS,
    TRACKS_META_COLUMNS,
)
from iclpipe.ingest.highd_tracks import (
    Runs,
    TrackChecker,
    TrackTable,
    check_meta,
    convert_inputs,
    convert_tracks,
    track_table,
    whole_tracks,
)
from iclpipe.ingest.recordings import (
    BackgroundHash,
    Failed,
    RecordingFiles,
    discover,
    ordered_map,
    prefetch,
    skipped_entry,
)
from iclpipe.provenance import file_records
from iclpipe.store import EpisodeColumn, Feature, StoreBatch, StoreInfo, write_store
from iclpipe.store.atomic import check_target, input_paths
from iclpipe.workers import parallel_workers

_INT_TRACK_COLS = [
    "frame",
    "id",
    "precedingId",
    "followingId",
    "leftPrecedingId",
    "leftAlongsideId",
    "leftFollowingId",
    "rightPrecedingId",
    "rightAlongsideId",
    "rightFollowingId",
    "laneId",
]
TRACKS = columns(",".join(TRACKS_COLUMNS), dict.fromkeys(_INT_TRACK_COLS, "int"))
TRACKS_META = columns(
    ",".join(TRACKS_META_COLUMNS),
    {
        "id": "int",
        "initialFrame": "int",
        "finalFrame": "int",
        "numFrames": "int",
        "class": "str",
        "drivingDirection": "int",
        "numLaneChanges": "int",
    },
)
RECORDING_META = columns(
    ",".join(RECORDING_META_COLUMNS),
    {
        "id": "int",
        "locationId": "int",
        "month": "str",
        "weekDay": "str",
        "startTime": "str",
        "numVehicles": "int",
        "numCars": "int",
        "numTrucks": "int",
        "upperLaneMarkings": "str",
        "lowerLaneMarkings": "str",
    },
)
CLASSES = ("car", "truck")
CHUNK_BYTES = 2 << 20
"""Bytes of tracks.csv parsed at a time (about 18k rows). Every chunk pays polars' fixed cost
per read_csv call and the conversion's per-call costs, so larger chunks take less CPU time; but
peak RSS grows with the chunk (chunks being parsed, converted and written at once, and the
allocators' per-thread arenas). 2 MiB balances the two (benchmarks/ingest_highd.py; CHANGELOG)."""
BATCH_ROWS = 16 * 1024
"""Steps per store batch when streaming (also the Parquet row-group size): a batch is written
once this many steps are pending, so with CHUNK_BYTES of about 18k rows each chunk is one batch
and no batch waits for a second chunk (which would hold two chunks' memory at once)."""


@dataclass(frozen=True)
class HighDIngestParams:
    """Parameters of `iclpipe ingest highd`."""

    data_dir: str = field(metadata={"input": True})
    """Folder with NN_tracks.csv, NN_tracksMeta.csv and NN_recordingMeta.csv."""
    recordings: tuple[int, ...] | None = None
    """Recording ids to ingest; None = every recording in data_dir."""
    jobs: int = 1
    classes: tuple[str, ...] = CLASSES
    min_duration: float = 0.0
    """Drop tracks shorter than this (s)."""
    skip_bad: bool = False
    """Skip recordings with bad input (listed in provenance) instead of failing."""

    def __post_init__(self) -> None:
        if self.jobs < 1:
            raise IclpipeError(f"jobs={self.jobs}", "use --jobs 1 or more")
        bad = [c for c in self.classes if c.lower() not in CLASSES]
        if bad or not self.classes:
            raise IclpipeError(
                f"classes {list(self.classes)}: unknown {bad or 'none given'}",
                f"use a subset of {', '.join(CLASSES)}",
            )
        if self.min_duration < 0:
            raise IclpipeError(f"min_duration={self.min_duration}", "use a duration >= 0 s")


def _feature(
    name: str, role: str, dtype: str, unit: str, desc: str, nullable: bool = False
) -> Feature:
    return Feature(name, role, dtype, unit, desc, nullable)  # type: ignore[arg-type]


FEATURES = [
    _feature(
        "x",
        "state",
        "float64",
        "m",
        "bounding-box centre along the road, increasing in the driving direction",
    ),
    _feature(
        "y",
        "state",
        "float64",
        "m",
        "bounding-box centre across the road, positive to the driver's left",
    ),
    _feature("speed", "state", "float64", "m/s", "speed, hypot(xVelocity, yVelocity)"),
    _feature(
        "acceleration",
        "state",
        "float64",
        "m/s^2",
        "signed longitudinal acceleration (xAcceleration in the driving direction)",
    ),
    _feature(
        "lateral_velocity",
        "state",
        "float64",
        "m/s",
        "velocity across the road, positive to the driver's left",
    ),
    _feature(
        "lane",
        "state",
        "int64",
        "",
        "lane index from the outer (right) lane, 0-based, from laneId and the lane markings",
    ),
    _feature(
        "gap_front",
        "state",
        "float64",
        "m",
        "bumper-to-bumper gap to the preceding vehicle (dhw); null when there is none",
        True,
    ),
    _feature(
        "has_front",
        "state",
        "bool",
        "",
        "a preceding vehicle exists in the lane (precedingId != 0)",
    ),
    _feature(
        "front_speed",
        "state",
        "float64",
        "m/s",
        "preceding vehicle's velocity in the driving direction; null when there is none",
        True,
    ),
    _feature(
        "relative_speed",
        "state",
        "float64",
        "m/s",
        "front_speed minus own velocity in the driving direction (negative = closing in); null when no preceding vehicle",
        True,
    ),
    _feature(
        "time_headway",
        "state",
        "float64",
        "s",
        "time headway thw; null when no preceding vehicle or not positive",
        True,
    ),
    _feature(
        "time_to_collision",
        "state",
        "float64",
        "s",
        "time to collision ttc; null when no preceding vehicle or invalid (not positive)",
        True,
    ),
    _feature(
        "action_acceleration",
        "action",
        "float64",
        "m/s^2",
        "next frame's signed longitudinal acceleration",
    ),
    _feature(
        "action_lateral_velocity",
        "action",
        "float64",
        "m/s",
        "next frame's lateral velocity (positive to the left)",
    ),
    _feature(
        "lane_id",
        "context",
        "int64",
        "",
        "highD laneId as in the file (1-based over both carriageways)",
    ),
    _feature("frame", "context", "int64", "", "highD frame number (1-based, 25 Hz)"),
]
EPISODE_COLUMNS = [
    EpisodeColumn("recording_id", "int64", "highD recording id"),
    EpisodeColumn("track_id", "int64", "highD track id within the recording"),
    EpisodeColumn("class", "string", "vehicle class: car or truck"),
    EpisodeColumn(
        "driving_direction",
        "int64",
        "highD drivingDirection: 1 upper lanes (towards -x), 2 lower lanes (towards +x)",
    ),
    EpisodeColumn("vehicle_length", "float64", "vehicle length in m (tracksMeta 'width')"),
    EpisodeColumn("vehicle_width", "float64", "vehicle width in m (tracksMeta 'height')"),
]


def parse_recording_meta(path: Path) -> dict[str, Any]:
    """The one row of NN_recordingMeta.csv with typed values (month stays text, -1 limit -> None)."""
    df = read_csv_strict(path, RECORDING_META)
    if df.height != 1:
        raise IclpipeError(
            f"{path}: holds {df.height} data rows where exactly one is expected",
            "a recordingMeta file has a header and one row",
        )
    row = df.row(0, named=True)
    marks = {}
    for name in ("upperLaneMarkings", "lowerLaneMarkings"):
        k = RECORDING_META_COLUMNS.index(name) + 1
        values = float_lists(df, name, path, k)[0]
        if values is None or len(values) < 2:
            raise error_at(
                path, 0, k, name, f"{row[name]!r} needs at least two markings", "fix the cell"
            )
        marks[name] = [float(v) for v in values]
    if row["frameRate"] <= 0:
        raise error_at(
            path, 0, 2, "frameRate", f"{row['frameRate']} is not positive", "fix the cell"
        )
    return {
        "id": int(row["id"]),
        "frame_rate": float(row["frameRate"]),
        "location_id": int(row["locationId"]),
        "speed_limit": None if row["speedLimit"] < 0 else float(row["speedLimit"]),
        "month": row["month"],
        "weekday": row["weekDay"],
        "start_time": row["startTime"],
        "duration": float(row["duration"]),
        "total_driven_distance": float(row["totalDrivenDistance"]),
        "total_driven_time": float(row["totalDrivenTime"]),
        "num_vehicles": int(row["numVehicles"]),
        "num_cars": int(row["numCars"]),
        "num_trucks": int(row["numTrucks"]),
        "upper_lane_markings": marks["upperLaneMarkings"],
        "lower_lane_markings": marks["lowerLaneMarkings"],
    }


def check_tracks(
    tracks: pl.DataFrame,
    meta: pl.DataFrame,
    tracks_path: Path,
    meta_path: Path,
    id_col: str,
    frame_col: str,
) -> pl.DataFrame:
    """Consistency of a whole tracks frame with tracksMeta; returns tracks grouped by id (file order kept).

    Used by exiD (highD streams its tracks through `iclpipe.ingest.highd_tracks`): ids present
    in the meta, frames consecutive within a track, each track's first frame and number of rows
    as the meta says.
    """
    if tracks.height == 0:
        raise IclpipeError(
            f"{tracks_path}: the recording is empty (no data rows)",
            "copy the file again or leave the recording out with --recordings",
        )
    check_meta(meta, meta_path, id_col)
    meta_cols = meta.columns
    mid = meta[id_col]
    cols = tracks.columns
    unknown = (~tracks[id_col].is_in(mid.implode())).arg_true()
    if unknown.len():
        r = int(unknown[0])
        raise error_at(
            tracks_path,
            r,
            cols.index(id_col) + 1,
            id_col,
            f"track {tracks[id_col][r]} is not in {meta_path.name}",
            "the tracks and tracksMeta files must come from the same recording",
        )
    ids = tracks[id_col].to_numpy()
    if np.any(ids[1:] < ids[:-1]):
        # Official files are grouped by track; group here (stable) when a file is not.
        tracks = tracks.with_row_index("_row").sort(id_col, maintain_order=True)
        rows = tracks["_row"].to_numpy()
        tracks = tracks.drop("_row")
        ids = tracks[id_col].to_numpy()
    else:
        rows = np.arange(tracks.height)
    frames = tracks[frame_col].to_numpy()
    same = ids[1:] == ids[:-1]
    jump = np.flatnonzero(same & (frames[1:] != frames[:-1] + 1))
    if jump.size:
        r = int(rows[jump[0] + 1])
        raise error_at(
            tracks_path,
            r,
            cols.index(frame_col) + 1,
            frame_col,
            f"frame {frames[jump[0] + 1]} of track {ids[jump[0] + 1]} does not follow frame {frames[jump[0]]}",
            "frames within a track must be consecutive; the file is damaged or was edited",
        )
    starts = np.flatnonzero(np.concatenate([[True], ~same]))
    counts = np.diff(np.append(starts, ids.size))
    got = pl.DataFrame({id_col: ids[starts], "_n": counts, "_first": frames[starts]})
    joined = meta.with_row_index("_mrow").join(got, on=id_col, how="left")
    wrong = joined.filter(
        (pl.col("_n").fill_null(0) != pl.col("numFrames"))
        | (pl.col("_first") != pl.col("initialFrame"))
    )
    if wrong.height:
        w = wrong.row(0, named=True)
        raise error_at(
            meta_path,
            int(w["_mrow"]),
            meta_cols.index("numFrames") + 1,
            "numFrames",
            f"track {w[id_col]} has numFrames {w['numFrames']} from frame {w['initialFrame']}, "
            f"but {tracks_path.name} holds {w['_n'] or 0} rows from frame {w['_first']}",
            "the tracks and tracksMeta files must come from the same recording",
        )
    return tracks


@dataclass
class Converted:
    recording: int
    steps: pl.DataFrame
    episodes: pl.DataFrame
    inputs: list[dict[str, Any]]


@dataclass
class Spilled:
    """A recording a `--jobs N` worker converted, its steps in an Arrow IPC file: the parent
    reads the file rather than unpickling a whole frame sent through a pipe."""

    recording: int
    path: str
    episodes: pl.DataFrame
    inputs: list[dict[str, Any]]

    def steps(self) -> pl.DataFrame:
        return pl.read_ipc(self.path)


def spill(
    convert: Callable[[RecordingFiles], Converted], folder: str, files: RecordingFiles
) -> Spilled:
    """`convert(files)` in a worker, its steps written to `folder` (uncompressed Arrow IPC)."""
    done = convert(files)
    path = str(Path(folder) / f"recording-{files.recording:05d}.arrow")
    done.steps.write_ipc(path, compression="uncompressed")
    return Spilled(done.recording, path, done.episodes, done.inputs)


def _read_meta(
    files: RecordingFiles, params: HighDIngestParams, episode_offset: int
) -> tuple[dict[str, Any], TrackTable]:
    files.require()
    rec = parse_recording_meta(files.recording_meta)
    meta = read_csv_strict(files.tracks_meta, TRACKS_META)
    bad_cls = (~meta["class"].str.to_lowercase().is_in(list(CLASSES))).arg_true()
    if bad_cls.len():
        r = int(bad_cls[0])
        raise error_at(
            files.tracks_meta,
            r,
            TRACKS_META_COLUMNS.index("class") + 1,
            "class",
            f"{meta['class'][r]!r} is not Car or Truck",
            "fix the cell",
        )
    bad_dir = (~meta["drivingDirection"].is_in([1, 2])).arg_true()
    if bad_dir.len():
        r = int(bad_dir[0])
        raise error_at(
            files.tracks_meta,
            r,
            TRACKS_META_COLUMNS.index("drivingDirection") + 1,
            "drivingDirection",
            f"{meta['drivingDirection'][r]} is not 1 or 2",
            "fix the cell",
        )
    check_meta(meta, files.tracks_meta, "id")
    table = track_table(
        meta,
        files.recording,
        params.classes,
        params.min_duration,
        rec["frame_rate"],
        episode_offset,
    )
    return rec, table


@dataclass(frozen=True)
class _Parsed:
    """A checked chunk of whole tracks of one recording, ready to be converted."""

    df: pl.DataFrame
    runs: Runs
    table: TrackTable
    fps: float
    n_up: int
    n_low: int


@dataclass(frozen=True)
class _Done:
    """The end of one recording's chunks: its episode rows and input file records."""

    episodes: pl.DataFrame
    records: list[dict[str, Any]]


def _parse_recording(
    files: RecordingFiles, params: HighDIngestParams, episode_offset: int, chunk_bytes: int
) -> Iterator[_Parsed | _Done]:
    """The recording's tracks.csv as checked chunks of whole tracks, then its `_Done`."""
    rec, table = _read_meta(files, params, episode_offset)
    n_up = len(rec["upper_lane_markings"]) - 1
    n_low = len(rec["lower_lane_markings"]) - 1
    # The provenance hash of tracks.csv is taken from the bytes as they are parsed (no second
    # read), on a thread of its own beside the parsing.
    hasher = BackgroundHash("sha256")
    try:
        chunks = CsvChunks(files.tracks, TRACKS, chunk_bytes=chunk_bytes, hasher=hasher)
        checker = TrackChecker(table, files.tracks, files.tracks_meta)
        for df, runs in whole_tracks(chunks, checker):
            # Checked whole: what waits for the converter is only what it reads, and no reference
            # is held across the yield (the converter decides how long a chunk lives).
            out = [_Parsed(convert_inputs(df), runs, table, rec["frame_rate"], n_up, n_low)]
            del df
            yield out.pop()
        records = file_records([files.recording_meta, files.tracks_meta])
        records.append(
            {
                "path": str(files.tracks),
                "size": files.tracks.stat().st_size,
                "sha256": hasher.hexdigest(),
            }
        )
    finally:
        hasher.close()
    yield _Done(table.episodes, records)


def _convert(items: Iterable[_Parsed | _Done], batch_rows: int) -> Iterator[StoreBatch | _Done]:
    """Store batches of about `batch_rows` steps (0: one per chunk) from parsed chunks.

    A recording's last batch comes before its `_Done`, which is passed on; batches never mix
    recordings (their episode rows come from the recording's TrackTable).
    """
    pending: list[pl.DataFrame] = []
    n_pending = 0
    table: TrackTable | None = None
    for item in items:
        if isinstance(item, _Done):
            if pending and table is not None:
                batch, pending, n_pending = _batch(pending, table), [], 0
                yield batch
                del batch
            yield item
            continue
        table = item.table
        steps = convert_tracks(item.df, item.runs, table, item.fps, item.n_up, item.n_low)
        # The parsed chunk is not needed past its conversion: free it before waiting on the writer.
        del item
        if steps.height == 0:
            continue
        pending.append(steps)
        n_pending += steps.height
        del steps
        if n_pending >= batch_rows:
            # Drop our references before yielding, so the batch is freed as soon as it is written.
            batch, pending, n_pending = _batch(pending, table), [], 0
            yield batch
            del batch


def iter_recording(
    files: RecordingFiles,
    params: HighDIngestParams,
    *,
    episode_offset: int = 0,
    batch_rows: int | None = None,
    chunk_bytes: int | None = None,
) -> Generator[StoreBatch, None, tuple[pl.DataFrame, list[dict[str, Any]]]]:
    """Stream one recording: store batches of about `batch_rows` steps, episodes from `episode_offset`.

    Returns (the recording's episode rows, its input file records). A bad cell raises when its
    chunk is read, after earlier batches were yielded: fine for a store that is written whole or
    not at all; `convert_recording` collects a recording first where that is not enough.
    `batch_rows` defaults to BATCH_ROWS (0 yields each chunk's steps as they come) and
    `chunk_bytes` to CHUNK_BYTES.
    """
    batch_rows = BATCH_ROWS if batch_rows is None else batch_rows
    chunk_bytes = CHUNK_BYTES if chunk_bytes is None else chunk_bytes
    for out in _convert(_parse_recording(files, params, episode_offset, chunk_bytes), batch_rows):
        if isinstance(out, _Done):
            return out.episodes, out.records
        yield out
    raise AssertionError("a recording's chunks end with its _Done")


def _batch(parts: list[pl.DataFrame], table: TrackTable) -> StoreBatch:
    # Not rechunked: the writer converts the parts to Arrow itself, and a copy here as well
    # would raise peak RSS.
    steps = parts[0] if len(parts) == 1 else pl.concat(parts, rechunk=False)
    first = int(table.episodes["episode"][0])
    lo, hi = int(steps["episode"][0]) - first, int(steps["episode"][-1]) - first
    return StoreBatch(steps, table.episodes.slice(lo, hi - lo + 1))


def convert_recording(files: RecordingFiles, params: HighDIngestParams) -> Converted:
    """Read, check and convert one whole recording (episode ids local: 0..k-1).

    For `--jobs` workers and `--skip-bad`, where a recording must be known good before any of
    it reaches the store; memory is then about one converted recording.
    """
    stream = iter_recording(files, params, batch_rows=0)
    parts: list[pl.DataFrame] = []
    while True:
        try:
            parts.append(next(stream).steps)
        except StopIteration as stop:
            episodes, records = stop.value
            break
    steps = pl.concat(parts, rechunk=False) if parts else pl.DataFrame()
    return Converted(files.recording, steps, episodes, records)


def ingest_recordings(
    files: list[RecordingFiles],
    convert: Callable[[RecordingFiles], Converted],
    jobs: int,
    skip_bad: bool,
    inputs: list[dict[str, Any]],
    skipped: list[dict[str, Any]],
    bar: progress.Task,
) -> Iterator[StoreBatch]:
    """Batches in recording order with store-wide episode ids; fills `inputs` and `skipped`
    and advances `bar` by one a recording (its text: the rows so far). With more than one
    worker (`jobs`, from `workers.parallel_workers`) each converts whole recordings and spills
    their steps to a temporary folder (`spill`), which is removed at the end."""
    spill_folder = (
        tempfile.TemporaryDirectory(prefix="iclpipe-ingest-")
        if jobs > 1
        else contextlib.nullcontext("")
    )
    with spill_folder as folder:
        work: Callable[[RecordingFiles], Converted | Spilled] = (
            convert if jobs == 1 else partial(spill, convert, folder)
        )
        offset = rows = 0
        for rec, result in ordered_map(work, files, jobs):
            if isinstance(result, Failed):
                bar.advance(info=f"{rows:,} rows")
                if not skip_bad:
                    raise result.error
                skipped.append(skipped_entry(rec, result.error))
                continue
            known = {r["path"] for r in inputs}
            inputs.extend(r for r in result.inputs if r["path"] not in known)  # maps are shared
            local = result.steps if isinstance(result, Converted) else result.steps()
            rows += local.height
            bar.advance(info=f"{rows:,} rows")
            n = result.episodes.height
            if n == 0:
                continue
            steps = local.with_columns(pl.col("episode") + offset)
            episodes = result.episodes.with_columns(pl.col("episode") + offset)
            offset += n
            del local
            yield StoreBatch(steps, episodes)
            del steps
            if isinstance(result, Spilled):
                Path(result.path).unlink(missing_ok=True)


def _stream_recordings(
    files: list[RecordingFiles],
    params: HighDIngestParams,
    inputs: list[dict[str, Any]],
    bar: progress.Task,
) -> Iterator[StoreBatch]:
    """Every recording streamed in order, in this process (`--jobs 1` without `--skip-bad`).

    Three stages, each a chunk ahead of the next (`prefetch`): a thread reads, parses and
    checks the chunks, a second converts them into batches, and this thread hands the batches
    to the store writer. Parsing and Parquet encoding release the GIL, so the stages overlap
    (less wall time than two stages, parse, then convert and write in one thread, at the same
    peak RSS; CHANGELOG.md).
    """
    chunk_bytes, batch_rows = CHUNK_BYTES, BATCH_ROWS

    def parsed() -> Iterator[_Parsed | _Done]:
        offset = 0
        for rec in files:
            for item in _parse_recording(rec, params, offset, chunk_bytes):
                if isinstance(item, _Done):
                    offset += item.episodes.height
                yield item
                del item

    rows = 0
    for out in prefetch(_convert(prefetch(parsed()), batch_rows)):
        if isinstance(out, _Done):
            inputs.extend(out.records)
            bar.advance(info=f"{rows:,} rows")
        else:
            rows += out.steps.height
            yield out


def ingest_highd(params: HighDIngestParams, out: Path, *, force: bool = False) -> StoreInfo:
    """Write the store at `out` from the highD recordings in `params.data_dir`.

    With one worker (`--jobs 1`, or any `--jobs` on two cores: `workers.parallel_workers`)
    recordings stream into the store a chunk at a time (memory bounded by a chunk); more
    workers convert whole recordings beside the writing parent, and `--skip-bad` converts each
    recording whole before any of it is written, so a bad one can be left out.
    """
    # Refused before any recording is read: an --out that would replace the recordings or
    # something iclpipe did not write.
    check_target(out, replace=force, kind="store", inputs=input_paths(params))
    files = discover(Path(params.data_dir), params.recordings, "highD")
    inputs: list[dict[str, Any]] = []
    skipped: list[dict[str, Any]] = []
    # The writer keeps these list objects in its provenance and serialises them after the last
    # batch, so they carry what the batches below appended (tests check that they do).
    provenance = {
        "source_kind": "highd",
        "inputs": inputs,
        "parameters": asdict(params),
        "skipped": skipped,
    }
    with progress.task("ingest highD", len(files), "recordings") as bar:
        batches: Iterator[StoreBatch]
        workers = parallel_workers(params.jobs)
        if workers == 1 and not params.skip_bad:
            batches = _stream_recordings(files, params, inputs, bar)
        else:
            batches = ingest_recordings(
                files,
                partial(convert_recording, params=params),
                workers,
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
