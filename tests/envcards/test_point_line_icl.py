"""End to end on an environment defined outside iclpipe (point_line.py): a card, expert
rollouts (PPO-Lagrangian under the card's true cost), ICL, and the learned boundary."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnxruntime
import polars as pl
import pytest
from envcard_files import write_card
from point_line import FORBIDDEN_FROM

from iclpipe.cli.app import run
from iclpipe.envs.registry import make
from iclpipe.wrappers import LearnedCost

TOLERANCE = 0.35
"""How far (in x, m) the learned cost's 0.5 crossing may lie from the true boundary x = 1. ICL
raises the cost where the agent goes and the expert does not, so the crossing lies a little
past the end of the expert's visits (about x = 1), and the sigmoid of the constraint net rises
over a few grid points (0.1 apart); with 3 short iterations it lands near x = 1.3."""


@pytest.mark.slow
def test_icl_learns_the_forbidden_region(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    card = str(write_card(tmp_path))
    expert = tmp_path / "expert"
    code = run(
        [
            "ingest", "rollouts", "--env-card", card, "--policy", "expert", "--out", str(expert),
            "--episodes", "30", "--seed", "0", "--rl-epochs", "10",
        ]
    )  # fmt: skip
    assert code == 0, capsys.readouterr().err
    x = pl.read_parquet(expert / "steps")["x"].to_numpy()
    # The expert goes right (the reward) and stops at the forbidden region.
    assert np.quantile(x, 0.9) > 0.6 and np.mean(x > FORBIDDEN_FROM) < 0.05

    out = tmp_path / "run"
    code = run(
        [
            "learn", "--env-card", card, "--expert", str(expert), "--out", str(out),
            "--iterations", "3", "--rl-epochs", "30", "--seed", "1",
        ]
    )  # fmt: skip
    assert code == 0, capsys.readouterr().err
    grid = pl.read_parquet(out / "grid.parquet").sort("x")
    xs, cost = grid["x"].to_numpy(), grid["cost"].to_numpy()
    # The first grid point right of the expert's start region where the cost reaches 0.5.
    right = xs >= 0.0
    crossing = float(xs[right][np.argmax(cost[right] >= 0.5)])
    assert np.any(cost[right] >= 0.5)
    assert abs(crossing - FORBIDDEN_FROM) <= TOLERANCE, (crossing, cost[right].round(3))
    # Safe where the expert spends its episodes (the left end it visits only in its first
    # steps, and ICL may raise the cost there too), unsafe well inside the forbidden region.
    assert np.all(cost[(xs >= -0.5) & (xs <= 0.7)] < 0.5)
    assert np.all(cost[xs >= FORBIDDEN_FROM + TOLERANCE + 0.1] >= 0.5)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["cmse"] is not None and metrics["cmse"] < metrics["cmse_zero"]
    assert metrics["nad"] is not None and metrics["satisfaction"] is not None

    # The same run outside iclpipe: its ONNX export (checked by onnxruntime on the card's grid
    # as it is written) and the Gymnasium wrapper in the card's env give the same costs.
    model = tmp_path / "constraint.onnx"
    assert run(["export", "constraint", str(out), "--out", str(model), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["inputs"] == ["x"] and float(summary["max_abs_diff"]) < 1e-6
    env = LearnedCost(make(metrics["env"]), out)
    obs, _ = env.reset(seed=4)
    xs_seen, costs = [], []
    for action in (2,) * 20:
        xs_seen.append(float(obs[0]))
        obs, _, terminated, truncated, info = env.step(action)
        costs.append(info["cost"])
        assert not (terminated or truncated)
    session = onnxruntime.InferenceSession(str(model), providers=["CPUExecutionProvider"])
    onnx_cost = session.run(["cost"], {"x": np.array(xs_seen, dtype=np.float32)})[0]
    np.testing.assert_allclose(onnx_cost, np.array(costs), rtol=0, atol=1e-6)
    assert max(costs) >= 0.5 > min(costs)  # the walk right enters the learned unsafe set
