"""Exercise 04: Gumbel-softmax, the discrete action head and the actor loss
(notebook ex04_soft_actions.ipynb).

TASK. The actor picks one of n discrete actions, but the critic f(o, a, g) and the actor's
gradient need a differentiable action. Write
  1. gumbel_softmax(key, logits, tau): soft = softmax((logits + g) / tau) with g ~ Gumbel(0, 1)
     (the relaxed sample) and hard = the one-hot of argmax(soft), with the VALUE of the one-hot
     and the GRADIENT of soft (straight-through: soft + stop_gradient(one_hot - soft));
  2. discrete_head(key, out, mask, config, deterministic): mask invalid actions (logit -1e9,
     not -inf), sample with your gumbel_softmax at tau = config.tau, execute the argmax of
     the relaxed sample (of the logits when deterministic), and give the critic
     config.critic_action: "relaxed" (soft), "softmax" (softmax of the masked logits) or
     "onehot" (hard, straight-through);
  3. actor_loss(actor_params, params, key, batch, config, head): sample a fresh action with
     the actor and `head`, and return (mean(alpha * log_prob - f(o, critic_action, g)),
     entropy = -mean(log_prob)).
All three must run under jax.jit.

Conventions of the oracle (minicrl/icrl.py), which the grader compares you with:
  * log_prob is the exact E_pi[log pi] = sum_a pi(a) log pi(a) of the masked policy (not the
    log-probability of the sampled action): a lower-variance entropy estimate.
  * a fully masked row (no valid action) must still give finite outputs (any action).
  * the critic is f(o, a, g) = -sqrt(||icrl.phi(params, o, a) - icrl.psi(params, g)||^2 + 1e-6),
    the actor's output is icrl.mlp(actor_params, concat([obs, goal], -1)), and the head is
    called as head(key, that output, batch.mask, config) with the key you were given;
  * alpha = exp(params["log_alpha"]) is a constant for the actor (jax.lax.stop_gradient).
The grader checks distributions (chi-square and KS tests), so any correct use of jax.random
passes. Grade with:  make grade
"""
import jax
import jax.numpy as jnp

from minicrl import icrl


def gumbel_softmax(key, logits, tau=1.0):
    """Straight-through Gumbel-softmax. logits: (B, n) -> (hard, soft), both (B, n)."""
    raise NotImplementedError(
        "gumbel_softmax: add Gumbel(0, 1) noise to the logits and take the softmax at temperature "
        "tau for soft; hard has the value of the one-hot of soft's largest entry and the gradient "
        "of soft (straight-through). Hints: notebook ex04_soft_actions.ipynb, part 1")


def discrete_head(key, out, mask, config, deterministic=False):
    """Logits out (B, n), mask (B, n) bool (or (B, 0) / None: no mask) -> icrl.ActorOut with
    action (B,) ints, critic_action (B, n) floats, log_prob (B,) = E_pi[log pi] per row."""
    raise NotImplementedError(
        "discrete_head: mask the invalid actions' logits, sample with your gumbel_softmax, "
        "execute an argmax, give the critic the form of the action that config.critic_action "
        "names, and compute the expected log-probability of the masked policy exactly. Hints: "
        "notebook ex04_soft_actions.ipynb, part 2")


def actor_loss(actor_params, params, key, batch, config, head):
    """(loss, entropy), two scalars. actor_params: the actor MLP (what is differentiated);
    params: all parameters (phi, psi, log_alpha); batch: icrl.Batch with obs (B, obs_dim),
    goal (B, goal_dim), mask (B, n); head: the action head, e.g. discrete_head."""
    raise NotImplementedError(
        "actor_loss: sample a fresh action with the actor and the head, let the critic score it "
        "against the batch's goal, and return the batch mean of alpha (a constant) times log_prob "
        "minus that score, with minus the mean log_prob as the entropy. Hints: notebook "
        "ex04_soft_actions.ipynb, part 3")
