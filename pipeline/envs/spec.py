"""What iclpipe knows about an environment (`EnvSpec`), and how an env card's data becomes one.

Every environment, built-in or described by a user's env card, is an `EnvSpec` made by
`card_spec` from a card: the built-in ones from the cards bundled in `iclpipe/envs/cards/`
(`iclpipe.envs.registry`), a user's from their TOML file (`iclpipe.envs.card`, which also
checks the card against the env it builds). This module is a leaf of `iclpipe.envs`: it imports
no environment.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from iclpipe.envs.grid import Axis, MetricGrid, family_grid
from iclpipe.errors import IclpipeError

# "highd" and "exid" are the data-driven replay envs (pipeline/envs/highd_replay.py, exid_lane.py);
# "card" is any Gymnasium env described by an env card (pipeline/envs/card.py).
Family = Literal["gridworld", "cartpole", "mujoco", "highway", "highd", "exid", "card"]


@dataclass(frozen=True)
class FeatureInfo:
    """One observation column or action component.

    role: "state" or "action". dtype: the store dtype the values fit (int64, float32, float64).
    absent_unless: name of a 0/1 flag feature; where it is 0 this feature's observation value is
    a sentinel and a store should write null.
    """

    name: str
    role: Literal["state", "action"]
    unit: str
    description: str
    dtype: str = "float64"
    absent_unless: str | None = None


@dataclass(frozen=True)
class EnvSpec:
    """What other stages need to know about an environment, looked up by id.

    beta: constraint threshold on the expected discounted cost (ICL chapter default).
    delta: IPCL's probability level (P(Jc <= beta) >= delta), None where the thesis has none.
    ipcl_beta: beta of the IPCL chapter where it differs (MuJoCo, exiD), else equal to beta:
    the default of the IPCL chapter's methods (ipcl, icl-beta-delta, uaicrl).
    horizon: steps per episode; discount: gamma of the discounted cost/return; dt: seconds per
    step (gridworld: 1 'step').
    constraint_features: the true/learned constraint's input columns (names among features).
    cost_on_features: the true cost on an (n, len(constraint_features)) float array -> (n,),
    or None when there is no true constraint (highway).
    grid: the metric grid over constraint_features where the spec brings its own (an env
    card's); None for the built-in envs, whose thesis grids go by family. Read it through
    `metric_grid`, which covers both.
    """

    id: str
    family: Family
    description: str
    features: tuple[FeatureInfo, ...]
    action_kind: Literal["discrete", "continuous"]
    num_actions: int | None
    beta: float
    delta: float | None
    ipcl_beta: float
    horizon: int
    discount: float
    dt: float
    constraint_features: tuple[str, ...]
    constraint_description: str | None
    cost_on_features: Callable[[np.ndarray], np.ndarray] | None = field(compare=False)
    make_kwargs: tuple[tuple[str, Any], ...] = ()
    notes: tuple[str, ...] = ()
    grid: MetricGrid | None = None

    def __post_init__(self) -> None:
        names = [f.name for f in self.features]
        missing = [c for c in self.constraint_features if c not in names]
        if missing:
            raise ValueError(f"{self.id}: constraint features {missing} are not among {names}")
        if len(set(names)) != len(names):
            raise ValueError(f"{self.id}: repeated feature names in {names}")
        if (self.action_kind == "discrete") != (self.num_actions is not None):
            raise ValueError(f"{self.id}: num_actions must be set exactly for discrete actions")
        if self.grid is not None and self.grid.axis_names != self.constraint_features:
            raise ValueError(
                f"{self.id}: grid axes {list(self.grid.axis_names)} are not the constraint "
                f"features {list(self.constraint_features)}"
            )

    @property
    def state_features(self) -> tuple[str, ...]:
        """Observation column names, in order."""
        return tuple(f.name for f in self.features if f.role == "state")

    @property
    def action_features(self) -> tuple[str, ...]:
        """Action component names, in order (one name for a discrete action)."""
        return tuple(f.name for f in self.features if f.role == "action")

    @property
    def feature_names(self) -> tuple[str, ...]:
        """State then action names: the columns of `np.concatenate([obs, actions], axis=1)`."""
        return self.state_features + self.action_features

    @property
    def metric_grid(self) -> MetricGrid | None:
        """The grid CMSE, IoU and NAD use: the spec's own (an env card's), else its family's
        thesis grid, else None (no grid: the driving envs)."""
        return self.grid if self.grid is not None else family_grid(self.family)

    @property
    def has_true_cost(self) -> bool:
        return self.cost_on_features is not None

    def feature_columns(
        self, obs: np.ndarray, actions: np.ndarray, names: Sequence[str]
    ) -> np.ndarray:
        """The named feature columns, shape (n, len(names)), from obs (n, d_s) and actions
        (n[, d_a]): observation columns are the state features in order, action components the
        action features."""
        o = np.asarray(obs, dtype=np.float64).reshape(len(obs), -1)
        a = np.asarray(actions, dtype=np.float64).reshape(len(o), -1)
        rows = np.concatenate([o, a], axis=1)
        return rows[:, [self.feature_names.index(c) for c in names]]

    def constraint_inputs(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """The true constraint's input columns, shape (n, k) (`feature_columns`)."""
        return self.feature_columns(obs, actions, self.constraint_features)

    def true_cost(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Per-step true cost (n,) of (obs, action) rows; IclpipeError when there is none."""
        if self.cost_on_features is None:
            raise IclpipeError(
                f"{self.id} has no true constraint",
                "pass a learned constraint, or pick an env with a true cost (iclpipe envs list)",
            )
        return self.cost_on_features(self.constraint_inputs(obs, actions))

    def to_json(self) -> dict[str, Any]:
        """JSON-able summary (what `iclpipe envs list --json` prints per env)."""
        return {
            "id": self.id,
            "family": self.family,
            "description": self.description,
            "state_features": list(self.state_features),
            "action_features": list(self.action_features),
            "features": [
                {
                    "name": f.name,
                    "role": f.role,
                    "unit": f.unit,
                    "dtype": f.dtype,
                    "description": f.description,
                    "absent_unless": f.absent_unless,
                }
                for f in self.features
            ],
            "action_kind": self.action_kind,
            "num_actions": self.num_actions,
            "true_constraint": self.constraint_description,
            "constraint_features": list(self.constraint_features),
            "beta": self.beta,
            "delta": self.delta,
            "ipcl_beta": self.ipcl_beta,
            "horizon": self.horizon,
            "discount": self.discount,
            "dt": self.dt,
            "notes": list(self.notes),
        }


@dataclass(frozen=True)
class ColumnCost:
    """A card's true cost as an EnvSpec's `cost_on_features`: an (n, k) array of the
    `features` columns -> (n,) costs, through `function`, a function of a dict of feature
    name -> (n,) column (with the card's `true_cost.kwargs` bound)."""

    function: Callable[..., Any]
    features: tuple[str, ...]

    def columns(self, x: np.ndarray) -> dict[str, np.ndarray]:
        arr = np.asarray(x).reshape(len(x), len(self.features))
        return {name: arr[:, k] for k, name in enumerate(self.features)}

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(self.function(self.columns(x)), dtype=np.float64)


def card_features(
    data: Mapping[str, Any], role: str, default_dtype: str
) -> tuple[FeatureInfo, ...]:
    """The card's [[state]] or [[action]] entries as FeatureInfo, in the card's order."""
    return tuple(
        FeatureInfo(
            f["name"],
            role,  # type: ignore[arg-type]
            f["unit"],
            f["description"],
            f.get("dtype", default_dtype),
            f.get("absent_unless"),
        )
        for f in data[role]
    )


def card_constraint(data: Mapping[str, Any]) -> tuple[str, ...]:
    """The constraint's inputs: `constraint_features`, else the true cost's, else every state
    feature."""
    cost = data.get("true_cost")
    return tuple(
        data.get("constraint_features")
        or (cost["features"] if cost else [f["name"] for f in data["state"]])
    )


def card_grid(data: Mapping[str, Any]) -> MetricGrid | None:
    """The card's own metric grid (one axis per constraint feature, low..high in `bins`
    values), or None (the family's thesis grid, if any, then applies)."""
    raw = data.get("grid")
    if raw is None:
        return None
    axes = []
    for name in card_constraint(data):
        axis = raw[name]
        values = np.linspace(float(axis["low"]), float(axis["high"]), int(axis["bins"]))
        axes.append(Axis(name, tuple(float(v) for v in np.round(values, 10))))
    return MetricGrid(f"card:{data['id']}", tuple(axes))


def card_spec(
    data: Mapping[str, Any],
    *,
    features: tuple[FeatureInfo, ...],
    num_actions: int | None,
    cost: Callable[[np.ndarray], np.ndarray] | None,
    notes: Sequence[str] = (),
    grid: MetricGrid | None = None,
) -> EnvSpec:
    """The EnvSpec of a card's data (checked against schemas/env-card.v1.json): the one place
    where the built-in cards and a user's become specs. `features` are the card's state then
    action features, `num_actions` the size of a Discrete action (None: continuous), `cost` the
    true cost on the constraint's columns (None: no truth)."""
    truth = data.get("true_cost")
    constraint = card_constraint(data)
    return EnvSpec(
        id=data["id"],
        family=data.get("family", "card"),
        description=data.get("description") or f"env card: {data['entry']}",
        features=features,
        action_kind="continuous" if num_actions is None else "discrete",
        num_actions=num_actions,
        beta=float(data["beta"]),
        delta=float(data["delta"]) if "delta" in data else None,
        ipcl_beta=float(data.get("ipcl_beta", data["beta"])),
        horizon=int(data["horizon"]),
        discount=float(data["discount"]),
        dt=float(data.get("dt", 1.0)),
        constraint_features=constraint,
        constraint_description=(
            None
            if truth is None
            else truth.get("description") or f"{truth['function']} on {', '.join(constraint)}"
        ),
        cost_on_features=cost,
        make_kwargs=tuple(data.get("kwargs", {}).items()),
        notes=(*data.get("notes", ()), *notes),
        grid=grid,
    )
