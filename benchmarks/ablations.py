"""What matters in ICRL, measured: the ablations of notebook 07 at a larger budget.
Prints `name: value` lines and writes the per-seed curves to benchmarks/results/ablations.json.

Studies (the default variant first; every other one is compared with it):
    goal        SMAX-lite m_g: "health" (the hand-made goal) against "identity" (the joint
                observation, the paper's m_g ablation), on --goal-map
    unit_types  "all", "teammates", "none" type bits in the observation, on --unit-types-map
                (heterogeneous: 2s3z); also records how often each unit type attacks,
                moves and stops under the deterministic policy
    relabel     minicrl.relabeling: "geometric" (ICRL), "uniform", "next", "final", on
                --grid and on each of --maps
    learner     "icrl" against "igcbc" (minicrl.igcbc.bc_actor_loss), on --grid and --maps

For each study, env and variant, over --seeds seeds (the grid's trained together by
icrl.train_seeds, SMAX-lite's one by one, which is faster there: train_one_by_one), each
run scored by the mean of its last 3 evaluations (stats.final_score):
    ablation_<study>_<env>_<variant>_final_mean, ..._final_std
    ablation_<study>_<env>_<variant>_prob_improvement, ..._lo, ..._hi
        P(default ICRL > variant) with its 95% bootstrap interval (stats.probability_of_improvement)
A study counts only where default ICRL reaches a median final win rate (success) >= 0.5;
otherwise `ablation_<study>_<env>_status: inconclusive (...)` says why (the issue asks it of
SMAX; the grid is held to it too). Budgets are in epochs, so runs
repeat bit for bit on a CPU; one SMAX epoch = 64 envs x 25 steps (minicrl.presets' ICRL SMAX-lite settings).

    python benchmarks/ablations.py                                  # everything, default budgets
    python benchmarks/ablations.py --studies relabel learner --maps --seeds 4   # grid only
    python benchmarks/ablations.py --grid-epochs 4 --smax-epochs 3 --seeds 2    # a smoke test
"""
from __future__ import annotations

import argparse
import json
import pathlib
import shlex
import time
import sys

import jax
import numpy as np

from minicrl import icrl, igcbc, presets, relabeling, runner, stats
from minicrl.envs import make_env
from minicrl.envs.smax import NUM_MOVES, UNIT_NAMES

DEFAULTS = {"goal": "health", "unit_types": "all", "relabel": "geometric", "learner": "icrl"}
VARIANTS = {"goal": ("health", "identity"), "unit_types": ("all", "teammates", "none"),
            "relabel": tuple(relabeling.VARIANTS), "learner": ("icrl", "igcbc")}
LEARNERS = {"icrl": icrl.actor_loss, "igcbc": igcbc.bc_actor_loss}
WIN_LEVEL = 0.5   # a study counts only where default ICRL's median final success reaches this


def label(env_name):
    """`grid:switches` -> `switches`, `smax:3m` -> `3m`: the <env> of the printed names."""
    return env_name.split(":", 1)[1]


def config_for(env_name, args):
    epochs = args.smax_epochs if env_name.startswith("smax:") else args.grid_epochs
    return presets.config("icrl", env_name, num_epochs=epochs, verbose=args.verbose)


def train_one_by_one(config, keys, env, **slots):
    """What icrl.train_seeds returns, one seed after another: the same numbers (seed k is
    make_train's run on keys[k], tests/test_seeds.py), and on SMAX-lite faster on a CPU: on
    3m (ICRL's SMAX preset, one core) 4 seeds vmapped made 2,800 env steps per second in all, one seed
    alone 3,550 (0.8x), where 4 grid seeds vmapped make 1.6x one seed's (benchmarks/seeds.py)."""
    train = icrl.make_train(config, env, **slots)       # compiled once, for every seed
    runs = [train(k) for k in keys]
    params = jax.tree.map(lambda *x: np.stack(x), *[p for p, _ in runs])
    return params, {k: np.stack([np.asarray(m[k]) for _, m in runs]) for k in runs[0][1]}


RUNS = {}   # (env, setting) -> run: the default ICRL run of an env is shared by the studies on it


def run_variant(study, env_name, variant, args):
    """One variant of a study over args.seeds seeds, trained together (icrl.train_seeds)
    -> (env, params with a leading seed axis, metrics {name: (S, epochs)})."""
    setting = {**DEFAULTS, study: variant}
    key = (env_name, tuple(setting.items()))
    if key not in RUNS:
        smax = env_name.startswith("smax:")
        env = make_env(env_name, **(dict(goal=setting["goal"], unit_types=setting["unit_types"]) if smax else {}))
        keys = jax.random.split(jax.random.PRNGKey(0), args.seeds)
        start = time.process_time()
        train = train_one_by_one if smax and not args.seeds_together else icrl.train_seeds
        params, metrics = train(config_for(env_name, args), keys, env,
                                relabel=relabeling.VARIANTS[setting["relabel"]],
                                actor_loss=LEARNERS[setting["learner"]])
        print(f"# trained {env_name} {setting if smax else {k: setting[k] for k in ('relabel', 'learner')}}: "
              f"{args.seeds} seeds, {time.process_time() - start:.0f} CPU s", flush=True)
        RUNS[key] = env, params, metrics
    return RUNS[key]


