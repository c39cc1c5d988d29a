"""IPPO and MAPPO, the paper's baselines, trained on the sparse goal reward only.

Section 5 of the paper compares ICRL with IPPO (de Witt et al. 2020) and MAPPO (Yu et al.
2022, "The surprising effectiveness of PPO"), both given +1 at each step in the goal state
and 0 otherwise. Both are PPO (Schulman et al. 2017) with parameter sharing: one actor
pi(a | o_i, g*) for every agent, shaped as ICRL's, and one critic, which sees

    IPPO   V(o_i, g*)   the agent's own observation
    MAPPO  V(s_i, g*)   the env's world state: global features and the agent's one-hot

The reward is info["goal_reached"] as a float, shared by an env's agents; `reward_fn`
replaces it. The file follows PureJaxRL's ppo.py (make_train(config) -> train(key), loops as
lax.scan) and reuses icrl.py's networks, masks, batched envs, acting and evaluation, so that
the two algorithms compare like for like. In order:

    1. networks  init_params, with_goal, value
    2. heads     categorical_head, gaussian_head, log_prob_entropy
    3. returns   compute_gae
    4. the loss  clipped_surrogate, ppo_loss, update_epoch
    5. the loop  rollout, collect, evaluate, make_train -> train(key), train_seeds(keys)

Shapes: T = time, E = environments, N = agents, B = rows (T x E x N agent-steps).
"""
from __future__ import annotations

import dataclasses
from functools import partial
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from minicrl import gaussian, icrl, runner
from minicrl.envs import BatchedEnv, batched, make_env

ALGOS = ("ippo", "mappo")


@dataclasses.dataclass(frozen=True)
class Config(runner.RunConfig):
    """PPO's settings, with PureJaxRL's names, after the run's (runner.RunConfig, ICRL's too:
    64 envs x 16 steps = 1,024 env steps per epoch, (128, 128) MLPs). Per-env settings:
    minicrl.presets (the sweep's ent_coef and lr)."""
    update_epochs: int = 4          # passes over each rollout
    num_minibatches: int = 4        # 4 x 4 = 16 gradient steps per epoch, as ICRL's 16 updates
    gamma: float = 0.99             # discount of the sparse return
    gae_lambda: float = 0.95        # GAE's bias-variance trade-off
    clip_eps: float = 0.2           # PPO's ratio clip, also used for the value clip
    ent_coef: float = 0.01          # entropy bonus
    vf_coef: float = 0.5            # weight of the value loss
    max_grad_norm: float = 0.5      # global gradient norm clip
    lr: float = 3e-4                # Adam learning rate


def check_config(config: Config) -> None:
    """Turn the usual mistakes into one sentence each, before any JAX trace."""
    runner.check_fields(config, {"update_epochs": "count", "num_minibatches": "count", "gamma": "[0, 1]",
                                 "gae_lambda": "[0, 1]", "lr": "> 0", "clip_eps": "> 0", "max_grad_norm": "> 0",
                                 "ent_coef": ">= 0", "vf_coef": ">= 0"})
    if (config.num_envs * config.unroll_length) % config.num_minibatches:
        raise ValueError(f"num_minibatches ({config.num_minibatches}) must divide num_envs x "
                         f"unroll_length ({config.num_envs * config.unroll_length})")


# ---- 1. Networks: icrl's MLPs; the actor sees (o_i, g*) as ICRL's, the critic (x_i, g*) ----
def init_params(key, obs_dim, action_spec, goal_dim, critic_dim, config: Config):
    """The shared actor and critic. critic_dim: obs_dim (IPPO) or the world state's size (MAPPO)."""
    k_actor, k_critic = jax.random.split(key)
    hidden, n = tuple(config.hidden), action_spec.size
    actor = icrl.init_mlp(k_actor, (obs_dim + goal_dim, *hidden, n if action_spec.kind == "discrete" else 2 * n))
    # A small last layer makes the first policy near uniform (PureJaxRL: orthogonal(0.01)):
    # with a sparse reward, exploration is all PPO has until the first success.
    actor[-1] = {**actor[-1], "w": 0.01 * actor[-1]["w"]}
    return {"actor": actor, "critic": icrl.init_mlp(k_critic, (critic_dim + goal_dim, *hidden, 1))}


