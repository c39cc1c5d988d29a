"""Command line: python -m minicrl train|eval|demo ...

    python -m minicrl train --env grid:switches --seed 0 --out runs/x
    python -m minicrl eval  --env grid:switches --params runs/x/params.npz
    python -m minicrl demo  --out runs/demo
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import pathlib

import jax

from minicrl import icrl
from minicrl.envs import make_env

DEMO_ENV = "grid:switches"  # two agents learn to hold both switches at once, in about a minute


def run_training(config: icrl.Config, out: pathlib.Path, animate: bool):
    """Train, then write metrics.json, params.npz, curve.png (and episode.gif)."""
    from minicrl import plots

    out.mkdir(parents=True, exist_ok=True)
    env = make_env(config.env)
    params, metrics = icrl.make_train(config, env)(jax.random.PRNGKey(config.seed))
    icrl.save(out / "params.npz", params)
    clean = {k: [None if isinstance(v, float) and math.isnan(v) else v for v in vs] for k, vs in metrics.items()}
    (out / "metrics.json").write_text(json.dumps({"config": dataclasses.asdict(config), "metrics": clean}))
    plots.learning_curve(metrics, out / "curve.png", title=f"ICRL on {config.env}")
    written = [out / "metrics.json", out / "params.npz", out / "curve.png"]
    if animate and config.env.startswith("grid:"):
        positions, episode = plots.grid_episodes(env, params, jax.random.PRNGKey(config.seed + 1), config)
        plots.animate_grid(env, positions, episode, out / "episode.gif")
        written.append(out / "episode.gif")
    final = [v for v in metrics["eval_success"] if not math.isnan(v)][-1]
    print(f"final evaluation success {final:.2f} after {metrics['env_steps'][-1]} env steps "
          f"and {metrics['wall_time'][-1]:.0f} s")
    for path in written:
        print(f"wrote {path}")


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m minicrl", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    for name in ("train", "demo"):
        p = sub.add_parser(name, help=f"{name} ICRL and write metrics, params and plots")
        p.add_argument("--env", default=DEMO_ENV, help="environment name, e.g. grid:maze")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--epochs", type=int, default=None, help="training epochs (default: Config)")
        p.add_argument("--out", type=pathlib.Path, default=pathlib.Path("runs") / name)
    p = sub.add_parser("eval", help="deterministic success rate of saved parameters")
    p.add_argument("--env", default=DEMO_ENV)
    p.add_argument("--params", type=pathlib.Path, required=True)
    p.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    try:  # bad arguments end in one sentence, not a traceback
        env = make_env(args.env)
        if args.command == "eval":
            rate = icrl.evaluate(icrl.load(args.params), env, jax.random.PRNGKey(args.seed))
        else:
            config = icrl.Config(env=args.env, seed=args.seed)
            if args.epochs is not None:
                config = dataclasses.replace(config, num_epochs=args.epochs)
            icrl.check_config(config)
    except (ValueError, OSError) as error:
        parser.exit(2, f"error: {error}\n")
    if args.command == "eval":
        print(f"evaluation success: {rate:.3f}")
    else:
        run_training(config, args.out, animate=args.command == "demo")


if __name__ == "__main__":
    main()
