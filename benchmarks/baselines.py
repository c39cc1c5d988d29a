"""ICRL against the paper's baselines, IPPO and MAPPO on the sparse goal reward, on the grids:
each seed gets the same wall-clock budget (defaults 60 s maze, 180 s switches, 3 seeds), then
a fresh deterministic evaluation over 256 environments. Prints `name: value` lines:

    <env>_<algo>_final_success_median   that evaluation, median over seeds
    <env>_<algo>_time_to_90_median      wall seconds to the first evaluation >= 0.9; a seed that
                                        never gets there counts as infinite, and an infinite
                                        median prints nan

    python benchmarks/baselines.py [--seeds 3] [--maze-seconds 60] [--switches-seconds 180]
    python benchmarks/baselines.py --sweep   # PPO's pre-declared sweep, one seed per env and algo
    python benchmarks/baselines.py --cost    # ms per env step, collection and update, side by side

The sweep (declared before it ran): ent_coef {0, 0.01, 0.05} x lr {3e-4, 1e-3}, ICRL's widths
(128, 128), seed 0, once per env and algorithm; the best has the highest final success, ties
going to fewer env steps to 90%, then to the first in the table. Its choice is in minicrl.presets,
which the benchmark uses. It ran on epoch budgets (--epochs 12 on the maze, 24 on switches),
which do not depend on the machine's load.
Final success (256 envs) / env steps to the first evaluation >= 0.9:

    IPPO       maze, 12,288 env steps          switches, 24,576 env steps
    ent_coef   lr 3e-4         lr 1e-3         lr 3e-4         lr 1e-3
    0          0.934 / 8,192   1.000 / 10,240  1.000 / 16,384  0.973 / 10,240
    0.01       1.000 / 10,240  1.000 / 8,192   0.949 / 22,528  0.992 / 12,288
    0.05       1.000 / 10,240  0.973 / 8,192   0.758 / never   0.992 / 12,288
    chosen     ent 0.01, lr 1e-3               ent 0, lr 3e-4

    MAPPO      maze, 12,288 env steps          switches, 24,576 env steps
    ent_coef   lr 3e-4         lr 1e-3         lr 3e-4         lr 1e-3
    0          0.887 / never   0.957 / 10,240  1.000 / 16,384  1.000 / 10,240
    0.01       0.863 / never   0.832 / never   1.000 / 16,384  1.000 / 10,240
    0.05       0.863 / never   0.969 / 10,240  0.957 / 16,384  1.000 / 10,240
    chosen     ent 0.05, lr 1e-3               ent 0, lr 1e-3
"""
import argparse
from functools import partial
import itertools
import math
import time

import jax
import numpy as np

from grid import first_reaching   # benchmarks/grid.py, the same rule for ICRL's own benchmark
from minicrl import icrl, ppo, presets
from minicrl.envs import make_env

ALGOS = ("icrl", "ippo", "mappo")
SWEEP = {"ent_coef": (0.0, 0.01, 0.05), "lr": (3e-4, 1e-3)}


def run(env_name, algo, seed, budget, epochs=None, **overrides):
    """Train one seed for `budget` seconds (or `epochs` epochs); its final success and time to 90%."""
    common = dict(seed=seed, num_epochs=epochs or 100_000, eval_every=2,
                  max_seconds=None if epochs else budget, verbose=False)
    if algo == "icrl":
        config = icrl.Config(env=env_name, **common, **overrides)
        params, metrics = icrl.make_train(config)(jax.random.PRNGKey(seed))
        score = icrl.evaluate
    else:
        config = presets.config(algo, env_name, **common, **overrides)
        params, metrics = ppo.make_train(config, algo=algo)(jax.random.PRNGKey(seed))
        score = ppo.evaluate
    final = score(params, make_env(env_name), jax.random.PRNGKey(10_000 + seed), config, num_envs=256)
    time_90, steps_90 = first_reaching(metrics, 0.9)
    return {"final_success": final, "time_to_90": math.inf if math.isnan(time_90) else time_90,
            "steps_to_90": math.inf if math.isnan(steps_90) else steps_90,
            "env_steps": metrics["env_steps"][-1], "seconds": metrics["wall_time"][-1]}


def show(value):
    return "nan" if math.isinf(value) else f"{value:.3f}"


def benchmark(budgets, algos, seeds, epochs=None):
    for env_name, budget in budgets.items():
        short = env_name.split(":")[1]
        for algo in algos:
            results = [run(env_name, algo, seed, budget, epochs) for seed in range(seeds)]
            for seed, r in enumerate(results):
                for name, value in r.items():
                    print(f"{short}_{algo}_seed{seed}_{name}: {show(value)}", flush=True)
            for name in ("final_success", "time_to_90"):
                print(f"{short}_{algo}_{name}_median: {show(np.median([r[name] for r in results]))}", flush=True)
        print(f"{short}_budget_seconds: {budget:.0f}", flush=True)


