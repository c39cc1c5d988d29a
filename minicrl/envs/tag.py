"""Tag on real 2D physics (pymunk 7): predators learn to catch a faster, fleeing prey.

The paper's MPE Tag in its FACMAC variant (Appendix "MPE Tag"): the predators are the agents,
driven by one shared policy with continuous actions; the prey follows a scripted escape
heuristic; circular obstacles; everything inside walls. MPE's constants (its simple_tag):
predator radius 0.075, top speed 1.0, acceleration 3; prey radius 0.05, top speed 1.3,
acceleration 4; obstacles of radius 0.2; view radius 1.5; one env step = 0.1 s.

Physics. Every body is a pymunk circle with mass, so bodies bump, push and slide along
obstacles and walls (friction). An action a in [-1, 1]^2 asks for the velocity a * top speed;
a force-capped controller F = m * clip(k (v_target - v), |.| <= acceleration) pulls towards
it, so inertia is real and the env never writes a body's velocity while it runs. Walls are
thick boxes and each env step is `substeps` physics steps, so nothing tunnels out.
Obstacles are kinematic bodies, moved only by a reset (new positions every episode, as
MPE's landmarks).

The prey flees: each step it tries 16 headings and takes the one whose look-ahead point is
farthest from the nearest predator, less a penalty near walls and obstacles (plus a little
noise to break ties), and runs that way at its top speed.

Speed. All arenas of a batch live far apart in ONE pymunk.Space (one C-level `space.step`
advances them all); body state moves in and out in bulk through `pymunk.batch`; prey and
observations are numpy over the whole batch. A reset writes positions, never copies a Space.

Observation of predator i (arena coordinates, obs_dim = 4 + 3 (N - 1) + 5 + 3 K):
    own position (2), own velocity (2),
    each other predator: relative position (2), seen (1),
    the prey: relative position (2), velocity (2), seen (1),
    each obstacle: relative position (2), seen (1).
An entity farther than view_radius (centre to centre) reads as zeros with seen = 0, so a
zero relative position never means "in contact".

Goal map m_g: the centre-to-centre distance from the closest predator that sees the prey to
the prey, or UNSEEN_DISTANCE when none sees it; goal_dim 1, the commanded goal g* = 0.
`predator_distances` gives every predator's own distance, (N, 1): an alternative goal map
with one goal per predator, which the benchmark compares (`icrl_each`).

Tags. A tag is a predator-prey contact, seen by a pymunk collision callback
(`space.on_collision`, pre_solve runs at every physics step while two shapes touch); a
(predator, prey) pair counts one tag per env step while it touches during any substep.
info per step, all (E,): "tags" (pairs in contact), "goal_reached" (tags > 0, the sparse
reward), "success" (at the step that ends an episode with at least one tag), and
"mpe_return" (the MPE reward summed over predators: +10 per contact to each predator, so
10 * N * tags: the team total).

Episodes last exactly `episode_limit` = 50 steps (5 s): MPE's 26 steps (2.6 s) let a
predator cross the arena about once, too short to corner a prey that is 30% faster. A
chaser that corners the prey holds the contact for many steps, so report the fraction of
episodes with a tag beside tags (random play and the greedy chaser: benchmarks/tag.py,
benchmarks/results/tag.json).
"""
from __future__ import annotations

import dataclasses
from functools import lru_cache
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pymunk
import pymunk.batch

from minicrl.envs import ActionSpec, BatchedEnv

UNSEEN_DISTANCE = 5.0   # m_g when no predator sees the prey: more than any seen distance (1.5)
PREDATOR, PREY, OBSTACLE, WALL = 1, 2, 3, 4     # pymunk collision types
WALL_THICKNESS = 0.5    # far more than a body moves in one substep (~0.03)
HEADINGS = np.stack([np.cos(np.arange(16) * np.pi / 8), np.sin(np.arange(16) * np.pi / 8)], -1)
FIELDS = pymunk.batch.BodyFields


