"""`iclpipe ingest rollouts`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from iclpipe.cli.console import err, print_json
from iclpipe.cli.groups import ingest_app


def env_choice(env: str | None, env_card: Path | None, default: str | None = None) -> str | None:
    """--env and --env-card exclude each other (a usage error); neither gives `default`, and
    without a default one of them is required."""
    if env is not None and env_card is not None:
        raise typer.BadParameter(
            "--env and --env-card exclude each other: pass the env's id or its card, not both",
            param_hint="'--env' / '--env-card'",
        )
    if env is None and env_card is None and default is None:
        raise typer.BadParameter(
            "pass --env ID (iclpipe envs list) or --env-card CARD",
            param_hint="'--env' / '--env-card'",
        )
    return env if env is not None or env_card is not None else default


@ingest_app.command("rollouts")
def rollouts_cmd(
    out: Annotated[Path, typer.Option("--out", help="Store to write.")],
    env: Annotated[
        str | None,
        typer.Option("--env", help="Environment id or short name (iclpipe envs list)."),
    ] = None,
    env_card: Annotated[
        Path | None,
        typer.Option(
            "--env-card",
            help="Env card (TOML) of your own Gymnasium environment, instead of --env.",
        ),
    ] = None,
    policy: Annotated[
        str,
        typer.Option(
            "--policy",
            help="random | unconstrained (or nominal) | expert | RUN_DIR of `iclpipe learn`.",
        ),
    ] = "expert",
    episodes: Annotated[
        int, typer.Option("--episodes", min=1, help="Number of trajectories.")
    ] = 50,
    seed: Annotated[int, typer.Option("--seed", help="Random seed (training and rollouts).")] = 0,
    beta: Annotated[
        float | None, typer.Option("--beta", help="Expert cost threshold (default: the env's).")
    ] = None,
    rl_epochs: Annotated[
        int | None,
        typer.Option("--rl-epochs", min=1, help="PPO epochs for expert/unconstrained training."),
    ] = None,
    store: Annotated[
        Path | None,
        typer.Option(
            "--store",
            help="Driving envs: the highD/exiD store the env replays (expert = the recording).",
        ),
    ] = None,
    solver: Annotated[
        str,
        typer.Option(
            "--solver",
            help="auto | lp | soft | ppo: lp = exact optimum (shortest safe paths), soft = exact "
            "maximum-entropy optimum (stochastic demonstrator), both tabular envs only; ppo = RL; "
            "auto = soft on tabular envs, else ppo.",
        ),
    ] = "auto",
    temperature: Annotated[
        float, typer.Option("--temperature", help="soft solver: entropy weight.")
    ] = 0.05,
    step_penalty: Annotated[
        float, typer.Option("--step-penalty", help="soft solver: reward lost per step.")
    ] = 0.01,
    force: Annotated[bool, typer.Option("--force", help="Replace an existing store.")] = False,
    json_out: Annotated[
        bool, typer.Option("--json", help="Print the store summary as JSON on stdout.")
    ] = False,
) -> None:
    """Roll out a policy in an environment and write the trajectories as a store."""
    from iclpipe.cli.store_cmds import store_summary
    from iclpipe.demos.rollouts import RolloutsParams, ingest_rollouts

    env = env_choice(env, env_card)
    params = RolloutsParams(
        env=env,
        env_card=str(env_card) if env_card is not None else None,
        policy=policy,
        episodes=episodes,
        seed=seed,
        beta=beta,
        rl_epochs=rl_epochs,
        store=str(store) if store is not None else None,
        solver=solver,
        temperature=temperature,
        step_penalty=step_penalty,
    )
    where = env if env is not None else f"the env of card {env_card}"
    err.print(f"rolling out {policy} on {where} ({episodes} episodes, seed {seed}) ...")
    info = ingest_rollouts(params, out, force=force)
    if json_out:
        print_json(store_summary(out))
        return
    extra = info.provenance["parameters"]
    line = f"wrote {out}: {info.episodes} episodes, {info.steps} steps"
    if "mean_discounted_cost" in extra:
        line += f", mean discounted true cost {extra['mean_discounted_cost']:.3f} (beta {extra['beta']})"
    err.print(line)
