"""Thesis chapter 6 feature-selection tables: every ranking a committed record, the page rebuilt.

    nice -n 5 python benchmarks/reproduce_features.py --tables 6.4,6.5 --seeds 1-5
    python benchmarks/reproduce_features.py --report-only      # docs/feature-selection.md

Tables: 6.4 (Gridworld), 6.5 (CartPole), 6.6 (HighD-S, from synthetic highD recordings), 6.2
(CartPoleBogus: where x and its bogus copy land, without/with ICL), 6.9/6.10 (position of x in
Ant/HalfCheetah, with ICL until x is picked), 6.11 (the subsets the alpha 0.01 rule selects:
read from the with-ICL records of 6.4, 6.5 and 6.6).

Each ranking (table, method, seed, with/without ICL, demonstrator profile) is one JSON record
under --records (benchmarks/results/features, committed): the selection params, the two stores'
provenance (env, policy, seed, solver, RL epochs, sha256 of info.json), the full ranking
object, scikit-feature's order on the same symbols where it has the method, CPU seconds, code
version and the command line. A finished record is never recomputed, so an interrupted run
resumes; `--report-only` builds the page from the records alone.

Stores come from `iclpipe ingest rollouts` (expert = `--policy expert`, nominal = `--policy
unconstrained`), made once per (env, profile, seed) under --work: expert seed s, nominal seed
s + 1000, so no two stores of a table share a seed. A profile (PROFILES) says how the stores are
made; `defaults` is exactly what a user gets from the CLI. Report seeds are 1-5; a profile that
departs from the defaults was chosen on tuning seeds 101-105 only.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shlex
import statistics
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RECORDS = ROOT / "benchmarks" / "results" / "features"
PAGE = ROOT / "docs" / "feature-selection.md"
RECORD_FORMAT = "iclpipe.feature-record"
MI = ("cife", "disr", "cmim", "mrmr")
RANKING_METHODS = (*MI, "ks2st", "ks2st+icl")
POSITION_METHODS = ("ks2st", "ks2st+icl")
NOMINAL_SEED_OFFSET = 1000
TUNING_SEEDS = range(101, 106)


@dataclass(frozen=True)
class Demos:
    """How one env's expert and nominal stores are made (`iclpipe ingest rollouts` params;
    None and `auto` are the CLI's own defaults)."""

    expert_solver: str = "auto"
    nominal_solver: str = "auto"
    expert_rl_epochs: int | None = None
    nominal_rl_epochs: int | None = None
    episodes: int = 50
    icl_iterations: int | None = 2
    """ICL effort per round of KS2ST with ICL (None: the env family's thesis setting, which
    takes hours on CartPole and the robots)."""
    icl_rl_epochs: int | None = 20
    icl_mixture_trajectories: int | None = None


@dataclass(frozen=True)
class Profile:
    name: str
    why: str
    """One line for the page: what departs from the CLI's defaults, and why."""
    demos: dict[str, Demos] = field(default_factory=dict)
    """Per env short name; an env not named gets `Demos()`."""

    def of(self, env: str) -> Demos:
        return self.demos.get(env, Demos())


PROFILES: dict[str, Profile] = {
    p.name: p
    for p in (
        Profile(
            "defaults",
            "what `iclpipe ingest rollouts` gives with no options (on the gridworld, `--solver "
            "auto`: the exact maximum-entropy solver for expert and nominal, as stochastic as "
            "the thesis's entropy-regularised PPO demonstrators; its Gridworld records were made "
            "as profile `soft-gridworld`, `--solver soft`, before `auto` meant it)",
        ),
        Profile(
            "lp-gridworld",
            "the gridworld demonstrators `--solver auto` gave before: the exact LP expert (one "
            "shortest safe path per start cell) and an unconstrained PPO nominal; every other "
            "env as `defaults` (its records were made as profile `defaults`)",
            {"GridworldA": Demos("lp", "ppo")},
        ),
        Profile(
            "defaults-1000",
            "as `defaults` with 1000 episodes per store (the thesis's count): a check on tuning "
            "seeds of whether the with-ICL order is a small-sample effect (made as profile "
            "`soft-gridworld-1000`)",
            {"GridworldA": Demos(episodes=1000)},
        ),
    )
}


@dataclass(frozen=True)
class TableSpec:
    env: str
    """Short env name (`iclpipe/<env>-v0`)."""
    methods: tuple[str, ...]
    features: tuple[str, ...] | None = None
    """Features ranked (None: every state and action feature)."""
    tracked: tuple[str, ...] = ()
    """Position tables: the features whose positions the table reports."""
    until: bool = False
    """With ICL, stop the rounds once every tracked feature is picked (the thesis's MuJoCo
    protocol)."""


