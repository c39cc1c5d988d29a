"""SMAX-lite: StarCraft micro battles in pure JAX, a lightweight clone of JaxMARL's SMAX.

Two teams of units on a 32 x 32 map. The allies are the agents (one shared policy); the
enemies follow JaxMARL's scripted heuristic. An environment step holds every unit's action
for 8 world ticks of 1/16 s. Built from jaxmarl 0.2.0's `SMAX` and `HeuristicEnemySMAX`:
the same unit statistics, spawn, movement, attacks, weapon cooldowns (with the same random
jitter), deaths at the map edge, pushing apart of overlapping units, heuristic enemy,
action layout and observation layout. Everything is one array per quantity over all units,
so a step has no Python loop over units, no `lax.cond` and no host sync.

Units (allies first, then enemies; U = N + E):
    type       speed damage range sight radius health cooldown (s)
    marine      3.15    9     5     9   0.375    45     0.61
    marauder    2.25   10     6    10   0.5625  125     1.07
    stalker     4.13   13     6    10   0.625   160     1.87
    zealot      3.15    8     2     9   0.5     150     0.86
    zergling    4.13    5     2     8   0.375    35     0.5
    hydralisk   3.15   12     5     9   0.625    80     0.59
Actions of an ally (n = 5 + E): 0-3 move north / east / south / west, 4 stop, 5 + k attack
enemy k. action_mask allows moves and stop to a living ally, attacks only on living enemies
within attack range, and only "stop" (4) to a dead one. Attacking means standing still; an
attack that is no longer possible (the target walked out of range) does nothing, as in
JaxMARL. A unit with 0 health is dead: it neither moves nor attacks nor can be attacked.

Observation of ally i (JaxMARL's "unit_list" layout, then one extra block):
    13 features of every other unit, the other allies first, then the enemies, in index
    order: health fraction, relative x, y / own sight range, last movement (x, y), last
    attack action / (number of that unit's actions - 1), weapon cooldown fraction, unit type
    one-hot (6); all zero unless the unit is alive and within i's sight range;
    10 own features: health fraction, x / 32, y / 32, cooldown fraction, type one-hot (6);
    a known-dead bit per enemy (E), unless dead_bits=False.
So 3m has 13 * 5 + 10 + 3 = 78 features (JaxMARL's 75 plus 3), 2s3z 13 * 9 + 10 + 5 = 132.
A dead ally observes only the known-dead bits. dead_bits=False gives JaxMARL's observation
exactly (3m: 75 features), in which a dead enemy looks like an unseen one.

Goal map m_g (goal="health"): each ally's own goal, shape (N, 1): the enemies' remaining
health fractions as that ally observes them, averaged over the enemies, in [0, 1]: a seen
enemy counts with its observed health, an unseen living one as full health (as the paper's
code), a known-dead one as 0. g* = 0, which every ally's goal equals exactly at a win.
goal="identity" (the paper's m_g ablation): m_g is the joint observation (N * obs_dim,)
and g* is one joint observation at reset with every enemy's health feature set to 0 and
every known-dead bit set to 1. Both read the bits, so with dead_bits=False they raise: to
hide the bits from the networks only, keep them and set icrl.Config(obs_columns=...), e.g.
env.columns_without_bits.

Episodes: a win is all enemies dead with at least one ally alive. With end="after" (the
course's) the episode ends one step after the battle ends (win, loss or draw), as in the
grids, so the final observation reaches the replay buffer; info["success"] (and
info["goal_reached"], the baselines' sparse reward) is True at that step after a win.
end="battle" ends the episode at the battle's last step and pays there, as JaxMARL does
(ICRL then never stores a winning observation). Otherwise an episode ends after
max_steps = 100 steps. episode_limit (101 with "after", 100 with "battle") is the longest.

Deliberate differences from jaxmarl 0.2.0, all small:
  - the known-dead bits (dead_bits=True, the default): JaxMARL zeroes a dead enemy just
    like an unseen one, so its observation cannot tell "dead" from "out of sight". The bits
    are team knowledge (every ally, also a dead one, sees them), which is what lets every
    ally's goal reach g* at a win;
  - the episode ends one step after the battle instead of at it (end="after", the default;
    end="battle" ends it at the battle, as JaxMARL), and a time-out comes after 100 steps
    rather than JaxMARL's 101 (it checks the step counter before incrementing it). So with
    "after" an episode that ends in battle is one step longer than JaxMARL's and the longest
    lasts 101 steps in both; with "battle" battles end alike, and the longest episode lasts
    100 steps against 101;
  - unit_types="teammates"|"none" (the paper's specialisation ablation) zero the own type
    bits, and also the other allies' ones for "none"; the enemies' types are always seen;
  - world_state scales positions by the map size and cooldowns by the unit's cooldown
    (JaxMARL passes raw map units and seconds), and appends the agent's one-hot id (as
    JaxMARL's MAPPO wrapper does);
  - a new cooldown's random jitter is drawn once per unit and step, not once per tick (only
    a zergling can fire twice within one step, and then both shots share the draw);
  - random numbers come from other draws of the same distributions (e.g. the heuristic
    enemy's choice of which visible unit to walk to), so runs are not bit-identical to
    JaxMARL's, only alike in distribution.
"""
from __future__ import annotations

