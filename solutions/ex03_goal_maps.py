"""Exercise 03, answered: choosing the goal map m_g (the paper's Section 4 and appendices).

A goal map turns the joint observation of all agents, obs (N, obs_dim), into the achieved
goal g; the commanded goal g* says which g counts as success. In the grid worlds agent i
observes [own cell one-hot (H*W), the other agents' cells (H*W), agent index (N)].
The goal maps of Tag and SMAX-lite take the joint observation alone: the layout follows
from obs.shape (static under jit), so one function serves every variant and scenario.
"""
import jax.numpy as jnp

from minicrl.envs.smax import OWN_FEATURES, UNIT_FEATURES
from minicrl.envs.tag import UNSEEN_DISTANCE


def _cells(env, obs):
    """Row and column of every agent, read from its own one-hot cell. (N, obs_dim) -> 2 x (N,)."""
    own = obs[:, : env.num_cells]                      # (N, H*W), one 1 per row
    H, W = env.shape
    rows = jnp.repeat(jnp.arange(H), W)                # the row of every cell index
    cols = jnp.tile(jnp.arange(W), H)                  # the column of every cell index
    return own @ rows, own @ cols                      # a dot product with a one-hot picks


def make_rendezvous_goal(env):
    """grid:rendezvous (two agents meet on any cell) -> (m_g, g_star).

    Design: the goal is where agent 1 stands *relative to* agent 0, (drow / H, dcol / W), and
    g* = (0, 0). It equals g* exactly when the agents share a cell, wherever that is. Unlike
    a 1-bit "met" flag, it takes many values, so the other goals in a batch are mostly true
    negatives, and it tells the critic how far apart the agents are.
    m_g: joint obs (2, obs_dim) -> (2,); g_star: (2,).
    """
    H, W = env.shape

    def m_g(obs):
        rows, cols = _cells(env, obs)
        return jnp.stack([(rows[1] - rows[0]) / H, (cols[1] - cols[0]) / W])

    return m_g, jnp.zeros(2)


def make_switch_goal(env):
    """grid:switches -> (m_g, g_star): the 2-bit goal "is switch k occupied?", beside the
    occupancy goal (how many agents stand on each cell) that the env uses by default.

    m_g: joint obs (N, obs_dim) -> (num_targets,) with entry k = 1.0 if any agent stands on
    target k, else 0.0; g_star = all ones (every switch held at once).
    """
    target_cells = env.cell_index(env.targets)          # (num_targets,) flat cell indices

    def m_g(obs):
        agents_per_cell = obs[:, : env.num_cells].sum(axis=0)   # (H*W,) sum over agents
        return (agents_per_cell[target_cells] > 0).astype(jnp.float32)

    return m_g, jnp.ones(len(target_cells))


def tag_goal(obs):
    """Tag's goal map: how close the team has got to the prey, as far as the team can see.
    obs: joint observation (N, obs_dim) of the N predators -> (1,); g* = 0 (a contact).

    Each predator that sees the prey knows its own distance to it; a predator that does not
    see it knows nothing (its relative position reads 0, which is NOT a contact), so it
    offers UNSEEN_DISTANCE, farther than any seen distance. The team's goal is the best
    offer. It shrinks smoothly as a predator closes in, so the achieved goals of a batch are
    spread out (good negatives for InfoNCE), and it reaches g* only at a tag.
    """
    prey = 4 + 3 * (obs.shape[0] - 1)             # own pos, vel (4), then 3 per other predator
    rel_x, rel_y, seen = obs[:, prey], obs[:, prey + 1], obs[:, prey + 4]     # each (N,)
    offers = jnp.where(seen == 1.0, jnp.hypot(rel_x, rel_y), UNSEEN_DISTANCE)
    return jnp.min(offers)[None]


def smax_goal(obs):
    """SMAX-lite's goal map: the enemy health each ally believes is left.
    obs: joint observation (N, obs_dim) of the N allies -> (N, 1) in [0, 1]; g* = 0 (a win).

    An ally reads each enemy's health fraction from that enemy's block; it is 0 both for a
    dead enemy and for one out of sight, and the known-dead bits tell the two apart. Out of
    sight, an enemy is assumed untouched (1.0), as in the paper's code: a goal that counted
    unseen enemies as dead would reach g* by running away.
    """
    N, obs_dim = obs.shape
    E = (obs_dim - OWN_FEATURES - UNIT_FEATURES * (N - 1)) // (UNIT_FEATURES + 1)
    first = UNIT_FEATURES * (N - 1)                            # the other allies come first
    enemies = obs[:, first: first + UNIT_FEATURES * E].reshape(N, E, UNIT_FEATURES)
    health = enemies[:, :, 0]                                  # (N, E), 0 when unseen or dead
    known_dead = obs[:, obs_dim - E:] == 1.0                   # (N, E)
    believed = jnp.where(known_dead, 0.0, jnp.where(health > 0, health, 1.0))
    return jnp.mean(believed, axis=1, keepdims=True)
