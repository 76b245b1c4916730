"""Every iclpipe environment by id: the bundled env cards and the user's, one registry.

Each built-in environment is an env card bundled in `iclpipe/envs/cards/` (one TOML file an
id, `schemas/env-card.v1.json`), made an `EnvSpec` by the same `iclpipe.envs.spec.card_spec`
as a user's card (`iclpipe.envs.card.load_card`, which also checks it against its env). A
bundled card names its per-family behaviour (`family`) and its NumPy batched env
(`vector_entry`); its env observes exactly its state features and reports `info["cost"]`.

Public API:
- `get_spec(env_id) -> EnvSpec`: feature names (state, action), beta, delta, horizon, discount,
  step duration, the true constraint (description, input features, a vectorized cost function).
- `list_specs() -> list[EnvSpec]`, `known_ids() -> list[str]`: the built-in ones.
- `make(env_id, **kwargs) -> gymnasium.Env` (scalar) and
  `make_batched(env_id, num_envs, seed=None, autoreset_mode=..., **kwargs) -> VectorEnv`:
  the card's `vector_entry` where it has one (gridworld, CartPole, the replay envs), else a
  Gymnasium SyncVectorEnv of the scalar env. Lane i of a batched env seeded s reproduces the
  scalar env reset with seed s + i.
- The ids are also registered with Gymnasium (`gymnasium.make("iclpipe/GridworldA-v0")`, and
  `gymnasium.make_vec(..., vectorization_mode="vector_entry_point")` for the batched ones).
- `register_spec(spec, factory)`: a user's env card joins the registry, looked up by id like
  the built-in ones from then on.

Unknown ids raise IclpipeError listing the known ids. Observations are flat arrays whose columns
are `spec.state_features` in order; actions are a scalar index (discrete) or an array whose
columns are `spec.action_features`.
"""

from __future__ import annotations

import importlib
import tomllib
from collections.abc import Callable
from functools import partial
from importlib import resources
from typing import Any

import gymnasium as gym
from gymnasium.vector import AutoresetMode

from iclpipe.envs.spec import (
    ColumnCost,
    EnvSpec,
    Family,
    FeatureInfo,
    card_features,
    card_grid,
    card_spec,
)
from iclpipe.envs.vector import DefaultSeed, sync_vector
from iclpipe.errors import IclpipeError

__all__ = [
    "EnvSpec",
    "Family",
    "FeatureInfo",
    "get_spec",
    "known_ids",
    "list_specs",
    "make",
    "make_batched",
    "register_spec",
    "resolve_env_id",
]

CARDS = resources.files("iclpipe.envs") / "cards"
"""The bundled env cards (package data)."""


def _attr(reference: str) -> Any:
    """The object `module:name` names (a bundled card's entries)."""
    module, _, name = reference.partition(":")
    return getattr(importlib.import_module(module), name)


BUILTIN = (
    "GridworldA-v0",
    "GridworldB-v0",
    "GridworldO-v0",
    "GridworldASlip01-v0",
    "GridworldASlip03-v0",
    "GridworldASlip05-v0",
    "CartPoleMR-v0",
    "CartPoleMid-v0",
    "CartPole-v0",
    "CartPoleBogus-v0",
    "AntConstrained-v0",
    "HalfCheetahConstrained-v0",
    "AntConstrainedIPCL-v0",
    "HalfCheetahConstrainedIPCL-v0",
    "HighwayCarFollowing-v0",
    "HighDCarFollowing-v0",
    "ExiDLaneChange-v0",
)
"""The bundled cards (`CARDS/<name>.toml`, id `iclpipe/<name>`), in the order they are listed."""


def _bundled(name: str) -> tuple[EnvSpec, dict[str, Any]]:
    """A bundled card's spec and data."""
    data = tomllib.loads((CARDS / f"{name}.toml").read_text(encoding="utf-8"))
    truth = data.get("true_cost")
    cost = None
    if truth is not None:
        function = partial(_attr(truth["function"]), **truth.get("kwargs", {}))
        cost = ColumnCost(function, tuple(truth["features"]))
    features = card_features(data, "state", "float64") + card_features(
        data, "action", "int64" if "discrete_actions" in data else "float64"
    )
    spec = card_spec(
        data,
        features=features,
        num_actions=data.get("discrete_actions"),
        cost=cost,
        grid=card_grid(data),
    )
    return spec, data


