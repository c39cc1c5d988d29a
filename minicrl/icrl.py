"""Independent Contrastive RL (ICRL), in one file you can read top to bottom.

The method is Section 4 and Algorithm 1 of "Self-Supervised Goal-Reaching Results in
Multi-Agent Cooperation and Exploration"; hyperparameters are its Appendix B, discrete
actions its Appendix C. No reward is used anywhere. The pieces, in the order of the
algorithm box:

    1. networks    init_mlp, mlp                LayerNorm + swish MLPs as plain functions
    2. critic      phi, psi, energy, critic_f    f(o, a, g) = -||phi(o, a) - psi(g)||_2
    3. InfoNCE     infonce_loss                 symmetric InfoNCE + logsumexp penalty
    4. relabeling  sample_future_indices        future goals Delta ~ Geom(1 - gamma) ahead
    5. actor       gumbel_softmax, discrete_head, tanh_gaussian_head
    6. losses      critic_loss, actor_loss, alpha_loss, update_step (Pieces: what to swap)
    7. buffer      init_buffer, add_to_buffer, sample_batch
    8. the loop    update_epoch, rollout, collect, evaluate, policy, make_train -> train(key), train_seeds
    9. saving      save, load

Shapes: B = batch, d = representation size, T = time, C = columns (env x agent),
E = environments, N = agents per environment.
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
import optax

from minicrl.envs import BatchedEnv, batched, make_env  # noqa: F401  the env contract, re-exported


@dataclasses.dataclass(frozen=True)
class Config:
    """Everything a run needs; the defaults learn a grid task in about a minute on a CPU."""
    env: str = "grid:switches"      # environment name, see minicrl.make_env
    seed: int = 0
    num_envs: int = 64              # environments collecting in parallel
    unroll_length: int = 16         # env steps per environment per epoch
    num_epochs: int = 300           # one epoch = collect, then `updates_per_epoch` gradient steps
    updates_per_epoch: int = 16
    batch_size: int = 256           # positive pairs per InfoNCE batch (the paper: 256)
    gamma: float = 0.9              # discount of the occupancy the critic learns (paper: 0.99)
    hidden: tuple = (128, 128)      # MLP widths (paper's code: 4 x 1024; ours fits a CPU)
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
    obs_columns: tuple | None = None  # the observation columns actor and critic see (None: all);
                                      # m_g always reads the whole observation
    eval_envs: int = 64             # environments of one deterministic evaluation
    eval_every: int = 5             # epochs between evaluations
    max_seconds: float | None = None  # stop after this much wall time (lectures, benchmarks)
    verbose: bool = True            # print one line per evaluation

    def __post_init__(self):  # a list of widths is fine too; jit needs a hashable config
        object.__setattr__(self, "hidden", tuple(self.hidden))
        if self.obs_columns is not None:
            object.__setattr__(self, "obs_columns", tuple(int(c) for c in self.obs_columns))


def check_config(config: Config) -> None:
    """Turn the usual mistakes into one sentence each, before any JAX trace."""
    if not 0.0 < config.gamma < 1.0:
        raise ValueError(f"gamma must lie in (0, 1), got {config.gamma}")
    for name in ("num_envs", "unroll_length", "num_epochs", "updates_per_epoch", "batch_size",
                 "eval_envs", "eval_every", "min_replay", "max_replay", "repr_dim"):
        if int(getattr(config, name)) < 1:
            raise ValueError(f"{name} must be a positive integer, got {getattr(config, name)}")
    for name in ("lr", "tau"):
        if not getattr(config, name) > 0:
            raise ValueError(f"{name} must be positive, got {getattr(config, name)}")
    if config.unroll_length > config.max_replay:
        raise ValueError(f"unroll_length ({config.unroll_length}) exceeds max_replay ({config.max_replay})")
    if config.min_replay > config.max_replay:
        raise ValueError(f"min_replay ({config.min_replay}) exceeds max_replay ({config.max_replay})")
    if config.loss_kind not in LOSS_KINDS:
        raise ValueError(f"loss_kind must be one of {LOSS_KINDS}, got {config.loss_kind!r}")
    if config.sample_rows not in SAMPLERS:
        raise ValueError(f"sample_rows must be 'all' or 'choice', got {config.sample_rows!r}")
    if config.critic_action not in CRITIC_ACTIONS:
        raise ValueError(f"critic_action must be one of {CRITIC_ACTIONS}, got {config.critic_action!r}")


# Settings per env family, for the demos (python -m minicrl demo --env ...), the benchmarks and
# the notebooks: icrl.Config(env="smax:3m", **PRESETS["smax"]). The grids use Config's defaults.
# tag: benchmarks/tag.py's, whose runs are in benchmarks/results/tag.json; min_replay is one
# episode (50 steps), so that every column holds a whole episode before training starts.
# smax: chosen for SMAX-lite 3m on 2 CPU cores. Replay ratio ~2 (40 x 256 samples per
# 64 x 25 x 3 agent steps). sample_rows="choice" keeps dead allies (who can only stop) out of
# the batch: with them, alpha steered the *mean* entropy to its target while living allies
# stayed near uniform, and the best evaluation in 10 loaded minutes was 0.39 (0.74 without).
# lr 1e-3 (not the paper's 3e-4) lets alpha fall within minutes: first wins after ~140k env
# steps, last three evaluations 0.70, 0.79, 0.68 in the same budget. target_entropy 0.5 nats
# (the default is 0.5 ln 8 = 1.04): with it the stochastic training win rate no longer lags
# the deterministic one by ~0.3, and one seed on one core ended at 0.85 (best 0.90) after 14
# min, against 0.76-0.77 before (a first prototype's lesson named this knob). Tuning seeds: 0
# and 1, on which every choice above was made (target_entropy on both), so the figures a
# target is judged on use seeds 10, 11 and 12 (benchmarks/smax.py --seeds). Tried since on
# seeds 0 and 1, 15 min each, and kept out: target_entropy 0.25, 80 updates per epoch, lr 5e-4,
# hidden (512, 512) (benchmarks/results/smax_tuning_3m.txt: none beat these settings' 0.786
# and 0.807).
PRESETS = {
    "grid": {},
    "tag": dict(num_envs=64, unroll_length=16, updates_per_epoch=16, min_replay=50, eval_every=20),
    "smax": dict(num_envs=64, unroll_length=25, updates_per_epoch=40, batch_size=256, gamma=0.99,
                 hidden=(256, 256), lr=1e-3, min_replay=50, max_replay=500, sample_rows="choice",
                 target_entropy=0.5, eval_envs=256, eval_every=10),
    # paper: the paper's scale (Appendix B and its code, SPEC "What the paper's code does"), for a
    # GPU: 50M env steps = 3151 epochs of 256 x 62. Its code takes one pass over the new rows,
    # ~100 x agents gradient steps per epoch; 300 is smax:3m's (pass updates_per_epoch=100 * N).
    # benchmarks/paper_preset.py measures its FLOPs and memory; the README's table is tested on it.
    "paper": dict(hidden=(1024, 1024, 1024, 1024), repr_dim=64, num_envs=256, unroll_length=62,
                  batch_size=256, gamma=0.99, lr=3e-4, max_replay=5000, min_replay=1000,
                  updates_per_epoch=300, num_epochs=3151, eval_envs=64),
}


# ----------------------------------------------------------------------------------------
# 1. Networks: an MLP is a list of layer dicts, and `mlp` applies it.
# ----------------------------------------------------------------------------------------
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
    """phi(o, a), psi(g), the actor pi(. | o, g) and log alpha; all agents share them.

    action_spec.kind is "discrete" (the actor outputs `size` logits, the critic sees a soft
    action of `size` entries) or "continuous" (mean and log std of `size` dimensions).
    """
    k_phi, k_psi, k_actor = jax.random.split(key, 3)
    hidden, action_dim = tuple(config.hidden), action_spec.size
    actor_out = action_dim if action_spec.kind == "discrete" else 2 * action_dim
    return {
        "phi": init_mlp(k_phi, (obs_dim + action_dim, *hidden, config.repr_dim)),
        "psi": init_mlp(k_psi, (goal_dim, *hidden, config.repr_dim)),
        "actor": init_mlp(k_actor, (obs_dim + goal_dim, *hidden, actor_out)),
        "log_alpha": jnp.zeros(()),  # alpha = 1 at the start, as in the paper's code
    }


# ----------------------------------------------------------------------------------------
# 2. The critic: f(o, a, g) = -||phi(o, a) - psi(g)||_2
# ----------------------------------------------------------------------------------------
def phi(params, obs, action):
    """State-action representation. obs: (B, obs_dim), action: (B, action_dim) -> (B, d)."""
    return mlp(params["phi"], jnp.concatenate([obs, action], axis=-1))


def psi(params, goal):
    """Goal representation. goal: (B, goal_dim) -> (B, d)."""
    return mlp(params["psi"], goal)


def energy(phi, psi):
    """All pairs F[i, j] = -||phi_i - psi_j||_2. phi: (B, d), psi: (K, d) -> (B, K).

    phi and psi here are the representations (arrays), the outputs of phi() and psi().

    The squared distance is computed as |a|^2 + |b|^2 - 2 a.b (one matmul, no (B, K, d)
    tensor); the epsilon keeps sqrt differentiable where a distance is exactly zero.
    """
    if phi.ndim != 2 or psi.ndim != 2 or phi.shape[1] != psi.shape[1]:
        raise ValueError(f"energy expects phi (B, d) and psi (K, d), got {phi.shape} and {psi.shape}")
    sq = (phi**2).sum(1)[:, None] + (psi**2).sum(1)[None, :] - 2.0 * phi @ psi.T
    return -jnp.sqrt(jnp.maximum(sq, 0.0) + 1e-6)


def critic_f(params, obs, action, goal):
    """f(o_i, a_i, g_i) for matched rows only: (B, ...) -> (B,). Used by the actor."""
    diff = phi(params, obs, action) - psi(params, goal)
    return -jnp.sqrt((diff**2).sum(-1) + 1e-6)


# ----------------------------------------------------------------------------------------
# 3. InfoNCE: row i of F is a classification of which goal in the batch is i's future
# ----------------------------------------------------------------------------------------
LOSS_KINDS = ("symmetric", "forward", "backward")


def infonce_loss(logits, kind="symmetric", logsumexp_penalty=0.1):
    """Contrastive critic loss from an energy matrix logits = F: (B, B), positives on the diagonal.

    forward   -mean_i log softmax_j F[i, j] at j = i   (which goal belongs to (o_i, a_i)?)
    backward  -mean_i log softmax_j F[j, i] at j = i   (which (o, a) reached goal g_i?)
    symmetric forward + backward                       (the paper's Eq. 2)
    plus      logsumexp_penalty * mean_i (logsumexp_j F[i, j])^2

    At the optimum f(o, a, g) = log M(g | o, a) / p(g) + c: the discounted occupancy over
    the goals' marginal p(g) in the data, plus a constant that the forward term leaves free
    per row (c(o, a)) and the symmetric loss leaves free overall. Without a penalty it
    drifts; the penalty pins each row's logsumexp near 0 (so c ~ -log B). The paper's Eq. 2
    writes the penalty as the plain sum of the row and column logsumexps with coefficient
    0.01, its hyperparameter table says 0.1, and its code (like JaxGCRL) squares the row
    logsumexp with 0.1. We follow the code (squared, row only, 0.1): a plain logsumexp penalty would be
    unbounded below. Means, not sums, so a learning rate carries over between batch sizes.
    """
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


# ----------------------------------------------------------------------------------------
# 4. Hindsight relabeling: the positive goal of step t is the goal achieved at t + Delta
# ----------------------------------------------------------------------------------------
def episode_ends(episode_id):
    """Last time index of the episode each step belongs to. episode_id: (T, B) -> (T, B).

    An episode is a run of equal ids in one column; the buffer's end also ends it.
    """
    T, B = episode_id.shape
    same_as_next = episode_id[:-1] == episode_id[1:]        # (T-1, B)

    def back(end_next, xs):                                 # walk backwards in time
        t, same = xs
        end = jnp.where(same, end_next, t)
        return end, end

    last = jnp.full((B,), T - 1)
    _, ends = jax.lax.scan(back, last, (jnp.arange(T - 1), same_as_next), reverse=True)
    return jnp.concatenate([ends, last[None]], axis=0)


def sample_future_indices(key, episode_id, gamma):
    """Future time index t' for every (t, column). episode_id: (T, B) ints -> (T, B) ints.

    P(t' = t + k) is proportional to gamma^(k-1) for k = 1 .. L, where L = steps left in
    the same episode (a geometric Geom(1 - gamma) truncated at the episode's and the
    buffer's end), sampled by inverting the truncated CDF  P(k' <= k) = (1 - gamma^k) / (1 - gamma^L).
    Where no later step of the episode exists (L = 0), t' = t.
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


# ----------------------------------------------------------------------------------------
# 5. The actor pi(a | o_i, g), one network shared by every agent
# ----------------------------------------------------------------------------------------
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

    soft = softmax((logits + Gumbel noise) / tau) is the relaxed sample; hard is the one-hot
    of its argmax (an exact sample of softmax(logits)) whose gradient is the gradient of soft.
    """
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


def gaussian_params(out):
    """Actor output (B, 2 dim) -> mean, log std, each (B, dim); log std clipped to [-5, 2]."""
    mean, log_std = jnp.split(out, 2, axis=-1)
    return mean, jnp.clip(log_std, -5.0, 2.0)


def gaussian_log_density(u, mean, log_std):
    """log N(u; mean, exp(log_std)), coordinate by coordinate: all (B, dim) -> (B, dim)."""
    return -0.5 * (((u - mean) / jnp.exp(log_std)) ** 2 + 2 * log_std + jnp.log(2 * jnp.pi))


def gaussian_entropy(log_std):
    """Entropy of N(mean, exp(log_std)): (B, dim) -> (B,)."""
    return (log_std + 0.5 * jnp.log(2 * jnp.pi * jnp.e)).sum(-1)


def tanh_gaussian_log_prob(u, mean, log_std):
    """log-density of a = tanh(u) where u ~ N(mean, exp(log_std)): (B, dim) -> (B,)."""
    # change of variables through tanh: log(1 - tanh(u)^2), in a form stable for large |u|
    log_det = 2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u))
    return (gaussian_log_density(u, mean, log_std) - log_det).sum(-1)


def tanh_gaussian_head(key, out, mask, config: Config, deterministic=False):
    """Actor output (B, 2 dim) = mean, log std -> ActorOut with a = tanh(u), u ~ N(mean, std)."""
    mean, log_std = gaussian_params(out)
    u = mean if deterministic else mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
    a = jnp.tanh(u)
    return ActorOut(a, a, tanh_gaussian_log_prob(u, mean, log_std))


def default_head(action_spec):
    return discrete_head if action_spec.kind == "discrete" else tanh_gaussian_head


def act(params, key, obs, goal, mask, config: Config, head, deterministic=False):
    """pi(a | o, g) for a batch of agents. obs: (B, obs_dim), goal: (B, goal_dim) -> ActorOut."""
    out = mlp(params["actor"], jnp.concatenate([obs, goal], axis=-1))
    return head(key, out, mask, config, deterministic)


# ----------------------------------------------------------------------------------------
# 6. Losses and one gradient step (actor and alpha, then the critic, on one minibatch;
#    computed from the same parameters, which is the same thing: the critic's loss
#    depends on neither the actor nor alpha)
# ----------------------------------------------------------------------------------------
class Batch(NamedTuple):
    obs: jax.Array     # (B, obs_dim)     o_t of one agent
    action: jax.Array  # (B, action_dim)  the (soft) action that agent took, as stored
    mask: jax.Array    # (B, n)           valid actions at o_t; (B, 0) when there is no mask
    goal: jax.Array    # (B, goal_dim)    m_g(o^{1:N}_{t + Delta}), the relabeled future goal


class Pieces(NamedTuple):
    """The parts an exercise replaces; make_train wires them into the loop."""
    loss_fn: Callable        # infonce_loss(logits, kind, logsumexp_penalty) -> scalar
    relabel: Callable        # sample_future_indices(key, episode_id, gamma) -> (T, C)
    m_g: Callable            # goal map: joint obs (N, obs_dim) -> (goal_dim,) or (N, goal_dim)
    g_star: jax.Array        # (goal_dim,) the commanded goal, used only when acting
    head: Callable           # action head: (key, actor output, mask, config, deterministic)
    target_entropy: float    # what alpha steers the policy's entropy towards
    sample_batch: Callable   # sample_batch(key, buffer, future, batch_size) -> Batch
    actor_loss: Callable     # actor_loss(actor_params, params, key, batch, config, head) -> (loss, entropy)


def critic_loss(critic_params, batch: Batch, config: Config, loss_fn=infonce_loss):
    """InfoNCE over the batch's B x B energy matrix; the diagonal holds the positive pairs."""
    logits = energy(phi(critic_params, batch.obs, batch.action), psi(critic_params, batch.goal))
    loss = loss_fn(logits, config.loss_kind, config.logsumexp_penalty)
    # A hit is any goal equal to the true one: duplicates of a goal are not the critic's error.
    guess = batch.goal[jnp.argmax(logits, axis=1)]
    accuracy = jnp.mean(jnp.all(guess == batch.goal, axis=-1))
    return loss, {"critic_loss": loss, "critic_accuracy": accuracy}


def actor_loss(actor_params, params, key, batch: Batch, config: Config, head):
    """E[alpha log pi(a | o, g) - f(o, a, g)], a ~ pi fresh and differentiable, g relabeled."""
    out = act({**params, "actor": actor_params}, key, batch.obs, batch.goal, batch.mask, config, head)
    f = critic_f(params, batch.obs, out.critic_action, batch.goal)   # (B,)
    # log_prob: E_pi[log pi] exactly for discrete actions, one sample's log pi for continuous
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
    """One gradient step of actor, alpha and critic, all from the same parameters and batch."""
    params = state.params
    (a_loss, entropy), g_actor = jax.value_and_grad(pieces.actor_loss, has_aux=True)(
        params["actor"], params, key, batch, config, pieces.head)
    g_alpha = jax.grad(alpha_loss)(params["log_alpha"], entropy, pieces.target_entropy)
    critic_params = {"phi": params["phi"], "psi": params["psi"]}
    (_, info), g_critic = jax.value_and_grad(critic_loss, has_aux=True)(
        critic_params, batch, config, pieces.loss_fn)
    grads = {"actor": g_actor, "log_alpha": g_alpha, **g_critic}
    updates, opt_state = OPTIMIZER(config.lr).update(grads, state.opt_state, params)
    info.update(actor_loss=a_loss, entropy=entropy, alpha=jnp.exp(params["log_alpha"]))
    return TrainState(optax.apply_updates(params, updates), opt_state), info


# ----------------------------------------------------------------------------------------
# 7. Trajectory replay buffer: (time, column, ...) with column = env x agent, oldest first
# ----------------------------------------------------------------------------------------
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
    """Append a rollout chunk with leaves (U, C, ...), dropping the U oldest rows (FIFO).

    Keeping rows in time order lets relabeling walk forward in time without wrap-around.
    The rows move up one at a time, in place: make_loop donates the buffer to collect, so no
    second buffer-sized array is made (a concatenate needs one: 1.3 GB at the paper's scale).
    """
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

    rows="choice" prefers rows whose agent had more than one valid action (a dead SMAX unit
    can only stop, and would pull the entropy towards 0): of twice the candidates, those first.
    """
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


# ----------------------------------------------------------------------------------------
# 8. The loop: collect with the commanded goal, store, relabel, update, evaluate
# ----------------------------------------------------------------------------------------
def update_epoch(state: TrainState, buffer: Buffer, key, config: Config, pieces: Pieces):
    """Relabel the whole buffer once, then `updates_per_epoch` steps on fresh minibatches."""
    k_future, k_steps = jax.random.split(key)
    future = pieces.relabel(k_future, buffer.data.episode_id, config.gamma)  # (T, C)

    def one_step(state, k):
        k_batch, k_update = jax.random.split(k)
        batch = pieces.sample_batch(k_batch, buffer, future, config.batch_size)
        return update_step(state, batch, k_update, config, pieces)

    keys = jax.random.split(k_steps, config.updates_per_epoch)
    state, info = jax.lax.scan(one_step, state, keys)
    return state, jax.tree.map(jnp.mean, info)


class Runner(NamedTuple):
    env_state: Any
    obs: jax.Array         # (E, N, obs_dim)
    episode_id: jax.Array  # (E,) int32


# The two halves of a step around the environment are jitted on their own, so that a host
# env's Python loop runs compiled code on both sides of its env.step (inside lax.scan, for
# JAX envs, they are simply inlined).
def network_view(obs, columns):
    """The columns of an observation (..., obs_dim) that the networks see; None: all of them."""
    return obs if columns is None else obs[..., np.asarray(columns)]


def network_obs_dim(env, config):
    """The width of the observation the networks see (config.obs_columns, or all of env.obs_dim)."""
    columns = config.obs_columns
    if columns is None:
        return env.obs_dim
    if not columns or min(columns) < 0 or max(columns) >= env.obs_dim:
        raise ValueError(f"obs_columns must be a non-empty tuple of column indices in 0..{env.obs_dim - 1} "
                         f"(the observation's width is {env.obs_dim}), got {columns}")
    return len(columns)


@partial(jax.jit, static_argnames=("config", "head", "deterministic", "columns"))
def act_on_goal(params, key, obs, mask, g_star, config, head, deterministic, columns=None):
    """Every agent of every env acts on the commanded goal, seeing the observation's `columns`
    (None: all). obs: (E, N, obs_dim) -> ActorOut (E, N, ...)."""
    obs = network_view(obs, columns)
    E, N, obs_dim = obs.shape
    goal = jnp.broadcast_to(g_star, (E * N, g_star.shape[-1]))
    out = act(params, key, obs.reshape(E * N, obs_dim), goal, mask.reshape(E * N, -1),
              config, head, deterministic)
    return jax.tree.map(lambda x: x.reshape(E, N, *x.shape[1:]), out)


@partial(jax.jit, static_argnames=("m_g", "columns"))
def record(obs, critic_action, mask, episode_id, done, m_g, columns=None):
    """This step's Transition (leaves (E, N, ...)) and the episode ids after it. The goal map
    reads the whole observation; the buffer keeps the `columns` the networks see."""
    E, N = obs.shape[:2]
    achieved = jax.vmap(m_g)(obs)                                      # (E, [N,] goal_dim)
    achieved = achieved if achieved.ndim == 3 else achieved[:, None]   # a collective goal...
    achieved = jnp.broadcast_to(achieved, (E, N, achieved.shape[-1]))  # ...is every agent's
    ids = jnp.broadcast_to(episode_id[:, None], (E, N))
    return (Transition(network_view(obs, columns), critic_action, mask, achieved, ids),
            episode_id + done.astype(jnp.int32))


def rollout_step(envs: BatchedEnv, params, config, pieces: Pieces, deterministic, runner, key):
    """All agents of all environments act on the commanded goal g*; one env step."""
    k_act, k_env = jax.random.split(key)
    mask = jnp.asarray(envs.action_mask(runner.env_state))             # (E, N, n)
    out = act_on_goal(params, k_act, runner.obs, mask, pieces.g_star, config, pieces.head, deterministic,
                      config.obs_columns)
    obs, env_state, done, info = envs.step(k_env, runner.env_state, out.action)
    done = jnp.asarray(done)
    transition, episode_id = record(runner.obs, out.critic_action, mask, runner.episode_id, done, pieces.m_g,
                                    config.obs_columns)
    return Runner(env_state, jnp.asarray(obs), episode_id), (transition, done, jnp.asarray(info["success"]))


def scan_or_loop(step, carry, keys, is_jax):
    """lax.scan(step, carry, keys) for JAX envs; the same loop in Python for host envs,
    whose env.step cannot be traced. Outputs are stacked along a leading time axis."""
    if is_jax:
        return jax.lax.scan(step, carry, keys)
    outs = []
    for k in keys:
        carry, out = step(carry, k)
        outs.append(out)
    return carry, jax.tree.map(lambda *xs: jnp.stack(xs), *outs)


def rollout(envs, params, config, pieces, deterministic, runner, key, length):
    """`length` steps: inside lax.scan for JAX envs, a Python loop for host envs."""
    step = lambda r, k: rollout_step(envs, params, config, pieces, deterministic, r, k)
    return scan_or_loop(step, runner, jax.random.split(key, length), envs.is_jax)


def collect(envs, config, pieces, params, runner, buffer, key):
    """One epoch of data: unroll_length steps of every env, stored as (U, E x N) columns.
    train_success is nan in an epoch where no episode ended."""
    runner, (tr, done, success) = rollout(envs, params, config, pieces, False, runner, key,
                                          config.unroll_length)
    U, E, N = tr.episode_id.shape
    buffer = add_to_buffer(buffer, jax.tree.map(lambda x: x.reshape(U, E * N, *x.shape[3:]), tr))
    episodes = done.sum()
    return runner, buffer, {"episodes": episodes, "train_success": (success & done).sum() / episodes}


def rollout_from_reset(envs, config, pieces, deterministic, params, key, length):
    """Reset every env, then `length` steps: (transitions, done, success), leaves (L, E, ...)."""
    k_reset, k_run = jax.random.split(key)
    obs, state = envs.reset(k_reset)
    runner = Runner(state, jnp.asarray(obs), jnp.zeros(obs.shape[0], jnp.int32))
    return rollout(envs, params, config, pieces, deterministic, runner, k_run, length)[1]


def evaluate_envs(envs, config, pieces, episode_limit, params, key):
    """Success rate of the deterministic actor commanded g*, over the first episode of each env."""
    _, done, success = rollout_from_reset(envs, config, pieces, True, params, key, episode_limit)
    first_episode = (jnp.cumsum(done, axis=0) - done) == 0          # (L, E) up to the first done
    return jnp.mean(jnp.any(success & done & first_episode, axis=0))


def make_pieces(env, config: Config, loss_fn=infonce_loss, relabel=sample_future_indices,
                m_g=None, g_star=None, head=None, sample_batch=None, actor_loss=actor_loss):
    """The env's own goal map, commanded goal and action head, unless replaced; checked."""
    g_star = jnp.asarray(env.g_star if g_star is None else g_star, jnp.float32)
    m_g = m_g or env.m_g
    obs = batched(env, 1).reset(jax.random.PRNGKey(0))[0][0]     # (N, obs_dim) of one env
    goal = jnp.asarray(m_g(jnp.asarray(obs)))
    if g_star.ndim != 1 or goal.shape[-1] != g_star.shape[0]:
        raise ValueError(f"g_star has shape {g_star.shape} but the goal map m_g returns goals of "
                         f"shape {goal.shape}: the commanded goal must be a vector of the goal size")
    spec = env.action_spec
    target = config.target_entropy
    if target is None:  # the paper's -0.5 dim; for discrete actions half the uniform entropy
        target = 0.5 * math.log(spec.size) if spec.kind == "discrete" else -0.5 * spec.size
    return Pieces(loss_fn, relabel, m_g, g_star, head or default_head(spec), float(target),
                  sample_batch or SAMPLERS[config.sample_rows], actor_loss)


_EVALUATORS = {}  # compiled evaluations, one per (env, config, pieces, num_envs, over_seeds)


def make_evaluate(env, config: Config, pieces: Pieces, num_envs, over_seeds=False):
    """(params, key) -> deterministic success rate over `num_envs` envs (vmapped over a
    leading seed axis if over_seeds). Compiled once and cached, so that evaluating in a
    notebook loop does not recompile."""
    g_star = tuple(np.asarray(pieces.g_star).tolist())          # arrays are not hashable
    cache_key = (env, config, pieces._replace(g_star=g_star), num_envs, over_seeds)
    if cache_key not in _EVALUATORS:
        run = partial(evaluate_envs, batched(env, num_envs), config, pieces, env.episode_limit)
        run = jax.vmap(run) if over_seeds else run
        _EVALUATORS[cache_key] = jax.jit(run) if env.is_jax else run
    return _EVALUATORS[cache_key]


def policy(params, env, config: Config, pieces: Pieces | None = None):
    """The deterministic actor commanded g*, as (key, obs (E, N, obs_dim)) -> numpy actions,
    for a host env stepped from Python (Tag has no action mask), e.g. tag.evaluate_policy(env,
    icrl.policy(params, env, config), key). pieces: ICRL's unless given (PPO: ppo.acting_pieces)."""
    pieces = pieces or make_pieces(env, config)

    def act(key, obs):
        mask = jnp.zeros((*np.shape(obs)[:2], 0), bool)
        return np.asarray(act_on_goal(params, key, jnp.asarray(obs), mask, pieces.g_star, config,
                                      pieces.head, True, config.obs_columns).action)
    return act


def evaluate(params, env, key, config: Config = Config(), pieces: Pieces | None = None, num_envs=None):
    """Deterministic success rate on the commanded goal, e.g. evaluate(params, env, key)."""
    pieces = pieces or make_pieces(env, config)
    return float(make_evaluate(env, config, pieces, num_envs or config.eval_envs)(params, key))


def init_run(env, envs, config: Config, pieces: Pieces, key):
    """Fresh parameters, optimiser state, environments and an empty buffer for one seed."""
    k_init, k_reset = jax.random.split(key)
    obs, env_state = envs.reset(k_reset)
    runner = Runner(env_state, jnp.asarray(obs), jnp.zeros(config.num_envs, jnp.int32))
    obs_dim = network_obs_dim(env, config)
    params = init_params(k_init, obs_dim, env.action_spec, pieces.g_star.shape[0], config)
    columns = config.num_envs * env.num_agents
    mask_size = jnp.asarray(envs.action_mask(env_state)).shape[-1]
    buffer = init_buffer(config.max_replay, Transition(
        jnp.zeros((columns, obs_dim)), jnp.zeros((columns, env.action_spec.size)),
        jnp.zeros((columns, mask_size), bool), jnp.zeros((columns, pieces.g_star.shape[0])),
        jnp.zeros(columns, jnp.int32)))
    return TrainState(params, OPTIMIZER(config.lr).init(params)), runner, buffer


def make_train(config: Config, env=None, **overrides):
    """Wire an environment and the pieces into train(key) -> (params, metrics).

    overrides: loss_fn, relabel, m_g, g_star, head, sample_batch, actor_loss (see Pieces); the
    rest comes from `env`, which defaults to make_env(config.env). metrics: per-epoch lists.
    """
    return make_loop(config, env, overrides, over_seeds=False)


def train_seeds(config: Config, keys, env=None, **overrides):
    """Train one seed per key at once: each epoch's pieces are vmapped over a seed axis.

    keys: (S, 2), e.g. jax.random.split(key, S). JAX envs only (a host env such as Tag steps
    in Python, one seed at a time, and cannot be spread over devices). Seed k computes what
    make_train(config, env, ...)(keys[k]) computes. With several local devices the seeds are
    spread over them (place_seeds). Returns params whose leaves have a leading seed axis, and
    metrics {name: (S, epochs) array}.
    """
    return make_loop(config, env, overrides, over_seeds=True)(place_seeds(keys))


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


def split_keys(key, n, over_seeds):
    """n new keys from a key (2,), or from each seed's key (S, 2): a tuple of n (..., 2)."""
    split = lambda k: tuple(jax.random.split(k, n))
    return jax.vmap(split)(key) if over_seeds else split(key)


def make_loop(config: Config, env, overrides, over_seeds):
    """The training loop, for one seed or (over_seeds) for a leading axis of seeds."""
    check_config(config)
    if env is None:
        env = make_env(config.env)
    if over_seeds and not env.is_jax:
        raise ValueError("train_seeds vmaps over seeds and needs a JAX env; train a host env "
                         "seed by seed with make_train")
    network_obs_dim(env, config)                                    # checks obs_columns
    pieces = make_pieces(env, config, **overrides)
    envs = batched(env, config.num_envs)
    spread = jax.vmap if over_seeds else (lambda f: f)               # over the seed axis
    compiled = jax.jit if env.is_jax else (lambda f, **_: f)        # host envs: a Python loop
    init_fn = compiled(spread(partial(init_run, env, envs, config, pieces)))
    # Donated arguments are overwritten in place: the replay buffer (over 1 GB per seed at the
    # paper's scale) and the train state are never copied from one epoch to the next.
    collect_fn = compiled(spread(partial(collect, envs, config, pieces)), donate_argnums=(1, 2))
    update_fn = jax.jit(spread(partial(update_epoch, config=config, pieces=pieces)), donate_argnums=0)
    eval_fn = make_evaluate(env, config, pieces, config.eval_envs, over_seeds)
    split = jax.jit(partial(split_keys, over_seeds=over_seeds), static_argnums=1)
    steps_per_epoch = config.num_envs * config.unroll_length

    def train(key):
        k_init, key = split(key, 2)
        state, runner, buffer = init_fn(k_init)
        rows, start = [], time.perf_counter()
        for epoch in range(1, config.num_epochs + 1):
            key, k_collect, k_update, k_eval = split(key, 4)
            runner, buffer, row = collect_fn(state.params, runner, buffer, k_collect)
            if np.min(buffer.size) >= config.min_replay:            # the same for every seed
                state, info = update_fn(state, buffer, k_update)
                check_finite(info, epoch)
                row.update(info)
            last = epoch == config.num_epochs or (
                config.max_seconds is not None and time.perf_counter() - start >= config.max_seconds)
            report = epoch % config.eval_every == 0 or last
            if report:
                row["eval_success"] = eval_fn(state.params, k_eval)
            row = {"epoch": epoch, "env_steps": epoch * steps_per_epoch, **row,
                   "wall_time": time.perf_counter() - start}
            rows.append({k: np.asarray(v) for k, v in row.items()})  # () or (S,) each
            if config.verbose and report:
                print(progress_line({k: np.mean(v) for k, v in rows[-1].items()}), flush=True)
            if last:
                break
        names = list(dict.fromkeys(k for row in rows for k in row))
        shape = (len(key),) if over_seeds else ()
        metrics = {k: np.stack([np.broadcast_to(row.get(k, math.nan), shape) for row in rows], axis=-1)
                   for k in names}                                    # (S, epochs) or (epochs,)
        return state.params, metrics if over_seeds else {k: v.tolist() for k, v in metrics.items()}

    return train


def check_finite(info, epoch):
    """Stop at the first non-finite loss with a sentence, not a wall of nan metrics."""
    bad = [f"{name} = {np.asarray(v)}" for name, v in info.items() if not np.isfinite(np.asarray(v)).all()]
    if bad:
        raise FloatingPointError(
            f"{', '.join(bad)} at epoch {epoch}: lower the learning rate (lr), check "
            f"observations and goals for nan, or raise logsumexp_penalty")


PROGRESS = "critic {critic_loss:.2f} acc {critic_accuracy:.2f} | entropy {entropy:.2f} α {alpha:.3f}"


def progress_line(row, tail=PROGRESS):
    """One line per evaluation, short enough for a notebook's output area (~100 columns):
    epoch, env steps and steps per second, the success rate of the deterministic evaluation
    (eval) and of the training episodes (train), then the algorithm's own `tail` (a format
    string over the row's metrics; a metric not measured yet shows nan)."""
    get = lambda k: row.get(k, math.nan)
    names = [name for _, name, _, _ in string.Formatter().parse(tail) if name]
    return (f"epoch {int(row['epoch']):4d} | {int(row['env_steps']):7d} steps "
            f"{row['env_steps'] / row['wall_time']:5.0f}/s | eval {get('eval_success'):.2f} "
            f"train {get('train_success'):.2f} | " + tail.format(**{n: get(n) for n in names}))


# ----------------------------------------------------------------------------------------
# 9. Saving and loading parameters (.npz, one array per leaf, named by its path)
# ----------------------------------------------------------------------------------------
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