HIGHD_S = ("x", "y", "speed", "acceleration", "gap_front", "action_acceleration")
TABLES: dict[str, TableSpec] = {
    "6.4": TableSpec("GridworldA", RANKING_METHODS),
    "6.5": TableSpec("CartPole", RANKING_METHODS),
    "6.6": TableSpec("HighDCarFollowing", RANKING_METHODS, features=HIGHD_S),
    "6.2": TableSpec("CartPoleBogus", POSITION_METHODS, tracked=("x", "x_bogus"), until=True),
    "6.9": TableSpec("AntConstrained", POSITION_METHODS, tracked=("qpos_x",), until=True),
    "6.10": TableSpec(
        "HalfCheetahConstrained", POSITION_METHODS, tracked=("qpos_rootx",), until=True
    ),
}
THESIS: dict[str, dict[str, str]] = {
    "6.4": {
        "cife": "y, x, action",
        "disr": "y, x, action",
        "cmim": "y, x, action",
        "mrmr": "y, action, x",
        "ks2st": "y, x, action",
        "ks2st+icl": "y, x, action",
    },
    "6.5": {
        "cife": "x, theta, action, dx/dt, dtheta/dt",
        "disr": "x, action, dtheta/dt, dx/dt, theta",
        "cmim": "x, theta, dtheta/dt, dx/dt, action",
        "mrmr": "x, theta, action, dx/dt, dtheta/dt",
        "ks2st": "x, theta, dx/dt, dtheta/dt, action",
        "ks2st+icl": "x, theta, dtheta/dt, dx/dt, action",
    },
    "6.6": {
        "cife": "y, gap, acc., speed, x",
        "disr": "y, acc., speed, x, gap",
        "cmim": "acc., y, gap, speed, x",
        "mrmr": "acc., speed, x, gap, y",
        "ks2st": "speed, acc., gap, y, x",
        "ks2st+icl": "speed, acc., gap, x, y",
    },
}
THESIS_POSITIONS: dict[str, dict[str, dict[str, list[int]]]] = {
    "6.2": {
        "ks2st": {"x": [2, 1, 1, 1, 1], "x_bogus": [3, 2, 2, 2, 2]},
        "ks2st+icl": {"x": [4, 1, 1, 1, 1], "x_bogus": [5, 2, 5, 4, 3]},
    },
    "6.9": {
        "ks2st": {"qpos_x": [3, 5, 6, 15, 21]},
        "ks2st+icl": {"qpos_x": [5, 5, 6, 7, 7]},
    },
    "6.10": {
        "ks2st": {"qpos_rootx": [1, 1, 1, 3, 11]},
        "ks2st+icl": {"qpos_rootx": [1, 1, 1, 2, 7]},
    },
}
THESIS_6_11 = {
    "6.4": "y, x (2/3)",
    "6.5": "x, dtheta/dt (2/5)",
    "6.6": "speed, acc, gap, x pos, y pos (5/5)",
}
NAMES: dict[str, dict[str, str]] = {
    "6.4": {"row": "y", "col": "x", "action": "action"},
    "6.5": {"x": "x", "x_dot": "dx/dt", "theta": "theta", "theta_dot": "dtheta/dt"},
    "6.6": {
        "speed": "speed",
        "acceleration": "acc.",
        "gap_front": "gap",
        "x": "x",
        "y": "y",
        "action_acceleration": "acc. (action)",
    },
    "6.2": {"x": "x", "x_bogus": "x (bogus)"},
    "6.9": {"qpos_x": "z-coordinate"},
    "6.10": {"qpos_rootx": "z-coordinate"},
}
"""Our feature name -> the thesis's, per table (the page states these)."""
CLAIMS: dict[str, str] = {
    "6.4": "Gridworld: both positions (row, col) before the action",
    "6.5": "CartPole: x first",
    "6.2": "CartPoleBogus with ICL: median position of x before x_bogus's",
    "6.6": "HighD-S: speed, acceleration and gap_front before x and y",
}


# ---------------------------------------------------------------- records


def record_path(records: Path, profile: str, table: str, method: str, seed: int) -> Path:
    return records / profile / table / method / f"seed{seed}.json"


def load_records(records: Path) -> list[dict[str, Any]]:
    out = []
    for path in sorted(records.glob("*/*/*/seed*.json")):
        rec = json.loads(path.read_text())
        if rec.get("format") == RECORD_FORMAT:
            out.append(rec)
    return out


def write_json(path: Path, value: Any) -> None:
    """Whole or not at all: a crash never leaves half a record."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(value, indent=1, sort_keys=True) + "\n")
    tmp.replace(path)


# ---------------------------------------------------------------- stores


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def store_provenance(path: Path) -> dict[str, Any]:
    """What made a store, from its info.json (kept in the record; the store is not)."""
    info = json.loads((path / "info.json").read_text())
    prov = info.get("provenance", {})
    p = prov.get("parameters", {})
    training = p.get("training") or {}
    return {
        "env": p.get("env"),
        "policy": p.get("policy"),
        "seed": p.get("seed"),
        "episodes": p.get("episodes"),
        "solver": p.get("solver"),
        "trainer": training.get("trainer"),
        "rl_epochs": training.get("epochs"),
        "train_seconds": training.get("train_seconds"),
        "mean_discounted_cost": p.get("mean_discounted_cost"),
        "beta": p.get("beta"),
        "steps": info.get("steps"),
        "info_sha256": _sha256(path / "info.json"),
        "cost_share": cost_share(path),
    }


def cost_share(path: Path) -> float | None:
    """Share of the store's steps with a positive true cost (None: the store has no cost)."""
    from iclpipe.store import Store

    store = Store(path)
    if "cost" not in store.scan_steps().collect_schema().names():
        return None
    cost = store.steps(columns=["cost"])["cost"]
    return round(float((cost > 0).mean()), 4)