@dataclasses.dataclass(frozen=True)
class TagEnv:
    """Tag with `num_predators` agents, one prey and `num_obstacles` obstacles.

    Lengths in MPE units, times in seconds; `arena` is the half side of the square.
    """
    num_predators: int = 3
    num_obstacles: int = 2
    arena: float = 1.0            # half side: the arena is [-arena, arena]^2
    view_radius: float = 1.5      # centre to centre
    predator_radius: float = 0.075
    prey_radius: float = 0.05
    obstacle_radius: float = 0.2
    predator_speed: float = 1.0   # top speed, units/s
    prey_speed: float = 1.3
    predator_accel: float = 3.0   # the controller's force cap over the mass (1), units/s^2
    prey_accel: float = 4.0
    gain: float = 10.0            # 1/s, how hard the controller pulls towards the target velocity
    dt: float = 0.1               # seconds per env step
    substeps: int = 4             # physics steps per env step
    episode_limit: int = 50       # steps per episode, fixed
    prey_lookahead: float = 0.3   # how far ahead the prey scores each heading
    prey_margin: float = 0.15     # clearance the prey keeps from walls and obstacles
    is_jax = False
    goal_dim = 1
    g_star = np.zeros(1, np.float32)
    action_spec = ActionSpec("continuous", 2)

    def __post_init__(self):
        if self.num_predators < 1 or self.num_obstacles < 0 or self.substeps < 1 or self.episode_limit < 1:
            raise ValueError("num_predators, substeps and episode_limit must be positive, num_obstacles >= 0")
        if self.arena <= self.obstacle_radius or min(self.view_radius, self.dt) <= 0:
            raise ValueError("arena, view_radius and dt must be positive and the arena larger than an obstacle")

    # ---- static facts ----------------------------------------------------------------
    @property
    def num_agents(self):
        return self.num_predators

    @property
    def num_entities(self):
        """Bodies per arena, in this order: predators, the prey, obstacles."""
        return self.num_predators + 1 + self.num_obstacles

    @property
    def prey_slot(self):
        """Where the prey's (rel x, rel y, vx, vy, seen) start in an observation."""
        return 4 + 3 * (self.num_predators - 1)

    @property
    def obs_dim(self):
        return self.prey_slot + 5 + 3 * self.num_obstacles

    @property
    def radii(self):
        """(M,) radius of each body of an arena."""
        n, k = self.num_predators, self.num_obstacles
        return np.array([self.predator_radius] * n + [self.prey_radius] + [self.obstacle_radius] * k)

    @property
    def spacing(self):
        """Distance between neighbouring arenas' centres in a shared Space: walls never touch."""
        return 2 * self.arena + 4 * WALL_THICKNESS

    # ---- the goal map ----------------------------------------------------------------
    def m_g(self, obs):
        """Distance from the closest predator that sees the prey. obs: (N, obs_dim) -> (1,)."""
        return self.predator_distances(obs).min(0)

    def predator_distances(self, obs):
        """Each predator's own distance to the prey, UNSEEN_DISTANCE where it does not see it.
        obs: (N, obs_dim) -> (N, 1). m_g is their minimum; as a goal map of its own (one goal
        per predator, benchmarks/tag.py's `icrl_each`) it asks every predator for a contact."""
        rel, seen = obs[:, self.prey_slot: self.prey_slot + 2], obs[:, self.prey_slot + 4]
        return jnp.where(seen > 0.5, jnp.sqrt((rel**2).sum(-1)), UNSEEN_DISTANCE)[:, None]

    def world_state(self, state: TagState):
        """MAPPO's critic input (E, N, 4 M + 1 + N): every body's arena position and velocity
        and the fraction of the episode left (the global state), then the agent's one-hot."""
        E, n = state.pos.shape[0], self.num_predators
        left = 1.0 - state.t[:, None] / self.episode_limit
        world = np.concatenate([state.pos.reshape(E, -1), state.vel.reshape(E, -1), left], -1)
        world = np.broadcast_to(world[:, None], (E, n, world.shape[-1]))
        return np.concatenate([world, np.broadcast_to(np.eye(n), (E, n, n))], -1).astype(np.float32)

    def render(self, state: TagState, index=0, size=240):
        """Arena `index` of a batch as an RGB image (size, size, 3) uint8: predators red, the
        prey green, obstacles grey, walls black. The pixel grid is cached."""
        xy = pixel_grid(size, self.arena)                                    # (size, size, 2)
        img = np.empty((size, size, 3), np.uint8)
        img[:] = COLOURS["wall"]
        img[(np.abs(xy) <= self.arena).all(-1)] = COLOURS["floor"]
        kinds = ["predator"] * self.num_predators + ["prey"] + ["obstacle"] * self.num_obstacles
        for p, r, kind in zip(state.pos[index], self.radii, kinds):
            img[((xy - p) ** 2).sum(-1) <= r**2] = COLOURS[kind]
        return img

    def batched(self, num_envs, one_space=True):
        """`num_envs` arenas behind BatchedEnv; one_space=False gives each arena its own
        Space (for the benchmark; the same numpy code otherwise)."""
        world = TagWorld(self, num_envs, one_space)
        return BatchedEnv(world.reset, world.step, world.action_mask, is_jax=False,
                          world_state=self.world_state)