def with_goal(x, g_star):
    """Append the commanded goal to every row: x (..., k) -> (..., k + goal_dim)."""
    return jnp.concatenate([x, jnp.broadcast_to(g_star, (*x.shape[:-1], g_star.shape[-1]))], axis=-1)


def value(params, critic_obs, g_star):
    """V(x, g*) for critic inputs x (..., critic_dim) -> (...)."""
    return icrl.mlp(params["critic"], with_goal(critic_obs, g_star))[..., 0]


# ---- 2. Action heads, called as icrl's heads are --------------------------------------
# (key, actor output, mask, config, deterministic) -> icrl.ActorOut(executed action, stored
# action, log pi(stored action))
def categorical_head(key, out, mask, config: Config, deterministic=False):
    """Logits (B, n) -> a ~ Categorical (argmax if deterministic); masked actions have probability 0."""
    logits = icrl.mask_logits(out, mask)
    action = jnp.argmax(logits, axis=-1) if deterministic else jax.random.categorical(key, logits)
    return icrl.ActorOut(action, action, log_prob_entropy(out, action, mask, "discrete")[0])


def gaussian_head(key, out, mask, config: Config, deterministic=False):
    """Mean and log std (B, 2 dim) -> u ~ N(mean, std); the env executes clip(u, -1, 1).

    The buffer keeps u: its Gaussian log-prob is exact, where tanh would need atanh of
    actions at the bounds (the clip is outside the policy, as in PureJaxRL and CleanRL).
    """
    mean, log_std = gaussian.gaussian_params(out)
    u = mean if deterministic else mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
    return icrl.ActorOut(jnp.clip(u, -1.0, 1.0), u, log_prob_entropy(out, u, mask, "continuous")[0])


def log_prob_entropy(out, action, mask, kind):
    """log pi(a | o, g) of stored actions and the policy's entropy, both (B,).

    out: actor output (B, n) or (B, 2 dim); action: (B,) ints or (B, dim) pre-clip samples.
    """
    if kind == "discrete":
        log_p = jax.nn.log_softmax(icrl.mask_logits(out, mask), axis=-1)        # (B, n)
        taken = jnp.take_along_axis(log_p, action[:, None].astype(jnp.int32), axis=-1)[:, 0]
        return taken, -(jnp.exp(log_p) * log_p).sum(-1)      # masked: 0 * -1e9 = 0, no nan
    mean, log_std = gaussian.gaussian_params(out)
    return gaussian.gaussian_log_density(action, mean, log_std).sum(-1), gaussian.gaussian_entropy(log_std)


# ---- 3. Returns: generalised advantage estimation ----------------------------------------
def compute_gae(rewards, values, dones, last_value, gamma, gae_lambda):
    """Advantages and returns of a rollout, both (T, B); returns = advantages + values.

    rewards, values: (T, B) time-major; dones: (T, B) bool or float, dones[t] = the episode
    ended at step t; last_value: (B,) = V(s_T). With V_T = last_value,
        delta_t = r_t + gamma (1 - d_t) V_{t+1} - V_t,   A_t = delta_t + gamma lambda (1 - d_t) A_{t+1}.
    A time-limit end is treated as terminal too: the next value belongs to another episode.
    """
    T, B = jnp.shape(rewards)[0], jnp.shape(last_value)[0]
    for name, x in (("rewards", rewards), ("values", values), ("dones", dones)):
        if jnp.shape(x) != (T, B):
            raise ValueError(f"compute_gae: {name} must have shape (T, B) = {(T, B)} like rewards and "
                             f"last_value (B,), got {jnp.shape(x)}")
    not_done = 1.0 - jnp.asarray(dones, jnp.float32)
    next_values = jnp.concatenate([values[1:], last_value[None]], axis=0)   # V_{t+1}
    deltas = rewards + gamma * not_done * next_values - values

    def back(advantage_next, xs):                                           # walk backwards in time
        delta, live = xs
        advantage = delta + gamma * gae_lambda * live * advantage_next
        return advantage, advantage

    _, advantages = jax.lax.scan(back, jnp.zeros_like(last_value, jnp.float32), (deltas, not_done), reverse=True)
    return advantages, advantages + values