def backfill(records: Path, work: Path) -> None:
    """Add the store fields a record lacks (made before records held them) from its stores,
    when those are the very stores the record names (same info.json sha256)."""
    for path in sorted(records.glob("*/*/*/seed*.json")):
        rec = json.loads(path.read_text())
        changed = False
        for role in ("expert", "nominal"):
            prov = rec["stores"][role]
            store = Path(rec["params"][role])
            if {"cost_share", "beta"} <= set(prov) or not (store / "info.json").exists():
                continue
            if _sha256(store / "info.json") != prov["info_sha256"]:
                continue
            prov.update({k: v for k, v in store_provenance(store).items() if k not in prov})
            changed = True
        if changed:
            write_json(path, rec)


def _rollout_store(
    env: str, policy: str, seed: int, solver: str, epochs: int | None, episodes: int, out: Path
) -> None:
    from iclpipe.demos.rollouts import RolloutsParams, ingest_rollouts

    params = RolloutsParams(
        env, policy=policy, episodes=episodes, seed=seed, rl_epochs=epochs, solver=solver
    )
    ingest_rollouts(params, out)


def _highd_stores(work: Path, seed: int, episodes: int) -> tuple[Path, Path]:
    """HighD-S: synthetic highD recordings (seed s) ingested as a store; expert = the recorded
    drivers replayed in the env, nominal = unconstrained PPO (the CLI's default epochs)."""
    from iclpipe.demos.driving import DrivingRolloutsParams, driving_rollouts
    from iclpipe.demos.synthetic_highd import HighDSynthParams, synth_highd
    from iclpipe.ingest.highd import HighDIngestParams, ingest_highd

    base = work / f"highd-synth-s{seed}"
    if not base.exists():
        raw = work / f"highd-synth-s{seed}-raw"
        synth_highd(
            HighDSynthParams(recordings=2, vehicles=150, seed=seed, flow=2.0), raw, force=True
        )
        ingest_highd(HighDIngestParams(data_dir=str(raw)), base)
    pair = []
    for policy, s in (("replay", seed), ("unconstrained", seed + NOMINAL_SEED_OFFSET)):
        out = work / f"HighDCarFollowing-{policy}-s{s}-n{episodes}"
        if not out.exists():
            driving_rollouts(
                DrivingRolloutsParams(store=str(base), policy=policy, episodes=episodes, seed=s),
                out,
            )
        pair.append(out)
    return pair[0], pair[1]


def stores(work: Path, env: str, demos: Demos, seed: int) -> tuple[Path, Path]:
    """Expert and nominal stores of `env` for one seed (made once, then reused)."""
    if env == "HighDCarFollowing":
        return _highd_stores(work, seed, 200)
    pair = []
    for policy, s, solver, epochs in (
        ("expert", seed, demos.expert_solver, demos.expert_rl_epochs),
        (
            "unconstrained",
            seed + NOMINAL_SEED_OFFSET,
            demos.nominal_solver,
            demos.nominal_rl_epochs,
        ),
    ):
        tag = f"{solver}-e{epochs or 'default'}-n{demos.episodes}"
        out = work / f"{env}-{policy}-s{s}-{tag}"
        if not out.exists():
            _rollout_store(env, policy, s, solver, epochs, demos.episodes, out)
        pair.append(out)
    return pair[0], pair[1]


# ---------------------------------------------------------------- rankings


def selection_params(
    spec: TableSpec, demos: Demos, method: str, pair: tuple[Path, Path], seed: int
) -> Any:
    from iclpipe.features.selection import FeatureSelectionParams

    icl = method == "ks2st+icl"
    env = f"iclpipe/{spec.env}-v0"
    return FeatureSelectionParams(
        str(pair[0]),
        str(pair[1]),
        features=spec.features,
        method="ks2st" if method.startswith("ks2st") else method,
        # The thesis's MI runs used raw values (one symbol per distinct value).
        bins="raw" if method in MI else 10,
        with_icl=icl,
        env=env if icl else None,
        seed=seed,
        icl_iterations=demos.icl_iterations if icl else None,
        icl_rl_epochs=demos.icl_rl_epochs if icl else None,
        icl_mixture_trajectories=demos.icl_mixture_trajectories if icl else None,
        until=spec.tracked if icl and spec.until else None,
    )


