"""`iclpipe/ExiDLaneChange-v0`: a lane change on an exiD recording, built from an exiD store.

One episode per recorded lane change (`iclpipe ingest exid` writes one store episode each) that
starts at most `max_start_distance` m (6 m, as in the thesis code) from the target-lane
centreline; the others are dropped. The ego starts at the recorded start and follows the
recorded longitudinal motion step by step (speed, and the gaps to the lead and rear vehicles of
the target lane, which depend only on the longitudinal positions); it chooses its lateral
velocity. The store holds the lane-changing vehicles only, so the traffic is not replayed:
`lead_gap`, `rear_gap` and `lateral_overlap` follow the recording.

Dynamics, with dt the store's time step: d' = d + v dt with v = clip(action, -3, 3) m/s, where
d is `target_lane_distance` (signed, positive left of the target centreline) and v the lateral
velocity (positive to the left). The store's `action_lateral_velocity` is the next frame's
lateral velocity, so replaying it moves the ego as recorded up to the Euler step.

Observation columns (STATE_NAMES): target_lane_distance (m), lead_gap, rear_gap (m, bumper gaps
along the target lane; 200 m when absent), lateral_overlap (1 when a vehicle is alongside in the
target lane), has_lead, has_rear (1/0), lateral_velocity (m/s, the last action), speed (m/s).

The observation space has finite bounds (from the store and the action range), so policies
scale their inputs; unscaled 200 m gaps would saturate a tanh policy's first layer.

Reward (the thesis code's): 1 - |d'|/10 while |d'| < 10 m, else 0, every step. Termination: |d'|
exceeds `max_distance` (10 m: the ego drove away from the target lane). Truncation: the recorded
longitudinal motion ends, or `max_steps`. No true constraint: info carries no "cost".
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import polars as pl
from gymnasium.vector import AutoresetMode

from iclpipe.envs.highway import GAP_ABSENT
from iclpipe.envs.store_replay import (
    BatchedReplayEnv,
    ReplayFamily,
    ScalarReplayEnv,
    cached,
    open_store,
    select_episodes,
    store_dt,
)
from iclpipe.errors import IclpipeError

ENV_ID = "iclpipe/ExiDLaneChange-v0"
LATERAL_RANGE = (-3.0, 3.0)
DEFAULT_DT = 0.04
"""exiD's 25 Hz; the spec's dt when no store is given."""
REWARD_RADIUS = 10.0
STATE_NAMES = (
    "target_lane_distance",
    "lead_gap",
    "rear_gap",
    "lateral_overlap",
    "has_lead",
    "has_rear",
    "lateral_velocity",
    "speed",
)
ACTION_NAMES = ("action_lateral_velocity",)
_STORE_FEATURES = (
    "target_lane_distance",
    "lateral_velocity",
    "speed",
    "lead_gap",
    "has_lead",
    "rear_gap",
    "has_rear",
    "lateral_overlap",
    "action_lateral_velocity",
)
_EPISODE_COLUMNS = ("recording_id",)
_COL = {n: i for i, n in enumerate(STATE_NAMES)}


@dataclass(frozen=True)
class ExiDEnvParams:
    """What the ExiD lane-change env is built from (keyword arguments of gymnasium.make)."""

    store: str
    """Path of an exiD trajectory store (`iclpipe ingest exid`)."""
    recordings: tuple[int, ...] | None = None
    """Recording ids whose lane changes are episodes (None = all in the store)."""
    max_start_distance: float = 6.0
    """Lane changes starting farther (m) from the target centreline are dropped."""
    max_distance: float = 10.0
    """The episode ends (terminated) when the ego gets farther than this (m) from the target."""
    max_steps: int = 1000
    min_steps: int = 2
    """Usable lane changes have at least this many recorded steps."""

    def __post_init__(self) -> None:
        checks = [
            (
                self.max_start_distance > 0,
                f"max_start_distance={self.max_start_distance}",
                "use a distance > 0 m",
            ),
            (self.max_distance > 0, f"max_distance={self.max_distance}", "use a distance > 0 m"),
            (self.max_steps >= 1, f"max_steps={self.max_steps}", "use 1 or more steps"),
            (self.min_steps >= 2, f"min_steps={self.min_steps}", "use 2 or more steps"),
        ]
        for ok, what, fix in checks:
            if not ok:
                raise IclpipeError(f"{ENV_ID}: {what}", fix)


@dataclass(frozen=True)
class LaneChanges:
    """The usable lane changes of a store; row arrays hold ego e's steps at row0[e] + k."""

    dt: float
    ego_episode: np.ndarray
    ego_row0: np.ndarray
    ego_n: np.ndarray
    distance: np.ndarray
    lateral: np.ndarray
    speed: np.ndarray
    lead_gap: np.ndarray
    rear_gap: np.ndarray
    has_lead: np.ndarray
    has_rear: np.ndarray
    overlap: np.ndarray


