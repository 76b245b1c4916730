"""`iclpipe envs list`: human table on stderr, JSON on stdout."""

from __future__ import annotations

import json

import pytest

from iclpipe.cli.app import run


def test_envs_list_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["envs", "list", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    by_id = {e["id"]: e for e in data["environments"]}
    assert len(by_id) == 17
    mr = by_id["iclpipe/CartPoleMR-v0"]
    assert mr["state_features"] == ["x", "x_dot", "theta", "theta_dot"]
    assert mr["action_features"] == ["action"] and mr["beta"] == 50.0
    assert "x <= 0.2" in mr["true_constraint"]
    assert by_id["iclpipe/HighwayCarFollowing-v0"]["true_constraint"] is None


def test_envs_list_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["envs", "list"]) == 0
    captured = capsys.readouterr()
    assert captured.out == "" and "GridworldA" in captured.err
