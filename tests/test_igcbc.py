"""IGCBC (minicrl/igcbc.py): the likelihoods against references, no critic in the actor's
loss, a clear error where the executed action is not stored, and learning on a grid."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from minicrl import icrl, igcbc
from minicrl.envs import ActionSpec, make_env

LOSS = jax.jit(igcbc.bc_actor_loss, static_argnums=(4, 5))
ACT = jax.jit(icrl.act, static_argnums=(5, 6))


def batch_and_params(seed, spec, obs_dim=6, goal_dim=3, B=32, mask=True):
    """Random parameters and a batch whose stored actions come from the actor's own head."""
    config = icrl.Config(hidden=(16, 16))
    k = jax.random.split(jax.random.PRNGKey(seed), 4)
    params = icrl.init_params(k[0], obs_dim, spec, goal_dim, config)
    obs, goal = jax.random.normal(k[1], (B, obs_dim)), jax.random.normal(k[2], (B, goal_dim))
    m = (jax.random.uniform(k[3], (B, spec.size)) < 0.7).at[:, 0].set(True) if mask and spec.kind == "discrete" \
        else jnp.zeros((B, 0), bool)
    head = icrl.default_head(spec)
    out = ACT(params, k[3], obs, goal, m, config, head)
    return params, icrl.Batch(obs, out.critic_action, m, goal), out, config, head


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_discrete_likelihood_is_the_categorical_one_of_the_executed_action(seed):
    spec = ActionSpec("discrete", 5)
    params, batch, out, config, head = batch_and_params(seed, spec)
    loss, entropy = LOSS(params["actor"], params, jax.random.PRNGKey(9), batch, config, head)
    logits = np.asarray(icrl.mlp(params["actor"], jnp.concatenate([batch.obs, batch.goal], -1)), np.float64)
    logits = np.where(np.asarray(batch.mask), logits, -np.inf)
    log_pi = logits - np.log(np.exp(logits - logits.max(1, keepdims=True)).sum(1, keepdims=True)) - logits.max(1, keepdims=True)
    executed = np.asarray(out.action)                       # argmax of the stored relaxed sample
    assert np.all(np.asarray(batch.mask)[np.arange(len(executed)), executed]), "executed an invalid action"
    np.testing.assert_allclose(loss, -log_pi[np.arange(len(executed)), executed].mean(), rtol=1e-4)
    p = np.exp(log_pi)
    plogp = np.where(p > 0, p * np.where(p > 0, log_pi, 0.0), 0.0)
    np.testing.assert_allclose(entropy, -plogp.sum(1).mean(), rtol=1e-4)


@pytest.mark.parametrize("seed", [0, 1])
def test_continuous_likelihood_is_the_heads_log_prob(seed):
    spec = ActionSpec("continuous", 2)
    params, batch, out, config, head = batch_and_params(seed, spec)
    raw = icrl.mlp(params["actor"], jnp.concatenate([batch.obs, batch.goal], -1))
    mine = igcbc.tanh_gaussian_log_likelihood(raw, batch.action)        # (B,)
    inside = np.all(np.abs(np.asarray(batch.action)) < 0.999, axis=1)   # away from atanh's clip
    assert inside.sum() > 10
    np.testing.assert_allclose(np.asarray(mine)[inside], np.asarray(out.log_prob)[inside], rtol=1e-3, atol=1e-3)
    loss, _ = LOSS(params["actor"], params, jax.random.PRNGKey(9), batch, config, head)
    assert np.isfinite(loss)


def test_the_actor_loss_reads_no_critic_and_samples_nothing():
    spec = ActionSpec("discrete", 5)
    params, batch, _, config, head = batch_and_params(0, spec)
    base = LOSS(params["actor"], params, jax.random.PRNGKey(1), batch, config, head)[0]
    other = {**params, "phi": jax.tree.map(lambda x: x + 1.0, params["phi"]),
             "psi": jax.tree.map(lambda x: x * 2.0, params["psi"]), "log_alpha": jnp.ones(())}
    again = LOSS(params["actor"], other, jax.random.PRNGKey(2), batch, config, head)[0]
    assert float(base) == float(again), "the BC loss changed with the critic, alpha or the key"


def test_softmax_critic_actions_are_refused():
    spec = ActionSpec("discrete", 5)
    params, batch, _, config, head = batch_and_params(0, spec)
    with pytest.raises(ValueError, match="critic_action"):
        igcbc.bc_actor_loss(params["actor"], params, jax.random.PRNGKey(0), batch,
                            icrl.Config(hidden=(16, 16), critic_action="softmax"), head)


@pytest.mark.learning
def test_igcbc_learns_the_maze_above_untrained():
    env = make_env("grid:maze")
    config = icrl.Config(env="grid:maze", num_epochs=40, hidden=(64, 64), eval_every=10, verbose=False)
    params, metrics = icrl.make_train(config, env, actor_loss=igcbc.bc_actor_loss)(jax.random.PRNGKey(0))
    untrained = icrl.init_params(jax.random.PRNGKey(0), env.obs_dim, env.action_spec, env.goal_dim, config)
    before = icrl.evaluate(untrained, env, jax.random.PRNGKey(123), config, num_envs=256)
    after = icrl.evaluate(params, env, jax.random.PRNGKey(123), config, num_envs=256)
    evals = [v for v in metrics["eval_success"] if not math.isnan(v)]
    assert before < 0.05, f"the untrained policy already succeeds ({before:.2f})"
    assert after >= 0.1 and np.mean(evals[-2:]) >= 0.1, (
        f"IGCBC after 40 epochs: final {after:.2f} (untrained {before:.2f}), evaluations {evals}")