class TagState(NamedTuple):
    """A snapshot of the batch after a step (the pymunk Space holds the live bodies)."""
    pos: np.ndarray           # (E, M, 2) arena coordinates of predators, prey, obstacles
    vel: np.ndarray           # (E, M, 2)
    t: np.ndarray             # (E,) steps taken in the current episode
    episode_tags: np.ndarray  # (E,) tags so far in the current episode
    version: int              # which step of the world this snapshot is; stepping needs the latest


# ----------------------------------------------------------------------------------------
# Pure numpy pieces, batched over arenas E (the gym-style benchmark env reuses them with E = 1)
# ----------------------------------------------------------------------------------------
def sample_layout(rng, env: TagEnv, num_envs, tries=200):
    """Random positions of every body, 0.05 apart at least. -> (E, M, 2) arena coordinates.

    Bodies are placed one at a time, the largest (obstacles) first; a body that lands on an
    earlier one is drawn again, in the arenas where it did.
    """
    radii = env.radii
    half = env.arena - radii - 0.05                                   # (M,) keep off the walls
    pos, placed = np.zeros((num_envs, env.num_entities, 2)), []
    for m in np.argsort(-radii, kind="stable"):
        redo = np.ones(num_envs, bool)
        for _ in range(tries):
            pos[redo, m] = rng.uniform(-half[m], half[m], (redo.sum(), 2))
            gap = np.linalg.norm(pos[:, placed] - pos[:, m, None], axis=-1) - radii[placed] - radii[m]
            redo = (gap < 0.05).any(-1)                                # (E,)
            if not redo.any():
                break
        else:
            raise RuntimeError("could not place the bodies without overlap: the arena is too crowded")
        placed.append(m)
    return pos


def flee_heading(rng, env: TagEnv, pos):
    """The prey's escape heading. pos: (E, M, 2) -> (E, 2) unit vectors.

    Score of each of 16 headings h: distance from the look-ahead point p + L h to the nearest
    predator, minus a penalty for coming within prey_margin of a wall or an obstacle.
    """
    n = env.num_predators
    ahead = pos[:, n, None] + env.prey_lookahead * HEADINGS                   # (E, H, 2)
    nearest = np.linalg.norm(ahead[:, :, None] - pos[:, None, :n], axis=-1).min(-1)  # (E, H)
    wall_gap = env.arena - env.prey_radius - np.abs(ahead)                    # (E, H, 2)
    penalty = np.maximum(env.prey_margin - wall_gap, 0).sum(-1)
    if env.num_obstacles:
        obstacles = pos[:, None, n + 1:]                                      # (E, 1, K, 2)
        gap = np.linalg.norm(ahead[:, :, None] - obstacles, axis=-1) - env.obstacle_radius - env.prey_radius
        penalty = penalty + np.maximum(env.prey_margin - gap, 0).sum(-1)
    score = nearest - 5.0 * penalty + 0.01 * rng.standard_normal(nearest.shape)
    return HEADINGS[np.argmax(score, axis=-1)]


def target_velocities(env: TagEnv, actions, prey_heading):
    """Velocity each body is asked for. actions: (E, N, 2) in [-1, 1], prey_heading: (E, 2)
    -> (E, M, 2); an action longer than 1 is shortened, so diagonals are not faster."""
    length = np.maximum(np.linalg.norm(actions, axis=-1, keepdims=True), 1.0)
    E = actions.shape[0]
    return np.concatenate([actions / length * env.predator_speed, prey_heading[:, None] * env.prey_speed,
                           np.zeros((E, env.num_obstacles, 2))], axis=1)


def drive_forces(env: TagEnv, vel, target):
    """Force-capped velocity control. vel, target: (E, M, 2) -> forces (E, M, 2); 0 on obstacles."""
    n, k = env.num_predators, env.num_obstacles
    accel = np.array([env.predator_accel] * n + [env.prey_accel] + [0.0] * k)[:, None]  # (M, 1)
    want = env.gain * (target - vel)
    norm = np.maximum(np.linalg.norm(want, axis=-1, keepdims=True), 1e-9)
    return want * np.minimum(1.0, accel / norm)          # every body has mass 1


