"""Seeds trained together: what icrl.train_seeds costs against one seed, and against the
runner's own compiled pieces called bare (a chunk of epochs and its evaluation, with no loop
around them), measured in one process. Prints `name: value` lines; times are per epoch,
compilation excluded, median of 3.

    python benchmarks/seeds.py [--env grid:switches] [--epochs 60] [--seeds 4]
"""
import argparse
import time

import jax
import numpy as np

from minicrl import icrl, runner

CHUNK = 10   # epochs between evaluations (Config.eval_every): one compiled lax.scan each


def loop_epoch_seconds(config, num_seeds):
    """Seconds per epoch of the train_seeds loop, from its own wall clock, after compilation
    (the first two chunks compile their scans and the evaluation)."""
    keys = jax.random.split(jax.random.PRNGKey(0), num_seeds)
    _, metrics = icrl.train_seeds(config, keys)
    wall = metrics["wall_time"][0]
    first = 2 * CHUNK
    return (wall[-1] - wall[first - 1]) / (len(wall) - first)


def bare_epoch_seconds(config, num_seeds, epochs):
    """Seconds per epoch of the same compiled chunk and evaluation, vmapped, called in a plain loop."""
    run = icrl.make_run(config)
    carry = run.init(runner.place_seeds(jax.random.split(jax.random.PRNGKey(0), num_seeds)))
    warm = run.learner.warm_up_epochs
    if warm:
        carry, _ = run.epochs(carry, runner.Chunk(1, warm, True, False, CHUNK))
    chunk = runner.Chunk(warm + 1, CHUNK, False, True, CHUNK)
    carry, _ = run.epochs(carry, chunk)                     # compile both
    jax.block_until_ready(run.evaluate(carry))
    repeats = max(1, epochs // CHUNK - 2)
    start = time.perf_counter()
    for _ in range(repeats):
        carry, rows = run.epochs(carry, chunk)
        float(np.asarray(run.evaluate(carry))[0])          # the loop reads a number each chunk, so does this
    return (time.perf_counter() - start) / (repeats * CHUNK)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--env", default="grid:switches")
    parser.add_argument("--epochs", type=int, default=60)
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    config = icrl.Config(env=args.env, num_epochs=args.epochs, eval_every=CHUNK, verbose=False)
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