def action_shares(env, params, config, key):
    """How often each ally unit type moves, stops and attacks under the deterministic policy,
    over one episode_limit of steps from reset in config.eval_envs envs, living allies only
    (a dead unit can only stop). params: one seed's. -> {type name: {move, stop, attack}}."""
    greedy = icrl.make_policy(env.g_star, config, icrl.default_head(env.action_spec), deterministic=True)
    keep = lambda carry, out, mask, done, info: (out.action, mask)
    action, mask = runner.from_reset(icrl.batched(env, config.eval_envs), greedy, params, key,
                                     env.episode_limit, keep)
    action = np.asarray(action)                                              # (L, E, N)
    alive = np.asarray(mask.sum(-1) > 1)                                     # (L, E, N)
    shares = {}
    for unit_type in sorted(set(env.allies)):
        rows = alive & (np.asarray(env.allies) == unit_type)[None, None, :]
        a = action[rows]
        shares[UNIT_NAMES[unit_type]] = {"move": float(np.mean(a < NUM_MOVES - 1)), "stop": float(np.mean(a == NUM_MOVES - 1)),
                                         "attack": float(np.mean(a >= NUM_MOVES)), "rows": int(a.size)}
    return shares


def study(name, env_name, args):
    """Train every variant of one study on one env, print its lines, return its record."""
    env_label, record = label(env_name), {"variants": {}, "prob_improvement": {}}
    finals = {}
    for variant in VARIANTS[name]:
        env, params, metrics = run_variant(name, env_name, variant, args)
        finals[variant] = stats.final_score(metrics["eval_success"])                 # (S,)
        shown = np.isfinite(metrics["eval_success"]).any(0)
        record["variants"][variant] = {
            "env_steps": metrics["env_steps"][0, shown].tolist(),
            "eval_success": metrics["eval_success"][:, shown].tolist(),             # (S, evaluations)
            "final": finals[variant].tolist()}
        if name == "unit_types":
            config = config_for(env_name, args)
            record["variants"][variant]["action_shares"] = [
                action_shares(env, jax.tree.map(lambda x: x[k], params), config, jax.random.PRNGKey(7))
                for k in range(args.seeds)]
        prefix = f"ablation_{name}_{env_label}_{variant}"
        print(f"{prefix}_final_mean: {finals[variant].mean():.3f}")
        print(f"{prefix}_final_std: {finals[variant].std():.3f}")
        if variant != DEFAULTS[name]:
            p, lo, hi = stats.probability_of_improvement(finals[DEFAULTS[name]], finals[variant])
            record["prob_improvement"][variant] = [p, lo, hi]
            print(f"{prefix}_prob_improvement: {p:.2f}")
            print(f"{prefix}_prob_improvement_lo: {lo:.2f}")
            print(f"{prefix}_prob_improvement_hi: {hi:.2f}", flush=True)
    # The rule for SMAX, applied to the grid too: where the default has not learned
    # the task, a variant that "does as well" has shown nothing.
    median = float(np.median(finals[DEFAULTS[name]]))
    smax = env_name.startswith("smax:")
    epochs, metric = (args.smax_epochs, "win rate") if smax else (args.grid_epochs, "success")
    record["status"] = f"ok (default ICRL's median final {metric} {median:.2f})" if median >= WIN_LEVEL else (
        f"inconclusive (default ICRL's median final {metric} {median:.2f} < {WIN_LEVEL} after {epochs} "
        f"epochs: the budget is too small to tell variants apart)")
    print(f"ablation_{name}_{env_label}_status: {record['status']}", flush=True)
    return record


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--studies", nargs="*", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--grid", default="grid:switches", help="grid env of relabel and learner ('' for none)")
    parser.add_argument("--maps", nargs="*", default=["3m"], help="SMAX-lite maps of relabel and learner")
    parser.add_argument("--goal-map", default="3m", help="SMAX-lite map of the goal study (paper: 2s3z)")
    parser.add_argument("--unit-types-map", default="2s3z", help="a heterogeneous SMAX-lite map")
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--grid-epochs", type=int, default=150, help="epochs of 1,024 env steps")
    parser.add_argument("--smax-epochs", type=int, default=600, help="epochs of 1,600 env steps")
    parser.add_argument("--seeds-together", action="store_true",
                        help="SMAX-lite seeds through icrl.train_seeds too (default: one by one)")
    parser.add_argument("--verbose", action="store_true", help="a progress line per evaluation")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("benchmarks/results/ablations.json"))
    args = parser.parse_args()
    if args.seeds < 2:
        parser.error("--seeds must be at least 2: a comparison over one seed has no spread")
    envs = {"goal": [f"smax:{args.goal_map}"], "unit_types": [f"smax:{args.unit_types_map}"],
            "relabel": ([args.grid] if args.grid else []) + [f"smax:{m}" for m in args.maps]}
    envs["learner"] = envs["relabel"]
    budget = {"seeds": args.seeds, "grid_epochs": args.grid_epochs, "smax_epochs": args.smax_epochs,
              "command": shlex.join(["python", "benchmarks/ablations.py", *sys.argv[1:]])}
    # Each study's record carries its budget, and a run updates only its own studies, so a
    # long benchmark can be run (and rerun) a study at a time into one file.
    results = json.loads(args.out.read_text()) if args.out.exists() else {}
    results.setdefault("configs", {}).update(grid=vars(config_for(args.grid or "grid:switches", args)), smax=presets.settings("icrl", "smax:3m"))
    for name in args.studies:
        for env_name in envs[name]:
            record = {**budget, **study(name, env_name, args)}
            results.setdefault("studies", {}).setdefault(name, {})[label(env_name)] = record
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
