"""What store checksums cost: the writer's hashing against ingest time, the fast check against
`select-features` time, side by side in one run on 10 synthetic highD recordings.

    python benchmarks/store_checks.py [--cache DIR] [--count 10] [--vehicles 300] [--repeat 15]

1. Ingest (`ingest highd --jobs 1`) with checksums (sha256 of every file as it is written,
   Parquet page CRCs) and without (the writer's private switch off). The sha256 of the written
   files, and `write_store` of the same data (no CSV parsing) with and without checksums, are
   also timed on their own.
2. `select-features` (KS2ST, every shared state and action feature) of the store against a
   second store of the same recordings: with the fast check on opening and with it switched
   off; and, to show what the reader's sha256 of each part file before decoding it costs, with
   the steps read by a bare `scan_parquet` instead. The fast check of both stores is also
   timed on its own.

Variants take turns, `--repeat` times each (in rotated order), so a change in
machine load hits all alike; each is reported by its median wall and CPU time (all threads of
this process), and ratios are of medians. On a machine busier than its cores the difference of
two whole runs is mostly noise (the checks are a few per cent of a run that varies by tens of
per cent); the parts timed on their own (the sha256, write_store, the fast check) are the
steadier measure. Goal for the checksum and fast-check ratios: under 5%.
The recordings are generated once into the cache folder.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import polars as pl

from iclpipe.demos.synthetic_highd import HighDSynthParams, synth_highd
from iclpipe.features.selection import FeatureSelectionParams, select_features
from iclpipe.ingest.highd import HighDIngestParams, ingest_highd
from iclpipe.provenance import sha256_file
from iclpipe.store import Store, StoreBatch, read_info, write_store
from iclpipe.store import reader as store_reader
from iclpipe.store import writer as store_writer
from iclpipe.store.integrity import fast_check
from iclpipe.store.schema import EPISODES_FILE

Timing = dict[str, list[tuple[float, float]]]


def _round_robin(variants: dict[str, Callable[[], object]], repeat: int) -> Timing:
    """(wall, CPU) seconds of every run of each variant, the variants taking turns."""
    out: Timing = {name: [] for name in variants}
    items = list(variants.items())
    for k in range(repeat):
        # Rotated every round, so each variant runs in each position (first, after another
        # variant, ...) equally often.
        shift = k % len(items)
        for name, fn in items[shift:] + items[:shift]:
            w0, c0 = time.perf_counter(), time.process_time()
            fn()
            out[name].append((time.perf_counter() - w0, time.process_time() - c0))
    return out


def _mid(runs: Sequence[tuple[float, float]]) -> tuple[float, float]:
    return statistics.median(r[0] for r in runs), statistics.median(r[1] for r in runs)


def _line(name: str, runs: Sequence[tuple[float, float]]) -> str:
    wall, cpu = _mid(runs)
    best = min(r[0] for r in runs)
    return f"{name:34s} median wall {wall:6.3f} s, CPU {cpu:6.3f} s; best wall {best:6.3f} s"


def _ratio(label: str, extra: tuple[float, float], base: tuple[float, float]) -> str:
    return f"{label:46s} wall {extra[0] / base[0]:+7.2%}  CPU {extra[1] / base[1]:+7.2%}"


def _diff(
    a: Sequence[tuple[float, float]], b: Sequence[tuple[float, float]]
) -> tuple[float, float]:
    (wa, ca), (wb, cb) = _mid(a), _mid(b)
    return wa - wb, ca - cb


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--cache", type=Path, default=Path(tempfile.gettempdir()) / "iclpipe-bench-highd"
    )
    ap.add_argument("--count", type=int, default=10, help="recordings to generate")
    ap.add_argument("--vehicles", type=int, default=300)
    ap.add_argument("--repeat", type=int, default=15)
    args = ap.parse_args()

    data = args.cache / f"r{args.count}-v{args.vehicles}"
    if not data.exists():
        t0 = time.perf_counter()
        synth_highd(HighDSynthParams(recordings=args.count, vehicles=args.vehicles, seed=0), data)
        print(f"generated {args.count} recordings in {time.perf_counter() - t0:.1f} s")
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "store"
        params = HighDIngestParams(str(data), jobs=1)

        def ingest(checksums: bool) -> Callable[[], object]:
            def go() -> object:
                store_writer._checksums = checksums
                try:
                    return ingest_highd(params, out, force=True)
                finally:
                    store_writer._checksums = True

            return go

        info = ingest(True)()  # also warms the page cache and the imports
        ingests = _round_robin(
            {"ingest, checksums": ingest(True), "ingest, no checksums": ingest(False)},
            args.repeat,
        )
        info = ingest_highd(params, out, force=True)
        files = [out / EPISODES_FILE, *(out / p for p in info.parts)]
        size = sum(f.stat().st_size for f in files)
        hashing = _round_robin({"sha256 of the files": lambda: [sha256_file(f) for f in files]}, 3)
        source = Store(out)
        batch = StoreBatch(source.steps(), source.episodes())
        written = Path(tmp) / "written"

        def write(checksums: bool) -> Callable[[], object]:
            def go() -> object:
                store_writer._checksums = checksums
                try:
                    return write_store(
                        written,
                        batch,
                        features=info.features,
                        provenance=info.provenance,
                        has_reward=info.has_reward,
                        has_cost=info.has_cost,
                        episode_columns=info.episode_columns,
                        force=True,
                    )
                finally:
                    store_writer._checksums = True

            return go

        writes = _round_robin(
            {"write_store, checksums": write(True), "write_store, no checksums": write(False)},
            args.repeat,
        )

        nominal = Path(tmp) / "nominal"
        shutil.copytree(out, nominal)
        sel = FeatureSelectionParams(expert=str(out), nominal=str(nominal))
        features = Store(out).feature_names(("state", "action"))
        checked = store_reader.check_store
        checked_steps = store_reader.Store.steps

        def unhashed_steps(
            self: Store, episodes: Sequence[int] | None = None, columns: Sequence[str] | None = None
        ) -> pl.DataFrame:
            return self.scan_steps(episodes, columns).collect()

        def selection(check: bool, hashed: bool) -> Callable[[], object]:
            def go() -> object:
                store_reader.check_store = checked if check else (lambda root, info: None)
                store_reader.Store.steps = checked_steps if hashed else unhashed_steps
                try:
                    return select_features(sel)
                finally:
                    store_reader.check_store = checked
                    store_reader.Store.steps = checked_steps

            return go

        selection(True, True)()
        selections = _round_robin(
            {
                "select-features (as shipped)": selection(True, True),
                "  fast check off": selection(False, True),
                "  fast check off, no hash on read": selection(False, False),
            },
            args.repeat,
        )
        infos = [(out, read_info(out)), (nominal, read_info(nominal))]
        fast = _round_robin(
            {"fast check of both stores": lambda: [fast_check(r, i) for r, i in infos]},
            args.repeat,
        )
    load_after = os.getloadavg()[0]

    cpus = os.cpu_count() or 1
    busy = max(load_before, load_after) > cpus
    print(
        f"machine: {cpus} CPUs, load average {load_before:.1f} before, {load_after:.1f} after"
        + ("  (busier than its CPUs: wall times are noisy)" if busy else "")
    )
    print(
        f"store: {info.episodes:,} episodes, {info.steps:,} steps, {len(info.parts)} part "
        f"file(s), {size / 2**20:.1f} MiB; select-features ranks {len(features)} features"
    )
    for timing in (ingests, hashing, writes, selections, fast):
        for name, runs in timing.items():
            print(_line(name, runs))
    base_ingest = _mid(ingests["ingest, no checksums"])
    base_sel = _mid(selections["  fast check off"])
    print(
        _ratio(
            "ratio checksums / ingest (two ingests)",
            _diff(ingests["ingest, checksums"], ingests["ingest, no checksums"]),
            base_ingest,
        )
    )
    print(_ratio("ratio sha256 alone / ingest", _mid(hashing["sha256 of the files"]), base_ingest))
    print(
        _ratio(
            "ratio checksums in write_store alone / ingest",
            _diff(writes["write_store, checksums"], writes["write_store, no checksums"]),
            base_ingest,
        )
    )
    print(
        _ratio(
            "ratio fast check / select-features (two runs)",
            _diff(selections["select-features (as shipped)"], selections["  fast check off"]),
            base_sel,
        )
    )
    print(
        _ratio(
            "ratio fast check alone / select-features",
            _mid(fast["fast check of both stores"]),
            base_sel,
        )
    )
    print(
        _ratio(
            "ratio sha256 on read / select-features",
            _diff(selections["  fast check off"], selections["  fast check off, no hash on read"]),
            _mid(selections["  fast check off, no hash on read"]),
        )
    )


if __name__ == "__main__":
    main()
