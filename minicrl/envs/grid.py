"""Grid worlds in JAX: a single-agent maze, a two-agent switch task and a rendezvous.

Layouts are strings: '#' wall, '.' free, 'T' target (a cell the goal asks to be occupied).
Agents move stay / up / right / down / left; moves into a wall are masked (action_mask), so
the policy never confuses "bump into a wall" with "stay"; agents may share a cell.

Observation of agent i (one-hot, so an MLP learns these worlds in seconds):
    [own cell one-hot (H*W)]                                           single agent
    [own cell (H*W), the other agents' cells (H*W), agent index (N)]   several agents
Goal map m_g: the occupancy map of the joint observation, i.e. how many agents stand on each
cell (H*W); g* puts one agent on every target. goal="targets" keeps only the target cells
(a 1- or 2-bit goal: fewer distinct goals, so many duplicates in a batch, which InfoNCE
treats as negatives; notebook 03 compares the two).
An episode ends one step after every target is occupied, so the goal state is observed and
reaches the replay buffer, or after max_steps.
Rendezvous (goal="meet"): success when all agents share a cell, any cell. No occupancy map can
command "meet anywhere", so the env's own m_g is the 1 bit "met" (g* = [1]); exercise 03 asks
for a better goal map.
"""
from __future__ import annotations

import dataclasses
from functools import cached_property
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from minicrl.envs import ActionSpec

MOVES = np.array([[0, 0], [-1, 0], [0, 1], [1, 0], [0, -1]])  # stay, up, right, down, left

MAZE = (  # 7 x 7 inside its walls, two loops; the farthest cell is 16 steps from the target
    "#########",
    "#...#...#",
    "#.#.#.#.#",
    "#.#...#.#",
    "#.#####.#",
    "#...#...#",
    "#.#.#.#.#",
    "#.#...#T#",
    "#########",
)

RENDEZVOUS = (  # two rooms joined by a door; the agents meet on any cell
    "###########",
    "#....#....#",
    "#....#....#",
    "#.........#",
    "#....#....#",
    "#....#....#",
    "###########",
)

SWITCHES = (  # two rooms joined by a door; each switch needs its own agent
    "#########",
    "#T..#...#",
    "#...#...#",
    "#.......#",
    "#...#...#",
    "#...#..T#",
    "#########",
)


class GridState(NamedTuple):
    pos: jax.Array      # (N, 2) int row, column of each agent
    t: jax.Array        # () steps taken in this episode
    reached: jax.Array  # () bool, every target occupied now: the episode ends next step


