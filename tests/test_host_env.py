"""A host (numpy) environment plugs into the same training loop as a JAX one.

The Tag environment (pymunk) is stepped from Python; this test stands in for it with the
JAX maze behind a numpy, batched interface, and checks that the loop treats it the same.
"""
import jax
import numpy as np

from minicrl import icrl
from minicrl.envs import make_env


class HostMaze:
    """The grid maze as numpy in, numpy out, batched over environments (like a pymunk env)."""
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
        return icrl.BatchedEnv(
            reset=lambda key: to_numpy(reset(jax.random.split(key, num_envs))),
            step=lambda key, s, a: to_numpy(step(jax.random.split(key, num_envs), s, np.asarray(a))),
            action_mask=lambda state: np.asarray(mask(state)),
            is_jax=False)


def test_host_env_trains_like_the_jax_env():
    config = icrl.Config(env="grid:maze", num_envs=8, unroll_length=8, num_epochs=3,
                         min_replay=8, updates_per_epoch=4, batch_size=32, eval_envs=8,
                         eval_every=3, verbose=False)
    env = make_env("grid:maze")
    _, host = icrl.make_train(config, HostMaze(env))(jax.random.PRNGKey(0))
    _, native = icrl.make_train(config, env)(jax.random.PRNGKey(0))
    assert host["env_steps"] == native["env_steps"]
    for name in ("episodes", "train_success", "critic_loss", "entropy", "eval_success"):
        np.testing.assert_allclose(host[name], native[name], rtol=1e-4, err_msg=name)
