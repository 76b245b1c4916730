"""Shared machinery of the recording ingests: which recordings, in what order, in parallel.

Recordings are independent, so each one is read and converted by a worker; the main process
writes them into the store in recording order. At most `jobs + 1` recordings are in flight, so
memory stays at about one recording per worker however many recordings there are. `prefetch`
overlaps a stream's reading with its writing inside one process, and `BackgroundHash` a file's
provenance hash with its parsing.
"""

from __future__ import annotations

import hashlib
import os
import queue
import re
import threading
from collections import deque
from collections.abc import Callable, Generator, Iterable, Iterator, Sequence
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from iclpipe.errors import IclpipeError, from_os_error
from iclpipe.workers import process_pool

T = TypeVar("T")
R = TypeVar("R")


def parse_recording_spec(spec: str) -> tuple[int, ...]:
    """`"1,3-5"` -> (1, 3, 4, 5): sorted, unique."""
    out: set[int] = set()
    for part in spec.split(","):
        part = part.strip()
        if not part:
            continue
        m = re.fullmatch(r"(\d+)(?:\s*-\s*(\d+))?", part)
        if m is None:
            raise IclpipeError(
                f"--recordings {spec!r}: {part!r} is not a number or a range like 3-5",
                "give recording ids as a comma-separated list of numbers and ranges, e.g. 1,3-5",
            )
        lo = int(m.group(1))
        hi = int(m.group(2)) if m.group(2) else lo
        if hi < lo:
            raise IclpipeError(
                f"--recordings {spec!r}: range {part!r} runs backwards", "write it low-high"
            )
        out.update(range(lo, hi + 1))
    if not out:
        raise IclpipeError(f"--recordings {spec!r} names no recording", "give at least one id")
    return tuple(sorted(out))


@dataclass(frozen=True)
class RecordingFiles:
    """The three CSV files of one recording (which may not all exist)."""

    recording: int
    tracks: Path
    tracks_meta: Path
    recording_meta: Path

    def paths(self) -> list[Path]:
        return [self.recording_meta, self.tracks_meta, self.tracks]

    def require(self) -> None:
        """Raise naming every missing file of the recording."""
        missing = [p for p in self.paths() if not p.is_file()]
        if missing:
            names = ", ".join(p.name for p in missing)
            raise IclpipeError(
                f"{missing[0]}: file not found (recording {self.recording} lacks {names})",
                "every recording needs NN_tracks.csv, NN_tracksMeta.csv and NN_recordingMeta.csv;"
                " copy the missing files or leave the recording out with --recordings",
            )


_RECORDING_FILE = re.compile(r"(\d+)_(tracks|tracksMeta|recordingMeta)\.csv")


def discover(data_dir: Path, wanted: Sequence[int] | None, dataset: str) -> list[RecordingFiles]:
    """Recordings in `data_dir` (by any of their three files), or exactly those `wanted`.

    A recording is found by any one of its files, so one that lacks NN_tracks.csv is reported
    (`RecordingFiles.require`) rather than silently left out.
    """
    if not data_dir.is_dir():
        raise IclpipeError(
            f"{data_dir}: no such folder",
            f"point the ingest at the folder holding the {dataset} NN_tracks.csv files",
        )
    try:
        names = sorted(os.listdir(data_dir))
    except OSError as e:
        raise from_os_error(e, data_dir) from None
    found: dict[int, str] = {}
    for name in names:
        m = _RECORDING_FILE.fullmatch(name)
        if m and (m.group(2) == "tracks" or int(m.group(1)) not in found):
            found[int(m.group(1))] = m.group(1)
    ids = sorted(found) if wanted is None else list(wanted)
    if not ids:
        raise IclpipeError(
            f"{data_dir}: no NN_tracks.csv files",
            f"point the ingest at the folder holding the {dataset} recordings (e.g. data/)",
        )
    out = []
    for rec in ids:
        stem = found.get(rec, f"{rec:02d}")
        out.append(
            RecordingFiles(
                recording=rec,
                tracks=data_dir / f"{stem}_tracks.csv",
                tracks_meta=data_dir / f"{stem}_tracksMeta.csv",
                recording_meta=data_dir / f"{stem}_recordingMeta.csv",
            )
        )
    return out


@dataclass(frozen=True)
class Failed:
    """A recording whose worker raised an IclpipeError."""

    error: IclpipeError


