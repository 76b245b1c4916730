"""`iclpipe learn` and `iclpipe evaluate`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from iclpipe.cli import console
from iclpipe.cli.console import err, print_json
from iclpipe.cli.groups import app
from iclpipe.errors import IclpipeError


def _features(text: str | None) -> tuple[str, ...] | None:
    if text is None:
        return None
    names = tuple(f.strip() for f in text.split(",") if f.strip())
    if not names:
        raise IclpipeError(
            "--features is empty", "pass comma-separated feature names, e.g. x,action"
        )
    return names


def _print_metrics(metrics: dict[str, Any]) -> None:
    """The run's metrics as a table, then the verdict in words (both on stderr)."""
    from rich.table import Table

    from iclpipe.metrics.recovery import verdict_text

    table = Table(
        title=f"{metrics.get('method')} on {metrics.get('env')} (seed {metrics.get('seed')})"
    )
    table.add_column("metric")
    table.add_column("value", justify="right")
    for key in (
        "cmse",
        "cmse_zero",
        "cmse_one",
        "cmse_skill",
        "iou",
        "precision",
        "recall",
        "nad",
        "satisfaction",
        "true_satisfaction",
        "expert_satisfaction",
        "mean_true_cost",
        "true_mean_cost",
        "iterations",
        "wall_seconds",
    ):
        value = metrics.get(key)
        table.add_row(
            key,
            "n/a"
            if value is None
            else (f"{value:.4f}" if isinstance(value, float) else str(value)),
        )
    err.print(table)
    err.print(f"verdict: {verdict_text(metrics)}")


def iteration_line(record: dict[str, Any]) -> str:
    """One ICL/IPCL iteration as a progress line: the metrics against the truth (where there
    is one), then the forward step's last PPO epoch (return, cost, approx KL, clip fraction,
    entropy, explained variance) where it ran PPO, so a collapsing policy shows."""

    def num(key: str, fmt: str = ".3g") -> str:
        value = record.get(key)
        return "-" if value is None else format(value, fmt)

    line = (
        f"iteration {record['iteration']}: cmse {num('cmse')} nad {num('nad')} "
        f"sat {num('satisfaction', '.2f')}"
    )
    if "rl_final_entropy" in record:
        line += (
            f" | rl ret {num('rl_final_mean_return')} cost {num('rl_final_mean_cost')} "
            f"kl {num('rl_final_approx_kl', '.1e')} clip {num('rl_final_clip_fraction', '.2f')} "
            f"ent {num('rl_final_entropy')} ev {num('rl_final_explained_variance', '.2f')}"
        )
    return f"{line} ({record['seconds']:.0f} s)"