_SPECS: dict[str, EnvSpec] = {}
_FACTORIES: dict[str, Callable[..., gym.Env]] = {}
"""Scalar factories of the specs added by `register_spec` (user env cards), by id."""
_ENTRIES: dict[str, tuple[str, str | None]] = {}
"""The bundled cards' (entry, vector_entry), by id."""
for _spec, _data in map(_bundled, BUILTIN):
    _SPECS[_spec.id] = _spec
    _ENTRIES[_spec.id] = (_data["entry"], _data.get("vector_entry"))


def register_spec(spec: EnvSpec, factory: Callable[..., gym.Env]) -> None:
    """Make `spec` known by its id, built by `factory(**spec.make_kwargs)`: how an env card
    (`iclpipe.envs.card.load_card`) joins the registry, so that learning, rollouts and the
    metrics look it up like a built-in env. Registering an id again replaces it; a built-in
    id cannot be replaced."""
    if spec.id in _SPECS and spec.id not in _FACTORIES:
        raise IclpipeError(
            f"{spec.id!r} is the id of a built-in environment",
            "give the env card an id of its own, e.g. mylab/MyEnv-v0",
        )
    _SPECS[spec.id] = spec
    _FACTORIES[spec.id] = factory


def known_ids() -> list[str]:
    """Every built-in id, in registration order (env cards are files, not listed here)."""
    return [i for i in _SPECS if i not in _FACTORIES]


def list_specs() -> list[EnvSpec]:
    """Every built-in EnvSpec, in registration order."""
    return [s for s in _SPECS.values() if s.id not in _FACTORIES]


def get_spec(env_id: str) -> EnvSpec:
    """The EnvSpec of `env_id`; IclpipeError listing the known ids when unknown."""
    try:
        return _SPECS[env_id]
    except KeyError:
        raise IclpipeError(
            f"unknown environment id {env_id!r}",
            "use one of: " + ", ".join(known_ids()) + ", or describe your own with an env card "
            "(--env-card)",
        ) from None


def resolve_env_id(name: str) -> str:
    """Accept a registered id (`iclpipe/GridworldA-v0`) or its short name (`GridworldA`)."""
    if name in _SPECS:
        return name
    candidate = f"iclpipe/{name}-v0"
    if candidate in _SPECS:
        return candidate
    get_spec(name)  # raises the error listing the known ids
    return name


def make(env_id: str, **kwargs: Any) -> gym.Env:
    """A scalar env (Gymnasium API); kwargs override the spec's factory arguments."""
    spec = get_spec(env_id)
    factory = _FACTORIES.get(spec.id) or _attr(_ENTRIES[spec.id][0])
    return factory(**{**dict(spec.make_kwargs), **kwargs})


def make_batched(
    env_id: str,
    num_envs: int,
    seed: int | None = None,
    *,
    autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
    **kwargs: Any,
) -> gym.vector.VectorEnv:
    """`num_envs` copies stepped together (Gymnasium VectorEnv API, info["cost"] per lane).

    The card's `vector_entry` where it has one (gridworld, CartPole, the replay envs), else a
    SyncVectorEnv of the scalar env. `seed` seeds lane i with seed + i at the first reset()
    given no seed.
    """
    spec = get_spec(env_id)
    if num_envs < 1:
        raise IclpipeError(f"num_envs must be >= 1, got {num_envs}", "pass a positive count")
    merged = {**dict(spec.make_kwargs), **kwargs}
    entry, vector_entry = _ENTRIES.get(spec.id, (None, None))
    if vector_entry is not None:
        return _attr(vector_entry)(num_envs, seed=seed, autoreset_mode=autoreset_mode, **merged)
    scalar = _FACTORIES.get(spec.id) or _attr(str(entry))
    venv = sync_vector(partial(scalar, **merged), num_envs, autoreset_mode)
    return DefaultSeed(venv, seed)


def _register_with_gymnasium() -> None:
    for spec in list_specs():
        if spec.id in gym.registry:
            continue
        entry, vector_entry = _ENTRIES[spec.id]
        gym.register(
            id=spec.id,
            entry_point=entry,
            vector_entry_point=vector_entry,
            kwargs=dict(spec.make_kwargs),
            disable_env_checker=True,
        )


_register_with_gymnasium()
