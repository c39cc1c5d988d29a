"""Tag on pymunk: env throughput, then who tags most after the same CPU budget. `name: value` lines.

Throughput (env steps are arena-steps, random actions, side by side in one process):
    one_space        TagWorld: every arena in one pymunk.Space, bulk IO, numpy over the batch
    space_per_arena  the same vectorised numpy, but each arena in its own Space
    gym_style        GymStyleTag below: one env object per arena, its own Space, bodies read
                     and written one attribute at a time, its own observation, in a Python loop
                     (what one writes without this course; the same substeps, prey and
                     observation code, each called with a batch of one)
The greedy chaser's tags per episode in the one-Space and the gym-style env must agree within
2 standard errors (the same physics, so the same game).

Learning, for tag3 and tag6: ICRL and IPPO (sparse reward info["goal_reached"]) each train for
the same wall-clock budget, then 256 evaluation episodes of the deterministic policy; random
and the greedy chaser are evaluated the same way. icrl_each is ICRL with another goal map,
one goal per predator (TagEnv.predator_distances: each predator's own distance to the prey,
whose minimum is m_g), commanded g* = 0 alike: "every predator in contact", where m_g asks
only for "some predator in contact". Median over seeds. Per-seed curves go to
benchmarks/results/tag.json. Tags are predator-prey pairs in contact per step, summed over the
episode; the return is MPE's (+10 per contact to each predator) summed over the predators.
steps_with_tag counts the steps of an episode with at least one contact, however many
predators touch the prey: the steps at which m_g reads a contact.

    python benchmarks/tag.py                       # 10 min per learner and seed
    python benchmarks/tag.py --budget 120 --seeds 1 --skip-throughput
    python benchmarks/tag.py --skip-throughput --variants tag6 --policies ippo   # one entry at a time
A run replaces the (variant, policy) entries it trains in tag.json and keeps the others made
with the same --budget, --seeds and --episodes.
"""
import argparse
import importlib.util
import json
import pathlib
import time

import jax
import numpy as np

from minicrl import icrl, presets
from minicrl.envs import make_env, tag

VARIANTS = {"tag3": "tag:3", "tag6": "tag:6"}
RESULTS = pathlib.Path(__file__).parent / "results" / "tag.json"


# ----------------------------------------------------------------------------------------
# The gym-style baseline: one Python object per arena
# ----------------------------------------------------------------------------------------
class GymStyleTag:
    """One arena, its own Space, per-body attribute IO; tag.py's prey, controller and observation."""

    def __init__(self, env: tag.TagEnv, seed):
        self.env, self.rng = env, np.random.default_rng(seed)
        self.space = tag.new_space()
        self.bodies, shapes = tag.build_arena(self.space, env, (0.0, 0.0))
        self.index = {s: i for i, s in enumerate(shapes)}
        self.contact = np.zeros(env.num_predators, bool)
        self.space.on_collision(tag.PREDATOR, tag.PREY, pre_solve=self.touch)

    def touch(self, arbiter, space, data):
        self.contact[self.index[arbiter.shapes[0]]] = True

    def read(self):
        pos = np.array([tuple(b.position) for b in self.bodies])[None]      # (1, M, 2)
        return pos, np.array([tuple(b.velocity) for b in self.bodies])[None]

    def reset(self):
        for body, p in zip(self.bodies, tag.sample_layout(self.rng, self.env, 1)[0]):
            body.position, body.velocity, body.angle, body.angular_velocity = tuple(p), (0, 0), 0, 0
        self.t = 0
        return tag.observe(self.env, *self.read())[0]

    def step(self, action):
        """action (N, 2) -> obs (N, obs_dim), tags, done."""
        env = self.env
        pos, vel = self.read()
        target = tag.target_velocities(env, action[None], tag.flee_heading(self.rng, env, pos))
        self.contact[:] = False
        for _ in range(env.substeps):
            vel = np.array([tuple(b.velocity) for b in self.bodies])[None]
            forces = tag.drive_forces(env, vel, target)[0]
            for body, f in zip(self.bodies, forces):
                body.force = tuple(f)
            self.space.step(env.dt / env.substeps)
        self.t += 1
        tags, done = int(self.contact.sum()), self.t >= env.episode_limit
        return (self.reset() if done else tag.observe(env, *self.read())[0]), tags, done


