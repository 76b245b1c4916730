"""IDM car following with MOBIL lane changes on straight multi-lane roads, vectorised per step.

The synthetic highD and exiD recordings are drawn from this model so that their gaps, headways,
neighbour ids and lane changes come from interacting vehicles rather than from noise. Each road
is one carriageway in a road frame: `s` along the driving direction, `d` across it measured
leftwards from the outer (right) edge of lane 0. Every time step handles all vehicles at once
with numpy (sorting by lane and position finds leaders and followers), with no Python loop
over vehicles.

Model (Treiber et al., IDM; Kesting et al., MOBIL):
  a = a_max [1 - (v/v0)^4 - (s*/gap)^2],  s* = s0 + max(0, v T + v dv / (2 sqrt(a_max b)))
  change lanes when  a_new - a_old + p (dA_new_follower + dA_old_follower) > threshold + bias
  and the new follower would brake by less than `safe_decel`.
A lane change moves the vehicle laterally along a minimum-jerk profile over
`lane_change_duration`; meanwhile it occupies both lanes, so vehicles in either lane follow it
and it follows the slower of its two leaders.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from iclpipe.errors import IclpipeError

CAR, TRUCK = 0, 1
_LANE_KEY = 1.0e5  # s stays well inside (-1e4, 1e4): lane * _LANE_KEY + s sorts by (lane, s)
_MAX_LANES = 16
_MAX_DECEL = 9.0  # m/s^2, physical braking limit


@dataclass(frozen=True)
class Road:
    """One carriageway; lane 0 is the outer (rightmost) lane."""

    boundaries: tuple[float, ...]
    """Lateral positions of the lane edges (m), from the outer edge leftwards; n_lanes + 1 values."""
    length: float
    """Length of the recorded section (m); vehicles are recorded while their centre is in [0, length]."""
    lane_ends: tuple[float | None, ...] = ()
    """Per lane, the s (m) where the lane ends (an acceleration lane), or None; empty = all through."""
    car_lane_weights: tuple[float, ...] = ()
    """Relative probability that a car enters each lane; empty = uniform over through lanes."""
    truck_lane_weights: tuple[float, ...] = ()
    """Same for trucks; empty = the outer through lane only."""
    truck_lanes: int = 2
    """Trucks never change into lanes with index >= truck_lanes."""

    def __post_init__(self) -> None:
        b = np.asarray(self.boundaries, dtype=float)
        if b.size < 2 or np.any(np.diff(b) <= 0):
            raise IclpipeError(
                f"road boundaries {self.boundaries} must be at least 2 increasing values",
                "give the lateral lane edges from the outer edge leftwards",
            )
        if self.n_lanes > _MAX_LANES:
            raise IclpipeError(f"road has {self.n_lanes} lanes", f"use at most {_MAX_LANES}")
        for name in ("lane_ends", "car_lane_weights", "truck_lane_weights"):
            value = getattr(self, name)
            if value and len(value) != self.n_lanes:
                raise IclpipeError(
                    f"road {name} has {len(value)} values for {self.n_lanes} lanes",
                    "give one value per lane or none",
                )
        if self.length <= 0:
            raise IclpipeError(f"road length {self.length} must be > 0", "give a positive length")

    @property
    def n_lanes(self) -> int:
        return len(self.boundaries) - 1

    def centres(self) -> np.ndarray:
        b = np.asarray(self.boundaries, dtype=float)
        return 0.5 * (b[:-1] + b[1:])

    def ends(self) -> np.ndarray:
        """Lane end positions, +inf for through lanes."""
        if not self.lane_ends:
            return np.full(self.n_lanes, np.inf)
        return np.array([np.inf if e is None else float(e) for e in self.lane_ends])

    def entry_weights(self, cls: int) -> np.ndarray:
        given = self.truck_lane_weights if cls == TRUCK else self.car_lane_weights
        if given:
            w = np.asarray(given, dtype=float)
        elif cls == TRUCK:
            w = np.zeros(self.n_lanes)
            w[int(np.flatnonzero(np.isinf(self.ends()))[0])] = 1.0
        else:
            w = np.isinf(self.ends()).astype(float)
        return w / w.sum()


@dataclass(frozen=True)
class TrafficParams:
    """Driver population and simulation settings shared by all roads."""

    n_vehicles: int
    """Vehicles that drive through the section (all of them are recorded)."""
    flow: float = 1.0
    """Arrival rate over all roads (vehicles/s)."""
    truck_share: float = 0.2
    time_gap: float = 1.5
    """IDM desired time gap T (s): the driver parameter a learned constraint should recover."""
    time_gap_spread: float = 0.0
    """Log-normal sigma of T across drivers (0 = every driver uses `time_gap`)."""
    car_speed: tuple[float, float] = (33.0, 4.0)
    """Mean and sd of cars' desired speed v0 (m/s)."""
    truck_speed: tuple[float, float] = (24.0, 1.5)
    car_accel: float = 1.5
    truck_accel: float = 0.8
    comfort_decel: float = 2.0
    min_gap: float = 2.0
    politeness: float = 0.3
    change_threshold: float = 0.2
    keep_right_bias: float = 0.2
    safe_decel: float = 4.0
    lane_change_duration: float = 4.0
    change_cooldown: float = 4.0
    evaluate_every: int = 5
    """MOBIL decisions are taken every this many steps (a driver's reaction time)."""
    lane_changes: bool = True
    """False: nobody changes lanes (MOBIL is off), so every lane is a pure IDM platoon and no
    vehicle is ever cut in on."""
    pre_length: float = 150.0
    """Vehicles enter this far (m) before the recorded section, so they arrive interacting."""
    post_length: float = 150.0
    dt: float = 0.04
    max_duration: float = 7200.0

    def __post_init__(self) -> None:
        checks = [
            (self.n_vehicles >= 1, f"n_vehicles {self.n_vehicles} must be >= 1"),
            (self.flow > 0, f"flow {self.flow} must be > 0"),
            (0.0 <= self.truck_share <= 1.0, f"truck_share {self.truck_share} must be in [0, 1]"),
            (self.time_gap > 0, f"time_gap {self.time_gap} must be > 0"),
            (self.time_gap_spread >= 0, f"time_gap_spread {self.time_gap_spread} must be >= 0"),
            (self.dt > 0, f"dt {self.dt} must be > 0"),
            (self.evaluate_every >= 1, f"evaluate_every {self.evaluate_every} must be >= 1"),
            (self.lane_change_duration > 0, "lane_change_duration must be > 0"),
        ]
        for ok, what in checks:
            if not ok:
                raise IclpipeError(what, "fix the traffic parameter")


