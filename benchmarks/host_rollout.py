"""Speed of the host-env path (a Python loop around env.step, as the pymunk Tag env uses)
against the JAX path (lax.scan) on the same maze, 64 envs: env steps per second of
collection (acting + env + recording), side by side in one process. `name: value` lines.

    python benchmarks/host_rollout.py
"""
from functools import partial
import time

import jax

from minicrl import icrl, runner
from minicrl.envs import make_env
from minicrl.envs.host import HostEnv   # the JAX maze behind a numpy interface

NUM_ENVS, LENGTH, REPEATS = 64, 64, 5


def steps_per_second(env, jit):
    config = icrl.Config(env="grid:maze", num_envs=NUM_ENVS, verbose=False)
    setup = icrl.make_setup(config, env)
    params = icrl.init_params(jax.random.PRNGKey(1), env.obs_dim, env.action_spec, env.goal_dim, config)
    carry = runner.reset(setup.envs, jax.random.PRNGKey(0))
    run = lambda c, k: runner.rollout(setup.envs, partial(icrl.env_step, setup, params), c, k, LENGTH)
    run = jax.jit(run) if jit else run
    carry, out = run(carry, jax.random.PRNGKey(2))             # compile
    jax.block_until_ready(out)
    best = float("inf")
    for i in range(REPEATS):
        start = time.perf_counter()
        carry, out = run(carry, jax.random.PRNGKey(3 + i))
        jax.block_until_ready(out)
        best = min(best, time.perf_counter() - start)
    return NUM_ENVS * LENGTH / best


if __name__ == "__main__":
    maze = make_env("grid:maze")
    host, native = steps_per_second(HostEnv(maze), jit=False), steps_per_second(maze, jit=True)
    print(f"host_loop_env_steps_per_s: {host:.0f}")
    print(f"jax_scan_env_steps_per_s: {native:.0f}")
    print(f"jax_over_host_ratio: {native / host:.1f}")
