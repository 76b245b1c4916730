"""highD tracks.csv checked and converted a chunk of whole tracks at a time.

highD tracks.csv rows are grouped by track in increasing id order (the official files are), so a
track ends where the next id starts: each chunk of the file is converted except its last track,
which is carried into the next chunk until it is known to be whole. Memory is then bounded by a
chunk (plus one track), not by the recording, and every check still names file, line and column:

- a track id absent from tracksMeta, or rows not grouped by increasing id (tracks.csv line);
- frames not consecutive within a track (tracks.csv line);
- a track whose rows or first frame differ from numFrames/initialFrame (tracksMeta line),
  checked when the track is whole, and a tracksMeta track with no rows (checked at the end).

The conversion itself (see `iclpipe.ingest.highd` for the transforms) works on whole tracks, so
a chunk's result is exactly the rows the whole-file conversion would give for those tracks.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl

from iclpipe.errors import IclpipeError
from iclpipe.ingest.csv_checks import CsvChunks, error_at
from iclpipe.ingest.highd_format import TRACKS_COLUMNS, TRACKS_META_COLUMNS

_SAME_RECORDING = "the tracks and tracksMeta files must come from the same recording"


def check_meta(meta: pl.DataFrame, meta_path: Path, id_col: str) -> None:
    """tracksMeta on its own: not empty, one row per id, numFrames = finalFrame - initialFrame + 1."""
    if meta.height == 0:
        raise IclpipeError(
            f"{meta_path}: the recording is empty (no tracks)",
            "copy the file again or leave the recording out with --recordings",
        )
    meta_cols = meta.columns
    mid = meta[id_col]
    dup = mid.is_duplicated().arg_true()
    if dup.len():
        r = int(dup[0])
        raise error_at(
            meta_path,
            r,
            meta_cols.index(id_col) + 1,
            id_col,
            f"track {mid[r]} appears twice",
            "give each track one row",
        )
    nf, fi, ff = meta["numFrames"], meta["initialFrame"], meta["finalFrame"]
    bad = (nf != ff - fi + 1).arg_true()
    if bad.len():
        r = int(bad[0])
        raise error_at(
            meta_path,
            r,
            meta_cols.index("numFrames") + 1,
            "numFrames",
            f"{nf[r]} but finalFrame - initialFrame + 1 = {ff[r] - fi[r] + 1}",
            "fix the row",
        )


@dataclass(frozen=True)
class TrackTable:
    """One recording's tracksMeta as arrays sorted by track id, with each track's store episode."""

    ids: np.ndarray
    meta_row: np.ndarray
    """0-based data row of the track in tracksMeta (for messages)."""
    initial: np.ndarray
    final: np.ndarray
    num: np.ndarray
    sign: np.ndarray
    """-1.0 for drivingDirection 1 (flipped to drive towards +x), else 1.0."""
    episode: np.ndarray
    """Store episode id of the track, -1 when it is left out (class, duration, < 2 frames)."""
    episodes: pl.DataFrame
    """One row per kept track, in episode order: the store's episode columns."""


def track_table(
    meta: pl.DataFrame,
    recording: int,
    classes: Sequence[str],
    min_duration: float,
    fps: float,
    episode_offset: int,
) -> TrackTable:
    """Per-track arrays from a checked tracksMeta; kept tracks get episodes from `episode_offset`."""
    m = meta.with_row_index("_row").sort("id")
    num = m["numFrames"].to_numpy()
    cls = m["class"].str.to_lowercase()
    kept = (
        cls.is_in([c.lower() for c in classes]).to_numpy()
        & (num >= 2)
        & (num / fps >= min_duration)
    )
    episode = np.where(kept, np.cumsum(kept) - 1 + episode_offset, -1).astype(np.int64)
    direction = m["drivingDirection"].to_numpy()
    episodes = m.filter(pl.Series(kept)).select(
        pl.Series("episode", episode[kept], pl.Int64),
        pl.format("highd/{}/track/{}", pl.lit(recording), pl.col("id")).alias("source"),
        pl.lit(recording, pl.Int64).alias("recording_id"),
        pl.col("id").cast(pl.Int64).alias("track_id"),
        pl.col("class").str.to_lowercase().alias("class"),
        pl.col("drivingDirection").cast(pl.Int64).alias("driving_direction"),
        pl.col("width").cast(pl.Float64).alias("vehicle_length"),
        pl.col("height").cast(pl.Float64).alias("vehicle_width"),
    )
    return TrackTable(
        ids=m["id"].to_numpy(),
        meta_row=m["_row"].to_numpy(),
        initial=m["initialFrame"].to_numpy(),
        final=m["finalFrame"].to_numpy(),
        num=num,
        sign=np.where(direction == 1, -1.0, 1.0),
        episode=episode,
        episodes=episodes,
    )


