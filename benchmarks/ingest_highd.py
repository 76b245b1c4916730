"""Ingest speed and memory on real-size synthetic highD recordings, as a user runs it.

    python benchmarks/ingest_highd.py [--cache DIR] [--count 10] [--vehicles 950] [--jobs 2]
                                      [--repeat 3]

Every measurement is a fresh process started the way a user starts it, interpreter start-up and
imports included: a bare `polars.read_csv` of the three CSV files of every recording
(`python -c ...`), and `iclpipe ingest highd DIR --out STORE --jobs N`. Runs are interleaved,
`--repeat` times each; each figure is the best run. Printed, each beside its goal:

- `--jobs 1` wall time / bare read_csv wall time (goal <= 2.0);
- `--jobs 1` wall time / `--jobs N` wall time (goal >= 1.6 on 2 idle cores), with the bound any
  parallel mode has here: the cores available / the CPU seconds per wall second `--jobs 1`
  already uses (polars parses with every core, and the parse, convert and write stages overlap);
- peak RSS of `--jobs 1` on all recordings / on the first half of them (flat: goal <= 1.1).

CPU seconds and peak RSS come from the kernel's accounting of the finished process (`wait4`;
CPU includes the worker processes it waited for). The load average is printed before and
after: on a machine busier than its cores, times are noisy. The recordings are generated once
into the cache folder. Each run's numbers are kept as a committed record (`--record`), and
`--report-only` writes docs/speed.md from the records alone.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
RECORDS = ROOT / "benchmarks" / "results" / "speed"
PAGE = ROOT / "docs" / "speed.md"
READ = """
import sys
from pathlib import Path
import polars as pl
data = Path(sys.argv[1])
for p in sorted(data.glob("*_tracks.csv")):
    stem = p.name.split("_")[0]
    for name in ("tracks", "tracksMeta", "recordingMeta"):
        pl.read_csv(data / f"{stem}_{name}.csv")
"""


def measure(argv: list[str]) -> dict[str, float]:
    """Wall seconds, CPU seconds (the process and the children it waited for) and peak RSS
    (MiB) of one process."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    err = proc.stderr.read().decode() if proc.stderr else ""
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed ({proc.returncode}):\n{err}")
    return {
        "wall": wall,
        "cpu": usage.ru_utime + usage.ru_stime,
        "peak_rss_mib": usage.ru_maxrss / 1024,
    }


def _cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def _data(cache: Path, count: int, vehicles: int) -> Path:
    from iclpipe.demos.synthetic_highd import HighDSynthParams, synth_highd

    data = cache / f"r{count}-v{vehicles}"
    if not data.exists():
        t0 = time.perf_counter()
        synth_highd(HighDSynthParams(recordings=count, vehicles=vehicles, seed=0), data)
        print(f"generated {count} recordings in {time.perf_counter() - t0:.0f} s into {data}")
    return data


def _half(data: Path, count: int) -> Path:
    """The first half of the recordings, as a folder of links."""
    half = data.parent / f"{data.name}-first{count // 2}"
    if not half.exists():
        half.mkdir()
        for p in sorted(data.glob("*.csv")):
            if int(p.name.split("_")[0]) <= count // 2:
                (half / p.name).symlink_to(p)
    return half


def _best(runs: list[dict[str, float]]) -> dict[str, float]:
    return min(runs, key=lambda r: r["wall"])


