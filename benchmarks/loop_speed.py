"""The training loop's speed, one checkout against another, side by side: each (algorithm, env)
trains with its presets in two processes at the same time, one per core (taskset), the two
checkouts swapping cores from run to run, for --runs interleaved runs. Prints `name: value`
lines: epochs per second after the first evaluation (compilation excluded), each checkout's
median, and the median and range of the per-run ratio (new over old).

    git worktree add /tmp/old <commit>
    python benchmarks/loop_speed.py --old /tmp/old --new . [--runs 5]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

CASES = {   # (algorithm, env): epochs per run, about half a minute of one core each
    ("icrl", "grid:switches"): 150,
    ("ippo", "grid:switches"): 150,
    ("icrl", "smax:3m"): 50,
    ("ippo", "smax:3m"): 120,
    ("icrl", "tag:3"): 100,
}

CHILD = r'''
import json, sys, time
import jax
algo, env_name, epochs = sys.argv[1], sys.argv[2], int(sys.argv[3])
try:                                    # this checkout's presets (minicrl/presets.py) ...
    from minicrl import presets
    config = presets.config(algo, env_name, num_epochs=epochs, verbose=False)
except ImportError:                     # ... or, before it, the CLI's
    from minicrl.__main__ import make_config
    config = make_config(algo, env_name, num_epochs=epochs, verbose=False)
from minicrl import icrl, ppo
start = time.perf_counter()
train = icrl.make_train(config) if algo == "icrl" else ppo.make_train(config, algo=algo)
_, metrics = train(jax.random.PRNGKey(0))
total = time.perf_counter() - start
first = config.eval_every               # the first evaluated epoch: compilation is done by then
wall = metrics["wall_time"]
print(json.dumps({"steady": (epochs - first) / (wall[-1] - wall[first - 1]), "total": epochs / total}))
'''


def child(tree, core, algo, env_name, epochs):
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_DISABLE_MOST_OPTIMIZATIONS", "XLA_FLAGS")}
    env.update(PYTHONPATH=os.path.abspath(tree), JAX_PLATFORMS="cpu")     # fully optimised, as a learner runs
    return subprocess.Popen(["taskset", "-c", str(core), sys.executable, "-c", CHILD, algo, env_name, str(epochs)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            cwd=os.path.abspath(tree))


def result(proc, what):
    out, err = proc.communicate()
    if proc.returncode:
        raise RuntimeError(f"{what} failed:\n{err[-3000:]}")
    return json.loads(out.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--old", required=True, help="the checkout to compare against")
    parser.add_argument("--new", default=".", help="the checkout measured")
    parser.add_argument("--runs", type=int, default=5)
    args = parser.parse_args()
    runs = {case: {"old": [], "new": []} for case in CASES}
    for r in range(args.runs):
        for (algo, env_name), epochs in CASES.items():
            cores = (0, 1) if r % 2 == 0 else (1, 0)
            procs = {side: child(getattr(args, side), core, algo, env_name, epochs)
                     for side, core in zip(("old", "new"), cores)}
            for side, proc in procs.items():
                runs[algo, env_name][side].append(result(proc, f"{side} {algo} {env_name}"))
            print(f"# run {r}: {algo} {env_name} " + " ".join(
                f"{side} {runs[algo, env_name][side][-1]['steady']:.2f}/s" for side in procs), flush=True)
    for (algo, env_name), sides in runs.items():
        name = f"{algo}_{env_name.replace(':', '_')}"
        for side in ("old", "new"):
            print(f"{name}_{side}_epochs_per_s: {statistics.median(r['steady'] for r in sides[side]):.3f}")
        for what in ("steady", "total"):
            ratios = [n[what] / o[what] for n, o in zip(sides["new"], sides["old"])]
            label = "" if what == "steady" else "_with_compile"
            print(f"{name}_new_over_old{label}: {statistics.median(ratios):.3f}  "
                  f"# runs {min(ratios):.3f}-{max(ratios):.3f}")


if __name__ == "__main__":
    main()
