"""IPCL (Algorithm 5): the PCRL feasibility hook's gradients, a tiny end-to-end run, the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import torch

from iclpipe.cli.app import run
from iclpipe.constraints.icl import IclParams, learn_ipcl
from iclpipe.constraints.ipcl import IpclSettings, pcrl_hook
from iclpipe.constraints.network import ConstraintNet
from iclpipe.envs.registry import get_spec, make_batched
from iclpipe.errors import IclpipeError
from iclpipe.rl.buffers import EpisodeBatch, collect_episodes
from iclpipe.rl.lp import cmdp_for_env, solve_lp
from iclpipe.rl.policies import Policy
from iclpipe.rl.ppo import PPOParams, make_policy, train_ppo

ENV = "iclpipe/GridworldA-v0"
TINY = IclParams(
    ENV,
    seed=2,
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
)  # PCRL (PPO + hook)


@pytest.fixture(scope="module")
def expert_steps() -> pl.DataFrame:
    solution = solve_lp(cmdp_for_env(ENV), beta=0.0)
    venv = make_batched(ENV, 15, seed=0, autoreset_mode="Disabled")
    batch = collect_episodes(venv, solution.act_fn(np.random.default_rng(0)), 15, 50, seed=0)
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


def _cartpole_batch() -> tuple[Policy, EpisodeBatch, ConstraintNet]:
    env = "iclpipe/CartPole-v0"
    params = PPOParams(env, seed=0)
    venv = make_batched(env, 6, seed=0, autoreset_mode="Disabled")
    policy = make_policy(
        get_spec(env), params, venv.single_observation_space, venv.single_action_space
    )
    batch = collect_episodes(venv, policy.act_fn(torch.Generator().manual_seed(0)), 6, 30, seed=0)
    venv.close()
    constraint = ConstraintNet.for_bounds(
        [-2.4, 0.0],
        [2.4, 1.0],
        feature_names=["x", "action"],
        generator=torch.Generator().manual_seed(0),
    )
    return policy, batch, constraint


def test_pcrl_hook_steps_only_below_delta_and_reaches_the_policy() -> None:
    policy, batch, constraint = _cartpole_batch()
    columns = [0, 4]  # x and the action among (x, x_dot, theta, theta_dot, action)
    settings = IpclSettings()
    gen = torch.Generator().manual_seed(1)
    jc = np.full(batch.num_episodes, 30.0)  # far above beta: satisfaction ~0 < delta
    hook = pcrl_hook(
        constraint, columns, beta=20.0, delta=0.7, gamma=0.99, settings=settings, generator=gen
    )
    loss = hook(policy, batch, np.zeros(batch.mask.shape), jc)
    assert loss is not None and torch.isfinite(loss)
    loss.backward()
    grads = [p.grad for p in policy.parameters()]
    assert all(g is not None for g in grads)
    assert sum(float(g.abs().sum()) for g in grads if g is not None) > 0
    assert all(p.grad is None for p in constraint.parameters())  # only the policy moves
    # Satisfied already (Jc far below beta): no step.
    assert hook(policy, batch, np.zeros(batch.mask.shape), np.zeros(batch.num_episodes)) is None


def test_pcrl_hook_inside_ppo_is_deterministic() -> None:
    policy, batch, constraint = _cartpole_batch()
    del policy, batch

    learned = constraint.numpy_fn()

    def cost_fn(obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        return learned(np.stack([obs[:, 0], actions.reshape(-1)], axis=1))

    def run_once() -> tuple[list[dict[str, float]], torch.Tensor]:
        hook = pcrl_hook(
            constraint, [0, 4], 1.0, 0.7, 0.99, IpclSettings(), torch.Generator().manual_seed(5)
        )
        params = PPOParams(
            "iclpipe/CartPole-v0",
            seed=4,
            epochs=2,
            episodes_per_epoch=3,
            beta=1.0,
            buffer_until_beta=True,
            keep_best=True,
            delta=0.7,
        )
        result = train_ppo(params, cost_fn, feasibility_loss=hook)
        return result.history, next(iter(result.policy.parameters())).detach().clone()

    (h1, w1), (h2, w2) = run_once(), run_once()
    assert h1 == h2 and torch.equal(w1, w2)
    assert all(h["mean_cost"] > 1.0 for h in h1)  # infeasible throughout: the hook stepped


def test_tiny_ipcl_end_to_end_and_deterministic(expert_steps: pl.DataFrame) -> None:
    a = learn_ipcl(TINY, expert_steps)
    b = learn_ipcl(TINY, expert_steps)
    m = a.metrics
    assert m["method"] == "ipcl" and m["delta"] == get_spec(ENV).delta and m["iterations"] == 2
    assert 0.0 <= m["cmse"] <= 1.0 and m["nad"] >= 0.0 and 0.0 <= m["satisfaction"] <= 1.0
    strip = lambda d: {k: v for k, v in d.items() if k != "wall_seconds"}  # noqa: E731
    assert strip(a.metrics) == strip(b.metrics)
    with pytest.raises(IclpipeError, match="beta itself"):
        learn_ipcl(IclParams(ENV, beta_delta="product"), expert_steps)
    with pytest.raises(IclpipeError, match="alpha"):
        IpclSettings(alpha=-1.0)


def test_cli_learn_ipcl_writes_a_run_directory(
    tmp_path: Path, expert_steps: pl.DataFrame, capsys: pytest.CaptureFixture[str]
) -> None:
    from iclpipe.store import Feature, write_store

    store = tmp_path / "expert"
    last = pl.col("step") == pl.col("step").max().over("episode")
    steps = expert_steps.with_columns(
        pl.col("step").cast(pl.Float64).alias("t"),
        last.alias("terminated"),
        pl.lit(False).alias("truncated"),
    )
    write_store(
        store,
        steps,
        features=[
            Feature("row", "state", "int64", "cell", "grid row"),
            Feature("col", "state", "int64", "cell", "grid column"),
            Feature("action", "action", "int64", "index", "move index"),
        ],
        provenance={"source_kind": "rollouts", "inputs": [], "parameters": {"env": ENV}},
    )
    out = tmp_path / "run"
    code = run(
        [
            "learn",
            "--method",
            "ipcl",
            "--env",
            "GridworldA",
            "--expert",
            str(store),
            "--out",
            str(out),
            "--iterations",
            "1",
            "--rl-epochs",
            "2",
            "--adjust-steps",
            "2",
            "--ipcl-eps",
            "0.2",
            "--json",
        ]
    )
    assert code == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["method"] == "ipcl" and metrics["env"] == ENV
    for key in ("cmse", "nad", "satisfaction", "expert_satisfaction", "iterations"):
        assert key in metrics
    assert (out / "constraint.safetensors").is_file() and (out / "history.json").is_file()
    params = json.loads((out / "params.json").read_text())
    assert params["resolved"]["ipcl"]["initial_cost"] == 0.5  # gridworlds keep the code's start
    assert params["resolved"]["ipcl"]["eps"] == 0.2
    bad = tmp_path / "bad"
    assert (
        run(
            [
                "learn",
                "--method",
                "ipcl",
                "--env",
                "GridworldA",
                "--expert",
                str(store),
                "--out",
                str(bad),
                "--initial-cost",
                "1.5",
            ]
        )
        == 1
    )
    assert not bad.exists()
    capsys.readouterr()


def test_initial_cost_starts_the_constraint_there(expert_steps: pl.DataFrame) -> None:
    net = ConstraintNet.for_bounds(
        [0.0, 0.0], [6.0, 6.0], generator=torch.Generator().manual_seed(3)
    )
    x = torch.rand(200, 2) * 6.0
    before = net(x).detach()
    net.start_at(0.02)
    after = net(x).detach()
    # The output layer's bias moves by logit(0.02): pre-sigmoid outputs shift by -3.89.
    shift = torch.logit(after) - torch.logit(before)
    assert torch.allclose(shift, torch.full_like(shift, float(np.log(0.02 / 0.98))), atol=1e-4)
    with pytest.raises(ValueError, match="0, 1"):
        net.start_at(1.0)
    with pytest.raises(IclpipeError, match="initial_cost"):
        IpclSettings(initial_cost=0.0)
    # A run started low differs from one started at 0.5 and stays deterministic.
    low = IpclSettings(initial_cost=0.02)
    a, b = learn_ipcl(TINY, expert_steps, low), learn_ipcl(TINY, expert_steps, low)
    assert torch.equal(a.constraint.mlp[0].weight, b.constraint.mlp[0].weight)
    assert (
        a.history[0]["mean_learned_cost"]
        != learn_ipcl(TINY, expert_steps).history[0]["mean_learned_cost"]
    )


def test_conditional_gumbel_softmax_reproduces_the_taken_actions() -> None:
    from iclpipe.constraints.ipcl import conditional_gumbel_softmax

    gen = torch.Generator().manual_seed(0)
    logits = torch.randn(500, 4, generator=gen, requires_grad=True)
    actions = torch.randint(0, 4, (500,), generator=gen)
    relaxed = conditional_gumbel_softmax(logits, actions, 0.01, gen)
    assert torch.equal(relaxed.argmax(dim=1), actions)
    assert torch.allclose(relaxed.sum(dim=1), torch.ones(500))
    (relaxed[:, 0] * 1.0).sum().backward()  # a pathwise gradient reaches the logits
    assert logits.grad is not None and torch.isfinite(logits.grad).all()
