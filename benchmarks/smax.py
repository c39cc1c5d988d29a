"""SMAX-lite against JaxMARL's SMAX: speed, scripted behaviour and (with --learning) ICRL
and the sparse-reward baselines after a fixed CPU budget. Prints `name: value` lines.

    python benchmarks/smax.py                      # throughput and behaviour, 3m and 2s3z
    python benchmarks/smax.py --learning           # + 15 min per seed: ICRL x2, IPPO, MAPPO on 3m

Throughput: env steps per second with random valid actions, the policy and env.step inside
one jit-compiled lax.scan over vmapped environments (a reset is computed on every step in
both engines, which both auto-reset). Compile time is printed apart. Both engines run in
this one process, interleaved, median of three repeats: compare them only as ratios.

Behaviour: win rate and mean episode length of three scripted ally policies against the
heuristic enemy, over the first episode of each of `--episodes` environments:
    random   uniform over the valid actions
    east     attack the lowest-index enemy in range, else move east
    stop     attack the lowest-index enemy in range, else stop
SMAX-lite's episodes that end in battle are one step longer than JaxMARL's, by design (the
episode ends one step after the battle, so that the winning observation is stored).

JaxMARL is optional (`pip install -e .[compare]`); without it only SMAX-lite's lines appear.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import pathlib
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from minicrl import icrl
from minicrl.envs import make_env
from minicrl.envs.smax import NUM_MOVES

WIN_BONUS = 100.0   # JaxMARL's reward at a win, raised so that a win is told apart from damage
SIZES = (1, 64, 256, 1024)
STEPS = {1: 2000, 64: 400, 256: 200, 1024: 100}   # scan length per batch size


# ---- scripted ally policies: functions of the action mask only, so both engines share them ----
def random_valid(key, mask):
    """mask (N, n) bool -> (N,) a uniformly random valid action per ally."""
    return jax.random.categorical(key, jnp.where(mask, 0.0, -jnp.inf), axis=-1)


def attack_else(fallback):
    """The lowest-index enemy in range, else `fallback` (where valid, else stop)."""
    def policy(key, mask):
        attack = mask[:, NUM_MOVES:]
        other = jnp.where(mask[:, fallback], fallback, NUM_MOVES - 1)
        return jnp.where(attack.any(1), NUM_MOVES + jnp.argmax(attack, axis=1), other)
    return policy


POLICIES = {"random": random_valid, "east": attack_else(1), "stop": attack_else(NUM_MOVES - 1)}


# ---- the two engines behind one interface: reset(key), and step(key, state, policy) ----------
class Engine:
    def __init__(self, name, reset, step):
        self.name, self.reset, self.step = name, reset, step


def smax_lite(map_name):
    env = make_env(f"smax:{map_name}")

    def step(key, state, policy):
        k_act, k_env = jax.random.split(key)
        actions = policy(k_act, env.action_mask(state))
        _, state, done, info = env.step(k_env, state, actions)
        return state, done, info["success"]

    return Engine("smax", lambda key: env.reset(key)[1], step)


def import_jaxmarl():
    """jaxmarl's SMAX module, or None when it is not installed (it prints at import: hush)."""
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            import jaxmarl  # noqa: F401
            from jaxmarl.environments import smax
        return smax
    except ImportError:
        return None


def jaxmarl_engine(jm_smax, map_name):
    env = jm_smax.HeuristicEnemySMAX(scenario=jm_smax.map_name_to_scenario(map_name),
                                     won_battle_bonus=WIN_BONUS)

    def step(key, state, policy):
        k_act, k_env = jax.random.split(key)
        avail = env.get_avail_actions(state)
        mask = jnp.stack([avail[a] for a in env.agents]).astype(bool)
        actions = policy(k_act, mask)
        _, state, reward, dones, _ = env.step(k_env, state, {a: actions[i] for i, a in enumerate(env.agents)})
        return state, dones["__all__"], reward[env.agents[0]] > WIN_BONUS / 2

    return Engine("jaxmarl", lambda key: env.reset(key)[1], step)


def make_runner(engine, policy, num_envs, length):
    """A compiled (key) -> (done, success), each (length, num_envs): `length` steps of
    `num_envs` environments from reset, the policy acting inside the scan."""
    def run(key):
        k_reset, k_run = jax.random.split(key)
        states = jax.vmap(engine.reset)(jax.random.split(k_reset, num_envs))
        one = lambda k, s: engine.step(k, s, policy)

        def body(states, k):
            states, done, success = jax.vmap(one)(jax.random.split(k, num_envs), states)
            return states, (done, success)

        return jax.lax.scan(body, states, jax.random.split(k_run, length))[1]
    return jax.jit(run)