def _all(runs: list[dict[str, float]]) -> str:
    return ", ".join(f"{r['wall']:.2f}" for r in runs)


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--cache", type=Path, default=Path(tempfile.gettempdir()) / "iclpipe-bench-highd"
    )
    ap.add_argument("--count", type=int, default=10, help="recordings")
    ap.add_argument("--vehicles", type=int, default=950, help="vehicles per recording")
    ap.add_argument("--jobs", type=int, default=2, help="N of the parallel run")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument(
        "--record",
        type=Path,
        default=RECORDS / "ingest-highd.json",
        help="where the run's record goes",
    )
    ap.add_argument(
        "--report-only", action="store_true", help="write docs/speed.md from the records"
    )
    ap.add_argument("--page", type=Path, default=PAGE, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.report_only:
        args.page.write_text(render(load_records(args.record.parent)), encoding="utf-8")
        print(f"wrote {args.page}")
        return
    data = _data(args.cache, args.count, args.vehicles)
    half = _half(data, args.count)
    rows = sum(p.read_bytes().count(b"\n") - 1 for p in data.glob("*_tracks.csv"))
    iclpipe = shutil.which("iclpipe") or "iclpipe"
    out = Path(tempfile.mkdtemp()) / "store"

    def ingest(folder: Path, jobs: int) -> list[str]:
        return [
            *(iclpipe, "--quiet", "ingest", "highd", str(folder), "--out", str(out)),
            *("--force", "--jobs", str(jobs)),
        ]

    sides: dict[str, list[str]] = {
        "read_csv": [sys.executable, "-c", READ, str(data)],
        "jobs 1": ingest(data, 1),
        f"jobs {args.jobs}": ingest(data, args.jobs),
        "jobs 1, half": ingest(half, 1),
    }
    load_before = os.getloadavg()[0]
    runs: dict[str, list[dict[str, Any]]] = {k: [] for k in sides}
    for _ in range(args.repeat):
        for name, argv in sides.items():
            runs[name].append(measure(argv))
    load_after = os.getloadavg()[0]
    shutil.rmtree(out.parent, ignore_errors=True)
    from iclpipe.provenance import code_version

    record = {
        "benchmark": "ingest-highd",
        "command": shlex.join(["python", "benchmarks/ingest_highd.py", *sys.argv[1:]]),
        "code_version": code_version(),
        "machine": f"{platform.system()} {platform.machine()}",
        "cores": _cores(),
        "load_average": [round(load_before, 2), round(load_after, 2)],
        "recordings": args.count,
        "track_rows": rows,
        "jobs": args.jobs,
        "repeat": args.repeat,
        "runs": runs,
    }
    args.record.parent.mkdir(parents=True, exist_ok=True)
    args.record.write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
    print("\n".join(summary(record)))


def load_records(folder: Path) -> list[dict[str, Any]]:
    return [json.loads(p.read_text(encoding="utf-8")) for p in sorted(folder.glob("*.json"))]


def summary(record: dict[str, Any]) -> list[str]:
    """The record's numbers, each ratio beside its goal."""
    runs = record["runs"]
    best = {k: _best(v) for k, v in runs.items()}
    jobs, count = record["jobs"], record["recordings"]
    read, one, many = best["read_csv"], best["jobs 1"], best[f"jobs {jobs}"]
    cores = record["cores"]
    before, after = record["load_average"]

    def goal(ok: bool) -> str:
        return "goal met" if ok else "goal NOT met"

    lines = [
        f"Machine: {record['machine']}, {cores} cores available, load average {before:.1f} before and {after:.1f} after"
        + ("  (busier than its cores: times are noisy)" if max(before, after) > cores else "")
        + f"; code {record['code_version']}.",
        f"Recordings: {count} ({record['track_rows']:,} track rows); best of "
        f"{record['repeat']} interleaved runs.",
        "",
        "| Run | Wall | CPU | Peak RSS | All walls |",
        "|---|---|---|---|---|",
    ]
    for name, r in best.items():
        lines.append(
            f"| {name} | {r['wall']:.2f} s | {r['cpu']:.2f} s | {r['peak_rss_mib']:.0f} MiB | "
            f"{_all(runs[name])} |"
        )
    ratio = one["wall"] / read["wall"]
    speedup = one["wall"] / many["wall"]
    used = one["cpu"] / one["wall"]
    flat = one["peak_rss_mib"] / best["jobs 1, half"]["peak_rss_mib"]
    lines += [
        "",
        f"- `--jobs 1` / bare read_csv, wall: **{ratio:.2f}** (goal <= 2.0: {goal(ratio <= 2.0)}).",
        f"- `--jobs 1` / `--jobs {jobs}`, wall: **{speedup:.2f}** (goal >= 1.6: "
        f"{goal(speedup >= 1.6)}). `--jobs 1` already uses {used:.2f} CPU s per wall s, so no "
        f"parallel mode can beat it by more than {cores / used:.2f}x on {cores} cores.",
        f"- Peak RSS of `--jobs 1`, {count} / {count // 2} recordings: **{flat:.2f}** (flat, "
        f"goal <= 1.1: {goal(flat <= 1.1)}).",
    ]
    return lines


def render(records: list[dict[str, Any]]) -> str:
    """docs/speed.md from the records alone."""
    lines = [
        "<!-- Generated by `python benchmarks/ingest_highd.py --report-only` from the records in "
        "benchmarks/results/speed; do not edit by hand. -->",
        "",
        "# Speed",
        "",
        "Measured side by side in one run, each a fresh process started as a user starts it",
        "(interpreter start-up and imports included), best of interleaved repeats; CPU seconds and",
        "peak RSS from the kernel's accounting of the finished process.",
    ]
    for record in records:
        lines += [
            "",
            "## `iclpipe ingest highd`: synthetic highD recordings of real size",
            "",
            "Against a bare `polars.read_csv` of the same three CSV files per recording "
            "(`python -c ...`).",
            f"Command: `{record['command']}`",
            "",
            *summary(record),
        ]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