def _load(p: ExiDEnvParams) -> LaneChanges:
    store = open_store(p.store, "exid", _STORE_FEATURES, _EPISODE_COLUMNS, ENV_ID)
    eps = select_episodes(store, p.recordings, ENV_ID)
    cols = ["episode", "step", "t", *_STORE_FEATURES]
    lf = store.scan_steps(None if p.recordings is None else eps["episode"].to_list(), cols)
    steps = lf.sort("episode", "step").collect()
    ep = steps["episode"].to_numpy()
    if ep.size == 0:
        raise IclpipeError(
            f"{ENV_ID}: store {store.path} holds no lane change of the chosen recordings",
            "ingest exiD recordings whose tracks change lanes between adjacent lanes",
        )
    dt = store_dt(ep, steps["t"].to_numpy(), store.path)
    first = np.flatnonzero(np.concatenate([[True], ep[1:] != ep[:-1]]))
    n_rows = np.diff(np.append(first, ep.size))
    dist = steps["target_lane_distance"].to_numpy().astype(np.float64)
    usable = (np.abs(dist[first]) <= p.max_start_distance) & (n_rows >= p.min_steps)
    if not usable.any():
        raise IclpipeError(
            f"{ENV_ID}: none of the {first.size} lane changes in the chosen recordings of "
            f"{store.path} starts within {p.max_start_distance:g} m of the target lane with at "
            f"least {p.min_steps} steps",
            "choose other recordings, or raise max_start_distance",
        )

    def gap(name: str) -> np.ndarray:
        return steps[name].fill_null(GAP_ABSENT).to_numpy().astype(np.float64)

    def flag(name: str) -> np.ndarray:
        return steps[name].cast(pl.Float64).to_numpy()

    return LaneChanges(
        dt=dt,
        ego_episode=ep[first][usable],
        ego_row0=first[usable],
        ego_n=n_rows[usable],
        distance=dist,
        lateral=steps["lateral_velocity"].to_numpy().astype(np.float64),
        speed=steps["speed"].to_numpy().astype(np.float64),
        lead_gap=gap("lead_gap"),
        rear_gap=gap("rear_gap"),
        has_lead=flag("has_lead"),
        has_rear=flag("has_rear"),
        overlap=flag("lateral_overlap"),
    )


def load_lane_changes(p: ExiDEnvParams) -> LaneChanges:
    """The usable lane changes of p.store (cached per store version and parameters)."""
    return cached(("exid", p), p.store, lambda: _load(p))


