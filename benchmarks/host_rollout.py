"""Speed of the host-env path (a Python loop around env.step, as the pymunk Tag env will use)
against the JAX path (lax.scan) on the same maze, 64 envs: env steps per second of
collection (acting + env + recording), side by side in one process. `name: value` lines.

    python benchmarks/host_rollout.py
"""
import pathlib
import sys
import time

import jax
import jax.numpy as jnp

sys.path.insert(0, str(pathlib.Path(__file__).parents[1] / "tests"))
from test_host_env import HostMaze  # noqa: E402  (the JAX maze behind a numpy interface)

from minicrl import icrl  # noqa: E402
from minicrl.envs import make_env  # noqa: E402

NUM_ENVS, LENGTH, REPEATS = 64, 64, 5


def steps_per_second(env, jit):
    config = icrl.Config(env="grid:maze", num_envs=NUM_ENVS, verbose=False)
    pieces, envs = icrl.make_pieces(env, config), icrl.batched(env, NUM_ENVS)
    params = icrl.init_params(jax.random.PRNGKey(1), env.obs_dim, env.action_spec, env.goal_dim, config)
    obs, state = envs.reset(jax.random.PRNGKey(0))
    runner = icrl.Runner(state, jnp.asarray(obs), jnp.zeros(NUM_ENVS, jnp.int32))
    run = lambda r, k: icrl.rollout(envs, params, config, pieces, False, r, k, LENGTH)
    run = jax.jit(run) if jit else run
    runner, out = run(runner, jax.random.PRNGKey(2))            # compile
    jax.block_until_ready(out)
    best = float("inf")
    for i in range(REPEATS):
        start = time.perf_counter()
        runner, out = run(runner, jax.random.PRNGKey(3 + i))
        jax.block_until_ready(out)
        best = min(best, time.perf_counter() - start)
    return NUM_ENVS * LENGTH / best


if __name__ == "__main__":
    maze = make_env("grid:maze")
    host, native = steps_per_second(HostMaze(maze), jit=False), steps_per_second(maze, jit=True)
    print(f"host_loop_env_steps_per_s: {host:.0f}")
    print(f"jax_scan_env_steps_per_s: {native:.0f}")
    print(f"jax_over_host_ratio: {native / host:.1f}")