def skfeature_order(params: Any, result: dict[str, Any]) -> dict[str, Any]:
    """scikit-feature's full selection order of the same MI criterion on the same symbols
    (the features as iclpipe discretized them, expert rows labelled 0, nominal 1)."""
    from importlib.metadata import version

    import numpy as np
    from skfeature.function.information_theoretical_based import CIFE, CMIM, DISR, MRMR

    from iclpipe.features.information import discretize
    from iclpipe.store import Store

    ranked = {e["feature"] for e in result["ranking"]}
    # The stores' feature order, as iclpipe's own candidates are ordered (ties go to the first).
    stored = params.features or Store(params.expert).feature_names(("state", "action"))
    names = [f for f in stored if f in ranked]
    frames = [Store(p).steps(columns=names) for p in (params.expert, params.nominal)]
    columns = []
    for f in names:
        values = np.concatenate([fr[f].to_numpy() for fr in frames])
        null = np.concatenate([fr[f].is_null().to_numpy() for fr in frames])
        bins = params.bins if isinstance(params.bins, int) else "raw"
        columns.append(discretize(values, null if null.any() else None, bins).codes)
    x = np.stack(columns, axis=1)
    y = np.concatenate([np.full(frames[0].height, 0), np.full(frames[1].height, 1)])
    fn = {"cife": CIFE.cife, "disr": DISR.disr, "cmim": CMIM.cmim, "mrmr": MRMR.mrmr}
    picked = fn[params.method](x, y, mode="index", n_selected_features=len(names))
    order = [names[int(k)] for k in np.asarray(picked).ravel()]
    return {"package": f"skfeature-chappers {version('skfeature-chappers')}", "order": order}


def compute_record(
    args: argparse.Namespace, profile: Profile, table: str, method: str, seed: int
) -> dict[str, Any]:
    from iclpipe.features.selection import select_features
    from iclpipe.provenance import code_version, utc_now

    spec = TABLES[table]
    demos = profile.of(spec.env)
    pair = stores(Path(args.work), spec.env, demos, seed)
    params = selection_params(spec, demos, method, pair, seed)
    wall, cpu = time.perf_counter(), time.process_time()
    result = select_features(params)
    cpu_seconds = time.process_time() - cpu
    wall_seconds = time.perf_counter() - wall
    return {
        "format": RECORD_FORMAT,
        "format_version": 1,
        "table": table,
        "profile": profile.name,
        "method": method,
        "seed": seed,
        "env": spec.env,
        "params": asdict(params),
        "stores": {"expert": store_provenance(pair[0]), "nominal": store_provenance(pair[1])},
        "ranking": result,
        "skfeature": skfeature_order(params, result) if method in MI else None,
        "cpu_seconds": round(cpu_seconds, 2),
        "wall_seconds": round(wall_seconds, 2),
        "code_version": code_version(),
        "command": args.command,
        "finished": utc_now(),
    }


# ---------------------------------------------------------------- the page


def order(rec: dict[str, Any]) -> list[str]:
    return [e["feature"] for e in rec["ranking"]["ranking"]]


def position(rec: dict[str, Any], feature: str) -> int | None:
    names = order(rec)
    return names.index(feature) + 1 if feature in names else None


def _pos(p: int | None, n: int) -> str:
    return f"#{p}" if p is not None else f"after #{n}"


def _median(values: Sequence[int | None]) -> str:
    """Median position over the seeds that ran (`None`: not run)."""
    known = [v for v in values if v is not None]
    if not known:
        return "-"
    m = statistics.median(known)
    return f"#{m:g}" + (f" ({len(known)} seeds)" if len(known) < len(values) else "")


def _seeds_label(seeds: Sequence[int]) -> str:
    s = sorted(seeds)
    if s == list(range(s[0], s[0] + len(s))) and len(s) > 1:
        return f"{s[0]}-{s[-1]}"
    return ",".join(map(str, s))


def _groups(recs: list[dict[str, Any]], table: str) -> Iterator[tuple[str, str, list[Any]]]:
    """(profile, seed set label, records) of one table: held-out seeds, then tuning seeds."""
    mine = [r for r in recs if r["table"] == table]
    for name in PROFILES:
        of_profile = [r for r in mine if r["profile"] == name]
        for kind, keep in (("held-out", lambda s: s < 100), ("tuning", lambda s: s >= 100)):
            chosen = [r for r in of_profile if keep(r["seed"])]
            if chosen:
                yield name, kind, chosen


def _cell(recs: list[dict[str, Any]], method: str, seed: int) -> dict[str, Any] | None:
    for r in recs:
        if r["method"] == method and r["seed"] == seed:
            return r
    return None