import dataclasses
from functools import cached_property
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from minicrl.envs import ActionSpec

UNIT_NAMES = ("marine", "marauder", "stalker", "zealot", "zergling", "hydralisk")
UNIT_LETTERS = ("m", "M", "s", "Z", "z", "h")
STAT_NAMES = ("speed", "damage", "attack_range", "sight_range", "radius", "health", "cooldown")
UNIT_STATS = np.array([  # one row per unit type, columns as STAT_NAMES (jaxmarl 0.2.0)
    [3.15, 9.0, 5.0, 9.0, 0.375, 45.0, 0.61],     # marine
    [2.25, 10.0, 6.0, 10.0, 0.5625, 125.0, 1.07],  # marauder
    [4.13, 13.0, 6.0, 10.0, 0.625, 160.0, 1.87],   # stalker
    [3.15, 8.0, 2.0, 9.0, 0.5, 150.0, 0.86],       # zealot
    [4.13, 5.0, 2.0, 8.0, 0.375, 35.0, 0.5],       # zergling
    [3.15, 12.0, 5.0, 9.0, 0.625, 80.0, 0.59],     # hydralisk
], np.float32)

M, S, Z, ZG, H = 0, 2, 3, 4, 5
SCENARIOS = {  # name: (ally unit types, enemy unit types), as SMAC and JaxMARL
    "3m": ((M,) * 3, (M,) * 3),
    "2s3z": ((S, S, Z, Z, Z), (S, S, Z, Z, Z)),
    "8m": ((M,) * 8, (M,) * 8),
    "3s_vs_5z": ((S,) * 3, (Z,) * 5),
    "6h_vs_8z": ((H,) * 6, (Z,) * 8),
    "tiny": ((M,), (ZG,)),  # for tests: one marine wins against a zergling by shooting
}

MAP_SIZE = 32.0
TICKS, DT = 8, 1.0 / 16          # world ticks per env step, seconds per tick
NUM_MOVES = 5                    # north, east, south, west, stop
MOVES = np.array([[0, 1], [1, 0], [0, -1], [-1, 0], [0, 0]], np.float32)
UNIT_FEATURES, OWN_FEATURES = 7 + len(UNIT_NAMES), 4 + len(UNIT_NAMES)


class SmaxState(NamedTuple):
    x: jax.Array             # (U,) positions in map units, allies first (x and y apart:
    y: jax.Array             # (U,)  arrays with a trailing axis of 2 are slow on a CPU)
    health: jax.Array        # (U,) hit points; 0 is dead
    cooldown: jax.Array      # (U,) seconds until the weapon is ready (<= 0: ready)
    last_move: jax.Array     # (U, 2) the last step's movement direction
    last_attack: jax.Array   # (U,) int, the last step's attack action (0: none), JaxMARL's numbers
    enemy_target: jax.Array  # (E,) int, the ally each heuristic enemy keeps shooting, -1 none
    enemy_home: jax.Array    # (E, 2) where an enemy walks when it sees no ally
    t: jax.Array             # () env steps in this episode
    over: jax.Array          # () bool, the battle ended at the last step: the episode ends now
    won: jax.Array           # () bool, ... and the allies won it

    @property
    def pos(self):
        return jnp.stack([self.x, self.y], axis=-1)                    # (U, 2)


