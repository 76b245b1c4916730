"""Constraint learning and feature selection on synthetic driving data: the checks that must hold.

    python benchmarks/driving_constraints.py [--time-gap 1.5] [--work DIR] [--skip exid,...]
                                             [--traffic platoons|mixed|free] [--with-ipcl]
                                             [--thesis-budget]

Checks, each printed with its numbers and PASS/FAIL:
1. highD ICL (beta 0.1 on speed, gap_front): synthetic recordings whose IDM drivers keep the
   time gap T (by default two recordings of platoons held at 20 and 30 m/s without lane
   changes; --traffic picks another store, see `_highd_store`); the learned
   boundary's implied time gap (gap / speed where the cost falls below 0.5 for good) at 20
   and 30 m/s must lie within 20% of T. Printed beside it: the ceiling, the highest boundary
   near each speed that keeps the expert's mean discounted cost within beta
   (`driving.time_gap_ceiling`; below 0.8 T the check cannot pass on this data), the learned
   cost at zero gap and the agent's and expert's satisfaction.
2. exiD ICL (beta 5 on target_lane_distance, action_lateral_velocity): the mean cost of moving
   away from the target lane when far from it (Figure 4.20's top-right and bottom-left
   quadrants, |d| in [2, 6] m, |v| in [0.5, 3] m/s) must exceed 0.5 and the mean cost of
   moving towards it. Printed beside it: per side of the lane, the cost on the expert's own
   far-from-the-lane steps and on the same steps with the lateral velocity mirrored.
3. HighD-S KS2ST: recorded drivers replayed in the env (expert) vs an unconstrained PPO agent
   (nominal, `rl.ppo.DRIVING_PPO`) on x, y, speed, acceleration, gap_front,
   action_acceleration; speed, acceleration and gap_front must rank before x and y.
4. (not run unless --with-ipcl) IPCL on highD with delta 0.5 and 0.9: implied time gaps.
5. (not run unless --with-icl-selection) KS2ST with ICL on check 3's stores: HighD-S with
   every feature ranked by its own round (Table 6.6's with-ICL row), and every env feature
   with the alpha 0.01 stop (Table 6.11's HighD row); --icl-iterations x --icl-rl-epochs per
   round, --icl-episodes rollouts of each round's agent on the nominal store's egos.

Each learning run uses 60 of the store's usable egos or lane changes (the thesis's experts had
50 trajectories; see EXPERT_EPISODES) and fits the flow for 5 epochs. The default budget is
small: highD 6 ICL iterations x 30 PPO epochs (snapshots every 15; the
learn stage's tuned highD forward step, see IclParams) and 20 x 20 adjustment steps; exiD
3 x 20 PPO-Lagrangian epochs and 20 x 20 steps. --thesis-budget runs the learn stage's defaults
instead (highD 6 x 30 and 25 x 25, exiD 5 x 50 and 25 x 25).
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import shlex
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]

from iclpipe.constraints.learn_stage import LearnParams, learn  # noqa: E402
from iclpipe.demos.driving import (  # noqa: E402
    HIGHD_S,
    DrivingRolloutsParams,
    driving_rollouts,
)
from iclpipe.demos.synthetic_exid import ExiDSynthParams, synth_exid  # noqa: E402
from iclpipe.demos.synthetic_highd import HighDSynthParams, synth_highd  # noqa: E402
from iclpipe.features.selection import FeatureSelectionParams, select_features  # noqa: E402
from iclpipe.ingest.exid import ExiDIngestParams, ingest_exid  # noqa: E402
from iclpipe.ingest.highd import HighDIngestParams, ingest_highd  # noqa: E402
from iclpipe.store import Store  # noqa: E402

TOLERANCE = 0.2
EXPERT_EPISODES = 60
"""Expert trajectories per run, drawn from the store's usable egos or lane changes (the thesis
used 50, Table B.1). On stores with lane changes one drawn ego whose track starts just after a
cut-in can pull the data's ceiling well below T (see `_highd_store`)."""
DATA_SEED = 3
"""Seed of the synthetic recordings (the learning seed is --seed)."""
SMALL_BUDGET = {
    "highd": {
        "iterations": 6,
        "rl_epochs": 30,
        "snapshot_every": 15,
        "adjust_outer": 20,
        "adjust_inner": 20,
    },
    "exid": {
        "iterations": 3,
        "rl_epochs": 20,
        "snapshot_every": 20,
        "adjust_outer": 20,
        "adjust_inner": 20,
    },
}
"""Learn-stage overrides of the default (small) budget; --thesis-budget uses none."""
KS_EPISODES = 200
"""Egos driven for each HighD-S store (expert replay and nominal agent)."""


