"""Independent Contrastive RL (ICRL), in one file you can read top to bottom.

The method is Section 4 and Algorithm 1 of "Self-Supervised Goal-Reaching Results in Multi-Agent
Cooperation and Exploration"; hyperparameters are its Appendix B, discrete actions its Appendix C.
No reward is used anywhere. The pieces, in the order of the algorithm box:

    1. networks    init_mlp, mlp                LayerNorm + swish MLPs as plain functions
    2. critic      phi, psi, energy, critic_f    f(o, a, g) = -||phi(o, a) - psi(g)||_2
    3. InfoNCE     infonce_loss                 symmetric InfoNCE + logsumexp penalty
    4. relabeling  sample_future_indices        future goals Delta ~ Geom(1 - gamma) ahead
    5. actor       gumbel_softmax, discrete_head, tanh_gaussian_head, act, make_policy
    6. losses      critic_loss, actor_loss, alpha_loss, update_step (Pieces: what to swap)
    7. buffer      init_buffer, add_to_buffer, sample_batch
    8. the loop    record, collect, update_epoch, epoch, make_train -> train(key), train_seeds

The machinery around the loop (seeds, host envs, the budget, the progress line, metrics, saving) is
runner.py; each env's settings are presets.py. Shapes: B = batch, d = representation size, T = time,
C = columns (env x agent), E = envs, N = agents per env.
"""
from __future__ import annotations

import dataclasses
from functools import partial
import math
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax

from minicrl import runner
from minicrl.gaussian import gaussian_params, tanh_gaussian_log_prob
from minicrl.envs import BatchedEnv, batched, make_env  # noqa: F401  the env contract, re-exported
from minicrl.runner import load, save  # noqa: F401  re-exported: icrl.save(path, params)


@dataclasses.dataclass(frozen=True)
class Config(runner.RunConfig):
    """ICRL's settings, after the run's (runner.RunConfig). The defaults learn a grid task."""
    updates_per_epoch: int = 16     # gradient steps per epoch, after each collection
    batch_size: int = 256           # positive pairs per InfoNCE batch (the paper: 256)
    gamma: float = 0.9              # discount of the occupancy the critic learns (paper: 0.99)
    repr_dim: int = 64              # size d of phi and psi (paper: 64)
    lr: float = 1e-3                # actor, critic and alpha learning rate (paper: 3e-4)
    loss_kind: str = "symmetric"    # "symmetric" (paper), "forward" (paper's code), "backward"
    logsumexp_penalty: float = 0.1  # coefficient c of the logsumexp penalty (see infonce_loss)
    min_replay: int = 32            # rollout steps per column in the buffer before training
    max_replay: int = 512           # rollout steps per column kept, first in first out
    target_entropy: float | None = None  # None: 0.5 ln|A| (discrete), -0.5 dim (continuous)
    critic_action: str = "relaxed"  # what the critic sees: "relaxed", "softmax" or "onehot"
    tau: float = 1.0                # Gumbel-softmax temperature
    sample_rows: str = "all"        # "choice": only rows whose agent had > 1 valid action (SMAX)


def check_config(config: Config) -> None:
    """Turn the usual mistakes into one sentence each, before any JAX trace."""
    counts = dict.fromkeys(("updates_per_epoch", "batch_size", "min_replay", "max_replay", "repr_dim"), "count")
    runner.check_fields(config, {**counts, "lr": "> 0", "tau": "> 0", "gamma": "(0, 1)", "loss_kind": LOSS_KINDS,
                                 "sample_rows": tuple(SAMPLERS), "critic_action": CRITIC_ACTIONS})
    for name in ("unroll_length", "min_replay"):
        if getattr(config, name) > config.max_replay:
            raise ValueError(f"{name} ({getattr(config, name)}) exceeds max_replay ({config.max_replay})")


# ---- 1. Networks: an MLP is a list of layer dicts, and `mlp` applies it. -----------------
def init_mlp(key, sizes):
    """Parameters of an MLP with layer sizes (in, h1, ..., out); hidden layers get LayerNorm."""
    layers = []
    for i, k in enumerate(jax.random.split(key, len(sizes) - 1)):
        n_in, n_out = sizes[i], sizes[i + 1]
        layer = {"w": jax.random.normal(k, (n_in, n_out)) / math.sqrt(n_in), "b": jnp.zeros(n_out)}
        if i < len(sizes) - 2:
            layer.update(scale=jnp.ones(n_out), shift=jnp.zeros(n_out))
        layers.append(layer)
    return layers


