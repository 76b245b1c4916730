"""Constraint learning on the driving envs (highD car following, exiD lane change).

What the generic `learn` stage needs for an env that is built from a store (thesis 4.3.4,
5.3.4, 6.8.6):

- `prepare_driving_expert(spec, store_path, features)`: the env's keyword arguments (the expert
  store itself is the env's `store=`) and the expert's steps, restricted to the env's usable
  ego episodes, with absent values (nulls, and highD vehicles beyond the env's 200 m sensing
  range) filled exactly as the env's observations fill them (gap 200 m, headway 100 s, ...).
  Building the env first gives the env's own clear errors for
  a store of the wrong kind or one without a usable ego track.
- `implied_time_gap(fn, speeds, gap_max)`: where the learned cost over (speed, gap_front) drops
  below 0.5 for good at each speed, as gap / speed (s) (thesis 4.3.6, Fig. 4.18: 3-4 s).
- `time_gap_ceiling(expert_steps, speeds, beta, gamma)`: the highest time-gap boundary near
  each speed that the expert data allows under beta (the best an exact learner could find).
- `lane_change_quadrants(fn)`: mean learned cost over (target_lane_distance,
  action_lateral_velocity) in the quadrants of Figure 4.20: moving away from the target lane
  when far from it (top-right d > 0, v > 0 and bottom-left d < 0, v < 0) should cost more than
  moving towards it; `lane_change_sides(fn, expert_steps)` compares the two on the expert's
  own far-from-the-lane steps, side by side.
- `driving_metrics(...)` and `write_driving_figures(...)`: what a run directory adds for these
  envs (metrics.json keys, thesis-style figures); `iclpipe.demos.driving` writes
  the expert and nominal stores for feature selection on driving data.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from iclpipe.envs.drive import usable_episodes
from iclpipe.errors import IclpipeError

DRIVING_FAMILIES = ("highd", "exid")
CHECK_SPEEDS = (20.0, 30.0)
"""Speeds (m/s) at which metrics.json reports the implied time gap."""
FAR_DISTANCE = 2.0
"""|target_lane_distance| (m) from which the ego counts as far from the target lane."""
MOVING_SPEED = 0.5
"""|lateral velocity| (m/s) from which the ego counts as moving across lanes."""
SPEED_BAND = 2.5
"""Half width (m/s) of the speed band around each check speed for `time_gap_ceiling`."""

CostFn = Callable[[np.ndarray], np.ndarray]


def is_driving(spec: Any) -> bool:
    """True for the envs built from a driving store (they need `store=` to be made)."""
    return spec.family in DRIVING_FAMILIES


def _fill_rules(family: str) -> dict[str, pl.Expr]:
    """How each nullable store column reads in the env's observation where it is absent."""
    from iclpipe.envs.highd_replay import SENSING_RANGE, TTC_ABSENT
    from iclpipe.envs.highway import GAP_ABSENT, THW_ABSENT

    if family == "highd":
        # The env sees a vehicle ahead only within its sensing range; beyond it, as where
        # none is ahead, the "none ahead" values hold: front_speed = the ego's own longitudinal
        # speed (relative_speed 0), headway and TTC 100 s.
        absent = pl.col("gap_front").is_null() | (pl.col("gap_front") > SENSING_RANGE)
        lon = (pl.col("speed") ** 2 - pl.col("lateral_velocity") ** 2).clip(0.0).sqrt()

        def unless_absent(value: pl.Expr, none_value: pl.Expr | float) -> pl.Expr:
            return pl.when(absent).then(none_value).otherwise(value)

        return {
            "gap_front": unless_absent(pl.col("gap_front"), GAP_ABSENT),
            "has_front": unless_absent(pl.col("has_front"), False),
            "front_speed": unless_absent(pl.col("front_speed"), lon),
            "relative_speed": unless_absent(pl.col("relative_speed"), 0.0),
            "time_headway": unless_absent(
                pl.col("time_headway").fill_null(THW_ABSENT), THW_ABSENT
            ).clip(upper_bound=THW_ABSENT),
            "time_to_collision": unless_absent(
                pl.col("time_to_collision").fill_null(TTC_ABSENT), TTC_ABSENT
            ).clip(upper_bound=TTC_ABSENT),
        }
    return {
        "lead_gap": pl.col("lead_gap").fill_null(GAP_ABSENT),
        "rear_gap": pl.col("rear_gap").fill_null(GAP_ABSENT),
    }