# ---- 4. The clipped objective and one epoch of minibatch updates -------------------------
class Transition(NamedTuple):
    obs: jax.Array         # (..., obs_dim) o_t of one agent
    critic_obs: jax.Array  # (..., critic_dim) what V sees: o_t (IPPO) or the world state (MAPPO)
    mask: jax.Array        # (..., n) valid actions at o_t, (..., 0) without a mask
    action: jax.Array      # (...,) int or (..., dim) the stored action (continuous: before clipping)
    log_prob: jax.Array    # (...,) log pi_old(a_t | o_t, g*), at collection
    value: jax.Array       # (...,) V_old(x_t), at collection
    reward: jax.Array      # (...,) r_t, shared by an env's agents
    done: jax.Array        # (...,) bool, the episode ended at step t


def clipped_surrogate(log_prob, old_log_prob, advantages, clip_eps):
    """PPO's clipped objective as a loss: -mean(min(r A, clip(r, 1 - eps, 1 + eps) A)).

    r = pi / pi_old. The min takes the clipped term where the ratio has moved past the clip
    in A's favour (r > 1 + eps with A > 0, r < 1 - eps with A < 0); that term is constant in
    the parameters, so those rows pull no further: the policy stays near pi_old.
    All inputs (B,).
    """
    ratio = jnp.exp(log_prob - old_log_prob)
    clipped = jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps)
    return -jnp.mean(jnp.minimum(ratio * advantages, clipped * advantages))


def ppo_loss(params, batch: Transition, advantages, targets, g_star, config: Config, kind):
    """Clipped surrogate + vf_coef x clipped value loss - ent_coef x entropy, over (B,) rows."""
    out = icrl.mlp(params["actor"], with_goal(batch.obs, g_star))
    log_prob, entropy = log_prob_entropy(out, batch.action, batch.mask, kind)
    policy_loss = clipped_surrogate(log_prob, batch.log_prob, advantages, config.clip_eps)
    # The value is clipped around its old estimate, as in PureJaxRL and the MAPPO paper.
    v = value(params, batch.critic_obs, g_star)
    v_clipped = batch.value + jnp.clip(v - batch.value, -config.clip_eps, config.clip_eps)
    value_loss = 0.5 * jnp.mean(jnp.maximum((v - targets) ** 2, (v_clipped - targets) ** 2))
    entropy = entropy.mean()
    log_ratio = log_prob - batch.log_prob
    info = {"policy_loss": policy_loss, "value_loss": value_loss, "entropy": entropy,
            "approx_kl": jnp.mean(jnp.exp(log_ratio) - 1.0 - log_ratio),     # >= 0 (Schulman's k3)
            "clip_fraction": jnp.mean(jnp.abs(jnp.exp(log_ratio) - 1.0) > config.clip_eps)}
    return policy_loss + config.vf_coef * value_loss - config.ent_coef * entropy, info


def optimizer(config: Config):
    return optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optax.adam(config.lr, eps=1e-5))


def update_epoch(state: icrl.TrainState, traj: Transition, last_value, key, config: Config, g_star, kind):
    """GAE over the rollout (leaves (T, E, N, ...)), then update_epochs shuffled passes of
    num_minibatches gradient steps. Returns the new state and the losses' means."""
    T, E, N = traj.done.shape
    columns = lambda x: x.reshape(T, E * N)                          # each (env, agent) a column
    advantages, targets = compute_gae(columns(traj.reward), columns(traj.value), columns(traj.done),
                                      last_value.reshape(E * N), config.gamma, config.gae_lambda)
    rows = jax.tree.map(lambda x: x.reshape(T * E * N, *x.shape[3:]), traj)
    data = (rows, advantages.reshape(-1), targets.reshape(-1))

    def one_step(state, minibatch):
        batch, adv, target = minibatch
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)   # per-minibatch normalisation (PureJaxRL)
        (_, info), grads = jax.value_and_grad(ppo_loss, has_aux=True)(
            state.params, batch, adv, target, g_star, config, kind)
        updates, opt_state = optimizer(config).update(grads, state.opt_state, state.params)
        return icrl.TrainState(optax.apply_updates(state.params, updates), opt_state), info

    def one_pass(state, k):
        order = jax.random.permutation(k, T * E * N)
        size = T * E * N // config.num_minibatches
        shuffled = jax.tree.map(lambda x: x[order].reshape(config.num_minibatches, size, *x.shape[1:]), data)
        return jax.lax.scan(one_step, state, shuffled)

    state, info = jax.lax.scan(one_pass, state, jax.random.split(key, config.update_epochs))
    return state, jax.tree.map(jnp.mean, info)


