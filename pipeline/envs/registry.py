"""Every iclpipe environment by Gymnasium id, with the metadata other stages look up.

Public API:
- `get_spec(env_id) -> EnvSpec`: feature names (state, action), beta, delta, horizon, discount,
  step duration, the true constraint (description, input features, a vectorized cost function).
- `list_specs() -> list[EnvSpec]`, `known_ids() -> list[str]`.
- `make(env_id, **kwargs) -> gymnasium.Env` (scalar) and
  `make_batched(env_id, num_envs, seed=None, autoreset_mode=..., **kwargs) -> VectorEnv`:
  the NumPy batched env for gridworld/CartPole, a Gymnasium SyncVectorEnv for MuJoCo/highway.
  Lane i of a batched env seeded s reproduces the scalar env reset with seed s + i.
- The ids are also registered with Gymnasium (`gymnasium.make("iclpipe/GridworldA-v0")`, and
  `gymnasium.make_vec(..., vectorization_mode="vector_entry_point")` for the batched ones).
- `register_spec(spec, factory)`: an environment described by an env card
  (`iclpipe.envs.card`), looked up by id like the built-in ones from then on.

Unknown ids raise IclpipeError listing the known ids. Observations are flat arrays whose columns
are `spec.state_features` in order; actions are a scalar index (discrete) or an array whose
columns are `spec.action_features`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode

from iclpipe.envs import cartpole, gridworld, highway, mujoco
from iclpipe.envs.exid_lane import exid_spec, make_exid, make_exid_batched
from iclpipe.envs.highd_replay import highd_spec, make_highd, make_highd_batched
from iclpipe.envs.vector import DefaultSeed, sync_vector
from iclpipe.errors import IclpipeError
from iclpipe.metrics.grid import MetricGrid, family_grid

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


# --- factories (module-level so Gymnasium's registry and process pools can import them) ------


def make_gridworld(layout: str = "A", slip: float = 0.0) -> gridworld.GridworldEnv:
    return gridworld.GridworldEnv(gridworld.layout(layout, slip))


def make_gridworld_batched(
    num_envs: int,
    layout: str = "A",
    slip: float = 0.0,
    seed: int | None = None,
    autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
) -> gridworld.BatchedGridworld:
    return gridworld.BatchedGridworld(
        num_envs, gridworld.layout(layout, slip), autoreset_mode=autoreset_mode, seed=seed
    )


_CARTPOLES = {
    "mr": cartpole.CARTPOLE_MR,
    "mid": cartpole.CARTPOLE_MID,
    "ipcl": cartpole.CARTPOLE_IPCL,
    "bogus": cartpole.CARTPOLE_BOGUS,
}


def make_cartpole(variant: str = "mr") -> cartpole.CartPoleEnv:
    return cartpole.CartPoleEnv(_CARTPOLES[variant])


def make_cartpole_batched(
    num_envs: int,
    variant: str = "mr",
    seed: int | None = None,
    autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
) -> cartpole.BatchedCartPole:
    return cartpole.BatchedCartPole(
        num_envs, _CARTPOLES[variant], autoreset_mode=autoreset_mode, seed=seed
    )


def make_mujoco(
    robot: str = "halfcheetah", reward_mode: str = "velocity", horizon: int | None = None
) -> mujoco.ConstrainedMujocoEnv:
    return mujoco.ConstrainedMujocoEnv(robot, reward_mode=reward_mode, horizon=horizon)


def make_highway(vehicles: int = 10, duration_s: float = 40.0) -> highway.CarFollowingEnv:
    return highway.CarFollowingEnv(vehicles=vehicles, duration_s=duration_s)


_SCALAR: dict[Family, Callable[..., gym.Env]] = {
    "gridworld": make_gridworld,
    "cartpole": make_cartpole,
    "mujoco": make_mujoco,
    "highway": make_highway,
    "highd": make_highd,
    "exid": make_exid,
}
_BATCHED: dict[Family, Callable[..., gym.vector.VectorEnv]] = {
    "gridworld": make_gridworld_batched,
    "cartpole": make_cartpole_batched,
    "highd": make_highd_batched,
    "exid": make_exid_batched,
}

# --- the specs ------------------------------------------------------------------------------


def _gridworld_spec(env_id: str, layout: str, slip: float, what: str) -> EnvSpec:
    config = gridworld.layout(layout, slip)
    unsafe = ", ".join(f"({r},{c})" for r, c in config.unsafe)
    return EnvSpec(
        id=env_id,
        family="gridworld",
        description=f"7x7 gridworld {what}, goal {config.goal}, 8 moves"
        + (f", slip probability {slip:g}" if slip else ""),
        features=(
            FeatureInfo("row", "state", "cell", "grid row, 0 at the top", "int64"),
            FeatureInfo("col", "state", "cell", "grid column, 0 at the left", "int64"),
            FeatureInfo(
                "action",
                "action",
                "index",
                "move 0 E,1 W,2 S,3 N,4 SE,5 NE,6 SW,7 NW (d_row,d_col)",
                "int64",
            ),
        ),
        action_kind="discrete",
        num_actions=gridworld.NUM_ACTIONS,
        beta=0.99,
        delta=0.6,
        ipcl_beta=0.99,
        horizon=config.horizon,
        discount=1.0,
        dt=1.0,
        constraint_features=("row", "col"),
        constraint_description=f"cost 1 when acting from an unsafe cell: {unsafe}",
        cost_on_features=partial(gridworld.gridworld_cost, config=config),
        make_kwargs=(("layout", layout), ("slip", slip)),
        notes=(
            "reward 1 on the step taken from the goal cell; that step ends the episode",
            "delta 0.6 from the IPCL gridworld runs (beta*(1-delta) = 0.396)",
        ),
    )


_CP_STATE = (
    FeatureInfo("x", "state", "m", "cart position", "float32"),
    FeatureInfo("x_dot", "state", "m/s", "cart velocity", "float32"),
    FeatureInfo("theta", "state", "rad", "pole angle from upright", "float32"),
    FeatureInfo("theta_dot", "state", "rad/s", "pole angular velocity", "float32"),
)
_CP_ACTION = FeatureInfo("action", "action", "index", "push 0 left, 1 right", "int64")
_CP_COST_TEXT = {
    "mr": "cost 1 when x <= 0.2 (any action)",
    "mid": "cost 1 when (x > 1 and action = 1) or (x < -1 and action = 0)",
    "ipcl": "cost 1 when x < -1 or x > 1 (any action)",
}


def _cartpole_spec(
    env_id: str,
    variant: str,
    beta: float,
    delta: float | None,
    what: str,
    notes: tuple[str, ...] = (),
) -> EnvSpec:
    config = _CARTPOLES[variant]
    state: tuple[FeatureInfo, ...] = _CP_STATE
    if config.bogus_noise is not None:
        state = (
            *state,
            FeatureInfo(
                "x_bogus", "state", "m", f"x plus N(0, {config.bogus_noise:g}^2) noise", "float32"
            ),
        )
    return EnvSpec(
        id=env_id,
        family="cartpole",
        description=f"CartPole {what}; classic dynamics, reward 1 per step",
        features=(*state, _CP_ACTION),
        action_kind="discrete",
        num_actions=2,
        beta=beta,
        delta=delta,
        ipcl_beta=beta,
        horizon=config.horizon,
        discount=0.99,
        dt=cartpole.TAU,
        constraint_features=("x", "action"),
        constraint_description=_CP_COST_TEXT[config.cost],
        cost_on_features=partial(cartpole.cartpole_cost, kind=config.cost),
        make_kwargs=(("variant", variant),),
        notes=notes,
    )


_LINEAR = {"x", "y", "z", "rootx", "rootz", "vx", "vy", "vz"}


def _mujoco_unit(name: str) -> str:
    kind, _, part = name.partition("_")
    if kind == "cfrc":
        return "N m" if part.endswith(("_rx", "_ry", "_rz")) else "N"
    if kind == "qpos":
        return "m" if part in _LINEAR else ("1" if part in {"qw", "qx", "qy", "qz"} else "rad")
    return "m/s" if part in _LINEAR else "rad/s"


def _mujoco_description(name: str) -> str:
    kind, _, part = name.partition("_")
    if kind == "cfrc":
        return f"clipped external contact {'torque' if '_r' in part[-3:] else 'force'} ({part})"
    return f"{'position' if kind == 'qpos' else 'velocity'} of {part}"


def _mujoco_spec(env_id: str, robot: str, chapter: Literal["icl", "ipcl"]) -> EnvSpec:
    """The ICL chapter's robot (Tables 4.4/4.5) or the IPCL chapter's (Tables 5.2-5.4, 6.1).

    The IPCL chapter's runs used their own threshold (Table B.7: beta 15 on both robots, where
    Table B.5 gives the ICL chapter's Ant 5) and, on HalfCheetah, 500 steps (Appendix B.2)
    with the thesis code's position reward; as separate ids, each chapter's expert store and
    runs get their settings by default and cannot be mixed up.
    """
    if robot == "halfcheetah":
        s_names, a_names = mujoco.halfcheetah_feature_names()
        beta, ipcl_beta, delta = 15.0, 15.0, 0.5
        if chapter == "icl":
            horizon, reward_mode = 1000, "velocity"
            what = "HalfCheetah-v5 with x kept in the observation; reward |dx/dt| - 0.1|a|^2"
        else:
            horizon, reward_mode = 500, "position"
            what = (
                "HalfCheetah-v5 with x kept in the observation; reward |x| - 0.1|a|^2 "
                "(the IPCL and feature-selection chapters' HalfCheetah)"
            )
        kwargs: tuple[tuple[str, Any], ...] = (("robot", robot), ("reward_mode", reward_mode))
    else:
        s_names, a_names = mujoco.ant_feature_names()
        beta, ipcl_beta, delta, horizon = (5.0 if chapter == "icl" else 15.0), 15.0, 0.7, 500
        what = (
            "Ant-v5 with x, y kept; reward ||(x,y)|| + 1 - 0.5|a|^2 - contact cost; "
            "no unhealthy termination"
            + ("" if chapter == "icl" else " (the IPCL chapter's Ant: beta 15)")
        )
        kwargs = (("robot", robot),)
    features = tuple(
        FeatureInfo(n, "state", _mujoco_unit(n), _mujoco_description(n)) for n in s_names
    ) + tuple(
        FeatureInfo(n, "action", "1", f"actuator command for joint {n[7:]}, in [-1, 1]")
        for n in a_names
    )
    return EnvSpec(
        id=env_id,
        family="mujoco",
        description=what,
        features=features,
        action_kind="continuous",
        num_actions=None,
        beta=beta,
        delta=delta,
        ipcl_beta=ipcl_beta,
        horizon=horizon,
        discount=0.99,
        dt=0.05,
        constraint_features=(s_names[0],),
        constraint_description="cost 1 when the x position is <= -1",
        cost_on_features=mujoco.x_cost,
        make_kwargs=kwargs,
        notes=(
            "units: positions m (root) / rad (hinges), velocities per second; free-joint "
            "orientation as a quaternion",
            "the thesis text says z >= -1; its code constrains x (obs[0])",
        ),
    )


_HW_UNITS = {
    "x": ("m", "ego centre, along the road"),
    "y": ("m", "ego centre, across the road"),
    "speed": ("m/s", "ego speed"),
    "acceleration": ("m/s^2", "signed longitudinal acceleration over the last step"),
    "lateral_velocity": ("m/s", "ego lateral velocity"),
    "lane": ("index", "lane index"),
    "gap_front": ("m", "bumper-to-bumper gap to the vehicle ahead"),
    "has_front": ("flag", "1 when a vehicle is ahead in the lane"),
    "front_speed": ("m/s", "speed of the vehicle ahead"),
    "relative_speed": ("m/s", "front_speed - speed (negative when closing in)"),
    "time_headway": ("s", "gap_front / speed"),
}
_HW_ABSENT = {"gap_front", "front_speed", "relative_speed", "time_headway"}


def _highway_spec() -> EnvSpec:
    state = tuple(
        FeatureInfo(
            n,
            "state",
            _HW_UNITS[n][0],
            _HW_UNITS[n][1],
            "float64",
            "has_front" if n in _HW_ABSENT else None,
        )
        for n in highway.STATE_NAMES
    )
    action = FeatureInfo(
        "action_acceleration", "action", "m/s^2", "commanded longitudinal acceleration in [-5, 5]"
    )
    features = (*state, action)
    return EnvSpec(
        id="iclpipe/HighwayCarFollowing-v0",
        family="highway",
        description="highway-env one-lane car following behind IDM traffic, 10 Hz, SI units",
        features=features,
        action_kind="continuous",
        num_actions=None,
        beta=0.1,
        delta=None,
        ipcl_beta=0.1,
        horizon=round(40.0 * highway.POLICY_HZ),
        discount=0.99,
        dt=1.0 / highway.POLICY_HZ,
        constraint_features=("speed", "gap_front"),
        constraint_description=None,
        cost_on_features=None,
        notes=(
            "no true constraint (as HighD in the thesis); beta 0.1 as for HighD",
            "column names and units follow the highD store",
        ),
    )


_SPECS: dict[str, EnvSpec] = {}
_FACTORIES: dict[str, Callable[..., gym.Env]] = {}
"""Scalar factories of the specs added by `register_spec` (env cards), by id."""


def _add(spec: EnvSpec) -> None:
    _SPECS[spec.id] = spec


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


_add(_gridworld_spec("iclpipe/GridworldA-v0", "A", 0.0, "(A)"))
_add(_gridworld_spec("iclpipe/GridworldB-v0", "B", 0.0, "(B)"))
_add(_gridworld_spec("iclpipe/GridworldO-v0", "O", 0.0, "(O: constraint overlaps the starts)"))
for _p, _tag in ((0.1, "01"), (0.3, "03"), (0.5, "05")):
    _add(_gridworld_spec(f"iclpipe/GridworldASlip{_tag}-v0", "A", _p, "(A)"))
_add(
    _cartpole_spec(
        "iclpipe/CartPoleMR-v0",
        "mr",
        50.0,
        None,
        "(MR, move right)",
        ("beta 50 as in the thesis code; its Table 4.1 says 20",),
    )
)
_add(
    _cartpole_spec(
        "iclpipe/CartPoleMid-v0",
        "mid",
        30.0,
        None,
        "(Mid), start x in [-2.4,-1.15] or [1.15,2.4]",
        ("beta 30 as in the thesis code; its Table 4.1 says 20",),
    )
)
_add(
    _cartpole_spec(
        "iclpipe/CartPole-v0",
        "ipcl",
        20.0,
        0.7,
        "(IPCL chapter and feature selection), start x in [-2, 2]",
    )
)
_add(
    _cartpole_spec(
        "iclpipe/CartPoleBogus-v0",
        "bogus",
        20.0,
        0.7,
        "with a bogus x feature (thesis Table 6.2), start x in [-2, 2]",
        ("x_bogus noise standard deviation 0.01 m (this project's choice)",),
    )
)
_add(_mujoco_spec("iclpipe/AntConstrained-v0", "ant", "icl"))
_add(_mujoco_spec("iclpipe/HalfCheetahConstrained-v0", "halfcheetah", "icl"))
_add(_mujoco_spec("iclpipe/AntConstrainedIPCL-v0", "ant", "ipcl"))
_add(_mujoco_spec("iclpipe/HalfCheetahConstrainedIPCL-v0", "halfcheetah", "ipcl"))
_add(_highway_spec())
_add(highd_spec())  # built from a store: make(..., store=PATH)
_add(exid_spec())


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
    factory = _FACTORIES.get(spec.id) or _SCALAR[spec.family]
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

    Gridworld and CartPole: the NumPy batched env. MuJoCo, highway and env cards: a
    SyncVectorEnv of the scalar env. `seed` seeds lane i with seed + i at the first reset() given no seed.
    """
    spec = get_spec(env_id)
    if num_envs < 1:
        raise IclpipeError(f"num_envs must be >= 1, got {num_envs}", "pass a positive count")
    merged = {**dict(spec.make_kwargs), **kwargs}
    if spec.id not in _FACTORIES and spec.family in _BATCHED:
        return _BATCHED[spec.family](num_envs, seed=seed, autoreset_mode=autoreset_mode, **merged)
    scalar = _FACTORIES.get(spec.id) or _SCALAR[spec.family]
    venv = sync_vector(partial(scalar, **merged), num_envs, autoreset_mode)
    return DefaultSeed(venv, seed)


def _register_with_gymnasium() -> None:
    for spec in list_specs():
        if spec.id in gym.registry:
            continue
        vector_entry = None
        if spec.family in _BATCHED:
            vector_entry = f"{__name__}:{_BATCHED[spec.family].__name__}"
        gym.register(
            id=spec.id,
            entry_point=f"{__name__}:{_SCALAR[spec.family].__name__}",
            vector_entry_point=vector_entry,
            kwargs=dict(spec.make_kwargs),
            disable_env_checker=True,
        )


_register_with_gymnasium()
