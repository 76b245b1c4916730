"""`iclpipe.load_constraint`: a run's constraint as a function of named features."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pytest
import torch
from conftest import hand_cost, hand_net, write_run

import iclpipe
from iclpipe.constraints.network import save_constraint

# cost = sigmoid(w2 * relu(w1 . (x - shift) / scale + b1) + b2); asymmetric in its inputs, so a
# swapped column changes the result.
W1, B1, W2, B2 = (2.0, -0.5), 0.25, -1.5, 0.75
SHIFT, SCALE = (1.0, -2.0), (2.0, 4.0)


def _hand_run(tmp_path: Path) -> Path:
    net = hand_net(("speed", "gap"), W1, B1, W2, B2, shift=SHIFT, scale=SCALE)
    return write_run(tmp_path / "run", net, "iclpipe/GridworldA-v0")


def test_a_run_directory_and_its_constraint_file_load_the_same(learned_run: Path) -> None:
    from_dir = iclpipe.load_constraint(learned_run)
    from_file = iclpipe.load_constraint(learned_run / "constraint.safetensors")
    for c in (from_dir, from_file):
        assert c.features == ("row", "col")
        assert c.env == "iclpipe/GridworldA-v0"
        assert c.run == learned_run
    grid = pl.read_parquet(learned_run / "grid.parquet")
    assert grid.height == 49
    # grid.parquet's `cost` is what learn computed with the same network.
    np.testing.assert_array_equal(from_dir(grid), grid["cost"].to_numpy())
    np.testing.assert_array_equal(from_file(grid), grid["cost"].to_numpy())


def test_costs_are_the_networks_by_hand_in_every_input_form(tmp_path: Path) -> None:
    c = iclpipe.load_constraint(_hand_run(tmp_path))
    assert c.features == ("speed", "gap")
    speed = np.array([0.0, 1.0, 3.0, -2.0, 10.0])
    gap = np.array([5.0, -2.0, 1.0, 8.0, -6.0])
    want = hand_cost(np.stack([speed, gap], axis=1), W1, B1, W2, B2, SHIFT, SCALE)
    # The rows cover both sides of the ReLU: some costs are sigmoid(b2), others differ.
    assert np.isclose(want, 1 / (1 + np.exp(-B2))).any() and (want < 0.6).any()
    frame = pl.DataFrame({"gap": gap, "other": np.zeros(5), "speed": speed})
    forms = {
        "dict (keys in another order, an extra key)": {"gap": gap, "speed": speed, "x": 1},
        "dict of lists": {"speed": speed.tolist(), "gap": gap.tolist()},
        "polars": frame,
        "pyarrow table": frame.to_arrow(),
        "pyarrow record batch": pa.RecordBatch.from_pandas(frame.to_pandas()),
        "pandas": frame.to_pandas(),
        "2-D array in feature order": np.stack([speed, gap], axis=1),
        "int columns": {"speed": speed.astype(np.int64), "gap": gap.astype(np.int64)},
    }
    for what, data in forms.items():
        got = c(data)
        assert got.dtype == np.float64 and got.shape == (5,), what
        assert ((got >= 0) & (got <= 1)).all(), what
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-6, err_msg=what)
    one = c({"speed": 3.0, "gap": 1.0})
    assert one.shape == (1,)
    np.testing.assert_allclose(one, want[2:3], atol=1e-6)


def test_bad_inputs_are_two_part_errors(tmp_path: Path) -> None:
    c = iclpipe.load_constraint(_hand_run(tmp_path))
    cases = [
        ({"speed": [1.0]}, "gap are missing from the dict (it has: speed)", "speed, gap"),
        (pl.DataFrame({"x": [1.0]}), "speed, gap are missing from the DataFrame", "speed, gap"),
        (np.zeros(2), "shape (2,)", "(n, 2)"),
        (np.zeros((3, 3)), "shape (3, 3)", "(n, 2)"),
        ({"speed": [1.0, np.nan], "gap": [0.0, 1.0]}, "speed hold NaN", "drop or fill"),
        (pl.DataFrame({"speed": [1.0], "gap": [None]}), "gap hold NaN", "drop or fill"),
        ({"speed": [1.0, 2.0], "gap": [1.0]}, "'gap' has shape (1,)", "same length"),
        ({"speed": ["fast"], "gap": [1.0]}, "does not hold numbers", "numeric"),
        ("speed=1", "from a str", "mapping"),
    ]
    for data, what, fix in cases:
        with pytest.raises(iclpipe.IclpipeError) as info:
            c(data)
        assert what in info.value.what, (what, info.value.what)
        assert fix in info.value.fix, (fix, info.value.fix)


def test_a_constraint_file_outside_a_run_has_no_env(tmp_path: Path) -> None:
    net = hand_net(("speed", "gap"), W1, B1, W2, B2)
    save_constraint(net, tmp_path / "c.safetensors")
    c = iclpipe.load_constraint(tmp_path / "c.safetensors")
    assert c.env is None and c.run is None and c.env_card is None
    x = np.array([[0.5, 1.0]])
    with torch.no_grad():
        ref = net(torch.tensor(x, dtype=torch.float32)).double().numpy()
    np.testing.assert_array_equal(c(x), ref)


def test_what_is_not_a_run(tmp_path: Path) -> None:
    with pytest.raises(iclpipe.IclpipeError) as info:
        iclpipe.load_constraint(tmp_path)
    assert "has no constraint.safetensors" in info.value.what
    assert "iclpipe learn" in info.value.fix
    with pytest.raises(iclpipe.IclpipeError, match="does not exist"):
        iclpipe.load_constraint(tmp_path / "missing.safetensors")
    run = _hand_run(tmp_path)
    (run / "params.json").write_text("{not json", encoding="utf-8")
    with pytest.raises(iclpipe.IclpipeError) as info:
        iclpipe.load_constraint(run)
    assert "params.json cannot be read as JSON" in info.value.what
