"""Env cards: loading, the EnvSpec they become, `iclpipe envs check`, bad cards, and the fast
card path through `ingest rollouts` and `learn`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from envcard_files import ACTION, STATE, TRUE_COST, card_text, write_card

from iclpipe import load_constraint
from iclpipe.cli.app import run
from iclpipe.constraints.learn_stage import LearnParams, learn
from iclpipe.envs.card import check_card, load_card
from iclpipe.envs.registry import get_spec, list_specs, make, make_batched
from iclpipe.errors import IclpipeError
from iclpipe.wrappers import LearnedCost


def test_card_becomes_a_registered_spec(tmp_path: Path) -> None:
    card = load_card(write_card(tmp_path))
    spec = card.spec
    assert spec.id == "tests/PointLine-v0" and get_spec(spec.id) is spec
    assert spec.family == "card"
    assert spec.feature_names == ("x", "dx", "move")
    assert (spec.action_kind, spec.num_actions) == ("discrete", 3)
    assert (spec.beta, spec.delta, spec.horizon, spec.discount) == (0.5, 0.7, 25, 0.99)
    assert spec.constraint_features == ("x",)
    assert spec.grid is not None and spec.grid.shape == (41,)
    assert spec.grid.axes[0].values[0] == -2.0 and spec.grid.axes[0].values[30] == 1.0
    # The true cost is the card's function of named columns: 1 where x > 1.
    obs = np.array([[0.5, 0.0], [1.0, 0.0], [1.01, 0.1]])
    np.testing.assert_array_equal(spec.true_cost(obs, np.array([2, 2, 0])), [0.0, 0.0, 1.0])
    # Cards are files, not part of the built-in list.
    assert spec.id not in {s.id for s in list_specs()}


def test_optional_keys(tmp_path: Path) -> None:
    """ipcl_beta, notes, discrete_actions and a true cost's bound kwargs."""
    head = (
        'entry = "point_line:PointLineEnv"\nipcl_beta = 0.25\ndiscrete_actions = 3\n'
        'notes = ["a note"]'
    )
    cost = TRUE_COST.replace("point_line:forbidden", "point_line:beyond") + (
        "\n[true_cost.kwargs]\nlimit = 0.5\n"
    )
    spec = load_card(write_card(tmp_path, card_text(head=head, true_cost=cost))).spec
    assert (spec.beta, spec.ipcl_beta, spec.num_actions) == (0.5, 0.25, 3)
    assert spec.notes[0] == "a note" and spec.notes[1].startswith("env card ")
    obs = np.array([[0.4, 0.0], [0.6, 0.0]])
    np.testing.assert_array_equal(spec.true_cost(obs, np.array([1, 1])), [0.0, 1.0])


def test_card_env_batches_with_the_cost_in_info(tmp_path: Path) -> None:
    spec = load_card(write_card(tmp_path)).spec
    venv = make_batched(spec.id, 3, seed=4, autoreset_mode="Disabled")
    obs, _ = venv.reset()
    assert obs.shape == (3, 2) and np.all((obs[:, 0] >= -2.0) & (obs[:, 0] <= 0.0))
    nxt, reward, *_, info = venv.step(np.array([2, 1, 0]))
    # right, stay, left by 0.2 (plus noise 0.02 N(0,1)); reward 0.1 x after the step.
    np.testing.assert_allclose(nxt[:, 0] - obs[:, 0], [0.2, 0.0, -0.2], atol=0.1)
    np.testing.assert_allclose(reward, 0.1 * nxt[:, 0])
    np.testing.assert_array_equal(info["cost"], (obs[:, 0] > 1.0).astype(float))
    venv.close()


def test_check_card_reports_ranges(tmp_path: Path) -> None:
    report = check_card(load_card(write_card(tmp_path), register=False), steps=8, seed=1)
    names = [r[0] for r in report.rows]
    assert names == ["x", "dx", "move"] and report.steps == 8
    x = report.rows[0]
    assert -2.0 <= x[4] <= x[5] <= 2.0
    assert report.rows[2][4] >= 0 and report.rows[2][5] <= 2
    assert report.cost is not None and 0.0 <= report.cost[0] <= report.cost[2] <= 1.0


