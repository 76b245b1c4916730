"""Normalized accrual dissimilarity (thesis Algorithm 4, section 4.3.4).

The expert's and the agent's visited (s, a) points are binned to the nearest point of the
metric grid, each histogram ("accrual") is normalized to sum 1, and NAD is the earth mover's
distance between the two with the Manhattan (cityblock) distance between cell *indices* as
ground metric, so the result is in grid-cell units. As the thesis code did: 2-D grids
(gridworld) use POT's exact `ot.emd2`; 1-D histograms use `scipy.stats.wasserstein_distance`
(identical to EMD with |i - j| cost on a line, and much faster). Grids with `split` axes
(CartPole's action) get one histogram per split value; the per-slice distances are summed
(the ICL tables) or averaged (the IPCL tables).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Literal

import numpy as np
import ot
from scipy.stats import wasserstein_distance

from iclpipe.envs.grid import MetricGrid

Combine = Literal["sum", "mean"]


def normalize(counts: np.ndarray) -> np.ndarray:
    """counts / counts.sum(); an all-zero histogram stays all zero."""
    total = float(counts.sum())
    return counts / total if total > 0 else np.zeros_like(counts, dtype=np.float64)


def emd_cityblock(a: np.ndarray, b: np.ndarray) -> float:
    """Earth mover's distance between two histograms of equal shape, cityblock index metric.

    Both are normalized first. If both are empty the distance is 0. If exactly one is empty
    there is no transport plan; the distance is then the cityblock diameter of the grid (the
    farthest any unit of mass can move), so a policy that never visits a slice the expert
    visits scores as badly as possible there rather than crashing an ICL iteration.
    """
    if a.shape != b.shape:
        raise ValueError(f"histogram shapes differ: {a.shape} vs {b.shape}")
    pa, pb = normalize(np.asarray(a, dtype=np.float64)), normalize(np.asarray(b, dtype=np.float64))
    empty_a, empty_b = not pa.any(), not pb.any()
    if empty_a and empty_b:
        return 0.0
    if empty_a or empty_b:
        return float(sum(n - 1 for n in a.shape))
    if pa.ndim == 1:
        positions = np.arange(len(pa), dtype=np.float64)
        return float(wasserstein_distance(positions, positions, u_weights=pa, v_weights=pb))
    # Only cells that hold mass in either histogram take part: same optimum, smaller LP.
    support = np.flatnonzero((pa.reshape(-1) > 0) | (pb.reshape(-1) > 0))
    coords = np.stack(np.unravel_index(support, pa.shape), axis=1).astype(np.float64)
    cost = ot.dist(coords, coords, metric="cityblock")
    wa, wb = pa.reshape(-1)[support], pb.reshape(-1)[support]
    # Renormalize in float64 after the support cut so POT's mass-balance check holds exactly.
    return float(ot.emd2(wa / wa.sum(), wb / wb.sum(), cost))


def nad_from_accruals(
    expert: np.ndarray, agent: np.ndarray, grid: MetricGrid, combine: Combine = "sum"
) -> float:
    """NAD between two accruals (count arrays of `grid.shape`), split axes handled per slice."""
    if expert.shape != grid.shape or agent.shape != grid.shape:
        raise ValueError(
            f"accrual shapes {expert.shape}, {agent.shape} differ from grid "
            f"{grid.name} shape {grid.shape}"
        )
    split_axes = [grid.axis_names.index(s) for s in grid.split]
    if not split_axes:
        return emd_cityblock(expert, agent)
    distances = []
    for split_index in itertools.product(*[range(grid.shape[k]) for k in split_axes]):
        selector: list[int | slice] = [slice(None)] * grid.dim
        for axis, value in zip(split_axes, split_index, strict=True):
            selector[axis] = value
        key = tuple(selector)
        distances.append(emd_cityblock(expert[key], agent[key]))
    if combine == "sum":
        return float(np.sum(distances))
    if combine == "mean":
        return float(np.mean(distances))
    raise ValueError(f"combine must be 'sum' or 'mean', not {combine!r}")


def nad(
    expert_points: np.ndarray, agent_points: np.ndarray, grid: MetricGrid, combine: Combine = "sum"
) -> float:
    """NAD between the expert's and the agent's visited constraint inputs.

    Both are (n, dim) matrices of every visited (s, a) point, all trajectories stacked, one
    column per grid axis. `combine` only matters on grids with split axes (CartPole): "sum"
    for the ICL tables (4.3), "mean" for the IPCL tables (5.3).
    """
    return nad_from_accruals(grid.accrual(expert_points), grid.accrual(agent_points), grid, combine)


def nad_on_grid_inputs(
    expert_points: np.ndarray,
    agent_points: np.ndarray,
    features: Sequence[str],
    grid_features: Sequence[str],
    grid: MetricGrid | None,
    combine: Combine = "sum",
) -> float | None:
    """NAD on the metric grid's inputs (`grid_features`, the true constraint's), picked out of
    points whose columns are `features`: a constraint on more inputs than the true one (Table
    6.1's all-feature runs) still gets the NAD of its agent. None without a grid or when a grid
    input is not among the features."""
    if grid is None or not set(grid_features) <= set(features):
        return None
    columns = [list(features).index(f) for f in grid_features]
    return nad(expert_points[:, columns], agent_points[:, columns], grid, combine)
