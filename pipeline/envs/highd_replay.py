"""`iclpipe/HighDCarFollowing-v0`: car following on a highD recording, built from a highD store.

One episode per usable ego track (a track that starts within `start_margin` m of the section
start, so it crosses the whole section, and lasts at least `min_steps` steps). Every other
vehicle of the ego's recording and carriageway replays its recorded track frame by frame at the
data's rate (25 Hz for highD); they do not react to the ego. The ego's lateral motion (y, lane,
lateral velocity) follows its own recording by time step; only its longitudinal motion is
controlled. (The thesis's ego also had its steering zeroed; steering control is not offered.)

Dynamics, with dt the store's time step: the action is the ego's acceleration of the next frame,
exactly what the store's `action_acceleration` records, so motion from t to t+1 uses the current
acceleration: v' = clip(v + a dt, 0, 70), x' = x + v dt + a dt^2 / 2 (or the stopping distance
when v reaches 0 within the step), a' = clip(action, -5, 5). Replaying the recorded actions
therefore reproduces the recorded speed and gap up to the files' 2-decimal rounding.

Observation columns (STATE_NAMES; the store's names, SI units): x, y (m, ego centre), speed
(m/s, hypot of longitudinal and lateral velocity, as the store), acceleration (m/s^2, signed),
lateral_velocity (m/s), lane (the store's lane index), gap_front (m, bumper to bumper to the
nearest vehicle ahead in the ego's lane, seen up to SENSING_RANGE = 200 m), has_front,
front_speed, relative_speed, time_headway, time_to_collision, and the predicates stopped,
collision, off_road, near_goal, time_limit (1/0). Where no vehicle is ahead within the range the
observation carries the highway env's sentinels (gap_front 200 m, front_speed = speed,
relative_speed 0, time_headway 100 s; time_to_collision 100 s also when not closing in);
`has_front` says which rows these are and a store should write them as null. The range makes
the sentinel the largest gap there is: a vehicle 300 m ahead would otherwise read farther
away than none at all (stores hold gaps of several hundred metres), and a learned
constraint's input scaling would stretch over gaps no driver reacts to. The observation space
has finite bounds (from the store: the section, the lanes; speed at most 70 m/s), so policies
scale their inputs.

Reward: progress along the section, dx / (section end - ego start x), so a whole crossing pays
about 1; a collision (or leaving the road) also forfeits the progress not made, -(section end -
x) / (section end - ego start x), as the thesis code's terminal reward -distance to goal /
section length did. Without that a crash costs only the rest of the episode, and driving into
the car ahead can earn more discounted progress than keeping a gap (CHANGELOG.md).
Termination: collision (the ego's body overlaps a replayed vehicle in its lane), off road
(behind the section start or outside the carriageway's lanes; with the recorded lateral motion
this cannot happen, the predicate keeps the thesis's state layout), or reaching the section end
(the farthest recorded centre x). Truncation: `max_steps` steps or the end of the recording
(time_limit). No true constraint: info carries no "cost".
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import polars as pl
from gymnasium.vector import AutoresetMode

from iclpipe.envs.highway import GAP_ABSENT, THW_ABSENT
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

ENV_ID = "iclpipe/HighDCarFollowing-v0"
ACCEL_RANGE = (-5.0, 5.0)
TTC_ABSENT = 100.0
STOP_SPEED = 0.1
"""Below this speed (m/s) the ego counts as stopped."""
SENSING_RANGE = GAP_ABSENT
"""A vehicle ahead is seen up to this gap (m); farther ones read as none (gap = the range)."""
SPEED_MAX = 70.0
"""The ego's longitudinal speed is capped here (252 km/h, above any highD track), so the
observation space has finite bounds."""
DEFAULT_DT = 0.04
"""highD's 25 Hz; the spec's dt when no store is given (a store's own step wins)."""
STATE_NAMES = (
    "x",
    "y",
    "speed",
    "acceleration",
    "lateral_velocity",
    "lane",
    "gap_front",
    "has_front",
    "front_speed",
    "relative_speed",
    "time_headway",
    "time_to_collision",
    "stopped",
    "collision",
    "off_road",
    "near_goal",
    "time_limit",
)
ACTION_NAMES = ("action_acceleration",)
_STORE_FEATURES = (
    "x",
    "y",
    "speed",
    "acceleration",
    "lateral_velocity",
    "lane",
    "frame",
    "action_acceleration",
)
_EPISODE_COLUMNS = ("recording_id", "driving_direction", "class")
_COL = {n: i for i, n in enumerate(STATE_NAMES)}


@dataclass(frozen=True)
class HighDEnvParams:
    """What the HighD car-following env is built from (keyword arguments of gymnasium.make)."""

    store: str
    """Path of a highD trajectory store (`iclpipe ingest highd`)."""
    recordings: tuple[int, ...] | None = None
    """Recording ids whose tracks are egos (None = all in the store)."""
    max_steps: int = 1000
    """Time limit in steps (40 s at 25 Hz)."""
    start_margin: float = 25.0
    """Usable egos start within this distance (m) of the section start."""
    min_steps: int = 25
    """Usable egos have at least this many recorded steps."""
    near_goal_distance: float = 50.0
    """near_goal is 1 within this distance (m) of the section end."""
    classes: tuple[str, ...] = ("car", "truck")
    """Vehicle classes that may be the ego (all vehicles replay as traffic)."""

    def __post_init__(self) -> None:
        checks = [
            (self.max_steps >= 1, f"max_steps={self.max_steps}", "use 1 or more steps"),
            (self.min_steps >= 1, f"min_steps={self.min_steps}", "use 1 or more steps"),
            (self.start_margin >= 0, f"start_margin={self.start_margin}", "use a distance >= 0 m"),
            (
                self.near_goal_distance >= 0,
                f"near_goal_distance={self.near_goal_distance}",
                "use a distance >= 0 m",
            ),
            (bool(self.classes), "classes is empty", "name at least one class, e.g. car"),
        ]
        for ok, what, fix in checks:
            if not ok:
                raise IclpipeError(f"{ENV_ID}: {what}", fix)


@dataclass(frozen=True)
class HighDTraffic:
    """One store's recorded traffic, indexed for fast look-ups (all arrays NumPy).

    Groups g are (recording, driving direction) carriageways. Replayed vehicles: rows sorted by
    key = key_offset[g] + (frame - frame_min[g]) * n_lanes[g] + (lane - lane_min[g]), then x;
    the vehicles in lane l at frame f are one contiguous run. Each track gets one extrapolated
    row for its final frame (the store drops it, having no next action). Egos: usable episodes,
    with their recorded rows at ego_row0[e] .. ego_row0[e] + ego_n[e] - 1 of the row arrays.
    """

    dt: float
    keys: np.ndarray
    veh_x: np.ndarray
    veh_length: np.ndarray
    veh_speed: np.ndarray
    """Longitudinal speed (m/s) of the replayed rows."""
    veh_episode: np.ndarray
    max_run: int
    """Most vehicles in one lane at one frame (the width of the candidate window)."""
    key_offset: np.ndarray
    frame_min: np.ndarray
    frame_max: np.ndarray
    lane_min: np.ndarray
    n_lanes: np.ndarray
    x_start: np.ndarray
    x_end: np.ndarray
    ego_episode: np.ndarray
    ego_group: np.ndarray
    ego_row0: np.ndarray
    ego_n: np.ndarray
    ego_frame0: np.ndarray
    ego_length: np.ndarray
    row_x: np.ndarray
    row_y: np.ndarray
    row_speed: np.ndarray
    """Longitudinal speed of the ego rows."""
    row_lateral: np.ndarray
    row_acceleration: np.ndarray
    row_lane: np.ndarray


def _load(p: HighDEnvParams) -> HighDTraffic:
    store = open_store(p.store, "highd", _STORE_FEATURES, _EPISODE_COLUMNS, ENV_ID)
    eps = select_episodes(store, p.recordings, ENV_ID)
    carriageways = (
        eps.select("recording_id", "driving_direction")
        .unique()
        .sort("recording_id", "driving_direction")
        .with_row_index("g")
        .with_columns(pl.col("g").cast(pl.Int64))
    )
    eps = eps.join(
        carriageways, on=["recording_id", "driving_direction"], how="left", maintain_order="left"
    )
    cols = ["episode", "step", "t", *_STORE_FEATURES]
    # Vehicle length: an episode column in current stores, a per-step context column in older.
    per_episode = "vehicle_length" in eps.columns
    if not per_episode:
        if "length" not in store.feature_names():
            raise IclpipeError(
                f"store {store.path} has no vehicle length (episodes.vehicle_length)",
                "re-create it with `iclpipe ingest highd` from this iclpipe version",
            )
        cols.append("length")
    lf = store.scan_steps(None if p.recordings is None else eps["episode"].to_list(), cols)
    ep_cols = ["episode", "g", *(["vehicle_length"] if per_episode else [])]
    steps = (
        lf.sort("episode", "step")
        .collect()
        .join(eps.select(ep_cols), on="episode", how="inner", maintain_order="left")
    )
    if per_episode:
        steps = steps.rename({"vehicle_length": "length"})
    ep = steps["episode"].to_numpy()
    dt = store_dt(ep, steps["t"].to_numpy(), store.path)
    x = steps["x"].to_numpy().astype(np.float64)
    speed = steps["speed"].to_numpy().astype(np.float64)
    lat = steps["lateral_velocity"].to_numpy().astype(np.float64)
    acc = steps["acceleration"].to_numpy().astype(np.float64)
    v_lon = np.sqrt(np.maximum(speed * speed - lat * lat, 0.0))
    lane = steps["lane"].to_numpy().astype(np.int64)
    length = steps["length"].to_numpy().astype(np.float64)
    frame = steps["frame"].to_numpy().astype(np.int64)
    g = steps["g"].to_numpy()
    # The dropped final frame of each track, extrapolated as the ego dynamics would move it.
    last = np.flatnonzero(np.append(ep[1:] != ep[:-1], True))
    x_fin = x[last] + v_lon[last] * dt + 0.5 * acc[last] * dt * dt
    r_x = np.concatenate([x, x_fin])
    r_len = np.concatenate([length, length[last]])
    r_v = np.concatenate([v_lon, np.maximum(v_lon[last] + acc[last] * dt, 0.0)])
    r_ep = np.concatenate([ep, ep[last]])
    r_frame = np.concatenate([frame, frame[last] + 1])
    r_lane = np.concatenate([lane, lane[last]])
    r_g = np.concatenate([g, g[last]])
    n_groups = carriageways.height
    f_min = np.full(n_groups, np.iinfo(np.int64).max)
    f_max = np.full(n_groups, np.iinfo(np.int64).min)
    l_min = f_min.copy()
    l_max = f_max.copy()
    np.minimum.at(f_min, r_g, r_frame)
    np.maximum.at(f_max, r_g, r_frame)
    np.minimum.at(l_min, r_g, r_lane)
    np.maximum.at(l_max, r_g, r_lane)
    x_lo = np.full(n_groups, np.inf)
    x_hi = np.full(n_groups, -np.inf)
    np.minimum.at(x_lo, r_g, r_x)
    np.maximum.at(x_hi, r_g, r_x)
    n_lanes = l_max - l_min + 1
    sizes = (f_max - f_min + 1) * n_lanes
    key_off = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    key = key_off[r_g] + (r_frame - f_min[r_g]) * n_lanes[r_g] + (r_lane - l_min[r_g])
    order = np.lexsort((r_x, key))
    keys = key[order]
    runs = np.diff(np.flatnonzero(np.concatenate([[True], keys[1:] != keys[:-1], [True]])))

    first = np.flatnonzero(np.concatenate([[True], ep[1:] != ep[:-1]]))
    n_rows = np.diff(np.append(first, ep.size))
    meta = eps.select("episode", "class").join(
        pl.DataFrame({"episode": ep[first], "row0": first, "n": n_rows}),
        on="episode",
        how="inner",
        maintain_order="left",
    )
    row0 = meta["row0"].to_numpy()
    grp = g[row0]
    wanted = {c.lower() for c in p.classes}
    usable = (
        meta["class"].str.to_lowercase().is_in(list(wanted)).to_numpy()
        & (meta["n"].to_numpy() >= p.min_steps)
        & (x[row0] <= x_lo[grp] + p.start_margin)
    )
    _check_usable(p, eps, meta["episode"].to_numpy(), usable, store.path)
    e_row0 = row0[usable]
    return HighDTraffic(
        dt=dt,
        keys=keys,
        veh_x=r_x[order],
        veh_length=r_len[order],
        veh_speed=r_v[order],
        veh_episode=r_ep[order],
        max_run=int(runs.max()) if runs.size else 1,
        key_offset=key_off,
        frame_min=f_min,
        frame_max=f_max,
        lane_min=l_min,
        n_lanes=n_lanes,
        x_start=x_lo,
        x_end=x_hi,
        ego_episode=meta["episode"].to_numpy()[usable],
        ego_group=grp[usable],
        ego_row0=e_row0,
        ego_n=meta["n"].to_numpy()[usable],
        ego_frame0=frame[e_row0],
        ego_length=length[e_row0],
        row_x=x,
        row_y=steps["y"].to_numpy().astype(np.float64),
        row_speed=v_lon,
        row_lateral=lat,
        row_acceleration=acc,
        row_lane=lane,
    )


def _check_usable(
    p: HighDEnvParams, eps: pl.DataFrame, episode: np.ndarray, usable: np.ndarray, path: Any
) -> None:
    """IclpipeError when no ego is usable, or a recording named in p.recordings has none."""
    rec_of = dict(zip(eps["episode"].to_list(), eps["recording_id"].to_list(), strict=True))
    with_ego = {rec_of[int(e)] for e in episode[usable]}
    named = [] if p.recordings is None else [r for r in p.recordings if r not in with_ego]
    if usable.any() and not named:
        return
    which = f"recording(s) {', '.join(map(str, named))}" if named else f"store {path}"
    raise IclpipeError(
        f"{ENV_ID}: {which} has no usable ego track (one of classes {list(p.classes)}, starting "
        f"within {p.start_margin:g} m of the section start, at least {p.min_steps} steps)",
        "leave such recordings out of `recordings`, or relax start_margin / min_steps / classes",
    )


def load_traffic(p: HighDEnvParams) -> HighDTraffic:
    """The indexed traffic of p.store (cached per store version and parameters)."""
    return cached(("highd", p), p.store, lambda: _load(p))


class HighDCore:
    """`n` egos driving in their recordings (see the module docstring); arrays of n rows."""

    def __init__(self, traffic: HighDTraffic, params: HighDEnvParams, n: int) -> None:
        self.tr = traffic
        self.p = params
        self.n = n
        self.n_egos = int(traffic.ego_episode.size)
        self.obs_dim = len(STATE_NAMES)
        self.act_dim = 1
        self.act_low = np.array([ACCEL_RANGE[0]])
        self.act_high = np.array([ACCEL_RANGE[1]])
        self._index = {int(e): i for i, e in enumerate(traffic.ego_episode)}
        self.ego = np.zeros(n, dtype=np.int64)
        self.k = np.zeros(n, dtype=np.int64)
        self.x = np.zeros(n)
        self.v = np.zeros(n)
        self.a = np.zeros(n)
        self.x0 = np.zeros(n)

    def obs_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Finite (low, high) of every observation column, so that policies can scale their
        inputs (x spans hundreds of metres, predicates are 0/1)."""
        tr = self.tr
        low = np.zeros(len(STATE_NAMES))
        high = np.ones(len(STATE_NAMES))
        step = SPEED_MAX * tr.dt + ACCEL_RANGE[1] * tr.dt * tr.dt
        lat = float(np.max(np.abs(tr.row_lateral))) if tr.row_lateral.size else 0.0
        rows = {
            "x": (float(tr.x_start.min()) - step, float(tr.x_end.max()) + step),
            "y": (float(tr.row_y.min()), float(tr.row_y.max())),
            "speed": (0.0, float(np.hypot(SPEED_MAX, lat))),
            "acceleration": ACCEL_RANGE,
            "lateral_velocity": (-lat, lat),
            "lane": (float(tr.lane_min.min()), float((tr.lane_min + tr.n_lanes - 1).max())),
            # A collision step sees the ego overlapping the vehicle ahead: gap >= -its length.
            "gap_front": (-float(tr.veh_length.max() + tr.ego_length.max()), GAP_ABSENT),
            "front_speed": (0.0, max(SPEED_MAX, float(tr.veh_speed.max()))),
            "relative_speed": (-SPEED_MAX, max(SPEED_MAX, float(tr.veh_speed.max()))),
            "time_headway": (0.0, THW_ABSENT),
            "time_to_collision": (0.0, TTC_ABSENT),
        }
        for name, (lo, hi) in rows.items():
            low[_COL[name]], high[_COL[name]] = lo, max(hi, lo + 1e-6)
        return low, high

    def ego_index(self, episode: int) -> int:
        if episode not in self._index:
            raise IclpipeError(
                f"{ENV_ID}: store episode {episode} is not a usable ego of the chosen recordings",
                f"use one of the {self.n_egos} usable episodes (e.g. "
                f"{', '.join(map(str, list(self._index)[:5]))})",
            )
        return self._index[episode]

    def start(self, lanes: np.ndarray, egos: np.ndarray) -> None:
        tr = self.tr
        r = tr.ego_row0[egos]
        self.ego[lanes] = egos
        self.k[lanes] = 0
        self.x[lanes] = tr.row_x[r]
        self.v[lanes] = tr.row_speed[r]
        self.a[lanes] = tr.row_acceleration[r]
        self.x0[lanes] = tr.row_x[r]

    def observe(self) -> np.ndarray:
        tr, e, k = self.tr, self.ego, self.k
        g = tr.ego_group[e]
        frame = tr.ego_frame0[e] + k
        beyond = k >= tr.ego_n[e]
        r = tr.ego_row0[e] + np.minimum(k, tr.ego_n[e] - 1)
        lane = tr.row_lane[r]
        lateral = np.where(beyond, 0.0, tr.row_lateral[r])
        in_rec = frame <= tr.frame_max[g]
        key = tr.key_offset[g] + (frame - tr.frame_min[g]) * tr.n_lanes[g] + (lane - tr.lane_min[g])
        lo = np.searchsorted(tr.keys, key, side="left")
        hi = np.where(in_rec, np.searchsorted(tr.keys, key, side="right"), lo)
        idx = lo[:, None] + np.arange(tr.max_run)[None, :]
        valid = idx < hi[:, None]
        idx = np.minimum(idx, tr.keys.size - 1)
        valid &= tr.veh_episode[idx] != tr.ego_episode[e][:, None]
        dx = tr.veh_x[idx] - self.x[:, None]
        half = 0.5 * (tr.veh_length[idx] + tr.ego_length[e][:, None])
        collision = np.any(valid & (np.abs(dx) < half), axis=1)
        ahead = valid & (dx > 0.0)
        j = np.argmin(np.where(ahead, dx, np.inf), axis=1)
        rows = np.arange(self.n)
        nearest = dx[rows, j] - half[rows, j]
        # Vehicles beyond the sensing range read as none ahead, so that the "none ahead" gap value
        # (= the range) is never below a real one.
        has_front = ahead.any(axis=1) & (nearest <= SENSING_RANGE)
        gap = np.where(has_front, nearest, GAP_ABSENT)
        front_speed = np.where(has_front, tr.veh_speed[idx[rows, j]], self.v)
        v = self.v
        safe_v = np.maximum(v, 1e-9)
        thw = np.where(
            has_front & (gap > 0) & (v > 0), np.minimum(gap / safe_v, THW_ABSENT), THW_ABSENT
        )
        closing = v - front_speed
        ttc = np.where(
            has_front & (gap > 0) & (closing > 0),
            np.minimum(gap / np.maximum(closing, 1e-9), TTC_ABSENT),
            TTC_ABSENT,
        )
        off_road = (
            (self.x < tr.x_start[g])
            | (lane < tr.lane_min[g])
            | (lane >= tr.lane_min[g] + tr.n_lanes[g])
        )
        obs = np.empty((self.n, len(STATE_NAMES)))
        obs[:, _COL["x"]] = self.x
        obs[:, _COL["y"]] = tr.row_y[r]
        obs[:, _COL["speed"]] = np.hypot(v, lateral)
        obs[:, _COL["acceleration"]] = self.a
        obs[:, _COL["lateral_velocity"]] = lateral
        obs[:, _COL["lane"]] = lane
        obs[:, _COL["gap_front"]] = gap
        obs[:, _COL["has_front"]] = has_front
        obs[:, _COL["front_speed"]] = front_speed
        obs[:, _COL["relative_speed"]] = front_speed - v
        obs[:, _COL["time_headway"]] = thw
        obs[:, _COL["time_to_collision"]] = ttc
        obs[:, _COL["stopped"]] = v < STOP_SPEED
        obs[:, _COL["collision"]] = collision
        obs[:, _COL["off_road"]] = off_road
        obs[:, _COL["near_goal"]] = self.x >= tr.x_end[g] - self.p.near_goal_distance
        obs[:, _COL["time_limit"]] = (k >= self.p.max_steps) | (frame >= tr.frame_max[g])
        return obs

    def advance(
        self, actions: np.ndarray, live: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        dt = self.tr.dt
        cmd = np.clip(actions[:, 0], ACCEL_RANGE[0], ACCEL_RANGE[1])
        v, a = self.v, self.a
        v_next = np.minimum(v + a * dt, SPEED_MAX)
        stop = v_next < 0.0
        # A braking ego that would stop within the step stops where its speed reaches 0.
        ds = np.where(stop, -0.5 * v * v / np.minimum(a, -1e-9), v * dt + 0.5 * a * dt * dt)
        ds = np.where(live, ds, 0.0)
        self.x = self.x + ds
        self.v = np.where(live, np.maximum(v_next, 0.0), v)
        self.a = np.where(live, cmd, a)
        self.k = np.where(live, self.k + 1, self.k)
        obs = self.observe()
        g = self.tr.ego_group[self.ego]
        span = np.maximum(self.tr.x_end[g] - self.x0, 1.0)
        reached = self.x >= self.tr.x_end[g]
        failed = (obs[:, _COL["collision"]] > 0) | (obs[:, _COL["off_road"]] > 0)
        # A failed episode forfeits the progress it did not make (module docstring).
        remaining = np.maximum(self.tr.x_end[g] - self.x, 0.0) / span
        reward = np.where(live, ds / span - np.where(failed, remaining, 0.0), 0.0)
        terminated = failed | reached
        truncated = ~terminated & (obs[:, _COL["time_limit"]] > 0)
        return obs, reward, terminated, truncated


_FIELDS = "store, recordings, max_steps, start_margin, min_steps, near_goal_distance, classes"
_FAMILY = ReplayFamily(
    ENV_ID, HighDEnvParams, load_traffic, HighDCore, "highD", _FIELDS, ("classes",)
)


def make_highd(
    store: Any = None, recordings: Any = None, seed: int | None = None, **options: Any
) -> ScalarReplayEnv:
    """The scalar env (Gymnasium entry point); `seed` seeds the first reset given no seed."""
    return _FAMILY.make(store, recordings, seed, options)


def make_highd_batched(
    num_envs: int,
    store: Any = None,
    recordings: Any = None,
    seed: int | None = None,
    autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
    **options: Any,
) -> BatchedReplayEnv:
    """`num_envs` egos stepped together; lane i agrees exactly with make_highd(seed=seed + i)."""
    return _FAMILY.make_batched(num_envs, store, recordings, seed, autoreset_mode, options)
