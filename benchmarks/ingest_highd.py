"""Ingest speed and memory on 10 real-size synthetic highD recordings.

Prints the wall time of `ingest highd --jobs 1` as a ratio to a bare `polars.read_csv` of the
same three files per recording (goal <= 2.0), and the ingest's peak RSS against the largest
recording's CSV size (goal < 3x), both as the process's total peak RSS and as the part above
the RSS right after the imports (interpreter, numpy, polars, pyarrow; the RSS each import adds
is printed too). Each measurement runs in a fresh Python process so peak RSS belongs to that
work alone; times exclude interpreter start-up and imports, and each is the best of
`--repeat` interleaved runs with a warm page cache. The load average is printed before and
after: on a machine busier than its cores, times (not RSS) are noisy; run it under `nice`.

    python benchmarks/ingest_highd.py [--cache DIR] [--count 10] [--vehicles 950]

The recordings (about 350k rows each) are generated once into the cache folder.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent


def _rss_mib() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def _peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


# What the ingest process imports, in order, with the RSS each step adds (the part of the
# total peak RSS that no ingest change can remove).
IMPORTS = (
    "numpy",
    "pyarrow",
    "pyarrow.parquet",
    "polars",
    "iclpipe.store",
    "iclpipe.ingest.highd",
)


def child(mode: str, data: Path, out: Path) -> None:
    import importlib

    imports = {"python": _rss_mib()}
    for name in IMPORTS:
        importlib.import_module(name)
        imports[name] = _rss_mib()
    import polars as pl

    from iclpipe.ingest.highd import HighDIngestParams, ingest_highd

    base = _rss_mib()
    t0 = time.perf_counter()
    c0 = time.process_time()
    if mode == "read":
        for p in sorted(data.glob("*_tracks.csv")):
            stem = p.name.split("_")[0]
            for name in ("tracks", "tracksMeta", "recordingMeta"):
                df = pl.read_csv(data / f"{stem}_{name}.csv")
                del df
    else:
        ingest_highd(HighDIngestParams(str(data), jobs=1), out, force=True)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    print(
        json.dumps(
            {
                "wall": wall,
                "cpu": cpu,
                "rss_after_imports_mib": base,
                "peak_rss_mib": _peak_mib(),
                "imports_mib": imports,
            }
        )
    )


def _run_child(mode: str, data: Path, out: Path) -> dict[str, Any]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    res = subprocess.run(
        [sys.executable, __file__, "--child", mode, "--data", str(data), "--out", str(out)],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    )
    return json.loads(res.stdout.strip().splitlines()[-1])


def _walls(runs: list[dict[str, float]]) -> str:
    return ", ".join(f"{r['wall']:.2f}" for r in runs)


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--cache", type=Path, default=Path(tempfile.gettempdir()) / "iclpipe-bench-highd"
    )
    ap.add_argument("--count", type=int, default=10, help="recordings to generate")
    ap.add_argument("--vehicles", type=int, default=950)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--child", choices=["read", "ingest"])
    ap.add_argument("--data", type=Path)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    if args.child:
        child(args.child, args.data, args.out)
        return

    from iclpipe.demos.synthetic_highd import HighDSynthParams, synth_highd

    data = args.cache / f"r{args.count}-v{args.vehicles}"
    if not data.exists():
        t0 = time.perf_counter()
        synth_highd(HighDSynthParams(recordings=args.count, vehicles=args.vehicles, seed=0), data)
        print(
            f"generated {args.count} recordings in {time.perf_counter() - t0:.1f} s "
            f"({(time.perf_counter() - t0) / args.count:.1f} s each) into {data}"
        )
    sizes = {}
    rows = 0
    for p in sorted(data.glob("*_tracks.csv")):
        stem = p.name.split("_")[0]
        sizes[stem] = sum(
            (data / f"{stem}_{n}.csv").stat().st_size
            for n in ("tracks", "tracksMeta", "recordingMeta")
        )
        with open(p, "rb") as f:
            rows += sum(1 for _ in f) - 1
    largest = max(sizes.values()) / 2**20
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "store"
        # Interleaved, so a change in machine load affects both sides alike.
        reads, ingests = [], []
        for _ in range(args.repeat):
            reads.append(_run_child("read", data, out))
            ingests.append(_run_child("ingest", data, out))
        read = min(reads, key=lambda r: r["wall"])
        ingest = min(ingests, key=lambda r: r["wall"])
    load_after = os.getloadavg()[0]
    ratio = ingest["wall"] / read["wall"]
    total = ingest["peak_rss_mib"]
    work_rss = total - ingest["rss_after_imports_mib"]
    read_work = read["peak_rss_mib"] - read["rss_after_imports_mib"]

    def met(ok: bool) -> str:
        return "goal met" if ok else "goal NOT met"

    print(
        f"machine: {os.cpu_count()} CPUs, load average {load_before:.1f} before, {load_after:.1f} after"
        f"{'  (busier than its CPUs: times are noisy)' if max(load_before, load_after) > (os.cpu_count() or 1) else ''}"
    )
    print(
        f"recordings {len(sizes)}, rows {rows:,} ({rows / len(sizes):,.0f} per recording), "
        f"largest recording CSVs {largest:.1f} MiB"
    )
    print(
        f"polars.read_csv of the 3 files per recording: {read['wall']:.2f} s (best of {args.repeat}; "
        f"all: {_walls(reads)})"
    )
    print(
        f"ingest highd --jobs 1:                        {ingest['wall']:.2f} s (best of {args.repeat}; "
        f"all: {_walls(ingests)})"
    )
    print(
        f"ratio ingest / read_csv:                      {ratio:.2f}  (goal <= 2.0: {met(ratio <= 2.0)})"
    )
    # CPU seconds (all threads) depend less on other processes than wall time does.
    print(
        f"  CPU time, same runs: read_csv {read['cpu']:.2f} s, ingest {ingest['cpu']:.2f} s, "
        f"ratio {ingest['cpu'] / read['cpu']:.2f}"
    )
    print(
        f"peak RSS of the ingest process, total:        {total:.0f} MiB = "
        f"{total / largest:.2f}x the largest recording (goal < 3x: {met(total < 3 * largest)})"
    )
    print(
        f"  above the RSS after imports:                {work_rss:.0f} MiB = {work_rss / largest:.2f}x "
        f"({met(work_rss < 3 * largest)} for this measure; imports alone "
        f"{ingest['rss_after_imports_mib']:.0f} MiB)"
    )
    steps = list(ingest["imports_mib"].items())
    print(
        "  of which imports: "
        + ", ".join(
            f"{name} {rss:.1f}" if k == 0 else f"+{name} {rss - steps[k - 1][1]:.1f}"
            for k, (name, rss) in enumerate(steps)
        )
        + " MiB"
    )
    print(
        f"peak RSS of the read_csv process:             {read['peak_rss_mib']:.0f} MiB total, "
        f"{read_work:.0f} MiB above its imports"
    )


if __name__ == "__main__":
    main()
