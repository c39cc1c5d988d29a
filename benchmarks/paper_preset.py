"""The paper's scale (minicrl.presets.PAPER) on smax:3m, measured on this CPU: FLOPs per epoch,
the CPU's GFLOP/s, a GPU estimate on paper, the peak memory of one epoch with and without
buffer donation, and (with --smoke) a short training run beside the course's own settings
(side by side, one core each). Prints `name: value` lines. Run through benchmarks/smax.py, or alone:

    python benchmarks/smax.py --no-throughput --no-behaviour --learning --preset paper
    python benchmarks/paper_preset.py --smoke 600        # and the 10-minute smoke runs

FLOPs come from XLA's own count, jit(...).lower(...).compile().cost_analysis(). XLA counts the
body of a loop once, whatever its trip count, so the counts are taken per step and multiplied:
one gradient step (update_step) x updates_per_epoch, plus one relabeling of the buffer; one
env step of collection (icrl.env_step) x unroll_length.

GPU estimate: the updates' FLOPs for 50M env steps, divided by a fraction (10%, 30%, 60%) of
the peak of one H100 SXM, dense, from NVIDIA's H100 Tensor Core GPU datasheet: 67 TFLOP/s
FP32 and 1979 TFLOP/s BF16 Tensor Core *with sparsity*, so 989.5 dense. Collection steps an
environment and is not FLOP-bound, so the estimate covers the updates only.

Memory: one process per setting (the peak resident set, ru_maxrss, of a fresh process), that
builds the preset's buffer, collects twice and updates once (2 gradient steps: a lax.scan's
memory does not grow with its length), with the jitted collect and
update donating their buffer and train state (as the runner's chunks do), or not.
"""
from __future__ import annotations

import argparse
import math
import os
import resource
import shutil
import subprocess
import sys
import time
from functools import partial

import jax
import jax.numpy as jnp

from minicrl import icrl, presets, runner

ENV = "smax:3m"
ENV_STEPS = 50_000_000                                      # the paper's budget per run
H100_TFLOPS = {"fp32": 67.0, "bf16": 989.5}                 # dense, NVIDIA's H100 SXM datasheet
FRACTIONS = (0.1, 0.3, 0.6)


def preset(name, **overrides):
    """Config for ENV: the paper's scale ("paper", presets.PAPER) or the course's ("smax")."""
    settings = presets.PAPER if name == "paper" else presets.settings("icrl", ENV)
    return icrl.Config(env=ENV, **{**settings, "verbose": False, **overrides})


def abstract_run(config):
    """(setup, shapes of one seed's carry: train state, envs, buffer), with nothing allocated."""
    setup = icrl.make_setup(config)
    return setup, jax.eval_shape(partial(icrl.init_run, setup), jax.random.PRNGKey(0))


def gflop(fn, *args):
    """XLA's FLOP count of fn(*args), in GFLOP; args may be abstract (jax.ShapeDtypeStruct)."""
    cost = jax.jit(fn).lower(*args).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost          # older JAX: one dict per device
    return cost["flops"] / 1e9


def flop_counts(config):
    """GFLOP of one gradient step, one relabeling, and one env step of collection (icrl.env_step,
    the stochastic actor), each on the run's own compiled pieces."""
    setup, carry = abstract_run(config)
    key = jax.ShapeDtypeStruct((2,), jnp.uint32)
    future = jax.ShapeDtypeStruct(carry.buffer.data.episode_id.shape, jnp.int32)
    batch = jax.eval_shape(partial(setup.pieces.sample_batch, batch_size=config.batch_size), key, carry.buffer, future)
    step = gflop(partial(icrl.update_step, config=config, pieces=setup.pieces), carry.state, batch, key)
    relabel = gflop(partial(setup.pieces.relabel, gamma=config.gamma), key, carry.buffer.data.episode_id)
    env_step = gflop(partial(icrl.env_step, setup), carry.state.params, carry.envs, key)
    return step, relabel, env_step


def measured_gflop_per_s(config, step_gflop, steps=20, repeats=3):
    """GFLOP/s of the preset's own gradient steps on this CPU: `steps` of them in one lax.scan
    on a full batch of random data, the best of `repeats` (compile excluded)."""
    setup = icrl.make_setup(config)
    carry = jax.jit(partial(icrl.init_run, setup))(jax.random.PRNGKey(0))
    state, buffer = carry.state, carry.buffer
    batch = icrl.Batch(*(jax.random.normal(jax.random.PRNGKey(i), x.shape[1:]).astype(x.dtype)
                         for i, x in enumerate((buffer.data.obs, buffer.data.action))),
                       jnp.ones(buffer.data.mask.shape[1:], bool), jnp.zeros(buffer.data.goal.shape[1:]))
    batch = jax.tree.map(lambda x: x[: config.batch_size], batch)
    del buffer, carry

    @jax.jit
    def run(state, keys):
        one = lambda s, k: (icrl.update_step(s, batch, k, config, setup.pieces)[0], None)
        return jax.lax.scan(one, state, keys)[0]

    keys = jax.random.split(jax.random.PRNGKey(1), steps)
    jax.block_until_ready(run(state, keys))
    best = math.inf
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(run(state, keys))
        best = min(best, time.perf_counter() - start)
    return steps * step_gflop / best