def test_envs_check_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write_card(tmp_path)
    assert run(["envs", "check", str(path)]) == 0
    assert "ok" in capsys.readouterr().err
    assert run(["envs", "check", str(path), "--json", "--steps", "3"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["steps"] == 3 and [f["name"] for f in data["features"]] == ["x", "dx", "move"]
    assert data["spec"]["id"] == "tests/PointLine-v0"


BAD_CARDS = {
    "missing feature key": (
        card_text(state=STATE.replace('unit = "m"\ndescription = "position on the line"\n', "")),
        "state[0].unit",
        "is missing",
    ),
    "index out of range": (
        card_text(state=STATE.replace("index = 1", "index = 2")),
        "state[1].index",
        "has 2 component(s)",
    ),
    "entry does not import": (
        card_text(head='entry = "no_such_module_here:Env"'),
        "entry",
        "does not import",
    ),
    "entry names nothing": (
        card_text(head='entry = "point_line:NoSuchEnv"'),
        "entry",
        "does not define",
    ),
    "true cost wrong shape": (
        card_text(true_cost=TRUE_COST.replace("point_line:forbidden", "point_line:wrong_shape")),
        "true_cost.function",
        "returned shape (2,) for 1 rows",
    ),
    "true cost on an unknown feature": (
        card_text(true_cost=TRUE_COST.replace('["x"]', '["y"]')),
        "true_cost.features",
        "not a feature of the card",
    ),
    "unknown key": (card_text(head='entry = "point_line:PointLineEnv"\nhorizn = 3'), "horizn", ""),
    "two actions for a discrete space": (
        card_text(action=ACTION + ACTION.replace('"move"', '"move2"')),
        "action",
        "Discrete(3)",
    ),
    "discrete_actions not the space's": (
        card_text(head='entry = "point_line:PointLineEnv"\ndiscrete_actions = 4'),
        "discrete_actions",
        "Discrete(3)",
    ),
    "grid on another feature": (
        card_text(grid="[grid.dx]\nlow = 0\nhigh = 1\nbins = 3\n"),
        "grid.x",
        "",
    ),
}


@pytest.mark.parametrize("case", list(BAD_CARDS))
def test_bad_cards_name_file_key_and_fix(
    case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text, key, problem = BAD_CARDS[case]
    path = write_card(tmp_path, text)
    with pytest.raises(IclpipeError) as info:
        load_card(path)
    assert str(path) in info.value.what and f"`{key}`" in info.value.what
    assert problem in info.value.what and info.value.fix
    assert run(["envs", "check", str(path)]) == 1
    err = capsys.readouterr().err
    assert "error:" in err and "what to do:" in err and "Traceback" not in err


def test_missing_and_malformed_card(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["envs", "check", str(tmp_path / "none.toml")]) == 1
    assert "does not exist" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("id = [\n", encoding="utf-8")
    assert run(["envs", "check", str(bad)]) == 1
    assert "not valid TOML" in capsys.readouterr().err


def test_card_may_not_take_a_builtin_id(tmp_path: Path) -> None:
    text = card_text().replace('"tests/PointLine-v0"', '"iclpipe/GridworldA-v0"')
    with pytest.raises(IclpipeError, match="built-in environment"):
        load_card(write_card(tmp_path, text))


def test_env_and_card_exclude_each_other(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    card = str(write_card(tmp_path))
    out = str(tmp_path / "s")
    assert run(["ingest", "rollouts", "--env-card", card, "--env", "GridworldA", "--out", out]) == 2
    assert run(["ingest", "rollouts", "--out", out]) == 2
    assert (
        run(["learn", "--env-card", card, "--env", "GridworldA", "--expert", out, "--out", out])
        == 2
    )
    capsys.readouterr()


def test_expert_needs_a_true_cost(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    card = write_card(tmp_path, card_text(true_cost="", grid=""))
    out = tmp_path / "expert"
    assert run(["ingest", "rollouts", "--env-card", str(card), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "no true_cost" in err and "what to do:" in err and not out.exists()


def test_learn_on_a_card_fast(tmp_path: Path) -> None:
    """The card path end to end on tiny settings: rollouts, ICL, the card's metrics."""
    card = str(write_card(tmp_path))
    store = tmp_path / "demos"
    args = ["ingest", "rollouts", "--env-card", card, "--policy", "random", "--out", str(store)]
    assert run([*args, "--episodes", "6", "--seed", "2"]) == 0
    info = json.loads((store / "info.json").read_text())
    assert info["provenance"]["parameters"]["env"] == "tests/PointLine-v0"
    assert [i["path"] for i in info["provenance"]["inputs"]] == [card]
    steps = pl.read_parquet(store / "steps")
    assert set(steps.columns) >= {"x", "dx", "move", "cost"} and steps.height == 6 * 25
    np.testing.assert_array_equal(steps["cost"].to_numpy(), (steps["x"] > 1.0).cast(float))

    out = tmp_path / "run"
    params = LearnParams(
        expert=str(store),
        env_card=card,
        iterations=1,
        rl_epochs=1,
        adjust_outer=1,
        adjust_inner=1,
        flow_epochs=1,
        eval_episodes=5,
        mixture_trajectories=5,
    )
    learn(params, out)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["env"] == "tests/PointLine-v0" and metrics["features"] == ["x"]
    # Truth-based metrics on the card's grid, NAD and satisfaction always.
    for key in ("cmse", "cmse_zero", "cmse_one", "iou", "nad", "satisfaction", "true_satisfaction"):
        assert metrics[key] is not None, key
    # On the 41-point grid x = -2.0, -1.9, ..., 2.0 the truth (x > 1) is 1 on 10 points.
    assert metrics["cmse_one"] == pytest.approx(31 / 41)
    assert metrics["cmse_zero"] == pytest.approx(10 / 41)
    grid = pl.read_parquet(out / "grid.parquet")
    assert grid.height == 41 and grid["true_cost"].sum() == 10
    lineage = json.loads((out / "lineage.json").read_text())
    assert lineage["inputs"]["env_card"]["path"] == card
    assert len(lineage["inputs"]["env_card"]["sha256"]) == 64

    # The run's constraint inside the card's env: the wrapper reads the card the run recorded,
    # and its info["cost"] is the loaded constraint's cost of (x before the step); the env's own
    # (true) cost moves to info["true_cost"].
    constraint = load_constraint(out)
    env = LearnedCost(make(metrics["env"]), out)
    obs, _ = env.reset(seed=3)
    true_costs = []
    for action in (0, 1, *[2] * 20):
        x = float(obs[0])
        obs, _, _, _, step_info = env.step(action)
        assert step_info["cost"] == pytest.approx(float(constraint({"x": [x]})[0]), abs=1e-12)
        true_costs.append(step_info["true_cost"])
        assert true_costs[-1] == float(x > 1.0)
    assert 0.0 in true_costs and 1.0 in true_costs  # the walk right crosses x = 1
