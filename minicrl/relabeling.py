"""Hindsight relabeling variants: which future step's goal is the positive for step t.

Each function has the signature of `icrl.sample_future_indices(key, episode_id, gamma)`
and returns t' of shape (T, B), so `icrl.make_train(config, relabel=f)` takes any of them
unchanged (and so does `icrl.train_seeds`). Write your own the same way.

    geometric_future_indices  t' = t + k, k ~ Geom(1 - gamma) truncated to 1..L (ICRL, the paper)
    uniform_future_indices    k uniform on 1..L                (HER's "future", uniform)
    next_step_indices         k = 1                            (a one-step, TD-like positive)
    final_step_indices        k = L, the episode's last step   (HER's "final")

L is the number of later steps of t's episode in the buffer (`icrl.episode_ends` finds it,
for all of them: one mechanism). An episode still open at the buffer's end ends, for
relabeling, at the last filled row. Where L = 0 (the episode's last step) every variant
returns t' = t, as the geometric one does. Only the geometric one uses gamma; the others
accept it so that all four plug into the same slot.

The paper compares learners, not these; this is the course's own study (notebook 07).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from minicrl import icrl

# ICRL's own law, under the name that says what it draws.
geometric_future_indices = icrl.sample_future_indices


def steps_left(episode_id):
    """L[t, b] = later steps of t's episode in column b. episode_id: (T, B) ints -> (T, B) ints >= 0."""
    if episode_id.ndim != 2 or not jnp.issubdtype(episode_id.dtype, jnp.integer):
        raise ValueError(f"episode_id must be an integer array (T, B), got {episode_id.dtype} {episode_id.shape}")
    return icrl.episode_ends(episode_id) - jnp.arange(episode_id.shape[0])[:, None]


def uniform_future_indices(key, episode_id, gamma=None):
    """t' = t + k with k uniform on 1..L; t' = t where L = 0. (T, B) -> (T, B); gamma unused."""
    L = steps_left(episode_id)
    k = jnp.floor(jax.random.uniform(key, L.shape) * L).astype(L.dtype) + 1   # 1..L
    return jnp.arange(L.shape[0])[:, None] + jnp.minimum(k, L)               # L = 0: k -> 0


def next_step_indices(key, episode_id, gamma=None):
    """t' = t + 1, or t at the episode's last step. (T, B) -> (T, B); key and gamma unused."""
    L = steps_left(episode_id)
    return jnp.arange(L.shape[0])[:, None] + jnp.minimum(L, 1)


def final_step_indices(key, episode_id, gamma=None):
    """t' = the last step of t's episode in the buffer (t itself at that step). (T, B) -> (T, B);
    key and gamma unused."""
    L = steps_left(episode_id)
    return jnp.arange(L.shape[0])[:, None] + L                               # = episode_ends


VARIANTS = {"geometric": geometric_future_indices, "uniform": uniform_future_indices,
            "next": next_step_indices, "final": final_step_indices}