def one_epoch_memory(donate):
    """Run in a child process: build the preset's buffer, collect twice, update once; print
    the peak resident set in MB. donate: the runner's compiled chunks (the carry donated), or
    the same epochs jitted without donation."""
    config = preset("paper", updates_per_epoch=2)   # a lax.scan's memory does not grow with its length
    run = icrl.make_run(config)
    carry = run.init(jax.random.PRNGKey(0))
    for chunk in (runner.Chunk(1, 1, True, False, 1), runner.Chunk(2, 1, False, False, 1)):  # collect; collect, update
        if donate:
            carry, _ = run.epochs(carry, chunk)
        else:
            epoch = run.learner.warm_up if chunk.warm_up else run.learner.epoch
            carry, _ = jax.jit(partial(runner.scan_epochs, epoch, 1))(carry, 1)
    jax.block_until_ready(carry)
    print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)   # KB on Linux


def children(*arg_lists, timeout=3600):
    """Run this file once per argument list, side by side, each in a fresh process pinned to
    its own core where there are enough; the last line each printed."""
    cores = sorted(os.sched_getaffinity(0))
    pinned = len(cores) >= len(arg_lists) and shutil.which("taskset")
    pin = lambda i: ["taskset", "-c", str(cores[i])] if pinned else []
    procs = [subprocess.Popen([*pin(i), sys.executable, __file__, *args], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for i, args in enumerate(arg_lists)]
    lines = []
    for args, proc in zip(arg_lists, procs):
        out, err = proc.communicate(timeout=timeout)
        if proc.returncode:
            raise RuntimeError(f"child {args} failed:\n{err[-2000:]}")
        lines.append(out.strip().splitlines()[-1])
    return lines


def smoke(name, budget):
    """Train ENV with preset(name) for `budget` seconds (checked between chunks); print how far it got."""
    config = preset(name, max_seconds=budget, num_epochs=10**6)     # the clock stops it
    _, metrics = icrl.make_train(config)(jax.random.PRNGKey(0))
    updated = sum(1 for loss in metrics.get("critic_loss", []) if not math.isnan(loss))
    evals = [s for s in metrics["eval_success"] if not math.isnan(s)]
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"{name} {len(metrics['epoch'])} {metrics['env_steps'][-1]} {updated * config.updates_per_epoch} "
          f"{metrics['wall_time'][-1]:.0f} {evals[-1] if evals else math.nan:.3f} {rss:.0f}")


def report(smoke_budget=None):
    """Print the paper_preset_* lines (and, with smoke_budget, the smoke runs')."""
    config = preset("paper")
    step, relabel, env_step = flop_counts(config)
    update = step * config.updates_per_epoch + relabel
    collect = env_step * config.unroll_length
    epochs = math.ceil(ENV_STEPS / (config.num_envs * config.unroll_length))
    print(f"paper_preset_env: {ENV}")
    print(f"paper_preset_step_gflop: {step:.2f}")
    print(f"paper_preset_relabel_gflop: {relabel:.4f}")
    print(f"paper_preset_update_gflop: {update:.1f}  # {config.updates_per_epoch} x {step:.2f} + {relabel:.4f}")
    print(f"paper_preset_collect_gflop: {collect:.1f}  # {config.unroll_length} x {env_step:.3f}")
    print(f"paper_preset_updates_per_epoch: {config.updates_per_epoch}")
    print(f"paper_preset_epochs: {epochs}  # ceil(50M / ({config.num_envs} x {config.unroll_length}))")
    assert epochs == config.num_epochs, "presets.PAPER['num_epochs'] should reach 50M env steps"
    cpu = measured_gflop_per_s(config, step)
    print(f"cpu_measured_gflop_per_s: {cpu:.1f}  # the preset's gradient steps, {jax.device_count()} "
          f"CPU device(s)")
    total = update * epochs
    print(f"paper_preset_update_tflop_50m: {total / 1e3:.0f}  # {update:.1f} GFLOP x {epochs} epochs")
    print(f"paper_preset_cpu_hours_updates: {total / cpu / 3600:.0f}  # at the measured GFLOP/s")
    for dtype, peak in H100_TFLOPS.items():
        for fraction in FRACTIONS:
            hours = total / (fraction * peak * 1e3) / 3600
            print(f"paper_preset_h100_{dtype}_{round(fraction * 100)}pct_gpu_hours: {hours:.2f}  "
                  f"# {total / 1e3:.0f} TFLOP / ({fraction} x {peak} TFLOP/s), updates only")
    for how in ("copy", "donate"):                  # one at a time: each holds the buffer
        mb = float(children(("--memory", how))[0])
        print(f"paper_preset_epoch_peak_rss_mb_{'donated' if how == 'donate' else 'copied'}: {mb:.0f}")
    if smoke_budget:
        runs = [("--smoke-child", name, str(smoke_budget)) for name in ("paper", "smax")]
        for line in children(*runs, timeout=smoke_budget * 4 + 600):
            name, epochs_run, steps, updates, wall, last_eval, rss = line.split()
            for key, value in (("epochs", epochs_run), ("env_steps", steps), ("updates", updates),
                               ("wall_s", wall), ("last_eval_win_rate", last_eval), ("peak_rss_mb", rss)):
                print(f"smoke_{name}_{key}: {value}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--smoke", type=float, default=None, help="also train each setting this many seconds")
    parser.add_argument("--memory", choices=("donate", "copy"), help=argparse.SUPPRESS)
    parser.add_argument("--smoke-child", nargs=2, metavar=("PRESET", "BUDGET"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.memory:
        one_epoch_memory(args.memory == "donate")
    elif args.smoke_child:
        smoke(args.smoke_child[0], float(args.smoke_child[1]))
    else:
        report(args.smoke)


if __name__ == "__main__":
    main()