class GymStyleVecEnv:
    """A list of GymStyleTag stepped one after another, as gym's SyncVectorEnv does."""

    def __init__(self, env, num_envs, seed=0):
        self.envs = [GymStyleTag(env, seed + e) for e in range(num_envs)]

    def reset(self):
        return np.stack([e.reset() for e in self.envs])

    def step(self, actions):
        out = [e.step(a) for e, a in zip(self.envs, actions)]
        return np.stack([o[0] for o in out]), np.array([o[1] for o in out]), np.array([o[2] for o in out])


# ----------------------------------------------------------------------------------------
# Throughput
# ----------------------------------------------------------------------------------------
def steps_per_second(make, num_envs, num_agents, steps=50, repeats=3):
    """Best of `repeats` timings of `steps` env steps with random actions; arena-steps per second."""
    step, state = make()
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, num_envs, num_agents, 2))
    keys = list(jax.random.split(jax.random.PRNGKey(0), steps))
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for a, k in zip(actions, keys):
            state = step(k, state, a)
        best = min(best, time.perf_counter() - start)
    return num_envs * steps / best


def batched_stepper(env, num_envs, one_space):
    envs = env.batched(num_envs, one_space)

    def make():
        state = envs.reset(jax.random.PRNGKey(0))[1]
        return (lambda k, s, a: envs.step(k, s, a)[1]), state
    return make


def gym_stepper(env, num_envs):
    def make():
        vec = GymStyleVecEnv(env, num_envs)
        vec.reset()
        return (lambda k, s, a: vec.step(a)), None
    return make


def greedy_agreement(env, episodes=256):
    """Greedy tags per episode, one-Space vs gym-style: (mean, standard error) of each."""
    greedy = tag.greedy_policy(env)
    one = tag.evaluate_policy(env, greedy, jax.random.PRNGKey(11), episodes)["tags"]
    vec = GymStyleVecEnv(env, episodes, seed=10_000)
    obs, tags = vec.reset(), np.zeros(episodes)
    for k in jax.random.split(jax.random.PRNGKey(12), env.episode_limit):
        obs, step_tags, _ = vec.step(greedy(k, obs))
        tags += step_tags
    return [(x.mean(), x.std(ddof=1) / np.sqrt(len(x))) for x in (one, tags)]


def throughput():
    env = make_env("tag:3")
    for n in (64, 256):
        rates = {name: steps_per_second(make, n, env.num_agents) for name, make in (
            ("one_space", batched_stepper(env, n, True)),
            ("space_per_arena", batched_stepper(env, n, False)),
            ("gym_style", gym_stepper(env, n)))}
        for name, rate in rates.items():
            print(f"tag_env_steps_per_s_{name}_{n}: {rate:.0f}")
        print(f"tag_speedup_vs_gym_style_{n}: {rates['one_space'] / rates['gym_style']:.1f}")
        print(f"tag_speedup_vs_space_per_arena_{n}: {rates['one_space'] / rates['space_per_arena']:.1f}")
    (m1, s1), (m2, s2) = greedy_agreement(env)
    print(f"tag_greedy_tags_per_episode_one_space: {m1:.2f}")
    print(f"tag_greedy_tags_per_episode_gym_style: {m2:.2f}")
    print(f"tag_greedy_one_space_minus_gym_style_in_standard_errors: {(m1 - m2) / np.hypot(s1, s2):.2f}")


# ----------------------------------------------------------------------------------------
# Learning
# ----------------------------------------------------------------------------------------
def icrl_config(name, seed, budget):
    config = presets.config("icrl", name, seed=seed, num_epochs=10**6, max_seconds=budget, verbose=False)
    assert config.min_replay == make_env(name).episode_limit   # one whole episode
    return config