# ---- throughput ------------------------------------------------------------------------
def throughput(engines, map_name, sizes, repeats=3):
    for n in sizes:
        runners, compile_s, rates = {}, {}, {e.name: [] for e in engines}
        for e in engines:
            runners[e.name] = make_runner(e, random_valid, n, STEPS[n])
            start = time.perf_counter()
            jax.block_until_ready(runners[e.name](jax.random.PRNGKey(0)))
            compile_s[e.name] = time.perf_counter() - start
        for rep in range(repeats):                       # interleaved, so load hits both alike
            for e in engines:
                start = time.perf_counter()
                jax.block_until_ready(runners[e.name](jax.random.PRNGKey(1 + rep)))
                rates[e.name].append(n * STEPS[n] / (time.perf_counter() - start))
        for e in engines:
            rate = statistics.median(rates[e.name])
            print(f"{e.name}_{map_name}_env_steps_per_s_{n}: {rate:.0f}")
            print(f"{e.name}_{map_name}_compile_plus_first_run_s_{n}: {compile_s[e.name]:.1f}", flush=True)
        if len(engines) == 2:
            ratio = statistics.median(rates["smax"]) / statistics.median(rates["jaxmarl"])
            print(f"smax_{map_name}_speedup_vs_jaxmarl_{n}: {ratio:.2f}", flush=True)


# ---- behaviour of the scripted policies ------------------------------------------------------
def first_episodes(done, success):
    """(win rate, mean length) over each env's first episode. done, success: (L, E)."""
    done, success = np.asarray(done), np.asarray(success)
    finished = done.any(0)
    end = np.argmax(done, axis=0)                                  # (E,) first done
    won = success[end, np.arange(done.shape[1])] & finished
    return won[finished].mean(), (end[finished] + 1).mean(), finished.mean()


def behaviour(engines, map_name, episodes, length=102):
    for policy_name, policy in POLICIES.items():
        for e in engines:
            done, success = make_runner(e, policy, episodes, length)(jax.random.PRNGKey(7))
            win, ep_len, finished = first_episodes(done, success)
            print(f"{e.name}_{map_name}_{policy_name}_win_rate: {win:.3f}")
            print(f"{e.name}_{map_name}_{policy_name}_episode_length: {ep_len:.1f}", flush=True)
            if finished < 1:
                print(f"{e.name}_{map_name}_{policy_name}_unfinished_fraction: {1 - finished:.3f}")


# ---- learning: ICRL and the sparse-reward baselines after the same CPU budget ---------------
# The knobs chosen for SMAX-lite 3m on 2 CPU cores. Replay ratio ~2 (40 x 256 samples per
# 64 x 25 x 3 agent steps). sample_rows="choice" keeps dead allies (who can only stop) out of
# the batch: with them, alpha steered the *mean* entropy to its target while living allies
# stayed near uniform, and the best evaluation in 10 loaded minutes was 0.39 (0.74 without).
# lr 1e-3 (not the paper's 3e-4) lets alpha fall within minutes: first wins after ~140k env
# steps, last three evaluations 0.70, 0.79, 0.68 in the same budget. target_entropy 0.5 nats
# (the default is 0.5 ln 8 = 1.04): with it the stochastic training win rate no longer lags
# the deterministic one by ~0.3, and one seed on one core ended at 0.85 (best 0.90) after 14
# min, against 0.76-0.77 before (SPEC's prototype lessons name this knob).
ICRL_SMAX = dict(
    num_envs=64, unroll_length=25, updates_per_epoch=40, batch_size=256, gamma=0.99,
    hidden=(256, 256), lr=1e-3, min_replay=50, max_replay=500, sample_rows="choice",
    target_entropy=0.5, eval_envs=256, eval_every=10)


def learning_icrl(map_name, seed, budget):
    config = icrl.Config(env=f"smax:{map_name}", seed=seed, num_epochs=1_000_000,
                         max_seconds=budget, verbose=True, **ICRL_SMAX)
    _, metrics = icrl.make_train(config)(jax.random.PRNGKey(seed))
    return metrics


def learning_baseline(map_name, algo, seed, budget):
    from minicrl import ppo  # the baselines' module, from the baselines issue
    config = ppo.Config(env=f"smax:{map_name}", seed=seed, num_epochs=1_000_000, max_seconds=budget,
                        eval_envs=256)   # the budget, not ppo.Config's 300 epochs, ends the run
    _, metrics = ppo.make_train(config, algo=algo)(jax.random.PRNGKey(seed))
    return metrics