# ---- 5. The loop: icrl.train's, with PPO's epoch (collect on g*, GAE, clipped updates) ----
def goal_reward(obs, next_obs, done, info):
    """The paper's sparse reward: 1.0 at each step in the goal state, else 0. -> (E,)."""
    if "goal_reached" not in info:
        raise ValueError("this environment reports no info['goal_reached'] (the sparse goal reward); "
                         "add it to its step(), or pass reward_fn")
    return jnp.asarray(info["goal_reached"], jnp.float32)


def head(env):
    """PPO's action head for the env's actions."""
    return categorical_head if env.action_spec.kind == "discrete" else gaussian_head


class Setup(NamedTuple):
    """What one run wires together, built once (make_setup)."""
    algo: str              # "ippo" or "mappo": what the critic sees
    config: Config
    env: Any
    envs: BatchedEnv       # config.num_envs copies of env, batched
    reward_fn: Callable    # (obs, next_obs, done, info) -> (E,); next_obs at a done step is a reset's
    g_star: jax.Array      # (goal_dim,) the commanded goal
    policy: Callable       # (params, key, obs, mask) -> ActorOut: the stochastic actor on g*
    critic_dim: int        # the critic's input: obs_dim (IPPO) or the world state's size (MAPPO)
    update: Callable       # update_epoch, with the config bound: (state, trajectory, last_value, key)


def make_setup(config: Config, env=None, algo="ippo", reward_fn=None) -> Setup:
    """Check the inputs, make the env (make_env(config.env) unless given), compile acting and updating once."""
    check_config(config)
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    env = make_env(config.env) if env is None else env
    envs = batched(env, config.num_envs)
    if algo == "mappo" and envs.world_state is None:
        raise ValueError("algo='mappo' needs the env's world state for its centralised critic, and this "
                         "environment has no world_state(state) (host envs: BatchedEnv.world_state)")
    obs_dim, probe = runner.network_obs_dim(env, config), batched(env, 1)
    critic_dim = obs_dim if algo == "ippo" else np.shape(probe.world_state(probe.reset(jax.random.PRNGKey(0))[1]))[-1]
    g_star = runner.commanded_goal(env)
    update = jax.jit(partial(update_epoch, config=config, g_star=g_star, kind=env.action_spec.kind))
    return Setup(algo, config, env, envs, reward_fn or goal_reward, g_star,
                 icrl.make_policy(g_star, config, head(env)), critic_dim, update)


def critic_input(setup: Setup, carry: runner.EnvCarry):
    """What the critic sees now, (E, N, critic_dim): the observations' columns or the world state."""
    if setup.algo == "ippo":
        return runner.network_view(carry.obs, setup.config.obs_columns)
    return jnp.asarray(setup.envs.world_state(carry.env_state))


@jax.jit
def record(obs, x, v, mask, out, reward, done):
    """This step's Transition, leaves (E, N, ...), with V(x) = v; the env's reward and done go
    to all its agents."""
    E, N = obs.shape[:2]
    if reward.shape != (E,):
        raise ValueError(f"reward_fn must return one reward per environment, shape {(E,)}, got {reward.shape}")
    per_agent = lambda v: jnp.broadcast_to(v[:, None], (E, N))
    return Transition(obs, x, mask, out.critic_action, out.log_prob, v,
                      per_agent(reward.astype(jnp.float32)), per_agent(done))


def env_step(setup: Setup, params, carry: runner.EnvCarry, key):
    """Every agent of every env acts on g*; one env step, its sparse reward and its rows."""
    x = critic_input(setup, carry)
    after, out, mask, done, info = runner.step_envs(setup.envs, setup.policy, params, carry, key)
    reward = jnp.asarray(setup.reward_fn(carry.obs, after.obs, done, info))
    obs = runner.network_view(carry.obs, setup.config.obs_columns)      # the actor's and the buffer's
    rows = record(obs, x, value(params, x, setup.g_star), mask, out, reward, done)
    return after, (rows, done, jnp.asarray(info["success"]))


