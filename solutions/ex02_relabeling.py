"""Exercise 02, answered: hindsight relabeling and the critic's batch (the paper's Section 4).

The buffer holds trajectories as (T, C) columns (C = env x agent), oldest row first. The
positive goal of step t is the goal achieved Delta >= 1 steps later in the *same* episode,
with Delta geometric: the discounted future the critic learns to predict.
"""
import jax
import jax.numpy as jnp

from minicrl import icrl


def episode_ends(episode_id):
    """For every (t, c): the last time index of t's episode in column c. (T, C) -> (T, C).

    An episode is a run of equal ids in a column; the buffer's last row also ends one."""
    T = episode_id.shape[0]
    t = jnp.arange(T)[:, None]
    # Step t closes its episode when the next row has another id, or at the buffer's end.
    closes = jnp.concatenate([episode_id[1:] != episode_id[:-1],
                              jnp.ones((1, episode_id.shape[1]), bool)])
    close_time = jnp.where(closes, t, T - 1)
    # The first closing step at or after t: a running minimum taken backwards in time.
    return jax.lax.cummin(close_time, axis=0, reverse=True)


def sample_future_indices(key, episode_id, gamma):
    """Future index t' for every (t, c). episode_id: (T, C) ints -> (T, C) ints.

    t' = t + Delta, P(Delta = k) proportional to gamma^(k-1) for k = 1 .. L, with L the
    steps left in t's episode (the geometric is truncated, not clipped); t' = t where L = 0.
    """
    t = jnp.arange(episode_id.shape[0])[:, None]
    steps_left = episode_ends(episode_id) - t                     # L, (T, C)
    # Inverse CDF of the truncated geometric: P(Delta <= k) = (1 - gamma^k) / (1 - gamma^L).
    # Solving u = P(Delta <= k) for k gives k = log(1 - u (1 - gamma^L)) / log(gamma);
    # rounding up turns it into an integer in 1 .. L.
    u = jax.random.uniform(key, episode_id.shape)
    k = jnp.ceil(jnp.log(1.0 - u * (1.0 - gamma**steps_left)) / jnp.log(gamma))
    delta = jnp.clip(k, 1, jnp.maximum(steps_left, 1)).astype(episode_id.dtype)  # guard rounding
    return jnp.where(steps_left > 0, t + delta, t)


def sample_batch(key, buffer, future, batch_size):
    """A critic batch of `batch_size` uniform (t, c) pairs from the filled rows -> icrl.Batch.

    buffer: icrl.Buffer with leaves (T, C, ...), its newest `buffer.size` rows at the end;
    future: (T, C) from sample_future_indices. The goal of (t, c) is goal[future[t, c], c].
    """
    T, C = buffer.data.episode_id.shape
    # One uniform draw over the size * C filled cells, unpacked into (row, column).
    cell = jax.random.randint(key, (batch_size,), 0, buffer.size * C)
    t = (T - buffer.size) + cell // C          # filled rows are the last `size` ones
    c = cell % C
    data = buffer.data
    return icrl.Batch(obs=data.obs[t, c], action=data.action[t, c], mask=data.mask[t, c],
                      goal=data.goal[future[t, c], c])
