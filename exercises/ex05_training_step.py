"""Exercise 05: the temperature's loss, one training step, and the multi-agent record
(notebook ex05_training_step.ipynb; do it after exercise 04).

TASK. Algorithm 1 stores every agent's step with the goal the team achieved, then trains on
relabeled minibatches. Write
  1. alpha_loss(log_alpha, entropy, target_entropy): SAC's temperature loss, the scalar
     J(log alpha) = alpha * (H - H_target) with alpha = exp(log alpha) and the entropy gap held
     constant, so that dJ/d(log alpha) = alpha * (H - H_target) and nothing else gets a gradient;
  2. update_step(state, batch, key, config, pieces): one gradient step, on one minibatch, of
       the critic  (phi, psi):  icrl.critic_loss with pieces.loss_fn (returns (loss, info)),
       the actor   (actor):     pieces.actor_loss(actor_params, params, key, batch, config,
                                pieces.head) (returns (loss, entropy)),
       alpha       (log_alpha): your alpha_loss at that entropy and pieces.target_entropy,
     every gradient taken at the SAME parameters state.params, each loss differentiated with
     respect to its own parameters only, then ONE step of icrl.OPTIMIZER(config.lr) (Adam) on
     the whole parameter dict with state.opt_state. Return (icrl.TrainState(new params, new
     opt_state), info) with info = the critic's info plus actor_loss, entropy and alpha (the
     alpha the step started from);
  3. record(obs, critic_action, mask, episode_id, m_g, columns): one env step of E envs with N
     agents each, as N buffer rows per env: each agent's own observation (only the `columns`
     the networks see; None: all), its critic action and its mask, the env's episode id, and
     in every row the goal achieved by the TEAM, m_g of the env's whole joint observation. A
     per-agent goal map returns (N, goal_dim) instead of (goal_dim,): then each agent keeps its
     own row's goal.
All three must run under jax.jit.

Conventions of the oracle (minicrl/icrl.py), which the grader compares you with:
  * params is a dict {"phi", "psi", "actor", "log_alpha"}; the critic's loss takes only
    {"phi": ..., "psi": ...}; the actor's loss takes the actor's layers as its first argument;
  * the info dict's keys: critic_loss, critic_accuracy, actor_loss, entropy, alpha;
  * record returns icrl.Transition(obs, action, mask, goal, episode_id), leaves (E, N, ...).
Grade with:  make grade
"""
import jax
import jax.numpy as jnp
import optax

from minicrl import icrl


def alpha_loss(log_alpha, entropy, target_entropy):
    """log_alpha: a scalar; entropy: a scalar, the policy's entropy estimate; target_entropy:
    a float -> the scalar loss whose gradient in log_alpha steers the entropy to its target."""
    raise NotImplementedError(
        "alpha_loss: write alpha times the gap between the entropy and its target, with the gap "
        "held constant so that only log_alpha is trained. Tier-1 and tier-2 hints: notebook "
        "ex05_training_step.ipynb, part 1")


def update_step(state, batch, key, config, pieces):
    """state: icrl.TrainState(params, opt_state); batch: icrl.Batch with leaves (B, ...);
    pieces: icrl.Pieces -> (icrl.TrainState, info dict of scalars)."""
    raise NotImplementedError(
        "update_step: take the three losses' gradients at the same parameters, each with respect "
        "to its own part of the dict, gather them in one dict shaped like params, and apply one "
        "Adam step. Hints: notebook ex05_training_step.ipynb, part 2")


def record(obs, critic_action, mask, episode_id, m_g, columns=None):
    """obs: (E, N, obs_dim), critic_action: (E, N, action_dim), mask: (E, N, n), episode_id: (E,)
    -> icrl.Transition with leaves (E, N, ...)."""
    raise NotImplementedError(
        "record: the team's goal comes from each env's whole joint observation and goes into every "
        "agent's row; the stored observation is the part the networks see. Hints: notebook "
        "ex05_training_step.ipynb, part 3")
