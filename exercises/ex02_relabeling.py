"""Exercise 02: hindsight relabeling and the critic's batch (notebook ex02_relabeling.ipynb).

TASK. The replay buffer stores trajectories as (T, C) columns (C = env x agent), oldest row
first, with an episode id per step. No reward exists: the critic's positive goal for step t
is the goal achieved Delta steps later *in the same episode*. Write
  1. episode_ends(episode_id): for every (t, c) the last time index of t's episode in column c.
     An episode is a run of equal ids in a column; the buffer's last row also ends one. This
     is the hard step of relabeling: a future goal must never come from the next episode.
  2. sample_future_indices(key, episode_id, gamma): for every (t, c) a future time index
     t' = t + Delta with P(Delta = k) proportional to gamma^(k-1), k = 1 .. L, where L is the
     number of steps left in t's episode in column c. The buffer's last row also ends an
     episode. This is a geometric Geom(1 - gamma) *truncated* at L (renormalised over
     1 .. L), not clipped (clipping would pile the tail's mass onto k = L).
  3. sample_batch(key, buffer, future, batch_size): batch_size (t, c) pairs drawn uniformly
     from the filled rows, each with the goal stored at (future[t, c], c).
All three must run under jax.jit (gamma and batch_size are Python numbers, buffer.size is an
array: no Python `if` or int() on it).

Conventions of the oracle (minicrl/icrl.py), which the grader compares you with:
  * Delta >= 1: a step is never its own future, except
  * t' = t at an episode's last step (L = 0), including the buffer's last row;
  * a t' never crosses into the next episode (a goal from another episode is a lie);
  * the buffer keeps its newest `buffer.size` rows at the END: rows T - size .. T - 1 are
    filled, the rows before them are empty (episode id -1) and must never be sampled.
The grader checks distributions (chi-square tests), so any correct use of jax.random passes.
Grade with:  make grade
"""
import jax
import jax.numpy as jnp

from minicrl import icrl


def episode_ends(episode_id):
    """episode_id: (T, C) ints -> (T, C) ints: for every (t, c) the last time index of t's episode."""
    raise NotImplementedError(
        "episode_ends: for every step, find the last step of its episode in its column: the first "
        "step at or after it whose next row holds another id, or the buffer's last row. "
        "Hints: notebook ex02_relabeling.ipynb, part 1")


def sample_future_indices(key, episode_id, gamma):
    """Future index t' for every (t, c). episode_id: (T, C) ints -> (T, C) ints (same dtype).

    gamma: a float in (0, 1). t' = t + Delta inside t's episode, t' = t where none is left.
    """
    raise NotImplementedError(
        "sample_future_indices: find, for every step, how many steps L are left in its episode "
        "(your episode_ends gives its last step), "
        "then draw its offset from 1 .. L with the geometric law truncated at L, and let a step "
        "with nothing left point at itself. Hints: notebook ex02_relabeling.ipynb, part 2")


def sample_batch(key, buffer, future, batch_size):
    """batch_size uniform (t, c) pairs of the filled rows -> icrl.Batch(obs, action, mask, goal).

    buffer: icrl.Buffer, buffer.data leaves (T, C, ...), buffer.size () filled rows at the end.
    future: (T, C) ints from sample_future_indices. Returns an icrl.Batch with
    obs (batch_size, obs_dim), action (batch_size, action_dim), mask (batch_size, n) taken at
    (t, c), and goal (batch_size, goal_dim) taken at (future[t, c], c).
    """
    raise NotImplementedError(
        "sample_batch: draw batch_size cells uniformly among the filled rows and all columns, "
        "take the observation, action and mask at each cell and the goal at that cell's future "
        "row in the same column. Hints: notebook ex02_relabeling.ipynb, part 3")