def mlp(layers, x):
    """Dense -> LayerNorm -> swish for each hidden layer, then a linear output. x: (..., in)."""
    if x.shape[-1] != layers[0]["w"].shape[0]:
        raise ValueError(f"this network takes inputs of {layers[0]['w'].shape[0]} features, got shape "
                         f"{x.shape}: do the observation, action and goal sizes match the parameters?")
    for layer in layers[:-1]:
        x = x @ layer["w"] + layer["b"]
        mean, var = x.mean(-1, keepdims=True), x.var(-1, keepdims=True)
        x = (x - mean) * jax.lax.rsqrt(var + 1e-6) * layer["scale"] + layer["shift"]
        x = jax.nn.swish(x)
    return x @ layers[-1]["w"] + layers[-1]["b"]


def init_params(key, obs_dim, action_spec, goal_dim, config: Config):
    """phi(o, a), psi(g), the actor pi(. | o, g) and log alpha; all agents share them. A "discrete"
    action_spec: `size` logits, the critic sees a soft action of `size` entries; "continuous": a mean
    and a log std of `size` dimensions."""
    k_phi, k_psi, k_actor = jax.random.split(key, 3)
    hidden, action_dim = tuple(config.hidden), action_spec.size
    actor_out = action_dim if action_spec.kind == "discrete" else 2 * action_dim
    return {
        "phi": init_mlp(k_phi, (obs_dim + action_dim, *hidden, config.repr_dim)),
        "psi": init_mlp(k_psi, (goal_dim, *hidden, config.repr_dim)),
        "actor": init_mlp(k_actor, (obs_dim + goal_dim, *hidden, actor_out)),
        "log_alpha": jnp.zeros(()),  # alpha = 1 at the start, as in the paper's code
    }


# ---- 2. The critic: f(o, a, g) = -||phi(o, a) - psi(g)||_2 -------------------------------
def phi(params, obs, action):
    """State-action representation. obs: (B, obs_dim), action: (B, action_dim) -> (B, d)."""
    return mlp(params["phi"], jnp.concatenate([obs, action], axis=-1))


def psi(params, goal):
    """Goal representation. goal: (B, goal_dim) -> (B, d)."""
    return mlp(params["psi"], goal)


def energy(phi, psi):
    """All pairs F[i, j] = -||phi_i - psi_j||_2 of the representations phi: (B, d), psi: (K, d) -> (B, K).

    The squared distance is |a|^2 + |b|^2 - 2 a.b (one matmul, no (B, K, d) tensor); the epsilon
    keeps sqrt differentiable where a distance is exactly zero."""
    if phi.ndim != 2 or psi.ndim != 2 or phi.shape[1] != psi.shape[1]:
        raise ValueError(f"energy expects phi (B, d) and psi (K, d), got {phi.shape} and {psi.shape}")
    sq = (phi**2).sum(1)[:, None] + (psi**2).sum(1)[None, :] - 2.0 * phi @ psi.T
    return -jnp.sqrt(jnp.maximum(sq, 0.0) + 1e-6)


def critic_f(params, obs, action, goal):
    """f(o_i, a_i, g_i) for matched rows only: (B, ...) -> (B,). Used by the actor."""
    diff = phi(params, obs, action) - psi(params, goal)
    return -jnp.sqrt((diff**2).sum(-1) + 1e-6)


# ---- 3. InfoNCE: row i of F is a classification of which goal in the batch is i's future ----
LOSS_KINDS = ("symmetric", "forward", "backward")


