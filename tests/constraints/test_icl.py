"""ICL end to end on GridworldA with a tiny configuration (seconds), variants and bad input."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import polars as pl
import pytest

from iclpipe.constraints.icl import IclParams, effective_beta, expert_trajectories, learn_icl
from iclpipe.envs.registry import make_batched
from iclpipe.errors import IclpipeError
from iclpipe.rl.buffers import collect_episodes
from iclpipe.rl.lp import cmdp_for_env, solve_lp

ENV = "iclpipe/GridworldA-v0"


@pytest.fixture(scope="module")
def expert_steps() -> pl.DataFrame:
    """20 episodes of the exact safe optimum (LP with beta 0) as a store-like steps table."""
    solution = solve_lp(cmdp_for_env(ENV), beta=0.0)
    venv = make_batched(ENV, 20, seed=0, autoreset_mode="Disabled")
    batch = collect_episodes(venv, solution.act_fn(np.random.default_rng(0)), 20, 50, seed=0)
    venv.close()
    e, t = np.nonzero(batch.mask)
    return pl.DataFrame(
        {
            "episode": e.astype(np.int64),
            "step": t.astype(np.int64),
            "row": batch.obs[e, t, 0].astype(np.int64),
            "col": batch.obs[e, t, 1].astype(np.int64),
            "action": batch.actions[e, t].astype(np.int64),
        }
    )


TINY = IclParams(
    ENV,
    seed=3,
    iterations=2,
    rl_epochs=3,
    snapshot_every=2,
    adjust_outer=2,
    adjust_inner=3,
    mixture_trajectories=8,
    eval_episodes=10,
    flow_epochs=2,
    episodes_per_epoch=5,
    rl_algorithm="penalty",
)


def without_time(metrics: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in metrics.items() if k != "wall_seconds"}


def test_tiny_icl_runs_and_is_deterministic(expert_steps: pl.DataFrame) -> None:
    seen: list[int] = []
    a = learn_icl(TINY, expert_steps, on_iteration=lambda r: seen.append(r["iteration"]))
    assert seen == [1, 2] and len(a.history) == 2
    m = a.metrics
    assert m["method"] == "icl" and m["env"] == ENV and m["iterations"] == 2
    assert m["beta"] == 0.99 and m["features"] == ["row", "col"]
    assert 0.0 <= m["cmse"] <= 1.0 and m["nad"] >= 0.0
    assert 0.0 <= m["satisfaction"] <= 1.0 and 0.0 <= m["expert_satisfaction"] <= 1.0
    # 3 epochs with a snapshot at 2: snapshot + final policy join the mixture each iteration.
    assert [len(h["mixture_weights"]) for h in a.history] == [2, 2]
    assert all(0.0 <= w <= 1.0 for h in a.history for w in h["mixture_weights"])
    b = learn_icl(TINY, expert_steps)
    assert without_time(a.metrics) == without_time(b.metrics)
    x = np.array([[r, c] for r in range(7) for c in range(7)], dtype=float)
    assert np.array_equal(a.constraint.numpy_fn()(x), b.constraint.numpy_fn()(x))


@pytest.mark.parametrize(
    "change",
    [
        {"mixture": "none"},
        {"mixture": "uniform"},
        {"adjustment": "lagrangian"},
        {"beta_delta": "product"},
    ],
)
def test_variants_run(expert_steps: pl.DataFrame, change: dict[str, Any]) -> None:
    params = replace(TINY, iterations=1, **change)
    result = learn_icl(params, expert_steps)
    assert result.metrics["iterations"] == 1
    assert result.metrics["nad"] is not None
    if "beta_delta" in change:
        assert result.metrics["learning_beta"] == pytest.approx(0.99 * 0.4)
        assert result.metrics["method"] == "icl-beta-delta-product"
    if change.get("mixture") == "none":
        assert len(result.history[0]["mixture_weights"]) == 2


def test_exact_forward_step_and_settings(expert_steps: pl.DataFrame) -> None:
    # The tuned gridworld default: the exact per-start Lagrangian shortest path as constrained
    # RL, one policy per iteration; the occupancy LP stays an option.
    params = replace(TINY, rl_algorithm=None, iterations=2)
    tuned = params.resolved()
    assert (
        tuned.rl_algorithm,
        tuned.mixture_cap,
        tuned.initial_cost,
        tuned.fresh_optimizer,
        tuned.flow_dequantize,
    ) == ("dp", 1.2, 0.01, True, True)
    lp = learn_icl(replace(params, rl_algorithm="lp"), expert_steps)
    assert [len(h["mixture_weights"]) for h in lp.history] == [1, 1]
    a, b = learn_icl(params, expert_steps), learn_icl(params, expert_steps)
    assert [len(h["mixture_weights"]) for h in a.history] == [1, 1]
    assert without_time(a.metrics) == without_time(b.metrics)
    assert 0.0 <= a.metrics["cmse"] <= 1.0 and a.metrics["nad"] >= 0.0
    # The thesis code's settings stay reachable with one parameter.
    thesis = IclParams(ENV, settings="thesis").resolved()
    assert (
        thesis.rl_algorithm,
        thesis.rl_epochs,
        thesis.snapshot_every,
        thesis.adjust_outer,
        thesis.rl_preset,
        thesis.mixture_cap,
        thesis.keep_best,
        thesis.flow_epochs,
        thesis.flow_dequantize,
        thesis.constraint_lr,
        thesis.fresh_optimizer,
    ) == ("penalty", 500, 250, 20, "thesis", 0.0, False, 20, False, 5e-4, False)
    cart = IclParams("iclpipe/CartPoleMR-v0", settings="thesis").resolved()
    assert (cart.iterations, cart.rl_epochs, cart.hinge) == (10, 300, "mean")
    # CartPole's tuned default is the code's: no mixture cap (it ruined CartPoleMR's CMSE).
    assert IclParams("iclpipe/CartPoleMid-v0").resolved() == replace(
        IclParams("iclpipe/CartPoleMid-v0", settings="thesis").resolved(), settings="tuned"
    )


def test_family_ppo_overrides_merge_under_the_callers() -> None:
    from iclpipe.rl.ppo import DRIVING_PPO

    highd = IclParams("iclpipe/HighDCarFollowing-v0", rl_overrides=(("lr", 5e-4),)).resolved()
    assert dict(highd.rl_overrides) == {**DRIVING_PPO, "lr": 5e-4}
    assert highd.resolved().rl_overrides == highd.rl_overrides  # idempotent
    assert (highd.iterations, highd.rl_epochs) == (6, 30)
    thesis = IclParams("iclpipe/HighDCarFollowing-v0", settings="thesis").resolved()
    assert (thesis.rl_overrides, thesis.iterations) == ((), 3)


def test_initial_cost_defaults_and_effect(expert_steps: pl.DataFrame) -> None:
    # highD starts near beta (1 - gamma), the gridworlds at 0.01; everything else, and the
    # thesis settings, at 0.5.
    assert IclParams("iclpipe/HighDCarFollowing-v0").resolved().initial_cost == 1e-3
    assert (
        IclParams("iclpipe/HighDCarFollowing-v0", settings="thesis").resolved().initial_cost == 0.5
    )
    assert IclParams(ENV).resolved().initial_cost == 0.01
    assert IclParams(ENV, settings="thesis").resolved().initial_cost == 0.5
    assert IclParams("iclpipe/CartPoleMR-v0").resolved().initial_cost == 0.5
    with pytest.raises(IclpipeError, match="initial_cost"):
        IclParams(ENV, initial_cost=1.0)
    # The family default, given explicitly, is an identical run ...
    default = learn_icl(replace(TINY, iterations=1), expert_steps)
    same = learn_icl(replace(TINY, iterations=1, initial_cost=0.01), expert_steps)
    assert without_time(default.metrics) == without_time(same.metrics)
    half = learn_icl(replace(TINY, iterations=1, initial_cost=0.5), expert_steps)
    # ... and a low start puts the expert's first costs there, deterministically.
    low = replace(TINY, iterations=1, initial_cost=1e-3)
    a, b = learn_icl(low, expert_steps), learn_icl(low, expert_steps)
    assert without_time(a.metrics) == without_time(b.metrics)
    assert a.history[0]["mean_learned_cost"] != half.history[0]["mean_learned_cost"]


def test_nad_tolerance_stops_early(expert_steps: pl.DataFrame) -> None:
    result = learn_icl(replace(TINY, iterations=3, nad_tolerance=1e9), expert_steps)
    assert result.metrics["iterations"] == 1


def test_effective_beta() -> None:
    assert effective_beta(0.99, 0.6, "product") == pytest.approx(0.396)
    assert effective_beta(0.99, 0.6, "log") == pytest.approx(0.07, abs=0.01)
    assert effective_beta(20.0, 0.7, "log") == pytest.approx(18.79, abs=0.01)
    assert effective_beta(5.0, None, "off") == 5.0
    with pytest.raises(IclpipeError):
        effective_beta(1.0, None, "log")


def test_bad_params_are_clear_errors() -> None:
    with pytest.raises(IclpipeError, match="beta must be > 0"):
        IclParams(ENV, beta=0.0)
    with pytest.raises(IclpipeError, match=r"delta must lie in \(0, 1\)"):
        IclParams(ENV, delta=1.0)
    with pytest.raises(IclpipeError, match="not features of"):
        IclParams(ENV, features=("row", "speed"))
    with pytest.raises(IclpipeError, match="unknown environment"):
        IclParams("iclpipe/Nope-v0")


def test_bad_expert_data_is_a_clear_error(expert_steps: pl.DataFrame) -> None:
    with pytest.raises(IclpipeError, match="no steps"):
        expert_trajectories(expert_steps.head(0), ("row", "col"), ENV)
    with pytest.raises(IclpipeError, match=r"lacks columns \['col'\]") as err:
        expert_trajectories(expert_steps.drop("col"), ("row", "col"), ENV)
    assert "row" in err.value.what and "action" in err.value.fix
    trajs = expert_trajectories(expert_steps, ("row", "col"), ENV)
    assert len(trajs) == 20 and int(trajs.lengths.sum()) == expert_steps.height


def test_null_constraint_inputs_are_rejected() -> None:
    steps = pl.DataFrame(
        {"episode": [0, 0, 1], "step": [0, 1, 0], "row": [1, None, 2], "col": [0, 0, 0]}
    )
    with pytest.raises(IclpipeError, match=r"null \(absent\) values in \['row'\]"):
        expert_trajectories(steps, ("row", "col"), ENV)
    unordered = pl.DataFrame(
        {"episode": [1, 0, 0], "step": [0, 1, 0], "row": [1, 3, 2], "col": [0, 0, 0]}
    )
    arrays = expert_trajectories(unordered, ("row", "col"), ENV).to_arrays()
    assert [a[:, 0].tolist() for a in arrays] == [[2.0, 3.0], [1.0]]


def test_gridworld_defaults_use_the_cell_density_and_novel_points() -> None:
    tuned = IclParams("iclpipe/GridworldA-v0").resolved()
    assert (tuned.density, tuned.mixture_points) == ("counts", "novel")
    thesis = IclParams("iclpipe/GridworldA-v0", settings="thesis").resolved()
    assert (thesis.density, thesis.mixture_points) == ("flow", "all")
    assert IclParams("iclpipe/CartPoleMR-v0").resolved().density == "flow"
    with pytest.raises(IclpipeError, match="integer-valued"):
        IclParams("iclpipe/CartPoleMR-v0", density="counts")
