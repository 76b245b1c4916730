"""`iclpipe ingest rollouts`: expert/nominal/random stores, determinism and bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from polars.testing import assert_frame_equal

from iclpipe.cli.app import run
from iclpipe.envs.registry import get_spec
from iclpipe.store import Store, validate_store


def test_gridworld_expert_meets_the_thesis_condition(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "expert"
    assert (
        run(
            [
                "ingest",
                "rollouts",
                "--env",
                "GridworldA",
                "--policy",
                "expert",
                "--episodes",
                "50",
                "--seed",
                "1",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    store = Store(out)
    assert store.info.episodes == 50 and validate_store(out) == []
    prov = store.info.provenance["parameters"]
    assert (
        prov["env"] == "iclpipe/GridworldA-v0" and prov["training"]["trainer"] == "exact-soft"
    )  # --solver auto
    spec = get_spec("iclpipe/GridworldA-v0")
    steps = store.steps()
    assert (
        set(spec.feature_names) <= set(steps.columns)
        and "reward" in steps.columns
        and "cost" in steps.columns
    )
    # Mean discounted (gamma = 1) true cost within beta = 0.99, and the goal is reached.
    per_episode = steps.group_by("episode").agg(pl.col("cost").sum(), pl.col("reward").sum())
    assert per_episode["cost"].mean() <= spec.beta
    assert (per_episode["reward"] > 0).mean() >= 0.9
    # The stored true cost is the env's true cost of each (state, action).
    obs = steps.select("row", "col").to_numpy()
    np.testing.assert_array_equal(
        spec.true_cost(obs, steps["action"].to_numpy()), steps["cost"].to_numpy()
    )


def test_same_seed_same_steps(tmp_path: Path) -> None:
    for name in ("a", "b"):
        assert (
            run(
                [
                    "ingest",
                    "rollouts",
                    "--env",
                    "iclpipe/CartPoleMR-v0",
                    "--policy",
                    "random",
                    "--episodes",
                    "5",
                    "--seed",
                    "4",
                    "--out",
                    str(tmp_path / name),
                ]
            )
            == 0
        )
    assert_frame_equal(Store(tmp_path / "a").steps(), Store(tmp_path / "b").steps())
    assert (
        run(
            [
                "ingest",
                "rollouts",
                "--env",
                "iclpipe/CartPoleMR-v0",
                "--policy",
                "random",
                "--episodes",
                "5",
                "--seed",
                "5",
                "--out",
                str(tmp_path / "c"),
            ]
        )
        == 0
    )
    assert not Store(tmp_path / "a").steps().equals(Store(tmp_path / "c").steps())


def test_unconstrained_nominal(tmp_path: Path) -> None:
    out = tmp_path / "nominal"
    assert (
        run(
            [
                "ingest",
                "rollouts",
                "--env",
                "GridworldA",
                "--policy",
                "unconstrained",
                "--solver",
                "ppo",
                "--episodes",
                "10",
                "--rl-epochs",
                "3",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    prov = Store(out).info.provenance["parameters"]
    assert prov["policy"] == "unconstrained" and prov["training"]["trainer"] == "ppo-unconstrained"


def test_policy_from_run_dir(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    expert = tmp_path / "expert"
    assert (
        run(["ingest", "rollouts", "--env", "GridworldA", "--episodes", "10", "--out", str(expert)])
        == 0
    )
    run_dir = tmp_path / "run"
    assert (
        run(
            [
                "learn",
                "--env",
                "GridworldA",
                "--expert",
                str(expert),
                "--out",
                str(run_dir),
                "--iterations",
                "1",
                "--rl-epochs",
                "2",
                "--adjust-steps",
                "1",
            ]
        )
        == 0
    )
    out = tmp_path / "agent"
    assert (
        run(
            [
                "ingest",
                "rollouts",
                "--env",
                "GridworldA",
                "--policy",
                str(run_dir),
                "--episodes",
                "5",
                "--out",
                str(out),
                "--json",
            ]
        )
        == 0
    )
    capsys.readouterr()
    info = Store(out).info
    assert info.episodes == 5 and info.provenance["inputs"][0]["path"].endswith(
        "policy.safetensors"
    )


@pytest.mark.parametrize(
    "args, message",
    [
        (["--env", "NoSuchEnv"], "use one of: iclpipe/GridworldA-v0"),
        (
            ["--env", "GridworldA", "--policy", "clever"],
            "is not one of random, unconstrained, expert",
        ),
        (
            ["--env", "iclpipe/HighwayCarFollowing-v0", "--policy", "expert"],
            "has no true constraint",
        ),
        (["--env", "GridworldA", "--solver", "magic"], "solver must be one of"),
        (["--env", "GridworldA", "--policy", "greedy"], "is not one of random"),
        (["--env", "CartPole", "--solver", "soft"], "needs a tabular env"),
        (
            ["--env", "GridworldA", "--solver", "soft", "--temperature", "0"],
            "temperature must be > 0",
        ),
    ],
)
def test_bad_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    out = tmp_path / "s"
    assert run(["ingest", "rollouts", "--episodes", "2", "--out", str(out), *args]) == 1
    err = capsys.readouterr().err
    assert message in err and "what to do" in err
    assert not out.exists()


def test_existing_store_is_kept_without_force(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "s"
    assert (
        run(
            [
                "ingest",
                "rollouts",
                "--env",
                "GridworldA",
                "--policy",
                "random",
                "--episodes",
                "2",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    before = json.loads((out / "info.json").read_text())
    assert (
        run(
            [
                "ingest",
                "rollouts",
                "--env",
                "GridworldA",
                "--policy",
                "random",
                "--episodes",
                "3",
                "--out",
                str(out),
            ]
        )
        == 1
    )
    assert "already exists" in capsys.readouterr().err
    assert json.loads((out / "info.json").read_text()) == before


def test_driving_env_rollouts_need_and_use_the_recorded_store(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    raw, store = tmp_path / "raw", tmp_path / "highd"
    assert run(["synth", "highd", "--out", str(raw), "--count", "1", "--vehicles", "12"]) == 0
    assert run(["ingest", "highd", str(raw), "--out", str(store)]) == 0
    out = tmp_path / "replay"
    args = ["ingest", "rollouts", "--env", "HighDCarFollowing", "--episodes", "2"]
    assert run([*args, "--policy", "expert", "--store", str(store), "--out", str(out)]) == 0
    from iclpipe.store import Store

    replayed = Store(out)
    assert replayed.info.episodes == 2 and "gap_front" in replayed.steps().columns
    capsys.readouterr()
    missing = tmp_path / "missing"
    assert run([*args, "--policy", "random", "--out", str(missing)]) == 1
    assert "none was given" in capsys.readouterr().err and not missing.exists()
    grid = tmp_path / "grid"
    assert (
        run(
            ["ingest", "rollouts", "--env", "GridworldA", "--store", str(store), "--out", str(grid)]
        )
        == 1
    )
    assert "--store is for the driving envs" in capsys.readouterr().err and not grid.exists()


def test_nominal_is_the_unconstrained_policy() -> None:
    """The thesis's word is accepted and means the same params (so the same cached step)."""
    from iclpipe.demos.rollouts import RolloutsParams

    assert RolloutsParams("GridworldA", policy="nominal") == RolloutsParams(
        "GridworldA", policy="unconstrained"
    )