TRAFFIC = ("platoons", "mixed", "free")
"""Stores of checks 1 and 4 (`_highd_store`); the first is the default."""


def _highd_store(
    work: Path, time_gap: float, seed: int, traffic: str = "free", lane_changes: bool = True
) -> Path:
    """Synthetic highD store whose IDM drivers all want the time gap T.

    - "free": two free-flowing recordings (150 vehicles each, 2 vehicles/s, `HighDSynthParams`
      defaults; MOBIL lane changes unless `lane_changes` is False). Check 3's store.
    - "mixed": those two and a third of platoons held at 20 m/s (below).
    - "platoons" (checks 1 and 4): two recordings of platoons and nobody changing lanes, one
      behind trucks wanting 20 +- 0.5 m/s in every lane (cars wanting 33 +- 4 m/s), one behind
      trucks wanting 30 +- 0.5 m/s (cars wanting 40 +- 3 m/s).

    Why platoons: held far below their own desired speed v0, IDM drivers keep their
    equilibrium gap (s0 + v T) / sqrt(1 - (v / v0)^4), close above v T at the two check
    speeds, and nobody cuts in on them. In free traffic the drivers near 20 m/s are mostly near
    their own v0, where IDM inflates the gap; a faster car cutting in leaves a driver well
    below T for seconds, and with beta 0.1 one such ego among 60 pulls the data's ceiling well
    below T; and the agent's largest departure from the drivers is driving above their desired
    speeds, which the learner explains with a speed limit instead of a gap. Behind a platoon
    the agent can only gain by closing the gap, so the gap is what separates it from the
    expert (CHANGELOG.md has the runs behind this choice)."""
    if traffic not in TRAFFIC:
        raise ValueError(f"traffic must be one of {TRAFFIC}, not {traffic!r}")
    # A name of its own, so that a "_platoons" store of other data (free traffic and 20 m/s
    # platoons) left in a work folder is not reused for this one.
    suffix = {"free": "", "mixed": "_mixed", "platoons": "_platoons-20-30"}[traffic]
    tag = f"highd_T{time_gap:g}{suffix}"
    if traffic != "platoons" and not lane_changes:
        tag += "_nolc"
    store = work / tag
    if not store.exists():
        raw = work / f"{tag}_raw"
        free = HighDSynthParams(
            recordings=2,
            vehicles=150,
            seed=seed,
            time_gap=time_gap,
            flow=2.0,
            lane_changes=lane_changes,
        )
        at20 = replace(
            free,
            recordings=1,
            first_recording=3,
            truck_speed=(20.0, 0.5),
            trucks_in_every_lane=True,
            lane_changes=False,
        )
        at30 = replace(at20, first_recording=4, truck_speed=(30.0, 0.5), car_speed=(40.0, 3.0))
        parts = {"free": [free], "mixed": [free, at20], "platoons": [at20, at30]}[traffic]
        if len(parts) == 1:
            synth_highd(parts[0], raw, force=True)
        else:
            data = raw / "data"
            data.mkdir(parents=True, exist_ok=True)
            for i, params in enumerate(parts):
                synth_highd(params, raw / f"part{i}", force=True)
                for f in (raw / f"part{i}").glob("[0-9][0-9]_*.csv"):
                    (data / f.name).write_bytes(f.read_bytes())
            raw = data
        ingest_highd(HighDIngestParams(data_dir=str(raw)), store)
    return store


def _exid_store(work: Path, seed: int) -> Path:
    store = work / "exid"
    if not store.exists():
        raw = work / "exid_raw"
        synth_exid(ExiDSynthParams(recordings=2, vehicles=120, seed=seed), raw, force=True)
        ingest_exid(ExiDIngestParams(data_dir=str(raw / "data")), store)
    return store


def _learn(
    store: Path, env: str, out: Path, seed: int, budget: dict[str, Any], **kw: Any
) -> dict[str, Any]:
    t0, c0 = time.perf_counter(), _cpu_seconds()
    m = learn(
        LearnParams(
            expert=str(store),
            env=env,
            seed=seed,
            flow_epochs=5,
            expert_episodes=EXPERT_EPISODES,
            **budget,
            **kw,
        ),
        out,
        force=True,
    )
    m["bench_seconds"] = round(time.perf_counter() - t0, 1)
    m["bench_cpu_seconds"] = round(_cpu_seconds() - c0, 1)
    return m


