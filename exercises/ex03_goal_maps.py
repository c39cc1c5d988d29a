"""Exercise 03: choosing the goal map m_g (notebook ex03_goal_maps.ipynb).

WHEN. Parts 1 and 2 (the grids) after lesson 03; part 3 (tag_goal) after lesson 05, part 4
(smax_goal) after lesson 06. The grader grades each function on its own, so a file with only
the first two written scores their points.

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

The goal maps of Tag and SMAX-lite take the joint observation alone: everything they need
follows from obs.shape, which jit keeps static (N = obs.shape[0] agents).
  3. tag_goal(obs) for Tag (minicrl/envs/tag.py, notebook 05): the distance from the closest
     predator THAT SEES the prey to the prey, centre to centre (not squared), shape (1,);
     UNSEEN_DISTANCE (5.0, from minicrl.envs.tag) when no predator sees it; g* = 0.
     Predator i observes [own position (2), own velocity (2), each other predator: relative
     position (2), seen (1), the prey: relative position (2), velocity (2), seen (1), each
     obstacle: relative position (2), seen (1)], so the prey's block starts at column
     4 + 3 (N - 1). Beyond the view radius an entity reads as zeros with seen = 0: a zero
     relative position does NOT mean "in contact".
  4. smax_goal(obs) for SMAX-lite (minicrl/envs/smax.py, notebook 06): each ally's own goal,
     shape (N, 1): the enemies' remaining health fractions AS THAT ALLY OBSERVES THEM,
     averaged over the E enemies. A seen enemy counts its observed health, an unseen living
     one full health (1.0), a known-dead one 0; g* = 0 (at a win every ally's goal is 0).
     Ally i observes [UNIT_FEATURES = 13 features of every other unit, the N - 1 other allies
     first, then the E enemies (feature 0: health fraction; all 13 are zero unless the unit
     is alive and in sight), OWN_FEATURES = 10 own features, E known-dead bits (1.0: that
     enemy is dead)], so E = (obs_dim - 10 - 13 (N - 1)) // 14.
Grade with:  make grade
"""
import jax.numpy as jnp

from minicrl.envs.smax import OWN_FEATURES, UNIT_FEATURES
from minicrl.envs.tag import UNSEEN_DISTANCE


def make_rendezvous_goal(env):
    """grid:rendezvous -> (m_g, g_star). m_g: joint obs (2, obs_dim) -> (goal_dim,); g_star: (goal_dim,)."""
    raise NotImplementedError(
        "make_rendezvous_goal: design a goal, computed from the joint observation, that equals "
        "your g* exactly when the two agents share a cell (any cell, and never otherwise) and "
        "takes many distinct values, so that relabeled goals teach the critic something. Hints: "
        "notebook ex03_goal_maps.ipynb, part 1")


def make_switch_goal(env):
    """grid:switches -> (m_g, g_star). m_g: joint obs (N, obs_dim) -> (num_targets,); g_star: ones."""
    raise NotImplementedError(
        "make_switch_goal: for each switch, read from the agents' own cells whether at least one "
        "agent stands on it, as 1.0 or 0.0; the commanded goal is every switch held. Hints: "
        "notebook ex03_goal_maps.ipynb, part 2")


def tag_goal(obs):
    """Tag's m_g. obs: joint observation (N, obs_dim) of the N predators -> (1,) float; g* = 0."""
    raise NotImplementedError(
        "tag_goal: each predator that sees the prey offers its distance to it, each one that does "
        "not offers UNSEEN_DISTANCE, and the team's goal is the smallest offer. Hints: notebook "
        "ex03_goal_maps.ipynb, part 3")


def smax_goal(obs):
    """SMAX-lite's m_g. obs: joint observation (N, obs_dim) of the N allies -> (N, 1) float in
    [0, 1], one goal per ally; g* = 0."""
    raise NotImplementedError(
        "smax_goal: for each ally, take every enemy's health as that ally observes it (full for "
        "an unseen living enemy, none for a known-dead one) and average over the enemies. Hints: "
        "notebook ex03_goal_maps.ipynb, part 4")
