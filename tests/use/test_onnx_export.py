"""`iclpipe export constraint RUN --format onnx`: the torch network as an ONNX model."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import onnx
import onnxruntime as ort
import pytest
from conftest import hand_cost, hand_net, write_run

import iclpipe
from iclpipe.cli.app import run
from iclpipe.constraints import export
from iclpipe.constraints.network import save_constraint
from iclpipe.wrappers import LearnedCost

W1, B1, W2, B2 = (0.8, -1.2), 0.3, 1.7, -0.4


def _export(capsys: pytest.CaptureFixture[str], *args: str) -> dict[str, object]:
    code = run(["export", "constraint", *args, "--json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    summary: dict[str, object] = json.loads(captured.out)
    return summary


def _session(path: Path) -> ort.InferenceSession:
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def test_onnx_and_the_wrapper_give_the_same_costs(
    learned_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "constraint.onnx"
    summary = _export(capsys, str(learned_run), "--out", str(out))
    assert summary["inputs"] == ["row", "col"] and summary["output"] == "cost"
    assert summary["check_points"] == 49 and "grid.parquet" in str(summary["checked_on"])
    assert float(str(summary["max_abs_diff"])) < 1e-6
    session = _session(out)
    assert [i.name for i in session.get_inputs()] == ["row", "col"]
    assert [o.name for o in session.get_outputs()] == ["cost"]
    meta = session.get_modelmeta().custom_metadata_map
    assert json.loads(meta["features"]) == ["row", "col"]
    assert meta["env"] == "iclpipe/GridworldA-v0" and meta["format"] == export.ONNX_FORMAT
    # The same run in an env loop (the wrapper) and through the ONNX model.
    env = LearnedCost(gym.make("iclpipe/GridworldA-v0"), learned_run)
    env.action_space.seed(1)
    obs, _ = env.reset(seed=1)
    rows, costs = [], []
    for _ in range(60):
        action = env.action_space.sample()
        rows.append(obs.astype(np.float32))
        obs, _, terminated, truncated, info = env.step(action)
        costs.append(info["cost"])
        if terminated or truncated:
            obs, _ = env.reset()
    x = np.array(rows)
    onnx_cost = session.run(["cost"], {"row": x[:, 0], "col": x[:, 1]})[0]
    assert onnx_cost.shape == (60,)
    np.testing.assert_allclose(onnx_cost, np.array(costs), rtol=0, atol=1e-6)


def test_model_matches_a_hand_computed_network(tmp_path: Path) -> None:
    net = hand_net(("x", "action"), W1, B1, W2, B2, shift=(0.5, 0.5), scale=(2.0, 0.5))
    run_dir = write_run(tmp_path / "run", net, "iclpipe/CartPoleMR-v0")
    summary = export.export_constraint(
        export.ConstraintExportParams(str(run_dir)), tmp_path / "c.onnx"
    )
    # No grid.parquet: the CartPole metric grid over (x, action), 49 x 2 points.
    assert summary["check_points"] == 98 and "cartpole metric grid" in summary["checked_on"]
    session = _session(tmp_path / "c.onnx")
    x = np.array([[-2.0, 0.0], [0.0, 1.0], [1.5, 0.0], [3.0, 1.0]], dtype=np.float32)
    got = session.run(["cost"], {"x": x[:, 0], "action": x[:, 1]})[0]
    want = hand_cost(x, W1, B1, W2, B2, (0.5, 0.5), (2.0, 0.5))
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)
    model = onnx.load(str(tmp_path / "c.onnx"))
    docs = {i.name: i.doc_string for i in model.graph.input}
    assert docs["x"].endswith("[m]"), docs  # unit and description from the env spec


def test_a_file_without_run_or_env_is_checked_on_its_normalization_box(tmp_path: Path) -> None:
    net = hand_net(("a", "b"), W1, B1, W2, B2, shift=(10.0, -3.0), scale=(5.0, 1.0))
    save_constraint(net, tmp_path / "c.safetensors")
    summary = export.export_constraint(
        export.ConstraintExportParams(str(tmp_path / "c.safetensors")), tmp_path / "c.onnx"
    )
    assert summary["env"] is None and summary["check_points"] == export.BOX_POINTS
    points, _ = export.check_points(iclpipe.load_constraint(tmp_path / "c.safetensors"))
    # shift -+ scale: a [5, 15] x [-4, -2] box, filled (1000 uniform draws reach its edges).
    assert (points.min(axis=0) >= [5.0, -4.0]).all() and (points.max(axis=0) <= [15.0, -2.0]).all()
    np.testing.assert_allclose(points.min(axis=0), [5.0, -4.0], atol=0.05)
    np.testing.assert_allclose(points.max(axis=0), [15.0, -2.0], atol=0.05)


def test_outputs_are_replaced_only_when_they_are_exported_constraints(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run_dir = write_run(tmp_path / "run", hand_net(("row", "col"), W1, B1, W2, B2), None)
    out = tmp_path / "c.onnx"
    _export(capsys, str(run_dir), "--out", str(out))
    first = out.read_bytes()
    assert run(["export", "constraint", str(run_dir), "--out", str(out)]) == 1
    assert "already exists" in capsys.readouterr().err
    _export(capsys, str(run_dir), "--out", str(out), "--force")
    assert export.is_export(out) and out.read_bytes() == first
    other = tmp_path / "notes.onnx"
    other.write_text("my notes\n", encoding="utf-8")
    foreign = tmp_path / "foreign.onnx"
    model = onnx.load(str(out))
    del model.metadata_props[:]
    onnx.save(model, str(foreign))
    for path in (other, foreign):
        before = path.read_bytes()
        assert run(["export", "constraint", str(run_dir), "--out", str(path), "--force"]) == 1
        err = capsys.readouterr().err
        assert "replaces only an ONNX constraint exported by iclpipe" in err
        assert path.read_bytes() == before
    assert run(["export", "constraint", str(run_dir), "--out", str(run_dir / "c.onnx")]) == 1
    assert "lies inside the input" in capsys.readouterr().err
    tflite = ["--out", str(tmp_path / "x.tf"), "--format", "tflite"]
    assert run(["export", "constraint", str(run_dir), *tflite]) == 1
    assert "unknown constraint export format 'tflite'" in capsys.readouterr().err
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == ["c.onnx", "foreign.onnx", "notes.onnx", "run"]


def test_a_failed_check_leaves_no_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    run_dir = write_run(tmp_path / "run", hand_net(("row", "col"), W1, B1, W2, B2), None)
    # No difference is below 0: the real comparison runs and fails.
    monkeypatch.setattr(export, "TOLERANCE", 0.0)
    assert run(["export", "constraint", str(run_dir), "--out", str(tmp_path / "c.onnx")]) == 1
    err = capsys.readouterr().err
    assert "differs from the torch network" in err and "no file was written" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_missing_onnxruntime_says_what_to_install(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    run_dir = write_run(tmp_path / "run", hand_net(("row", "col"), W1, B1, W2, B2), None)
    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # import raises ImportError
    assert run(["export", "constraint", str(run_dir), "--out", str(tmp_path / "c.onnx")]) == 1
    err = capsys.readouterr().err
    assert "onnxruntime is not installed" in err and "pip install 'iclpipe[onnx]'" in err
    assert not (tmp_path / "c.onnx").exists()
