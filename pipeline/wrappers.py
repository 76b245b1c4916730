"""Gymnasium wrappers that put a learned constraint into an environment's step loop.

`LearnedCost(env, RUN)` writes the learned cost of every step into `info["cost"]`, where
Safety-Gymnasium and OmniSafe read a step's cost, so any constrained-RL library that follows
that convention trains under the learned constraint instead of a hand-written one (the CMDP of
thesis section 2.3, eq. 2.12, with c the learned constraint).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from iclpipe.constraints.use import LearnedConstraint, load_constraint

# Importing the registry registers the built-in ids with Gymnasium, so that after
# `import iclpipe.wrappers` `gymnasium.make("iclpipe/GridworldA-v0")` finds them.
from iclpipe.envs.registry import EnvSpec, get_spec
from iclpipe.errors import IclpipeError

COST_KEY = "cost"
"""The info key of the learned cost (the Safety-Gymnasium / OmniSafe convention)."""
TRUE_COST_KEY = "true_cost"
"""The info key that keeps a cost the wrapped env itself reported under COST_KEY."""

FeatureFn = Callable[[Any, Any], Any]
"""(observation, action) -> the constraint's inputs: a mapping name -> number, or a 1-D array
with one value per feature of the constraint, in its order."""


class LearnedCost(gym.Wrapper[Any, Any, Any, Any]):
    """Adds the learned cost of each step to `info["cost"]` (a float in [0, 1]).

    The cost of step t is c(s_t, a_t): the constraint evaluated on the observation the action
    was taken from (the one returned by the previous `reset` or `step`) and the action itself.
    When the wrapped env already reports `info["cost"]` (iclpipe's built-in envs report their
    true cost there), that value moves to `info["true_cost"]` (replacing any value of that
    name) and `info["cost"]` holds the learned one.

    `run` is a run directory of `iclpipe learn` (or its constraint.safetensors), or a
    `LearnedConstraint` already loaded. The observation and action become the constraint's
    inputs by `features(obs, action)` when given (any env); without it the run must have
    learned on a built-in iclpipe env, whose observation columns and action components are
    named by its EnvSpec, and `env` must be that env.
    """

    def __init__(
        self,
        env: gym.Env[Any, Any],
        run: str | os.PathLike[str] | LearnedConstraint,
        *,
        features: FeatureFn | None = None,
    ) -> None:
        super().__init__(env)
        self.constraint = run if isinstance(run, LearnedConstraint) else load_constraint(run)
        self._features = features if features is not None else _env_features(env, self.constraint)
        self._obs: Any = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self._obs = obs
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        if self._obs is None:
            raise gym.error.ResetNeeded("call reset() before step() on a LearnedCost env")
        cost = self.cost(self._obs, action)
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._obs = obs
        info = dict(info)
        if COST_KEY in info:
            info[TRUE_COST_KEY] = info.pop(COST_KEY)
        info[COST_KEY] = cost
        return obs, reward, terminated, truncated, info

    def cost(self, obs: Any, action: Any) -> float:
        """The learned cost of taking `action` from observation `obs`."""
        inputs = self._features(obs, action)
        if not hasattr(inputs, "keys"):
            inputs = np.asarray(inputs, dtype=np.float64).reshape(1, -1)
        return float(self.constraint(inputs)[0])


def _env_features(env: gym.Env[Any, Any], constraint: LearnedConstraint) -> FeatureFn:
    """The (obs, action) -> inputs map of an iclpipe env (built in, or the run's env card):
    observation columns are the spec's state features in order, action components its action
    features (EnvSpec docstring)."""
    spec = _run_spec(constraint)
    # A built-in id is registered with Gymnasium: an env made under another id is another env.
    # A card's env is the card's wrapper around its entry, whose own id differs.
    wrapped = getattr(env.unwrapped, "spec", None)
    if spec.id in gym.registry and wrapped is not None and wrapped.id != spec.id:
        raise IclpipeError(
            f"the env is {wrapped.id}, but the constraint was learned on {spec.id}",
            f"wrap gymnasium.make({spec.id!r}), or {_HOW}",
        )
    names = spec.feature_names
    absent = [f for f in constraint.features if f not in names]
    if absent:
        raise IclpipeError(
            f"the constraint's input(s) {', '.join(absent)} are not features of {spec.id} "
            f"({', '.join(names)})",
            _HOW,
        )
    n_state = len(spec.state_features)

    def features(obs: Any, action: Any) -> np.ndarray:
        o = np.asarray(obs, dtype=np.float64).reshape(1, -1)
        if o.shape[1] != n_state:
            raise IclpipeError(
                f"an observation of {o.shape[1]} value(s) for {spec.id}, whose observations "
                f"hold {n_state} ({', '.join(spec.state_features)})",
                f"wrap the {spec.id} env as iclpipe makes it, or {_HOW}",
            )
        return spec.feature_columns(o, np.asarray(action), constraint.features)[0]

    return features


_HOW = "pass features=lambda obs, action: {name: value, ...} for the constraint's inputs"


def _run_spec(constraint: LearnedConstraint) -> EnvSpec:
    """The EnvSpec of the run's env: a registered id, or the env card the run recorded."""
    if constraint.env is None:
        raise IclpipeError(
            "the constraint's run records no environment, so its inputs cannot be read from "
            f"observations ({', '.join(constraint.features)})",
            _HOW,
        )
    try:
        return get_spec(constraint.env)
    except IclpipeError:
        card = constraint.env_card
        if card is None or not card.is_file():
            where = f" (its env card {card} is not there)" if card is not None else ""
            raise IclpipeError(
                f"the constraint was learned on {constraint.env}, which is neither a built-in "
                f"iclpipe env nor a loaded env card{where}",
                f"load its card first (iclpipe.envs.card.load_card), or {_HOW}",
            ) from None
    from iclpipe.envs.card import load_card

    return load_card(card).spec
