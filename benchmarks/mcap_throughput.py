"""MCAP export and ingest throughput against the mcap reader's own cost.

Builds a store of 100,000 steps (10 float64 features, reward), exports it, ingests it back, and
prints steps/s of each next to the reference: reading the same messages with
`mcap.reader.make_reader(...).iter_messages()` and `json.loads` alone (the floor any ingest
built on the Python mcap reader pays). The ratio says how much the mapping, checks and store
writing add on top.

Run: python benchmarks/mcap_throughput.py [--steps N]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import polars as pl
from mcap.reader import make_reader

from iclpipe.ingest.mcap_export import McapExportParams, export_mcap
from iclpipe.ingest.mcap_ingest import McapIngestParams, ingest_mcap
from iclpipe.store import Feature, Store, write_store


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100_000)
    n = ap.parse_args().steps
    length = 200
    rng = np.random.default_rng(0)
    step = np.arange(n) % length
    df = pl.DataFrame(
        {
            "episode": np.arange(n) // length,
            "step": step,
            "t": step * 0.04,
            **{f"f{i}": rng.normal(size=n) for i in range(10)},
            "reward": rng.normal(size=n),
            "terminated": np.zeros(n, dtype=bool),
            "truncated": step == length - 1,
        }
    )
    features = [Feature(f"f{i}", "state", "float64", "m", f"feature {i}") for i in range(10)]
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        prov = {"source_kind": "benchmark", "inputs": [], "parameters": {}}
        write_store(tmp / "store", df, features=features, provenance=prov)
        t0 = time.perf_counter()
        export_mcap(McapExportParams(str(tmp / "store")), tmp / "steps.mcap")
        t_export = time.perf_counter() - t0
        t0 = time.perf_counter()
        with open(tmp / "steps.mcap", "rb") as f:
            for _, _, message in make_reader(f).iter_messages(log_time_order=True):
                json.loads(message.data)
        t_floor = time.perf_counter() - t0
        t0 = time.perf_counter()
        ingest_mcap(McapIngestParams(str(tmp / "steps.mcap")), tmp / "back")
        t_ingest = time.perf_counter() - t0
        same = Store(tmp / "back").steps().equals(Store(tmp / "store").steps())
    print(f"steps: {n:,}   round trip identical: {same}")
    print(f"export:                     {n / t_export:12,.0f} steps/s")
    print(f"reference read + json.loads: {n / t_floor:12,.0f} steps/s")
    print(f"ingest:                     {n / t_ingest:12,.0f} steps/s")
    print(f"ingest / reference:         {t_floor / t_ingest:12.2f}x")


if __name__ == "__main__":
    main()
