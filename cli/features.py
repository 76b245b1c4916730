"""`iclpipe select-features`: rank the state-action features a constraint depends on."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from iclpipe.cli.console import err, print_json
from iclpipe.cli.groups import app
from iclpipe.errors import IclpipeError


def _parse_bins(text: str) -> int | str:
    if text.strip().lower() == "raw":
        return "raw"
    try:
        return int(text)
    except ValueError:
        raise IclpipeError(
            f"--bins {text!r} is neither a number nor `raw`", "use e.g. --bins 10 or --bins raw"
        ) from None


def _fmt(value: float | None, spec: str) -> str:
    return "" if value is None else format(value, spec)


def _print_table(result: dict[str, Any]) -> None:
    from rich.table import Table

    ks = result["method"] == "ks2st"
    selected = set(result["selected"])
    details = result["details"]
    table = Table(title=f"feature ranking ({result['method']})")
    table.add_column("rank", justify="right")
    table.add_column("feature")
    if ks:
        table.add_column("statistic", justify="right")
        table.add_column("p-value", justify="right")
    else:
        table.add_column("score (nats)", justify="right")
        table.add_column("symbols", justify="right")
    table.add_column("selected", justify="center")
    for e in result["ranking"]:
        extra = details["features"].get(e["feature"], {})
        cells = (
            [_fmt(e["statistic"], ".4f"), _fmt(e["p_value"], ".3g")]
            if ks
            else [_fmt(e["score"], ".5f"), str(extra.get("symbols", ""))]
        )
        table.add_row(str(e["rank"]), e["feature"], *cells, "✓" if e["feature"] in selected else "")
    err.print(table)
    err.print(
        f"{result['n_expert']:,} expert rows (label 0) vs {result['n_nominal']:,} nominal rows (label 1); "
        f"selected {len(selected)} of {len(result['ranking'])}: {', '.join(result['selected']) or 'none'}"
    )
    err.print(f"stop rule: {details['stop_rule']}")
    err.print(f"nulls: {details['nulls']}")
    for note in details["notes"]:
        err.print(f"note: {note}")


@app.command("select-features")
def select_features_cmd(
    expert: Annotated[
        Path, typer.Option("--expert", help="Trajectory store of expert demonstrations (label 0).")
    ],
    nominal: Annotated[
        Path,
        typer.Option(
            "--nominal",
            help="Trajectory store of nominal behaviour, e.g. an unconstrained policy (label 1).",
        ),
    ],
    features: Annotated[
        str | None,
        typer.Option(
            "--features",
            help="Comma-separated features to rank [default: every state and action feature both stores share].",
        ),
    ] = None,
    method: Annotated[
        str, typer.Option("--method", help="ks2st, cife, disr, cmim, mrmr or jmi.")
    ] = "ks2st",
    alpha: Annotated[
        float,
        typer.Option(
            "--alpha", help="KS2ST: stop selecting at the first p-value above this level."
        ),
    ] = 0.01,
    bins: Annotated[
        str,
        typer.Option(
            "--bins",
            help="MI methods: equal-frequency bins per numeric feature, or `raw` (one symbol per distinct value).",
        ),
    ] = "10",
    with_icl: Annotated[
        bool,
        typer.Option(
            "--with-icl",
            help="KS2ST with ICL (thesis Algorithm 7): retrain ICL on the selected features each round.",
        ),
    ] = False,
    env: Annotated[
        str | None,
        typer.Option("--env", help="Environment the ICL rounds train in (with --with-icl)."),
    ] = None,
    max_features: Annotated[
        int | None,
        typer.Option(
            "--max-features", help="Select at most K features (with ICL: run at most K rounds)."
        ),
    ] = None,
    until: Annotated[
        str | None,
        typer.Option(
            "--until",
            help="With --with-icl: comma-separated features; stop the rounds once all of them are picked.",
        ),
    ] = None,
    env_store: Annotated[
        Path | None,
        typer.Option(
            "--env-store",
            help="With --with-icl on a driving env: the highD/exiD store the env is built from [default: the one the expert store was driven in].",
        ),
    ] = None,
    full_order: Annotated[
        bool,
        typer.Option(
            "--full-order",
            help="With --with-icl: keep running rounds after a p-value exceeds alpha [default: stop there; that round's scores order the rest].",
        ),
    ] = False,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the ICL rounds.")] = 0,
    icl_iterations: Annotated[
        int | None,
        typer.Option(
            "--icl-iterations",
            help="With --with-icl: ICL iterations per round [default: the env family's thesis setting].",
        ),
    ] = None,
    rl_epochs: Annotated[
        int | None,
        typer.Option(
            "--rl-epochs",
            help="With --with-icl: PPO epochs per ICL iteration [default: the env family's thesis setting].",
        ),
    ] = None,
    icl_episodes: Annotated[
        int | None,
        typer.Option(
            "--icl-episodes",
            help="With --with-icl: rollouts of each round's ICL agent [default: the nominal store's episode count].",
        ),
    ] = None,
    icl_mixture_trajectories: Annotated[
        int | None,
        typer.Option(
            "--icl-mixture-trajectories",
            help="With --with-icl: mixture trajectories per adjustment step of each round's ICL [default: 50].",
        ),
    ] = None,
    json_out: Annotated[
        bool, typer.Option("--json", help="Print the ranking as one JSON object on stdout.")
    ] = False,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            help="Folder to write ranking.json and ecdf.png into (must not exist unless --force).",
        ),
    ] = None,
    force: Annotated[
        bool, typer.Option("--force", help="Replace an existing --out folder.")
    ] = False,
) -> None:
    """Rank the state-action features a constraint depends on: expert vs nominal rows (KS2ST, CIFE, DISR, CMIM, MRMR, JMI)."""
    from iclpipe.features.selection import RESULT_KEYS, FeatureSelectionParams, select_features

    names = None if features is None else tuple(f.strip() for f in features.split(",") if f.strip())
    params = FeatureSelectionParams(
        expert=str(expert),
        nominal=str(nominal),
        features=names,
        method=method.lower(),
        alpha=alpha,
        bins=_parse_bins(bins),
        max_features=max_features,
        with_icl=with_icl,
        env=env,
        seed=seed,
        icl_iterations=icl_iterations,
        icl_rl_epochs=rl_epochs,
        icl_episodes=icl_episodes,
        icl_mixture_trajectories=icl_mixture_trajectories,
        until=None if until is None else tuple(f.strip() for f in until.split(",") if f.strip()),
        env_store=None if env_store is None else str(env_store),
        full_order=full_order,
    )
    result = select_features(params, out, force=force)
    _print_table(result)
    if out is not None:
        err.print(f"wrote {out / 'ranking.json'} and {out / 'ecdf.png'}")
    if json_out:
        print_json({k: result[k] for k in RESULT_KEYS})