def _guard(fn: Callable[[T], R], item: T) -> R | Failed:
    try:
        return fn(item)
    except IclpipeError as e:
        return Failed(e)
    except OSError as e:
        # A file that cannot be read (permissions, I/O) is bad input like a bad cell.
        if e.filename is None:
            raise
        return Failed(from_os_error(e))


def ordered_map(
    fn: Callable[[T], R], items: Iterable[T], jobs: int
) -> Iterator[tuple[T, R | Failed]]:
    """Yield (item, fn(item) or Failed) in input order, running up to `jobs` items at once.

    `jobs == 1` runs in this process (no pickling, lowest memory). Otherwise a spawn-context
    process pool runs `fn` (forking a process that has started polars' thread pool can
    deadlock) with at most `jobs + 1` results waiting, so finished recordings never pile up.
    The workers die with this process (`iclpipe.workers.process_pool`).
    """
    if jobs <= 1:
        for item in items:
            yield item, _guard(fn, item)
        return
    pending: deque[tuple[T, Future[R | Failed]]] = deque()
    pool = process_pool(jobs)
    try:
        for item in items:
            pending.append((item, pool.submit(_guard, fn, item)))
            if len(pending) > jobs:
                head, fut = pending.popleft()
                yield head, fut.result()
        while pending:
            head, fut = pending.popleft()
            yield head, fut.result()
    finally:
        # A failing recording (or a failing writer) stops the ingest: drop queued work.
        pool.shutdown(wait=True, cancel_futures=True)


def skipped_entry(rec: RecordingFiles, error: IclpipeError) -> dict[str, Any]:
    return {"recording": rec.recording, "reason": error.what, "fix": error.fix}


def prefetch(items: Iterator[T], depth: int = 1) -> Generator[T, None, None]:
    """Yield `items`, a thread producing the next `depth` of them while the caller uses the last.

    CSV parsing (polars) and Parquet writing (pyarrow) both release the GIL, so a producer
    thread lets them run at once on two cores. The producer starts an item only when fewer than
    `depth` are waiting, so at most `depth + 1` items are alive (being used, ready or being
    made). Its exceptions are raised here, in order; closing this iterator (or an exception in
    the caller) stops the producer after the item it is making.
    """
    q: queue.Queue[tuple[str, Any]] = queue.Queue()
    slots = threading.Semaphore(depth)
    stop = threading.Event()

    def produce() -> None:
        it = iter(items)
        try:
            while True:
                while not slots.acquire(timeout=0.05):
                    if stop.is_set():
                        return
                if stop.is_set():
                    return
                try:
                    item = next(it)
                except StopIteration:
                    q.put(("end", None))
                    return
                q.put(("item", item))
                del item
        except BaseException as e:  # handed to the consumer, which re-raises it
            q.put(("error", e))

    thread = threading.Thread(target=produce, name="iclpipe-prefetch", daemon=True)
    thread.start()
    try:
        while True:
            kind, value = q.get()
            if kind == "item":
                slots.release()
                yield value
                del value
            elif kind == "end":
                return
            else:
                raise value
    finally:
        stop.set()
        thread.join()


class BackgroundHash:
    """A hashlib hash fed on its own thread, so hashing a chunk overlaps with parsing it.

    hashlib releases the GIL while it hashes, and sha256 of a recording's tracks.csv is a
    sizeable part of the cost of parsing it; here it runs beside the parse. `update`
    hands over the bytes (they stay alive until hashed; at most `depth` wait), `hexdigest`
    waits for them. `close` ends the thread (also when the stream stops early).
    """

    def __init__(self, name: str = "sha256", depth: int = 2) -> None:
        self._hash = hashlib.new(name)
        self._q: queue.Queue[bytes | memoryview | None] = queue.Queue(maxsize=depth)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="iclpipe-hash", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while (data := self._q.get()) is not None:
            if self._error is None:
                try:
                    self._hash.update(data)
                except BaseException as e:  # re-raised by hexdigest
                    self._error = e
            del data

    def update(self, data: bytes | memoryview) -> None:
        if not self._thread.is_alive():
            raise RuntimeError("update() after close()")
        self._q.put(data)

    def close(self) -> None:
        if self._thread.is_alive():
            self._q.put(None)
            self._thread.join()

    def hexdigest(self) -> str:
        self.close()
        if self._error is not None:
            raise self._error
        return self._hash.hexdigest()
