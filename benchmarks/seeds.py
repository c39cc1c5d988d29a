"""Seeds trained together: what icrl.train_seeds costs against one seed, and against a bare
vmapped epoch (collect + update, jitted, no loop around it), measured in one process.
Prints `name: value` lines; times are per epoch, compilation excluded, median of 3.

    python benchmarks/seeds.py [--env grid:switches] [--epochs 60] [--seeds 4]
"""
import argparse
import time
from functools import partial

import jax
import numpy as np

from minicrl import icrl
from minicrl.envs import make_env


def loop_epoch_seconds(config, num_seeds):
    """Seconds per epoch of the train_seeds loop, from its own wall clock, after compilation
    (the first epochs compile collect and update; the last one compiles the evaluation)."""
    keys = jax.random.split(jax.random.PRNGKey(0), num_seeds)
    _, metrics = icrl.train_seeds(config, keys)
    wall = metrics["wall_time"][0]
    first = 5                                  # updates start at min_replay, well before this
    return (wall[-2] - wall[first]) / (len(wall) - 2 - first)


def bare_epoch_seconds(config, num_seeds, epochs):
    """Seconds per epoch of the same vmapped, jitted collect and update, called in a plain loop."""
    env = make_env(config.env)
    pieces = icrl.make_pieces(env, config)
    envs = icrl.batched(env, config.num_envs)
    init = jax.jit(jax.vmap(partial(icrl.init_run, env, envs, config, pieces)))
    collect = jax.jit(jax.vmap(partial(icrl.collect, envs, config, pieces)))
    update = jax.jit(jax.vmap(partial(icrl.update_epoch, config=config, pieces=pieces)))
    keys = jax.random.split(jax.random.PRNGKey(0), (epochs + 1) * num_seeds).reshape(epochs + 1, num_seeds, 2)
    state, runner, buffer = init(keys[0])
    for k in keys[1:3]:                        # compile both, fill the buffer past min_replay
        runner, buffer, _ = collect(state.params, runner, buffer, k)
    jax.block_until_ready(update(state, buffer, keys[1]))
    start = time.perf_counter()
    for k in keys[3:]:
        runner, buffer, _ = collect(state.params, runner, buffer, k)
        state, info = update(state, buffer, k)
        float(info["critic_loss"][0])          # the loop reads a number each epoch, so does this
    return (time.perf_counter() - start) / (epochs - 2)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--env", default="grid:switches")
    parser.add_argument("--epochs", type=int, default=60)
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    config = icrl.Config(env=args.env, num_epochs=args.epochs, eval_every=10**6, verbose=False)
    one, many, bare = [], [], []
    for _ in range(args.repeats):              # interleaved, so load drifts hit all three alike
        one.append(loop_epoch_seconds(config, 1))
        many.append(loop_epoch_seconds(config, args.seeds))
        bare.append(bare_epoch_seconds(config, args.seeds, args.epochs))
    one, many, bare = (float(np.median(x)) for x in (one, many, bare))
    n = args.seeds
    print(f"seeds_epoch_ms_1: {1e3 * one:.1f}")
    print(f"seeds_epoch_ms_{n}: {1e3 * many:.1f}")
    print(f"seeds_bare_vmapped_epoch_ms_{n}: {1e3 * bare:.1f}")
    print(f"seeds_wall_ratio_{n}_vs_1: {many / one:.2f}")
    print(f"seeds_loop_overhead_vs_bare_{n}: {many / bare - 1:.3f}")


if __name__ == "__main__":
    main()
