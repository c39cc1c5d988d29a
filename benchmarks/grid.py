"""Learning speed on the grid worlds: wall time and env steps to reach 90% (and 95%)
deterministic evaluation success within each environment's budget (60 s maze, 180 s
switches), and the success at the end of the budget over 256 evaluation environments.
Prints `name: value` lines.

    python benchmarks/grid.py [--seeds 3]
"""
import argparse
import math

import jax
import numpy as np

from minicrl import icrl
from minicrl.envs import make_env

BUDGETS = {"grid:maze": 60.0, "grid:switches": 180.0}  # seconds of CPU training


def first_reaching(metrics, threshold):
    """(wall time, env steps) of the first evaluation at or above threshold, else (nan, nan)."""
    for ev, t, steps in zip(metrics["eval_success"], metrics["wall_time"], metrics["env_steps"]):
        if not math.isnan(ev) and ev >= threshold:
            return t, steps
    return math.nan, math.nan


def run(env_name, seed, budget):
    config = icrl.Config(env=env_name, seed=seed, num_epochs=100_000, eval_every=2,
                         max_seconds=budget, verbose=False)
    params, metrics = icrl.make_train(config)(jax.random.PRNGKey(seed))
    evals = [v for v in metrics["eval_success"] if not math.isnan(v)]
    final = icrl.evaluate(params, make_env(env_name), jax.random.PRNGKey(10_000 + seed),
                          config, num_envs=256)
    (time_90, steps_90), (time_95, steps_95) = first_reaching(metrics, 0.9), first_reaching(metrics, 0.95)
    return {
        "time_to_90": time_90, "steps_to_90": steps_90, "time_to_95": time_95, "steps_to_95": steps_95,
        "last5_mean_success": float(np.mean(evals[-5:])), "final_success": final,
        "seconds": metrics["wall_time"][-1], "env_steps": metrics["env_steps"][-1],
        "updates": sum(1 for v in metrics["critic_loss"] if not math.isnan(v)) * config.updates_per_epoch,
    }


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--envs", nargs="*", default=list(BUDGETS))
    args = parser.parse_args()
    for env_name in args.envs:
        short = env_name.split(":")[1]
        results = [run(env_name, seed, BUDGETS[env_name]) for seed in range(args.seeds)]
        for seed, r in enumerate(results):
            for name, value in r.items():
                print(f"{short}_seed{seed}_{name}: {value:.3f}", flush=True)
        # Summaries over seeds; nan means at least one seed never got there within the budget.
        for name, worst in (("time_to_90", np.max), ("time_to_95", np.max),
                            ("final_success", np.min), ("last5_mean_success", np.min)):
            values = np.array([r[name] for r in results], float)
            print(f"{short}_{name}_median: {np.median(values):.3f}")
            print(f"{short}_{name}_worst: {worst(values):.3f}")
        print(f"{short}_budget_seconds: {BUDGETS[env_name]:.0f}", flush=True)


if __name__ == "__main__":
    main()
