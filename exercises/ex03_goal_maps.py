"""Exercise 03: choosing the goal map m_g (notebook ex03_goal_maps.ipynb).

TASK. A goal map m_g turns the joint observation obs (N, obs_dim) of all agents into the
achieved goal g (goal_dim,); the commanded goal g* says which g is a success. The critic
learns which goals follow which (o, a), and the other goals of a batch are its negatives:
a goal map with few distinct values makes many "negatives" equal to the positive, which
slows learning. Write
  1. make_rendezvous_goal(env) for grid:rendezvous, where two agents succeed when they
     stand on the same cell, ANY cell. Design m_g and g* yourself: m_g(obs) must equal g*
     exactly when the agents share a cell (and never otherwise), for every pair of cells.
     The env's own 1-bit "met" map is a baseline to beat, not an answer (returning it scores
     0). The grader also trains ICRL with your goal map and checks that the agents meet.
  2. make_switch_goal(env) for grid:switches: the 2-bit goal, entry k = 1.0 if any agent
     stands on switch (target) k, else 0.0; g* = all ones.
In the grid worlds agent i observes [own cell one-hot (H*W), the other agents' cells (H*W),
agent index (N)]; env.shape = (H, W), env.num_cells = H*W, env.targets (k, 2) row/column of
each target, env.cell_index(pos) the flat index of (row, column). m_g must be a pure JAX
function (it runs under jax.jit and jax.vmap), returning floats.
(The goal maps of Tag and SMAX-lite join this file with their environments.)
Grade with:  make grade
"""
import jax.numpy as jnp


def make_rendezvous_goal(env):
    """grid:rendezvous -> (m_g, g_star). m_g: joint obs (2, obs_dim) -> (goal_dim,); g_star: (goal_dim,)."""
    raise NotImplementedError(
        "make_rendezvous_goal: read each agent's (row, column) from its own one-hot cell "
        "obs[i, :env.num_cells]; a goal that says where agent 1 stands relative to agent 0 "
        "meets g* = 0 exactly when they share a cell, and has many distinct values")


def make_switch_goal(env):
    """grid:switches -> (m_g, g_star). m_g: joint obs (N, obs_dim) -> (num_targets,); g_star: ones."""
    raise NotImplementedError(
        "make_switch_goal: sum the agents' own one-hot cells obs[:, :env.num_cells] over agents, "
        "pick the target cells env.cell_index(env.targets), and turn 'at least one agent' into 1.0")