def infonce_loss(logits, kind="symmetric", logsumexp_penalty=0.1):
    """Contrastive critic loss from an energy matrix logits = F: (B, B), positives on the diagonal.

    forward   -mean_i log softmax_j F[i, j] at j = i   (which goal belongs to (o_i, a_i)?)
    backward  -mean_i log softmax_j F[j, i] at j = i   (which (o, a) reached goal g_i?)
    symmetric forward + backward                       (the paper's Eq. 7)
    plus      logsumexp_penalty * mean_i (logsumexp_j F[i, j])^2

    At the optimum f(o, a, g) = log M(g | o, a) / p(g) + c: the discounted occupancy over the
    goals' marginal p(g) in the data, plus a constant that the forward term leaves free per row
    (c(o, a)) and the symmetric loss overall. The penalty pins each row's logsumexp near 0 (so
    c ~ -log B). The paper's Eq. 7 adds the row and column logsumexps with coefficient 0.01, its
    hyperparameter table says 0.1, its code (like JaxGCRL) squares the row logsumexp with 0.1: we
    follow the code, since a plain logsumexp is unbounded below. Means, not sums, so a learning rate
    carries over between batch sizes."""
    if logits.ndim != 2 or logits.shape[0] != logits.shape[1]:
        raise ValueError(f"infonce_loss expects a square (B, B) logits matrix, got shape {logits.shape}")
    if kind not in LOSS_KINDS:
        raise ValueError(f"kind must be one of {LOSS_KINDS}, got {kind!r}")
    positives = jnp.diagonal(logits)                        # (B,)
    row_lse = jax.nn.logsumexp(logits, axis=1)              # (B,) normaliser over goals
    col_lse = jax.nn.logsumexp(logits, axis=0)              # (B,) normaliser over (o, a)
    forward, backward = jnp.mean(row_lse - positives), jnp.mean(col_lse - positives)
    loss = {"forward": forward, "backward": backward, "symmetric": forward + backward}[kind]
    return loss + logsumexp_penalty * jnp.mean(row_lse**2)


# ---- 4. Hindsight relabeling: the positive goal of step t is the goal achieved at t + Delta ----
def episode_ends(episode_id):
    """Last time index of the episode each step belongs to. episode_id: (T, B) -> (T, B).
    An episode is a run of equal ids in one column; the buffer's end also ends it."""
    T, B = episode_id.shape
    same_as_next = episode_id[:-1] == episode_id[1:]        # (T-1, B)

    def back(end_next, xs):                                 # walk backwards in time
        end = jnp.where(xs[1], end_next, xs[0])             # xs: (t, same as the next step)
        return end, end

    last = jnp.full((B,), T - 1)
    _, ends = jax.lax.scan(back, last, (jnp.arange(T - 1), same_as_next), reverse=True)
    return jnp.concatenate([ends, last[None]], axis=0)


def sample_future_indices(key, episode_id, gamma):
    """Future time index t' for every (t, column). episode_id: (T, B) ints -> (T, B) ints.
    P(t' = t + k) is proportional to gamma^(k-1) for k = 1 .. L, where L = steps left in
    the same episode (Geom(1 - gamma) truncated at the episode's and the buffer's end), sampled by
    inverting the truncated CDF P(k' <= k) = (1 - gamma^k) / (1 - gamma^L); t' = t where L = 0.
    """
    if not 0.0 < float(gamma) < 1.0:
        raise ValueError(f"gamma must lie in (0, 1), got {gamma}")
    if episode_id.ndim != 2 or not jnp.issubdtype(episode_id.dtype, jnp.integer):
        raise ValueError(f"episode_id must be an integer array (T, B), got {episode_id.dtype} {episode_id.shape}")
    T, B = episode_id.shape
    t = jnp.arange(T)[:, None]                              # (T, 1)
    steps_left = episode_ends(episode_id) - t               # (T, B), L >= 0
    u = jax.random.uniform(key, (T, B))
    k = jnp.ceil(jnp.log1p(-u * (1.0 - gamma**steps_left)) / jnp.log(gamma))
    k = jnp.clip(k, 1, jnp.maximum(steps_left, 1)).astype(episode_id.dtype)
    return jnp.where(steps_left > 0, t + k, t)


# ---- 5. The actor pi(a | o_i, g), one network shared by every agent ----------------------
CRITIC_ACTIONS = ("relaxed", "softmax", "onehot")


class ActorOut(NamedTuple):
    action: jax.Array         # what the environment executes: (B,) ints or (B, dim) floats
    critic_action: jax.Array  # what the critic sees and the buffer stores: (B, action_dim)
    log_prob: jax.Array       # (B,) log pi(a | o, g); for discrete actions its exact mean


