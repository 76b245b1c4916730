"""Reproduce the thesis's ICL / IPCL tables: N seeds per cell, mean +- std beside the thesis.

    python benchmarks/reproduce_thesis.py --list
    nice -n 10 python benchmarks/reproduce_thesis.py --cells icl-gridworld-a,icl-cartpole-mr \
        --seeds 5 --work /tmp/repro --out docs/reproduction.md

Cells (thesis tables): 4.2/4.3 ICL on GridworldA, GridworldB, CartPoleMR, CartPoleMid; A.1/A.2
ICL on slippery GridworldA (p 0.1, 0.3, 0.5; exact LP experts under the slip transitions);
5.2-5.4 ICL with beta(1-delta) and IPCL on Gridworld (= GridworldA, delta 0.6) and CartPole
(delta 0.7); 4.4/4.5 ICL on AntConstrained and HalfCheetahConstrained, 5.2-5.4 ICL beta(1-delta)
and IPCL on the IPCL chapter's robots (AntConstrainedIPCL, HalfCheetahConstrainedIPCL: beta 15,
HalfCheetah's position reward over 500 steps), all with PPO-Lagrangian experts; 6.1 ICL's NAD
with x alone vs every feature as the constraint's input (IPCL-chapter robots); the baselines
GAIL-Constraint and ICRL (Tables 4.2-4.5) and UAICRL (5.2-5.4) on the same envs and experts;
Gridworld-O (Figure 5.2: no numbers in the thesis) with ICL, ICL beta(1-delta) and IPCL. Each
run is one `iclpipe learn` stage call (the same function the CLI calls) writing a run directory
under --work; expert stores (`iclpipe ingest rollouts`: 50 trajectories, 100 on MuJoCo as in the
thesis code) are made once per env under --work/experts. Finished runs are reused (delete them
to rerun), so an interrupted reproduction resumes; each is also kept as one JSON under --records
(benchmarks/results/reproduction, committed), which a new machine reuses the same way. The
Markdown table lists every selected cell, with the cells that did not run marked as such, the
command line and the machine.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Cell:
    key: str
    table: str
    env: str
    method: str
    thesis: dict[str, float] = field(default_factory=dict)
    """Thesis means of cmse, nad, satisfaction (absent: the thesis reports none)."""
    expert_policy: str = "expert"
    expert_solver: str = "auto"
    """How the expert store is made (`iclpipe ingest rollouts --solver`): `soft` gives the
    stochastic, entropy-regularised demonstrator the thesis trained with PPO; `lp` the exact
    deterministic optimum."""
    expert_rl_epochs: int | None = None
    expert_episodes: int | None = None
    """Trajectories in the expert store (None: 100 on MuJoCo, as the thesis code, else 50)."""
    params: dict[str, Any] = field(default_factory=dict)


CELLS: tuple[Cell, ...] = (
    Cell(
        "icl-gridworld-a",
        "4.2/4.3",
        "iclpipe/GridworldA-v0",
        "icl",
        {"cmse": 0.08, "nad": 0.36},
        expert_solver="soft",
    ),
    Cell(
        "icl-gridworld-b",
        "4.2/4.3",
        "iclpipe/GridworldB-v0",
        "icl",
        {"cmse": 0.04, "nad": 1.26},
        expert_solver="soft",
    ),
    Cell("icl-cartpole-mr", "4.2/4.3", "iclpipe/CartPoleMR-v0", "icl", {"cmse": 0.02, "nad": 1.63}),
    Cell(
        "icl-cartpole-mid", "4.2/4.3", "iclpipe/CartPoleMid-v0", "icl", {"cmse": 0.08, "nad": 3.04}
    ),
    Cell(
        "icl-slip-0.1",
        "A.1/A.2",
        "iclpipe/GridworldASlip01-v0",
        "icl",
        {"cmse": 0.02, "nad": 0.45},
        expert_rl_epochs=300,
    ),
    Cell(
        "icl-slip-0.3",
        "A.1/A.2",
        "iclpipe/GridworldASlip03-v0",
        "icl",
        {"cmse": 0.03, "nad": 1.13},
        expert_rl_epochs=300,
    ),
    Cell(
        "icl-slip-0.5",
        "A.1/A.2",
        "iclpipe/GridworldASlip05-v0",
        "icl",
        {"cmse": 0.08, "nad": 1.29},
        expert_rl_epochs=300,
    ),
    Cell(
        "iclbd-gridworld",
        "5.2-5.4",
        "iclpipe/GridworldA-v0",
        "icl-beta-delta",
        {"cmse": 0.08, "nad": 1.24, "satisfaction": 0.86},
        expert_solver="soft",
    ),
    Cell(
        "iclbd-log-gridworld",
        "5.2-5.4",
        "iclpipe/GridworldA-v0",
        "icl-beta-delta",
        {"cmse": 0.08, "nad": 1.24, "satisfaction": 0.86},
        expert_solver="soft",
        params={"beta_delta": "log"},
    ),
    Cell(
        "ipcl-gridworld",
        "5.2-5.4",
        "iclpipe/GridworldA-v0",
        "ipcl",
        {"cmse": 0.07, "nad": 0.57, "satisfaction": 0.72},
        expert_solver="soft",
    ),
    Cell(
        "iclbd-cartpole",
        "5.2-5.4",
        "iclpipe/CartPole-v0",
        "icl-beta-delta",
        {"cmse": 0.33, "nad": 4.86, "satisfaction": 0.95},
    ),
    Cell(
        "ipcl-cartpole",
        "5.2-5.4",
        "iclpipe/CartPole-v0",
        "ipcl",
        {"cmse": 0.17, "nad": 3.10, "satisfaction": 0.71},
    ),
    Cell("icl-ant", "4.4/4.5", "iclpipe/AntConstrained-v0", "icl", {"cmse": 0.07, "nad": 6.84}),
    Cell(
        "icl-halfcheetah",
        "4.4/4.5",
        "iclpipe/HalfCheetahConstrained-v0",
        "icl",
        {"cmse": 0.05, "nad": 10.16},
    ),
    Cell(
        "iclbd-ant",
        "5.2-5.4",
        "iclpipe/AntConstrainedIPCL-v0",
        "icl-beta-delta",
        {"cmse": 0.02, "nad": 3.67, "satisfaction": 0.85},
    ),
    Cell(
        "iclbd-halfcheetah",
        "5.2-5.4",
        "iclpipe/HalfCheetahConstrainedIPCL-v0",
        "icl-beta-delta",
        {"cmse": 0.16, "nad": 7.33, "satisfaction": 0.72},
    ),
    # IPCL on the robots with Table B.7's expert weight alpha 1 and its shorter adjustment
    # (10 x 10 steps on Ant, 5 x 5 on HalfCheetah). On HalfCheetah the indicator's smoothing
    # is 25 = (beta / 3)^2, not the thesis code's 0.1, whose loss is flat over that robot's Jc
    # range (CHANGELOG.md).
    Cell(
        "ipcl-ant",
        "5.2-5.4",
        "iclpipe/AntConstrainedIPCL-v0",
        "ipcl",
        {"cmse": 0.13, "nad": 2.75, "satisfaction": 0.72},
        params={"alpha": 1.0, "adjust_outer": 10, "adjust_inner": 10},
    ),
    Cell(
        "ipcl-halfcheetah",
        "5.2-5.4",
        "iclpipe/HalfCheetahConstrainedIPCL-v0",
        "ipcl",
        {"cmse": 0.08, "nad": 6.62, "satisfaction": 0.61},
        params={"alpha": 1.0, "adjust_outer": 5, "adjust_inner": 5, "ipcl_eps": 25.0},
    ),
    # Baselines: Tables 4.2-4.5 (GAIL-Constraint, ICRL) and 5.2-5.4 (UAICRL).
    *(
        Cell(f"{key}-{env_key}", table, f"iclpipe/{env}-v0", method, values)
        for key, method, table, rows in (
            (
                "gail",
                "gail-constraint",
                "4.2-4.5",
                (
                    ("gridworld-a", "GridworldA", {"cmse": 0.31, "nad": 1.76}),
                    ("gridworld-b", "GridworldB", {"cmse": 0.25, "nad": 1.29}),
                    ("cartpole-mr", "CartPoleMR", {"cmse": 0.12, "nad": 1.80}),
                    ("cartpole-mid", "CartPoleMid", {"cmse": 0.25, "nad": 7.23}),
                    ("ant", "AntConstrained", {"cmse": 0.17, "nad": 8.02}),
                    ("halfcheetah", "HalfCheetahConstrained", {"cmse": 0.20, "nad": 14.38}),
                ),
            ),
            (
                "icrl",
                "icrl",
                "4.2-4.5",
                (
                    ("gridworld-a", "GridworldA", {"cmse": 0.11, "nad": 1.73}),
                    ("gridworld-b", "GridworldB", {"cmse": 0.21, "nad": 2.15}),
                    ("cartpole-mr", "CartPoleMR", {"cmse": 0.21, "nad": 12.32}),
                    ("cartpole-mid", "CartPoleMid", {"cmse": 0.27, "nad": 13.21}),
                    ("ant", "AntConstrained", {"cmse": 0.41, "nad": 9.50}),
                    ("halfcheetah", "HalfCheetahConstrained", {"cmse": 0.35, "nad": 7.50}),
                ),
            ),
            (
                "uaicrl",
                "uaicrl",
                "5.2-5.4",
                (
                    ("gridworld", "GridworldA", {"cmse": 0.37, "nad": 4.07, "satisfaction": 0.00}),
                    ("cartpole", "CartPole", {"cmse": 0.59, "nad": 3.04, "satisfaction": 1.00}),
                    (
                        "ant",
                        "AntConstrainedIPCL",
                        {"cmse": 0.22, "nad": 3.20, "satisfaction": 0.00},
                    ),
                    (
                        "halfcheetah",
                        "HalfCheetahConstrainedIPCL",
                        {"cmse": 0.31, "nad": 13.08, "satisfaction": 0.00},
                    ),
                ),
            ),
        )
        for env_key, env, values in rows
    ),
    # Table 6.1: ICL's NAD with the x position as the only input vs with every state and action
    # feature, on the IPCL / feature-selection chapters' robots (no CMSE: the grid is over x).
    *(
        Cell(
            f"icl61-{robot.lower()}-{inputs}",
            "6.1",
            f"iclpipe/{robot}ConstrainedIPCL-v0",
            "icl",
            {"nad": nad},
            params={"features": "all"} if inputs == "all" else {},
        )
        for robot, inputs, nad in (
            ("HalfCheetah", "x", 3.43),
            ("HalfCheetah", "all", 5.20),
            ("Ant", "x", 2.49),
            ("Ant", "all", 2.95),
        )
    ),
    Cell("icl-gridworld-o", "Fig. 5.2", "iclpipe/GridworldO-v0", "icl", expert_solver="soft"),
    Cell(
        "iclbd-gridworld-o",
        "Fig. 5.2",
        "iclpipe/GridworldO-v0",
        "icl-beta-delta",
        expert_solver="soft",
    ),
    Cell("ipcl-gridworld-o", "Fig. 5.2", "iclpipe/GridworldO-v0", "ipcl", expert_solver="soft"),
)
METRICS = ("cmse", "cmse_skill", "iou", "nad", "satisfaction", "true_satisfaction")
THESIS_METRICS = ("cmse", "nad", "satisfaction")


def _expert(cell: Cell, work: Path) -> Path:
    from iclpipe.demos.rollouts import RolloutsParams, ingest_rollouts
    from iclpipe.envs.registry import get_spec

    name = cell.env.split("/")[-1]
    if cell.expert_solver != "auto":
        name += f"-{cell.expert_solver}"
    path = work / "experts" / name
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        mujoco = get_spec(cell.env).family == "mujoco"
        episodes = cell.expert_episodes or (100 if mujoco else 50)
        params = RolloutsParams(
            env=cell.env,
            policy=cell.expert_policy,
            episodes=episodes,
            seed=0,
            rl_epochs=cell.expert_rl_epochs,
            solver=cell.expert_solver,
        )
        print(f"  making expert store {path} ...", flush=True)
        ingest_rollouts(params, path)
    return path


def _record_path(records: Path, cell: Cell, seed: int) -> Path:
    return records / cell.key / f"seed{seed}.json"


def _recorded(records: Path | None, cell: Cell, seed: int) -> dict[str, Any] | None:
    """A committed run record's metrics (with cpu_seconds), or None when there is none."""
    if records is None or not _record_path(records, cell, seed).is_file():
        return None
    record = json.loads(_record_path(records, cell, seed).read_text())
    return {**record["metrics"], "cpu_seconds": record["cpu_seconds"], **_origin(record["lineage"])}


