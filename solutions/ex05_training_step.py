"""Exercise 05, answered: the temperature's loss, one training step, and the multi-agent record.

The loop of Algorithm 1 stores what every agent saw and did with the goal the TEAM achieved,
then takes gradient steps on relabeled minibatches. One step trains three things from the same
parameters: the critic (InfoNCE), the actor (through the critic) and alpha (towards a target
entropy). Each loss must move only its own parameters.
"""
import jax
import jax.numpy as jnp
import optax

from minicrl import icrl


def alpha_loss(log_alpha, entropy, target_entropy):
    """SAC's temperature loss, a scalar: alpha * (H - target) with H a constant.

    Its gradient in log alpha is alpha * (H - target): descending it raises alpha when the
    policy's entropy H is below the target, and lowers it when H is above.
    """
    gap = jax.lax.stop_gradient(entropy - target_entropy)   # alpha's loss must not train the actor
    return jnp.exp(log_alpha) * gap


def update_step(state, batch, key, config, pieces):
    """One gradient step of critic, actor and alpha on one minibatch -> (new state, info).

    Every gradient is taken at the same parameters `state.params`: the actor is scored by the
    critic before this step's critic update, and alpha by the entropy of the actor before
    its update. info: critic_loss, critic_accuracy, actor_loss, entropy, alpha (scalars).
    """
    params = state.params
    critic = {"phi": params["phi"], "psi": params["psi"]}
    (c_loss, info), c_grads = jax.value_and_grad(icrl.critic_loss, has_aux=True)(
        critic, batch, config, pieces.loss_fn)
    (a_loss, entropy), a_grads = jax.value_and_grad(pieces.actor_loss, has_aux=True)(
        params["actor"], params, key, batch, config, pieces.head)
    al_grad = jax.grad(alpha_loss)(params["log_alpha"], entropy, pieces.target_entropy)
    grads = {"phi": c_grads["phi"], "psi": c_grads["psi"], "actor": a_grads, "log_alpha": al_grad}
    # One Adam over the whole dict: Adam is elementwise, so this is three optimisers in one.
    updates, opt_state = icrl.OPTIMIZER(config.lr).update(grads, state.opt_state, params)
    info = {**info, "actor_loss": a_loss, "entropy": entropy, "alpha": jnp.exp(params["log_alpha"])}
    return icrl.TrainState(optax.apply_updates(params, updates), opt_state), info


def record(obs, critic_action, mask, episode_id, m_g, columns=None):
    """One env step of N agents as N buffer rows -> icrl.Transition with leaves (E, N, ...).

    obs: (E, N, obs_dim), critic_action: (E, N, action_dim), mask: (E, N, n), episode_id: (E,).
    m_g maps one env's joint observation (N, obs_dim) to the team's goal (goal_dim,), or to one
    goal per agent (N, goal_dim). columns: the observation columns the networks see (None: all).
    """
    E, N = obs.shape[:2]
    goals = jax.vmap(m_g)(obs)                       # the whole observation: m_g sees everything
    if goals.ndim == 2:                              # (E, goal_dim): one goal for the team...
        goals = jnp.repeat(goals[:, None, :], N, axis=1)   # ...in every agent's row
    seen = obs if columns is None else obs[..., jnp.array(columns)]
    ids = jnp.repeat(episode_id[:, None], N, axis=1)
    return icrl.Transition(obs=seen, action=critic_action, mask=mask, goal=goals, episode_id=ids)