def mask_logits(logits, mask):
    """Invalid actions get a logit of -1e9 (not -inf, which would make 0 * log 0 = nan)."""
    return logits if mask is None or mask.shape[-1] == 0 else jnp.where(mask, logits, -1e9)


def gumbel_softmax(key, logits, tau=1.0):
    """Straight-through Gumbel-softmax. logits: (B, n) -> (hard, soft), both (B, n).
    soft = softmax((logits + Gumbel noise) / tau) is the relaxed sample; hard, the one-hot of its argmax
    (an exact sample of softmax(logits)), has the gradient of soft."""
    soft = jax.nn.softmax((logits + jax.random.gumbel(key, logits.shape)) / tau, axis=-1)
    hard = jax.nn.one_hot(jnp.argmax(soft, axis=-1), logits.shape[-1])
    return soft + jax.lax.stop_gradient(hard - soft), soft


def discrete_head(key, out, mask, config: Config, deterministic=False):
    """Actor output (B, n) logits -> ActorOut. The critic sees `config.critic_action`:
    relaxed  the relaxed sample softmax((logits + g) / tau) whose argmax is executed (the paper)
    softmax  the noise-free softmax(logits)
    onehot   the executed one-hot, straight-through in the actor loss (the paper's "conventional")
    """
    logits = mask_logits(out, mask)
    hard, soft = gumbel_softmax(key, logits, config.tau)
    probs = jax.nn.softmax(logits, axis=-1)
    seen = {"relaxed": soft, "softmax": probs, "onehot": hard}[config.critic_action]
    action = jnp.argmax(logits if deterministic else soft, axis=-1)
    log_prob = (probs * jax.nn.log_softmax(logits, axis=-1)).sum(-1)  # E_pi[log pi], exact
    return ActorOut(action, seen, log_prob)


def tanh_gaussian_head(key, out, mask, config: Config, deterministic=False):
    """Actor output (B, 2 dim) = mean, log std -> ActorOut, a = tanh(u), u ~ N(mean, std) (gaussian.py)."""
    mean, log_std = gaussian_params(out)
    u = mean if deterministic else mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
    a = jnp.tanh(u)
    return ActorOut(a, a, tanh_gaussian_log_prob(u, mean, log_std))


def default_head(action_spec):
    return discrete_head if action_spec.kind == "discrete" else tanh_gaussian_head


def act(params, key, obs, goal, mask, config: Config, head):
    """pi(a | o, g) for a batch of agents. obs: (B, obs_dim), goal: (B, goal_dim) -> ActorOut."""
    out = mlp(params["actor"], jnp.concatenate([obs, goal], axis=-1))
    return head(key, out, mask, config)


def act_on_goal(params, key, obs, mask, g_star, config: Config, head):
    """Every agent of every env acts on the commanded goal g*, seeing the observation's
    config.obs_columns. obs: (E, N, obs_dim), mask: (E, N, n) -> ActorOut with leaves (E, N, ...)."""
    obs = runner.network_view(obs, config.obs_columns)
    E, N, obs_dim = obs.shape
    goal = jnp.broadcast_to(g_star, (E * N, g_star.shape[-1]))
    out = act(params, key, obs.reshape(E * N, obs_dim), goal, mask.reshape(E * N, -1), config, head)
    return jax.tree.map(lambda x: x.reshape(E, N, *x.shape[1:]), out)


def make_policy(g_star, config: Config, head, deterministic=False):
    """The policy that acts, built once: (params, key, obs, mask) -> ActorOut, every agent on g*.
    deterministic: the greedy action (argmax, or the Gaussian's mean), for evaluation."""
    head = partial(head, deterministic=deterministic)
    return jax.jit(partial(act_on_goal, g_star=jnp.asarray(g_star, jnp.float32), config=config, head=head))


# ---- 6. Losses and one gradient step ---------------------------------------------------
class Batch(NamedTuple):
    obs: jax.Array     # (B, obs_dim)     o_t of one agent
    action: jax.Array  # (B, action_dim)  the (soft) action that agent took, as stored
    mask: jax.Array    # (B, n)           valid actions at o_t; (B, 0) when there is no mask
    goal: jax.Array    # (B, goal_dim)    m_g(o^{1:N}_{t + Delta}), the relabeled future goal


