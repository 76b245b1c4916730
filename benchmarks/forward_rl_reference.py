"""What ICL's and IPCL's forward step reaches when it is handed the TRUE constraint.

    nice -n 5 python benchmarks/forward_rl_reference.py --env iclpipe/CartPoleMR-v0 \
        --method icl --expert /tmp/h10/repro/experts/CartPoleMR-v0 --seeds 3

A learned constraint can only be as good, in NAD and satisfaction, as the constrained RL that
turns it into a policy. This script runs that RL step exactly as one ICL / IPCL iteration does
(`forward_rl.ppo_policy` with the env's resolved IclParams, IPCL adding its PCRL hook; on the
gridworlds the resolved tabular forward step, `forward_rl.dp_policy` or `lp_policy`), but with
the env's true cost in place of the learned one. It then scores the policy against the expert
store with the same NAD as the tables, and gives its satisfaction P(Jc <= beta) under the true
cost. Two reference rows come with it:

- the expert store's own true satisfaction;
- the NAD between two random halves of the store (10 splits), i.e. the sampling floor of NAD
  at half the store's size.

If an agent trained on the truth lands far from the expert, the gap between a learned
constraint's NAD and the thesis's number is the forward RL's, not the constraint's.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]

from iclpipe.constraints import icl as icl_module  # noqa: E402
from iclpipe.constraints.forward_rl import dp_policy, lp_policy, ppo_policy  # noqa: E402
from iclpipe.constraints.ipcl import IpclSettings  # noqa: E402
from iclpipe.constraints.trajectories import (  # noqa: E402
    PaddedTrajectories,
    batch_inputs,
    discounted_costs,
)
from iclpipe.envs.registry import EnvSpec, get_spec, make_batched  # noqa: E402
from iclpipe.metrics.nad import nad  # noqa: E402
from iclpipe.metrics.satisfaction import satisfaction_probability  # noqa: E402
from iclpipe.rl.buffers import collect_episodes  # noqa: E402
from iclpipe.store import Store  # noqa: E402


class TrueCost(torch.nn.Module):
    """The env's true cost on the constraint inputs, as a parameter-free module, so that it
    can stand where the forward step expects the learned constraint net (PCRL's hook)."""

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()
        assert spec.cost_on_features is not None
        self.fn = spec.cost_on_features

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        values = self.fn(x.detach().double().numpy())
        return torch.as_tensor(np.asarray(values, dtype=np.float32).reshape(-1))


def _halves_nad(
    expert: PaddedTrajectories, spec: EnvSpec, combine: str, splits: int
) -> list[float]:
    grid = spec.metric_grid
    rng = np.random.default_rng(0)
    out = []
    for _ in range(splits):
        order = rng.permutation(len(expert))
        half = len(expert) // 2
        a = expert.select(order[:half]).points()
        b = expert.select(order[half : 2 * half]).points()
        out.append(nad(a, b, grid, combine))  # type: ignore[arg-type]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--env", required=True)
    ap.add_argument("--method", choices=("icl", "ipcl"), default="icl")
    ap.add_argument("--expert", type=Path, required=True, help="the expert store of the tables")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--episodes", type=int, default=50, help="evaluation episodes per policy")
    ap.add_argument(
        "--nad-combine",
        choices=("sum", "mean"),
        default=None,
        help="CartPole's per-action combine (default: sum for ICL, mean for IPCL, as the tables)",
    )
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=JSON",
        help="override an IclParams field before it is resolved, e.g. "
        "--set rl_epochs=600 or --set 'rl_overrides=[[\"gae_lambda\", 0.97]]'",
    )
    ap.add_argument(
        "--record",
        type=Path,
        default=None,
        help="also write the rows as JSON here (a committed record the results pages cite)",
    )
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    spec = get_spec(args.env)
    if spec.cost_on_features is None or spec.metric_grid is None:
        ap.error(f"{spec.id} has no true cost on a metric grid")
    combine = args.nad_combine or ("mean" if args.method == "ipcl" else "sum")
    features = spec.constraint_features
    columns = icl_module.column_index(spec, features)
    expert = icl_module.expert_trajectories(Store(args.expert).steps(), features, spec.id)
    true_net = TrueCost(spec)
    beta = spec.ipcl_beta if args.method == "ipcl" else spec.beta
    with torch.no_grad():
        jc_expert = discounted_costs(true_net, expert, spec.discount).double().numpy()
    halves = _halves_nad(expert, spec, combine, 10)
    print(f"{spec.id} {args.method}: beta {beta}, NAD combine {combine}")
    print(f"| policy | NAD vs expert store | true mean Jc | true P(Jc <= {beta:g}) | CPU s |")
    print("|---|---|---|---|---|")
    print(
        f"| expert store ({len(expert)} episodes) | 0 | {jc_expert.mean():.2f} | "
        f"{satisfaction_probability(jc_expert, beta):.2f} | – |"
    )
    print(
        f"| half vs half of the store (10 splits) | {statistics.mean(halves):.2f} "
        f"({min(halves):.2f}-{max(halves):.2f}) | – | – | – |"
    )
    ipcl = None
    overrides = {k: json.loads(v) for k, v in (item.split("=", 1) for item in args.set)}
    for key in ("rl_overrides", "env_kwargs"):  # JSON lists of pairs -> the tuples IclParams holds
        if key in overrides:
            overrides[key] = tuple(tuple(pair) for pair in overrides[key])
    params = icl_module.IclParams(spec.id, beta=beta, **overrides).resolved()
    if overrides:
        print(f"IclParams overrides: {overrides}")
    if args.method == "ipcl":
        delta = spec.delta
        ipcl = IpclSettings(delta=delta)
        params = replace(params, delta=delta)
    results = []
    for seed in range(1, args.seeds + 1):
        cpu0 = time.process_time()
        if params.rl_algorithm in ("dp", "lp"):
            # Exact and deterministic: the seeds vary only the evaluation episodes.
            step = dp_policy if params.rl_algorithm == "dp" else lp_policy
            policy, _, _ = step(spec, true_net, columns, beta)  # type: ignore[arg-type]
        else:
            policy, _, _ = ppo_policy(
                replace(params, seed=seed),
                spec,
                seed * 1000,
                beta,
                spec.discount,
                true_net,  # type: ignore[arg-type]
                columns,
                spec.true_cost,
                ipcl,
            )
        venv = make_batched(spec.id, args.episodes, seed=10_000 + seed, autoreset_mode="Disabled")
        try:
            batch = collect_episodes(
                venv,
                policy.act_fn(torch.Generator().manual_seed(seed)),
                args.episodes,
                spec.horizon,
                seed=10_000 + seed,
            )
        finally:
            venv.close()
        agent = batch_inputs(batch, columns)
        jc = batch.discounted_sum(batch.per_step_cost(spec.true_cost), spec.discount)
        score = nad(expert.points(), agent.points(), spec.metric_grid, combine)  # type: ignore[arg-type]
        sat = satisfaction_probability(jc, beta)
        results.append((score, float(jc.mean()), sat, time.process_time() - cpu0))
        print(
            f"| forward RL on the true cost, seed {seed} | {score:.2f} | {jc.mean():.2f} | "
            f"{sat:.2f} | {time.process_time() - cpu0:.0f} |",
            flush=True,
        )
    if args.record is not None:
        args.record.parent.mkdir(parents=True, exist_ok=True)
        from iclpipe.provenance import code_version

        record = {
            "env": spec.id,
            "method": args.method,
            "overrides": args.set,
            "code_version": code_version(),
            "forward_step": params.rl_algorithm,
            "expert": {"path": str(args.expert), "episodes": len(expert)},
            "expert_true_mean_jc": float(jc_expert.mean()),
            "expert_true_satisfaction": satisfaction_probability(jc_expert, beta),
            "halves_nad": halves,
            "true_constraint_agent": [
                {
                    "seed": i + 1,
                    "nad": r[0],
                    "true_mean_jc": r[1],
                    "true_satisfaction": r[2],
                    "cpu_seconds": round(r[3], 1),
                }
                for i, r in enumerate(results)
            ],
            "episodes": args.episodes,
        }
        args.record.write_text(json.dumps(record, indent=2) + "\n")
    if results:
        print(
            f"| mean over {len(results)} seeds | {statistics.mean(r[0] for r in results):.2f} | "
            f"{statistics.mean(r[1] for r in results):.2f} | "
            f"{statistics.mean(r[2] for r in results):.2f} | – |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