@dataclass
class Drivers:
    """Per-vehicle constants, indexed by vehicle number (arrival order)."""

    road: np.ndarray
    cls: np.ndarray
    length: np.ndarray
    width: np.ndarray
    v0: np.ndarray
    T: np.ndarray
    a_max: np.ndarray
    b: np.ndarray
    s0: np.ndarray
    arrival: np.ndarray
    entry_lane: np.ndarray


@dataclass
class Trajectories:
    """Recorded rows (vehicle centre inside the section), sorted by (vehicle, step)."""

    drivers: Drivers
    step: np.ndarray
    """Step index from the start of the recording (0-based)."""
    vehicle: np.ndarray
    s: np.ndarray
    d: np.ndarray
    v: np.ndarray
    a: np.ndarray
    vd: np.ndarray
    """Lateral velocity (m/s, positive leftwards)."""
    ad: np.ndarray
    n_steps: int
    extra: dict[str, np.ndarray] = field(default_factory=dict)


def draw_drivers(roads: list[Road], p: TrafficParams, rng: np.random.Generator) -> Drivers:
    n = p.n_vehicles
    road = rng.integers(0, len(roads), size=n)
    cls = (rng.random(n) < p.truck_share).astype(np.int64)
    truck = cls == TRUCK
    length = np.where(truck, rng.uniform(11.0, 18.5, n), rng.uniform(3.9, 5.2, n))
    width = np.where(truck, rng.uniform(2.45, 2.6, n), rng.uniform(1.75, 2.05, n))
    v0 = np.where(
        truck,
        rng.normal(p.truck_speed[0], p.truck_speed[1], n),
        rng.normal(p.car_speed[0], p.car_speed[1], n),
    )
    v0 = np.clip(v0, 15.0, 50.0)
    T = (
        p.time_gap * np.exp(p.time_gap_spread * rng.standard_normal(n))
        if p.time_gap_spread
        else np.full(n, p.time_gap)
    )
    a_max = np.where(truck, p.truck_accel, p.car_accel)
    b = np.full(n, p.comfort_decel)
    s0 = np.full(n, p.min_gap)
    arrival = np.cumsum(rng.exponential(1.0 / p.flow, n))
    arrival -= arrival[0]
    entry = np.empty(n, dtype=np.int64)
    for r, rd in enumerate(roads):
        for c in (CAR, TRUCK):
            m = (road == r) & (cls == c)
            entry[m] = rng.choice(rd.n_lanes, size=int(m.sum()), p=rd.entry_weights(c))
    return Drivers(road, cls, length, width, v0, T, a_max, b, s0, arrival, entry)