@dataclass(frozen=True)
class Runs:
    """The tracks (runs of one id) of a chunk that are whole, and where they end."""

    pos: np.ndarray
    """Index of each whole track in the TrackTable."""
    counts: np.ndarray
    cut: int
    """Rows [0, cut) of the chunk are whole tracks; the rest is carried."""


class TrackChecker:
    """Checks chunks of tracks.csv against one recording's TrackTable, in file order."""

    def __init__(self, table: TrackTable, tracks_path: Path, meta_path: Path) -> None:
        self.table = table
        self.tracks_path = tracks_path
        self.meta_path = meta_path
        self.seen = np.zeros(table.ids.size, dtype=bool)
        self._id_col = TRACKS_COLUMNS.index("id") + 1
        self._frame_col = TRACKS_COLUMNS.index("frame") + 1
        self._nf_col = TRACKS_META_COLUMNS.index("numFrames") + 1

    def runs(self, df: pl.DataFrame, row0: int, last: bool) -> Runs:
        """Check `df` (file rows from `row0`); its last track counts as whole only when `last`."""
        t = self.table
        ids = df["id"].to_numpy()
        frames = df["frame"].to_numpy()
        same = ids[1:] == ids[:-1]
        starts = np.flatnonzero(np.concatenate(([True], ~same)))
        run_ids = ids[starts]
        pos = np.minimum(np.searchsorted(t.ids, run_ids), t.ids.size - 1)
        unknown = t.ids[pos] != run_ids
        if unknown.any():
            r = int(starts[np.argmax(unknown)])
            raise error_at(
                self.tracks_path,
                row0 + r,
                self._id_col,
                "id",
                f"track {ids[r]} is not in {self.meta_path.name}",
                _SAME_RECORDING,
            )
        back = run_ids[1:] <= run_ids[:-1]
        if back.any():
            k = int(np.argmax(back)) + 1
            raise error_at(
                self.tracks_path,
                row0 + int(starts[k]),
                self._id_col,
                "id",
                f"track {run_ids[k]} follows track {run_ids[k - 1]}: rows are not grouped by track in increasing id order",
                "sort the rows by id, then frame, as in the official files",
            )
        jump = np.flatnonzero(same & (frames[1:] != frames[:-1] + 1))
        if jump.size:
            r = int(jump[0]) + 1
            raise error_at(
                self.tracks_path,
                row0 + r,
                self._frame_col,
                "frame",
                f"frame {frames[r]} of track {ids[r]} does not follow frame {frames[r - 1]}",
                "frames within a track must be consecutive; the file is damaged or was edited",
            )
        k = starts.size if last else starts.size - 1
        cut = ids.size if last else int(starts[-1])
        counts = np.diff(np.append(starts, ids.size))[:k]
        pos = pos[:k]
        wrong = (counts != t.num[pos]) | (frames[starts[:k]] != t.initial[pos])
        if wrong.any():
            j = int(np.argmax(wrong))
            p = int(pos[j])
            raise error_at(
                self.meta_path,
                int(t.meta_row[p]),
                self._nf_col,
                "numFrames",
                f"track {t.ids[p]} has numFrames {t.num[p]} from frame {t.initial[p]}, "
                f"but {self.tracks_path.name} holds {counts[j]} rows from frame {frames[starts[j]]}",
                _SAME_RECORDING,
            )
        self.seen[pos] = True
        return Runs(pos, counts, cut)

    def finish(self, n_rows: int) -> None:
        """After the last chunk: the file had rows, and every tracksMeta track had some."""
        if n_rows == 0:
            raise IclpipeError(
                f"{self.tracks_path}: the recording is empty (no data rows)",
                "copy the file again or leave the recording out with --recordings",
            )
        if not self.seen.all():
            t = self.table
            missing = np.flatnonzero(~self.seen)
            p = int(missing[np.argmin(t.meta_row[missing])])
            raise error_at(
                self.meta_path,
                int(t.meta_row[p]),
                self._nf_col,
                "numFrames",
                f"track {t.ids[p]} has numFrames {t.num[p]} from frame {t.initial[p]}, "
                f"but {self.tracks_path.name} holds no rows of it",
                _SAME_RECORDING,
            )


def whole_tracks(chunks: CsvChunks, checker: TrackChecker) -> Iterator[tuple[pl.DataFrame, Runs]]:
    """Checked chunks of whole tracks from the chunks of tracks.csv.

    The track a chunk cuts through is handed back to `chunks`, which parses its lines again at
    the start of the next chunk: a few hundred lines re-parsed instead of every column of the
    chunk copied into a joined frame.
    """
    n_rows = 0
    try:
        while True:
            df = chunks.next_chunk()
            if df is None:
                break
            runs = checker.runs(df, chunks.row0, last=chunks.at_end)
            chunks.hand_back(df.height - runs.cut)
            n_rows += runs.cut
            # Hold no reference across the yield: the caller decides how long the chunk lives.
            out = [(df if runs.cut == df.height else df.head(runs.cut), runs)] if runs.cut else []
            del df
            if out:
                yield out.pop()
    finally:
        chunks.close()
    checker.finish(n_rows)


