"""benchmarks/reproduce_thesis.py keeps each finished run as a committed record and rebuilds
its table from records alone (a fresh machine has no --work folder)."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _module() -> ModuleType:
    spec = importlib.util.spec_from_file_location(
        "reproduce_thesis", ROOT / "benchmarks" / "reproduce_thesis.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["reproduce_thesis"] = module
    spec.loader.exec_module(module)
    return module


def _fake_run(work: Path, cell: str, seed: int, cmse: float) -> None:
    out = work / "runs" / cell / f"seed{seed}"
    out.mkdir(parents=True)
    metrics = {"cmse": cmse, "nad": 0.5, "satisfaction": 1.0, "seed": seed, "wall_seconds": 9.0}
    files = {
        "metrics.json": metrics,
        "params.json": {"given": {"seed": seed}},
        "history.json": [{"iteration": 0, "cmse": cmse}],
        "lineage.json": {"code_version": "0.1.0+gtest"},
    }
    for name, value in files.items():
        (out / name).write_text(json.dumps(value))
    (out.parent / f"seed{seed}.cpu.json").write_text(json.dumps({"cpu_seconds": 7.5}))


def test_records_survive_the_work_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    rt = _module()
    work, records = tmp_path / "work", tmp_path / "records"
    _fake_run(work, "icl-gridworld-a", 1, 0.07)
    _fake_run(work, "icl-gridworld-a", 3, 0.09)
    out1 = tmp_path / "table1.md"
    assert (
        rt.main(
            [
                "--cells",
                "icl-gridworld-a",
                "--seeds",
                "3",
                "--work",
                str(work),
                "--records",
                str(records),
                "--report-only",
                "--out",
                str(out1),
            ]
        )
        == 0
    )
    record = json.loads((records / "icl-gridworld-a" / "seed3.json").read_text())
    assert record["metrics"]["cmse"] == 0.09 and record["cpu_seconds"] == 7.5
    assert record["history"] == [{"iteration": 0, "cmse": 0.09}]
    assert record["lineage"]["code_version"] == "0.1.0+gtest"

    # A fresh machine: no work folder; the records alone give the same row, and nothing runs.
    import iclpipe.constraints.learn_stage as learn_stage

    def no_learning(*args: object, **kwargs: object) -> None:
        raise AssertionError("a recorded run was run again")

    monkeypatch.setattr(learn_stage, "learn", no_learning)
    out2 = tmp_path / "table2.md"
    assert (
        rt.main(
            [
                "--cells",
                "icl-gridworld-a",
                "--seeds",
                "3",
                "--work",
                str(tmp_path / "new"),
                "--records",
                str(records),
                "--report-only",
                "--out",
                str(out2),
            ]
        )
        == 0
    )
    row1 = [ln for ln in out1.read_text().splitlines() if "| icl-gridworld-a |" in ln]
    row2 = [ln for ln in out2.read_text().splitlines() if "| icl-gridworld-a |" in ln]
    assert row1 == row2 and len(row1) == 1
    assert "0.080 ± 0.010 [0.08]" in row1[0] and "7.500 ± 0.000 s" in row1[0]
    assert "2 (seeds 1,3)" in row1[0]
    assert "--report-only" in out2.read_text()

    out3 = tmp_path / "table3.md"
    assert (
        rt.main(
            [
                "--cells",
                "icl-gridworld-a",
                "--first-seed",
                "3",
                "--seeds",
                "1",
                "--work",
                str(tmp_path / "new"),
                "--records",
                str(records),
                "--out",
                str(out3),
            ]
        )
        == 0
    )
    assert "0.090 ± 0.000 [0.08]" in out3.read_text()


def _fake_mujoco_run(work: Path, cell: str, seed: int, features: list[str]) -> Any:
    """A finished run directory with a real (untrained) constraint file over `features`."""
    import torch

    from iclpipe.constraints.network import ConstraintNet, save_constraint

    _fake_run(work, cell, seed, 0.05)
    out = work / "runs" / cell / f"seed{seed}"
    net = ConstraintNet.for_bounds(
        [-5.0] * len(features),
        [5.0] * len(features),
        feature_names=features,
        generator=torch.Generator().manual_seed(seed),
    )
    save_constraint(net, out / "constraint.safetensors")
    return net


def test_records_keep_the_grid_costs_and_draw_the_figure(tmp_path: Path) -> None:
    import numpy as np

    from iclpipe.envs.grid import MUJOCO_GRID

    rt = _module()
    work, records = tmp_path / "work", tmp_path / "records"
    net1 = _fake_mujoco_run(work, "icl-halfcheetah", 1, ["qpos_rootx"])
    net2 = _fake_mujoco_run(work, "icl-halfcheetah", 2, ["qpos_rootx"])
    # Table 6.1's all-feature run: its cost is not a function of x alone, so no grid costs.
    _fake_mujoco_run(work, "icl61-halfcheetah-all", 1, ["qpos_rootx", "qvel_rootx"])
    args = [
        "--seeds",
        "2",
        "--work",
        str(work),
        "--records",
        str(records),
        "--report-only",
        "--out",
        str(tmp_path / "t.md"),
    ]
    assert rt.main(["--cells", "icl-halfcheetah,icl61-halfcheetah-all", *args]) == 0
    costs = json.loads((records / "icl-halfcheetah" / "seed1.json").read_text())["grid_costs"]
    expected = net1.numpy_fn()(MUJOCO_GRID.points().astype(np.float32))
    assert costs["grid"] == "mujoco" and costs["axes"] == ["x"]
    assert np.allclose(costs["values"], expected, atol=1e-6) and len(costs["values"]) == 101
    assert (
        json.loads((records / "icl61-halfcheetah-all" / "seed1.json").read_text())["grid_costs"]
        is None
    )

    # A record made before records held grid costs gets them from its run directory; one whose
    # run directory holds another run (other metrics) is left as it is.
    path2 = records / "icl-halfcheetah" / "seed2.json"
    legacy = json.loads(path2.read_text())
    del legacy["grid_costs"]
    path2.write_text(json.dumps(legacy))
    stale = json.loads((records / "icl-halfcheetah" / "seed1.json").read_text())
    del stale["grid_costs"]
    stale["metrics"]["cmse"] = 0.5
    (records / "icl-halfcheetah" / "seed1.json").write_text(json.dumps(stale))
    assert rt.main(["--cells", "icl-halfcheetah", *args]) == 0
    filled = json.loads(path2.read_text())
    assert {k: v for k, v in filled.items() if k != "grid_costs"} == legacy
    assert np.allclose(
        filled["grid_costs"]["values"],
        net2.numpy_fn()(MUJOCO_GRID.points().astype(np.float32)),
        atol=1e-6,
    )
    assert "grid_costs" not in json.loads((records / "icl-halfcheetah" / "seed1.json").read_text())

    # The figure from the records alone, on a machine without the run directories.
    figure = tmp_path / "constraints.png"
    assert (
        rt.main(
            [
                "--cells",
                "icl-halfcheetah",
                "--seeds",
                "2",
                "--work",
                str(tmp_path / "new"),
                "--records",
                str(records),
                "--report-only",
                "--out",
                str(tmp_path / "u.md"),
                "--figure",
                str(figure),
            ]
        )
        == 0
    )
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
