"""Constraint network: architecture, seeded init, input normalization, safetensors round trip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from iclpipe.constraints.network import (
    ConstraintNet,
    load_constraint,
    read_metadata,
    save_constraint,
)
from iclpipe.errors import IclpipeError


def test_architecture_and_output_range() -> None:
    net = ConstraintNet(2, generator=torch.Generator().manual_seed(0))
    linears = [m for m in net.mlp if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(2, 64), (64, 64), (64, 1)]
    out = net(torch.randn(10, 2) * 100)
    assert out.shape == (10,)
    assert torch.all((out >= 0) & (out <= 1))
    assert net(torch.zeros(3, 4, 2)).shape == (3, 4)


def test_seeded_init_is_deterministic() -> None:
    a = ConstraintNet(2, generator=torch.Generator().manual_seed(7))
    b = ConstraintNet(2, generator=torch.Generator().manual_seed(7))
    c = ConstraintNet(2, generator=torch.Generator().manual_seed(8))
    x = torch.randn(5, 2)
    assert torch.equal(a(x), b(x))
    assert not torch.equal(a(x), c(x))


def test_for_bounds_normalizes_to_unit_box() -> None:
    net = ConstraintNet.for_bounds([0.0, -2.4, 1.0], [6.0, 2.4, 1.0])
    z = (torch.tensor([[0.0, 2.4, 1.0], [6.0, -2.4, 1.0]]) - net.input_shift) / net.input_scale
    assert torch.allclose(z, torch.tensor([[-1.0, 1.0, 0.0], [1.0, -1.0, 0.0]]))
    with pytest.raises(ValueError):
        ConstraintNet(2, scale=[1.0, 0.0])


def test_safetensors_round_trip(tmp_path: Path) -> None:
    net = ConstraintNet.for_bounds(
        [0, 0], [6, 6], feature_names=["row", "col"], generator=torch.Generator().manual_seed(3)
    )
    path = tmp_path / "constraint.safetensors"
    save_constraint(net, path, extra_metadata={"env": "iclpipe/GridworldA-v0"})
    assert path.read_bytes()[:8] != b"\x80\x04\x95"  # not a pickle
    loaded = load_constraint(path)
    x = torch.rand(20, 2) * 6
    assert torch.equal(net(x), loaded(x))
    assert torch.equal(loaded.input_shift, net.input_shift)
    assert loaded.feature_names == ("row", "col")
    assert read_metadata(path)["env"] == "iclpipe/GridworldA-v0"
    fn = loaded.numpy_fn()
    np.testing.assert_allclose(fn(x.numpy()), net(x).detach().numpy(), rtol=1e-6)
    with pytest.raises(ValueError):
        save_constraint(net, tmp_path / "x.safetensors", extra_metadata={"format": "x"})


def test_load_errors(tmp_path: Path) -> None:
    with pytest.raises(IclpipeError, match="does not exist"):
        load_constraint(tmp_path / "missing.safetensors")
    from safetensors.torch import save_file

    other = tmp_path / "other.safetensors"
    save_file({"w": torch.zeros(2)}, str(other), metadata={"format": "something"})
    with pytest.raises(IclpipeError, match="not an iclpipe constraint"):
        load_constraint(other)