class Pieces(NamedTuple):
    """What learning swaps (an exercise, an ablation); make_train wires them into the loop."""
    loss_fn: Callable        # infonce_loss(logits, kind, logsumexp_penalty) -> scalar
    relabel: Callable        # sample_future_indices(key, episode_id, gamma) -> (T, C)
    m_g: Callable            # goal map: joint obs (N, obs_dim) -> (goal_dim,) or (N, goal_dim)
    head: Callable           # action head: (key, actor output, mask, config, deterministic)
    target_entropy: float    # what alpha steers the policy's entropy towards
    sample_batch: Callable   # sample_batch(key, buffer, future, batch_size) -> Batch
    actor_loss: Callable     # actor_loss(actor_params, params, key, batch, config, head) -> (loss, entropy)


def critic_loss(critic_params, batch: Batch, config: Config, loss_fn=infonce_loss):
    """InfoNCE over the batch's B x B energy matrix; the diagonal holds the positive pairs."""
    logits = energy(phi(critic_params, batch.obs, batch.action), psi(critic_params, batch.goal))
    loss = loss_fn(logits, config.loss_kind, config.logsumexp_penalty)
    # A hit is any goal equal to the true one: duplicates of a goal are not the critic's error.
    accuracy = jnp.mean(jnp.all(batch.goal[jnp.argmax(logits, axis=1)] == batch.goal, axis=-1))
    return loss, {"critic_loss": loss, "critic_accuracy": accuracy}


def actor_loss(actor_params, params, key, batch: Batch, config: Config, head):
    """E[alpha log pi(a | o, g) - f(o, a, g)], a ~ pi fresh and differentiable, g relabeled."""
    out = act({**params, "actor": actor_params}, key, batch.obs, batch.goal, batch.mask, config, head)
    f = critic_f(params, batch.obs, out.critic_action, batch.goal)   # (B,)
    alpha = jnp.exp(jax.lax.stop_gradient(params["log_alpha"]))
    return jnp.mean(alpha * out.log_prob - f), -jnp.mean(out.log_prob)


def alpha_loss(log_alpha, entropy, target_entropy):
    """SAC's temperature loss: alpha grows when the entropy falls below its target."""
    return jnp.exp(log_alpha) * jax.lax.stop_gradient(entropy - target_entropy)


OPTIMIZER = optax.adam  # one Adam over all parameters: elementwise, so the same as three


class TrainState(NamedTuple):
    params: dict
    opt_state: Any


def update_step(state: TrainState, batch: Batch, key, config: Config, pieces: Pieces):
    """One gradient step of actor, alpha and critic, all from the same parameters and batch: the critic's
    loss depends on neither the actor nor alpha, so this is updating actor and alpha, then the critic."""
    params = state.params
    (a_loss, entropy), g_actor = jax.value_and_grad(pieces.actor_loss, has_aux=True)(
        params["actor"], params, key, batch, config, pieces.head)
    g_alpha = jax.grad(alpha_loss)(params["log_alpha"], entropy, pieces.target_entropy)
    critic_params = {"phi": params["phi"], "psi": params["psi"]}
    (_, info), g_critic = jax.value_and_grad(critic_loss, has_aux=True)(critic_params, batch, config, pieces.loss_fn)
    grads = {"actor": g_actor, "log_alpha": g_alpha, **g_critic}
    updates, opt_state = OPTIMIZER(config.lr).update(grads, state.opt_state, params)
    info.update(actor_loss=a_loss, entropy=entropy, alpha=jnp.exp(params["log_alpha"]))
    return TrainState(optax.apply_updates(params, updates), opt_state), info


# ---- 7. Trajectory replay buffer: (time, column, ...) with column = env x agent, oldest first ----
class Transition(NamedTuple):
    obs: jax.Array         # (..., obs_dim)
    action: jax.Array      # (..., action_dim) the critic's view of the action
    mask: jax.Array        # (..., n) valid actions, (..., 0) without a mask
    goal: jax.Array        # (..., goal_dim) m_g of this step's joint observation
    episode_id: jax.Array  # (...,) int32, counts episodes per environment


