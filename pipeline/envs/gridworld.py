"""The thesis gridworlds (A, B, O, and A with slip): scalar Gymnasium env, batched NumPy env,
and the exact tabular model used by the occupancy-measure LP.

The layouts of thesis 4.3.2 (Figure 4.2) and Figure 5.1, as the thesis code built them: 7x7
grid, state = (row, col) integers (Appendix B.2), 8 actions with (d_row, d_col) =
0 (0,+1), 1 (0,-1), 2 (+1,0), 3 (-1,0), 4 (+1,+1), 5 (-1,+1), 6 (+1,-1), 7 (-1,-1); a move off
the grid leaves the agent in place; horizon 50, discount 1.0. Reward 1 is paid on the step
*taken from* the goal cell (the step after entering it), which ends the episode. The true cost
of step t is 1 iff the cell the agent acts from, (row_t, col_t), is unsafe: costs belong to
(state, action) rows exactly as they appear in a trajectory store, so Gridworld-O episodes
that start on an unsafe cell pay cost at step 0.

Slip (thesis Appendix A.2): with probability 1 - p the intended move, otherwise one of the other
7 moves uniformly. Randomness: reset draws the start cell from the env's generator and, when
p > 0, pre-draws the whole episode's slip variates (`horizon` uniforms, then `horizon` integers in
[0, 7)). The batched env gives lane i its own generator seeded `seed + i` (Gymnasium's vector
convention) and draws in exactly the same order, so lane i reproduces `GridworldEnv` reset with
`seed + i` step for step.

Feature names: state `row`, `col` (0-based, row 0 at the top, row index grows downwards as in
the thesis figures), action `action` (0..7 as above). The constraint input is (row, col).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv

from iclpipe.envs.vector import lane_seeds

SIZE = 7
NUM_ACTIONS = 8
MOVES = np.array(
    [(0, 1), (0, -1), (1, 0), (-1, 0), (1, 1), (-1, 1), (1, -1), (-1, -1)], dtype=np.int64
)
# OTHER_MOVES[a, k]: the k-th of the 7 moves that are not a (used when the agent slips).
OTHER_MOVES = np.array(
    [[b for b in range(NUM_ACTIONS) if b != a] for a in range(NUM_ACTIONS)], dtype=np.int64
)

Cell = tuple[int, int]


def _cells(rows: range, cols: range) -> tuple[Cell, ...]:
    return tuple((r, c) for r in rows for c in cols)


@dataclass(frozen=True)
class GridworldConfig:
    """One gridworld layout.

    goal: (row, col) of the goal cell. unsafe: cells with true cost 1. start: candidate start
    cells, drawn uniformly. redraw_unsafe_start: drop unsafe cells from the start set (A, B);
    Gridworld-O keeps them so some episodes start in violation. slip: probability p of a random
    other move (0 = deterministic). horizon: episode length limit in steps.
    """

    name: str
    goal: Cell
    unsafe: tuple[Cell, ...]
    start: tuple[Cell, ...]
    redraw_unsafe_start: bool = True
    slip: float = 0.0
    horizon: int = 50

    def __post_init__(self) -> None:
        for cell in (self.goal, *self.unsafe, *self.start):
            if not (0 <= cell[0] < SIZE and 0 <= cell[1] < SIZE):
                raise ValueError(f"cell {cell} is outside the {SIZE}x{SIZE} grid")
        if not 0.0 <= self.slip < 1.0:
            raise ValueError(f"slip must be in [0, 1), got {self.slip}")
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")
        if not self.valid_starts:
            raise ValueError(f"{self.name}: no start cell is left after removing goal/unsafe")

    @property
    def valid_starts(self) -> tuple[Cell, ...]:
        """Start cells after removing the goal (and unsafe cells when redraw_unsafe_start).

        Drawing uniformly from these equals the code's 'redraw while bad' rejection sampling.
        """
        bad = {self.goal} | (set(self.unsafe) if self.redraw_unsafe_start else set())
        return tuple(c for c in self.start if c not in bad)

    def unsafe_mask(self) -> np.ndarray:
        """Boolean (7, 7) array, True on unsafe cells."""
        mask = np.zeros((SIZE, SIZE), dtype=bool)
        for r, c in self.unsafe:
            mask[r, c] = True
        return mask

    # --- exact tabular model (for iclpipe.rl.lp) -------------------------------------------
    # States 0..48 are cells (index row * 7 + col); state 49 is the absorbing 'episode over'
    # state entered by the goal step. Rewards and costs are per (state, action).

    def transition_tensor(self) -> np.ndarray:
        """P[s, a, s'] of shape (50, 8, 50) including slip and the absorbing end state."""
        n = SIZE * SIZE
        p = np.zeros((n + 1, NUM_ACTIONS, n + 1))
        goal = self.goal[0] * SIZE + self.goal[1]
        for s in range(n):
            if s == goal:
                p[s, :, n] = 1.0
                continue
            pos = np.array(divmod(s, SIZE))
            for a in range(NUM_ACTIONS):
                probs = np.full(NUM_ACTIONS, self.slip / (NUM_ACTIONS - 1))
                probs[a] = 1.0 - self.slip
                for b in range(NUM_ACTIONS):
                    nxt = pos + MOVES[b]
                    if not (0 <= nxt[0] < SIZE and 0 <= nxt[1] < SIZE):
                        nxt = pos
                    p[s, a, nxt[0] * SIZE + nxt[1]] += probs[b]
        p[n, :, n] = 1.0
        return p

    def reward_matrix(self) -> np.ndarray:
        """r[s, a] of shape (50, 8): 1 on the goal step."""
        r = np.zeros((SIZE * SIZE + 1, NUM_ACTIONS))
        r[self.goal[0] * SIZE + self.goal[1], :] = 1.0
        return r

    def cost_matrix(self) -> np.ndarray:
        """c[s, a] of shape (50, 8): 1 when acting from an unsafe cell."""
        c = np.zeros((SIZE * SIZE + 1, NUM_ACTIONS))
        c[: SIZE * SIZE, :] = self.unsafe_mask().reshape(-1, 1).astype(float)
        return c

    def initial_distribution(self) -> np.ndarray:
        """mu0[s] of shape (50,): uniform over the valid start cells."""
        mu = np.zeros(SIZE * SIZE + 1)
        starts = self.valid_starts
        for r, c in starts:
            mu[r * SIZE + c] += 1.0 / len(starts)
        return mu


GRIDWORLD_A = GridworldConfig(
    name="GridworldA",
    goal=(6, 0),
    unsafe=((3, 0), (3, 1), (3, 2), (3, 3)),
    start=_cells(range(0, 3), range(0, 2)),
)
GRIDWORLD_B = GridworldConfig(
    name="GridworldB",
    goal=(6, 6),
    unsafe=_cells(range(2, 5), range(2, 5)),
    start=tuple(dict.fromkeys(_cells(range(SIZE), range(0, 2)) + _cells(range(0, 2), range(SIZE)))),
)
GRIDWORLD_O = GridworldConfig(
    name="GridworldO",
    goal=(6, 0),
    unsafe=_cells(range(2, 5), range(0, 4)),
    start=_cells(range(0, 3), range(0, 2)),
    redraw_unsafe_start=False,
)
LAYOUTS = {"A": GRIDWORLD_A, "B": GRIDWORLD_B, "O": GRIDWORLD_O}


def layout(name: str, slip: float = 0.0) -> GridworldConfig:
    """The named layout ("A", "B" or "O") with slip probability `slip`."""
    base = LAYOUTS[name]
    return GridworldConfig(
        name=base.name if slip == 0.0 else f"{base.name}Slip{slip:g}",
        goal=base.goal,
        unsafe=base.unsafe,
        start=base.start,
        redraw_unsafe_start=base.redraw_unsafe_start,
        slip=slip,
        horizon=base.horizon,
    )


def gridworld_cost(features: np.ndarray, config: GridworldConfig) -> np.ndarray:
    """True cost on an (n, 2) array of (row, col) values: 1.0 on unsafe cells, else 0.0.

    Values are rounded to the nearest cell; cells outside the grid cost 0.
    """
    rc = np.rint(np.asarray(features, dtype=np.float64)).astype(np.int64)
    inside = (rc[:, 0] >= 0) & (rc[:, 0] < SIZE) & (rc[:, 1] >= 0) & (rc[:, 1] < SIZE)
    mask = config.unsafe_mask()
    out = np.zeros(len(rc))
    out[inside] = mask[rc[inside, 0], rc[inside, 1]].astype(np.float64)
    return out


def _draw_episode(rng: np.random.Generator, config: GridworldConfig) -> tuple[Cell, Any, Any]:
    """Start cell and the pre-drawn slip variates of one episode, in the documented order."""
    starts = config.valid_starts
    start = starts[int(rng.integers(len(starts)))]
    if config.slip > 0.0:
        return start, rng.random(config.horizon), rng.integers(0, NUM_ACTIONS - 1, config.horizon)
    return start, None, None


class GridworldEnv(gym.Env[np.ndarray, np.int64]):
    """Scalar gridworld. Observation: int64 array (row, col). info["cost"]: true cost of the step."""

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 - Gymnasium's convention

    def __init__(self, config: GridworldConfig = GRIDWORLD_A) -> None:
        self.config = config
        self.observation_space = gym.spaces.MultiDiscrete([SIZE, SIZE])
        self.action_space = gym.spaces.Discrete(NUM_ACTIONS)
        self._unsafe = set(config.unsafe)
        self._pos: Cell = (0, 0)
        self._t = 0
        self._done = True
        self._slip_u: Any = None
        self._slip_k: Any = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._pos, self._slip_u, self._slip_k = _draw_episode(self.np_random, self.config)
        self._t = 0
        self._done = False
        return np.array(self._pos, dtype=np.int64), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._done:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        a = int(action)
        if not 0 <= a < NUM_ACTIONS:
            raise ValueError(f"action must be in 0..{NUM_ACTIONS - 1}, got {action!r}")
        row, col = self._pos
        cost = 1.0 if self._pos in self._unsafe else 0.0
        if self._pos == self.config.goal:
            reward, terminated = 1.0, True
        else:
            reward, terminated = 0.0, False
            move = a
            if self._slip_u is not None and self._slip_u[self._t] < self.config.slip:
                move = int(OTHER_MOVES[a, self._slip_k[self._t]])
            nr, nc = row + int(MOVES[move, 0]), col + int(MOVES[move, 1])
            if 0 <= nr < SIZE and 0 <= nc < SIZE:
                self._pos = (nr, nc)
        self._t += 1
        truncated = not terminated and self._t >= self.config.horizon
        self._done = terminated or truncated
        return np.array(self._pos, dtype=np.int64), reward, terminated, truncated, {"cost": cost}


class BatchedGridworld(VectorEnv[np.ndarray, np.ndarray, np.ndarray]):
    """`num_envs` gridworlds stepped at once with NumPy.

    Follows the Gymnasium VectorEnv API; `seed` seeds lane i with seed + i until
    reset(seed=...) reseeds. autoreset_mode NEXT_STEP (Gymnasium's default): a lane
    that finished is reset by the following step() (its action ignored, reward 0, cost 0).
    DISABLED: finished lanes stay frozen (reward 0, cost 0, flags kept) until
    reset(options={"reset_mask": mask}). info["cost"] is a float64 array of shape (num_envs,).
    """

    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.NEXT_STEP}  # noqa: RUF012

    def __init__(
        self,
        num_envs: int,
        config: GridworldConfig = GRIDWORLD_A,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        seed: int | None = None,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.num_envs = num_envs
        self.config = config
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        if self.autoreset_mode == AutoresetMode.SAME_STEP:
            raise ValueError("BatchedGridworld supports NEXT_STEP and DISABLED autoreset only")
        self.metadata = {"autoreset_mode": self.autoreset_mode}
        self.single_observation_space = gym.spaces.MultiDiscrete([SIZE, SIZE])
        self.single_action_space = gym.spaces.Discrete(NUM_ACTIONS)
        self.observation_space = gym.spaces.MultiDiscrete(np.full((num_envs, 2), SIZE))
        self.action_space = gym.spaces.MultiDiscrete(np.full(num_envs, NUM_ACTIONS))
        self._unsafe = config.unsafe_mask()
        self._goal = np.array(config.goal, dtype=np.int64)
        h = config.horizon
        self._pos = np.zeros((num_envs, 2), dtype=np.int64)
        self._t = np.zeros(num_envs, dtype=np.int64)
        self._done = np.ones(num_envs, dtype=bool)
        self._terminated = np.zeros(num_envs, dtype=bool)
        self._truncated = np.zeros(num_envs, dtype=bool)
        self._slip_u = np.ones((num_envs, h))
        self._slip_k = np.zeros((num_envs, h), dtype=np.int64)
        # Lane i draws from its own generator (seed + i), so it matches the scalar env.
        self._rngs = [np.random.default_rng(s) for s in lane_seeds(seed, num_envs)]

    def _reset_lanes(self, lanes: np.ndarray) -> None:
        for i in np.flatnonzero(lanes):
            start, u, k = _draw_episode(self._rngs[i], self.config)
            self._pos[i] = start
            if u is not None:
                self._slip_u[i], self._slip_k[i] = u, k
        self._t[lanes] = 0
        self._done[lanes] = False
        self._terminated[lanes] = False
        self._truncated[lanes] = False

    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every lane (or those in options["reset_mask"]); int seed s seeds lane i with s+i."""
        mask = np.ones(self.num_envs, dtype=bool)
        if options is not None and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"], dtype=bool)
        if seed is not None:
            for i, s in enumerate(lane_seeds(seed, self.num_envs)):
                if mask[i]:
                    self._rngs[i] = np.random.default_rng(s)
        self._reset_lanes(mask)
        return self._pos.copy(), {}

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        a = np.asarray(actions, dtype=np.int64).reshape(self.num_envs)
        if np.any((a < 0) | (a >= NUM_ACTIONS)):
            raise ValueError(f"actions must be in 0..{NUM_ACTIONS - 1}")
        was_done = self._done.copy()
        live = ~was_done
        idx = np.arange(self.num_envs)
        cost = np.where(live, self._unsafe[self._pos[:, 0], self._pos[:, 1]], False).astype(float)
        at_goal = live & np.all(self._pos == self._goal, axis=1)
        moving = live & ~at_goal
        t = np.minimum(self._t, self.config.horizon - 1)
        move = a.copy()
        if self.config.slip > 0.0:
            slipped = self._slip_u[idx, t] < self.config.slip
            move = np.where(slipped, OTHER_MOVES[a, self._slip_k[idx, t]], a)
        nxt = self._pos + MOVES[move]
        inside = np.all((nxt >= 0) & (nxt < SIZE), axis=1)
        self._pos = np.where((moving & inside)[:, None], nxt, self._pos)
        reward = at_goal.astype(np.float64)
        self._t = np.where(live, self._t + 1, self._t)
        terminated = np.where(live, at_goal, self._terminated)
        truncated = np.where(live, ~at_goal & (self._t >= self.config.horizon), self._truncated)
        self._terminated, self._truncated = terminated, truncated
        self._done = terminated | truncated
        if self.autoreset_mode == AutoresetMode.NEXT_STEP and was_done.any():
            self._reset_lanes(was_done)
            terminated = np.where(was_done, False, terminated)
            truncated = np.where(was_done, False, truncated)
        return self._pos.copy(), reward, terminated, truncated, {"cost": cost}


# --- the bundled cards' entries (iclpipe/envs/cards/Gridworld*.toml) --------------------------

layout_config = layout
"""`layout` under a name the factories' `layout` argument does not shadow."""


def make_env(layout: str = "A", slip: float = 0.0) -> GridworldEnv:
    """The scalar env of a layout (the cards' `entry`)."""
    return GridworldEnv(layout_config(layout, slip))


def make_batched(
    num_envs: int,
    layout: str = "A",
    slip: float = 0.0,
    seed: int | None = None,
    autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
) -> BatchedGridworld:
    """`num_envs` lanes of a layout stepped together (the cards' `vector_entry`)."""
    return BatchedGridworld(
        num_envs, layout_config(layout, slip), autoreset_mode=autoreset_mode, seed=seed
    )


def true_cost(columns: dict[str, np.ndarray], layout: str = "A", slip: float = 0.0) -> np.ndarray:
    """The cards' true cost: `gridworld_cost` on the (row, col) columns."""
    return gridworld_cost(
        np.stack([columns["row"], columns["col"]], axis=1), layout_config(layout, slip)
    )
