"""The machinery every learner's loop needs, and no algorithm: ICRL (icrl.py) and PPO (ppo.py)
both train through it, so the two compare like for like.

    1. settings   RunConfig, the fields both learners share; check_fields
    2. acting     EnvCarry, reset, step_envs, rollout, from_reset, success_rate, evaluation
    3. compiling  Learner (one seed's pure functions), Run (them compiled: one seed or a seed
                  axis, a lax.scan per chunk of epochs or a Python loop), place_seeds
    4. the log    Chunk, Log: the chunks between evaluations, the time budget, the progress
                  line, the finite check and the per-epoch metrics
    5. saving     save, load

Two execution models. A JAX env runs the epochs between two evaluations as one jitted
lax.scan of the learner's epoch (PureJaxRL's train ends the same way), vmapped at the top
when the keys carry a seed axis; Python runs only between chunks. A host env (Tag, numpy and
pymunk) runs the same epoch in a plain Python loop: its policy, its record and its update are
jitted by the learner, and only env.step runs on the host.
"""
from __future__ import annotations

import dataclasses
from functools import partial
import math
import string
import time
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from minicrl.envs import batched


# ---- 1. Settings both learners share, with the same defaults (icrl.Config and ppo.Config add theirs) ----
@dataclasses.dataclass(frozen=True)
class RunConfig:
    """What a run is, whichever learner runs it."""
    env: str = "grid:switches"      # environment name, see minicrl.make_env
    seed: int = 0
    num_envs: int = 64              # environments collecting in parallel
    unroll_length: int = 16         # env steps per environment per epoch
    num_epochs: int = 300           # one epoch = collect, then the learner's gradient steps
    hidden: tuple = (128, 128)      # MLP widths (the paper's code: 4 x 1024; ours fits a CPU)
    obs_columns: tuple | None = None  # the observation columns the networks see (None: all);
                                      # ICRL's m_g always reads the whole observation
    eval_envs: int = 64             # environments of one deterministic evaluation
    eval_every: int = 5             # epochs between evaluations, run as one compiled chunk
    max_seconds: float | None = None  # stop after this much wall time; checked between chunks,
                                      # so a run may overshoot by one chunk (eval_every epochs)
    verbose: bool = True            # print one line per evaluation

    def __post_init__(self):  # a list of widths is fine too; jit needs a hashable config
        object.__setattr__(self, "hidden", tuple(self.hidden))
        if self.obs_columns is not None:
            object.__setattr__(self, "obs_columns", tuple(int(c) for c in self.obs_columns))


RULES = {   # what a config's field may be, and how the error says it
    "count": (lambda v: int(v) >= 1, "a positive integer"),
    "> 0": (lambda v: v > 0, "positive"),
    ">= 0": (lambda v: v >= 0, ">= 0"),
    "(0, 1)": (lambda v: 0.0 < v < 1.0, "in (0, 1)"),
    "[0, 1]": (lambda v: 0.0 <= v <= 1.0, "in [0, 1]"),
}


def check_fields(config, rules):
    """A config's mistakes, one sentence each, before any JAX trace. rules: {field: a key of
    RULES, or a tuple of the allowed values}; the run's own counts are always checked."""
    run = {name: "count" for name in ("num_envs", "unroll_length", "num_epochs", "eval_envs", "eval_every")}
    for name, rule in {**run, **rules}.items():
        value = getattr(config, name)
        ok, wanted = (value in rule, f"one of {rule}") if isinstance(rule, tuple) else \
            (RULES[rule][0](value), RULES[rule][1])
        if not ok:
            raise ValueError(f"{name} must be {wanted}, got {value!r}")


def network_view(obs, columns):
    """The columns of an observation (..., obs_dim) that the networks see; None: all of them."""
    return obs if columns is None else obs[..., np.asarray(columns)]