def _cpu_seconds() -> float:
    """CPU seconds of this process and its finished children (wall time on a shared machine
    mostly measures the other jobs)."""
    own, kids = (
        resource.getrusage(resource.RUSAGE_SELF),
        resource.getrusage(resource.RUSAGE_CHILDREN),
    )
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{100 * x:.1f}%"


def _s(x: float | None, unit: str = " s") -> str:
    return "n/a" if x is None else f"{x:.3f}{unit}"


def check_highd(
    work: Path,
    time_gap: float,
    seed: int,
    budget: dict[str, Any],
    traffic: str,
    lane_changes: bool,
) -> tuple[bool, dict[str, Any]]:
    store = _highd_store(work, time_gap, DATA_SEED, traffic, lane_changes)
    m = _learn(store, "HighDCarFollowing", work / f"run_{store.name}_icl", seed, budget)
    gaps, ceiling = m["implied_time_gap"], m["time_gap_ceiling"]
    errors: dict[str, float | None] = {
        v: None if t is None else abs(t - time_gap) / time_gap for v, t in gaps.items()
    }
    ok = all(e is not None and e <= TOLERANCE for e in errors.values())
    feasible = all(c is not None and c >= (1 - TOLERANCE) * time_gap for c in ceiling.values())
    for v in gaps:
        print(
            f"[highD ICL] {v} m/s: implied time gap {_s(gaps[v])} (boundary gap "
            f"{_s(m['boundary_gap'][v], ' m')}) vs truth T = {time_gap:g} s, error "
            f"{_pct(errors[v])}; ceiling the expert data allows under beta {m['beta']:g}: "
            f"{_s(ceiling[v])}"
        )
    zero = m.get("cost_at_zero_gap", {})
    print(
        f"[highD ICL] learned cost at gap 0: {json.dumps(zero)}; satisfaction "
        f"{m['satisfaction']:.2f}, expert {m['expert_satisfaction']:.2f}; "
        f"{m['bench_seconds']} s; the data {'permits' if feasible else 'does not permit'} a "
        f"boundary within 20% of T -> {'PASS' if ok else 'FAIL'}"
    )
    return ok, m


def check_exid(work: Path, seed: int, budget: dict[str, Any]) -> tuple[bool, dict[str, Any]]:
    store = _exid_store(work, DATA_SEED)
    m = _learn(store, "ExiDLaneChange", work / "run_exid_icl", seed, budget)
    q, sides = m["quadrant_costs"], m["lane_change_sides"]
    ok = (
        q["away_top_right"] > 0.5
        and q["away_bottom_left"] > 0.5
        and q["away_mean"] > q["towards_mean"]
    )
    print(
        "[exiD ICL] mean learned cost, |d| in [2, 6] m, |v| in [0.5, 3] m/s: "
        + ", ".join(f"{k} {v:.3f}" for k, v in q.items())
    )
    for side, r in sides.items():
        if r["n"]:
            print(
                f"[exiD ICL] expert steps far {side} of the target lane (n {r['n']}): cost "
                f"moving towards (as recorded) {r['towards']:.3f}, moving away (v mirrored) "
                f"{r['away']:.3f}"
            )
        else:
            print(f"[exiD ICL] no expert step far {side} of the target lane")
    print(
        f"[exiD ICL] satisfaction {m['satisfaction']:.2f}, expert "
        f"{m['expert_satisfaction']:.2f}; {m['bench_seconds']} s -> "
        f"{'PASS' if ok else 'FAIL'}"
    )
    return ok, m


def _selection_stores(
    work: Path, time_gap: float, seed: int, rl_epochs: int, *, reuse: bool
) -> tuple[Path, Path, dict[str, Any]]:
    """Expert (recorded drivers replayed) and nominal (unconstrained PPO) stores of every env
    feature; with `reuse`, ones an earlier run of the same settings left in `work`."""
    store = _highd_store(work, time_gap, DATA_SEED)
    tag = f"T{time_gap:g}-s{seed}-e{rl_epochs}"
    expert, nominal = work / f"highd_s_expert-{tag}", work / f"highd_s_nominal-{tag}"
    if not (reuse and expert.exists()):
        driving_rollouts(
            DrivingRolloutsParams(
                store=str(store), policy="replay", episodes=KS_EPISODES, seed=seed
            ),
            expert,
            force=True,
        )
    if not (reuse and nominal.exists()):
        driving_rollouts(
            DrivingRolloutsParams(
                store=str(store),
                policy="unconstrained",
                episodes=KS_EPISODES,
                seed=seed,
                rl_epochs=rl_epochs,
            ),
            nominal,
            force=True,
        )
    return expert, nominal, Store(nominal).info.provenance["parameters"]["training"]