class ExiDCore:
    """`n` egos each in one recorded lane change (see the module docstring)."""

    def __init__(self, data: LaneChanges, params: ExiDEnvParams, n: int) -> None:
        self.data = data
        self.p = params
        self.n = n
        self.n_egos = int(data.ego_episode.size)
        self.obs_dim = len(STATE_NAMES)
        self.act_dim = 1
        self.act_low = np.array([LATERAL_RANGE[0]])
        self.act_high = np.array([LATERAL_RANGE[1]])
        self._index = {int(e): i for i, e in enumerate(data.ego_episode)}
        self.ego = np.zeros(n, dtype=np.int64)
        self.k = np.zeros(n, dtype=np.int64)
        self.d = np.zeros(n)
        self.v = np.zeros(n)

    def obs_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Finite (low, high) of every observation column, so that policies can scale their
        inputs (gaps reach 200 m, flags are 0/1)."""
        data = self.data
        reach = max(self.p.max_distance, self.p.max_start_distance) + LATERAL_RANGE[1] * data.dt
        rows = {
            # d integrates actions of at most 3 m/s and ends once farther than max_distance.
            "target_lane_distance": (-reach, reach),
            "lead_gap": (
                min(0.0, float(data.lead_gap.min())),
                max(GAP_ABSENT, float(data.lead_gap.max())),
            ),
            "rear_gap": (
                min(0.0, float(data.rear_gap.min())),
                max(GAP_ABSENT, float(data.rear_gap.max())),
            ),
            # The first step shows the recorded lateral velocity, later ones the clipped action.
            "lateral_velocity": (
                min(LATERAL_RANGE[0], float(data.lateral.min())),
                max(LATERAL_RANGE[1], float(data.lateral.max())),
            ),
            "speed": (min(0.0, float(data.speed.min())), float(data.speed.max())),
        }
        low = np.zeros(len(STATE_NAMES))
        high = np.ones(len(STATE_NAMES))
        for name, (lo, hi) in rows.items():
            low[_COL[name]], high[_COL[name]] = lo, max(hi, lo + 1e-6)
        return low, high

    def ego_index(self, episode: int) -> int:
        if episode not in self._index:
            raise IclpipeError(
                f"{ENV_ID}: store episode {episode} is not a usable lane change of the chosen "
                "recordings",
                f"use one of the {self.n_egos} usable episodes (e.g. "
                f"{', '.join(map(str, list(self._index)[:5]))})",
            )
        return self._index[episode]

    def start(self, lanes: np.ndarray, egos: np.ndarray) -> None:
        r = self.data.ego_row0[egos]
        self.ego[lanes] = egos
        self.k[lanes] = 0
        self.d[lanes] = self.data.distance[r]
        self.v[lanes] = self.data.lateral[r]

    def observe(self) -> np.ndarray:
        data = self.data
        r = data.ego_row0[self.ego] + np.minimum(self.k, data.ego_n[self.ego] - 1)
        obs = np.empty((self.n, len(STATE_NAMES)))
        obs[:, _COL["target_lane_distance"]] = self.d
        obs[:, _COL["lead_gap"]] = data.lead_gap[r]
        obs[:, _COL["rear_gap"]] = data.rear_gap[r]
        obs[:, _COL["lateral_overlap"]] = data.overlap[r]
        obs[:, _COL["has_lead"]] = data.has_lead[r]
        obs[:, _COL["has_rear"]] = data.has_rear[r]
        obs[:, _COL["lateral_velocity"]] = self.v
        obs[:, _COL["speed"]] = data.speed[r]
        return obs

    def advance(
        self, actions: np.ndarray, live: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        v = np.clip(actions[:, 0], LATERAL_RANGE[0], LATERAL_RANGE[1])
        self.d = np.where(live, self.d + v * self.data.dt, self.d)
        self.v = np.where(live, v, self.v)
        self.k = np.where(live, self.k + 1, self.k)
        obs = self.observe()
        dist = np.abs(self.d)
        reward = np.where(dist < REWARD_RADIUS, 1.0 - dist / REWARD_RADIUS, 0.0)
        terminated = dist > self.p.max_distance
        ended = (self.k >= self.data.ego_n[self.ego] - 1) | (self.k >= self.p.max_steps)
        return obs, reward, terminated, ~terminated & ended


_FIELDS = "store, recordings, max_start_distance, max_distance, max_steps, min_steps"
_FAMILY = ReplayFamily(ENV_ID, ExiDEnvParams, load_lane_changes, ExiDCore, "exiD", _FIELDS, ())


def make_exid(
    store: Any = None, recordings: Any = None, seed: int | None = None, **options: Any
) -> ScalarReplayEnv:
    """The scalar env (Gymnasium entry point); `seed` seeds the first reset given no seed."""
    return _FAMILY.make(store, recordings, seed, options)


def make_exid_batched(
    num_envs: int,
    store: Any = None,
    recordings: Any = None,
    seed: int | None = None,
    autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
    **options: Any,
) -> BatchedReplayEnv:
    """`num_envs` egos stepped together; lane i agrees exactly with make_exid(seed=seed + i)."""
    return _FAMILY.make_batched(num_envs, store, recordings, seed, autoreset_mode, options)