def collect(setup: Setup, params, envs: runner.EnvCarry, key):
    """One epoch of data: (envs, trajectory (T, E, N, ...), V(x_T) (E, N), runner.episode_stats)."""
    step = partial(env_step, setup, params)
    envs, (traj, done, success) = runner.rollout(setup.envs, step, envs, key, setup.config.unroll_length)
    last_value = value(params, critic_input(setup, envs), setup.g_star)
    return envs, traj, last_value, runner.episode_stats(done, success)


class Carry(NamedTuple):
    """What one seed carries from epoch to epoch."""
    state: icrl.TrainState
    envs: runner.EnvCarry
    key: jax.Array        # the run's key: epoch e draws its keys from fold_in(key, e)
    epoch: jax.Array      # epochs done
    eval_key: jax.Array   # the evaluation key of the latest epoch


def init_run(setup: Setup, key):
    """Fresh parameters, optimiser state and environments for one seed."""
    k_init, k_reset = jax.random.split(key)
    envs = runner.reset(setup.envs, k_reset)
    obs_dim = runner.network_obs_dim(setup.env, setup.config)
    params = init_params(k_init, obs_dim, setup.env.action_spec, setup.g_star.shape[0], setup.critic_dim,
                         setup.config)
    state = icrl.TrainState(params, optimizer(setup.config).init(params))
    return Carry(state, envs, key, jnp.zeros((), jnp.int32), key)


def epoch(setup: Setup, carry: Carry):
    """One epoch of PPO: collect on g*, then GAE and update_epochs passes of minibatch steps.
    Its keys come from the run's key and the epoch's number, so that a seed draws the same
    numbers alone or vmapped beside others."""
    n = carry.epoch + 1
    k_collect, k_update, k_eval = jax.random.split(jax.random.fold_in(carry.key, n), 3)
    envs, traj, last_value, row = collect(setup, carry.state.params, carry.envs, k_collect)
    state, info = setup.update(carry.state, traj, last_value, k_update)
    return Carry(state, envs, carry.key, n, k_eval), {**row, **info}


PROGRESS = "value loss {value_loss:.4f} | entropy {entropy:.2f} | kl {approx_kl:.4f}"  # progress_line's tail


def make_train(config: Config, env=None, algo="ippo", reward_fn=None):
    """Wire an environment into train(key) -> (params, metrics), metrics a dict of per-epoch
    lists named as ICRL's (epoch, env_steps, wall_time, eval_success, train_success, ...).

    env defaults to make_env(config.env); algo is "ippo" or "mappo"; reward_fn(obs, next_obs,
    done, info) -> (E,) replaces the sparse goal reward (obs (E, N, obs_dim)). The loop is
    icrl.train's."""
    return partial(icrl.train, make_run(config, env, algo, reward_fn), config)


def make_run(config: Config, env=None, algo="ippo", reward_fn=None) -> runner.Run:
    """PPO's per-seed functions for the runner, which compiles them on first use."""
    setup = make_setup(config, env, algo, reward_fn)
    greedy = icrl.make_policy(setup.g_star, config, head(setup.env), deterministic=True)
    learner = runner.Learner(init=partial(init_run, setup), warm_up=None, epoch=partial(epoch, setup),
                             evaluate=runner.evaluate_on(setup.env, config.eval_envs, greedy),
                             warm_up_epochs=0, progress=PROGRESS, is_jax=setup.env.is_jax)
    return runner.Run(learner)


def train_seeds(config: Config, keys, env=None, algo="ippo", reward_fn=None):
    """Train one seed per key at once, the loop's pieces vmapped over a seed axis (JAX envs).

    keys: (S, 2). Seed k computes what make_train(...)(keys[k]) computes; a time budget
    (max_seconds) is shared by all seeds. Several local devices share the seeds out
    (runner.place_seeds). Returns params with a leading seed axis and metrics {name: (S, epochs)
    array}, as icrl.train_seeds.
    """
    return make_train(config, env, algo, reward_fn)(runner.place_seeds(keys))


def evaluate(params, env, key, config: Config = Config(), num_envs=None):
    """Deterministic success rate on g*, first episode of each env (runner.success_rate)."""
    greedy = icrl.make_policy(env.g_star, config, head(env), deterministic=True)
    return float(runner.evaluation(env, config, num_envs or config.eval_envs, greedy)(params, key))