def ranking_section(recs: list[dict[str, Any]], table: str) -> list[str]:
    spec = TABLES[table]
    lines = []
    for profile, kind, group in _groups(recs, table):
        seeds = sorted({r["seed"] for r in group})
        lines += [
            f"**Profile `{profile}`, {kind} seeds {_seeds_label(seeds)}**",
            "",
            "| Method | Thesis | "
            + " | ".join(f"Ours, seed {s}" for s in seeds)
            + " | scikit-feature (same symbols) |",
            "|---|---|" + "---|" * len(seeds) + "---|",
        ]
        for method in spec.methods:
            cells, sk = [], []
            for s in seeds:
                r = _cell(group, method, s)
                cells.append(", ".join(order(r)) if r else "not run")
                if r and r["skfeature"]:
                    same = r["skfeature"]["order"] == order(r)
                    sk.append(
                        f"s{s}: same" if same else f"s{s}: " + ", ".join(r["skfeature"]["order"])
                    )
            skf = "; ".join(sk) if sk else "no such method"
            label = {"ks2st": "KS2ST", "ks2st+icl": "KS2ST with ICL"}.get(method, method.upper())
            lines.append(
                f"| {label} | {THESIS[table][method]} | " + " | ".join(cells) + f" | {skf} |"
            )
        sel = [
            f"seed {s}: {', '.join(r['ranking']['selected']) or 'none'} "
            f"({len(r['ranking']['selected'])}/{len(order(r))})"
            for s in seeds
            if (r := _cell(group, "ks2st+icl", s))
        ]
        lines += [
            "",
            f"Table 6.11 (KS2ST with ICL, alpha 0.01 selects): {'; '.join(sel) or 'not run'}"
            f" (thesis: {THESIS_6_11[table]}).",
            "",
        ]
        lines += _statistic_lines(group, seeds)
        lines += _cost_lines(group)
    return lines or [f"Not run: {NOT_RUN.get(table, 'no records')}.", ""]


def _statistic_lines(group: list[dict[str, Any]], seeds: list[int]) -> list[str]:
    """KS statistics behind the KS2ST orders (with ICL: in the candidate's worst cell)."""
    out = []
    for method, what in (
        ("ks2st", "KS D"),
        ("ks2st+icl", "With ICL, D in the worst cell, its p-value and the round of the pick"),
    ):
        parts = []
        for s in seeds:
            r = _cell(group, method, s)
            if r:
                details = r["ranking"]["details"].get("features", {})
                stats = ", ".join(
                    f"{e['feature']} {e['statistic']:.3f}"
                    + (
                        f" (p {e['p_value']:.2g}, round {details[e['feature']]['round']})"
                        if method == "ks2st+icl"
                        else ""
                    )
                    for e in r["ranking"]["ranking"]
                )
                parts.append(f"seed {s}: {stats}")
        if parts:
            out += [f"{what}: " + "; ".join(parts) + ".", ""]
    return out


def position_section(recs: list[dict[str, Any]], table: str) -> list[str]:
    spec = TABLES[table]
    lines = []
    for profile, kind, group in _groups(recs, table):
        seeds = sorted({r["seed"] for r in group})
        heads = [
            f"{m.upper().replace('+ICL', ' with ICL')}: {f}"
            for m in spec.methods
            for f in spec.tracked
        ]
        lines += [
            f"**Profile `{profile}`, {kind} seeds {_seeds_label(seeds)}**",
            "",
            "| Seed | " + " | ".join(heads) + " |",
            "|---|" + "---|" * len(heads),
        ]
        columns: dict[tuple[str, str], list[int | None]] = {}
        for s in seeds:
            row = []
            for m in spec.methods:
                for f in spec.tracked:
                    r = _cell(group, m, s)
                    p = position(r, f) if r else None
                    # Not reached by the rounds: counted as just after the listed ones.
                    columns.setdefault((m, f), []).append((p or len(order(r)) + 1) if r else None)
                    row.append(_pos(p, len(order(r))) if r else "not run")
            lines.append(f"| {s} | " + " | ".join(row) + " |")
        lines.append(
            "| median | "
            + " | ".join(_median(columns[(m, f)]) for m in spec.methods for f in spec.tracked)
            + " |"
        )
        thesis = THESIS_POSITIONS[table]
        lines.append(
            "| thesis median (its 5 seeds) | "
            + " | ".join(
                f"#{statistics.median(thesis[m][f]):g} ("
                + " ".join(f"#{v}" for v in thesis[m][f])
                + ")"
                for m in spec.methods
                for f in spec.tracked
            )
            + " |"
        )
        lines.append("")
        lines += _statistic_lines(group, seeds)
        lines += _cost_lines(group)
    return lines or [f"Not run: {NOT_RUN.get(table, 'no records')}.", ""]


def _cost_lines(group: list[dict[str, Any]]) -> list[str]:
    cpu = sum(r["cpu_seconds"] for r in group)
    icl = [r for r in group if r["method"] == "ks2st+icl"]
    knobs = sorted(
        {
            (
                r["params"]["icl_iterations"],
                r["params"]["icl_rl_epochs"],
                r["params"]["icl_mixture_trajectories"],
            )
            for r in icl
        },
        key=str,
    )
    stores_line = _stores_line(group)
    out = [f"Stores: {stores_line}.", ""]
    if icl:
        out += [
            "ICL rounds: "
            + "; ".join(
                f"{_knob(i)} iterations x {_knob(e)} RL epochs, {_knob(m)} mixture "
                "trajectories per adjustment step"
                for i, e, m in knobs
            )
            + ".",
            "",
        ]
    out += [f"Ranking CPU time, all {len(group)} records: {cpu:.0f} s.", ""]
    return out


def _knob(v: Any) -> str:
    return "default" if v is None else str(v)