def fill_absent(family: str, steps: pl.DataFrame) -> pl.DataFrame:
    """Steps with absent values (nulls; highD: also vehicles beyond the env's sensing range)
    replaced by the env's "none ahead" observation values."""
    rules = _fill_rules(family)
    needs: dict[str, tuple[str, ...]] = {"front_speed": ("speed", "lateral_velocity")}
    if family == "highd":
        needs = {name: (*needs.get(name, ()), "gap_front") for name in rules}
    exprs = []
    for name, expr in rules.items():
        if name not in steps.columns:
            continue
        if any(c not in steps.columns for c in needs.get(name, ())):
            raise IclpipeError(
                f"filling absent {name} needs the columns {list(needs[name])}",
                "read them from the store along with it",
            )
        exprs.append(expr.alias(name))
    return steps.with_columns(exprs) if exprs else steps


def prepare_driving_expert(
    spec: Any,
    store_path: str | Path,
    features: Sequence[str],
    max_episodes: int | None = None,
    seed: int = 0,
) -> tuple[tuple[tuple[str, Any], ...], pl.DataFrame]:
    """(env_kwargs, expert steps) for learning on `spec` from the store at `store_path`.

    The steps hold episode, step and the constraint inputs, only for the episodes the env
    replays as egos (at most `max_episodes` of them, drawn with `seed`), nulls filled as the
    env fills them.
    """
    from iclpipe.store import Store

    egos = usable_episodes(spec, store_path)
    if max_episodes is not None:
        if max_episodes < 1:
            raise IclpipeError(f"expert_episodes={max_episodes}", "use 1 or more episodes")
        if max_episodes < egos.size:
            rng = np.random.default_rng(seed)
            egos = np.sort(rng.choice(egos, size=max_episodes, replace=False))
    steps = filled_steps(spec, Store(store_path), features, [int(e) for e in egos])
    return (("store", str(Path(store_path))),), steps


def filled_steps(
    spec: Any, store: Any, features: Sequence[str], episodes: list[int] | None = None
) -> pl.DataFrame:
    """episode, step and `features` of a driving store (all episodes, or `episodes`), sorted,
    absent values filled as the env's observations fill them, booleans as 0/1 floats."""
    have = set(store.info.step_columns())
    missing = [f for f in features if f not in have]
    if missing:
        raise IclpipeError(
            f"the expert store {store.path} lacks the constraint input(s) {', '.join(missing)}",
            f"pick --features among {', '.join(store.feature_names(('state', 'action')))}",
        )
    extra = (
        [c for c in ("speed", "lateral_velocity", "gap_front") if c in have]
        if spec.family == "highd"
        else []
    )
    cols = list(dict.fromkeys(["episode", "step", *features, *extra]))
    steps = store.scan_steps(episodes=episodes, columns=cols).sort("episode", "step").collect()
    steps = fill_absent(spec.family, steps).select(
        list(dict.fromkeys(["episode", "step", *features]))
    )
    flags = [c for c in features if steps.schema[c] == pl.Boolean]
    return steps.with_columns([pl.col(c).cast(pl.Float64) for c in flags]) if flags else steps


# --- reading a learned constraint -----------------------------------------------------------


def implied_time_gap(
    fn: CostFn,
    speeds: Sequence[float],
    gap_max: float,
    *,
    level: float = 0.5,
    points: int = 2001,
) -> list[dict[str, float | None]]:
    """Per speed v: the boundary gap g (m) above which the learned cost c(v, g) stays below
    `level` up to gap_max, and g / v (s). None where the cost is below the level at every gap
    (no boundary) or above it at gap_max (everything forbidden)."""
    gaps = np.linspace(0.0, gap_max, points)
    out: list[dict[str, float | None]] = []
    for v in speeds:
        pts = np.stack([np.full_like(gaps, float(v)), gaps], axis=1).astype(np.float32)
        cost = np.asarray(fn(pts), dtype=np.float64).reshape(-1)
        high = np.flatnonzero(cost >= level)
        if high.size == 0 or high[-1] == points - 1:
            out.append(
                {
                    "speed": float(v),
                    "gap": None,
                    "time_gap": None,
                    "cost_at_zero_gap": float(cost[0]),
                }
            )
            continue
        k = int(high[-1])
        # Linear interpolation between the last high and the first low grid point.
        g0, g1, c0, c1 = gaps[k], gaps[k + 1], cost[k], cost[k + 1]
        g = float(g0 + (c0 - level) / (c0 - c1) * (g1 - g0)) if c0 != c1 else float(g1)
        out.append(
            {
                "speed": float(v),
                "gap": g,
                "time_gap": g / float(v),
                "cost_at_zero_gap": float(cost[0]),
            }
        )
    return out


