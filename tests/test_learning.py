"""Learning tests: train ICRL for real (small, seeded) and check success against thresholds.

Budgets are in epochs, never seconds; benchmarks/grid.py reports the wall-clock figures.
"""
import math

import jax
import numpy as np
import pytest

from minicrl import icrl
from minicrl.envs import make_env


def train(**overrides):
    config = icrl.Config(**{"eval_every": 10, "verbose": False, **overrides})
    return icrl.make_train(config)(jax.random.PRNGKey(config.seed))


def evals(metrics):
    return np.array([v for v in metrics["eval_success"] if not math.isnan(v)])


def untrained_success(name):
    """The deterministic success of freshly initialised parameters: what learning must beat."""
    env = make_env(name)
    params = icrl.init_params(jax.random.PRNGKey(0), env.obs_dim, env.action_spec, env.goal_dim, icrl.Config())
    return icrl.evaluate(params, env, jax.random.PRNGKey(123), num_envs=256)


@pytest.mark.learning
@pytest.mark.parametrize("name, epochs, threshold", [
    ("grid:maze", 150, 0.9),       # one agent reaches the target cell
    pytest.param("grid:switches", 200, 0.85, marks=pytest.mark.optimised),  # two agents hold both switches
])
def test_goal_is_reached_without_reward(name, epochs, threshold):
    params, metrics = train(env=name, num_epochs=epochs)
    ev = evals(metrics)
    final = icrl.evaluate(params, make_env(name), jax.random.PRNGKey(123), num_envs=256)
    assert untrained_success(name) < 0.3, "the untrained policy already succeeds"
    assert max(final, ev[-1]) >= threshold and ev[-5:].mean() >= 0.75, (
        f"{name} success after {epochs} epochs: final {final:.2f}, last evaluations {ev[-5:]}")


def test_same_seed_same_result():
    runs = [train(env="grid:switches", num_epochs=6, min_replay=16, eval_every=3) for _ in range(2)]
    (p1, m1), (p2, m2) = runs
    for name in m1:
        if name != "wall_time":
            np.testing.assert_array_equal(m1[name], m2[name], err_msg=f"metric {name} differs")
    for a, b in zip(jax.tree.leaves(p1), jax.tree.leaves(p2)):
        np.testing.assert_array_equal(a, b)
    _, m3 = train(env="grid:switches", num_epochs=6, min_replay=16, eval_every=3, seed=1)
    assert m3["critic_loss"] != m1["critic_loss"], "another seed gave the very same losses"


def test_metrics_per_epoch():
    _, metrics = train(env="grid:maze", num_epochs=4, min_replay=16, eval_every=2, unroll_length=8)
    assert metrics["epoch"] == [1, 2, 3, 4]
    assert metrics["env_steps"] == [64 * 8 * e for e in (1, 2, 3, 4)]
    assert all(np.diff(metrics["wall_time"]) >= 0), "a chunk's epochs share its end time"
    assert math.isnan(metrics["critic_loss"][0]) and np.isfinite(metrics["critic_loss"][-1]), \
        "training must wait for min_replay rows, then report losses"
    assert math.isnan(metrics["eval_success"][0]) and not math.isnan(metrics["eval_success"][1])
    for name in ("critic_accuracy", "actor_loss", "entropy", "alpha", "train_success", "episodes"):
        assert name in metrics


def test_nan_loss_is_named():
    """The first update (epoch 2: one warm-up epoch fills min_replay) is inside a chunk of
    epochs 2-5; the error names it, not the chunk's end."""
    config = icrl.Config(env="grid:maze", num_epochs=5, min_replay=32, eval_every=5, verbose=False)
    nan_loss = lambda logits, kind, penalty: jax.numpy.nan * logits.sum()
    with pytest.raises(FloatingPointError, match="critic_loss") as error:
        icrl.make_train(config, loss_fn=nan_loss)(jax.random.PRNGKey(0))
    assert "at epoch 2:" in str(error.value), str(error.value)


def test_time_budget_stops_after_an_evaluated_epoch():
    _, metrics = train(env="grid:maze", num_epochs=1000, max_seconds=0.0, eval_every=50)
    assert metrics["epoch"] == [1], "a spent time budget ends training after the current chunk"
    assert not math.isnan(metrics["eval_success"][-1]), "the last epoch is always evaluated"


def test_time_budget_is_checked_between_chunks():
    """No warm-up (min_replay = unroll_length), so the first chunk is eval_every = 4 epochs:
    a spent budget overshoots by that chunk, never by more."""
    _, metrics = train(env="grid:maze", num_epochs=1000, max_seconds=0.0, eval_every=4, min_replay=16,
                       unroll_length=16)
    assert metrics["epoch"] == [1, 2, 3, 4]
    assert len(set(metrics["wall_time"])) == 1, "a chunk's epochs share its end time"
    assert np.isnan(metrics["eval_success"][:3]).all() and not math.isnan(metrics["eval_success"][-1])