def _stores_line(group: list[dict[str, Any]]) -> str:
    parts = []
    for role in ("expert", "nominal"):
        kinds = sorted(
            {
                f"{p['trainer'] or p['policy']}"
                + (f" {p['rl_epochs']} epochs" if p["rl_epochs"] else "")
                + f", {p['episodes']} episodes"
                for r in group
                for p in [r["stores"][role]]
            }
        )
        seeds = sorted({r["stores"][role]["seed"] for r in group})
        costs = sorted(
            {
                r["stores"][role]["mean_discounted_cost"]
                for r in group
                if r["stores"][role]["mean_discounted_cost"] is not None
            }
        )
        shares = sorted(
            {
                r["stores"][role]["cost_share"]
                for r in group
                if r["stores"][role].get("cost_share") is not None
            }
        )
        cost = f"; mean discounted true cost {costs[0]:.2f} to {costs[-1]:.2f}" if costs else ""
        if shares:
            cost += f"; share of steps with cost {shares[0]:.2f} to {shares[-1]:.2f}"
        trains = sorted(
            {
                r["stores"][role]["train_seconds"]
                for r in group
                if r["stores"][role].get("train_seconds") is not None
            }
        )
        if trains and trains[-1] >= 1:
            cost += f"; solving/training {trains[0]:.0f} to {trains[-1]:.0f} s wall"
        parts.append(f"{role} {' / '.join(kinds)} (seeds {_seeds_label(seeds)}{cost})")
    return "; ".join(parts)


def claim_rows(recs: list[dict[str, Any]]) -> list[str]:
    """Item 1's claims, judged per held-out seed from the KS2ST records."""
    rows = []
    for table, text in CLAIMS.items():
        for profile, kind, group in _groups(recs, table):
            for method in ("ks2st", "ks2st+icl"):
                got = [r for r in group if r["method"] == method]
                if not got:
                    continue
                verdict = _judge(table, sorted(got, key=lambda r: r["seed"]))
                if verdict is None:
                    continue
                rows.append(
                    f"| {text} | `{profile}` | {kind} {_seeds_label([r['seed'] for r in got])} | "
                    f"{'KS2ST with ICL' if method.endswith('icl') else 'KS2ST'} | {verdict} |"
                )
    return rows


def _tied(rec: dict[str, Any], a: str, b: str) -> bool:
    """Whether `a` and `b` were placed by the same round with the same p-value above alpha."""
    entries = {e["feature"]: e for e in rec["ranking"]["ranking"]}
    rounds = rec["ranking"]["details"].get("features", {})
    if a not in entries or b not in entries:
        return False
    return bool(
        rounds[a].get("round") == rounds[b].get("round")
        and entries[a]["p_value"] == entries[b]["p_value"]
        and entries[a]["p_value"] > rec["ranking"]["alpha"]
    )


def _judge(table: str, got: list[dict[str, Any]]) -> str | None:
    if table == "6.2":
        if got[0]["method"] != "ks2st+icl":
            return None
        # A feature the rounds never reached counts as just after the listed ones.
        xs = [position(r, "x") or len(order(r)) + 1 for r in got]
        bs = [position(r, "x_bogus") or len(order(r)) + 1 for r in got]
        mx, mb = statistics.median(xs), statistics.median(bs)
        ok = mx < mb
        verdict = "holds" if ok else "fails"
        if len(got) < 5:
            verdict += f" on the {len(got)} seed(s) run (the thesis's median is over 5)"
        ties = [r["seed"] for r in got if _tied(r, "x", "x_bogus")]
        tie = (
            f"; on seed(s) {', '.join(map(str, ties))} x and x_bogus tie in one round whose "
            "p-values exceed alpha (x first by listing order)"
            if ties
            else ""
        )
        return f"{verdict}: median x #{mx:g}, x_bogus #{mb:g}{tie}"
    ok_seeds = []
    for r in got:
        names = order(r)
        if table == "6.4":
            ok = max(names.index("row"), names.index("col")) < names.index("action")
        elif table == "6.5":
            ok = names[0] == "x"
        else:
            first = max(names.index(f) for f in ("speed", "acceleration", "gap_front"))
            ok = first < min(names.index("x"), names.index("y"))
        ok_seeds.append(ok)
    n = sum(ok_seeds)
    return f"holds ({n}/{len(got)} seeds)" if n == len(got) else f"fails (holds on {n}/{len(got)})"