def network_obs_dim(env, config: RunConfig):
    """The width of the observation the networks see (config.obs_columns, or all of env.obs_dim)."""
    columns = config.obs_columns
    if columns is None:
        return env.obs_dim
    if not columns or min(columns) < 0 or max(columns) >= env.obs_dim:
        raise ValueError(f"obs_columns must be a non-empty tuple of column indices in 0..{env.obs_dim - 1} "
                         f"(the observation's width is {env.obs_dim}), got {columns}")
    return len(columns)


def commanded_goal(env, g_star=None, m_g=None):
    """g* as a float vector (env.g_star unless given), checked against the goals' size: that of the goals
    m_g makes of a reset's observation, or env.goal_dim for a learner that reads no goal map (PPO)."""
    g_star = jnp.asarray(env.g_star if g_star is None else g_star, jnp.float32)
    if m_g is None:
        size = env.goal_dim
    else:
        size = jnp.shape(m_g(jnp.asarray(batched(env, 1).reset(jax.random.PRNGKey(0))[0][0])))[-1]
    if g_star.ndim != 1 or g_star.shape[0] != size:
        raise ValueError(f"g_star has shape {g_star.shape} but the goals have size {size}: the commanded "
                         f"goal must be a vector of the goal size")
    return g_star


# ---- 2. Acting: every agent of every env acts on g*, one env step at a time --------------
class EnvCarry(NamedTuple):
    """The environments between two steps."""
    env_state: Any
    obs: jax.Array         # (E, N, obs_dim)
    episode_id: jax.Array  # (E,) int32, episodes begun so far per environment


def reset(envs, key) -> EnvCarry:
    obs, env_state = envs.reset(key)
    return EnvCarry(env_state, jnp.asarray(obs), jnp.zeros(obs.shape[0], jnp.int32))


def step_envs(envs, policy, params, carry: EnvCarry, key):
    """Every agent acts (policy: (params, key, obs, mask) -> ActorOut), then one env step.
    -> (the envs after it, the policy's output, the action mask (E, N, n), done (E,), info)."""
    k_act, k_env = jax.random.split(key)
    mask = jnp.asarray(envs.action_mask(carry.env_state))
    out = policy(params, k_act, carry.obs, mask)
    obs, env_state, done, info = envs.step(k_env, carry.env_state, out.action)
    done = jnp.asarray(done)
    return EnvCarry(env_state, jnp.asarray(obs), carry.episode_id + done.astype(jnp.int32)), out, mask, done, info


def rollout(envs, step, carry, key, length):
    """`length` calls of step(carry, key) -> (carry, out), the outs stacked on a leading time
    axis: lax.scan for JAX envs, a Python loop for host envs, whose env.step cannot be traced."""
    keys = jax.random.split(key, length)
    if envs.is_jax:
        return jax.lax.scan(step, carry, keys)
    outs = []
    for k in keys:
        carry, out = step(carry, k)
        outs.append(out)
    return carry, jax.tree.map(lambda *xs: jnp.stack(xs), *outs)


def keep_step(envs, policy, params, keep, carry, key):
    after, out, mask, done, info = step_envs(envs, policy, params, carry, key)
    return after, keep(carry, out, mask, done, info)


def from_reset(envs, policy, params, key, length, keep):
    """Reset every env, then `length` steps of `policy`; keep(carry before, out, mask, done,
    info) says what each step returns, stacked on a leading time axis (L, E, ...)."""
    k_reset, k_run = jax.random.split(key)
    return rollout(envs, partial(keep_step, envs, policy, params, keep), reset(envs, k_reset), k_run, length)[1]


def episode_stats(done, success):
    """Episodes ended in a rollout, and the fraction of them that reached the goal (nan where none
    ended). done, success: (U, E) bool."""
    episodes = done.sum()
    return {"episodes": episodes, "train_success": (success & done).sum() / episodes}


def done_and_success(carry, out, mask, done, info):
    return done, jnp.asarray(info["success"])