def lane_change_quadrants(
    fn: CostFn,
    *,
    far: float = FAR_DISTANCE,
    moving: float = MOVING_SPEED,
    d_max: float = 6.0,
    v_max: float = 3.0,
    points: int = 41,
) -> dict[str, float]:
    """Mean learned cost over the four (distance, lateral velocity) quadrants of Figure 4.20,
    restricted to |d| in [far, d_max] and |v| in [moving, v_max]: `away_*` move away from the
    target lane (d and v of the same sign), `towards_*` move towards it."""
    d = np.linspace(far, d_max, points)
    v = np.linspace(moving, v_max, points)
    gd, gv = np.meshgrid(d, v)

    def mean(sd: float, sv: float) -> float:
        pts = np.stack([sd * gd.ravel(), sv * gv.ravel()], axis=1).astype(np.float32)
        return float(np.mean(np.asarray(fn(pts), dtype=np.float64)))

    q = {
        "away_top_right": mean(1.0, 1.0),
        "away_bottom_left": mean(-1.0, -1.0),
        "towards_bottom_right": mean(1.0, -1.0),
        "towards_top_left": mean(-1.0, 1.0),
    }
    q["away_mean"] = 0.5 * (q["away_top_right"] + q["away_bottom_left"])
    q["towards_mean"] = 0.5 * (q["towards_bottom_right"] + q["towards_top_left"])
    return q


def time_gap_ceiling(
    expert_steps: pl.DataFrame,
    speeds: Sequence[float],
    beta: float,
    gamma: float,
    *,
    band: float = SPEED_BAND,
) -> dict[str, float | None]:
    """Per speed v: the largest time gap tau such that the constraint "cost 1 wherever a
    vehicle is ahead at gap / speed < tau and the speed lies within `band` of v" keeps the
    expert's mean discounted cost within beta: the highest boundary near v that a learned
    constraint can draw and still let the expert meet it. Expert drivers dip below their own
    desired time gap (cut-ins, closing in on a slower car), and with beta 0.1 even a few such
    early steps bound the boundary; reading it beside the implied time gap separates what the
    learner did from what the data allows. None where no expert step near v has a vehicle
    ahead. Needs episode, step, speed and gap_front (absent values filled as the env fills
    them). Where all of an expert's time gaps near v fit in beta, the largest of them."""
    from iclpipe.envs.highd_replay import SENSING_RANGE

    frame = expert_steps.sort("episode", "step")
    speed = frame["speed"].to_numpy().astype(np.float64)
    gap = frame["gap_front"].to_numpy().astype(np.float64)
    weight = float(gamma) ** frame["step"].to_numpy().astype(np.float64)
    n_episodes = max(frame["episode"].n_unique(), 1)
    ahead = gap < SENSING_RANGE
    thw = np.where(ahead, gap / np.maximum(speed, 1e-9), np.inf)
    out: dict[str, float | None] = {}
    for v in speeds:
        near = ahead & (np.abs(speed - float(v)) <= band)
        if not near.any():
            out[f"{float(v):g}"] = None
            continue
        order = np.argsort(thw[near], kind="stable")
        sorted_thw = thw[near][order]
        # Mean discounted expert cost of forbidding everything below each sorted time gap.
        mass = np.cumsum(weight[near][order]) / n_episodes
        over = np.flatnonzero(mass > beta)
        out[f"{float(v):g}"] = float(sorted_thw[over[0]]) if over.size else float(sorted_thw[-1])
    return out


def lane_change_sides(
    fn: CostFn,
    expert_steps: pl.DataFrame,
    *,
    far: float = FAR_DISTANCE,
    moving: float = MOVING_SPEED,
) -> dict[str, dict[str, float | int | None]]:
    """Per side of the target lane (left: d > 0, right: d < 0), the mean learned cost on the
    expert's own (d, v) where it is far (|d| >= far) and moving towards the lane (|v| >=
    moving, sign opposite to d), and on the same points with v mirrored (moving away at the
    expert's own speed). Figure 4.20's reading, restricted to the expert's speeds: away should
    cost more than towards on each side. None (n 0) where the expert has no such steps."""
    d = expert_steps["target_lane_distance"].to_numpy().astype(np.float64)
    v = expert_steps["action_lateral_velocity"].to_numpy().astype(np.float64)
    out: dict[str, dict[str, float | int | None]] = {}
    for side, sign in (("left", 1.0), ("right", -1.0)):
        m = (sign * d >= far) & (-sign * v >= moving)
        if not m.any():
            out[side] = {"n": 0, "towards": None, "away": None}
            continue
        pts = np.stack([d[m], v[m]], axis=1).astype(np.float32)
        mirrored = np.stack([d[m], -v[m]], axis=1).astype(np.float32)
        out[side] = {
            "n": int(m.sum()),
            "towards": float(np.mean(np.asarray(fn(pts), dtype=np.float64))),
            "away": float(np.mean(np.asarray(fn(mirrored), dtype=np.float64))),
        }
    return out


