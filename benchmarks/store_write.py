"""Store write rate vs a bare `pyarrow.parquet.write_table` of the same data, and peak memory.

    python benchmarks/store_write.py [--rows 10000000] [--cols 20]

Timing: both writers get the same 10M x 20 float64 rows already in memory; the bare writer
writes one table with `pq.write_table`, `write_store` streams the per-episode batches with all
its checks. Memory: a separate process generates the batches on the fly and streams them into
`write_store`; its peak RSS is what a large ingest costs (goal: under 2 GB).
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq

from iclpipe.store import Feature, write_store

EPISODE_LEN = 1000
BATCH_EPISODES = 250


def features(cols: int) -> list[Feature]:
    return [
        Feature(f"f{i:02d}", "state", "float64", "1", f"benchmark feature {i}") for i in range(cols)
    ]


def batches(rows: int, cols: int, seed: int = 0) -> Iterator[pl.DataFrame]:
    rng = np.random.default_rng(seed)
    per_batch = EPISODE_LEN * BATCH_EPISODES
    for start in range(0, rows, per_batch):
        n = min(per_batch, rows - start)
        idx = np.arange(start, start + n, dtype=np.int64)
        data = {
            "episode": idx // EPISODE_LEN,
            "step": idx % EPISODE_LEN,
            "t": (idx % EPISODE_LEN) * 0.04,
        }
        values = rng.random((cols, n))
        data.update({f"f{i:02d}": values[i] for i in range(cols)})
        data["terminated"] = np.zeros(n, dtype=bool)
        data["truncated"] = (idx % EPISODE_LEN) == EPISODE_LEN - 1
        yield pl.DataFrame(data)


def memory_child(rows: int, cols: int, out: str) -> None:
    t0 = time.perf_counter()
    write_store(
        out,
        batches(rows, cols),
        features=features(cols),
        provenance={"source_kind": "benchmark", "inputs": [], "parameters": {}},
    )
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    print(json.dumps({"seconds": time.perf_counter() - t0, "peak_rss": peak}))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rows", type=int, default=10_000_000)
    ap.add_argument("--cols", type=int, default=20)
    ap.add_argument("--memory-child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.memory_child:
        memory_child(args.rows, args.cols, args.memory_child)
        return
    tmp = Path(tempfile.mkdtemp(prefix="iclpipe-bench-"))
    try:
        proc = subprocess.run(
            [
                sys.executable,
                __file__,
                "--rows",
                str(args.rows),
                "--cols",
                str(args.cols),
                "--memory-child",
                str(tmp / "streamed"),
            ],
            capture_output=True,
            text=True,
            check=True,
        )
        mem = json.loads(proc.stdout.strip().splitlines()[-1])
        shutil.rmtree(tmp / "streamed")

        frames = list(batches(args.rows, args.cols))
        table = pa.concat_tables([f.to_arrow() for f in frames])
        t0 = time.perf_counter()
        pq.write_table(table, tmp / "bare.parquet", compression="snappy")
        bare = time.perf_counter() - t0
        # The same call with the store's encoding choice (no dictionary for floats) isolates the
        # cost of the writer's checks and atomic publish from the encoding difference.
        nonfloat = [f.name for f in table.schema if not pa.types.is_floating(f.type)]
        t0 = time.perf_counter()
        pq.write_table(table, tmp / "bare2.parquet", compression="snappy", use_dictionary=nonfloat)
        bare_same = time.perf_counter() - t0
        del table
        t0 = time.perf_counter()
        write_store(
            tmp / "store",
            iter(frames),
            features=features(args.cols),
            provenance={"source_kind": "benchmark", "inputs": [], "parameters": {}},
        )
        ours = time.perf_counter() - t0
        mb = args.rows * (args.cols + 3) * 8 / 1e6
        print(
            f"rows {args.rows:,} x {args.cols} float64 columns (+ episode, step, t, flags), {mb:,.0f} MB raw"
        )
        print(f"bare pq.write_table : {bare:6.2f} s  {mb / bare:7.0f} MB/s")
        print(
            f"write_store         : {ours:6.2f} s  {mb / ours:7.0f} MB/s  (checks + atomic publish + fsync)"
        )
        print(f"bare, store encoding: {bare_same:6.2f} s  {mb / bare_same:7.0f} MB/s")
        print(f"ratio write_store / bare pq.write_table = {ours / bare:.2f}x  (goal <= 1.3x)")
        print(f"ratio write_store / bare with the same encoding = {ours / bare_same:.2f}x")
        print(
            f"streaming write (generate + write) peak RSS = {mem['peak_rss'] / 2**30:.2f} GiB (goal < 2 GiB), {mem['seconds']:.1f} s"
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