@app.command("learn")
def learn_cmd(
    expert: Annotated[Path, typer.Option("--expert", help="Expert trajectory store.")],
    out: Annotated[Path, typer.Option("--out", help="Run directory to write.")],
    method: Annotated[
        str,
        typer.Option(
            "--method", help="icl | icl-beta-delta | ipcl | gail-constraint | icrl | uaicrl."
        ),
    ] = "icl",
    env: Annotated[
        str | None,
        typer.Option(
            "--env",
            help="Environment id (iclpipe/GridworldA-v0 or GridworldA); default GridworldA.",
            show_default=False,
        ),
    ] = None,
    env_card: Annotated[
        Path | None,
        typer.Option(
            "--env-card",
            help="Env card (TOML) of your own Gymnasium environment, instead of --env.",
        ),
    ] = None,
    beta: Annotated[
        float | None,
        typer.Option(
            "--beta",
            help="Constraint threshold (default: the env's; ipcl, "
            "icl-beta-delta and uaicrl: its IPCL chapter's beta).",
        ),
    ] = None,
    delta: Annotated[
        float | None,
        typer.Option("--delta", help="Probability level in (0,1) (default: the env's)."),
    ] = None,
    beta_delta: Annotated[
        str,
        typer.Option(
            "--beta-delta",
            help="icl-beta-delta variant: product = beta(1-delta), log = beta + ln(1-delta).",
        ),
    ] = "product",
    features: Annotated[
        str | None,
        typer.Option(
            "--features",
            help="Constraint inputs, comma-separated, or 'all' for every state and action feature (default: the env's).",
        ),
    ] = None,
    features_from: Annotated[
        Path | None,
        typer.Option(
            "--features-from",
            help="Learn on the features a `select-features` ranking selected (its ranking.json "
            "or --out folder), instead of --features.",
        ),
    ] = None,
    top: Annotated[
        int | None,
        typer.Option(
            "--top", min=1, help="With --features-from: its first K ranked features instead."
        ),
    ] = None,
    iterations: Annotated[
        int | None,
        typer.Option("--iterations", min=1, help="Outer iterations (default: the thesis's)."),
    ] = None,
    seed: Annotated[int, typer.Option("--seed", help="Random seed.")] = 1,
    rl_epochs: Annotated[
        int | None,
        typer.Option(
            "--rl-epochs",
            min=1,
            help="Constrained-RL epochs per iteration (default: the env family's setting).",
        ),
    ] = None,
    mixture: Annotated[
        str, typer.Option("--mixture", help="flow | uniform | none (Appendix A.1).")
    ] = "flow",
    adjustment: Annotated[
        str, typer.Option("--adjustment", help="penalty | lagrangian (Appendix A.3).")
    ] = "penalty",
    adjust_steps: Annotated[
        int | None,
        typer.Option(
            "--adjust-steps",
            min=1,
            help="Adjustment outer and inner steps (N x N; default: the env family's setting).",
        ),
    ] = None,
    nad_tolerance: Annotated[
        float, typer.Option("--nad-tolerance", help="Stop once NAD <= this (negative: never).")
    ] = -1.0,
    alpha: Annotated[
        float,
        typer.Option("--alpha", help="IPCL: weight of the expert term of the adjustment loss."),
    ] = 15.0,
    ipcl_eps: Annotated[
        float,
        typer.Option("--ipcl-eps", help="IPCL: smoothing eps of the indicator of Jc <= beta."),
    ] = 0.1,
    initial_cost: Annotated[
        float | None,
        typer.Option(
            "--initial-cost",
            help="ICL/IPCL: the constraint's value everywhere at the start (default: 0.01 on "
            "gridworlds, ICL 0.001 on highD, IPCL 0.02 on CartPole, else 0.5).",
        ),
    ] = None,
    flow_epochs: Annotated[
        int | None,
        typer.Option(
            "--flow-epochs",
            min=1,
            help="Epochs of the normalizing flow on the expert (default: the env's, 20).",
            show_default=False,
        ),
    ] = None,
    expert_episodes: Annotated[
        int | None,
        typer.Option(
            "--expert-episodes",
            min=1,
            help="Driving envs: learn from at most this many of the store's usable egos "
            "(default: all of them).",
        ),
    ] = None,
    obs_norm: Annotated[
        bool,
        typer.Option(
            "--obs-norm",
            help="ICL/IPCL with a PPO forward step: running observation normalisation there.",
        ),
    ] = False,
    force: Annotated[
        bool, typer.Option("--force", help="Replace an existing run directory.")
    ] = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print metrics.json on stdout.")] = False,
) -> None:
    """Learn a constraint from expert demonstrations and write a run directory."""
    from iclpipe.cli.ingest_sim import env_choice
    from iclpipe.constraints.learn_stage import DEFAULT_ENV, LearnParams, learn

    if features is not None and features_from is not None:
        raise typer.BadParameter(
            "--features and --features-from exclude each other: name the inputs or take them "
            "from a ranking, not both",
            param_hint="'--features' / '--features-from'",
        )
    if top is not None and features_from is None:
        raise typer.BadParameter(
            "--top needs --features-from (the ranking to take the first K features of)",
            param_hint="'--top'",
        )
    env = env_choice(env, env_card, DEFAULT_ENV)
    params = LearnParams(
        expert=str(expert),
        env=env if env is not None else DEFAULT_ENV,
        env_card=str(env_card) if env_card is not None else None,
        features_from=str(features_from) if features_from is not None else None,
        top=top,
        method=method,
        beta=beta,
        delta=delta,
        beta_delta=beta_delta,
        features=_features(features),
        iterations=iterations,
        seed=seed,
        rl_epochs=rl_epochs,
        adjust_outer=adjust_steps,
        adjust_inner=adjust_steps,
        mixture=mixture,
        adjustment=adjustment,
        nad_tolerance=nad_tolerance,
        alpha=alpha,
        ipcl_eps=ipcl_eps,
        initial_cost=initial_cost,
        flow_epochs=flow_epochs,
        expert_episodes=expert_episodes,
        obs_norm=obs_norm,
    )
    where = env if env_card is None else f"the env of card {env_card}"
    err.print(f"learning with {method} on {where} (seed {seed}) ...")
    metrics = learn(
        params,
        out,
        force=force,
        on_iteration=None
        if console.quiet
        else lambda r: err.print(iteration_line(r), soft_wrap=True),
    )
    if json_out:
        from iclpipe.metrics.recovery import verdict_text

        print_json(metrics)
        err.print(f"verdict: {verdict_text(metrics)}")
    else:
        _print_metrics(metrics)
        err.print(f"run directory: {out}  (figures in {out / 'figures'})")


@app.command(
    "evaluate",
    # One string per paragraph: the rich help keeps a docstring's line breaks.
    help="Show a run's metrics and whether the constraint was recovered.\n\n"
    "CMSE beside the trivial constraints' scores, unsafe-set IoU, NAD, and satisfaction under "
    "the learned and the true constraint. A run made before the recovery metrics were "
    "recorded gets them recomputed from its constraint.safetensors and policy.safetensors "
    "(the run directory is not changed).",
)
def evaluate_cmd(
    run: Annotated[Path, typer.Argument(help="A run directory written by `iclpipe learn`.")],
    json_out: Annotated[
        bool, typer.Option("--json", help="Print the metrics as JSON on stdout.")
    ] = False,
) -> None:
    """Print a run's metrics.json with its recovery verdict (the help above says what)."""
    from iclpipe.constraints.learn_stage import recovery_of_run

    path = run / "metrics.json"
    if not path.is_file():
        raise IclpipeError(
            f"{path} does not exist: {run} is not a finished run directory",
            "pass the --out folder of a finished `iclpipe learn`",
        )
    try:
        metrics = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise IclpipeError(
            f"{path} is not valid JSON ({e})", "re-run `iclpipe learn` for this run"
        ) from None
    metrics, recomputed = recovery_of_run(run, metrics)
    if recomputed:
        err.print(
            "recovery metrics recomputed from constraint.safetensors and "
            "policy.safetensors (this run predates them)"
        )
    if json_out:
        from iclpipe.metrics.recovery import verdict_text

        print_json(metrics)
        err.print(f"verdict: {verdict_text(metrics)}")
    else:
        _print_metrics(metrics)