def train_icrl(env, name, seed, budget, **overrides):
    config = icrl_config(name, seed, budget)
    params, metrics = icrl.make_train(config, env, **overrides)(jax.random.PRNGKey(seed))
    return icrl.policy(params, env, config), metrics


def train_icrl_each(env, name, seed, budget):
    """ICRL with one goal per predator, its own distance to the prey (not the paper's team m_g)."""
    return train_icrl(env, name, seed, budget, m_g=env.predator_distances)


def train_ippo(env, name, seed, budget):
    from minicrl import ppo   # the baselines' module; its own tuned hyperparameters
    config = presets.config("ippo", name, seed=seed, num_epochs=10**6, max_seconds=budget, verbose=False)
    params, metrics = ppo.make_train(config, env, algo="ippo")(jax.random.PRNGKey(seed))
    return icrl.policy(params, env, config, ppo.head(env)), metrics


LEARNERS = {"icrl": train_icrl, "icrl_each": train_icrl_each, "ippo": train_ippo}
SCRIPTED = {"random": tag.random_policy, "greedy": tag.greedy_policy}
SCORES = ("tags_per_episode", "episodes_with_tag", "return", "steps_with_tag")
CURVES = ("epoch", "env_steps", "wall_time", "eval_success", "train_success")


def evaluation_rows(metrics):
    """The curve at the epochs with an evaluation (eval_success is nan elsewhere); {} for scripted policies."""
    if "eval_success" not in metrics:
        return {}
    keep = np.isfinite(np.asarray(metrics["eval_success"], float))
    return {k: np.asarray(metrics[k])[keep].tolist() for k in CURVES if k in metrics}


def save(results, v, policy_name, runs):
    """Write one (variant, policy) entry into RESULTS, keeping the file's other entries when
    they were made with the same budget, seeds and episodes (and dropping them otherwise), so
    that variants or policies can be run one at a time. Two processes that save at the same
    moment can lose one entry: run them side by side in separate checkouts, then merge."""
    old = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    same = all(old.get(k) == results[k] for k in ("budget_s", "seeds", "episodes"))
    merged = {**results, "variants": old["variants"] if same else {}}
    merged["variants"].setdefault(v, {})[policy_name] = runs
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps(merged, indent=1))


def learning(budget, seeds, episodes, policies, variants):
    if "ippo" in policies and importlib.util.find_spec("minicrl.ppo") is None:
        print("# ippo skipped: minicrl.ppo is not in this checkout")
        policies = [p for p in policies if p != "ippo"]
    results = {"budget_s": budget, "seeds": seeds, "episodes": episodes}
    for v in variants:
        name = VARIANTS[v]
        env = make_env(name)
        for policy_name in policies:
            runs = []
            for seed in range(seeds):
                if policy_name in SCRIPTED:
                    policy, metrics = SCRIPTED[policy_name](env), {}
                else:
                    policy, metrics = LEARNERS[policy_name](env, name, seed, budget)
                score = tag.evaluate_policy(env, policy, jax.random.PRNGKey(1000 + seed), episodes)
                runs.append({"seed": seed, **{k: float(score[k]) for k in SCORES},
                             "curve": evaluation_rows(metrics)})
            save(results, v, policy_name, runs)
            for k in SCORES:
                print(f"{v}_{policy_name}_{k}: {np.median([r[k] for r in runs]):.3f}", flush=True)
    print(f"# per-seed curves written to {RESULTS}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--budget", type=float, default=600.0, help="seconds of training per learner and seed")
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--episodes", type=int, default=256, help="evaluation episodes per policy and seed")
    parser.add_argument("--policies", nargs="+", default=[*SCRIPTED, *LEARNERS],
                        choices=[*SCRIPTED, *LEARNERS])
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--skip-throughput", action="store_true")
    parser.add_argument("--skip-learning", action="store_true")
    args = parser.parse_args()
    if not args.skip_throughput:
        throughput()
    if not args.skip_learning:
        learning(args.budget, args.seeds, args.episodes, args.policies, args.variants)