class Buffer(NamedTuple):
    data: Transition       # leaves (max_size, C, ...); the newest `size` rows are at the end
    size: jax.Array        # rows filled so far


def init_buffer(max_size, example: Transition):
    """An empty buffer; example has leaves (C, ...). Unfilled rows carry episode id -1."""
    data = jax.tree.map(lambda x: jnp.zeros((max_size, *x.shape), x.dtype), example)
    return Buffer(data._replace(episode_id=jnp.full_like(data.episode_id, -1)), jnp.array(0))


@jax.jit  # compiled once: a host env's collect (Tag) calls it from Python every epoch
def add_to_buffer(buffer: Buffer, chunk: Transition):
    """Append a rollout chunk with leaves (U, C, ...), dropping the U oldest rows (FIFO). Rows in time
    order let relabeling walk forward without wrap-around; they move up one at a time, in place (the
    runner donates the buffer), where a concatenate would make a second buffer-sized array."""
    U, max_size = chunk.episode_id.shape[0], buffer.data.episode_id.shape[0]

    def append(old, new):
        new = new[-max_size:]                                       # a chunk longer than the buffer
        move_up = lambda i, x: jax.lax.dynamic_update_slice_in_dim(
            x, jax.lax.dynamic_slice_in_dim(x, i + len(new), 1), i, 0)   # row i + U -> row i
        old = jax.lax.fori_loop(0, max_size - len(new), move_up, old)
        return jax.lax.dynamic_update_slice_in_dim(old, new, max_size - len(new), 0)

    data = jax.tree.map(append, buffer.data, chunk)
    return Buffer(data, jnp.minimum(buffer.size + U, max_size))


def sample_batch(key, buffer: Buffer, future, batch_size, rows="all"):
    """Uniform (t, column) pairs from the filled rows, each with its future goal at future[t, c].
    rows="choice" prefers rows whose agent had more than one valid action (a dead SMAX unit can
    only stop, and would pull the entropy towards 0): of twice the candidates, those first."""
    T, C = buffer.data.episode_id.shape
    draws = batch_size if rows == "all" else 2 * batch_size
    k_t, k_c = jax.random.split(key)
    t = jax.random.randint(k_t, (draws,), T - buffer.size, T)
    c = jax.random.randint(k_c, (draws,), 0, C)
    d = buffer.data
    if rows == "choice":
        first = jnp.argsort(d.mask[t, c].sum(-1) <= 1, stable=True)[:batch_size]
        t, c = t[first], c[first]
    return Batch(d.obs[t, c], d.action[t, c], d.mask[t, c], d.goal[future[t, c], c])


SAMPLERS = {"all": sample_batch, "choice": partial(sample_batch, rows="choice")}  # Config.sample_rows


# ---- 8. The loop (Algorithm 1): act on g*, store, relabel, update; evaluate every eval_every ----
def record(obs, critic_action, mask, episode_id, m_g, columns=None):
    """One env step of N agents as N buffer rows: each agent's own observation (the `columns` the
    networks see), soft action and mask, and in every row the team's one achieved goal m_g(o^{1:N})
    of the whole observation (a per-agent m_g, returning (N, goal_dim), keeps each agent's own).
    obs: (E, N, obs_dim), critic_action: (E, N, action_dim), mask: (E, N, n), episode_id: (E,)."""
    E, N = obs.shape[:2]
    achieved = jax.vmap(m_g)(obs)                                      # (E, [N,] goal_dim)
    achieved = achieved if achieved.ndim == 3 else achieved[:, None]   # a collective goal...
    achieved = jnp.broadcast_to(achieved, (E, N, achieved.shape[-1]))  # ...is every agent's
    ids = jnp.broadcast_to(episode_id[:, None], (E, N))
    return Transition(runner.network_view(obs, columns), critic_action, mask, achieved, ids)


