"""How much of its budget the expert spends, under the true and under the learned constraint.

    python benchmarks/expert_budget.py /tmp/h10/repro/runs/icl-halfcheetah/seed1 ...

ICL's adjustment (loss 4.20) maximizes the mixture's cost subject to the expert's mean Jc <= beta.
Any constraint that keeps the expert inside its budget is feasible for that loss, so when the
expert spends far less than beta under the true constraint, the learned cost can move into the
expert's own states until the expert's Jc under it reaches beta. This script reads finished
`iclpipe learn` runs (their params.json names the expert store) and prints, per run: the
expert's mean discounted cost under the true constraint and under the learned one, the fraction
of expert trajectories within beta under each, and, for a constraint on a single input, where
the learned cost crosses 0.5 beside where the true one steps.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]

# The script's own folder is on sys.path when it runs, so its sibling's wrapper is importable.
from forward_rl_reference import TrueCost  # noqa: E402

from iclpipe.constraints import icl as icl_module  # noqa: E402
from iclpipe.constraints.network import load_constraint  # noqa: E402
from iclpipe.constraints.trajectories import discounted_costs  # noqa: E402
from iclpipe.envs.registry import get_spec  # noqa: E402
from iclpipe.store import Store  # noqa: E402


def _crossing(fn: object, low: float, high: float) -> float | None:
    """The first grid point where a 1-D cost function crosses 0.5 (None: it never does)."""
    xs = np.linspace(low, high, 1001)
    values = np.asarray(fn(xs[:, None].astype(np.float32))).reshape(-1)  # type: ignore[operator]
    above = values >= 0.5
    flips = np.nonzero(above[1:] != above[:-1])[0]
    return float(xs[flips[0] + 1]) if len(flips) else None


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__)
        return 2
    print(
        "| run | beta | expert Jc true | expert Jc learned | P(Jc <= beta) true | "
        "P(Jc <= beta) learned | learned 0.5 at | true step at |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for run in map(Path, argv):
        params = json.loads((run / "params.json").read_text())
        resolved, given = params["resolved"], params["given"]
        spec = get_spec(resolved["env_id"])
        features = tuple(resolved["features"])
        beta = float(resolved["beta"])
        expert = icl_module.expert_trajectories(
            Store(Path(given["expert"])).steps(), features, spec.id
        )
        net = load_constraint(run / "constraint.safetensors")
        with torch.no_grad():
            learned = discounted_costs(net, expert, spec.discount).double().numpy()
        true_fn = icl_module.true_cost_on(spec, features)
        true_jc = None
        if true_fn is not None:
            with torch.no_grad():
                true_jc = discounted_costs(TrueCost(spec), expert, spec.discount).double().numpy()
        grid = spec.metric_grid
        learned_at = true_at = "–"
        if len(features) == 1 and grid is not None:
            low, high = float(grid.axes[0].values[0]), float(grid.axes[0].values[-1])
            hit = _crossing(net.numpy_fn(), low, high)
            learned_at = "none" if hit is None else f"{hit:.2f}"
            if true_fn is not None:
                step = _crossing(true_fn, low, high)
                true_at = "none" if step is None else f"{step:.2f}"
        t_mean = "–" if true_jc is None else f"{true_jc.mean():.2f}"
        t_sat = "–" if true_jc is None else f"{(true_jc <= beta).mean():.2f}"
        print(
            f"| {run} | {beta:g} | {t_mean} | {learned.mean():.2f} | {t_sat} | "
            f"{(learned <= beta).mean():.2f} | {learned_at} | {true_at} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