def numpy_actions(policy, params, key, obs):
    """policy's actions as numpy, for a host env stepped from Python without action masks (Tag)."""
    obs = jnp.asarray(obs)
    return np.asarray(policy(params, key, obs, jnp.zeros((*obs.shape[:2], 0), bool)).action)


def success_rate(envs, policy, params, key, length):
    """The success rate of the first episode of each env, from reset: with a deterministic
    policy commanded g*, the evaluation of both learners."""
    done, success = from_reset(envs, policy, params, key, length, done_and_success)   # (L, E)
    first_episode = (jnp.cumsum(done, axis=0) - done) == 0          # up to the first done
    return jnp.mean(jnp.any(success & done & first_episode, axis=0))


def evaluate_on(env, num_envs, policy):
    """(params, key) -> success_rate of `policy` over `num_envs` copies of env, one episode each."""
    return partial(success_rate, batched(env, num_envs), policy, length=env.episode_limit)


_EVALUATIONS = {}  # compiled evaluations, keyed on data (each learner has its own Config class)


def evaluation(env, config: RunConfig, num_envs, policy):
    """evaluate_on, compiled once per (env, config, num_envs), so that evaluating in a notebook
    loop does not recompile. policy: the config's learner's deterministic policy."""
    cache_key = (env, config, num_envs)
    if cache_key not in _EVALUATIONS:
        run = evaluate_on(env, num_envs, policy)
        _EVALUATIONS[cache_key] = jax.jit(run) if env.is_jax else run
    return _EVALUATIONS[cache_key]


# ---- 3. Compiling a learner: one seed or a seed axis; a scan per chunk, or a Python loop ----
class Learner(NamedTuple):
    """One seed's pure functions. A carry is a NamedTuple with `state` (its .params are what
    train returns) and `eval_key` (the key of the latest epoch's evaluation)."""
    init: Callable          # key -> carry
    warm_up: Callable       # carry -> (carry, row): an epoch that only collects
    epoch: Callable         # carry -> (carry, row): an epoch of the algorithm
    evaluate: Callable      # params, key -> deterministic success rate
    warm_up_epochs: int     # epochs before the first update (ICRL: until the buffer holds min_replay)
    progress: str           # the progress line's tail, a format string over row names
    is_jax: bool            # the env's flag: compile, or loop in Python


def scan_epochs(epoch, slots, carry, length):
    """`length` epochs in one lax.scan of `slots` steps, the ones past `length` skipped, so that
    chunks of every length up to `slots` share one compiled program. rows {name: (slots,)}: the
    skipped epochs' rows are zeros."""
    zeros = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), jax.eval_shape(epoch, carry)[1])
    skip = lambda c: (c, zeros)
    return jax.lax.scan(lambda c, i: jax.lax.cond(i < length, epoch, skip, c), carry, jnp.arange(slots))


def loop_epochs(epoch, slots, carry, length):
    """The same `length` epochs in a Python loop (host envs); `slots` unused."""
    rows = []
    for _ in range(length):
        carry, row = epoch(carry)
        rows.append(row)
    return carry, jax.tree.map(lambda *xs: jnp.stack(xs), *rows)