def render(recs: list[dict[str, Any]]) -> str:
    commands = sorted({r["command"] for r in recs})
    versions = sorted({r["code_version"] for r in recs})
    lines = [
        "# Feature selection: the thesis's chapter 6 tables, reproduced",
        "",
        "<!-- Generated by `python benchmarks/reproduce_features.py --report-only` from the "
        "records in benchmarks/results/features; do not edit by hand. -->",
        "",
        f"Every ranking below is one record in `benchmarks/results/features/` ({len(recs)} "
        "records). This page is rebuilt from them alone with",
        "`python benchmarks/reproduce_features.py --report-only`. The records were made with "
        "(each under `nice -n 5`):",
        "",
        *[f"    {c}" for c in commands],
        "",
        f"Code versions: {', '.join(versions) or '-'}.",
        "",
    ]
    lines += PROTOCOL
    lines += ["Profiles (how the stores were made):", ""]
    for p in PROFILES.values():
        lines.append(f"- `{p.name}`: {p.why}.")
    lines += ["", "## The claims, per profile and seed set", ""]
    lines += ["| Claim | Profile | Seeds | Method | Outcome |", "|---|---|---|---|---|"]
    lines += claim_rows(recs) or ["| - | - | - | - | no records |"]
    lines.append("")
    lines += NOTES_CLAIMS
    for table, title in (
        ("6.4", "Table 6.4: Gridworld"),
        ("6.5", "Table 6.5: CartPole"),
        ("6.6", "Table 6.6: HighD-S (synthetic highD recordings)"),
        ("6.2", "Table 6.2: CartPole with a bogus copy of x"),
        ("6.10", "Table 6.10: HalfCheetah, position of the x coordinate"),
        ("6.9", "Table 6.9: Ant, position of the x coordinate"),
    ):
        names = (
            ", ".join(
                f"{ours} = {theirs}" for ours, theirs in NAMES[table].items() if ours != theirs
            )
            or "the same names"
        )
        lines += [f"## {title}", "", f"Names (ours = thesis): {names}.", ""]
        lines += TABLE_NOTES.get(table, [])
        section = position_section if table in THESIS_POSITIONS else ranking_section
        lines += section(recs, table)
    lines += NOTES_END
    return "\n".join(lines).rstrip() + "\n"


PROTOCOL = [
    "Protocol: report seeds 1-5, each with a fresh expert store (seed s) and nominal store",
    f"(seed s + {NOMINAL_SEED_OFFSET}); tuning seeds 101-105 for any profile that departs from "
    "the CLI's defaults. KS2ST uses the",
    "default settings of `iclpipe select-features`; the MI methods use raw values (one "
    "symbol per distinct value), as",
    "the thesis's runs did. scikit-feature (skfeature-chappers) gets the same symbols and "
    "labels and ranks every feature;",
    "it has no KS2ST, so those rows have no counterpart. With ICL the rounds stop at the "
    "first pick whose p-value",
    "exceeds alpha 0.01 (`select-features`' default; that round's scores order the rest), "
    "on Table 6.2 also once x",
    "and x_bogus are picked, and on the MuJoCo tables once x is picked (the thesis's protocol).",
    "",
]
NOTES_CLAIMS = [
    "A claim holds when it holds on every held-out seed (the Gridworld, CartPole and HighD-S",
    "orders are judged per seed; CartPoleBogus by the medians over the seeds, as the thesis "
    "states it). The",
    "statistics behind each order are listed under its table, and why a claim fails is said there.",
    "",
]
TABLE_NOTES: dict[str, list[str]] = {
    "6.4": [
        "With the LP expert (profile `lp-gridworld`, the CLI's default before) every "
        "demonstration from a start cell",
        "is the same walk, so expert and nominal differ more in their actions than in the row "
        "(compare the KS D of",
        "action and row below), and KS2ST ranks the action before the row. The thesis's "
        "demonstrators were",
        "entropy-regularised PPO agents, i.e. stochastic; the CLI's default, profile "
        "`defaults`, now makes both",
        "stores with the exact maximum-entropy solver (chosen on tuning seeds 101-105; shown "
        "with its held-out seeds).",
        "With ICL the rounds stop at the first pick whose p-value exceeds alpha "
        "(`select-features`' default), and",
        "that round's scores order the rest. With 50 episodes a store the second round, given",
        "col, is already insignificant on most seeds, so row and action are ordered by two "
        "p-values above alpha.",
        "The `defaults-1000` tuning records repeat that round with 1000 episodes a "
        "store (the thesis's",
        "count): its p-values below say whether, given col, the round's ICL agent differs "
        "from the expert more in",
        "its moves than in its row, i.e. whether action before row is an effect of the "
        "data rather than of its size.",
        "",
    ],
    "6.5": [
        "Why x is not always first: the expert's constraint bounds the expected discounted "
        "cost by beta (20), not",
        "each step. The PPO-penalty expert ends just under beta and still spends many of "
        "its steps at |x| > 1, the",
        "unconstrained nominal agent more, but not all (the stores' lines below give both "
        "shares; the cost is 1",
        "where |x| > 1).",
        "So the two data sets differ little in x, and x's KS D leads x_dot's by a small "
        "margin where it leads at",
        "all: the expert drives back towards |x| <= 1, which moves x_dot about as much as "
        "x. KS2ST with ICL",
        "makes its first pick on the same nominal data as KS2ST, so its first feature is "
        "the same. The MI rows use raw values: on CartPole's continuous features "
        "nearly every value is a",
        "symbol of its own, so each such feature alone all but determines the label "
        "in-sample and the criteria",
        "are close to ties; those orders (ours and scikit-feature's) are tie-breaks more "
        "than evidence.",
        "",
    ],
    "6.2": [
        "The rounds with ICL stop once both x and x_bogus are picked, or at the first pick "
        "whose p-value exceeds",
        "alpha (then that round's scores place the rest). As on CartPole, x, x_bogus and "
        "x_dot have close KS",
        "statistics without ICL, so which of them leads is decided by little. Where x and "
        "x_bogus are placed by",
        "the same insignificant round with equal scores (see the rounds below), x is ahead "
        "only because it is",
        "listed first, so such a seed does not show the thesis's effect (the copy falling "
        "behind once x is picked).",
        "",
    ],
}
TABLE_NOTES["6.6"] = [
    "The recordings are the project's synthetic ones (`iclpipe synth highd`: IDM drivers with "
    "MOBIL lane changes, 2",
    "recordings of 150 vehicles per seed), not highD's, which are licensed and absent here. "
    "The expert is the recorded",
    "drivers replayed through `iclpipe/HighDCarFollowing-v0` by their own actions, the "
    "nominal an unconstrained PPO",
    "agent in the same env (`rl.ppo.DRIVING_PPO`, 60 epochs) over the same egos. Agreement "
    "with the thesis here says",
    "that the pipeline separates the drivers from such an agent by the features the thesis "
    "names on such data, not",
    "that the thesis's highD claim holds.",
    "",
]
TABLE_NOTES["6.10"] = [
    "The stores come from `iclpipe/HalfCheetahConstrained-v0`, the ICL chapter's "
    "HalfCheetah (reward |dx/dt|",
    "- 0.1|a|^2, 1000 steps); the thesis's feature-selection code used the position reward "
    "over 500 steps,",
    "registered here as `iclpipe/HalfCheetahConstrainedIPCL-v0`. Where x is picked first, "
    "KS2ST with ICL runs",
    "no ICL round: its first pick is made on the same nominal data.",
    "",
]
for _table in ("6.9", "6.10"):
    TABLE_NOTES[_table] = [
        *TABLE_NOTES.get(_table, []),
        "Seeds and variants marked not run did not fit the CPU time the records "
        "were made with on the project's 2-core machine,",
        "shared with other jobs: each seed needs a PPO-Lagrangian expert and a PPO nominal "
        "agent (their wall",
        "time is in the stores' line) and, with ICL, one ICL run per pick until x is picked.",
        "",
    ]