class Setup(NamedTuple):
    """What one run wires together, once (make_setup)."""
    config: Config
    env: Any
    envs: BatchedEnv     # config.num_envs copies of env, batched
    pieces: Pieces
    g_star: jax.Array    # (goal_dim,) the commanded goal
    policy: Callable     # (params, key, obs, mask) -> ActorOut: the stochastic actor on g*
    record: Callable     # record with m_g and the columns bound: (obs, critic_action, mask, episode_id)
    update: Callable     # update_epoch with the config and the pieces bound: (state, buffer, key)


def make_setup(config: Config, env=None, g_star=None, **overrides) -> Setup:
    """Check the config, make the env (make_env(config.env) unless given) and ICRL's pieces (overrides:
    Pieces' fields; None keeps one), and compile acting, recording and updating once."""
    check_config(config)
    if set(overrides) - set(Pieces._fields):
        raise TypeError(f"unknown pieces {sorted(set(overrides) - set(Pieces._fields))}; they are {Pieces._fields}")
    env = make_env(config.env) if env is None else env
    runner.network_obs_dim(env, config)                             # checks obs_columns
    spec, target = env.action_spec, config.target_entropy
    if target is None:  # the paper's -0.5 dim; for discrete actions half the uniform entropy
        target = 0.5 * math.log(spec.size) if spec.kind == "discrete" else -0.5 * spec.size
    pieces = Pieces(infonce_loss, sample_future_indices, env.m_g, default_head(spec), float(target),
                    SAMPLERS[config.sample_rows], actor_loss)._replace(
        **{k: v for k, v in overrides.items() if v is not None})
    g_star = runner.commanded_goal(env, g_star, pieces.m_g)
    return Setup(config, env, batched(env, config.num_envs), pieces, g_star, make_policy(g_star, config, pieces.head),
                 jax.jit(partial(record, m_g=pieces.m_g, columns=config.obs_columns)),
                 jax.jit(partial(update_epoch, config=config, pieces=pieces)))


def env_step(setup: Setup, params, carry: runner.EnvCarry, key):
    """Every agent of every env acts on g*; one env step, and its rows for the buffer."""
    after, out, mask, done, info = runner.step_envs(setup.envs, setup.policy, params, carry, key)
    rows = setup.record(carry.obs, out.critic_action, mask, carry.episode_id)
    return after, (rows, done, jnp.asarray(info["success"]))


def collect(setup: Setup, params, envs: runner.EnvCarry, buffer: Buffer, key):
    """One epoch of data: unroll_length steps of every env, stored as (U, E x N) columns."""
    step = partial(env_step, setup, params)
    envs, (tr, done, success) = runner.rollout(setup.envs, step, envs, key, setup.config.unroll_length)
    U, E, N = tr.episode_id.shape
    buffer = add_to_buffer(buffer, jax.tree.map(lambda x: x.reshape(U, E * N, *x.shape[3:]), tr))
    return envs, buffer, runner.episode_stats(done, success)


def update_epoch(state: TrainState, buffer: Buffer, key, config: Config, pieces: Pieces):
    """Relabel the whole buffer once, then `updates_per_epoch` steps on fresh minibatches."""
    k_future, k_steps = jax.random.split(key)
    future = pieces.relabel(k_future, buffer.data.episode_id, config.gamma)  # (T, C)

    def one_step(state, k):
        k_batch, k_update = jax.random.split(k)
        batch = pieces.sample_batch(k_batch, buffer, future, config.batch_size)
        return update_step(state, batch, k_update, config, pieces)

    state, info = jax.lax.scan(one_step, state, jax.random.split(k_steps, config.updates_per_epoch))
    return state, jax.tree.map(jnp.mean, info)


class Carry(NamedTuple):
    """What one seed carries from epoch to epoch."""
    state: TrainState
    envs: runner.EnvCarry
    buffer: Buffer
    key: jax.Array        # the chain of epoch keys
    eval_key: jax.Array   # the evaluation key of the latest epoch


