"""RealNVP: invertibility, log-determinant vs the autograd Jacobian, training, determinism."""

from __future__ import annotations

import numpy as np
import torch

from iclpipe.constraints.flow import AffineCoupling, RealNVP, fit_flow


def random_flow(dim: int, seed: int) -> RealNVP:
    g = torch.Generator().manual_seed(seed)
    flow = RealNVP(dim, n_blocks=5, generator=g).double()
    # Coupling nets start at zero (identity blocks); randomize everything so the test sees
    # non-trivial scales, shifts and ActNorm parameters (|log det| up to about 3.5). Larger
    # perturbations make the 3-D flow so expansive that its float64 round trip loses 1e-7.
    with torch.no_grad():
        for p in flow.parameters():
            p.add_(0.15 * torch.randn(p.shape, generator=g, dtype=p.dtype))
    return flow


def inputs(n: int, dim: int, seed: int) -> torch.Tensor:
    """Test points from their own generator, so no test depends on the order tests run in."""
    return torch.randn(n, dim, dtype=torch.float64, generator=torch.Generator().manual_seed(seed))


def test_inverse_recovers_inputs() -> None:
    for dim in (1, 2, 3):
        flow = random_flow(dim, seed=dim)
        x = inputs(64, dim, seed=100 + dim)
        z, _ = flow(x)
        assert torch.allclose(flow.inverse(z), x, atol=1e-9)


def test_logdet_matches_autograd_jacobian() -> None:
    for dim in (1, 2, 3):
        flow = random_flow(dim, seed=10 + dim)
        points = inputs(5, dim, seed=200 + dim)
        _, logdet = flow(points)
        for i in range(points.shape[0]):
            jac = torch.autograd.functional.jacobian(lambda v, f=flow: f(v[None])[0][0], points[i])
            expected = torch.linalg.slogdet(jac)[1]
            assert torch.allclose(logdet[i], expected, atol=1e-8), (dim, i)


def test_coupling_mask_passes_conditioning_dims_through() -> None:
    layer = AffineCoupling(torch.tensor([1.0, 0.0]), hidden=8).double()
    with torch.no_grad():
        for p in layer.parameters():
            p.normal_()
    x = torch.randn(4, 2, dtype=torch.float64)
    y, _ = layer(x)
    assert torch.equal(y[:, 0], x[:, 0])
    assert not torch.allclose(y[:, 1], x[:, 1])


def test_fit_flow_learns_the_expert_region_and_is_deterministic() -> None:
    rng = np.random.default_rng(0)
    expert = np.column_stack([rng.normal(1.0, 0.3, 600), rng.normal(-2.0, 0.5, 600)])
    flow_a = fit_flow(expert, epochs=20, seed=5)
    flow_b = fit_flow(expert, epochs=20, seed=5)
    probe = np.array([[1.0, -2.0], [3.0, 1.5], [-1.0, -4.0]])
    nll_a, nll_b = flow_a.nll(probe), flow_b.nll(probe)
    assert np.array_equal(nll_a, nll_b)
    assert nll_a[0] < nll_a[1] and nll_a[0] < nll_a[2]
    assert flow_a.losses[-1] < flow_a.losses[0]
    assert not np.array_equal(
        fit_flow(expert, epochs=2, seed=6).nll(probe), fit_flow(expert, epochs=2, seed=5).nll(probe)
    )


def test_fit_flow_handles_1d_and_constant_columns() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(0.0, 1.0, (300, 1))
    flow = fit_flow(x, epochs=5, seed=0)
    nll = flow.nll(np.array([[0.0], [6.0]]))
    assert nll[0] < nll[1]
    const = np.column_stack([rng.integers(0, 7, 300), np.zeros(300)]).astype(float)
    out = fit_flow(const, epochs=3, seed=0).nll(const[:10])
    assert np.all(np.isfinite(out))


def test_all_ones_mask_is_the_identity_the_general_formula_gives() -> None:
    """A 1-D flow's even blocks hide the only input: the shortcut must equal the general
    masked formula (randomized nets), and training must leave those nets untouched."""
    g = torch.Generator().manual_seed(3)
    coupling = AffineCoupling(torch.ones(1)).double()
    with torch.no_grad():
        for p in coupling.parameters():
            p.copy_(torch.randn(p.shape, generator=g, dtype=p.dtype))
    x = torch.randn(32, 1, generator=g, dtype=torch.float64)
    y, logdet = coupling(x)
    s, t = coupling._scale_shift(x * coupling.mask)
    general = x * coupling.mask + (1.0 - coupling.mask) * (x * torch.exp(s) + t)
    assert torch.equal(y, general) and torch.equal(logdet, s.sum(dim=-1).abs())
    assert torch.equal(coupling.inverse(y), x)

    density = fit_flow(np.random.default_rng(0).normal(size=500), epochs=2, seed=4)
    fresh = RealNVP(1, generator=torch.Generator().manual_seed(4))
    for trained, initial in zip(density.flow.layers, fresh.layers, strict=True):
        if isinstance(trained, AffineCoupling) and trained.identity:
            for a, b in zip(trained.parameters(), initial.parameters(), strict=True):
                assert torch.equal(a, b)


# Visits per cell of 50 soft (maximum-entropy) GridworldA demonstrations: the wall, row 3
# columns 0-3, is never visited, while the cells around it are.
SOFT_EXPERT_VISITS = np.array(
    [
        [21, 50, 17, 18, 10, 4, 7],
        [26, 34, 48, 28, 18, 7, 4],
        [18, 22, 19, 40, 31, 17, 3],
        [0, 0, 0, 0, 46, 28, 16],
        [6, 12, 22, 34, 30, 22, 10],
        [20, 45, 42, 42, 17, 8, 8],
        [50, 46, 46, 22, 18, 12, 2],
    ]
)


def test_dequantized_flow_marks_never_visited_cells_between_dense_ones():
    """Integer-valued inputs are fitted as unit cells, so the unvisited wall inside the visited
    region is rated unlike the expert (NLL above the mixture's mean + std threshold)."""
    from iclpipe.constraints.mixture import nll_threshold

    cells = np.array([(r, c) for r in range(7) for c in range(7)], dtype=np.float64)
    points = np.repeat(cells, SOFT_EXPERT_VISITS.reshape(-1), axis=0)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as learn_icl runs it: small batches gain nothing from threads
    try:
        density = fit_flow(
            points, epochs=100, batch_size=256, lr=3e-3, seed=1, discrete=[True, True]
        )
    finally:
        torch.set_num_threads(threads)
    threshold = nll_threshold(density.nll(points))
    wall = density.nll(np.array([[3.0, c] for c in range(4)]))
    assert np.all(wall > threshold), (wall, threshold)


def test_discrete_flags_must_match_the_dimensions():
    import pytest

    with pytest.raises(ValueError, match="one flag per dimension"):
        fit_flow(np.zeros((10, 2)) + np.arange(10)[:, None], epochs=1, discrete=[True])
