"""Trajectory stores from the driving envs, for feature selection on driving data (thesis 6.8.6).

KS2ST compares expert rows (label 0) with nominal rows (label 1) feature by feature, so both
must carry the same features measured the same way. On the driving envs both come from the env
built from one highD/exiD store:

- policy `replay`: the recorded drivers (the expert) driven through the env by their own
  recorded actions, so every env feature (predicates included) is observed exactly as for an
  agent; the env reproduces the recorded speed and gap (pipeline/envs/highd_replay.py).
- policy `unconstrained`: PPO trained on the env's reward alone (the thesis's nominal data for
  the first round of feature selection), then rolled out. The settings are DRIVING_PPO
  (more and larger minibatches, higher learning rates, GAE), not the thesis's gridworld-sized
  PPO (Table B.1: 25 minibatches of 64 per epoch at lr 5e-4): at 25 Hz one acceleration moves
  the return very little, so that PPO's policy barely leaves its start, the "nominal" drives
  like the recorded drivers and KS2ST has little to separate. With DRIVING_PPO the agent
  speeds up and closes gaps (CHANGELOG.md has the numbers behind the choice).
- policy `random`: uniform random actions.

`driving_rollouts(params, out)` writes the store (absent values as null, as the ingested
stores write them); the stores then go to `iclpipe select-features --expert R --nominal N`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from iclpipe.envs.drive import draw_egos, drive, episode_steps
from iclpipe.errors import IclpipeError

POLICIES = ("replay", "unconstrained", "random")
HIGHD_S = ("x", "y", "speed", "acceleration", "gap_front", "action_acceleration")
"""The HighD-S feature set of thesis Table 6.6 (this project's column names)."""
_RECORDED_ACTION = {"highd": "action_acceleration", "exid": "action_lateral_velocity"}


@dataclass(frozen=True)
class DrivingRolloutsParams:
    """Parameters of `driving_rollouts`."""

    store: str = field(metadata={"input": True})
    """highD or exiD store the env is built from (and, for `replay`, the recorded actions)."""
    env: str = "iclpipe/HighDCarFollowing-v0"
    policy: str = "unconstrained"
    """replay | unconstrained | random."""
    episodes: int = 50
    """Egos to drive, one episode each (at most the env's usable egos, drawn without
    replacement with `seed`; the same draw for every policy)."""
    seed: int = 0
    rl_epochs: int = 60
    """PPO epochs for `unconstrained` (DRIVING_PPO settings)."""

    def __post_init__(self) -> None:
        if self.policy not in POLICIES:
            raise IclpipeError(
                f"policy {self.policy!r} is not known", f"use one of {', '.join(POLICIES)}"
            )
        if self.episodes < 1 or self.rl_epochs < 1:
            raise IclpipeError(
                f"episodes={self.episodes}, rl_epochs={self.rl_epochs}", "both must be >= 1"
            )


def _recorded_actions(spec: Any, store: str, chosen: np.ndarray) -> Callable[..., np.ndarray]:
    from iclpipe.store import Store

    name = _RECORDED_ACTION[spec.family]
    rec = (
        Store(store)
        .scan_steps(episodes=[int(e) for e in chosen], columns=["episode", "step", name])
        .sort("episode", "step")
        .collect()
    )
    per_ep = rec.partition_by("episode", as_dict=True, maintain_order=True)
    actions = [per_ep[(int(e),)][name].to_numpy() for e in chosen]

    def act(obs: np.ndarray, t: int) -> np.ndarray:
        # Past its recorded end a lane keeps the last recorded action.
        return np.array([a[min(t, len(a) - 1)] for a in actions])[:, None]

    return act


def _policy(
    spec: Any, params: DrivingRolloutsParams, chosen: np.ndarray
) -> tuple[Callable[..., np.ndarray], dict[str, Any]]:
    import torch

    if params.policy == "replay":
        return _recorded_actions(spec, params.store, chosen), {"trainer": "recorded actions"}
    if params.policy == "random":
        rng = np.random.default_rng(params.seed)
        low, high = (-5.0, 5.0) if spec.family == "highd" else (-3.0, 3.0)
        return (lambda obs, t: rng.uniform(low, high, size=(len(obs), 1))), {"trainer": "random"}
    from iclpipe.rl.ppo import DRIVING_PPO, PPOParams, train_ppo

    t0 = time.perf_counter()
    result = train_ppo(
        PPOParams(
            spec.id,
            algorithm="unconstrained",
            seed=params.seed,
            epochs=params.rl_epochs,
            env_kwargs=(("store", params.store),),
            **DRIVING_PPO,
        )
    )
    # Clipped to the action bounds: the store records the actions the env executed.
    sample = result.policy.act_fn(torch.Generator().manual_seed(params.seed), clip=True)
    settings = {
        "trainer": "ppo-unconstrained",
        "epochs": params.rl_epochs,
        **DRIVING_PPO,
        "train_seconds": round(time.perf_counter() - t0, 2),
        "final_mean_return": result.history[-1]["mean_return"],
    }
    return (lambda obs, t: sample(obs, np.full(len(obs), t))), settings


def driving_rollouts(params: DrivingRolloutsParams, out: Path, *, force: bool = False) -> Any:
    """Write the chosen policy's trajectories in the driving env as a trajectory store."""
    from iclpipe.envs.registry import get_spec, resolve_env_id
    from iclpipe.provenance import file_records
    from iclpipe.store import Feature, StoreBatch, write_store
    from iclpipe.store.atomic import check_target, input_paths

    check_target(out, replace=force, kind="store", inputs=input_paths(params))
    spec = get_spec(resolve_env_id(params.env))
    if spec.family not in _RECORDED_ACTION:
        raise IclpipeError(
            f"{spec.id} is not a driving env",
            "use iclpipe/HighDCarFollowing-v0 or iclpipe/ExiDLaneChange-v0",
        )
    chosen = draw_egos(spec, params.store, params.episodes, params.seed)
    act, settings = _policy(spec, params, chosen)
    data = drive(spec, params.store, chosen, act, params.seed)
    settings["episodes"] = [int(e) for e in chosen]

    def batches() -> Any:
        for i in range(len(data["live"])):
            n = int(data["live"][i].sum())
            steps = episode_steps(spec, data, i)
            outcome = "terminated" if bool(data["term"][i, :n].any()) else "truncated"
            yield StoreBatch(
                steps,
                pl.DataFrame(
                    {
                        "episode": [i],
                        "source": [f"driving/{spec.id}/{params.policy}/{i}"],
                        "outcome": [outcome],
                    }
                ),
            )

    features = [
        Feature(
            f.name,
            f.role,
            f.dtype,  # type: ignore[arg-type]
            f.unit,
            f.description,
            nullable=f.absent_unless is not None,
        )
        for f in spec.features
    ]
    provenance = {
        "source_kind": "rollouts",
        "inputs": file_records([Path(params.store) / "info.json"]),
        "parameters": {**asdict(params), "env": spec.id, "training": settings},
    }
    return write_store(
        out, batches(), features=features, provenance=provenance, has_reward=True, force=force
    )
