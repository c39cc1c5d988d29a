"""Exercise 04, answered: Gumbel-softmax, the discrete action head and the actor loss.

The actor samples a discrete action, but the critic and the actor's gradient need a
differentiable action. Gumbel-softmax gives both: the argmax of (logits + Gumbel noise) is
an exact sample of softmax(logits), and softmax((logits + noise) / tau) is a soft, relaxed
version of the same sample (the paper's Appendix C).
"""
import jax
import jax.numpy as jnp

from minicrl import icrl


def gumbel_softmax(key, logits, tau=1.0):
    """Straight-through Gumbel-softmax. logits: (B, n) -> (hard, soft), both (B, n).

    soft: the relaxed sample softmax((logits + g) / tau), g ~ Gumbel(0, 1).
    hard: the one-hot of argmax(soft); its value is one-hot, its gradient is soft's.
    """
    # Gumbel(0, 1) noise by inverting its CDF exp(-exp(-x)); tiny keeps log(u) finite.
    u = jax.random.uniform(key, logits.shape, minval=jnp.finfo(jnp.float32).tiny, maxval=1.0)
    noise = -jnp.log(-jnp.log(u))
    soft = jax.nn.softmax((logits + noise) / tau, axis=-1)
    one_hot = jax.nn.one_hot(jnp.argmax(soft, axis=-1), logits.shape[-1])
    # Straight-through: forward pass = one_hot, backward pass = d soft.
    hard = soft + jax.lax.stop_gradient(one_hot - soft)
    return hard, soft


def discrete_head(key, out, mask, config, deterministic=False):
    """Actor output out (B, n) logits -> icrl.ActorOut(action (B,), critic_action (B, n), log_prob (B,)).

    mask (B, n) bool marks the valid actions ((B, 0) or None: all valid). The executed
    action is the argmax of the relaxed sample (of the logits when deterministic). The
    critic sees config.critic_action: "relaxed" (the soft sample), "softmax" (the
    noise-free probabilities) or "onehot" (the straight-through hard sample). log_prob is
    the exact E_pi[log pi] of the masked policy, which the entropy bonus needs.
    """
    if mask is not None and mask.shape[-1] > 0:
        # -1e9, not -inf: 0 * log(0) would be nan in the expectation below.
        out = jnp.where(mask, out, -1e9)
    hard, soft = gumbel_softmax(key, out, config.tau)
    probs = jax.nn.softmax(out, axis=-1)
    log_prob = jnp.sum(probs * jax.nn.log_softmax(out, axis=-1), axis=-1)
    if deterministic:
        action = jnp.argmax(out, axis=-1)
    else:
        action = jnp.argmax(hard, axis=-1)
    critic_action = {"relaxed": soft, "softmax": probs, "onehot": hard}[config.critic_action]
    return icrl.ActorOut(action=action, critic_action=critic_action, log_prob=log_prob)


def actor_loss(actor_params, params, key, batch, config, head):
    """E[alpha log pi(a | o, g) - f(o, a, g)] over a batch -> (loss, entropy), both scalars.

    actor_params: the actor MLP (differentiated); params: all parameters (critic, log_alpha);
    batch: icrl.Batch with obs (B, obs_dim), goal (B, goal_dim), mask (B, n). The action is
    sampled fresh from the actor; the critic scores its soft version critic_action.
    """
    logits = icrl.mlp(actor_params, jnp.concatenate([batch.obs, batch.goal], axis=-1))
    out = head(key, logits, batch.mask, config)
    # The critic's energy of the fresh action: the gradient reaches the actor through it.
    diff = icrl.phi(params, batch.obs, out.critic_action) - icrl.psi(params, batch.goal)
    f = -jnp.sqrt(jnp.sum(diff**2, axis=-1) + 1e-6)                # (B,)
    # alpha is tuned by its own loss; the actor takes it as a constant.
    alpha = jax.lax.stop_gradient(jnp.exp(params["log_alpha"]))
    loss = jnp.mean(alpha * out.log_prob - f)
    entropy = -jnp.mean(out.log_prob)
    return loss, entropy