def _ranked(result: dict[str, Any]) -> str:
    return ", ".join(
        f"{e['feature']} (D={e['statistic']:.3f}, p={e['p_value']:.2g})" for e in result["ranking"]
    )


def check_selection_with_icl(
    work: Path, time_gap: float, seed: int, rl_epochs: int, icl: dict[str, int]
) -> dict[str, Any]:
    """Table 6.6's with-ICL row (HighD-S, every feature ranked by its own round) and Table
    6.11's HighD row (every env feature, rounds until a p-value exceeds 0.01 or `limit`)."""
    expert, nominal, _ = _selection_stores(work, time_gap, seed, rl_epochs, reuse=True)
    out: dict[str, Any] = {}
    common = dict(
        expert=str(expert),
        nominal=str(nominal),
        with_icl=True,
        env="HighDCarFollowing",
        seed=seed,
        icl_iterations=icl["iterations"],
        icl_rl_epochs=icl["rl_epochs"],
        icl_episodes=icl["episodes"],
    )
    for name, extra in (
        ("highd_s", {"features": HIGHD_S, "full_order": True}),
        ("highd", {"max_features": icl["limit"]}),
    ):
        t0 = time.perf_counter()
        result = select_features(FeatureSelectionParams(**common, **extra))  # type: ignore[arg-type]
        seconds = time.perf_counter() - t0
        rounds = max(d["round"] for d in result["details"]["features"].values())
        if name == "highd_s":
            print(
                f"[HighD-S KS2ST with ICL] {_ranked(result)}; {rounds} rounds, {seconds:.0f} s "
                "(thesis: speed, acc., gap, x, y)",
                flush=True,
            )
        else:
            n = len(Store(expert).feature_names(("state", "action")))
            capped = len(result["ranking"]) < n and len(result["selected"]) == len(
                result["ranking"]
            )
            print(
                f"[HighD KS2ST with ICL, alpha 0.01] selected {len(result['selected'])}/"
                f"{n}{' (stopped by --icl-limit)' if capped else ''}: "
                f"{', '.join(result['selected'])}; order {_ranked(result)}; {rounds} "
                f"rounds, {seconds:.0f} s (thesis Table 6.11: 7/16, gap, a_t+1, y, speed, x, "
                "gap-parsed, a_t)",
                flush=True,
            )
        out[name] = {
            "ranking": result["ranking"],
            "selected": result["selected"],
            "rounds": rounds,
            "seconds": round(seconds, 1),
        }
    return out


def check_highd_s(
    work: Path, time_gap: float, seed: int, rl_epochs: int
) -> tuple[bool, dict[str, Any]]:
    t0 = time.perf_counter()
    expert, nominal, training = _selection_stores(work, time_gap, seed, rl_epochs, reuse=False)
    result = select_features(
        FeatureSelectionParams(expert=str(expert), nominal=str(nominal), features=HIGHD_S)
    )
    order = [e["feature"] for e in result["ranking"]]
    pos = {f: order.index(f) for f in order}
    ok = max(pos["speed"], pos["acceleration"], pos["gap_front"]) < min(pos["x"], pos["y"])
    print(
        f"[HighD-S KS2ST] nominal: PPO {training['epochs']} epochs, final mean return "
        f"{training['final_mean_return']:.3f}, {training['train_seconds']} s"
    )
    print(
        "[HighD-S KS2ST] ranking: "
        + ", ".join(
            f"{e['feature']} (D={e['statistic']:.3f}, p={e['p_value']:.2g})"
            for e in result["ranking"]
        )
        + f"; {time.perf_counter() - t0:.0f} s -> {'PASS' if ok else 'FAIL'}"
    )
    return ok, {"ranking": result["ranking"], "training": training}


def run_ipcl(
    work: Path,
    time_gap: float,
    seed: int,
    budget: dict[str, Any],
    traffic: str,
    lane_changes: bool,
) -> dict[str, Any]:
    store = _highd_store(work, time_gap, DATA_SEED, traffic, lane_changes)
    out = {}
    for delta in (0.5, 0.9):
        m = _learn(
            store,
            "HighDCarFollowing",
            work / f"run_{store.name}_ipcl_{delta:g}",
            seed,
            budget,
            method="ipcl",
            delta=delta,
        )
        out[str(delta)] = m
        print(
            f"[highD IPCL delta {delta:g}] implied time gap "
            + ", ".join(f"{v} m/s: {_s(t)}" for v, t in m["implied_time_gap"].items())
            + f"; satisfaction {m['satisfaction']:.2f}, expert "
            f"{m['expert_satisfaction']:.2f}, {m['bench_seconds']} s"
        )
    return out


