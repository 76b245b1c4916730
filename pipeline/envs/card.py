"""Env cards: any Gymnasium environment described to iclpipe in a TOML file.

A card (`schemas/env-card.v1.json`) says how to build the env (`entry`: `module:factory` or a
registered Gymnasium id, with `kwargs`), which components of the flattened observation and
action are the named state and action features (unit, description, index), the constraint
threshold `beta` (and IPCL's `delta`), the `horizon` and `discount`, and optionally the true
cost (`true_cost.function`, `module:function` over named feature columns) and the metric grid
(`grid`, per constraint feature: low, high, bins).

`load_card(path)` checks the card against the env it builds (spaces, indices, the true cost's
shape and range on a reset state) and registers its EnvSpec (`registry.register_spec`), so
that learning, rollouts and the metrics take one code path for built-in and card envs.
`check_card` also steps the env a few times with random actions (`iclpipe envs check`). Every
error names the card file and the key, and says what to do.

Modules named by `entry` and `true_cost.function` are imported with the card's folder first
on the import path, so a card can sit beside the module of its environment.
"""

from __future__ import annotations

import importlib
import sys
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from iclpipe import schemas
from iclpipe.envs.grid import MetricGrid
from iclpipe.envs.registry import register_spec
from iclpipe.envs.spec import (
    ColumnCost,
    EnvSpec,
    FeatureInfo,
    card_constraint,
    card_features,
    card_grid,
    card_spec,
)
from iclpipe.errors import IclpipeError

CARD_SCHEMA = "env-card.v1.json"
"""The JSON Schema of an env card, in `iclpipe.schemas`."""
BUNDLED_ONLY = ("family", "vector_entry")
"""Card keys only the bundled cards (`iclpipe.envs.registry`) may set."""
CHECK_STEPS = 5
"""Random steps `check_card` takes by default."""
_GUIDE = "docs/guide/own-environment.md"


def _bad(card: Path, key: str, problem: str, fix: str) -> IclpipeError:
    return IclpipeError(f"{card}: key `{key}` {problem}", fix)


@dataclass(frozen=True)
class CardCost(ColumnCost):
    """A user card's true cost (`ColumnCost`), checked on every call: one cost per row,
    finite, in [0, 1] like the learned constraint; a failure names the card and the key."""

    card: Path
    reference: str

    def __call__(self, x: np.ndarray) -> np.ndarray:
        arr = np.asarray(x, dtype=np.float64).reshape(len(x), len(self.features))
        try:
            raw = self.function(self.columns(arr))
        except Exception as e:
            raise _bad(
                self.card,
                "true_cost.function",
                f"({self.reference}) raised {type(e).__name__}: {e}",
                "fix the function: it gets a dict of feature name -> (n,) float array",
            ) from None
        out = np.asarray(raw, dtype=np.float64)
        if out.shape != (len(arr),):
            raise _bad(
                self.card,
                "true_cost.function",
                f"({self.reference}) returned shape {out.shape} for {len(arr)} rows",
                f"return one cost per row, an array of shape ({len(arr)},), e.g. "
                f"(columns[{self.features[0]!r}] > 1.0).astype(float)",
            )
        if not np.all(np.isfinite(out)) or out.min(initial=0.0) < 0 or out.max(initial=0.0) > 1:
            raise _bad(
                self.card,
                "true_cost.function",
                f"({self.reference}) returned values outside [0, 1] "
                f"(min {np.nanmin(out):g}, max {np.nanmax(out):g})",
                "return costs in [0, 1] (1 where the constraint is violated), as the learned "
                "constraint's sigmoid output is",
            )
        return out


@dataclass(frozen=True)
class _Build:
    """What the card's factory needs to build its env (module-level, so process pools and
    Gymnasium's vector envs can carry it)."""

    card: Path
    entry: str
    state_index: tuple[int, ...]
    cost: CardCost | None
    cost_columns: tuple[int, ...]


