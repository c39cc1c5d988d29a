"""Small seeded runs whose numbers pin what the learners compute: each epoch's losses and
statistics, and each parameter leaf's sum and norm at the end. tests/test_reference.py holds
the code to tests/fixtures/reference_run.json, written by this file from the code it names
(so that a refactor of the loop cannot change the algorithm unseen). Rewrite it only when the
algorithm is meant to change, under make test's XLA settings:

    JAX_PLATFORMS=cpu JAX_DISABLE_MOST_OPTIMIZATIONS=1 XLA_FLAGS=--xla_cpu_use_fusion_emitters=false \
        python tests/reference_run.py --write
"""
from __future__ import annotations

import argparse
import json
import math
import pathlib
import subprocess

import jax
import numpy as np

from minicrl import icrl, ppo
from minicrl.envs import make_env

FIXTURE = pathlib.Path(__file__).parent / "fixtures" / "reference_run.json"
SMALL = dict(num_envs=8, hidden=(64, 64), eval_envs=8, eval_every=5, verbose=False)
# ICRL's settings per run: updates_per_epoch 4, the env family's buffer and goal settings written
# out (so the fixture does not move with the presets); epochs = the warm-up + 5 of updates.
ICRL_RUNS = {
    "icrl_grid_switches": dict(env="grid:switches", updates_per_epoch=4),
    "icrl_smax_tiny": dict(env="smax:tiny", updates_per_epoch=4, unroll_length=25, gamma=0.99,
                           min_replay=50, max_replay=500, sample_rows="choice", target_entropy=0.5),
    "icrl_tag_tiny": dict(env="tag:tiny", updates_per_epoch=4, min_replay=50),
}
PPO_RUNS = {   # 2 passes x 2 minibatches = 4 gradient steps per epoch, 5 epochs
    f"{algo}_grid_switches": dict(env="grid:switches", update_epochs=2, num_minibatches=2, algo=algo)
    for algo in ("ippo", "mappo")
}


def icrl_run(settings):
    config = icrl.Config(**SMALL, **settings)
    warm_up = math.ceil(config.min_replay / config.unroll_length) - 1    # epochs before the first update
    config = icrl.Config(**SMALL, **settings, num_epochs=warm_up + 5)
    return icrl.make_train(config, make_env(config.env))(jax.random.PRNGKey(0))


def ppo_run(settings):
    settings = dict(settings)
    algo = settings.pop("algo")
    config = ppo.Config(**SMALL, **settings, num_epochs=5)
    return ppo.make_train(config, make_env(config.env), algo)(jax.random.PRNGKey(0))


def summary(params, metrics):
    """Per-epoch metrics but the wall clock (nan as None), and each leaf's sum and norm."""
    leaves = jax.tree_util.tree_flatten_with_path(params)[0]
    return {
        "metrics": {k: [None if math.isnan(v) else float(v) for v in np.asarray(vs, float)]
                    for k, vs in metrics.items() if k != "wall_time"},
        "leaves": {jax.tree_util.keystr(path): [float(np.sum(x)), float(np.linalg.norm(np.ravel(x)))]
                   for path, x in leaves},
    }


def all_runs(names=None):
    runs = {**{n: (icrl_run, s) for n, s in ICRL_RUNS.items()}, **{n: (ppo_run, s) for n, s in PPO_RUNS.items()}}
    return {name: summary(*fn(settings)) for name, (fn, settings) in runs.items() if names is None or name in names}


def versions():
    import jaxlib
    return {"jax": jax.__version__, "jaxlib": jaxlib.__version__}


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--write", action="store_true", help=f"write {FIXTURE.name}")
    args = parser.parse_args()
    jax.config.update("jax_default_matmul_precision", "highest")   # as tests/conftest.py
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                            cwd=FIXTURE.parents[1]).stdout.strip()
    out = {"commit": commit, **versions(), "runs": all_runs()}
    if args.write:
        FIXTURE.parent.mkdir(exist_ok=True)
        FIXTURE.write_text(json.dumps(out, indent=1) + "\n")
        print(f"wrote {FIXTURE}")
    else:
        print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