def init_run(setup: Setup, key):
    """Fresh parameters, optimiser state, environments and an empty buffer for one seed."""
    config, env = setup.config, setup.env
    k_init, key = jax.random.split(key)
    k_params, k_reset = jax.random.split(k_init)
    envs = runner.reset(setup.envs, k_reset)
    obs_dim, goal_dim = runner.network_obs_dim(env, config), setup.g_star.shape[0]
    params = init_params(k_params, obs_dim, env.action_spec, goal_dim, config)
    C, mask_size = config.num_envs * env.num_agents, jnp.shape(setup.envs.action_mask(envs.env_state))[-1]
    buffer = init_buffer(config.max_replay, Transition(
        jnp.zeros((C, obs_dim)), jnp.zeros((C, env.action_spec.size)), jnp.zeros((C, mask_size), bool),
        jnp.zeros((C, goal_dim)), jnp.zeros(C, jnp.int32)))
    return Carry(TrainState(params, OPTIMIZER(config.lr).init(params)), envs, buffer, key, key)


def epoch(setup: Setup, carry: Carry, update=True):
    """One epoch of Algorithm 1: act on g* and store; then relabel and update, unless the
    buffer is still warming up (update=False)."""
    key, k_collect, k_update, k_eval = jax.random.split(carry.key, 4)
    envs, buffer, row = collect(setup, carry.state.params, carry.envs, carry.buffer, k_collect)
    state, info = setup.update(carry.state, buffer, k_update) if update else (carry.state, {})
    return Carry(state, envs, buffer, key, k_eval), {**row, **info}


def make_train(config: Config, env=None, **overrides):
    """Wire an environment and the pieces into train(key) -> (params, metrics {name: per-epoch list}).
    overrides: loss_fn, relabel, m_g, g_star, head, sample_batch, actor_loss (see Pieces); the rest
    comes from `env`, which defaults to make_env(config.env)."""
    return partial(train, make_run(config, env, **overrides), config)


def make_run(config: Config, env=None, **overrides) -> runner.Run:
    """ICRL's per-seed functions for the runner, which compiles them on first use."""
    setup = make_setup(config, env, **overrides)
    greedy = make_policy(setup.g_star, config, setup.pieces.head, deterministic=True)
    return runner.Run(runner.Learner(
        init=partial(init_run, setup), warm_up=partial(epoch, setup, update=False), epoch=partial(epoch, setup),
        evaluate=runner.evaluate_on(setup.env, config.eval_envs, greedy),
        warm_up_epochs=math.ceil(config.min_replay / config.unroll_length) - 1, is_jax=setup.env.is_jax,
        progress="critic {critic_loss:.2f} acc {critic_accuracy:.2f} | entropy {entropy:.2f} α {alpha:.3f}"))


def train(run: runner.Run, config, key):
    """Algorithm 1, for one seed (key (2,)) or for a seed axis (keys (S, 2)) -> (params, metrics)."""
    log = runner.Log(config, run.learner)
    carry = run.init(key)                                  # θ = (φ, ψ, π, α), the envs, an empty buffer
    for chunk in log.chunks():                             # the epochs up to the next evaluation:
        carry, rows = run.epochs(carry, chunk)             #   act on g*, store, relabel, update
        due = log.evaluation_due(chunk)                    # every eval_every epochs, and the last
        log.add(chunk, rows, run.evaluate(carry) if due else None)   # the greedy actor on g*
    return carry.state.params, log.metrics()


def train_seeds(config: Config, keys, env=None, **overrides):
    """One seed per key, keys (S, 2), at once (JAX envs): vmapped over a seed axis on the local devices.
    Seed k computes make_train(config, env, ...)(keys[k]). -> params (S, ...), metrics {name: (S, epochs)}."""
    return make_train(config, env, **overrides)(runner.place_seeds(keys))


def evaluate(params, env, key, config: Config = Config(), num_envs=None):
    """Deterministic success rate on g*, e.g. evaluate(params, env, key); compiled once per (env, config, num_envs)."""
    greedy = make_policy(env.g_star, config, default_head(env.action_spec), deterministic=True)
    return float(runner.evaluation(env, config, num_envs or config.eval_envs, greedy)(params, key))


def policy(params, env, config: Config, head=None):
    """The greedy actor on g* as (key, obs (E, N, obs_dim)) -> numpy actions, for a host env stepped without
    masks: tag.evaluate_policy(env, icrl.policy(params, env, config), key). head: ICRL's unless given."""
    greedy = make_policy(env.g_star, config, head or default_head(env.action_spec), deterministic=True)
    return partial(runner.numpy_actions, greedy, params)