def evaluations(metrics):
    """(wall time, win rate) of each evaluation in a run's metrics."""
    return [(t, v) for t, v in zip(metrics["wall_time"], metrics["eval_success"]) if not math.isnan(v)]


def learning(map_name, algos, seeds, budget, out, first_seed=0):
    curves = {}
    for algo in algos:
        runs = []
        for seed in range(first_seed, first_seed + seeds[algo]):  # one after another, each with the whole budget
            metrics = (learning_icrl(map_name, seed, budget) if algo == "icrl"
                       else learning_baseline(map_name, algo, seed, budget))
            runs.append({"seed": seed, "wall_time": [t for t, _ in evaluations(metrics)],
                         "env_steps": [s for s, v in zip(metrics["env_steps"], metrics["eval_success"])
                                       if not math.isnan(v)],
                         "win_rate": [v for _, v in evaluations(metrics)]})
        curves[algo] = runs
        save_curves(out, map_name, budget, curves)
        finals = [np.mean(r["win_rate"][-3:]) for r in runs]
        print(f"smax_{map_name}_{algo}_win_rate: {np.median(finals):.3f}", flush=True)
        if algo == "icrl":
            print(f"smax_{map_name}_icrl_best_win_rate: {np.median([max(r['win_rate']) for r in runs]):.3f}")
            first = [next((t for t, v in zip(r["wall_time"], r["win_rate"]) if v >= 0.5), math.nan)
                     for r in runs]
            print(f"smax_{map_name}_icrl_seconds_to_win_0.5: {np.median(first):.0f}", flush=True)


def save_curves(out, map_name, budget, curves):
    """Per-seed evaluation curves, {map: {budget_s, curves: {algo: [run, ...]}}}, for the notebooks."""
    out.parent.mkdir(parents=True, exist_ok=True)
    existing = json.loads(out.read_text()) if out.exists() else {}
    existing[map_name] = {"budget_s": budget, "curves": curves}
    out.write_text(json.dumps(existing, indent=1))


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--maps", nargs="*", default=["3m", "2s3z"])
    parser.add_argument("--sizes", nargs="*", type=int, default=list(SIZES))
    parser.add_argument("--episodes", type=int, default=1024, help="scripted episodes per policy")
    parser.add_argument("--no-throughput", action="store_true")
    parser.add_argument("--no-behaviour", action="store_true")
    parser.add_argument("--no-jaxmarl", action="store_true", help="SMAX-lite only, even where jaxmarl is installed")
    parser.add_argument("--learning", action="store_true", help="also train ICRL and the baselines")
    parser.add_argument("--learning-maps", nargs="*", default=["3m"])
    parser.add_argument("--budget", type=float, default=900.0, help="CPU seconds per seed")
    parser.add_argument("--algos", nargs="*", default=["icrl", "ippo", "mappo"])
    parser.add_argument("--icrl-seeds", type=int, default=2)
    parser.add_argument("--baseline-seeds", type=int, default=1)
    parser.add_argument("--first-seed", type=int, default=0,
                        help="seeds first-seed, first-seed + 1, ... (to split a run over processes)")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("benchmarks/results/smax.json"))
    args = parser.parse_args()
    for size in args.sizes:
        if size not in STEPS:
            parser.error(f"--sizes must be among {list(STEPS)}, got {size}")

    if args.learning and set(args.algos) - {"icrl"}:
        try:
            from minicrl import ppo  # noqa: F401
        except ImportError:
            parser.error("the baselines need minicrl.ppo, which is not installed here: use --algos icrl")
    jm_smax = None if args.no_jaxmarl else import_jaxmarl()
    print(f"jax_version: {jax.__version__}")
    if jm_smax is not None:
        from importlib.metadata import version
        print(f"jaxmarl_version: {version('jaxmarl')}", flush=True)
    for map_name in args.maps:
        engines = [smax_lite(map_name)] + ([jaxmarl_engine(jm_smax, map_name)] if jm_smax else [])
        if not args.no_throughput:
            throughput(engines, map_name, args.sizes)
        if not args.no_behaviour:
            behaviour(engines, map_name, args.episodes)
    if args.learning:
        seeds = {algo: args.icrl_seeds if algo == "icrl" else args.baseline_seeds for algo in args.algos}
        for map_name in args.learning_maps:
            learning(map_name, args.algos, seeds, args.budget, args.out, args.first_seed)


if __name__ == "__main__":
    main()
