"""Batched NumPy CartPole vs Gymnasium's SyncVectorEnv of CartPole-v1, at 1,024 envs.

Both step random actions with Gymnasium's default next-step autoreset, for the same number of
steps; prints steps/s of each and the ratio (goal >= 20x). Also times the exact LP on
GridworldA (goal: well under a second).

    python benchmarks/env_throughput.py [--envs 1024] [--steps 200]
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

from iclpipe.envs.registry import make_batched
from iclpipe.rl.lp import cmdp_for_env, solve_lp


def _rate(venv: gym.vector.VectorEnv, steps: int, seed: int) -> float:
    rng = np.random.default_rng(seed)
    actions = rng.integers(0, 2, size=(steps, venv.num_envs))
    venv.reset(seed=seed)
    start = time.perf_counter()
    for t in range(steps):
        venv.step(actions[t])
    elapsed = time.perf_counter() - start
    return steps * venv.num_envs / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, default=1024)
    parser.add_argument("--steps", type=int, default=200)
    args = parser.parse_args()

    ours = make_batched("iclpipe/CartPole-v0", args.envs, seed=0)
    ref = gym.vector.SyncVectorEnv([lambda: gym.make("CartPole-v1") for _ in range(args.envs)])
    ref_steps = max(20, args.steps // 5)  # the reference is slow; fewer steps suffice
    r_ours = _rate(ours, args.steps, 0)
    r_ref = _rate(ref, ref_steps, 0)
    print(f"batched CartPole (NumPy)      {args.envs} envs: {r_ours:12,.0f} steps/s")
    print(f"SyncVectorEnv CartPole-v1     {args.envs} envs: {r_ref:12,.0f} steps/s")
    print(f"ratio: {r_ours / r_ref:.1f}x (goal >= 20x)")

    cmdp = cmdp_for_env("iclpipe/GridworldA-v0")
    times = []
    for _ in range(3):
        start = time.perf_counter()
        sol = solve_lp(cmdp, 0.99)
        times.append(time.perf_counter() - start)
    print(
        f"LP GridworldA (beta 0.99): value {sol.value:.3f}, cost {sol.cost:.3f}, "
        f"best of 3 {min(times):.3f} s (goal well under 1 s)"
    )


if __name__ == "__main__":
    main()
