"""Command line: python -m minicrl train|eval|demo|compare ...

    python -m minicrl train   --env grid:switches --seed 0 --out runs/x [--algo icrl|ippo|mappo]
    python -m minicrl eval    --env grid:switches --params runs/x/params.npz [--algo ...]
    python -m minicrl demo    --out runs/demo   [--env tag:3 --goal each|team | --env smax:3m]
    python -m minicrl compare --env grid:switches --algos icrl ippo --seeds 3 --seconds 120

ippo and mappo are the paper's baselines (minicrl.ppo), trained on the sparse goal reward.
Every run takes its settings from minicrl.presets; a demo trains DEMO_EPOCHS epochs
and writes curve.png and episode.gif, the first evaluation episode of the fixed DEMO_KEY.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import pathlib

import jax
import numpy as np

from minicrl import icrl, ppo, presets
from minicrl.presets import family
from minicrl.envs import make_env

DEMO_ENV = "grid:switches"  # two agents learn to hold both switches at once, in about a minute
# A demo's budget in epochs per env family (None: Config's 300), so that its result does not
# depend on the machine; sized to a lecture's few minutes: benchmarks/results/settings_history.txt.
DEMO_EPOCHS = {"grid": None, "tag": 800, "smax": 400}
DEMO_KEY = 1            # the evaluation episode a demo animates: the first of this key, never a chosen one
ALGOS = ("icrl", *ppo.ALGOS)


def without_nan(values):
    """JSON has no nan: None instead (metrics hold nan where an epoch was not evaluated)."""
    return [None if isinstance(v, float) and math.isnan(v) else v for v in np.asarray(values).tolist()]


def write_episode(env, params, config, path):
    """The first evaluation episode of DEMO_KEY as a GIF (capped frames), titled with what was
    commanded and what happened. -> that title."""
    from minicrl import plots

    key = jax.random.PRNGKey(DEMO_KEY)
    name = config.env
    if family(name) == "grid":
        positions, episode = plots.grid_episodes(env, params, key, config)
        title = f"ICRL on {name}, commanded g*: the first {int(episode[-1]) + 1} evaluation episodes"
        plots.animate_grid(env, positions, episode, path, title=title)
    elif family(name) == "tag":                 # one step fewer: the next would reset the arena
        states = plots.tag_states(env, icrl.policy(params, env, config), key, steps=env.episode_limit - 1)
        tags = int(states[-1].episode_tags[0])
        title = (f"ICRL on {name}, commanded g* = 0 (a predator on the prey): "
                 f"{tags} tag{'s' * (tags != 1)} in this episode")
        plots.animate_tag(env, states, path, max_frames=100, title=title)
    else:
        states = plots.battle_states(env, key, params, config)
        alive = states.health[-1] > 0
        allies, enemies = alive[:env.num_agents].sum(), alive[env.num_agents:].sum()
        outcome = ("won" if not enemies else "lost" if not allies else "no winner") + \
            f" after {int(states.t[-1])} steps, {allies} of {env.num_agents} allies and " \
            f"{enemies} of {len(alive) - env.num_agents} enemies alive"
        title = f"ICRL on {name}, commanded g* = 0 (no enemy health left): {outcome}"
        plots.animate_battle(env, states, path, title=title)
    return title


def run_training(config, algo, out: pathlib.Path, animate: bool, goal="team"):
    """Train, then write metrics.json, params.npz, curve.png (and episode.gif). goal="each"
    trains Tag with one goal per predator (TagEnv.predator_distances), "team" with env.m_g."""
    from minicrl import plots

    out.mkdir(parents=True, exist_ok=True)
    env = make_env(config.env)
    overrides = {"m_g": env.predator_distances} if goal == "each" else {}
    train = icrl.make_train(config, env, **overrides) if algo == "icrl" else ppo.make_train(config, env, algo)
    params, metrics = train(jax.random.PRNGKey(config.seed))
    icrl.save(out / "params.npz", params)
    clean = {k: without_nan(vs) for k, vs in metrics.items()}
    (out / "metrics.json").write_text(json.dumps({"algo": algo, "config": dataclasses.asdict(config),
                                                  "metrics": clean}))
    plots.learning_curve(metrics, out / "curve.png", title=f"{algo.upper()} on {config.env}")
    written = [out / "metrics.json", out / "params.npz", out / "curve.png"]
    if animate:
        print(f"episode.gif: {write_episode(env, params, config, out / 'episode.gif')}")
        written.append(out / "episode.gif")
    final = [v for v in metrics["eval_success"] if not math.isnan(v)][-1]
    what = "win rate" if family(config.env) == "smax" else "success"
    print(f"final evaluation {what} {final:.2f} after {metrics['env_steps'][-1]} env steps "
          f"and {metrics['wall_time'][-1]:.0f} s")
    if family(config.env) == "tag" and algo == "icrl":
        from minicrl.envs import tag
        scores = tag.evaluate_policy(env, icrl.policy(params, env, config), jax.random.PRNGKey(DEMO_KEY))
        print(f"tags per episode {scores['tags_per_episode']:.2f} (256 evaluation episodes; "
              f"{scores['episodes_with_tag']:.2f} of them with a tag)")
    for path in written:
        print(f"wrote {path}")


def run_compare(env_name, algos, seeds, configs, out: pathlib.Path):
    """Train every algorithm on `seeds` seeds (vmapped, one budget for all its seeds), draw
    mean +- 1 sigma of the evaluation success on one axis, and compare the final scores."""
    import matplotlib.pyplot as plt
    from minicrl import plots, stats

    out.mkdir(parents=True, exist_ok=True)
    env = make_env(env_name)
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    fig, ax = plt.subplots(figsize=(6, 4))
    scores, saved = {}, {}
    for algo in algos:
        if algo == "icrl":
            _, metrics = icrl.train_seeds(configs[algo], keys, env)
        else:
            _, metrics = ppo.train_seeds(configs[algo], keys, env, algo)
        plots.seed_bands(ax, metrics, label=algo.upper())
        scores[algo] = stats.final_score(metrics["eval_success"])          # (S,)
        saved[algo] = {k: [without_nan(row) for row in v] for k, v in metrics.items()}
        print(f"{algo}: final score (mean of the last 3 evaluations) {np.mean(scores[algo]):.2f} "
              f"+- {np.std(scores[algo]):.2f} over {seeds} seeds, {int(metrics['env_steps'][0, -1])} "
              f"env steps in {metrics['wall_time'][0, -1]:.0f} s", flush=True)
    for other in algos[1:]:
        p, lo, hi = stats.probability_of_improvement(scores[algos[0]], scores[other])
        print(f"probability of improvement of {algos[0]} over {other}: {p:.2f} (95% interval {lo:.2f}-{hi:.2f})")
    ax.set(ylim=(-0.02, 1.02), title=f"{' vs '.join(a.upper() for a in algos)} on {env_name}")
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "compare.png", dpi=110)
    (out / "metrics.json").write_text(json.dumps({"env": env_name, "seeds": seeds, "metrics": saved}))
    for path in (out / "compare.png", out / "metrics.json"):
        print(f"wrote {path}")


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m minicrl", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    for name in ("train", "demo"):
        p = sub.add_parser(name, help=f"{name} an agent and write metrics, params and plots")
        p.add_argument("--env", default=DEMO_ENV, help="environment name, e.g. grid:maze")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--epochs", type=int, default=None, help="training epochs (default: Config)")
        p.add_argument("--out", type=pathlib.Path, default=pathlib.Path("runs") / name)
        if name == "train":
            p.add_argument("--algo", choices=ALGOS, default="icrl", help="ICRL or a sparse-reward baseline")
        p.add_argument("--goal", choices=("each", "team"), default=None,
                       help="Tag's goal map: one goal per predator (each, the default) or the team's m_g")
    p = sub.add_parser("eval", help="deterministic success rate of saved parameters")
    p.add_argument("--env", default=DEMO_ENV)
    p.add_argument("--params", type=pathlib.Path, required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--algo", choices=ALGOS, default="icrl", help="the algorithm that trained them")
    p = sub.add_parser("compare", help="several algorithms over seeds, curves as mean +- 1 sigma bands")
    p.add_argument("--env", default=DEMO_ENV)
    p.add_argument("--algos", nargs="+", choices=ALGOS, default=list(ALGOS))
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--seconds", type=float, default=60.0,
                   help="wall-clock budget per algorithm, shared by its seeds (they train vmapped)")
    p.add_argument("--epochs", type=int, default=None, help="train this many epochs instead of --seconds")
    p.add_argument("--out", type=pathlib.Path, default=pathlib.Path("runs") / "compare")
    args = parser.parse_args(argv)

    try:  # bad arguments end in one sentence, not a traceback
        env = make_env(args.env)
        if args.command == "eval":
            params = icrl.load(args.params)
            key, config = jax.random.PRNGKey(args.seed), presets.config(args.algo, args.env)
            evaluate = icrl.evaluate if args.algo == "icrl" else ppo.evaluate
            rate = evaluate(params, env, key, config)
        elif args.command == "compare":
            if args.seeds < 1:
                raise ValueError(f"--seeds must be a positive integer, got {args.seeds}")
            budget = dict(num_epochs=args.epochs, max_seconds=None) if args.epochs else \
                dict(num_epochs=1_000_000, max_seconds=args.seconds)
            configs = {a: presets.config(a, args.env, verbose=False, **budget) for a in args.algos}
            if not env.is_jax:
                raise ValueError(f"compare trains seeds vmapped and needs a JAX env; {args.env} steps "
                                 f"on the host: use train --seed for each seed")
        else:
            if args.command == "demo" and args.env.startswith("jaxmarl:"):
                raise ValueError("demo draws SMAX-lite's battles; train on jaxmarl:... with train")
            epochs = args.epochs if args.epochs is not None else (
                DEMO_EPOCHS.get(family(args.env)) if args.command == "demo" else None)
            changes = {} if epochs is None else {"num_epochs": epochs}
            algo = getattr(args, "algo", "icrl")
            config = presets.config(algo, args.env, seed=args.seed, **changes)
            if args.goal is not None and (family(args.env) != "tag" or algo != "icrl"):
                raise ValueError(f"--goal chooses the goal map ICRL learns on Tag; {args.env} with "
                                 f"{algo} has no choice of goal map")
            goal = args.goal or ("each" if family(args.env) == "tag" and algo == "icrl" else "team")
            if family(args.env) == "tag" and algo == "icrl":
                print(f"goal map: {'one goal per predator' if goal == 'each' else 'the team m_g'} "
                      f"(--goal {goal})")
    except (ValueError, OSError) as error:
        parser.exit(2, f"error: {error}\n")
    if args.command == "eval":
        print(f"evaluation success: {rate:.3f}")
    elif args.command == "compare":
        run_compare(args.env, args.algos, args.seeds, configs, args.out)
    else:
        run_training(config, algo, args.out, animate=args.command == "demo", goal=goal)


if __name__ == "__main__":
    main()
