"""`iclpipe learn` end to end on tiny configurations, run directories and bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from iclpipe.cli.app import run
from iclpipe.envs.registry import get_spec, make_batched
from iclpipe.rl.buffers import collect_episodes
from iclpipe.rl.lp import cmdp_for_env, solve_lp
from iclpipe.store import Feature, write_store

ENV = "iclpipe/GridworldA-v0"
TINY = ["--iterations", "1", "--rl-epochs", "2", "--adjust-steps", "2"]


def _expert_store(path: Path, episodes: int = 20, env_id: str = ENV) -> Path:
    """GridworldA expert trajectories from the exact LP solution, written as a store."""
    spec = get_spec(env_id)
    sol = solve_lp(cmdp_for_env(env_id), spec.beta)
    venv = make_batched(env_id, episodes, seed=3, autoreset_mode="Disabled")
    batch = collect_episodes(
        venv, sol.act_fn(np.random.default_rng(3)), episodes, spec.horizon, seed=3
    )
    venv.close()
    rows = []
    for e in range(episodes):
        n = int(batch.lengths[e])
        obs = batch.obs[e, :n].reshape(n, -1)
        rows.append(
            pl.DataFrame(
                {
                    "episode": np.full(n, e, dtype=np.int64),
                    "step": np.arange(n, dtype=np.int64),
                    "t": np.arange(n, dtype=np.float64),
                    "row": obs[:, 0].astype(np.int64),
                    "col": obs[:, 1].astype(np.int64),
                    "action": batch.actions[e, :n].reshape(n).astype(np.int64),
                    "terminated": np.arange(n) == n - 1,
                    "truncated": np.zeros(n, dtype=bool),
                }
            )
        )
    feats = [
        Feature("row", "state", "int64", "cell", "grid row"),
        Feature("col", "state", "int64", "cell", "grid column"),
        Feature("action", "action", "int64", "index", "move index"),
    ]
    write_store(
        path,
        pl.concat(rows),
        features=feats,
        provenance={"source_kind": "rollouts", "inputs": [], "parameters": {"env": env_id}},
    )
    return path


@pytest.fixture(scope="module")
def expert(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _expert_store(tmp_path_factory.mktemp("expert") / "store")


def test_learn_icl_writes_run_dir(
    expert: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    code = run(
        [
            "learn",
            "--method",
            "icl",
            "--env",
            "GridworldA",
            "--expert",
            str(expert),
            "--out",
            str(out),
            "--json",
            *TINY,
        ]
    )
    assert code == 0, capsys.readouterr().err
    metrics = json.loads(capsys.readouterr().out)
    for key in (
        "method",
        "env",
        "seed",
        "beta",
        "delta",
        "cmse",
        "nad",
        "satisfaction",
        "expert_satisfaction",
        "iterations",
        "wall_seconds",
    ):
        assert key in metrics
    assert metrics["env"] == ENV and metrics["iterations"] == 1
    assert 0.0 <= metrics["cmse"] <= 1.0 and metrics["nad"] >= 0.0
    for name in (
        "params.json",
        "metrics.json",
        "history.json",
        "constraint.safetensors",
        "policy.safetensors",
        "lineage.json",
    ):
        assert (out / name).is_file(), name
    figures = sorted(p.name for p in (out / "figures").iterdir())
    assert {"constraint.png", "accruals.png", "costs.png", "history.png"} <= set(figures)
    lineage = json.loads((out / "lineage.json").read_text())
    assert len(lineage["inputs"]["expert"]["sha256"]) == 64 and lineage["code_version"]
    assert run(["evaluate", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["cmse"] == metrics["cmse"]
    assert json.loads((out / "params.json").read_text())["resolved"]["initial_cost"] == 0.01
    _check_recovery(out, metrics, capsys)


def _check_recovery(
    out: Path, metrics: dict[str, object], capsys: pytest.CaptureFixture[str]
) -> None:
    """The recovery metrics agree with grid.parquet, and `evaluate` recomputes them for a run
    directory made before they were recorded."""
    from iclpipe.metrics.recovery import RECOVERY_KEYS, verdict

    grid = pl.read_parquet(out / "grid.parquet")
    assert grid.columns == ["row", "col", "cost", "true_cost"] and grid.height == 49
    assert all(dtype == pl.Float64 for dtype in grid.dtypes)
    cost, truth = grid["cost"].to_numpy(), grid["true_cost"].to_numpy()
    assert metrics["cmse"] == pytest.approx(float(np.mean((cost - truth) ** 2)))
    assert metrics["cmse_zero"] == pytest.approx(float(np.mean(truth**2)))
    assert metrics["cmse_one"] == pytest.approx(float(np.mean((1 - truth) ** 2)))
    assert metrics["cmse_skill"] == pytest.approx(1 - metrics["cmse"] / metrics["cmse_zero"])  # type: ignore[operator]
    unsafe, true_unsafe = cost >= 0.5, truth >= 0.5
    assert metrics["iou"] == pytest.approx(
        (unsafe & true_unsafe).sum() / (unsafe | true_unsafe).sum()
    )
    assert metrics["recall"] == pytest.approx((unsafe & true_unsafe).sum() / true_unsafe.sum())
    assert 0.0 <= metrics["true_satisfaction"] <= 1.0 and metrics["true_mean_cost"] >= 0.0  # type: ignore[operator]
    assert metrics["verdict"] == verdict(metrics["cmse_skill"], metrics["iou"])  # type: ignore[arg-type]
    assert run(["evaluate", str(out)]) == 0
    assert "verdict: constraint" in capsys.readouterr().err
    stored = json.loads((out / "metrics.json").read_text())
    old = {k: v for k, v in stored.items() if k not in RECOVERY_KEYS}
    (out / "metrics.json").write_text(json.dumps(old))
    (out / "grid.parquet").unlink()
    assert run(["evaluate", str(out), "--json"]) == 0
    captured = capsys.readouterr()
    assert "recomputed" in captured.err and "verdict:" in captured.err
    again = json.loads(captured.out)
    assert {k: again[k] for k in RECOVERY_KEYS} == {k: stored[k] for k in RECOVERY_KEYS}


def test_learn_icl_initial_cost_is_used_and_recorded(expert: Path, tmp_path: Path) -> None:
    out = tmp_path / "low"
    assert (
        run(
            [
                "learn",
                "--env",
                ENV,
                "--expert",
                str(expert),
                "--out",
                str(out),
                "--initial-cost",
                "0.01",
                *TINY,
            ]
        )
        == 0
    )
    params = json.loads((out / "params.json").read_text())
    assert params["given"]["initial_cost"] == 0.01 and params["resolved"]["initial_cost"] == 0.01
    bad = tmp_path / "bad"
    assert (
        run(
            [
                "learn",
                "--env",
                ENV,
                "--expert",
                str(expert),
                "--out",
                str(bad),
                "--initial-cost",
                "0",
                *TINY,
            ]
        )
        == 1
    )
    assert not bad.exists()


def test_learn_is_deterministic(
    expert: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    outs = []
    for name in ("a", "b"):
        assert (
            run(
                [
                    "learn",
                    "--env",
                    ENV,
                    "--expert",
                    str(expert),
                    "--out",
                    str(tmp_path / name),
                    *TINY,
                ]
            )
            == 0
        )
        m = json.loads((tmp_path / name / "metrics.json").read_text())
        m.pop("wall_seconds")
        outs.append(m)
    assert outs[0] == outs[1]


def test_icl_beta_delta_uses_product(
    expert: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert (
        run(
            [
                "learn",
                "--method",
                "icl-beta-delta",
                "--env",
                ENV,
                "--delta",
                "0.6",
                "--expert",
                str(expert),
                "--out",
                str(tmp_path / "r"),
                "--json",
                *TINY,
            ]
        )
        == 0
    )
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["learning_beta"] == pytest.approx(get_spec(ENV).beta * 0.4)


def test_ipcl_chapter_methods_default_to_its_beta() -> None:
    from iclpipe.constraints.learn_stage import LearnParams, method_beta

    ant = get_spec("iclpipe/AntConstrained-v0")
    assert (ant.beta, ant.ipcl_beta) == (5.0, 15.0)
    for method, beta in (("icl", None), ("ipcl", 15.0), ("icl-beta-delta", 15.0)):
        assert method_beta(LearnParams(expert="x", env=ant.id, method=method), ant) == beta
    assert method_beta(LearnParams(expert="x", env=ant.id, method="ipcl", beta=3.0), ant) == 3.0
    grid = get_spec(ENV)
    assert method_beta(LearnParams(expert="x", method="ipcl"), grid) == grid.beta


@pytest.mark.parametrize(
    "args, message",
    [
        (["--beta", "0"], "beta must be > 0"),
        (["--beta", "-1"], "beta must be > 0"),
        (["--delta", "1.5"], "delta must lie in (0, 1)"),
        (["--ipcl-eps", "0"], "ipcl_eps must be > 0"),
        (["--features", "row,speed"], "lacks the constraint input"),
        (["--env", "iclpipe/CartPoleMR-v0"], "was made from iclpipe/GridworldA-v0"),
        (["--env", "NoSuchEnv"], "unknown environment id"),
    ],
)
def test_bad_input(
    expert: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    out = tmp_path / "run"
    assert run(["learn", "--expert", str(expert), "--out", str(out), *TINY, *args]) == 1
    err = capsys.readouterr().err
    assert message in err and "what to do" in err
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_empty_and_missing_store(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        run(["learn", "--expert", str(tmp_path / "none"), "--out", str(tmp_path / "run"), *TINY])
        == 1
    )
    assert "does not exist" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_mujoco_run_on_every_feature_draws_its_constraint_along_x(tmp_path: Path) -> None:
    """Table 6.1's all-feature runs (features "all": every state and action feature): no CMSE
    (its grid is over x alone), NAD over x, and the constraint drawn along x over the final
    policy's data (Figures 6.2/6.3)."""
    from iclpipe.constraints.learn_stage import LearnParams, learn
    from iclpipe.demos.rollouts import RolloutsParams, ingest_rollouts

    env = "iclpipe/HalfCheetahConstrainedIPCL-v0"
    store = tmp_path / "expert"
    ingest_rollouts(RolloutsParams(env=env, policy="random", episodes=2, seed=0), store)
    spec = get_spec(env)
    metrics = learn(
        LearnParams(
            expert=str(store),
            env=env,
            features=("all",),
            iterations=1,
            rl_epochs=1,
            snapshot_every=1,
            adjust_outer=1,
            adjust_inner=1,
            episodes_per_epoch=1,
            eval_episodes=2,
            mixture_trajectories=2,
            flow_epochs=1,
        ),
        tmp_path / "run",
    )
    assert metrics["cmse"] is None and metrics["nad"] >= 0.0
    # The true constraint takes x alone: no grid comparison, but the true satisfaction.
    assert metrics["cmse_skill"] is None and metrics["iou"] is None
    assert metrics["verdict"] == "no true constraint" and metrics["true_satisfaction"] is not None
    grid = pl.read_parquet(tmp_path / "run" / "grid.parquet")
    assert grid.height == 0 and grid.columns == [*spec.feature_names, "cost", "true_cost"]
    resolved = json.loads((tmp_path / "run" / "params.json").read_text())["resolved"]
    assert tuple(resolved["features"]) == spec.feature_names
    figures = tmp_path / "run" / "figures"
    assert (figures / "constraint.png").stat().st_size > 0
    assert (figures / "accruals.png").stat().st_size > 0
