"""Exercise 03, answered: choosing the goal map m_g (SPEC sections 2 and 6).

A goal map turns the joint observation of all agents, obs (N, obs_dim), into the achieved
goal g; the commanded goal g* says which g counts as success. In the grid worlds agent i
observes [own cell one-hot (H*W), the other agents' cells (H*W), agent index (N)].
(The goal maps of Tag and SMAX-lite join this file with their environments.)
"""
import jax.numpy as jnp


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