@dataclasses.dataclass(frozen=True)
class GridEnv:
    layout: tuple = MAZE
    num_agents: int = 1
    max_steps: int = 40
    goal: str = "occupancy"     # m_g: "occupancy" (H*W), "targets" (one per target), "meet" (1)
    start_cells: tuple | None = None  # ((row, col), ...) where agents start; None: every '.' cell
    is_jax = True

    def __post_init__(self):
        rows = {len(r) for r in self.layout}
        if len(rows) != 1 or not set("".join(self.layout)) <= set("#.T"):
            raise ValueError("layout must be equal-length strings of '#', '.' and 'T'")
        border = self.layout[0] + self.layout[-1] + "".join(r[0] + r[-1] for r in self.layout)
        if set(border) != {"#"}:
            raise ValueError("layout must be surrounded by walls '#': agents may not leave the grid")
        if self.goal not in ("occupancy", "targets", "meet"):
            raise ValueError(f"goal must be 'occupancy', 'targets' or 'meet', got {self.goal!r}")
        if self.num_agents < 1 or self.max_steps < 1:
            raise ValueError("num_agents and max_steps must be positive")
        free = [tuple(int(x) for x in c) for c in np.argwhere(self.grid == ".")]  # not a target
        starts = free if self.start_cells is None else [tuple(int(x) for x in c) for c in self.start_cells]
        bad = [c for c in starts if c not in free]
        if bad or not starts:
            raise ValueError(f"start_cells must be free '.' cells (row, col) of the layout, got {bad or 'none'}")
        object.__setattr__(self, "start_cells", tuple(starts))  # hashable: the env keys caches

    # ---- static facts, derived from the layout -------------------------------------
    @cached_property
    def grid(self):
        return np.array([list(r) for r in self.layout])            # (H, W) characters

    @property
    def shape(self):
        return self.grid.shape

    @cached_property
    def walls(self):
        return self.grid == "#"

    @cached_property
    def targets(self):
        return np.argwhere(self.grid == "T")                       # (num_targets, 2)

    @property
    def num_cells(self):
        return self.grid.size

    @property
    def obs_dim(self):
        n = self.num_agents
        return self.num_cells if n == 1 else 2 * self.num_cells + n

    @property
    def action_spec(self):
        return ActionSpec("discrete", len(MOVES))

    @property
    def goal_dim(self):
        return {"occupancy": self.num_cells, "targets": len(self.targets), "meet": 1}[self.goal]

    @property
    def episode_limit(self):
        return self.max_steps + 1

    @cached_property
    def g_star(self):
        occupancy = np.zeros(self.num_cells, np.float32)
        occupancy[self.cell_index(self.targets)] = 1.0
        return occupancy if self.goal == "occupancy" else np.ones(self.goal_dim, np.float32)

    def cell_index(self, pos):
        return pos[..., 0] * self.shape[1] + pos[..., 1]

    # ---- the functional interface ---------------------------------------------------
    def observe(self, pos):
        """Agents' positions (N, 2) -> observations (N, obs_dim)."""
        own = jax.nn.one_hot(self.cell_index(pos), self.num_cells)   # (N, H*W)
        if self.num_agents == 1:
            return own
        others = own.sum(0, keepdims=True) - own                     # (N, H*W)
        return jnp.concatenate([own, others, jnp.eye(self.num_agents)], axis=1)

    def m_g(self, obs):
        """Goal map: joint observation (N, obs_dim) -> achieved goal (goal_dim,)."""
        occupancy = obs[:, : self.num_cells].sum(0)                   # (H*W,)
        if self.goal == "meet":                                        # 1 bit: all on one cell
            return (occupancy.max() == self.num_agents).astype(jnp.float32)[None]
        return occupancy if self.goal == "occupancy" else occupancy[self.cell_index(self.targets)]

    def goal_reached(self, pos):
        """The success test: every target occupied, or for "meet" every agent on one cell."""
        return (pos == pos[:1]).all() if self.goal == "meet" else self.all_targets_occupied(pos)

    def all_targets_occupied(self, pos):
        on = (pos[:, None, :] == jnp.asarray(self.targets)[None]).all(-1)  # (N, num_targets)
        return on.any(0).all() if len(self.targets) else jnp.array(False)

    def reset(self, key):
        cells = jnp.asarray(self.start_cells)
        pos = cells[jax.random.randint(key, (self.num_agents,), 0, len(cells))]
        return self.observe(pos), GridState(pos, jnp.array(0), jnp.array(False))

    def step(self, key, state: GridState, actions):
        """actions: (N,) ints in 0..4. Returns (obs, state, done, info), reset on done."""
        new = state.pos + jnp.asarray(MOVES)[actions]
        pos = jnp.where(jnp.asarray(self.walls)[new[:, 0], new[:, 1]][:, None], state.pos, new)
        t, reached = state.t + 1, self.goal_reached(pos)
        success = state.reached                       # the goal state was seen last step
        done = success | ((t >= self.max_steps) & ~reached)
        reset_obs, reset_state = self.reset(key)
        next_state = jax.tree.map(lambda r, s: jnp.where(done, r, s), reset_state, GridState(pos, t, reached))
        obs = jnp.where(done, reset_obs, self.observe(pos))
        return obs, next_state, done, {"success": success}

    def action_mask(self, state):
        """(N, 5) bool: moves into a wall are masked, so "bump a wall" never aliases "stay"."""
        new = state.pos[:, None, :] + jnp.asarray(MOVES)[None]        # (N, 5, 2)
        return ~jnp.asarray(self.walls)[new[..., 0], new[..., 1]]

    # ---- exact dynamics, for checking the critic (notebook 01) ----------------------
    def transition_tensor(self):
        """P[s, a, s'] of a single agent over all H*W cells (walls never entered)."""
        H, W = self.shape
        P = np.zeros((H * W, len(MOVES), H * W))
        for r, c in np.argwhere(~self.walls):
            for a, (dr, dc) in enumerate(MOVES):
                nr, nc = (r + dr, c + dc) if not self.walls[r + dr, c + dc] else (r, c)
                P[r * W + c, a, nr * W + nc] = 1.0
        return P


def maze(**kwargs):
    """grid:maze, one agent, goal = stand on the target cell."""
    return GridEnv(**{"layout": MAZE, "num_agents": 1, "max_steps": 40, **kwargs})


def switches(**kwargs):
    """grid:switches, two agents, goal = both switches occupied at once."""
    return GridEnv(**{"layout": SWITCHES, "num_agents": 2, "max_steps": 40, **kwargs})


def rendezvous(**kwargs):
    """grid:rendezvous, two agents, goal = stand on the same cell, anywhere."""
    return GridEnv(**{"layout": RENDEZVOUS, "num_agents": 2, "max_steps": 40, "goal": "meet", **kwargs})
