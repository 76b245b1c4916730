"""`iclpipe ingest highd|exid` and `iclpipe synth highd|exid`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from iclpipe.cli.console import err, print_json
from iclpipe.cli.groups import ingest_app, synth_app
from iclpipe.errors import IclpipeError

# Not checked by click (readable=False): an unreadable folder gets the ingest's own two-part
# message and exit code 1, like an unreadable file in it.
DataDir = Annotated[
    Path,
    typer.Argument(
        help="Folder holding the NN_tracks.csv, NN_tracksMeta.csv and NN_recordingMeta.csv files.",
        readable=False,
    ),
]
StoreOut = Annotated[Path, typer.Option("--out", help="Path of the trajectory store to write.")]
Recordings = Annotated[
    str | None,
    typer.Option("--recordings", help="Recording ids, e.g. 1,3-5. \\[default: all in DATA_DIR]"),
]
Jobs = Annotated[
    int,
    typer.Option(
        "--jobs",
        min=1,
        help="Recordings converted in parallel, by at most one worker fewer than the cores "
        "(the writer takes one); with one, recordings stream in this process.",
    ),
]
Force = Annotated[bool, typer.Option("--force", help="Replace an existing store.")]
SkipBad = Annotated[
    bool,
    typer.Option(
        "--skip-bad", help="Skip recordings with bad input and list them, instead of failing."
    ),
]
JsonOut = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]
SynthOut = Annotated[
    Path,
    typer.Option(
        "--out", help="Folder to write the recordings into (must not exist unless --force)."
    ),
]
Count = Annotated[int, typer.Option("--count", min=1, help="Number of recordings to write.")]
# `--recordings` names recording ids in `iclpipe ingest`; synth's count had that name before
# --count, and the old spelling still works (hidden, with a warning).
OldCount = Annotated[
    int | None,
    typer.Option("--recordings", min=1, hidden=True, help="Deprecated spelling of --count."),
]
Seed = Annotated[int, typer.Option("--seed", help="Random seed (same seed, same files).")]
TimeGap = Annotated[
    float, typer.Option("--time-gap", min=0.1, help="IDM desired time gap T of the drivers (s).")
]


def _report(kind: str, out: Path, info: Any, json_out: bool) -> None:
    prov = info.provenance
    summary = {
        "store": str(out),
        "source_kind": kind,
        "episodes": info.episodes,
        "steps": info.steps,
        "inputs": len(prov["inputs"]),
        "skipped": prov.get("skipped", []),
    }
    if json_out:
        print_json(summary)
        return
    err.print(f"[bold]{out}[/bold]: {info.episodes:,} episodes, {info.steps:,} steps from {kind}")
    for s in summary["skipped"]:
        err.print(
            f"[yellow]skipped recording {s['recording']}[/yellow]: {s['reason']}", soft_wrap=True
        )


@ingest_app.command("highd")
def ingest_highd_cmd(
    data_dir: DataDir,
    out: StoreOut,
    recordings: Recordings = None,
    jobs: Jobs = 1,
    classes: Annotated[
        str, typer.Option("--classes", help="Vehicle classes to keep, e.g. car,truck.")
    ] = "car,truck",
    min_duration: Annotated[
        float, typer.Option("--min-duration", min=0.0, help="Drop tracks shorter than this (s).")
    ] = 0.0,
    force: Force = False,
    skip_bad: SkipBad = False,
    json_out: JsonOut = False,
) -> None:
    """Convert highD recordings into a trajectory store: one episode per vehicle track."""
    from iclpipe.ingest.highd import HighDIngestParams, ingest_highd
    from iclpipe.ingest.recordings import parse_recording_spec

    params = HighDIngestParams(
        data_dir=str(data_dir),
        recordings=parse_recording_spec(recordings) if recordings else None,
        jobs=jobs,
        classes=tuple(c.strip().lower() for c in classes.split(",") if c.strip()),
        min_duration=min_duration,
        skip_bad=skip_bad,
    )
    info = ingest_highd(params, out, force=force)
    _report("highd", out, info, json_out)


@ingest_app.command("exid")
def ingest_exid_cmd(
    data_dir: DataDir,
    out: StoreOut,
    maps: Annotated[
        Path | None,
        typer.Option(
            "--maps",
            help="Folder of Lanelet2 maps <locationId>_*.osm. \\[default: DATA_DIR/maps/lanelet2 or DATA_DIR/../maps/lanelet2]",
        ),
    ] = None,
    recordings: Recordings = None,
    jobs: Jobs = 1,
    force: Force = False,
    skip_bad: SkipBad = False,
    json_out: JsonOut = False,
) -> None:
    """Convert exiD recordings into a trajectory store: one episode per lane change."""
    from iclpipe.ingest.exid import ExiDIngestParams, ingest_exid
    from iclpipe.ingest.recordings import parse_recording_spec

    params = ExiDIngestParams(
        data_dir=str(data_dir),
        maps_dir=str(maps) if maps is not None else None,
        recordings=parse_recording_spec(recordings) if recordings else None,
        jobs=jobs,
        skip_bad=skip_bad,
    )
    info = ingest_exid(params, out, force=force)
    _report("exid", out, info, json_out)


def _count(count: int, old: int | None) -> int:
    """--count, or the deprecated --recordings N given in its place."""
    if old is None:
        return count
    if count not in (1, old):
        raise IclpipeError(
            f"--count {count} and the deprecated --recordings {old} disagree",
            "pass the number of recordings once, as --count",
        )
    err.print(
        "[yellow]warning:[/yellow] `iclpipe synth --recordings N` is deprecated: use "
        "--count N (--recordings names recording ids in `iclpipe ingest`)"
    )
    return old


def _synth_report(summary: dict[str, Any], json_out: bool) -> None:
    if json_out:
        print_json(summary)
        return
    for r in summary["recordings"]:
        err.print(f"recording {r['id']:02d}: {r['tracks']} tracks, {r['rows']:,} rows")
    err.print(
        f"[bold]{summary['out']}[/bold]: {len(summary['recordings'])} {summary['format']} recording(s)"
    )


@synth_app.command("highd")
def synth_highd_cmd(
    out: SynthOut,
    count: Count = 1,
    vehicles: Annotated[
        int, typer.Option("--vehicles", min=1, help="Vehicles per recording.")
    ] = 60,
    seed: Seed = 0,
    time_gap: TimeGap = 1.5,
    first_recording: Annotated[
        int, typer.Option("--first-recording", min=1, max=99, help="Id of the first recording.")
    ] = 1,
    flow: Annotated[
        float, typer.Option("--flow", min=0.0, help="Vehicles per second over both directions.")
    ] = 1.0,
    car_speed: Annotated[
        tuple[float, float] | None,
        typer.Option(
            "--car-speed",
            metavar="MEAN SD",
            help="Cars' desired speed: MEAN SD (m/s). \\[default: 33 4]",
        ),
    ] = None,
    truck_speed: Annotated[
        tuple[float, float] | None,
        typer.Option(
            "--truck-speed",
            metavar="MEAN SD",
            help="Trucks' desired speed: MEAN SD (m/s). \\[default: 24 1.5]",
        ),
    ] = None,
    trucks_in_every_lane: Annotated[
        bool, typer.Option("--trucks-in-every-lane", help="Trucks enter every lane, like cars.")
    ] = False,
    no_lane_changes: Annotated[
        bool,
        typer.Option(
            "--no-lane-changes", help="Pure IDM platoons: nobody changes lane or is cut in on."
        ),
    ] = False,
    force: Force = False,
    json_out: JsonOut = False,
    old_count: OldCount = None,
    lane_changes: Annotated[
        bool,
        typer.Option("--lane-changes", hidden=True, help="Lane changes on (the default)."),
    ] = False,
) -> None:
    """Write synthetic highD recordings (IDM/MOBIL traffic) in the exact official format."""
    from iclpipe.demos.synthetic_highd import HighDSynthParams, synth_highd

    if lane_changes and no_lane_changes:
        raise IclpipeError(
            "--lane-changes and --no-lane-changes contradict each other",
            "pass --no-lane-changes for platoons without lane changes, or neither",
        )
    params = HighDSynthParams(
        recordings=_count(count, old_count),
        vehicles=vehicles,
        seed=seed,
        time_gap=time_gap,
        first_recording=first_recording,
        flow=flow,
        trucks_in_every_lane=trucks_in_every_lane,
        lane_changes=not no_lane_changes,
        car_speed=car_speed or HighDSynthParams.car_speed,
        truck_speed=truck_speed or HighDSynthParams.truck_speed,
    )
    _synth_report(synth_highd(params, out, force=force), json_out)


@synth_app.command("exid")
def synth_exid_cmd(
    out: SynthOut,
    count: Count = 1,
    vehicles: Annotated[
        int, typer.Option("--vehicles", min=1, help="Vehicles per recording.")
    ] = 40,
    seed: Seed = 0,
    time_gap: TimeGap = 1.5,
    force: Force = False,
    json_out: JsonOut = False,
    old_count: OldCount = None,
) -> None:
    """Write synthetic exiD recordings and their Lanelet2 map (data/ and maps/lanelet2/)."""
    from iclpipe.demos.synthetic_exid import ExiDSynthParams, synth_exid

    params = ExiDSynthParams(
        recordings=_count(count, old_count), vehicles=vehicles, seed=seed, time_gap=time_gap
    )
    _synth_report(synth_exid(params, out, force=force), json_out)
