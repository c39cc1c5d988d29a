"""Seeds trained together (icrl.train_seeds), evaluation compiled once, and the statistics
that comparisons over seeds report (minicrl.stats)."""
import math

import jax
import numpy as np
import pytest

from minicrl import icrl, runner, stats
from minicrl.envs import make_env

SMALL = dict(env="grid:switches", num_envs=16, unroll_length=8, min_replay=16, updates_per_epoch=4,
             batch_size=64, eval_envs=16, eval_every=4, verbose=False)


def test_seed_k_of_train_seeds_is_seed_k_alone():
    config = icrl.Config(num_epochs=20, **SMALL)
    keys = jax.random.split(jax.random.PRNGKey(7), 3)
    params, metrics = icrl.train_seeds(config, keys)
    assert metrics["critic_loss"].shape == (3, 20) and metrics["eval_success"].shape == (3, 20)
    assert jax.tree.leaves(params)[0].shape[0] == 3, "params carry a leading seed axis"
    for k in (0, 2):
        alone_params, alone = icrl.make_train(config)(keys[k])
        for name in ("critic_loss", "actor_loss", "entropy", "alpha", "train_success", "eval_success"):
            np.testing.assert_allclose(metrics[name][k], alone[name], atol=1e-5, err_msg=f"seed {k}, {name}")
        for a, b in zip(jax.tree.leaves(alone_params), jax.tree.leaves(params)):
            np.testing.assert_allclose(b[k], a, atol=1e-5)
    assert not np.allclose(metrics["critic_loss"][0, 5:], metrics["critic_loss"][1, 5:]), \
        "two seeds gave the same losses: the keys are not reaching the seeds"


def test_train_seeds_errors():
    from minicrl.envs.host import HostEnv
    config = icrl.Config(num_epochs=1, **{**SMALL, "env": "grid:maze"})
    with pytest.raises(ValueError, match="keys must be"):
        icrl.train_seeds(config, jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="JAX env"):
        icrl.train_seeds(config, jax.random.split(jax.random.PRNGKey(0), 2), HostEnv(make_env("grid:maze")))


def test_time_budget_and_progress_over_seeds(capsys):
    config = icrl.Config(num_epochs=1000, max_seconds=0.0, **{**SMALL, "verbose": True})
    _, metrics = icrl.train_seeds(config, jax.random.split(jax.random.PRNGKey(0), 2))
    assert metrics["epoch"].shape == (2, 1) and np.isfinite(metrics["eval_success"][:, -1]).all()
    assert "epoch    1" in capsys.readouterr().out


def test_second_evaluation_does_not_recompile():
    env, config = make_env("grid:maze"), icrl.Config(env="grid:maze")
    params = icrl.init_params(jax.random.PRNGKey(0), env.obs_dim, env.action_spec, env.goal_dim, config)
    first = icrl.evaluate(params, env, jax.random.PRNGKey(1), config, num_envs=8)
    compiled = runner.evaluation(env, config, 8, None)         # the cached one: policy unused
    size = compiled._cache_size()
    second = icrl.evaluate(params, env, jax.random.PRNGKey(1), config, num_envs=8)
    assert first == second
    assert runner.evaluation(env, config, 8, None) is compiled
    assert compiled._cache_size() == size == 1, "the second evaluation compiled again"
    icrl.evaluate(params, env, jax.random.PRNGKey(1), config, num_envs=16)   # a new size: its own
    assert runner.evaluation(env, config, 16, None) is not compiled


def test_final_score_is_the_mean_of_the_last_three_evaluations():
    assert stats.final_score([math.nan, 0.0, math.nan, 1.0, 0.5, 0.0]) == pytest.approx(0.5)
    np.testing.assert_allclose(stats.final_score([[1, 2, 3, 4], [math.nan, 0, 1, math.nan]]), [3, 0.5])


def test_probability_of_improvement():
    assert stats.probability_of_improvement([1, 2, 3], [0, 0, 0]) == (1.0, 1.0, 1.0)
    assert stats.probability_of_improvement([0.5, 0.5], [0.5, 0.5])[0] == 0.5, "ties count 1/2"
    p, lo, hi = stats.probability_of_improvement([0.9, 0.2, 0.6, 0.7], [0.1, 0.3, 0.5, 0.8])
    assert p == pytest.approx(11 / 16) and lo <= p <= hi and 0 <= lo < hi <= 1
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=6), rng.normal(size=5)
    p_xy, p_yx = stats.probability_of_improvement(x, y)[0], stats.probability_of_improvement(y, x)[0]
    assert p_xy + p_yx == pytest.approx(1.0), "P(X > Y) + P(Y > X) = 1 without ties"
    with pytest.raises(ValueError, match="non-empty 1-d"):
        stats.probability_of_improvement([], [1.0])