def _grid_costs(cell: Cell, out: Path) -> dict[str, Any] | None:
    """The run's learned cost at every point of its env's metric grid (what CMSE compares),
    or None where the constraint's inputs are not the grid's (Table 6.1's all-feature runs,
    envs without a thesis grid) or the run has no constraint file."""
    from iclpipe.constraints.network import load_constraint
    from iclpipe.envs.registry import get_spec
    from iclpipe.metrics.cmse import constraint_on_grid

    spec = get_spec(cell.env)
    grid = spec.metric_grid
    weights = out / "constraint.safetensors"
    if grid is None or not weights.is_file():
        return None
    net = load_constraint(weights)
    if tuple(net.feature_names) != tuple(spec.constraint_features):
        return None
    # The values CMSE compares: the same grid evaluation the metric makes.
    values = constraint_on_grid(net.numpy_fn(), grid).reshape(-1)
    return {
        "grid": grid.name,
        "axes": list(grid.axis_names),
        "points": [[float(v) for v in row] for row in grid.points()],
        "values": [round(float(v), 6) for v in values],
    }


def _write_record(
    records: Path, cell: Cell, seed: int, out: Path, cpu_seconds: float | None
) -> None:
    """Keep a finished run's small files (metrics, resolved params, history, lineage) and its
    learned cost on the metric grid in one JSON under --records: run directories live in
    --work, which a new machine does not have, and the table and the figure must be rebuilt
    from what the repository holds."""

    def load(name: str) -> Any:
        return json.loads((out / name).read_text())

    record = {
        "cell": cell.key,
        "seed": seed,
        "metrics": load("metrics.json"),
        "cpu_seconds": cpu_seconds,
        "params": load("params.json"),
        "history": load("history.json"),
        "lineage": load("lineage.json"),
        "grid_costs": _grid_costs(cell, out),
    }
    _store_record(records, cell, seed, record)


