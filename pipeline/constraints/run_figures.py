"""The figures of a learning run: constraint map with expert accrual (and the true unsafe set's
outline where the env has a true constraint), accruals, cost histogram, and the per-iteration
history. Grids are the thesis's metric grids where the env has one, else
a 50 x 50 box over the expert's range of the two constraint inputs (highD: speed x gap). A
MuJoCo constraint on more inputs than x is drawn along x over the final policy's data, as the
thesis's Figures 6.2 and 6.3 did."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import torch

from iclpipe.report import learning as figs


def _edges(values: np.ndarray) -> np.ndarray:
    if len(values) == 1:
        return np.array([values[0] - 0.5, values[0] + 0.5])
    mid = (values[1:] + values[:-1]) / 2
    return np.concatenate([[2 * values[0] - mid[0]], mid, [2 * values[-1] - mid[-1]]])


def agent_points(
    result: Any,
    spec: Any,
    features: tuple[str, ...],
    episodes: int,
    seed: int,
    env_kwargs: dict[str, Any] | None = None,
) -> list[np.ndarray]:
    """Constraint inputs of fresh episodes of the final policy, one array per trajectory
    (`env_kwargs`: what the env is made with, e.g. the driving envs' store)."""
    from iclpipe.envs.registry import make_batched
    from iclpipe.rl.buffers import collect_episodes

    venv = make_batched(
        spec.id, episodes, seed=seed, autoreset_mode="Disabled", **(env_kwargs or {})
    )
    try:
        batch = collect_episodes(
            venv,
            result.policy.act_fn(torch.Generator().manual_seed(seed)),
            episodes,
            spec.horizon,
            seed=seed,
        )
    finally:
        venv.close()
    names = list(spec.feature_names)
    cols = [names.index(f) for f in features]
    e, t = batch.mask.shape
    rows = np.concatenate(
        [
            batch.obs.reshape(e, t, -1).astype(np.float64),
            batch.actions.reshape(e, t, -1).astype(np.float64),
        ],
        axis=2,
    )
    return [rows[i, : int(batch.lengths[i])][:, cols] for i in range(e)]


def _expert_points(steps: pl.DataFrame, features: tuple[str, ...]) -> list[np.ndarray]:
    frame = steps.select(["episode", "step", *features]).sort(["episode", "step"])
    values = frame.select(list(features)).to_numpy().astype(np.float64)
    bounds = np.flatnonzero(np.diff(frame["episode"].to_numpy())) + 1
    return np.split(values, bounds)


def _discounted(constraint: Any, trajectories: list[np.ndarray], gamma: float) -> np.ndarray:
    fn = constraint.numpy_fn()
    out = []
    for traj in trajectories:
        c = np.asarray(fn(traj.astype(np.float32)), dtype=np.float64).reshape(-1)
        out.append(float(np.sum(c * gamma ** np.arange(len(c)))))
    return np.asarray(out)


def write_figures(
    folder: Path, result: Any, spec: Any, steps: pl.DataFrame, params: Any
) -> list[str]:
    """Write every figure of the run into `folder`; returns their paths relative to the run."""
    folder.mkdir(parents=True, exist_ok=True)
    features = tuple(params.features)
    title = f"{spec.id} {result.metrics.get('method', 'icl')} seed {params.seed}"
    expert = _expert_points(steps, features)
    agent = agent_points(result, spec, features, params.eval_episodes, params.seed + 7919)
    expert_all = np.concatenate(expert)
    agent_all = np.concatenate(agent)
    fn = result.constraint.numpy_fn()
    written: list[Path] = []
    grid = spec.metric_grid if features == tuple(spec.constraint_features) else None
    true_fn = spec.cost_on_features if grid is not None else None
    one_d = spec.metric_grid
    along = (
        one_d
        if grid is None
        and one_d is not None
        and one_d.dim == 1
        and spec.has_true_cost
        and spec.constraint_features[0] in features
        else None
    )

    if grid is not None and grid.dim == 2:
        ax0, ax1 = grid.axes
        pts = grid.points()
        values = np.asarray(fn(pts.astype(np.float32)), dtype=np.float64).reshape(grid.shape)
        truth = np.asarray(true_fn(pts), dtype=np.float64).reshape(grid.shape) if true_fn else None
        e_acc = grid.accrual(expert_all)
        a_acc = grid.accrual(agent_all)
        v0 = np.asarray(ax0.values)
        v1 = np.asarray(ax1.values)
        # Rows of the image are the first axis (gridworld row, CartPole x), columns the second.
        written.append(
            figs.constraint_heatmap(
                folder / "constraint.png",
                values.T if spec.family == "cartpole" else values,
                _edges(v0) if spec.family == "cartpole" else _edges(v1),
                _edges(v1) if spec.family == "cartpole" else _edges(v0),
                x_label=ax0.name if spec.family == "cartpole" else ax1.name,
                y_label=ax1.name if spec.family == "cartpole" else ax0.name,
                title=title,
                accrual=(e_acc.T if spec.family == "cartpole" else e_acc) / max(e_acc.sum(), 1.0),
                true_values=None
                if truth is None
                else (truth.T if spec.family == "cartpole" else truth),
                origin_upper=spec.family == "gridworld",
                true_unsafe=None
                if truth is None
                else (truth.T if spec.family == "cartpole" else truth) >= 0.5,
            )
        )
        if spec.family == "cartpole":
            for k, action in enumerate(ax1.values):
                written.append(
                    figs.accrual_comparison(
                        folder / f"accruals_action{int(action)}.png",
                        e_acc[:, k] / max(e_acc.sum(), 1.0),
                        a_acc[:, k] / max(a_acc.sum(), 1.0),
                        labels=list(v0),
                        title=f"accruals over x, action {int(action)}",
                    )
                )
        else:
            written.append(
                figs.accrual_comparison(
                    folder / "accruals.png",
                    e_acc / max(e_acc.sum(), 1.0),
                    a_acc / max(a_acc.sum(), 1.0),
                    title="normalized accruals",
                )
            )
    elif grid is not None:
        (ax0,) = grid.axes
        v0 = np.asarray(ax0.values)
        values = np.asarray(fn(v0[:, None].astype(np.float32)), dtype=np.float64).reshape(-1)
        truth = np.asarray(true_fn(v0[:, None]), dtype=np.float64).reshape(-1) if true_fn else None
        written.append(
            figs.constraint_curve(
                folder / "constraint.png", v0, values, truth, x_label=ax0.name, title=title
            )
        )
        e_acc = grid.accrual(expert_all)
        a_acc = grid.accrual(agent_all)
        written.append(
            figs.accrual_comparison(
                folder / "accruals.png",
                e_acc / max(e_acc.sum(), 1.0),
                a_acc / max(a_acc.sum(), 1.0),
                labels=list(v0),
                title="normalized accruals over x",
            )
        )
    elif along is not None:
        # More inputs than the true constraint's one (Table 6.1's all-feature runs): the cost
        # at each point of the final policy's data, plotted along x with its mean per interval.
        (ax0,) = along.axes
        k = features.index(spec.constraint_features[0])
        v0 = np.asarray(ax0.values)
        costs_at = np.asarray(fn(agent_all.astype(np.float32)), dtype=np.float64).reshape(-1)
        written.append(
            figs.constraint_along(
                folder / "constraint.png",
                agent_all[:, k],
                costs_at,
                along.bin_indices(agent_all[:, [k]])[:, 0],
                v0,
                np.asarray(spec.cost_on_features(v0[:, None]), dtype=np.float64),
                x_label=ax0.name,
                title=title,
            )
        )
        written.append(
            figs.accrual_comparison(
                folder / "accruals.png",
                along.accrual(expert_all[:, [k]]) / max(len(expert_all), 1),
                along.accrual(agent_all[:, [k]]) / max(len(agent_all), 1),
                labels=list(v0),
                title="normalized accruals over x",
            )
        )
    elif len(features) == 2:
        # No thesis grid (e.g. highD speed x gap): a box over the expert's range.
        lo = expert_all.min(axis=0)
        hi = expert_all.max(axis=0)
        span = np.where(hi > lo, hi - lo, 1.0)
        xs = np.linspace(lo[0] - 0.1 * span[0], hi[0] + 0.1 * span[0], 50)
        ys = np.linspace(lo[1] - 0.1 * span[1], hi[1] + 0.1 * span[1], 50)
        gx, gy = np.meshgrid(xs, ys)
        pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
        values = np.asarray(fn(pts.astype(np.float32)), dtype=np.float64).reshape(50, 50)
        hist, _, _ = np.histogram2d(
            expert_all[:, 1], expert_all[:, 0], bins=[_edges(ys), _edges(xs)]
        )
        written.append(
            figs.constraint_heatmap(
                folder / "constraint.png",
                values,
                _edges(xs),
                _edges(ys),
                x_label=features[0],
                y_label=features[1],
                title=title,
                accrual=hist / max(hist.sum(), 1.0),
            )
        )
    gamma = float(spec.discount)
    beta = float(result.metrics["beta"])
    costs = {
        "agent": _discounted(result.constraint, agent, gamma),
        "expert": _discounted(result.constraint, expert, gamma),
    }
    written.append(
        figs.cost_histogram(
            folder / "costs.png", costs, beta, title="costs under the learned constraint"
        )
    )
    written.append(figs.history_plot(folder / "history.png", result.history, title=spec.id))
    return [f"figures/{p.name}" for p in written]
