"""A host (numpy) environment plugs into the same training loop as a JAX one.

The Tag environment (pymunk) is stepped from Python; this test stands in for it with the
JAX maze behind a numpy, batched interface, and checks that the loop treats it the same.
"""
import jax
import numpy as np

from minicrl import icrl
from minicrl.envs import make_env
from minicrl.envs.host import HostEnv


def test_host_env_trains_like_the_jax_env():
    config = icrl.Config(env="grid:maze", num_envs=8, unroll_length=8, num_epochs=3,
                         min_replay=8, updates_per_epoch=4, batch_size=32, eval_envs=8,
                         eval_every=3, verbose=False)
    env = make_env("grid:maze")
    _, host = icrl.make_train(config, HostEnv(env))(jax.random.PRNGKey(0))
    _, native = icrl.make_train(config, env)(jax.random.PRNGKey(0))
    assert host["env_steps"] == native["env_steps"]
    for name in ("episodes", "train_success", "critic_loss", "entropy", "eval_success"):
        np.testing.assert_allclose(host[name], native[name], rtol=1e-4, err_msg=name)