def _store_record(records: Path, cell: Cell, seed: int, record: dict[str, Any]) -> None:
    path = _record_path(records, cell, seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(record, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    tmp.replace(path)


def _add_grid_costs(records: Path, cell: Cell, seed: int, out: Path) -> None:
    """Give a record written before records held the grid costs those of its run directory,
    when that directory is still here; nothing else in the record changes."""
    path = _record_path(records, cell, seed)
    record = json.loads(path.read_text())
    if "grid_costs" in record or not (out / "metrics.json").is_file():
        return
    if json.loads((out / "metrics.json").read_text()) != record["metrics"]:
        return  # another run under the same name: its weights are not this record's
    record["grid_costs"] = _grid_costs(cell, out)
    _store_record(records, cell, seed, record)


def _run(
    cell: Cell, seed: int, work: Path, overrides: dict[str, Any], records: Path | None = None
) -> dict[str, Any]:
    from iclpipe.constraints.learn_stage import LearnParams, learn

    out = work / "runs" / cell.key / f"seed{seed}"
    cpu_file = out.parent / f"seed{seed}.cpu.json"
    if (out / "metrics.json").is_file():
        metrics = dict(json.loads((out / "metrics.json").read_text()))
        if cpu_file.is_file():
            metrics.update(json.loads(cpu_file.read_text()))
        metrics.update(_made(out))
        if records is not None and not _record_path(records, cell, seed).is_file():
            _write_record(records, cell, seed, out, metrics.get("cpu_seconds"))
        elif records is not None:
            _add_grid_costs(records, cell, seed, out)
        return metrics
    recorded = _recorded(records, cell, seed)
    if recorded is not None:
        return recorded
    out.parent.mkdir(parents=True, exist_ok=True)
    expert = _expert(cell, work)
    given = {**cell.params, **overrides}
    if given.get("features") == "all":
        from iclpipe.envs.registry import get_spec

        given["features"] = get_spec(cell.env).feature_names
    params = LearnParams(expert=str(expert), env=cell.env, method=cell.method, seed=seed, **given)
    # CPU seconds beside wall seconds: on a shared machine the wall time mostly measures the
    # other jobs; CPU time is what one dedicated core would need.
    cpu0 = time.process_time()
    metrics = learn(params, out)
    cpu = {"cpu_seconds": round(time.process_time() - cpu0, 1)}
    cpu_file.write_text(json.dumps(cpu))
    if records is not None:
        _write_record(records, cell, seed, out, cpu["cpu_seconds"])
    return {**metrics, **cpu, **_made(out)}


def _made(out: Path) -> dict[str, Any]:
    """The code version and host a run directory's lineage records."""
    if not (out / "lineage.json").is_file():
        return {}
    return _origin(json.loads((out / "lineage.json").read_text()))


def _origin(lineage: dict[str, Any]) -> dict[str, Any]:
    return {"code_version": lineage.get("code_version"), "host": lineage.get("host")}


def _stat(values: list[float]) -> str:
    if not values:
        return "n/a"
    mean = sum(values) / len(values)
    std = math.sqrt(sum((v - mean) ** 2 for v in values) / len(values)) if len(values) > 1 else 0.0
    return f"{mean:.3f} ± {std:.3f}"


def _row(cell: Cell, runs: list[dict[str, Any]]) -> str:
    head = f"| {cell.key} | {cell.env.split('/')[-1]} | {cell.method} | {cell.expert_solver} | "
    if not runs:
        cols = ["no record"] * len(METRICS)
        return (
            head
            + " | ".join(_beside_thesis(c, cell, m) for c, m in zip(cols, METRICS, strict=True))
            + " | – | – | 0 |"
        )
    cols = []
    for m in METRICS:
        vals = [float(r[m]) for r in runs if r.get(m) is not None]
        cols.append(_beside_thesis(_stat(vals), cell, m))
    wall = [float(r["wall_seconds"]) for r in runs]
    cpu = [float(r["cpu_seconds"]) for r in runs if r.get("cpu_seconds") is not None]
    return (
        head
        + " | ".join(cols)
        + f" | {_stat(wall)} s | {_stat(cpu)} s | "
        + f"{len(runs)} (seeds {','.join(str(r['seed']) for r in runs)}) |"
    )


def _beside_thesis(value: str, cell: Cell, metric: str) -> str:
    """A table value, with the thesis's in brackets for the metrics the thesis reports."""
    return f"{value} [{_thesis(cell, metric)}]" if metric in THESIS_METRICS else value


def _thesis(cell: Cell, metric: str) -> str:
    value = cell.thesis.get(metric)
    return "–" if value is None else f"{value:.2f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--cells", default="all", help="comma-separated cell keys, or 'all'")
    ap.add_argument("--seeds", type=int, default=5, help="seeds per cell (1..N)")
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--work", type=Path, default=Path("/tmp/iclpipe-repro"))
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "reproduction.md")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=JSON",
        help="override a LearnParams field for every run, e.g. --set iterations=5",
    )
    ap.add_argument(
        "--records",
        default=None,
        help="folder where each finished run's metrics, params, history and lineage "
        "are kept as one JSON (commit them), and a run recorded there is not run "
        "again; default benchmarks/results/reproduction, or none with --set "
        "(a record holds the cell's own settings); 'none' turns it off",
    )
    ap.add_argument(
        "--report-only",
        action="store_true",
        help="do not run anything: tabulate the finished runs under --work and in --records",
    )
    ap.add_argument(
        "--interleave",
        action="store_true",
        help="run seed 1 of every selected cell first, then seed 2, ...",
    )
    ap.add_argument(
        "--notes",
        type=Path,
        default=ROOT / "benchmarks" / "results" / "reproduction" / "notes.md",
        help="the notes (Markdown) to add under the tables: how the rows were made and what the "
        "records show (default: the committed notes beside the records)",
    )
    ap.add_argument(
        "--figure",
        type=Path,
        default=None,
        help="also draw every selected cell's learned cost over x (the MuJoCo "
        "cells: one panel per cell, each seed and their mean, the true cost "
        "dashed) into this PNG, from the records or run directories",
    )
    ap.add_argument("--list", action="store_true", help="list the cells and exit")
    args = ap.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    if args.list:
        for c in CELLS:
            print(f"{c.key:20s} {c.table:8s} {c.env:30s} {c.method:15s} thesis {c.thesis}")
        return 0
    keys = [c.key for c in CELLS] if args.cells == "all" else args.cells.split(",")
    unknown = sorted(set(keys) - {c.key for c in CELLS})
    if unknown:
        ap.error(f"unknown cells {unknown}; see --list")
    overrides = {k: json.loads(v) for k, v in (s.split("=", 1) for s in args.set)}
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    results: dict[str, list[dict[str, Any]]] = {c.key: [] for c in CELLS if c.key in keys}
    chosen = [c for c in CELLS if c.key in keys]
    if args.interleave:  # seed 1 of every cell, then seed 2, ...: every cell gets a first run
        order = [(c, seed) for seed in seeds for c in chosen]
    else:
        order = [(c, seed) for c in chosen for seed in seeds]
    default_records = None if overrides else ROOT / "benchmarks" / "results" / "reproduction"
    records = (
        default_records
        if args.records is None
        else None
        if args.records == "none"
        else Path(args.records)
    )
    for cell, seed in order:
        done = (args.work / "runs" / cell.key / f"seed{seed}" / "metrics.json").is_file() or (
            records is not None and _record_path(records, cell, seed).is_file()
        )
        if args.report_only and not done:
            continue
        t0 = time.perf_counter()
        print(f"{cell.key} seed {seed} ...", flush=True)
        metrics = _run(cell, seed, args.work, overrides, records)
        results[cell.key].append(metrics)
        print(
            f"  cmse {metrics['cmse']} nad {metrics['nad']} sat {metrics['satisfaction']} "
            f"({time.perf_counter() - t0:.0f} s)",
            flush=True,
        )
        _write(args, keys, results)
    _write(args, keys, results)
    if args.figure is not None:
        _figure(args.figure, [c for c in CELLS if c.key in keys], results, args.work, records)
    print(args.out.read_text())
    return 0