def observe(env: TagEnv, pos, vel):
    """Each predator's partial view. pos, vel: (E, M, 2) arena coordinates -> (E, N, obs_dim)."""
    n = env.num_predators
    own_p, own_v = pos[:, :n], vel[:, :n]                                    # (E, N, 2)
    rel = pos[:, None, :, :] - own_p[:, :, None, :]                          # (E, N, M, 2)
    seen = (np.linalg.norm(rel, axis=-1) <= env.view_radius)[..., None]     # (E, N, M, 1)
    rel = np.where(seen, rel, 0.0)
    others = np.array([[j for j in range(n) if j != i] for i in range(n)], int).reshape(n, n - 1)
    idx = np.arange(n)[:, None]
    mates = np.concatenate([rel[:, idx, others], seen[:, idx, others]], -1)  # (E, N, N-1, 3)
    prey_v = np.where(seen[:, :, n], vel[:, None, n], 0.0)                   # (E, N, 2)
    prey = np.concatenate([rel[:, :, n], prey_v, seen[:, :, n]], -1)         # (E, N, 5)
    obst = np.concatenate([rel[:, :, n + 1:], seen[:, :, n + 1:]], -1)       # (E, N, K, 3)
    E = pos.shape[0]
    return np.concatenate([own_p, own_v, mates.reshape(E, n, -1), prey, obst.reshape(E, n, -1)],
                          -1).astype(np.float32)


def check_actions(env: TagEnv, actions, num_envs):
    """Actions as a float (E, N, 2) numpy array, or a sentence saying what is wrong."""
    actions = np.asarray(actions, dtype=np.float64)
    want = (num_envs, env.num_predators, 2)
    if actions.shape != want:
        raise ValueError(f"actions must have shape (num_envs, num_predators, 2) = {want}, got {actions.shape}")
    if not np.isfinite(actions).all():
        raise ValueError("actions contain nan or inf: every action must be a finite (x, y) in [-1, 1]")
    return np.clip(actions, -1.0, 1.0)


