"""Runs for the tests of a learned constraint's use outside iclpipe.

`learned_run` is a real (tiny) `iclpipe learn` run on GridworldA; `write_run` writes the files
of a run directory that `load_constraint` reads (constraint.safetensors, params.json) around a
network whose weights a test sets by hand, so its costs can be computed by hand.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest
import torch

from iclpipe.constraints.network import ConstraintNet, save_constraint


@pytest.fixture(scope="session")
def learned_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished GridworldA run: the exact expert's demonstrations, one short ICL iteration."""
    from iclpipe import LearnParams, RolloutsParams, ingest_rollouts, learn

    root = tmp_path_factory.mktemp("gridworld")
    expert = root / "expert"
    ingest_rollouts(RolloutsParams(env="GridworldA", episodes=20, seed=3), expert)
    params = LearnParams(
        expert=str(expert),
        env="GridworldA",
        iterations=1,
        rl_epochs=1,
        adjust_outer=1,
        adjust_inner=1,
        eval_episodes=2,
        mixture_trajectories=5,
        flow_epochs=1,
        episodes_per_epoch=5,
    )
    learn(params, root / "run")
    return root / "run"


def hand_net(
    features: Sequence[str],
    w1: Sequence[float],
    b1: float,
    w2: float,
    b2: float,
    *,
    shift: Sequence[float] | None = None,
    scale: Sequence[float] | None = None,
) -> ConstraintNet:
    """A net with one hidden unit: sigmoid(w2 * relu(w1 . (x - shift) / scale + b1) + b2)."""
    net = ConstraintNet(
        len(features), (1,), shift=shift, scale=scale, feature_names=tuple(features)
    )
    first, last = net.mlp[0], net.mlp[2]
    assert isinstance(first, torch.nn.Linear) and isinstance(last, torch.nn.Linear)
    with torch.no_grad():
        first.weight.copy_(torch.tensor([list(w1)]))
        first.bias.fill_(b1)
        last.weight.fill_(w2)
        last.bias.fill_(b2)
    return net


def hand_cost(
    x: np.ndarray,
    w1: Sequence[float],
    b1: float,
    w2: float,
    b2: float,
    shift: Sequence[float] | None = None,
    scale: Sequence[float] | None = None,
) -> np.ndarray:
    """`hand_net`'s cost of the rows of x, in float64 numpy."""
    z = (np.asarray(x, float) - (0.0 if shift is None else np.asarray(shift))) / (
        1.0 if scale is None else np.asarray(scale)
    )
    hidden = np.maximum(z @ np.asarray(w1, float) + b1, 0.0)
    return 1.0 / (1.0 + np.exp(-(w2 * hidden + b2)))


def write_run(path: Path, net: ConstraintNet, env: str | None) -> Path:
    """A run directory holding `net` as its constraint and `env` in params.json."""
    path.mkdir(parents=True)
    save_constraint(net, path / "constraint.safetensors")
    record = {"given": {"env": env}, "resolved": {"features": list(net.feature_names)}}
    if env is not None:
        record["env"] = env
    (path / "params.json").write_text(json.dumps(record), encoding="utf-8")
    return path