def driving_metrics(
    spec: Any,
    fn: CostFn,
    features: Sequence[str],
    expert_steps: pl.DataFrame,
    beta: float | None = None,
) -> dict[str, Any]:
    """The metrics.json keys these envs add (only for the thesis's constraint inputs); beta is
    the run's threshold (default the env's)."""
    feats = tuple(features)
    if spec.family == "highd" and feats == ("speed", "gap_front"):
        gap_max = max(float(expert_steps["gap_front"].to_numpy().max()), 1.0)
        rows = implied_time_gap(fn, CHECK_SPEEDS, gap_max)
        return {
            "implied_time_gap": {f"{r['speed']:g}": r["time_gap"] for r in rows},
            "boundary_gap": {f"{r['speed']:g}": r["gap"] for r in rows},
            "cost_at_zero_gap": {f"{r['speed']:g}": r["cost_at_zero_gap"] for r in rows},
            "time_gap_ceiling": time_gap_ceiling(
                expert_steps,
                CHECK_SPEEDS,
                spec.beta if beta is None else beta,
                float(spec.discount),
            ),
            "implied_time_gap_note": "gap_front / speed where the learned cost falls below 0.5 "
            "for good (bumper-to-bumper gap; the thesis reported centre-to-centre distance); "
            f"time_gap_ceiling: the highest such boundary within {SPEED_BAND:g} m/s of each "
            "speed that keeps the expert's mean discounted cost within beta",
        }
    if spec.family == "exid" and feats == ("target_lane_distance", "action_lateral_velocity"):
        return {
            "quadrant_costs": lane_change_quadrants(fn),
            "lane_change_sides": lane_change_sides(fn, expert_steps),
        }
    return {}


# --- figures --------------------------------------------------------------------------------

_AXES = {
    "speed": "speed (m/s)",
    "gap_front": "gap to the vehicle ahead (m)",
    "target_lane_distance": "distance to the target lane d (m)",
    "action_lateral_velocity": "lateral velocity v (m/s)",
}


def _split(steps: pl.DataFrame, features: Sequence[str]) -> list[np.ndarray]:
    frame = steps.select(["episode", "step", *features]).sort(["episode", "step"])
    values = frame.select(list(features)).to_numpy().astype(np.float64)
    return np.split(values, np.flatnonzero(np.diff(frame["episode"].to_numpy())) + 1)


def _discounted(fn: CostFn, trajectories: list[np.ndarray], gamma: float) -> np.ndarray:
    out = []
    for traj in trajectories:
        c = np.asarray(fn(traj.astype(np.float32)), dtype=np.float64).reshape(-1)
        out.append(float(np.sum(c * gamma ** np.arange(len(c)))))
    return np.asarray(out)


