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


def _fmt_p(entry: dict[str, Any]) -> str:
    """The p-value, or 1e-N from its log10 when it is below the double range."""
    if entry.get("p_value_underflow") and entry.get("log10_p_value") is not None:
        log10 = float(entry["log10_p_value"])
        exponent = int(log10 // 1)
        return f"{10 ** (log10 - exponent):.3g}e{exponent}"
    return _fmt(entry["p_value"], ".3g")


def _print_table(result: dict[str, Any]) -> None:
    from rich.table import Table

    ks = result["method"] == "ks2st"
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
        table.add_column("perm. p-value", justify="right")
    table.add_column("selected", justify="center")
    for e in result["ranking"]:
        extra = details["features"].get(e["feature"], {})
        cells = (
            [_fmt(e["statistic"], ".4f"), _fmt_p(e)]
            if ks
            else [_fmt(e["score"], ".5f"), str(extra.get("symbols", "")), _fmt_p(e)]
        )
        table.add_row(str(e["rank"]), e["feature"], *cells, "✓" if e["selected"] else "")
    err.print(table)
    err.print(
        f"{result['n_expert']:,} expert rows (label 0) vs {result['n_nominal']:,} nominal rows (label 1); "
        f"selected {len(result['selected'])} of {len(result['ranking'])}: {', '.join(result['selected']) or 'none'}"
    )
    err.print(f"stop rule: {details['stop_rule']}")
    rounds = details.get("rounds")
    if rounds is not None:
        err.print(
            f"ICL rounds: {rounds['run']} run ({rounds['icl_trainings']} ICL trainings), "
            f"stopped: {rounds['stopped']}"
        )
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
            help="Comma-separated features to rank. \\[default: every state and action feature both stores share]",
        ),
    ] = None,
    method: Annotated[
        str, typer.Option("--method", help="ks2st, cife, disr, cmim, mrmr or jmi.")
    ] = "ks2st",
    alpha: Annotated[
        float,
        typer.Option(
            "--alpha",
            help="Level of the stop rule: KS2ST stops selecting at the first p-value above it, the MI methods at the first pick whose permutation p-value is above it.",
        ),
    ] = 0.01,
    permutations: Annotated[
        int,
        typer.Option(
            "--permutations",
            help="MI methods: permutations in the test that stops the selection (at least 1/alpha - 1; 0: no test, select while the criterion is > 0).",
        ),
    ] = 99,
    drop_nonfinite: Annotated[
        bool,
        typer.Option(
            "--drop-nonfinite",
            help="Drop the rows where a ranked feature is NaN or infinite (counted in the output) instead of refusing them.",
        ),
    ] = False,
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
        typer.Option(
            "--env",
            help="Environment the ICL rounds train in. \\[default: none; --with-icl needs one]",
        ),
    ] = None,
    max_features: Annotated[
        int | None,
        typer.Option(
            "--max-features",
            help="Select at most K features (with ICL: run at most K rounds). \\[default: no limit]",
        ),
    ] = None,
    until: Annotated[
        str | None,
        typer.Option(
            "--until",
            help="With --with-icl: comma-separated features; stop the rounds once all of them are picked. \\[default: stop by the p-value rule only]",
        ),
    ] = None,
    env_store: Annotated[
        Path | None,
        typer.Option(
            "--env-store",
            help="With --with-icl on a driving env: the highD/exiD store the env is built from. \\[default: the one the expert store was driven in]",
        ),
    ] = None,
    full_order: Annotated[
        bool,
        typer.Option(
            "--full-order",
            help="With --with-icl: keep running rounds after a p-value exceeds alpha (without it: stop there; that round's scores order the rest).",
        ),
    ] = False,
    seed: Annotated[
        int, typer.Option("--seed", help="Seed of the ICL rounds and of the MI permutation test.")
    ] = 0,
    icl_iterations: Annotated[
        int | None,
        typer.Option(
            "--icl-iterations",
            help="With --with-icl: ICL iterations per round. \\[default: the env family's thesis setting]",
        ),
    ] = None,
    rl_epochs: Annotated[
        int | None,
        typer.Option(
            "--rl-epochs",
            help="With --with-icl: PPO epochs per ICL iteration. \\[default: the env family's thesis setting]",
        ),
    ] = None,
    icl_episodes: Annotated[
        int | None,
        typer.Option(
            "--icl-episodes",
            help="With --with-icl: rollouts of each round's ICL agent. \\[default: the nominal store's episode count]",
        ),
    ] = None,
    icl_mixture_trajectories: Annotated[
        int | None,
        typer.Option(
            "--icl-mixture-trajectories",
            help="With --with-icl: mixture trajectories per adjustment step of each round's ICL. \\[default: 50]",
        ),
    ] = None,
    json_out: Annotated[
        bool,
        typer.Option(
            "--json",
            help="Print the ranking object (schemas/ranking.v1.json, the same as ranking.json, details included) on stdout.",
        ),
    ] = False,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            help="Folder to write ranking.json and ecdf.png into (must not exist unless --force). \\[default: write nothing, print the ranking only]",
        ),
    ] = None,
    force: Annotated[
        bool, typer.Option("--force", help="Replace an existing --out folder.")
    ] = False,
) -> None:
    """Rank the state-action features a constraint depends on: expert vs nominal rows (KS2ST, CIFE, DISR, CMIM, MRMR, JMI)."""
    from iclpipe.features.selection import FeatureSelectionParams, select_features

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
        permutations=permutations,
        drop_nonfinite=drop_nonfinite,
    )
    result = select_features(params, out, force=force)
    _print_table(result)
    if out is not None:
        err.print(f"wrote {out / 'ranking.json'} and {out / 'ecdf.png'}")
    if json_out:
        print_json(result)
