"""IGCBC: independent goal-conditioned behaviour cloning, the paper's simplest alternative to ICRL.

The same loop, data and relabeled goals as ICRL (`icrl.make_train`), with one piece
swapped: the actor no longer maximises the critic, it imitates the action that was taken,
given the goal that was reached later (hindsight: "what you did is how to reach where you
got"). Plug it into the actor slot:

    icrl.make_train(config, actor_loss=igcbc.bc_actor_loss)

The critic and alpha are still trained by the loop (their losses do not depend on the
actor) but the actor never reads them. The paper's comparison on 2s3z at 8M steps: ICRL
0.82, IGCBC 0.38 win rate. A module of its own, not part of relabeling.py: relabeling
decides *which* goal is the positive; this decides *what the actor learns from it*.

What the buffer stores as the action (`icrl.Batch.action`) decides the likelihood:
  - discrete actions: the critic's view of the sampled action. Under the default
    critic_action="relaxed" that is the relaxed Gumbel-softmax sample, and the executed action
    is exactly its argmax (`icrl.discrete_head`); under "onehot" it is the executed one-hot.
    So the stored action's argmax *is* the executed action, and the likelihood is the
    categorical one: cross-entropy of the (masked) logits against that one-hot. Fitting the
    soft vector itself would clone the Gumbel noise, not the choice. Under "softmax" the
    buffer holds the policy's probabilities, from which the executed action cannot be
    recovered: that raises an error.
  - continuous actions: the executed a = tanh(u) itself; its log-density under the
    tanh-squashed Gaussian is log N(atanh a; mean, std) - sum log(1 - a^2)
    (`gaussian.tanh_gaussian_log_prob`, the actor head's own).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from minicrl import gaussian, icrl


def discrete_log_likelihood(log_pi, stored_action):
    """log pi(a | o, g) of the executed actions. log_pi: (B, n) the policy's masked log
    probabilities, stored_action: (B, n) soft or one-hot (its argmax is the executed action) -> (B,)."""
    taken = jax.nn.one_hot(jnp.argmax(stored_action, axis=-1), log_pi.shape[-1])
    return (taken * log_pi).sum(-1)


def tanh_gaussian_log_likelihood(out, stored_action):
    """log-density of the executed a = tanh(u) under the actor's tanh-squashed Gaussian.
    out: (B, 2 dim) mean and log std (as `icrl.tanh_gaussian_head` reads them), stored_action:
    (B, dim) in (-1, 1) -> (B,). Actions are clipped inside (-1, 1) so that atanh stays finite."""
    mean, log_std = gaussian.gaussian_params(out)
    u = jnp.arctanh(jnp.clip(stored_action, -1.0 + 1e-6, 1.0 - 1e-6))
    return gaussian.tanh_gaussian_log_prob(u, mean, log_std)


def bc_actor_loss(actor_params, params, key, batch: icrl.Batch, config: icrl.Config, head):
    """-mean_i log pi(a_i | o_i, g_i) over the relabeled batch -> (loss, entropy), scalars.

    The signature of `icrl.actor_loss`, so it fills the same slot. key and the critic in
    params are unused: no action is sampled and no critic is read. entropy (for the alpha
    loss and the progress line) is the policy's: exact for discrete actions, that of the
    Gaussian before the tanh for continuous ones.
    """
    out = icrl.mlp(actor_params, jnp.concatenate([batch.obs, batch.goal], axis=-1))   # (B, n) or (B, 2 dim)
    action_dim = batch.action.shape[-1]
    if out.shape[-1] == action_dim:                                                 # discrete
        if config.critic_action == "softmax":
            raise ValueError("bc_actor_loss needs the executed action, but with critic_action='softmax' "
                             "the buffer stores the policy's probabilities; use 'relaxed' or 'onehot'")
        log_pi = jax.nn.log_softmax(icrl.mask_logits(out, batch.mask), axis=-1)   # once, for both
        logp = discrete_log_likelihood(log_pi, batch.action)
        entropy = -(jnp.exp(log_pi) * log_pi).sum(-1).mean()
    elif out.shape[-1] == 2 * action_dim:                                           # continuous
        logp = tanh_gaussian_log_likelihood(out, batch.action)
        entropy = gaussian.gaussian_entropy(gaussian.gaussian_params(out)[1]).mean()
    else:
        raise ValueError(f"the actor outputs {out.shape[-1]} numbers for actions of size {action_dim}: "
                         f"expected {action_dim} logits (discrete) or {2 * action_dim} (continuous)")
    return -jnp.mean(logp), entropy