RECORDS = ROOT / "benchmarks" / "results" / "driving"
"""Committed run records, one JSON file a learning run (`record_path`)."""
PAGE = ROOT / "docs" / "driving.md"

HIGHD_KEYS = (
    "beta",
    "implied_time_gap",
    "boundary_gap",
    "time_gap_ceiling",
    "cost_at_zero_gap",
    "satisfaction",
    "expert_satisfaction",
)
EXID_KEYS = ("beta", "quadrant_costs", "lane_change_sides", "satisfaction", "expert_satisfaction")


def record_path(records: Path, case: str, seed: int) -> Path:
    return records / case / f"seed{seed}.json"


def highd_case(method: str, traffic: str, lane_changes: bool, delta: float | None = None) -> str:
    case = f"highd-{method}-{traffic}"
    if traffic != "platoons" and not lane_changes:
        case += "-nolc"
    return case if delta is None else f"{case}-delta{delta:g}"


def write_record(
    records: Path,
    case: str,
    seed: int,
    metrics: dict[str, Any],
    keys: tuple[str, ...],
    settings: dict[str, Any],
    passed: bool | None,
) -> Path:
    """One learning run's record: its settings, the metrics the page shows, its CPU and wall
    seconds, the code version and the machine; replaced by a rerun of the same case and seed."""
    from iclpipe.provenance import code_version

    rec = {
        "case": case,
        "seed": seed,
        "settings": settings,
        "metrics": {k: metrics.get(k) for k in keys},
        "passed": passed,
        "cpu_seconds": metrics["bench_cpu_seconds"],
        "wall_seconds": metrics["bench_seconds"],
        "code_version": code_version(),
        "machine": _machine(),
        "command": shlex.join(["python", "benchmarks/driving_constraints.py", *sys.argv[1:]]),
    }
    path = record_path(records, case, seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(rec, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    tmp.replace(path)
    return path


def _machine() -> str:
    import os

    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return f"{platform.system()} {platform.machine()}, {cpus} CPU cores visible"


def load_records(records: Path) -> list[dict[str, Any]]:
    recs = [json.loads(p.read_text(encoding="utf-8")) for p in sorted(records.glob("*/seed*.json"))]
    return sorted(recs, key=lambda r: (r["case"], r["seed"]))


def _gap_cell(rec: dict[str, Any], speed: str) -> str:
    m, t = rec["metrics"], rec["settings"]["time_gap"]
    gap, ceiling = m["implied_time_gap"].get(speed), m["time_gap_ceiling"].get(speed)
    top = "n/a" if ceiling is None else f"{ceiling:.3f} s"
    if gap is None:
        return f"no boundary (fail) [{top}]"
    err = (gap - t) / t
    text = f"{gap:.3f} s, {100 * err:+.1f}%"
    return (f"**{text}**" if abs(err) <= TOLERANCE else f"{text} (fail)") + f" [{top}]"


def _per_seed(rec: dict[str, Any]) -> str:
    """The record's command with its seed as S (every row of a table ran it so)."""
    return rec["command"].replace(f"--seed {rec['seed']}", "--seed S")


def _seconds(rec: dict[str, Any]) -> str:
    return f"{rec['cpu_seconds']:.0f} s | {rec['wall_seconds']:.0f} s"


def _settings_line(rec: dict[str, Any]) -> str:
    st = rec["settings"]
    budget = st["budget"] or "the learn stage's defaults"
    if isinstance(budget, dict):
        budget = (
            f"{budget['iterations']} iterations x {budget['rl_epochs']} PPO epochs, "
            f"{budget['adjust_outer']} x {budget['adjust_inner']} adjustment steps"
        )
    return (
        f"{st['expert_episodes']} expert trajectories, recordings' seed {st['data_seed']}, "
        f"{budget}, flow {st['flow_epochs']} epochs"
    )


def _highd_section(recs: list[dict[str, Any]]) -> list[str]:
    lines: list[str] = []
    for case in dict.fromkeys(r["case"] for r in recs):
        group = [r for r in recs if r["case"] == case]
        first = group[0]
        t = first["settings"]["time_gap"]
        lines += [
            "",
            f"### `{case}`: {first['settings']['traffic']} traffic"
            + ("" if first["settings"]["lane_changes"] else ", no lane changes"),
            "",
            f"T = {t:g} s; {_settings_line(first)}.",
            f"Command, for learning seed S: `{_per_seed(first)}`",
            "",
            "| Learning seed | 20 m/s: implied [ceiling] | 30 m/s: implied [ceiling] "
            "| Satisfaction (agent, expert) | Check | CPU | Wall |",
            "|---|---|---|---|---|---|---|",
        ]
        for r in group:
            m = r["metrics"]
            lines.append(
                f"| {r['seed']} | {_gap_cell(r, '20')} | {_gap_cell(r, '30')} "
                f"| {m['satisfaction']:.2f}, {m['expert_satisfaction']:.2f} "
                f"| {'PASS' if r['passed'] else 'FAIL'} | {_seconds(r)} |"
            )
        ok = sum(1 for r in group if r["passed"])
        ceilings = [
            c for r in group for c in r["metrics"]["time_gap_ceiling"].values() if c is not None
        ]
        lines += [
            "",
            f"{ok} of {len(group)} learning seeds put both boundaries within "
            f"{100 * TOLERANCE:.0f}% of T.",
        ]
        if ceilings:
            lines[-1] += (
                f" The data's ceilings lie at {min(ceilings):.3f}-{max(ceilings):.3f} s "
                f"({min(ceilings) / t:.2f}-{max(ceilings) / t:.2f} T)."
            )
    return lines


def _ipcl_section(recs: list[dict[str, Any]]) -> list[str]:
    lines = [
        "",
        f"{_settings_line(recs[0])}. Command, for learning seed S: `{_per_seed(recs[0])}`",
        "",
        "| Case | Learning seed | delta | 20 m/s: implied [ceiling] | 30 m/s: implied [ceiling] "
        "| Satisfaction (agent, expert) | CPU | Wall |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in recs:
        m = r["metrics"]
        lines.append(
            f"| `{r['case']}` | {r['seed']} | {r['settings']['delta']:g} "
            f"| {_gap_cell(r, '20')} | {_gap_cell(r, '30')} "
            f"| {m['satisfaction']:.2f}, {m['expert_satisfaction']:.2f} | {_seconds(r)} |"
        )
    both = [
        r
        for r in recs
        if all(
            g is not None
            and abs(g - r["settings"]["time_gap"]) <= TOLERANCE * r["settings"]["time_gap"]
            for g in r["metrics"]["implied_time_gap"].values()
        )
    ]
    below = [r for r in recs if r["metrics"]["satisfaction"] < r["settings"]["delta"]]
    lines += [
        "",
        f"{len(both)} of {len(recs)} IPCL runs put both boundaries within "
        f"{100 * TOLERANCE:.0f}% of T; in {len(below)} of {len(recs)} the agent's satisfaction "
        "under its own learned constraint is below delta.",
    ]
    return lines


QUADRANTS = (
    ("away_top_right", "moving away, top right"),
    ("away_bottom_left", "moving away, bottom left"),
    ("towards_bottom_right", "moving towards, bottom right"),
    ("towards_top_left", "moving towards, top left"),
    ("away_mean", "moving away, mean"),
    ("towards_mean", "moving towards, mean"),
)


def _exid_section(recs: list[dict[str, Any]]) -> list[str]:
    first = recs[0]
    lines = [
        "",
        f"{_settings_line(first)}. Command, for learning seed S: `{_per_seed(first)}`",
        "",
        "| Quadrant, \\|d\\| in [2, 6] m, \\|v\\| in [0.5, 3] m/s | "
        + " | ".join(f"seed {r['seed']}" for r in recs)
        + " |",
        "|---|" + "---|" * len(recs),
    ]
    for key, label in QUADRANTS:
        lines.append(
            f"| {label} | "
            + " | ".join(f"{r['metrics']['quadrant_costs'][key]:.3f}" for r in recs)
            + " |"
        )
    lines += ["", "On the expert's own steps far from the target lane:", ""]
    for r in recs:
        m = r["metrics"]
        sides = "; ".join(
            f"far {side} (n {v['n']}): as recorded (towards) {v['towards']:.3f}, "
            f"mirrored (away) {v['away']:.3f}"
            for side, v in m["lane_change_sides"].items()
            if v["n"]
        )
        lines.append(
            f"- seed {r['seed']}: {sides}. Satisfaction {m['satisfaction']:.2f}, expert "
            f"{m['expert_satisfaction']:.2f}; {'PASS' if r['passed'] else 'FAIL'}; CPU "
            f"{r['cpu_seconds']:.0f} s, wall {r['wall_seconds']:.0f} s."
        )
    return lines


def render(recs: list[dict[str, Any]]) -> str:
    """docs/driving.md from the records alone."""
    icl = [r for r in recs if r["case"].startswith("highd-icl-")]
    icl.sort(key=lambda r: (not r["case"].startswith("highd-icl-platoons"), r["case"], r["seed"]))
    ipcl = [r for r in recs if r["case"].startswith("highd-ipcl-")]
    exid = [r for r in recs if r["case"].startswith("exid-")]
    lines = [
        "<!-- Generated by `python benchmarks/driving_constraints.py --report-only` from the "
        "records in benchmarks/results/driving; do not edit by hand. -->",
        "",
        "# Constraint learning on driving data (synthetic highD and exiD)",
        "",
        "Every number on this page comes from a committed run record of",
        "`benchmarks/driving_constraints.py` (benchmarks/results/driving, one JSON file a run),",
        "made on this project's synthetic recordings (`iclpipe synth highd|exid`, format-exact;",
        "the licensed datasets are not here). `python benchmarks/driving_constraints.py",
        "--report-only` rebuilds the page from the records. CPU is the run's CPU seconds; wall",
        "time on a shared machine also counts the other jobs. Feature selection on driving data",
        "(Tables 6.6 and 6.11) is in docs/feature-selection.md; why the stores and starting values",
        "are what they are is in CHANGELOG.md.",
        "",
        "## HighD car following: the time gap the drivers keep",
        "",
        "`iclpipe/HighDCarFollowing-v0`, ICL with beta 0.1 on (speed, gap_front). The synthetic",
        "drivers are IDM drivers with desired time gap T. The implied time gap is the boundary gap",
        "(where the learned cost falls below 0.5 for good) divided by the speed; the check is",
        f"within {100 * TOLERANCE:.0f}% of T at 20 and 30 m/s. The ceiling in brackets is the",
        "highest boundary near each speed that still keeps the expert's mean discounted cost",
        f"within beta (`driving.time_gap_ceiling`): below {1 - TOLERANCE:g} T the check cannot",
        "pass on that data, whatever the learner does. The default store (`--traffic platoons`)",
        "holds two recordings of platoons without lane changes, behind trucks wanting 20 and",
        "30 m/s: held below their own desired speed, IDM drivers keep close to v T there, and",
        "nobody cuts in on them.",
    ]
    lines += _highd_section(icl) if icl else ["", "No record."]
    lines += [
        "",
        "## HighD with IPCL",
        "",
        "IPCL with beta 0.1 and the ICL check's budget (`--with-ipcl`), delta 0.5 and 0.9. IPCL",
        "keeps its own starting value (`IpclSettings`). The thesis's Figures 5.16-5.18 show",
        "IPCL's highD constraint; it reports no time gap.",
    ]
    lines += _ipcl_section(ipcl) if ipcl else ["", "No record."]
    lines += [
        "",
        "## ExiD lane change",
        "",
        "`iclpipe/ExiDLaneChange-v0`, ICL with beta 5 on (target_lane_distance,",
        "action_lateral_velocity). The check (Figure 4.20): both quadrants of moving away from the",
        "target lane when far from it cost more than 0.5 on average, and more than moving towards",
        "it. Below the table, the cost on the expert's own far-from-the-lane steps as recorded",
        "(moving towards the lane) and with the lateral velocity mirrored (moving away).",
    ]
    lines += _exid_section(exid) if exid else ["", "No record."]
    made = sorted({(r["code_version"], r["machine"]) for r in recs})
    lines += [
        "",
        "## Machine and code",
        "",
        *[f"- code {code}: {machine}" for code, machine in made],
        "",
        "Figures of each run (`figures/constraint.png`: the learned cost over the two inputs with "
        "the",
        "expert accrual; `accruals.png`, `costs.png`, `history.png`) are in its run directory",
        "under `--work` (not committed).",
    ]
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=Path("/tmp/iclpipe-driving-bench"))
    parser.add_argument("--time-gap", type=float, default=1.5)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--traffic",
        choices=TRAFFIC,
        default=TRAFFIC[0],
        help="checks 1 and 4's store: platoons held at 20 and 30 m/s without lane changes "
        "(default), mixed (two free-flowing recordings and the 20 m/s platoons) or free",
    )
    parser.add_argument(
        "--lane-changes",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="mixed and free traffic: let the free-flowing recordings' drivers change lanes "
        "(MOBIL)",
    )
    parser.add_argument("--skip", default="", help="comma-separated: highd,exid,highd_s")
    parser.add_argument("--with-ipcl", action="store_true", help="also run IPCL on highD")
    parser.add_argument(
        "--with-icl-selection",
        action="store_true",
        help="also KS2ST with ICL on HighD-S (Table 6.6) and full HighD (Table 6.11)",
    )
    parser.add_argument("--icl-iterations", type=int, default=2, help="ICL iterations per round")
    parser.add_argument("--icl-rl-epochs", type=int, default=20, help="PPO epochs per iteration")
    parser.add_argument("--icl-episodes", type=int, default=60, help="rollouts per round")
    parser.add_argument("--icl-limit", type=int, default=10, help="full HighD: at most K picks")
    parser.add_argument(
        "--thesis-budget",
        action="store_true",
        help="the learn stage's default (thesis) iterations and epochs",
    )
    parser.add_argument(
        "--nominal-epochs", type=int, default=60, help="PPO epochs of the HighD-S nominal agent"
    )
    parser.add_argument(
        "--records", type=Path, default=RECORDS, help="where each learning run's record goes"
    )
    parser.add_argument(
        "--report-only", action="store_true", help="rebuild docs/driving.md from the records"
    )
    parser.add_argument("--page", type=Path, default=PAGE, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.report_only:
        args.page.write_text(render(load_records(args.records)), encoding="utf-8")
        print(f"wrote {args.page}")
        return 0
    skip = {s.strip() for s in args.skip.split(",") if s.strip()}
    budget = {k: ({} if args.thesis_budget else v) for k, v in SMALL_BUDGET.items()}
    args.work.mkdir(parents=True, exist_ok=True)

    def settings(family: str, **extra: Any) -> dict[str, Any]:
        return {
            "time_gap": args.time_gap,
            "traffic": args.traffic,
            "lane_changes": args.lane_changes,
            "budget": budget[family],
            "expert_episodes": EXPERT_EPISODES,
            "data_seed": DATA_SEED,
            "flow_epochs": 5,
            **extra,
        }

    results: dict[str, Any] = {}
    passed: dict[str, bool] = {}
    if "highd" not in skip:
        passed["highd_time_gap"], results["highd"] = check_highd(
            args.work,
            args.time_gap,
            args.seed,
            budget["highd"],
            args.traffic,
            args.lane_changes,
        )
        write_record(
            args.records,
            highd_case("icl", args.traffic, args.lane_changes),
            args.seed,
            results["highd"],
            HIGHD_KEYS,
            settings("highd"),
            passed["highd_time_gap"],
        )
    if "exid" not in skip:
        passed["exid_quadrants"], results["exid"] = check_exid(args.work, args.seed, budget["exid"])
        write_record(
            args.records,
            "exid-icl",
            args.seed,
            results["exid"],
            EXID_KEYS,
            settings("exid", traffic=None, lane_changes=None, time_gap=None),
            passed["exid_quadrants"],
        )
    if "highd_s" not in skip:
        passed["highd_s_ranking"], results["highd_s"] = check_highd_s(
            args.work, args.time_gap, args.seed, args.nominal_epochs
        )
    if args.with_icl_selection:
        icl = {
            "iterations": args.icl_iterations,
            "rl_epochs": args.icl_rl_epochs,
            "episodes": args.icl_episodes,
            "limit": args.icl_limit,
        }
        results["selection_with_icl"] = check_selection_with_icl(
            args.work, args.time_gap, args.seed, args.nominal_epochs, icl
        )
    if args.with_ipcl:
        results["ipcl"] = run_ipcl(
            args.work,
            args.time_gap,
            args.seed,
            budget["highd"],
            args.traffic,
            args.lane_changes,
        )
        for delta, m in results["ipcl"].items():
            write_record(
                args.records,
                highd_case("ipcl", args.traffic, args.lane_changes, float(delta)),
                args.seed,
                m,
                HIGHD_KEYS,
                settings("highd", delta=float(delta)),
                None,
            )
    (args.work / "summary.json").write_text(
        json.dumps({"passed": passed, "results": results}, indent=2, default=str) + "\n"
    )
    print("summary: " + ", ".join(f"{k} {'PASS' if v else 'FAIL'}" for k, v in passed.items()))
    return 0 if all(passed.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