CONVERT_INPUTS = (
    "frame",
    "x",
    "y",
    "width",
    "height",
    "xVelocity",
    "yVelocity",
    "xAcceleration",
    "dhw",
    "thw",
    "ttc",
    "precedingXVelocity",
    "precedingId",
    "laneId",
)
"""The tracks.csv columns `convert_tracks` reads; the others are checked while parsing only."""


def convert_inputs(df: pl.DataFrame) -> pl.DataFrame:
    """`df` without the columns the conversion does not read (their memory goes at once)."""
    return pl.DataFrame([df.get_column(name) for name in CONVERT_INPUTS])


_NULL = pl.Series("null", [None], dtype=pl.Float64)
"""One null, broadcast by `zip_with` to "null where the condition is false"."""


def convert_tracks(
    df: pl.DataFrame, runs: Runs, table: TrackTable, fps: float, n_up: int, n_low: int
) -> pl.DataFrame:
    """Store steps of the whole tracks in `df` (see `iclpipe.ingest.highd` for the transforms).

    `df` holds at least the CONVERT_INPUTS columns of the tracks' rows, in file order.

    A track's last frame has no next action and is dropped, so its new last step is truncated;
    tracks left out (class, duration, < 2 frames) are dropped whole. The kept rows are picked
    from the inputs first; every kept row's next row (its action) is the same track's next
    frame. Per-track values (episode, sign, first frame) are repeated over the kept rows of
    their track, which relies on what `TrackChecker` checked: a track's rows are its numFrames
    consecutive frames from initialFrame.

    The arithmetic is eager polars Series kernels: no query planning per chunk (a DataFrame
    select pays a fixed cost before any work), and less CPU time than the same steps in numpy
    (CHANGELOG.md). The operations and their order are those of the transforms,
    so the values are the same bits whatever the chunking (tests compare them).
    """
    n = df.height
    pos, counts = runs.pos, runs.counts
    episode_t = table.episode[pos]
    kept_t = episode_t >= 0
    kept_counts = np.where(kept_t, counts - 1, 0)
    ends = np.cumsum(counts)
    keep_np = np.repeat(kept_t, counts)
    keep_np[ends - 1] = False
    after = np.zeros(n, dtype=bool)
    after[1:] = keep_np[:-1]
    keep = pl.Series(keep_np)
    nxt = pl.Series(after)
    m = int(kept_counts.sum())

    def kept(name: str) -> pl.Series:
        return df[name].filter(keep)

    def per_track(values: np.ndarray) -> pl.Series:
        return pl.Series(np.repeat(values, kept_counts))

    s = per_track(table.sign[pos])
    neg = per_track(-table.sign[pos])
    frame = kept("frame")
    step = (frame - per_track(table.initial[pos])).alias("step")
    lane_id = kept("laneId")
    has_front = kept("precedingId") != 0
    dhw, thw, ttc = kept("dhw"), kept("thw"), kept("ttc")
    vx, vy = kept("xVelocity"), kept("yVelocity")
    front_speed = s * kept("precedingXVelocity")
    # The last kept row of each track is its truncated step (the dropped row came next).
    truncated = np.zeros(m, dtype=bool)
    truncated[np.cumsum(kept_counts)[kept_t] - 1] = True
    return pl.DataFrame(
        [
            pl.Series("episode", np.repeat(episode_t, kept_counts)),
            step,
            # polars' division by a scalar (not numpy's): the store's t has always been computed so.
            (step / fps).alias("t"),
            (s * (kept("x") + kept("width") / 2)).alias("x"),
            (neg * (kept("y") + kept("height") / 2)).alias("y"),
            pl.Series("speed", np.sqrt((vx * vx + vy * vy).to_numpy())),
            (s * kept("xAcceleration")).alias("acceleration"),
            (neg * vy).alias("lateral_velocity"),
            (lane_id - 2).zip_with(s < 0, (n_up + 2 + n_low) - lane_id).alias("lane"),
            dhw.zip_with(has_front, _NULL).alias("gap_front"),
            has_front.alias("has_front"),
            front_speed.zip_with(has_front, _NULL).alias("front_speed"),
            (front_speed - s * vx).zip_with(has_front, _NULL).alias("relative_speed"),
            thw.zip_with(has_front & (thw > 0), _NULL).alias("time_headway"),
            ttc.zip_with(has_front & (ttc > 0), _NULL).alias("time_to_collision"),
            (s * df["xAcceleration"].filter(nxt)).alias("action_acceleration"),
            (neg * df["yVelocity"].filter(nxt)).alias("action_lateral_velocity"),
            lane_id.alias("lane_id"),
            frame,
            pl.Series("terminated", np.zeros(m, dtype=bool)),
            pl.Series("truncated", truncated),
        ]
    )