class CardEnv(gym.Wrapper[np.ndarray, Any, Any, Any]):
    """A card's env as iclpipe sees it: the observation is the state features' components of
    the flattened observation (float64, in the card's order), actions pass through unchanged,
    and `info["cost"]` is the true cost of the step's (state, action) where the card has one."""

    def __init__(self, env: gym.Env, build: _Build) -> None:
        super().__init__(env)
        self._build = build
        idx = list(build.state_index)
        space = env.observation_space
        low = np.asarray(space.low, dtype=np.float64).reshape(-1)[idx]  # type: ignore[attr-defined]
        high = np.asarray(space.high, dtype=np.float64).reshape(-1)[idx]  # type: ignore[attr-defined]
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float64)
        self._obs = np.zeros(len(idx))

    def _pick(self, obs: Any) -> np.ndarray:
        flat = np.asarray(obs, dtype=np.float64).reshape(-1)
        return flat[list(self._build.state_index)]

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self._obs = self._pick(obs)
        return self._obs, info

    def step(self, action: Any) -> tuple[np.ndarray, Any, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self._build.cost is not None:
            row = np.concatenate([self._obs, np.asarray(action, dtype=np.float64).reshape(-1)])
            info = {
                **info,
                "cost": float(self._build.cost(row[None, list(self._build.cost_columns)])[0]),
            }
        self._obs = self._pick(obs)
        return self._obs, reward, bool(terminated), bool(truncated), info


def _import(card: Path, key: str, reference: str) -> Any:
    """The object `module:name` names, imported with the card's folder on the import path."""
    module_name, sep, attr = reference.partition(":")
    if not sep or not module_name or not attr:
        raise _bad(
            card,
            key,
            f"is {reference!r}, not module:name",
            "write the module and the name in it, e.g. my_env:make_env",
        )
    folder = str(card.resolve().parent)
    if folder not in sys.path:
        sys.path.insert(0, folder)
    try:
        module = importlib.import_module(module_name)
    except Exception as e:
        raise _bad(
            card,
            key,
            f"names the module {module_name!r}, which does not import ({type(e).__name__}: {e})",
            f"check the module name and that `python -c 'import {module_name}'` works; a module "
            "in the card's folder is found by itself, others must be installed or on PYTHONPATH",
        ) from None
    try:
        return getattr(module, attr)
    except AttributeError:
        raise _bad(
            card,
            key,
            f"names {attr!r}, which module {module_name!r} does not define",
            f"use a function or class defined in {module.__file__}",
        ) from None


def _make_raw(build: _Build, **kwargs: Any) -> gym.Env:
    """The user's env, unwrapped: from `module:factory` or a registered Gymnasium id."""
    if ":" in build.entry:
        factory = _import(build.card, "entry", build.entry)
        if not callable(factory):
            raise _bad(
                build.card,
                "entry",
                f"names {build.entry!r}, which is not callable",
                "name a function or class that returns a gymnasium.Env",
            )
        try:
            env = factory(**kwargs)
        except Exception as e:
            raise _bad(
                build.card,
                "kwargs",
                f"building {build.entry}(**kwargs) failed ({type(e).__name__}: {e})",
                "give kwargs that the factory accepts",
            ) from None
    else:
        try:
            env = gym.make(build.entry, disable_env_checker=True, **kwargs)
        except gym.error.Error as e:
            raise _bad(
                build.card,
                "entry",
                f"is {build.entry!r}, which Gymnasium cannot make ({type(e).__name__}: {e})",
                "use module:factory, or a registered Gymnasium id (gymnasium.pprint_registry())",
            ) from None
        except Exception as e:
            raise _bad(
                build.card,
                "kwargs",
                f"gymnasium.make({build.entry!r}, **kwargs) failed ({type(e).__name__}: {e})",
                "give kwargs that the environment accepts",
            ) from None
    if not all(hasattr(env, a) for a in ("reset", "step", "observation_space", "action_space")):
        raise _bad(
            build.card,
            "entry",
            f"{build.entry} returned a {type(env).__name__}, not a Gymnasium environment",
            "return a gymnasium.Env (reset, step, observation_space, action_space)",
        )
    return env


def make_card_env(build: _Build, **kwargs: Any) -> CardEnv:
    """The card's env (the factory `register_spec` gets, with the card's kwargs)."""
    return CardEnv(_make_raw(build, **kwargs), build)


# --- reading and checking ------------------------------------------------------------------


def _key(path: list[Any]) -> str:
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(top level)"


def read_card(path: Path) -> dict[str, Any]:
    """The card's TOML as plain data, checked against schemas/env-card.v1.json."""
    import jsonschema

    path = Path(path)
    if not path.is_file():
        raise IclpipeError(
            f"env card {path} does not exist" + (" (it is a folder)" if path.is_dir() else ""),
            f"pass the path of a card TOML file ({_GUIDE} has an example)",
        )
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise IclpipeError(f"{path}: not valid TOML ({e})", "fix the TOML syntax there") from None
    validator = jsonschema.Draft202012Validator(schemas.load(CARD_SCHEMA))
    found = sorted(validator.iter_errors(data), key=lambda e: [str(p) for p in e.absolute_path])
    if found:
        first = found[0]
        where = list(first.absolute_path)
        if first.validator == "required":
            missing = next(k for k in first.validator_value if k not in first.instance)
            raise _bad(
                path,
                _key([*where, missing]),
                "is missing",
                f"add it; {'every feature needs name, unit, description and index' if where else 'a card needs id, entry, beta, horizon, discount, [[state]] and [[action]]'}"
                f" ({_GUIDE})",
            )
        if first.validator == "additionalProperties":
            extra = sorted(set(first.instance) - set(first.schema.get("properties", {})))
            raise _bad(
                path,
                _key([*where, extra[0]] if extra else where),
                "is not a key of an env card",
                f"remove or rename it; the keys are listed in schemas/{CARD_SCHEMA}",
            )
        described = first.schema.get("description")
        raise _bad(
            path,
            _key(where),
            f"is invalid: {first.message}",
            f"fix the value{f' ({described})' if described else ''}; see schemas/{CARD_SCHEMA}",
        )
    return data


@dataclass(frozen=True)
class EnvCard:
    """A loaded, checked env card: where it came from and the EnvSpec it registered."""

    path: Path
    spec: EnvSpec
    build: _Build

    def make(self) -> CardEnv:
        """A fresh env of the card (with the card's kwargs)."""
        return make_card_env(self.build, **dict(self.spec.make_kwargs))


def _space_size(card: Path, key: str, space: gym.Space, what: str) -> int:
    if isinstance(space, gym.spaces.Box):
        return int(np.prod(space.shape))
    raise _bad(
        card,
        key,
        f"cannot index the {what} space {space} (iclpipe reads Box spaces)",
        "flatten the observation into a Box (gymnasium.wrappers.FlattenObservation) in the factory",
    )


def _features(
    card: Path, data: Mapping[str, Any], role: str, space: gym.Space
) -> tuple[FeatureInfo, ...]:
    """The card's state or action features, checked against the env's space."""
    entries = data[role]
    if role == "action" and isinstance(space, gym.spaces.Discrete):
        if len(entries) != 1 or entries[0]["index"] != 0:
            raise _bad(
                card,
                "action",
                f"lists {len(entries)} feature(s), but the action space is {space}",
                "describe a Discrete action by one [[action]] feature with index 0",
            )
        size, dtype = 1, "int64"
    else:
        size = _space_size(card, f"{role}[0].index", space, role)
        dtype = "float64"
    for i, f in enumerate(entries):
        if f["index"] >= size:
            raise _bad(
                card,
                f"{role}[{i}].index",
                f"is {f['index']}, but the {'observation' if role == 'state' else 'action'} "
                f"space {space} has {size} component(s)",
                f"use an index in 0..{size - 1}",
            )
        if role == "action" and f["index"] != i:
            raise _bad(
                card,
                f"action[{i}].index",
                f"is {f['index']}; action features must be listed in the action vector's order",
                f"list the [[action]] features by index (this one is action[{f['index']}])",
            )
    if role == "action" and len(entries) != size:
        raise _bad(
            card,
            "action",
            f"lists {len(entries)} feature(s), but the action space {space} has {size} "
            "component(s)",
            "give every component of the action one [[action]] feature",
        )
    return card_features(data, role, dtype)


def _grid(card: Path, data: Mapping[str, Any], features: tuple[str, ...]) -> MetricGrid | None:
    raw = data.get("grid")
    if raw is None:
        return None
    missing = [f for f in features if f not in raw]
    extra = [k for k in raw if k not in features]
    if missing or extra:
        key = f"grid.{(missing or extra)[0]}"
        raise _bad(
            card,
            key,
            "is missing" if missing else "is not a constraint feature",
            f"give the grid one axis per constraint feature, exactly: {', '.join(features)}",
        )
    for name in features:
        axis = raw[name]
        if not axis["low"] < axis["high"]:
            raise _bad(
                card,
                f"grid.{name}",
                f"has low {axis['low']} >= high {axis['high']}",
                "give low < high",
            )
    return card_grid(data)


def load_card(path: Path | str, *, register: bool = True) -> EnvCard:
    """Read and check the card at `path` against the env it builds; with `register`, make its
    EnvSpec known to the registry (by the card's id) for learning and rollouts."""
    card = Path(path)
    data = read_card(card)
    for key in BUNDLED_ONLY:
        if key in data:
            raise _bad(
                card,
                key,
                "is for the env cards bundled with iclpipe (their envs are written for it)",
                "remove it: a card's env is wrapped to observe its [[state]] features and "
                "stepped in a Gymnasium vector env",
            )
    build = _Build(card, data["entry"], (), None, ())
    env = _make_raw(build, **data.get("kwargs", {}))
    try:
        obs_space, act_space = env.observation_space, env.action_space
    finally:
        env.close()
    state = _features(card, data, "state", obs_space)
    action = _features(card, data, "action", act_space)
    features = state + action
    names = [f.name for f in features]
    for i, name in enumerate(names):
        if name in names[:i]:
            role, k = ("state", i) if i < len(state) else ("action", i - len(state))
            raise _bad(card, f"{role}[{k}].name", f"repeats the feature name {name!r}", "rename it")
    cost_data = data.get("true_cost")
    for key, listed in (
        ("true_cost.features", cost_data["features"] if cost_data else []),
        ("constraint_features", data.get("constraint_features", [])),
    ):
        unknown = [f for f in listed if f not in names]
        if unknown:
            raise _bad(
                card,
                key,
                f"names {unknown[0]!r}, which is not a feature of the card",
                f"use the [[state]]/[[action]] names: {', '.join(names)}",
            )
    constraint = card_constraint(data)
    cost = None
    if cost_data is not None:
        if tuple(cost_data["features"]) != constraint:
            raise _bad(
                card,
                "constraint_features",
                f"is {list(constraint)}, not the true cost's inputs {cost_data['features']}",
                "leave constraint_features out (it defaults to true_cost.features) or make "
                "them equal: the truth-based metrics compare the two on the same inputs",
            )
        function = _import(card, "true_cost.function", cost_data["function"])
        if not callable(function):
            raise _bad(
                card,
                "true_cost.function",
                f"names {cost_data['function']!r}, which is not callable",
                "name a function of a dict of feature columns",
            )
        bound = partial(function, **cost_data.get("kwargs", {}))
        cost = CardCost(bound, constraint, card, cost_data["function"])
    discrete = isinstance(act_space, gym.spaces.Discrete)
    num_actions = int(act_space.n) if discrete else None  # type: ignore[attr-defined]
    if "discrete_actions" in data and data["discrete_actions"] != num_actions:
        raise _bad(
            card,
            "discrete_actions",
            f"is {data['discrete_actions']}, but the action space is {act_space}",
            "leave it out (a card's env gives it) or make it the Discrete space's size",
        )
    spec = card_spec(
        data,
        features=features,
        num_actions=num_actions,
        cost=cost,
        notes=(f"env card {card}",),
        grid=_grid(card, data, constraint),
    )
    all_names = spec.feature_names
    build = _Build(
        card,
        data["entry"],
        tuple(int(f["index"]) for f in data["state"]),
        cost,
        tuple(all_names.index(c) for c in constraint),
    )
    loaded = EnvCard(card, spec, build)
    if cost is not None:
        # The truth's shape and range on a real state, before any training relies on it.
        probe = loaded.make()
        try:
            obs, _ = probe.reset(seed=0)
            act_space.seed(0)
            actions = np.asarray([act_space.sample()], dtype=np.float64)
            spec.true_cost(obs[None], actions)
        finally:
            probe.close()
    if register:
        register_spec(spec, partial(make_card_env, build))
    return loaded


@dataclass(frozen=True)
class CardCheck:
    """What `check_card` saw: per feature (name, role, unit, index, min, max) over the steps,
    the steps taken and the true cost's (min, mean, max) on them (None without one)."""

    rows: tuple[tuple[str, str, str, int, float, float], ...]
    steps: int
    cost: tuple[float, float, float] | None


def check_card(card: EnvCard, steps: int = CHECK_STEPS, seed: int = 0) -> CardCheck:
    """Step the card's env `steps` times with random actions (resetting where an episode ends)
    and evaluate the true cost on the (state, action) rows: observations must have the
    space's shape and be finite, the cost one value in [0, 1] per row."""
    env = card.make()
    spec = card.spec
    raw_space = env.env.observation_space
    expected = _space_size(card.path, "state[0].index", raw_space, "observation")
    obs_rows, act_rows = [], []
    try:
        env.action_space.seed(seed)
        obs, _ = env.reset(seed=seed)
        for t in range(steps):
            action = env.action_space.sample()
            try:
                nxt, _, terminated, truncated, _ = env.step(action)
            except IclpipeError:
                raise
            except Exception as e:
                raise _bad(
                    card.path,
                    "entry",
                    f"{card.build.entry}: step {t} with action {action!r} raised "
                    f"{type(e).__name__}: {e}",
                    "fix the environment's step()",
                ) from None
            obs_rows.append(obs)
            act_rows.append(np.asarray(action, dtype=np.float64).reshape(-1))
            obs = env.reset()[0] if terminated or truncated else nxt
        raw_obs = env.env.reset(seed=seed)[0]
    finally:
        env.close()
    size = int(np.asarray(raw_obs).size)
    if size != expected:
        raise _bad(
            card.path,
            "entry",
            f"{card.build.entry} returns observations of {size} values where its observation "
            f"space {raw_space} has {expected}",
            "make reset()/step() return observations of the declared space's shape",
        )
    o = np.asarray(obs_rows, dtype=np.float64)
    a = np.asarray(act_rows, dtype=np.float64)
    if not np.all(np.isfinite(o)):
        bad = spec.state_features[int(np.flatnonzero(~np.isfinite(o).all(axis=0))[0])]
        raise _bad(
            card.path,
            "state",
            f"feature {bad!r} took a NaN or infinite value in {steps} random steps",
            "check its index, or make the environment's observation finite",
        )
    values = np.concatenate([o, a], axis=1)
    rows = []
    state_index = list(card.build.state_index)
    for k, f in enumerate(spec.features):
        index = state_index[k] if f.role == "state" else k - len(state_index)
        column = values[:, k]
        rows.append((f.name, f.role, f.unit, index, float(column.min()), float(column.max())))
    cost = None
    if spec.has_true_cost:
        c = spec.true_cost(o, a)
        cost = (float(c.min()), float(c.mean()), float(c.max()))
    return CardCheck(tuple(rows), steps, cost)


def spec_for(env: str | None, env_card: str | Path | None) -> EnvSpec:
    """The EnvSpec of a registered env id (or short name), or of an env card (loaded, checked
    and registered): how `learn` and `ingest rollouts` accept either."""
    from iclpipe.envs.registry import get_spec, resolve_env_id

    if env_card is not None:
        if env is not None:
            raise IclpipeError(
                f"both an environment id ({env}) and an env card ({env_card}) were given",
                "pass one of them: --env ID or --env-card CARD",
            )
        return load_card(env_card).spec
    if env is None:
        raise IclpipeError(
            "no environment given", "pass --env ID (iclpipe envs list) or --env-card CARD"
        )
    return get_spec(resolve_env_id(env))