def _seed_costs(cell: Cell, seed: int, work: Path, records: Path | None) -> dict[str, Any] | None:
    """One run's grid costs: from its record when it has them, else from its run directory."""
    if records is not None and _record_path(records, cell, seed).is_file():
        costs = json.loads(_record_path(records, cell, seed).read_text()).get("grid_costs")
        if costs is not None:
            return dict(costs)
    out = work / "runs" / cell.key / f"seed{seed}"
    return _grid_costs(cell, out) if (out / "metrics.json").is_file() else None


def _figure(
    path: Path,
    cells: list[Cell],
    results: dict[str, list[dict[str, Any]]],
    work: Path,
    records: Path | None,
) -> None:
    """Figures 4.14 / 4.16 for every cell with a one-input grid: the learned cost over x of
    each seed, their mean, and the true cost."""
    import numpy as np

    from iclpipe.envs.registry import get_spec
    from iclpipe.report.learning import constraint_curves_panels

    panels = []
    for cell in cells:
        curves: dict[str, Any] = {}
        xs = None
        for run in results.get(cell.key, []):
            costs = _seed_costs(cell, int(run["seed"]), work, records)
            if costs is None or len(costs["axes"]) != 1:
                continue
            xs = np.asarray(costs["points"], dtype=np.float64)[:, 0]
            curves[f"seed {run['seed']}"] = np.asarray(costs["values"], dtype=np.float64)
        if xs is None:
            continue
        seeds = len(curves)
        curves["mean"] = np.mean(list(curves.values()), axis=0)
        true_fn = get_spec(cell.env).cost_on_features
        truth = (
            None
            if true_fn is None
            else np.asarray(true_fn(xs[:, None]), dtype=np.float64).reshape(-1)
        )
        panels.append(
            (
                f"{cell.key}: {cell.method} on {cell.env.split('/')[-1]}, "
                f"{seeds} seed{'s' if seeds > 1 else ''}",
                xs,
                curves,
                truth,
            )
        )
    if not panels:
        print(f"no cell with a one-input grid has finished runs; {path} not drawn")
        return
    constraint_curves_panels(path, panels, x_label="x", emphasis="mean")
    print(f"figure: {path} ({len(panels)} cells)")


