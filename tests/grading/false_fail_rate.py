"""How often does the grader fail a correct answer? Run on the solutions (not part of make test):

    PYTHONPATH=. JAX_PLATFORMS=cpu .venv/bin/python tests/grading/false_fail_rate.py --seeds 200
    PYTHONPATH=. JAX_PLATFORMS=cpu .venv/bin/python tests/grading/false_fail_rate.py --learning

The first runs every distribution check of the grader (the chi-square and KS tests) with 200
other seeds and prints how many fail. The second trains every plug-in learning check on 5
seeds and prints each final success beside the grader's threshold.
"""
import argparse
import functools
import importlib.util
import os
import pathlib
import sys
import time

HERE = pathlib.Path(__file__).parent
sys.path.insert(0, str(HERE))
import gradelib  # noqa: E402

for name, value in gradelib.CHILD_ENV.items():     # the grader's own setting, set before jax loads
    os.environ.setdefault(name, value)


def module(path):
    spec = importlib.util.spec_from_file_location(path.stem, path)
    m = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(m)
    return m


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--impl", default="solutions")
    parser.add_argument("--seeds", type=int, default=200)
    parser.add_argument("--learning", action="store_true")
    parser.add_argument("--only", nargs="*", help="with --learning: these checks only, in this order")
    args = parser.parse_args()
    impl = gradelib.resolve_impl(args.impl)
    ex02, ex04 = module(HERE / "test_ex02_relabeling.py"), module(HERE / "test_ex04_soft_actions.py")
    sol02 = gradelib.load_learner(impl / "ex02_relabeling.py", "ex02_relabeling")
    sol04 = gradelib.load_learner(impl / "ex04_soft_actions.py", "ex04_soft_actions")
    if args.learning:
        return learning(impl, args.only)
    checks = [(f"sample_future_indices, gamma {g}", lambda s, g=g: ex02.check_truncated_geometric(
                  functools.partial(ex02.draws, sol02.sample_future_indices), g, s)) for g in (0.3, 0.5, 0.9, 0.99)]
    checks += [(f"sample_batch, {w}", lambda s, w=w: ex02.check_uniform_batch(
                   functools.partial(ex02.batches, sol02.sample_batch), w, s))
               for w in ex02.BUFFERS]
    checks += [(f"gumbel_softmax, tau {t}", lambda s, t=t: ex04.check_gumbel_distribution(
                   functools.partial(ex04.gumbel_draws, sol04.gumbel_softmax), t, s))
               for t in (0.5, 1.0, 3.0)]
    # discrete_head is graded with the oracle's gumbel_softmax (gradelib's rule)
    sol04.gumbel_softmax = gradelib.oracle().gumbel_softmax
    checks += [(f"discrete_head, tau {t}", lambda s, t=t: ex04.check_head_distribution(
                   functools.partial(ex04.head_draws, sol04.discrete_head), t, s))
               for t in (0.5, 2.0)]
    print(f"distribution checks of the grader on {impl}, seeds 1..{args.seeds} (alpha {gradelib.ALPHA} per test statistic)")
    for name, check in checks:
        start, failures = time.perf_counter(), 0
        for seed in range(1, args.seeds + 1):
            try:
                check(seed * 7919)
            except gradelib.GradingFailure:
                failures += 1
        print(f"false fails: {failures}/{args.seeds}  {name}  ({time.perf_counter() - start:.0f} s)", flush=True)


def learning(impl, only=None):
    """Every plug-in learning check, solution plugged in, seeds 0..4, scored as the grader
    scores it (gradelib.success_rate of the trained parameters)."""
    import numpy as np
    from minicrl import icrl
    ex01 = gradelib.load_learner(impl / "ex01_infonce.py", "ex01_infonce")
    ex02 = gradelib.load_learner(impl / "ex02_relabeling.py", "ex02_relabeling")
    ex03 = gradelib.load_learner(impl / "ex03_goal_maps.py", "ex03_goal_maps")
    ex04 = gradelib.load_learner(impl / "ex04_soft_actions.py", "ex04_soft_actions")
    ex05 = gradelib.load_learner(impl / "ex05_training_step.py", "ex05_training_step")
    room, pair = gradelib.room_env(), gradelib.pair_env()
    runs = {
        "energy": lambda s: swap("energy", ex01.energy, s),
        "infonce_loss": lambda s: in_room(s, loss_fn=ex01.infonce_loss),
        "episode_ends": lambda s: swap("episode_ends", ex02.episode_ends, s),
        "sample_future_indices": lambda s: in_room(s, relabel=ex02.sample_future_indices),
        "sample_batch": lambda s: in_room(s, sample_batch=ex02.sample_batch),
        "gumbel_softmax": lambda s: swap("gumbel_softmax", ex04.gumbel_softmax, s),
        "discrete_head": lambda s: in_room(s, head=ex04.discrete_head),
        "actor_loss": lambda s: in_room(s, actor_loss=ex04.actor_loss),
        "make_rendezvous_goal": lambda s: hall(ex03.make_rendezvous_goal, s),
        "alpha_loss": lambda s: swap("alpha_loss", ex05.alpha_loss, s),
        "update_step": lambda s: swap("update_step", ex05.update_step, s),
        "record": lambda s: in_pair(ex05.record, s),
        "untrained": lambda s: untrained(room, s),
        "1-bit-goal": lambda s: hall(None, s),
    }

    def in_room(seed, **pieces):
        return gradelib.success_rate(room, gradelib.train_params(room, seed, **pieces))

    def swap(name, fn, seed):
        with gradelib.Patched([(icrl, name, fn)]):
            return in_room(seed)

    def hall(make, seed):
        env = gradelib.hall_env()
        pieces = {} if make is None else dict(zip(("m_g", "g_star"), make(env)))
        params = gradelib.train_params(env, seed, gradelib.hall_config(), **pieces)
        return gradelib.success_rate(env, params, gradelib.hall_config(), g_star=pieces.get("g_star"),
                                     deterministic=False)

    def in_pair(record, seed):
        with gradelib.Patched([(icrl, "record", record)]):
            params = gradelib.train_params(pair, seed, gradelib.hall_config())
        return gradelib.success_rate(pair, params, gradelib.hall_config())

    def untrained(env, seed):
        import jax
        params = icrl.init_params(jax.random.PRNGKey(seed), env.obs_dim, env.action_spec, env.goal_dim,
                                  gradelib.tiny_config())
        return icrl.evaluate(params, env, jax.random.PRNGKey(seed + 1), gradelib.tiny_config(), num_envs=128)

    for name in only or runs:
        run = runs[name]
        start = time.perf_counter()
        values = [run(seed) for seed in range(5)]
        threshold = gradelib.THRESHOLD["hall" if "goal" in name else "pair" if name == "record" else "room"]
        print(f"{name}: success {', '.join(f'{v:.2f}' for v in values)} (min {min(values):.2f}, "
              f"threshold {threshold}) {time.perf_counter() - start:.0f} s", flush=True)


if __name__ == "__main__":
    main()