NOT_RUN: dict[str, str] = {
    "6.6": "the thesis's HighD-S rows come from the highD recordings, which are licensed and "
    "absent here. The project's format-exact synthetic recordings (`iclpipe synth highd`) "
    "would exercise the same pipeline, but their IDM/MOBIL drivers are not the thesis's "
    "drivers, so agreement or disagreement with the thesis on them says only whether the "
    "pipeline runs, not whether the thesis's claim holds. That run (synthetic recordings, "
    "the replayed drivers and a PPO nominal agent per seed, and an ICL run per round with "
    "ICL) has not been made: the CPU time went to the held-out seeds of Tables "
    "6.4, 6.5 and 6.2 and to Table 6.10",
    "6.9": "Ant: a store pair (PPO-Lagrangian expert and PPO nominal) and the ICL rounds "
    "until x is picked take hours per seed on this project's shared 2-core machine; not run: "
    "the CPU time went to the claims of Tables 6.4, 6.5 and 6.2",
    "6.10": "HalfCheetah: as for Ant (a store pair and ICL rounds per seed, hours on the "
    "shared 2-core machine); not run",
}
NOTES_END: list[str] = []


# ---------------------------------------------------------------- main


def parse_seeds(text: str) -> list[int]:
    seeds: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        seeds += list(range(int(lo), int(hi or lo) + 1))
    return seeds


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tables", default="6.4,6.5,6.2", help=f"comma-separated: {','.join(TABLES)}")
    ap.add_argument("--seeds", default="1-5", help="e.g. 1-5 (report) or 101-105 (tuning)")
    ap.add_argument("--profile", default="defaults", choices=list(PROFILES))
    ap.add_argument("--methods", default=None, help="comma-separated subset of the table's")
    ap.add_argument("--work", default="datasets/reproduce-features")
    ap.add_argument("--records", default=str(RECORDS))
    ap.add_argument("--out", default=str(PAGE))
    ap.add_argument("--report-only", action="store_true", help="the page from the records alone")
    raw = list(sys.argv[1:] if argv is None else argv)
    args = ap.parse_args(raw)
    args.command = shlex.join(["python", "benchmarks/reproduce_features.py", *raw])
    records = Path(args.records)
    if not args.report_only:
        profile = PROFILES[args.profile]
        Path(args.work).mkdir(parents=True, exist_ok=True)
        for table in [t.strip() for t in args.tables.split(",")]:
            if table not in TABLES:
                raise SystemExit(f"unknown table {table!r}; use {', '.join(TABLES)}")
            methods = TABLES[table].methods
            if args.methods:
                methods = tuple(m for m in methods if m in args.methods.split(","))
            for seed in parse_seeds(args.seeds):
                for method in methods:
                    path = record_path(records, profile.name, table, method, seed)
                    if path.exists():
                        continue
                    rec = compute_record(args, profile, table, method, seed)
                    write_json(path, rec)
                    print(
                        f"{table} {profile.name} seed {seed} {method}: {', '.join(order(rec))} "
                        f"({rec['cpu_seconds']:.0f} CPU s)",
                        flush=True,
                    )
        backfill(records, Path(args.work))
    Path(args.out).write_text(render(load_records(records)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