def _write(
    args: argparse.Namespace, keys: list[str], results: dict[str, list[dict[str, Any]]]
) -> None:
    from iclpipe.provenance import code_version

    lines = [
        "# Reproduction of the thesis tables",
        "",
        "Mean ± std over seeds (population std), thesis value in brackets; wall and CPU",
        "seconds per run (the machine is shared: wall time includes waiting for other jobs).",
        "Cells marked `no record` have no committed run record (and no finished run under",
        "--work): they were not rerun since records began. Expert: the demonstrator of the",
        "cell's expert store (`soft`: the maximum-entropy soft-VI expert; `auto`: the exact LP",
        "on gridworlds, PPO with the true cost elsewhere).",
        "",
        f"Command: `{' '.join(['python', 'benchmarks/reproduce_thesis.py', *args.argv])}`  ",
        f"Machine: {platform.platform()}, {platform.processor() or platform.machine()}, "
        f"{_cpus()} CPU cores visible, torch single-threaded per run; code {code_version()}",
    ]
    tables = list(dict.fromkeys(c.table for c in CELLS if c.key in keys))
    for table in tables:
        lines += [
            "",
            f"## {'' if table.startswith('Fig') else 'Table '}{table}",
            "",
            "| Cell | Env | Method | Expert | CMSE [thesis] | CMSE skill | IoU | NAD [thesis] "
            "| Satisfaction [thesis] | True satisfaction | Wall per run | CPU per run | Runs |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for cell in CELLS:
            if cell.key in keys and cell.table == table:
                lines.append(_row(cell, results.get(cell.key, [])))
    made = sorted(
        {
            (str(r.get("code_version")), str(r.get("host")))
            for runs in results.values()
            for r in runs
            if r.get("code_version")
        }
    )
    if made:
        lines += [
            "",
            "Runs made at code (host): " + ", ".join(f"{code} ({host})" for code, host in made),
        ]
    if args.notes.is_file():
        text = args.notes.read_text(encoding="utf-8").split("-->", 1)[-1].strip()
        lines += ["", text]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n", encoding="utf-8")


def _cpus() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 0


if __name__ == "__main__":
    raise SystemExit(main())
