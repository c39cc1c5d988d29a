"""A JAX env behind a host env's interface: numpy in, numpy out, batched, stepped from Python.

It stands in for a host env such as Tag (pymunk) where the same dynamics are wanted both ways:
the tests check that the loop treats a host env as it treats the JAX one, and
benchmarks/host_rollout.py measures what stepping from Python costs.
"""
from __future__ import annotations

import jax
import numpy as np

from minicrl.envs import BatchedEnv


class HostEnv:
    """`env` (a JAX env) as a host env: env.batched(num_envs) -> BatchedEnv with is_jax=False."""
    is_jax = False

    def __init__(self, env):
        self.env = env
        for name in ("num_agents", "obs_dim", "action_spec", "goal_dim", "g_star", "episode_limit", "m_g"):
            setattr(self, name, getattr(env, name))

    def batched(self, num_envs):
        reset = jax.jit(jax.vmap(self.env.reset))
        step = jax.jit(jax.vmap(self.env.step))
        mask = jax.jit(jax.vmap(self.env.action_mask))
        to_numpy = lambda tree: jax.tree.map(np.asarray, tree)
        return BatchedEnv(
            reset=lambda key: to_numpy(reset(jax.random.split(key, num_envs))),
            step=lambda key, s, a: to_numpy(step(jax.random.split(key, num_envs), s, np.asarray(a))),
            action_mask=lambda state: np.asarray(mask(state)),
            is_jax=False)