def sweep(budgets, algos, epochs=None):
    for env_name, budget in budgets.items():
        short = env_name.split(":")[1]
        for algo in [a for a in algos if a != "icrl"]:
            scores = {}
            for ent_coef, lr in itertools.product(SWEEP["ent_coef"], SWEEP["lr"]):
                r = run(env_name, algo, 0, budget, epochs, ent_coef=ent_coef, lr=lr)
                scores[ent_coef, lr] = (r["final_success"], -r["steps_to_90"])
                for name in ("final_success", "time_to_90", "steps_to_90", "env_steps"):
                    print(f"sweep_{short}_{algo}_ent{ent_coef}_lr{lr}_{name}: {show(r[name])}", flush=True)
            ent_coef, lr = max(scores, key=scores.get)
            print(f"sweep_{short}_{algo}_best_ent_coef: {ent_coef}\nsweep_{short}_{algo}_best_lr: {lr}", flush=True)
        print(f"sweep_{short}_budget_{'epochs' if epochs else 'seconds'}: {epochs or budget:.0f}", flush=True)


def timed(fn, *args):
    start = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, time.perf_counter() - start


def icrl_pieces(env, config):
    """ICRL's compiled collect and update (icrl.make_setup's, as make_train wires them), on a full buffer."""
    setup = icrl.make_setup(config, env)
    carry = jax.jit(partial(icrl.init_run, setup))(jax.random.PRNGKey(0))
    collect = jax.jit(partial(icrl.collect, setup))
    params, envs, buffer = carry.state.params, carry.envs, carry.buffer
    for _ in range(config.max_replay // config.unroll_length):   # fill the buffer
        envs, buffer, _ = collect(params, envs, buffer, jax.random.PRNGKey(2))
    return (lambda k: collect(params, envs, buffer, k)), (lambda k: setup.update(carry.state, buffer, k))


def ppo_pieces(env, config, algo):
    """PPO's compiled collect and update (ppo.make_setup's), on one collected rollout."""
    setup = ppo.make_setup(config, env, algo)
    carry = jax.jit(partial(ppo.init_run, setup))(jax.random.PRNGKey(0))
    collect = jax.jit(partial(ppo.collect, setup))
    _, traj, last_value, _ = collect(carry.state.params, carry.envs, jax.random.PRNGKey(1))
    return (lambda k: collect(carry.state.params, carry.envs, k)), \
        (lambda k: setup.update(carry.state, traj, last_value, k))


def cost(envs, repeats):
    """Median ms per env step of one epoch's collection and update; both use 64 envs x 16 steps
    and (128, 128) MLPs; ICRL: 16 updates of batch 256, PPO: 4 passes x 4 minibatches."""
    for env_name in envs:
        env, short = make_env(env_name), env_name.split(":")[1]
        built = {"icrl": icrl_pieces(env, icrl.Config(env=env_name)),
                 **{a: ppo_pieces(env, ppo.Config(env=env_name), a) for a in ("ippo", "mappo")}}
        steps = 64 * 16
        times = {(a, part): [] for a in built for part in ("collect", "update")}
        for fns in built.values():   # compile outside the clock
            [timed(f, jax.random.PRNGKey(3)) for f in fns]
        for r in range(repeats):     # interleaved, so that load hits every algorithm alike
            for a, fns in built.items():
                for part, f in zip(("collect", "update"), fns):
                    times[a, part].append(timed(f, jax.random.PRNGKey(r))[1])
        for (a, part), ts in times.items():
            print(f"{short}_{a}_{part}_ms_per_env_step: {1000 * np.median(ts) / steps:.4f}", flush=True)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--maze-seconds", type=float, default=60.0)
    parser.add_argument("--switches-seconds", type=float, default=180.0)
    parser.add_argument("--epochs", type=int, default=None,
                        help="train each run for this many epochs instead of a time budget (load-independent)")
    parser.add_argument("--envs", nargs="*", default=["grid:maze", "grid:switches"])
    parser.add_argument("--algos", nargs="*", default=list(ALGOS), choices=ALGOS)
    parser.add_argument("--sweep", action="store_true", help="run PPO's pre-declared sweep instead")
    parser.add_argument("--cost", action="store_true", help="time collection and update instead")
    parser.add_argument("--repeats", type=int, default=20, help="timed epochs per piece for --cost")
    args = parser.parse_args()
    seconds = {"grid:maze": args.maze_seconds, "grid:switches": args.switches_seconds}
    budgets = {name: seconds[name] for name in args.envs}
    if args.cost:
        cost(args.envs, args.repeats)
    elif args.sweep:
        sweep(budgets, args.algos, args.epochs)
    else:
        benchmark(budgets, args.algos, args.seeds, args.epochs)


if __name__ == "__main__":
    main()