def idm(
    v: np.ndarray,
    v_lead: np.ndarray,
    gap: np.ndarray,
    has_lead: np.ndarray,
    i: np.ndarray,
    dr: Drivers,
) -> np.ndarray:
    """IDM acceleration of vehicles `i` (speeds v) behind leaders (v_lead, bumper gap)."""
    a, b = dr.a_max[i], dr.b[i]
    free = 1.0 - (v / dr.v0[i]) ** 4
    s_star = dr.s0[i] + np.maximum(0.0, v * dr.T[i] + v * (v - v_lead) / (2.0 * np.sqrt(a * b)))
    inter = np.where(has_lead, (s_star / np.maximum(gap, 0.1)) ** 2, 0.0)
    return np.maximum(a * (free - inter), -_MAX_DECEL)


def _min_jerk(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, first and second derivative (per unit tau) of the minimum-jerk profile."""
    t = np.clip(tau, 0.0, 1.0)
    h = t**3 * (10.0 - 15.0 * t + 6.0 * t * t)
    dh = 30.0 * t**2 * (1.0 - t) ** 2
    ddh = 60.0 * t * (1.0 - t) * (1.0 - 2.0 * t)
    return h, dh, ddh


@dataclass
class _Occ:
    key: np.ndarray
    veh: np.ndarray
    prim: np.ndarray
    glane: np.ndarray


class _Sim:
    def __init__(self, roads: list[Road], p: TrafficParams, dr: Drivers) -> None:
        self.roads, self.p, self.dr = roads, p, dr
        n = len(dr.road)
        self.n_lanes = np.array([r.n_lanes for r in roads])
        self.centres = np.full((len(roads), _MAX_LANES), np.nan)
        self.ends = np.full((len(roads), _MAX_LANES), np.inf)
        for k, r in enumerate(roads):
            self.centres[k, : r.n_lanes] = r.centres()
            self.ends[k, : r.n_lanes] = r.ends()
        self.truck_lanes = np.array([r.truck_lanes for r in roads])
        self.state = np.zeros(n, dtype=np.int8)  # 0 waiting, 1 driving, 2 gone
        self.s = np.zeros(n)
        self.v = np.zeros(n)
        self.a = np.zeros(n)
        self.lane = dr.entry_lane.copy()
        self.lane_from = np.full(n, -1)
        self.d = np.zeros(n)
        self.vd = np.zeros(n)
        self.ad = np.zeros(n)
        self.lc_t0 = np.zeros(n)
        self.lc_d0 = np.zeros(n)
        self.lc_d1 = np.zeros(n)
        self.cooldown_until = np.zeros(n)
        self.next_arrival = 0

    def occupancy(self, act: np.ndarray) -> _Occ:
        """All lane occupancies of driving vehicles, sorted by (lane, s)."""
        changing = act[self.lane_from[act] >= 0]
        veh = np.concatenate([act, changing])
        glane = np.concatenate(
            [
                self.dr.road[act] * _MAX_LANES + self.lane[act],
                self.dr.road[changing] * _MAX_LANES + self.lane_from[changing],
            ]
        )
        prim = np.concatenate([np.ones(act.size, bool), np.zeros(changing.size, bool)])
        key = glane * _LANE_KEY + self.s[veh]
        order = np.argsort(key, kind="stable")
        return _Occ(key[order], veh[order], prim[order], glane[order])

    def insert(self, t: float, occ: _Occ) -> None:
        dr, p = self.dr, self.p
        keys, veh, glanes = occ.key, occ.veh, occ.glane
        while self.next_arrival < dr.arrival.size and dr.arrival[self.next_arrival] <= t:
            i = self.next_arrival
            glane = dr.road[i] * _MAX_LANES + self.lane[i]
            s_in = -p.pre_length
            j = int(np.searchsorted(keys, glane * _LANE_KEY + s_in))
            v_in = float(dr.v0[i])
            if j < keys.size and glanes[j] == glane:
                last = veh[j]
                gap = self.s[last] - dr.length[last] / 2 - s_in - dr.length[i] / 2
                v_in = min(v_in, float(self.v[last]))
                if gap < dr.s0[i] + v_in * dr.T[i]:
                    return  # the entry is blocked: this and all later arrivals wait (FIFO)
            self.state[i] = 1
            self.s[i] = s_in
            self.v[i] = v_in
            self.d[i] = self.centres[dr.road[i], self.lane[i]]
            self.next_arrival += 1
            # Later arrivals this step must see the new vehicle.
            keys = np.insert(keys, j, glane * _LANE_KEY + s_in)
            veh = np.insert(veh, j, i)
            glanes = np.insert(glanes, j, glane)

    def accelerations(self, occ: _Occ) -> tuple[np.ndarray, np.ndarray]:
        """IDM acceleration per vehicle (inf where not driving) and each occupancy's leader (-1)."""
        dr = self.dr
        veh, glane = occ.veh, occ.glane
        same_next = np.zeros(veh.size, bool)
        same_next[:-1] = glane[1:] == glane[:-1]
        leader = np.full(veh.size, -1)
        leader[:-1] = np.where(same_next[:-1], veh[1:], -1)
        has = leader >= 0
        ld = np.where(has, leader, 0)
        gap = np.where(
            has, self.s[ld] - dr.length[ld] / 2 - self.s[veh] - dr.length[veh] / 2, np.inf
        )
        v_lead = np.where(has, self.v[ld], 0.0)
        # An ending lane acts as a standing obstacle at its end, also for a vehicle still
        # leaving it, so no vehicle ever drives past the end of its lane.
        road, lane = glane // _MAX_LANES, glane % _MAX_LANES
        end_gap = self.ends[road, lane] - self.s[veh] - dr.length[veh] / 2
        use_end = end_gap < gap
        gap = np.where(use_end, end_gap, gap)
        v_lead = np.where(use_end, 0.0, v_lead)
        has = has | use_end
        acc = idm(self.v[veh], v_lead, gap, has, veh, dr)
        out = np.full(dr.road.size, np.inf)
        np.minimum.at(out, veh, acc)
        return out, leader

    def mobil(self, t: float, occ: _Occ, leader: np.ndarray, acc: np.ndarray) -> None:
        dr, p = self.dr, self.p
        keys, veh, prim, glanes = occ.key, occ.veh, occ.prim, occ.glane
        pos_prim = np.flatnonzero(prim)
        c_all = veh[pos_prim]
        ok = (self.lane_from[c_all] < 0) & (self.cooldown_until[c_all] <= t)
        cpos, cand = pos_prim[ok], c_all[ok]
        if cand.size == 0:
            return
        road, lane = dr.road[cand], self.lane[cand]
        best_gain = np.full(cand.size, -np.inf)
        best_dir = np.zeros(cand.size, dtype=np.int64)
        v_c = self.v[cand]
        s_c, len_c = self.s[cand], dr.length[cand]
        # Old follower F: occupancy just before the candidate in the same lane.
        glane_c = road * _MAX_LANES + lane
        behind = np.maximum(cpos - 1, 0)
        has_f = (cpos > 0) & (glanes[behind] == glane_c)
        f = np.where(has_f, veh[behind], 0)
        ldr = leader[cpos]
        has_l = ldr >= 0
        lj = np.where(has_l, ldr, 0)
        gap_fc = s_c - len_c / 2 - self.s[f] - dr.length[f] / 2
        a_f_old = np.where(has_f, idm(self.v[f], v_c, gap_fc, np.ones(cand.size, bool), f, dr), 0.0)
        gap_fl = self.s[lj] - dr.length[lj] / 2 - self.s[f] - dr.length[f] / 2
        a_f_new = np.where(has_f, idm(self.v[f], self.v[lj], gap_fl, has_l, f, dr), 0.0)
        a_c_old = acc[cand]
        end_c = self.ends[road, lane]
        mandatory = np.isfinite(end_c) & (end_c - s_c < 250.0)
        for direction in (1, -1):  # +1 = left (towards higher lane index)
            tl = lane + direction
            valid = (tl >= 0) & (tl < self.n_lanes[road])
            tl_safe = np.clip(tl, 0, _MAX_LANES - 1)
            valid &= np.isinf(self.ends[road, tl_safe])  # never change into an ending lane
            valid &= ~((dr.cls[cand] == TRUCK) & (tl >= self.truck_lanes[road]))
            gl = road * _MAX_LANES + tl_safe
            j = np.searchsorted(keys, gl * _LANE_KEY + s_c)
            jl = np.minimum(j, keys.size - 1)
            has_nl = (j < keys.size) & (glanes[jl] == gl)
            jf = np.maximum(j - 1, 0)
            has_nf = (j > 0) & (glanes[jf] == gl)
            nl = np.where(has_nl, veh[jl], 0)
            nf = np.where(has_nf, veh[jf], 0)
            gap_front = np.where(has_nl, self.s[nl] - dr.length[nl] / 2 - s_c - len_c / 2, np.inf)
            gap_back = np.where(has_nf, s_c - len_c / 2 - self.s[nf] - dr.length[nf] / 2, np.inf)
            valid &= (gap_front > dr.s0[cand]) & (gap_back > dr.s0[cand])
            a_c_new = idm(v_c, np.where(has_nl, self.v[nl], 0.0), gap_front, has_nl, cand, dr)
            a_nf_new = np.where(
                has_nf, idm(self.v[nf], v_c, gap_back, np.ones(cand.size, bool), nf, dr), 0.0
            )
            gap_nf_nl = self.s[nl] - dr.length[nl] / 2 - self.s[nf] - dr.length[nf] / 2
            a_nf_old = np.where(has_nf, idm(self.v[nf], self.v[nl], gap_nf_nl, has_nl, nf, dr), 0.0)
            valid &= a_nf_new >= -p.safe_decel
            bias = np.where(direction < 0, p.keep_right_bias, -p.keep_right_bias)
            bias = bias + np.where(mandatory, 3.0, 0.0)
            gain = (
                a_c_new
                - a_c_old
                + p.politeness * (a_nf_new - a_nf_old + a_f_new - a_f_old)
                - p.change_threshold
                + bias
            )
            better = valid & (gain > 0) & (gain > best_gain)
            best_gain = np.where(better, gain, best_gain)
            best_dir = np.where(better, direction, best_dir)
        go = best_dir != 0
        if not np.any(go):
            return
        chosen, dirs = cand[go], best_dir[go]
        # At most one vehicle starts a change into a given lane per step, so two vehicles never
        # claim the same gap from both sides.
        target = dr.road[chosen] * _MAX_LANES + self.lane[chosen] + dirs
        _, first = np.unique(target, return_index=True)
        chosen, dirs = chosen[first], dirs[first]
        self.lane_from[chosen] = self.lane[chosen]
        self.lane[chosen] = self.lane[chosen] + dirs
        self.lc_t0[chosen] = t
        self.lc_d0[chosen] = self.d[chosen]
        self.lc_d1[chosen] = self.centres[dr.road[chosen], self.lane[chosen]]

    def advance(self, t: float, act: np.ndarray, acc: np.ndarray) -> None:
        p, dr = self.p, self.dr
        dt = p.dt
        a = np.minimum(acc[act], dr.a_max[act])
        v = self.v[act]
        v_new = np.maximum(v + a * dt, 0.0)
        # Ballistic update; a vehicle that would stop mid-step stops where v reaches 0.
        stop = (v + a * dt) < 0
        ds = np.where(stop, -0.5 * v * v / np.minimum(a, -1e-9), v * dt + 0.5 * a * dt * dt)
        self.s[act] += ds
        self.v[act] = v_new
        self.a[act] = np.where(stop, 0.0, a)
        ch = act[self.lane_from[act] >= 0]
        if ch.size:
            dur = p.lane_change_duration
            tau = (t + dt - self.lc_t0[ch]) / dur
            h, dh, ddh = _min_jerk(tau)
            delta = self.lc_d1[ch] - self.lc_d0[ch]
            self.d[ch] = self.lc_d0[ch] + delta * h
            self.vd[ch] = delta * dh / dur
            self.ad[ch] = delta * ddh / (dur * dur)
            done = ch[tau >= 1.0 - 1e-9]
            self.lane_from[done] = -1
            self.d[done] = self.lc_d1[done]
            self.vd[done] = 0.0
            self.ad[done] = 0.0
            self.cooldown_until[done] = t + dt + p.change_cooldown
        lengths = np.array([self.roads[r].length for r in range(len(self.roads))])
        gone = act[self.s[act] > lengths[dr.road[act]] + p.post_length]
        self.state[gone] = 2


def simulate(roads: list[Road], p: TrafficParams, rng: np.random.Generator) -> Trajectories:
    """Run the traffic until every vehicle has left; return the recorded rows."""
    dr = draw_drivers(roads, p, rng)
    sim = _Sim(roads, p, dr)
    lengths = np.array([r.length for r in roads])
    rec: dict[str, list[np.ndarray]] = {
        k: [] for k in ("step", "vehicle", "s", "d", "v", "a", "vd", "ad")
    }
    max_steps = int(p.max_duration / p.dt)
    step = 0
    started = False
    while True:
        t = step * p.dt
        act = np.flatnonzero(sim.state == 1)
        sim.insert(t, sim.occupancy(act))
        act = np.flatnonzero(sim.state == 1)
        if act.size == 0 and sim.next_arrival >= dr.arrival.size:
            break
        occ = sim.occupancy(act)
        acc, leader = sim.accelerations(occ)
        if p.lane_changes and step % p.evaluate_every == 0:
            sim.mobil(t, occ, leader, acc)
        # Record the state at time t (before integrating), as a camera frame would.
        vis = act[(sim.s[act] >= 0.0) & (sim.s[act] <= lengths[dr.road[act]])]
        if vis.size:
            started = True
            a_now = np.minimum(acc[vis], dr.a_max[vis])
            for name, arr in (
                ("step", np.full(vis.size, step)),
                ("vehicle", vis),
                ("s", sim.s[vis]),
                ("d", sim.d[vis]),
                ("v", sim.v[vis]),
                ("a", a_now),
                ("vd", sim.vd[vis]),
                ("ad", sim.ad[vis]),
            ):
                rec[name].append(np.asarray(arr).copy())
        sim.advance(t, act, acc)
        step += 1
        if step > max_steps:
            raise IclpipeError(
                f"the traffic simulation did not finish within {p.max_duration:.0f} s",
                "lower the flow or the number of vehicles",
            )
    if not started:
        raise IclpipeError("the simulation recorded no vehicle", "raise n_vehicles")
    cols = {k: np.concatenate(v) for k, v in rec.items()}
    # Frames are counted from the first recorded frame.
    cols["step"] = cols["step"] - cols["step"].min()
    order = np.lexsort((cols["step"], cols["vehicle"]))
    out = {k: v[order] for k, v in cols.items()}
    return Trajectories(
        drivers=dr,
        step=out["step"],
        vehicle=out["vehicle"],
        s=out["s"],
        d=out["d"],
        v=out["v"],
        a=out["a"],
        vd=out["vd"],
        ad=out["ad"],
        n_steps=int(out["step"].max()) + 1,
    )


@dataclass
class Neighbours:
    """Row indices (or -1) of each row's neighbours in a target lane at the same frame."""

    ahead: np.ndarray
    """Nearest vehicle ahead whose body does not overlap the row's vehicle along the road."""
    behind: np.ndarray
    alongside: np.ndarray
    """(rows, k) vehicles overlapping along the road, nearest first, padded with -1."""


def lane_neighbours(
    frame: np.ndarray,
    lane: np.ndarray,
    s: np.ndarray,
    length: np.ndarray,
    target: np.ndarray,
    k: int = 3,
) -> Neighbours:
    """Neighbours of every row in lane `target` (-1 = no such lane) among rows of the same frame.

    `lane` is any integer lane key unique across roads (>= 0); `s` is the position along the
    driving direction. Up to `k` candidates on each side are inspected, which covers every
    realistic packing of vehicles next to a truck.
    """
    n = frame.size
    width = float(np.max(s) - np.min(s)) + 1.0 if n else 1.0
    base = float(np.min(s)) if n else 0.0
    n_lane = int(max(lane.max(initial=0), target.max(initial=0))) + 1
    group = frame.astype(np.int64) * n_lane + lane
    key = group * width + (s - base)
    order = np.argsort(key, kind="stable")
    skey, sgroup = key[order], group[order]
    tgroup = frame.astype(np.int64) * n_lane + np.maximum(target, 0)
    j = np.searchsorted(skey, tgroup * width + (s - base), side="left")
    rows = np.arange(n)
    ahead = np.full(n, -1)
    behind = np.full(n, -1)
    along = np.full((n, 2 * k), -1)
    along_d = np.full((n, 2 * k), np.inf)
    has_target = target >= 0
    for side, offsets in ((1, range(k)), (-1, range(1, k + 1))):
        found = np.zeros(n, bool)
        for off in offsets:
            pos = j + off if side > 0 else j - off
            inside = (pos >= 0) & (pos < n)
            p = np.clip(pos, 0, max(n - 1, 0))
            cand = order[p] if n else p
            valid = inside & has_target & (sgroup[p] == tgroup) & (cand != rows)
            ds = s[cand] - s
            overlap = np.abs(ds) < 0.5 * (length[cand] + length)
            take = valid & ~overlap & ~found
            if side > 0:
                ahead = np.where(take, cand, ahead)
            else:
                behind = np.where(take, cand, behind)
            found |= take
            col = off if side > 0 else k + off - 1
            ov = valid & overlap
            along[:, col] = np.where(ov, cand, -1)
            along_d[:, col] = np.where(ov, np.abs(ds), np.inf)
    srt = np.argsort(along_d, axis=1, kind="stable")
    along = np.take_along_axis(along, srt, axis=1)
    return Neighbours(ahead=ahead, behind=behind, alongside=along)