@dataclasses.dataclass(frozen=True)
class SmaxEnv:
    allies: tuple = SCENARIOS["3m"][0]    # unit type index (see UNIT_NAMES) of each ally
    enemies: tuple = SCENARIOS["3m"][1]
    max_steps: int = 100                  # battle steps before a time-out (JaxMARL's)
    unit_types: str = "all"               # type bits seen: "all", "teammates" or "none"
    goal: str = "health"                  # m_g: "health" (N, 1) or "identity" (joint obs)
    dead_bits: bool = True                # append the known-dead bits (False: JaxMARL's obs)
    end: str = "after"                    # "after": one step after the battle; "battle": at it
    is_jax = True

    def __post_init__(self):
        object.__setattr__(self, "allies", tuple(int(u) for u in self.allies))
        object.__setattr__(self, "enemies", tuple(int(u) for u in self.enemies))
        if not self.allies or not self.enemies:
            raise ValueError("a battle needs at least one ally and one enemy")
        if not set(self.allies + self.enemies) <= set(range(len(UNIT_NAMES))):
            raise ValueError(f"unit types are indices 0..{len(UNIT_NAMES) - 1} into {UNIT_NAMES}")
        if self.unit_types not in ("all", "teammates", "none"):
            raise ValueError(f"unit_types must be 'all', 'teammates' or 'none', got {self.unit_types!r}")
        if self.goal not in ("health", "identity"):
            raise ValueError(f"goal must be 'health' or 'identity', got {self.goal!r}")
        if self.end not in ("after", "battle"):
            raise ValueError(f"end must be 'after' (one step after the battle) or 'battle', got {self.end!r}")
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be a positive integer, got {self.max_steps}")

    # ---- static facts ---------------------------------------------------------------
    @property
    def num_agents(self):
        return len(self.allies)

    @property
    def num_enemies(self):
        return len(self.enemies)

    @property
    def num_units(self):
        return self.num_agents + self.num_enemies

    @property
    def obs_dim(self):
        return UNIT_FEATURES * (self.num_units - 1) + OWN_FEATURES + self.num_enemies * self.dead_bits

    @property
    def columns_without_bits(self):
        """The observation's columns before the known-dead bits: JaxMARL's observation."""
        return tuple(range(UNIT_FEATURES * (self.num_units - 1) + OWN_FEATURES))

    @property
    def action_spec(self):
        return ActionSpec("discrete", NUM_MOVES + self.num_enemies)

    @property
    def goal_dim(self):
        return 1 if self.goal == "health" else self.num_agents * self.obs_dim

    @property
    def episode_limit(self):
        return self.max_steps + (self.end == "after")

    @property
    def ws_dim(self):
        return (OWN_FEATURES + 2) * self.num_units + self.num_agents

    @cached_property
    def types(self):
        return np.array(self.allies + self.enemies)                 # (U,)

    @cached_property
    def stats(self):
        """Each unit's statistics: {name: (U,) float32 array}, names as STAT_NAMES."""
        return {name: UNIT_STATS[self.types, k] for k, name in enumerate(STAT_NAMES)}

    @cached_property
    def others(self):
        """(N, U - 1) ints: the units ally i observes, in order (other allies, then enemies)."""
        return np.array([[j for j in range(self.num_units) if j != i] for i in range(self.num_agents)])

    def require_bits(self, what):
        if not self.dead_bits:
            raise ValueError(f"{what} reads the known-dead bits, and this env has dead_bits=False: "
                             f"keep dead_bits=True and hide the bits from the networks only, with "
                             f"icrl.Config(obs_columns=env.columns_without_bits)")

    @cached_property
    def g_star(self):
        if self.goal == "health":
            return np.zeros(1, np.float32)
        self.require_bits("the identity goal g_star")
        obs = np.array(jax.jit(self.reset)(jax.random.PRNGKey(0))[0])   # (N, obs_dim)
        first = UNIT_FEATURES * (self.num_agents - 1)
        obs[:, first: first + UNIT_FEATURES * self.num_enemies: UNIT_FEATURES] = 0.0
        obs[:, -self.num_enemies:] = 1.0
        return obs.reshape(-1)

    # ---- the world ------------------------------------------------------------------
    def push_apart(self, x, y, alive):
        """Overlapping living units move apart, each by half the overlap (JaxMARL's rule).
        x, y: (U,) positions, alive: (U,) bool -> new (x, y)."""
        dx, dy = x[:, None] - x[None], y[:, None] - y[None]              # (U, U)
        dist = jnp.sqrt(dx**2 + dy**2) + jnp.eye(self.num_units) + 1e-6
        radii = self.stats["radius"]
        overlap = jax.nn.relu((radii[:, None] + radii[None]) / dist - 1.0)
        overlap = jnp.where(alive[:, None] & alive[None], overlap, 0.0)
        return (jnp.where(alive, x + (dx * overlap).sum(1) / 2, x),
                jnp.where(alive, y + (dy * overlap).sum(1) / 2, y))

    def tick(self, x, y, health, cooldown, move, target, jitter):
        """One world tick of 1/16 s, all units at once, from the tick's starting positions.

        x, y, health, cooldown: (U,); move (U, 2) directions, target (U,) the unit to shoot
        or -1, jitter (U,) the random deviation of a new cooldown. -> new (x, y, health, cooldown).
        """
        alive = health > 0
        s = self.stats
        aim = jnp.maximum(target, 0)
        in_range = (x - x[aim]) ** 2 + (y - y[aim]) ** 2 < s["attack_range"] ** 2
        fires = (target >= 0) & in_range & alive & alive[aim] & (cooldown <= 0)
        damage = jnp.zeros(self.num_units).at[aim].add(jnp.where(fires, s["damage"], 0.0))
        health = jnp.maximum(health - damage, 0.0)         # simultaneous, flat damage
        cooldown = jnp.where(fires, s["cooldown"] + jitter, cooldown - DT)
        stride = s["speed"] * DT
        x = jnp.where(alive, jnp.clip(x + move[:, 0] * stride, 0.0, MAP_SIZE), x)
        y = jnp.where(alive, jnp.clip(y + move[:, 1] * stride, 0.0, MAP_SIZE), y)
        at_edge = (x <= 0.0) | (x >= MAP_SIZE) | (y <= 0.0) | (y >= MAP_SIZE)
        health = jnp.where(at_edge, 0.0, health)           # walking into the edge kills
        return *self.push_apart(x, y, health > 0), health, cooldown

    def enemy_policy(self, key, state: SmaxState):
        """JaxMARL's heuristic enemy: shoot the closest ally in range (keeping its target while
        it stays in range), else walk towards a random visible ally, else towards home (its
        start mirrored through the map's centre). -> move (E, 2), target ally (E,) or -1."""
        N = self.num_agents
        dx, dy = state.x[None, :N] - state.x[N:, None], state.y[None, :N] - state.y[N:, None]
        dist = jnp.sqrt(dx**2 + dy**2)                                   # (E, N)
        alive = state.health > 0
        visible = (dist < self.stats["sight_range"][N:, None]) & alive[N:, None] & alive[None, :N]
        shootable = visible & (dist < self.stats["attack_range"][N:, None])
        closest = jnp.argmin(jnp.where(shootable, dist, jnp.inf), axis=1)
        kept = jnp.take_along_axis(shootable, jnp.maximum(state.enemy_target, 0)[:, None], 1)[:, 0]
        target = jnp.where((state.enemy_target >= 0) & kept, state.enemy_target, closest)
        target = jnp.where(shootable.any(1), target, -1)
        chase = jax.random.categorical(key, jnp.where(visible, 0.0, -jnp.inf), axis=1)   # (E,)
        seen = visible.any(1)
        to_x = jnp.where(seen, state.x[chase], state.enemy_home[:, 0]) - state.x[N:]
        to_y = jnp.where(seen, state.y[chase], state.enemy_home[:, 1]) - state.y[N:]
        heading = jnp.argmax(jnp.stack([to_y, to_x, -to_y, -to_x], axis=1), axis=1)  # best of N/E/S/W
        move = jnp.where((target >= 0)[:, None], 0.0, jnp.asarray(MOVES)[heading])
        return move, target

    def reset(self, key):
        """Allies around (8, 16), enemies around (24, 16), +-2 in x and y, full health."""
        N, E, U = self.num_agents, self.num_enemies, self.num_units
        centre = MAP_SIZE / 2
        start_x = np.where(np.arange(U) < N, centre / 2, centre * 1.5)
        jitter = jax.random.uniform(key, (2, U), minval=-2.0, maxval=2.0)
        x, y = self.push_apart(start_x + jitter[0], centre + jitter[1], jnp.ones(U, bool))
        state = SmaxState(
            x=x, y=y, health=jnp.asarray(self.stats["health"]), cooldown=jnp.zeros(U),
            last_move=jnp.zeros((U, 2)), last_attack=jnp.zeros(U, jnp.int32),
            enemy_target=jnp.full(E, -1, jnp.int32), enemy_home=MAP_SIZE - jnp.stack([x[N:], y[N:]], axis=1),
            t=jnp.array(0, jnp.int32), over=jnp.array(False), won=jnp.array(False))
        return self.observe(state), state

    def step(self, key, state: SmaxState, actions):
        """actions: (N,) ints in 0..4+E. Returns (obs, state, done, info), reset on done."""
        actions = self.check_actions(actions)
        N = self.num_agents
        k_enemy, k_jitter, k_reset = jax.random.split(key, 3)
        ally_target = jnp.where(actions >= NUM_MOVES, N + actions - NUM_MOVES, -1)
        ally_move = jnp.asarray(MOVES)[jnp.minimum(actions, NUM_MOVES - 1)]
        enemy_move, enemy_target = self.enemy_policy(k_enemy, state)
        move = jnp.concatenate([ally_move, enemy_move])                        # (U, 2)
        target = jnp.concatenate([ally_target, enemy_target])                  # (U,)
        # JaxMARL's numbering of attack actions: an enemy's k-th target is ally N - 1 - k
        last_attack = jnp.concatenate([
            jnp.where(actions >= NUM_MOVES, actions, 0),
            jnp.where(enemy_target >= 0, NUM_MOVES + N - 1 - enemy_target, 0)])
        # a new cooldown is jittered by U(-1, 2) ticks, as in pysc2 and JaxMARL (one draw per
        # unit and step: only a zergling can fire twice in a step, and then reuses it)
        jitter = jax.random.uniform(k_jitter, (self.num_units,), minval=-DT, maxval=2 * DT)
        x, y, health, cooldown = jax.lax.fori_loop(
            0, TICKS, lambda _, w: self.tick(*w, move, target, jitter),
            (state.x, state.y, state.health, state.cooldown))
        alive, t = health > 0, state.t + 1
        allies_dead, enemies_dead = ~alive[:N].any(), ~alive[N:].any()
        over = allies_dead | enemies_dead
        after = SmaxState(x, y, health, cooldown, move, last_attack, enemy_target, state.enemy_home,
                          t, over, enemies_dead & ~allies_dead)
        done, success = episode_end(self.end, state, over, enemies_dead & ~allies_dead, t >= self.max_steps)
        _, reset_state = self.reset(k_reset)
        next_state = jax.tree.map(lambda r, s: jnp.where(done, r, s), reset_state, after)
        return self.observe(next_state), next_state, done, {"success": success, "goal_reached": success}

    def check_actions(self, actions):
        """(N,) integer actions, or a ValueError that says what was expected."""
        actions = jnp.asarray(actions)
        n = self.action_spec.size
        if actions.shape != (self.num_agents,) or not jnp.issubdtype(actions.dtype, jnp.integer):
            raise ValueError(f"actions must be ({self.num_agents},) integers in 0..{n - 1}, one per "
                             f"ally, got {actions.dtype} {actions.shape}")
        if not isinstance(actions, jax.core.Tracer) and bool(((actions < 0) | (actions >= n)).any()):
            raise ValueError(f"actions must lie in 0..{n - 1} (0-3 move, 4 stop, 5+k attack enemy k), "
                             f"got {np.asarray(actions)}")
        return actions

    def action_mask(self, state: SmaxState):
        """(N, 5 + E) bool: living allies may move and stop, and attack living enemies in range;
        a dead ally may only stop (4)."""
        N = self.num_agents
        alive = state.health > 0
        d2 = (state.x[:N, None] - state.x[None, N:]) ** 2 + (state.y[:N, None] - state.y[None, N:]) ** 2
        attack = (d2 < self.stats["attack_range"][:N, None] ** 2) & alive[None, N:] & alive[:N, None]
        moves = jnp.broadcast_to(alive[:N, None], (N, NUM_MOVES)).at[:, NUM_MOVES - 1].set(True)
        return jnp.concatenate([moves, attack], axis=1)

    # ---- what the agents see --------------------------------------------------------
    def unit_features(self, state: SmaxState):
        """The features of every unit that an observer may see, except the relative position:
        (U, 11) health fraction, last move (2), last attack, cooldown fraction, type one-hot."""
        s = self.stats
        num_actions = np.where(np.arange(self.num_units) < self.num_agents,
                               NUM_MOVES + self.num_enemies, NUM_MOVES + self.num_agents)
        return jnp.concatenate([
            (state.health / s["health"])[:, None], state.last_move,
            (state.last_attack / (num_actions - 1))[:, None],
            jnp.clip(state.cooldown / s["cooldown"], 0.0, 1.0)[:, None],
            jnp.asarray(np.eye(len(UNIT_NAMES))[self.types], jnp.float32)], axis=1)

    def observe(self, state: SmaxState):
        """Every ally's observation (N, obs_dim), in the layout of the module docstring."""
        N, U = self.num_agents, self.num_units
        alive = state.health > 0
        sight = self.stats["sight_range"][:N, None]
        dx, dy = state.x[None] - state.x[:N, None], state.y[None] - state.y[:N, None]  # (N, U)
        seen = (dx**2 + dy**2 < sight**2) & alive[:N, None] & alive[None]
        feats = self.unit_features(state)                                    # (U, 11)
        type_seen = np.ones((U, UNIT_FEATURES))                              # the ablation
        type_seen[:N, 7:] = self.unit_types != "none"
        pairs = jnp.concatenate([
            jnp.broadcast_to(feats[None, :, :1], (N, U, 1)), (dx / sight)[..., None], (dy / sight)[..., None],
            jnp.broadcast_to(feats[None, :, 1:], (N, U, feats.shape[1] - 1))], axis=2)
        pairs = jnp.where(seen[..., None], pairs * type_seen, 0.0)          # (N, U, 13)
        others = pairs[np.arange(N)[:, None], self.others]                  # (N, U - 1, 13)
        own = jnp.concatenate([feats[:N, :1], state.pos[:N] / MAP_SIZE, feats[:N, 4:5],
                               feats[:N, 5:] * (self.unit_types == "all")], axis=1)
        own = jnp.where(alive[:N, None], own, 0.0)                          # (N, 10)
        known_dead = jnp.broadcast_to(~alive[N:], (N, self.num_enemies))[:, :self.num_enemies * self.dead_bits]
        return jnp.concatenate([others.reshape(N, -1), own, known_dead.astype(jnp.float32)], axis=1)

    def m_g(self, obs):
        """Goal map. obs (N, obs_dim) -> (N, 1) each ally's observed remaining enemy health in
        [0, 1], or, for goal="identity", the joint observation (N * obs_dim,)."""
        self.require_bits("m_g")
        if self.goal == "identity":
            return obs.reshape(-1)
        first = UNIT_FEATURES * (self.num_agents - 1)
        health = obs[:, first: first + UNIT_FEATURES * self.num_enemies: UNIT_FEATURES]  # (N, E)
        dead = obs[:, -self.num_enemies:] > 0.5
        remaining = jnp.where(dead, 0.0, jnp.where(health > 0, health, 1.0))  # unseen: full
        return remaining.mean(1, keepdims=True)

    def world_state(self, state: SmaxState):
        """(N, ws_dim) for a centralised critic (MAPPO): every unit's health fraction,
        position / 32, cooldown fraction and type one-hot (zero when dead), team and type
        index, then the agent's one-hot id."""
        N, U = self.num_agents, self.num_units
        feats = self.unit_features(state)
        units = jnp.concatenate([feats[:, :1], state.pos / MAP_SIZE, feats[:, 4:]], axis=1)
        units = jnp.where((state.health > 0)[:, None], units, 0.0)            # (U, 10)
        teams = (np.arange(U) >= N).astype(np.float32)
        shared = jnp.concatenate([units.reshape(-1), teams, self.types.astype(np.float32)])
        return jnp.concatenate([jnp.broadcast_to(shared, (N, shared.shape[0])), jnp.eye(N)], axis=1)

    # ---- pictures -------------------------------------------------------------------
    def render(self, state: SmaxState, ax=None, title=None):
        """Draw one state with matplotlib: allies blue, enemies red, circles of the unit's
        radius, faded by lost health, a line from each unit that shot in the last step to
        its target. Dead units are grey crosses. Returns the axes."""
        import matplotlib.pyplot as plt
        from matplotlib.patches import Circle

        ax = ax if ax is not None else plt.subplots(figsize=(4, 4))[1]
        ax.clear()
        pos, health = np.asarray(state.pos), np.asarray(state.health)
        attack = np.asarray(state.last_attack)
        N = self.num_agents
        frac = health / self.stats["health"]
        for u in range(self.num_units):  # drawing, not simulation: a loop over units is fine here
            color = "tab:blue" if u < N else "tab:red"
            if health[u] <= 0:
                ax.plot(*pos[u], marker="x", color="grey")
                continue
            ax.add_patch(Circle(pos[u], self.stats["radius"][u] * 1.5, color=color,
                                alpha=0.3 + 0.7 * frac[u]))
            ax.text(*pos[u], UNIT_LETTERS[self.types[u]], ha="center", va="center",
                    fontsize=7, color="white")
            if attack[u] >= NUM_MOVES:
                k = attack[u] - NUM_MOVES
                target = N + k if u < N else N - 1 - k
                ax.plot(*zip(pos[u], pos[target]), color=color, lw=0.8, alpha=0.7)
        ax.text(0.5, MAP_SIZE - 0.5, "allies", color="tab:blue", fontsize=7, va="top")
        ax.text(MAP_SIZE - 0.5, MAP_SIZE - 0.5, "enemies", color="tab:red", fontsize=7, va="top", ha="right")
        ax.set(xlim=(0, MAP_SIZE), ylim=(0, MAP_SIZE), aspect="equal", xticks=[], yticks=[])
        ax.set_title(title if title is not None else f"step {int(state.t)}", fontsize=9)
        return ax


def episode_end(end, state, over, won, time_out):
    """(done, success) of a step whose battle is `over` (and `won`) now, after `state`, the
    last step's, which carries .over and .won; `time_out` is the episode limit. end="after"
    ends the episode one step after the battle (the winning state was observed at the last
    step); "battle" ends it at the battle and pays there, as JaxMARL. Both engines use it."""
    if end == "after":
        return state.over | (time_out & ~over), state.won
    return over | time_out, won


def make(name: str, **kwargs):
    """A SMAX-lite scenario by SMAC name, e.g. make("3m"); kwargs go to SmaxEnv."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown SMAX scenario {name!r}; known scenarios: {', '.join(SCENARIOS)}")
    allies, enemies = SCENARIOS[name]
    return SmaxEnv(allies=allies, enemies=enemies, **kwargs)