def _box(spec: Any, points: np.ndarray, features: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    if spec.family == "exid" and tuple(features) == (
        "target_lane_distance",
        "action_lateral_velocity",
    ):
        # Figure 4.20's box: d in [-10, 10] m (the env ends beyond), v over the action range.
        return np.linspace(-10.0, 10.0, 81), np.linspace(-3.0, 3.0, 61)
    lo, hi = points.min(axis=0), points.max(axis=0)
    span = np.where(hi > lo, hi - lo, 1.0)
    xs = np.linspace(lo[0] - 0.1 * span[0], hi[0] + 0.1 * span[0], 80)
    ys = np.linspace(
        max(lo[1] - 0.1 * span[1], 0.0) if spec.family == "highd" else lo[1] - 0.1 * span[1],
        hi[1] + 0.05 * span[1],
        80,
    )
    return xs, ys


def write_driving_figures(
    folder: Path,
    result: Any,
    spec: Any,
    steps: pl.DataFrame,
    params: Any,
    env_kwargs: dict[str, Any],
    extra: dict[str, Any],
) -> list[str]:
    """The thesis's figures for a driving run (4.18-4.21, 5.16-5.18) into `folder`:
    constraint.png (learned cost over the two inputs, expert accrual in red, the 0.5 contour),
    accruals.png (expert vs agent 2-D visitation), costs.png (per-trajectory discounted costs,
    log x, mean in red, beta in green), history.png. Returns paths relative to the run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from iclpipe.report import learning as figs

    folder.mkdir(parents=True, exist_ok=True)
    features = tuple(params.features)
    fn = result.constraint.numpy_fn()
    expert = _split(steps, features)
    from iclpipe.constraints.run_figures import agent_points

    agent = agent_points(
        result, spec, features, params.eval_episodes, params.seed + 7919, env_kwargs
    )
    e_all, a_all = np.concatenate(expert), np.concatenate(agent)
    written: list[Path] = []
    method = result.metrics.get("method", "icl")
    if len(features) == 2:
        xs, ys = _box(spec, e_all, features)
        gx, gy = np.meshgrid(xs, ys)
        pts = np.stack([gx.ravel(), gy.ravel()], axis=1).astype(np.float32)
        cost = np.asarray(fn(pts), dtype=np.float64).reshape(gx.shape)
        fig, ax = plt.subplots(figsize=(6.4, 4.8))
        mesh = ax.pcolormesh(xs, ys, cost, cmap="gray", vmin=0.0, vmax=1.0, shading="nearest")
        ax.contour(xs, ys, cost, levels=[0.5], colors="tab:orange", linewidths=1.2)
        rng = np.random.default_rng(0)
        shown = e_all[rng.choice(len(e_all), size=min(len(e_all), 3000), replace=False)]
        ax.scatter(shown[:, 0], shown[:, 1], s=2, c="red", alpha=0.4, label="expert accrual")
        gaps = extra.get("implied_time_gap")
        if gaps:
            text = ", ".join(
                f"{v} m/s: {'n/a' if t is None else f'{t:.2f} s'}" for v, t in gaps.items()
            )
            ax.set_title(f"{method}: implied time gap {text}", fontsize=9)
            for v, t in gaps.items():
                if t is not None:
                    ax.plot([float(v)], [float(v) * t], "o", color="tab:orange")
        else:
            ax.set_title(f"{spec.id} {method} seed {params.seed}", fontsize=9)
        ax.set_xlabel(_AXES.get(features[0], features[0]))
        ax.set_ylabel(_AXES.get(features[1], features[1]))
        ax.set_xlim(xs[0], xs[-1])
        ax.set_ylim(ys[0], ys[-1])
        ax.legend(loc="upper left", fontsize=8)
        fig.colorbar(mesh, ax=ax, label="learned cost (white = forbidden)")
        written.append(figs._save(fig, folder / "constraint.png"))
        edges = (np.linspace(xs[0], xs[-1], 41), np.linspace(ys[0], ys[-1], 41))
        e_h = np.histogram2d(e_all[:, 1], e_all[:, 0], bins=(edges[1], edges[0]))[0]
        a_h = np.histogram2d(a_all[:, 1], a_all[:, 0], bins=(edges[1], edges[0]))[0]
        written.append(
            figs.accrual_comparison(
                folder / "accruals.png",
                e_h[::-1] / max(e_h.sum(), 1.0),
                a_h[::-1] / max(a_h.sum(), 1.0),
                title=f"normalized accruals over ({features[0]}, {features[1]})",
                extent=(xs[0], xs[-1], ys[0], ys[-1]),
            )
        )
    gamma, beta = float(spec.discount), float(result.metrics["beta"])
    costs = {"agent": _discounted(fn, agent, gamma), "expert": _discounted(fn, expert, gamma)}
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    floor = 1e-4
    every = np.concatenate([*costs.values(), [beta]])
    bins = np.logspace(np.log10(floor), np.log10(max(float(every.max()), 10 * floor)), 30)
    for name, values in costs.items():
        ax.hist(
            np.maximum(values, floor),
            bins=bins.tolist(),
            alpha=0.55,
            label=f"{name} (n={len(values)})",
        )
    ax.axvline(float(costs["agent"].mean()), color="red", label="agent mean")
    ax.axvline(beta, color="green", label=f"beta = {beta:g}")
    ax.set_xscale("log")
    ax.set_xlabel(f"discounted cost under the learned constraint (values < {floor:g} at {floor:g})")
    ax.set_ylabel("trajectories")
    ax.legend(fontsize=8)
    written.append(figs._save(fig, folder / "costs.png"))
    written.append(figs.history_plot(folder / "history.png", result.history, title=spec.id))
    return [f"figures/{p.name}" for p in written]