class Run:
    """A learner, compiled on first use. A key (2,) trains one seed; keys (S, 2) train S seeds
    vmapped at the top (JAX envs), where seed k computes what key k alone computes."""

    def __init__(self, learner: Learner):
        self.learner, self.compiled = learner, {}

    def compile(self, name, fn, over_seeds, donate=False):
        """fn(x, n), compiled once per name (n is traced, so any n shares the program), vmapped
        over x's leading seed axis if over_seeds; host envs run fn as it is."""
        if (name, over_seeds) not in self.compiled:
            if over_seeds and not self.learner.is_jax:
                raise ValueError("train_seeds vmaps over seeds and needs a JAX env; train a host env "
                                 "seed by seed with make_train")
            fn = jax.vmap(fn, in_axes=(0, None)) if over_seeds else fn
            # donated, the carry (GBs of replay at the paper's scale: benchmarks/paper_preset.py) updates in place
            self.compiled[name, over_seeds] = jax.jit(fn, donate_argnums=0 if donate else ()) \
                if self.learner.is_jax else fn
        return self.compiled[name, over_seeds]

    def init(self, key):
        init = lambda key, _: self.learner.init(key)
        return self.compile("init", init, jnp.ndim(key) == 2)(key, 0)

    def epochs(self, carry, chunk: Chunk):
        """chunk.length epochs (warm-up epochs if chunk.warm_up) -> (carry, rows {name: (L,) or (S, L)})."""
        epoch = self.learner.warm_up if chunk.warm_up else self.learner.epoch
        run = partial(scan_epochs if self.learner.is_jax else loop_epochs, epoch, chunk.slots)
        name = ("warm_up" if chunk.warm_up else "epochs", chunk.slots)
        carry, rows = self.compile(name, run, jnp.ndim(carry.eval_key) == 2, donate=True)(carry, chunk.length)
        return carry, {k: v[..., :chunk.length] for k, v in rows.items()}

    def evaluate(self, carry):
        evaluate = lambda c, _: self.learner.evaluate(c.state.params, c.eval_key)
        return self.compile("evaluate", evaluate, jnp.ndim(carry.eval_key) == 2)(carry, 0)


def place_seeds(keys):
    """Check keys (S, 2) and spread their seed axis over the local devices: a one-axis mesh
    ("seed") with the keys sharded along it. jit follows the keys, so every seed's parameters,
    buffer and envs live on its device; the constants are replicated. With one device the keys
    stay as they are; a seed count the devices do not divide falls back to one device, and says so."""
    keys = jnp.asarray(keys)
    if keys.ndim != 2:
        raise ValueError(f"keys must be (S, 2), one PRNG key per seed, got shape {keys.shape}")
    devices = jax.local_devices()
    if len(devices) > 1 and len(keys) % len(devices):
        print(f"{len(keys)} seeds do not divide evenly over {len(devices)} devices: training on one device")
    elif len(devices) > 1:
        mesh = jax.sharding.Mesh(np.array(devices), ("seed",))
        keys = jax.device_put(keys, jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("seed")))
    return keys


# ---- 4. The log: chunks of epochs, the budget, the progress line, the finite check, the metrics ----
class Chunk(NamedTuple):
    first: int       # its first epoch, counted from 1
    length: int      # epochs in it
    warm_up: bool    # its epochs only collect
    evaluate: bool   # its last epoch is evaluated (every eval_every epochs, and the last)
    slots: int       # the most epochs a chunk holds (eval_every): the compiled scan's length


COLLECTED = ("episodes", "train_success")   # counts, not losses: no episode ended makes a nan