def numpy_rng(key):
    """A numpy Generator seeded from a JAX key (raw uint32 or typed)."""
    if jnp.issubdtype(getattr(key, "dtype", np.uint32), jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    return np.random.default_rng(np.asarray(key, dtype=np.uint32).ravel())


# ----------------------------------------------------------------------------------------
# The pymunk side
# ----------------------------------------------------------------------------------------
def build_arena(space: pymunk.Space, env: TagEnv, centre):
    """Walls, predators, prey and obstacles of one arena centred at `centre` (world
    coordinates). Returns the M new bodies in order and the predators' shapes."""
    cx, cy = centre
    a, w = env.arena, WALL_THICKNESS
    for dx, dy, hx, hy in ((-(a + w / 2), 0, w / 2, a + w), (a + w / 2, 0, w / 2, a + w),
                           (0, -(a + w / 2), a + w, w / 2), (0, a + w / 2, a + w, w / 2)):
        corners = [(cx + dx + sx * hx, cy + dy + sy * hy) for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
        wall = pymunk.Poly(space.static_body, corners)
        wall.collision_type, wall.friction, wall.elasticity = WALL, 0.5, 0.3
        space.add(wall)
    bodies, predator_shapes = [], []
    kinds = [PREDATOR] * env.num_predators + [PREY] + [OBSTACLE] * env.num_obstacles
    for kind, radius in zip(kinds, env.radii):
        if kind == OBSTACLE:
            body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        else:
            body = pymunk.Body(1.0, pymunk.moment_for_circle(1.0, 0, radius))
        body.position = (cx, cy)
        shape = pymunk.Circle(body, radius)
        shape.collision_type, shape.friction, shape.elasticity = kind, 0.5, 0.3
        space.add(body, shape)
        bodies.append(body)
        if kind == PREDATOR:
            predator_shapes.append(shape)
    return bodies, predator_shapes


def new_space():
    space = pymunk.Space()
    space.collision_slop = 0.002   # pymunk's default 0.1 suits pixels; ours are MPE units
    return space


class TagWorld:
    """The live batch: E arenas in one Space (or one Space each), bulk IO, tags from callbacks."""

    def __init__(self, env: TagEnv, num_envs, one_space=True):
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs}")
        self.env, self.num_envs = env, int(num_envs)
        groups = [range(self.num_envs)] if one_space else [[e] for e in range(self.num_envs)]
        self.spaces, self.predator_index = [], {}
        self.centres = np.stack([np.arange(self.num_envs) * env.spacing, np.zeros(self.num_envs)], -1)
        for group in groups:
            space = new_space()
            for e in group:
                _, shapes = build_arena(space, env, self.centres[e])
                self.predator_index.update({s: (e, i) for i, s in enumerate(shapes)})
            space.on_collision(PREDATOR, PREY, pre_solve=self.touch)
            self.spaces.append(space)
        self.sizes = [len(g) for g in groups]
        self.contact = np.zeros((self.num_envs, env.num_predators), bool)   # (E, N) this env step
        # two buffers: a read appends into pymunk's own array, a write points the buffer at
        # numpy memory, which pymunk must then never grow (it would free memory it doesn't own)
        self.read_buffer, self.write_buffer = pymunk.batch.Buffer(), pymunk.batch.Buffer()
        self.version = 0

    def touch(self, arbiter, space, data):
        """pre_solve callback: runs at every physics step in which a predator touches the prey."""
        self.contact[self.predator_index[arbiter.shapes[0]]] = True

    # ---- bulk IO: records follow the order bodies were added, the static body last ----
    def read(self):
        """Positions and velocities of every body. -> pos, vel (E, M, 2) arena coordinates."""
        rows = []
        for space in self.spaces:
            self.read_buffer.clear()
            pymunk.batch.get_space_bodies(space, FIELDS.POSITION | FIELDS.VELOCITY, self.read_buffer)
            rows.append(np.frombuffer(self.read_buffer.float_buf(), np.float64).reshape(-1, 4)[:-1].copy())
        data = np.concatenate(rows).reshape(self.num_envs, self.env.num_entities, 4)
        return data[..., :2] - self.centres[:, None], data[..., 2:].copy()

    def write(self, fields, values):
        """values: (E, M, k) floats in the layout of `fields`; the static body gets zeros."""
        values = values.reshape(self.num_envs * self.env.num_entities, -1)
        start = 0
        for space, size in zip(self.spaces, self.sizes):
            rows = size * self.env.num_entities
            block = np.concatenate([values[start: start + rows], np.zeros((1, values.shape[1]))])
            self.write_buffer.set_float_buf(np.ascontiguousarray(block, np.float64))
            pymunk.batch.set_space_bodies(space, fields, self.write_buffer)
            start += rows

    def place(self, pos, which):
        """Teleport the arenas `which` (E,) bool to `pos` (E, M, 2), at rest."""
        old_pos, old_vel = self.read()
        pos = np.where(which[:, None, None], pos, old_pos) + self.centres[:, None]
        vel = np.where(which[:, None, None], 0.0, old_vel)
        E, M = pos.shape[:2]
        # layout of ANGLE | POSITION | VELOCITY | ANGULAR_VELOCITY: angle, x, y, vx, vy, w
        zeros = np.zeros((E, M, 1))
        self.write(FIELDS.ANGLE | FIELDS.POSITION | FIELDS.VELOCITY | FIELDS.ANGULAR_VELOCITY,
                   np.concatenate([zeros, pos, vel, zeros], -1))

    # ---- the BatchedEnv functions ------------------------------------------------------
    def reset(self, key):
        """key -> obs (E, N, obs_dim), state. Every arena gets a fresh random layout."""
        rng = numpy_rng(key)
        self.place(sample_layout(rng, self.env, self.num_envs), np.ones(self.num_envs, bool))
        zeros = np.zeros(self.num_envs, int)
        return self.snapshot(zeros, zeros)

    def snapshot(self, t, episode_tags):
        pos, vel = self.read()
        self.version += 1
        return observe(self.env, pos, vel), TagState(pos, vel, t, episode_tags, self.version)

    def step(self, key, state: TagState, actions):
        """One env step of every arena: `substeps` physics steps with the action held.
        -> obs, state, done (E,), info; an arena whose episode ends is reset at once."""
        if state.version != self.version:
            raise ValueError("step needs the state returned by this batch's latest reset or step "
                             "(the pymunk Space holds the bodies, so an old state cannot be replayed)")
        env, rng = self.env, numpy_rng(key)
        actions = check_actions(env, actions, self.num_envs)
        target = target_velocities(env, actions, flee_heading(rng, env, state.pos))
        self.contact[:] = False
        for _ in range(env.substeps):         # pymunk clears forces after every physics step
            self.write(FIELDS.FORCE, drive_forces(env, self.read()[1], target))
            for space in self.spaces:
                space.step(env.dt / env.substeps)
        tags = self.contact.sum(-1)                                          # (E,)
        t, episode_tags = state.t + 1, state.episode_tags + tags
        done = t >= env.episode_limit
        info = {"tags": tags, "goal_reached": tags > 0, "success": done & (episode_tags > 0),
                "mpe_return": 10.0 * env.num_predators * tags}
        if done.any():
            self.place(sample_layout(rng, env, self.num_envs), done)
        obs, state = self.snapshot(np.where(done, 0, t), np.where(done, 0, episode_tags))
        return obs, state, done, info

    def action_mask(self, state):
        return np.ones((self.num_envs, self.env.num_predators, 0), bool)   # continuous: no mask


# ----------------------------------------------------------------------------------------
# Policies and their evaluation. A policy maps (key, obs (E, N, obs_dim)) -> actions (E, N, 2).
# ----------------------------------------------------------------------------------------
def greedy_policy(env: TagEnv):
    """The scripted chaser, a baseline: run at the prey when you see it, else keep going the
    way you move (a fresh random heading when slow, e.g. after bumping into a wall)."""
    p = env.prey_slot

    def policy(key, obs):
        obs = np.asarray(obs)
        rel, seen, vel = obs[..., p: p + 2], obs[..., p + 4: p + 5] > 0.5, obs[..., 2:4]
        moving = np.linalg.norm(vel, axis=-1, keepdims=True) > 0.3 * env.predator_speed
        way = np.where(seen, rel, np.where(moving, vel, numpy_rng(key).standard_normal(vel.shape)))
        return way / np.maximum(np.linalg.norm(way, axis=-1, keepdims=True), 1e-9)
    return policy


def random_policy(env: TagEnv):
    """Uniform actions in [-1, 1]^2."""
    return lambda key, obs: numpy_rng(key).uniform(-1, 1, (*np.shape(obs)[:2], 2))


def evaluate_policy(env: TagEnv, policy, key, num_envs=256):
    """One episode in each of `num_envs` arenas. -> dict: "tags" (E,) per episode,
    "tags_per_episode", "episodes_with_tag" (fraction), "return" (mean MPE team return), and
    "steps_with_tag" (mean steps per episode with at least one contact: the steps at which m_g
    reads a contact, however many predators touch the prey)."""
    envs = env.batched(num_envs)
    k_reset, key = jax.random.split(key)
    obs, state = envs.reset(k_reset)
    tags, contact_steps = np.zeros(num_envs), np.zeros(num_envs)
    for k in jax.random.split(key, env.episode_limit):
        k_act, k_env = jax.random.split(k)
        obs, state, _, info = envs.step(k_env, state, policy(k_act, obs))
        tags += info["tags"]
        contact_steps += info["tags"] > 0
    return {"tags": tags, "tags_per_episode": tags.mean(), "episodes_with_tag": (tags > 0).mean(),
            "return": 10.0 * env.num_predators * tags.mean(), "steps_with_tag": contact_steps.mean()}


# ----------------------------------------------------------------------------------------
# Pictures: render(state) -> RGB array, with the pixel grid cached
# ----------------------------------------------------------------------------------------
COLOURS = {"predator": (214, 39, 40), "prey": (44, 160, 44), "obstacle": (110, 110, 110),
           "floor": (245, 245, 240), "wall": (40, 40, 40)}


@lru_cache(maxsize=8)
def pixel_grid(size, arena):
    """Arena coordinates (x, y) of every pixel centre of a size x size image, (size, size, 2)."""
    border = 0.08 * arena
    axis = np.linspace(-arena - border, arena + border, size)
    x, y = np.meshgrid(axis, axis[::-1])
    return np.stack([x, y], -1)


# ----------------------------------------------------------------------------------------
# The variants
# ----------------------------------------------------------------------------------------
def tag3(**kwargs):
    """MPE Tag (FACMAC): 3 predators, 1 prey, 2 obstacles."""
    return TagEnv(**{"num_predators": 3, "num_obstacles": 2, **kwargs})


def tag6(**kwargs):
    """6 predators, 1 prey, 4 obstacles. FACMAC's 6-predator map has 2 prey; we keep one prey
    so that m_g, the observation layout and 'tags per episode' mean the same as in tag:3."""
    return TagEnv(**{"num_predators": 6, "num_obstacles": 4, **kwargs})


def tiny(**kwargs):
    """For tests: 3 predators in a smaller arena (half side 0.8), one obstacle, a prey slower
    than the predators (0.7), 25-step episodes; learning shows within a minute."""
    return TagEnv(**{"num_predators": 3, "num_obstacles": 1, "arena": 0.8, "prey_speed": 0.7,
                     "prey_accel": 3.0, "episode_limit": 25, **kwargs})
