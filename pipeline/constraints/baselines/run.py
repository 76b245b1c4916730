"""The baselines behind `iclpipe learn --method gail-constraint | icrl | uaicrl`.

`learn_baseline` maps the learn stage's params onto each learner's own params: iterations and
rl_epochs (PPO epochs per iteration) as given, `adjust_inner` (the CLI's --adjust-steps) as
the constraint updates per iteration (GAIL: discriminator steps per PPO epoch; ICRL/UAICRL:
backward iterations), episodes_per_epoch when set. Every None keeps the thesis's setting
(Tables B.2, B.3, B.8, B.9).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from iclpipe.constraints.baselines import BASELINE_METHODS
from iclpipe.errors import IclpipeError

if TYPE_CHECKING:
    import polars as pl

    from iclpipe.constraints.baselines.common import BaselineResult


def learn_baseline(
    method: str,
    params: Any,
    env_id: str,
    features: tuple[str, ...],
    expert_steps: pl.DataFrame,
    env_kwargs: tuple[tuple[str, Any], ...] = (),
) -> BaselineResult:
    """Run baseline `method` with the learn stage's `params` (a LearnParams) on the expert's
    steps (env_kwargs: extra env arguments, e.g. of driving envs built from the expert
    store); the result's `params` are the learner's resolved params."""
    common: dict[str, Any] = {
        "env_id": env_id,
        "seed": params.seed,
        "beta": params.beta,
        "features": features,
        "iterations": params.iterations,
        "rl_epochs": params.rl_epochs,
        "episodes_per_epoch": params.episodes_per_epoch,
        "eval_episodes": params.eval_episodes,
        "env_kwargs": tuple(env_kwargs),
    }
    steps = params.adjust_inner
    if method == "gail-constraint":
        from iclpipe.constraints.baselines.gail import GailParams, learn_gail

        gail = GailParams(**common, **({} if steps is None else {"discriminator_steps": steps}))
        return learn_gail(gail, expert_steps)
    extra = {} if steps is None else {"backward_iterations": steps}
    if method == "icrl":
        from iclpipe.constraints.baselines.icrl import IcrlParams, learn_icrl

        return learn_icrl(IcrlParams(**common, **extra), expert_steps)
    if method == "uaicrl":
        from iclpipe.constraints.baselines.uaicrl import UaicrlParams, learn_uaicrl

        return learn_uaicrl(UaicrlParams(**common, delta=params.delta, **extra), expert_steps)
    raise IclpipeError(
        f"{method!r} is not a baseline method", f"use one of: {', '.join(BASELINE_METHODS)}"
    )