class Log:
    """One train() call's clock and metrics. Rows hold () or (S,) arrays per epoch; a chunk's
    epochs share its end time as wall_time."""

    def __init__(self, config: RunConfig, learner: Learner):
        self.config, self.learner = config, learner
        self.rows, self.start, self.out_of_time = [], time.perf_counter(), False

    def chunks(self):
        """The chunks of the run: they end at every evaluation and at the warm-up's end; none
        starts once the time budget is spent."""
        c, w = self.config, self.learner.warm_up_epochs
        ends = sorted({*range(c.eval_every, c.num_epochs + 1, c.eval_every), c.num_epochs,
                       *([w] if 0 < w < c.num_epochs else [])})
        for first, end in zip([1, *(e + 1 for e in ends)], ends):
            if self.out_of_time:
                return
            yield Chunk(first, end - first + 1, end <= w, end % c.eval_every == 0 or end == c.num_epochs, c.eval_every)

    def evaluation_due(self, chunk: Chunk):
        """After a chunk: evaluate at its scheduled end, or because the budget is spent and it ends the run."""
        budget = self.config.max_seconds
        self.out_of_time = budget is not None and time.perf_counter() - self.start >= budget
        return chunk.evaluate or self.out_of_time

    def add(self, chunk: Chunk, rows, eval_success=None):
        """Record a chunk's rows {name: (..., L)} and its evaluation; stop at a non-finite loss."""
        wall_time = time.perf_counter() - self.start
        rows = {k: np.asarray(v) for k, v in rows.items()}
        for i in range(chunk.length):
            epoch = chunk.first + i
            row = {k: v[..., i] for k, v in rows.items()}
            check_finite({k: v for k, v in row.items() if k not in COLLECTED}, epoch)
            if eval_success is not None and i == chunk.length - 1:
                row["eval_success"] = np.asarray(eval_success)
            steps = epoch * self.config.num_envs * self.config.unroll_length
            self.rows.append({"epoch": np.asarray(epoch), "env_steps": np.asarray(steps), **row,
                              "wall_time": np.asarray(wall_time)})
        if self.config.verbose and eval_success is not None:
            print(progress_line({k: np.mean(v) for k, v in self.rows[-1].items()}, self.learner.progress), flush=True)

    def metrics(self):
        """{name: per-epoch list} for one seed, {name: (S, epochs) array} for a seed axis; a
        metric an epoch did not measure is nan there."""
        names = list(dict.fromkeys(k for row in self.rows for k in row))
        shape = np.broadcast_shapes(*(np.shape(v) for row in self.rows for v in row.values()))
        metrics = {k: np.stack([np.broadcast_to(row.get(k, math.nan), shape) for row in self.rows], axis=-1)
                   for k in names}
        return metrics if shape else {k: v.tolist() for k, v in metrics.items()}


def check_finite(info, epoch):
    """Stop at the first non-finite loss with a sentence, not a wall of nan metrics."""
    bad = [f"{name} = {np.asarray(v)}" for name, v in info.items() if not np.isfinite(np.asarray(v)).all()]
    if bad:
        raise FloatingPointError(
            f"{', '.join(bad)} at epoch {epoch}: lower the learning rate (lr), check "
            f"observations and goals for nan, or raise logsumexp_penalty")


def progress_line(row, tail):
    """One line per evaluation, short enough for a notebook's output area (~100 columns):
    epoch, env steps and steps per second, the success rate of the deterministic evaluation
    (eval) and of the training episodes (train), then the learner's own `tail` (a format
    string over the row's metrics; a metric not measured yet shows nan)."""
    get = lambda k: row.get(k, math.nan)
    names = [name for _, name, _, _ in string.Formatter().parse(tail) if name]
    return (f"epoch {int(row['epoch']):4d} | {int(row['env_steps']):7d} steps "
            f"{row['env_steps'] / row['wall_time']:5.0f}/s | eval {get('eval_success'):.2f} "
            f"train {get('train_success'):.2f} | " + tail.format(**{n: get(n) for n in names}))


# ---- 5. Saving and loading parameters (.npz, one array per leaf, named by its path) ------
def save(path, params):
    """Write a parameter pytree (dicts, lists, arrays) to `path` as .npz."""
    leaves = jax.tree_util.tree_flatten_with_path(params)[0]
    name = lambda p: "/".join(str(getattr(k, "key", getattr(k, "idx", k))) for k in p)
    with open(path, "wb") as f:  # a file object, so np.savez keeps the name as given
        np.savez(f, **{name(p): np.asarray(x) for p, x in leaves})


def load(path):
    """Read what `save` wrote: the same nested dicts and lists of jnp arrays."""
    tree = {}
    with np.load(path) as f:
        for name in f.files:
            *parents, leaf = name.split("/")
            node = tree
            for part in parents:
                node = node.setdefault(part, {})
            node[leaf] = jnp.asarray(f[name])

    def rebuild(node):  # dicts whose keys are 0, 1, ... were lists
        if not isinstance(node, dict):
            return node
        if node and all(k.isdigit() for k in node):
            return [rebuild(node[str(i)]) for i in range(len(node))]
        return {k: rebuild(v) for k, v in node.items()}

    return rebuild(tree)
