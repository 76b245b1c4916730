"""Thesis chapter 6 feature-selection tables, each printed beside the thesis's result.

Tables: 6.4 (Gridworld), 6.5 (CartPole), 6.6 (HighD-S, from stores you pass), 6.2
(CartPoleBogus: where x and its bogus copy land, without/with ICL), 6.9/6.10 (position of the
constrained coordinate in Ant/HalfCheetah over seeds), 6.11 (the subsets the alpha rule selects;
6.11-halfcheetah and 6.11-ant run KS2ST with ICL until a p-value exceeds 0.01, seed 1).
Data come from `iclpipe ingest rollouts` (expert = `--policy expert`, nominal =
`--policy unconstrained`) into --work (reused when present); on the gridworld both come from the
exact maximum-entropy solver (`--solver soft`: stochastic demonstrators like the thesis's
entropy-regularised PPO agents; the LP's single shortest safe path per start cell never moves
straight down, so it separates expert from nominal by the action more than by the row). PPO
effort is --rl-epochs (the thesis trained 300-500 epochs, Table B.4); the ICL rounds use
--icl-iterations x --icl-rl-epochs.

Run: `nice python benchmarks/reproduce_features.py --tables 6.4 --rl-epochs 150`
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from iclpipe.envs.registry import get_spec
from iclpipe.features.selection import FeatureSelectionParams, select_features
from iclpipe.ingest.rollouts import RolloutsParams, ingest_rollouts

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
THESIS_6_2 = "median without ICL: x #1, x_bogus #2; with ICL: x #1, x_bogus #4 (5 seeds)"
THESIS_6_9 = "Ant z: without ICL median #6 (#3 #5 #6 #15 #21); with ICL median #6 (#5 #5 #6 #7 #7)"
THESIS_6_10 = (
    "HalfCheetah z: without ICL median #1 (#1 #1 #1 #3 #11); with ICL median #1 (#1 #1 #1 #2 #7)"
)
THESIS_6_11 = {
    "GridworldA": "y, x (2/3)",
    "CartPole": "x, dtheta/dt (2/5)",
    "HighD-S": "5/5",
    "HalfCheetah": "6/24",
    "Ant": "4/121",
}
ENVS = {
    "6.4": "GridworldA",
    "6.5": "CartPole",
    "6.2": "CartPoleBogus",
    "6.10": "HalfCheetahConstrained",
    "6.9": "AntConstrained",
}


def stores(args: argparse.Namespace, env: str, seed: int) -> tuple[Path, Path]:
    """Expert and unconstrained-nominal stores of `env` (made once, then reused)."""
    out = []
    for policy in ("expert", "unconstrained"):
        grid = env.startswith("Gridworld")
        solver = args.gridworld_solver if grid else "auto"
        tag = f"{solver}" if grid else f"e{args.rl_epochs}"
        path = Path(args.work) / f"{env}-{policy}-s{seed}-{tag}"
        if not path.exists():
            episodes = args.gridworld_episodes if grid else args.episodes
            # Expert and nominal get different seeds, so their rollouts are independent samples.
            ingest_rollouts(
                RolloutsParams(
                    env,
                    policy=policy,
                    episodes=episodes,
                    seed=seed + (policy == "unconstrained"),
                    rl_epochs=args.rl_epochs,
                    solver=solver,
                ),
                path,
            )
        out.append(path)
    return out[0], out[1]


def rank(
    args: argparse.Namespace,
    pair: tuple[Path, Path],
    method: str,
    env: str,
    seed: int = 0,
    icl: bool = False,
    limit: int | None = None,
    until: list[str] | None = None,
    full_order: bool = False,
) -> dict[str, Any]:
    """`full_order`: the ICL rounds go on past the alpha stop (positions of Tables 6.2, 6.9,
    6.10 are read from the full order, as the thesis did)."""
    return select_features(
        FeatureSelectionParams(
            str(pair[0]),
            str(pair[1]),
            method=method,
            bins="raw",
            with_icl=icl,
            env=env if icl else None,
            seed=seed,
            max_features=limit,
            icl_iterations=args.icl_iterations,
            icl_rl_epochs=args.icl_rl_epochs,
            icl_mixture_trajectories=args.icl_mixture_trajectories,
            until=tuple(until) if icl and until else None,
            full_order=icl and full_order,
        )
    )


def order(result: dict[str, Any]) -> list[str]:
    return [e["feature"] for e in result["ranking"]]


def table_ranking(args: argparse.Namespace, table: str, pair: tuple[Path, Path], env: str) -> None:
    print(f"\n== Table {table}: {env} feature ranking (ours | thesis)")
    for method in ("cife", "disr", "cmim", "mrmr", "ks2st", "ks2st+icl"):
        # The thesis lists every feature with ICL too: every round runs (--full-order).
        res = rank(
            args,
            pair,
            "ks2st" if method.startswith("ks") else method,
            env,
            icl=method.endswith("icl"),
            full_order=True,
        )
        print(f"{method:10s} {', '.join(order(res)):45s} | {THESIS[table][method]}")
        if method.endswith("icl"):
            print(
                f"{'':10s} selected at alpha 0.01: {', '.join(res['selected'])}   (Table 6.11: "
                f"{THESIS_6_11.get(env, '-')})"
            )


def position_of(feature: str, result: dict[str, Any]) -> str:
    names = order(result)
    return str(names.index(feature) + 1) if feature in names else f">{len(names)}"


def table_positions(
    args: argparse.Namespace,
    table: str,
    env: str,
    features: list[str],
    thesis: str,
    until: list[str] | None = None,
) -> None:
    """With `until`, the ICL rounds stop once those features are picked (as the thesis did for
    Ant and HalfCheetah); --icl-limit caps the rounds either way."""
    print(
        f"\n== Table {table}: {env}, position of {', '.join(features)} over seeds {args.seeds}",
        flush=True,
    )
    for icl in (False, True):
        rows = []
        for seed in range(1, args.seeds + 1):
            started = time.perf_counter()
            res = rank(
                args,
                stores(args, env, seed),
                "ks2st",
                env,
                seed=seed,
                icl=icl,
                limit=None if not icl else args.icl_limit,
                until=until,
                full_order=True,
            )
            rows.append(" ".join(f"{f}#{position_of(f, res)}" for f in features))
            print(
                f"  seed {seed} {'with' if icl else 'without'} ICL: {rows[-1]} "
                f"({time.perf_counter() - started:.0f} s)",
                flush=True,
            )
        print(f"{'with' if icl else 'without'} ICL: " + " | ".join(rows), flush=True)
    print(f"thesis: {thesis}", flush=True)


def table_subsets(args: argparse.Namespace, env: str, label: str) -> None:
    """Table 6.11 on a MuJoCo env: KS2ST with ICL, rounds until a pick's p-value exceeds 0.01
    (Algorithm 7's stop) or --icl-limit picks, seed 1 (the thesis ran one seed)."""
    started = time.perf_counter()
    pair = stores(args, env, 1)
    res = rank(args, pair, "ks2st", env, seed=1, icl=True, limit=args.icl_limit)
    rounds = max(d["round"] for d in res["details"]["features"].values())
    names = order(res)
    feature_index = {f: k for k, f in enumerate(get_spec(f"iclpipe/{env}-v0").feature_names)}
    picks = ", ".join(
        f"{f} (F{feature_index[f]}, p={e['p_value']:.2g})"
        for f, e in zip(names, res["ranking"], strict=True)
        if f in res["selected"]
    )
    stopped = (
        "p-value above alpha"
        if len(res["selected"]) < len(names)
        else f"--icl-limit {args.icl_limit}"
    )
    print(
        f"\n== Table 6.11: {env}: {len(res['selected'])}/{len(feature_index)} selected: {picks}; "
        f"{rounds} rounds, stopped by {stopped}, {time.perf_counter() - started:.0f} s "
        f"(thesis: {THESIS_6_11[label]})",
        flush=True,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--tables",
        default="6.4",
        help="comma-separated: 6.2,6.4,6.5,6.6,6.9,6.10,6.11-halfcheetah,6.11-ant",
    )
    ap.add_argument("--work", default="datasets/reproduce-features")
    ap.add_argument("--rl-epochs", type=int, default=150)
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--gridworld-episodes", type=int, default=1000)
    ap.add_argument("--gridworld-solver", default="soft", choices=["soft", "lp", "ppo"])
    ap.add_argument("--icl-iterations", type=int, default=2)
    ap.add_argument("--icl-rl-epochs", type=int, default=20)
    ap.add_argument(
        "--icl-limit",
        type=int,
        default=10,
        help="with ICL, picks at most (MuJoCo: the rounds also stop once x is picked)",
    )
    ap.add_argument(
        "--icl-mixture-trajectories",
        type=int,
        default=None,
        help="mixture trajectories per ICL adjustment step in the rounds (default 50)",
    )
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument(
        "--highd-expert", help="expert store for Table 6.6 (e.g. from `iclpipe ingest highd`)"
    )
    ap.add_argument("--highd-nominal", help="nominal store for Table 6.6")
    args = ap.parse_args()
    Path(args.work).mkdir(parents=True, exist_ok=True)
    for table in [t.strip() for t in args.tables.split(",")]:
        if table in ("6.4", "6.5"):
            table_ranking(args, table, stores(args, ENVS[table], 0), ENVS[table])
        elif table == "6.6":
            if not (args.highd_expert and args.highd_nominal):
                print(
                    "\n== Table 6.6: not run: pass --highd-expert and --highd-nominal stores "
                    "(HighwayCarFollowing has no true constraint, so no rollout expert)"
                )
                continue
            table_ranking(
                args,
                table,
                (Path(args.highd_expert), Path(args.highd_nominal)),
                "HighwayCarFollowing",
            )
        elif table == "6.2":
            table_positions(args, "6.2", ENVS["6.2"], ["x", "x_bogus"], THESIS_6_2)
        elif table in ("6.9", "6.10"):
            env = ENVS[table]
            target = list(get_spec(f"iclpipe/{env}-v0").constraint_features)
            table_positions(
                args,
                table,
                env,
                target,
                THESIS_6_9 if table == "6.9" else THESIS_6_10,
                until=target,
            )
        elif table in ("6.11-halfcheetah", "6.11-ant"):
            label = "HalfCheetah" if table.endswith("halfcheetah") else "Ant"
            table_subsets(args, ENVS["6.10" if label == "HalfCheetah" else "6.9"], label)
        else:
            raise SystemExit(f"unknown table {table!r}")


if __name__ == "__main__":
    main()
