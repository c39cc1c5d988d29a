"""The baselines (minicrl/ppo.py) are a correct PPO: GAE against a plain loop, the clipped
objective's gradient on both sides of the clip, masks, learning on a dense reward,
determinism, seeds vmapped, host envs, and errors that say what is wrong.

    JAX_PLATFORMS=cpu .venv/bin/python -m pytest tests/test_ppo.py -q
"""
from __future__ import annotations

from collections import deque
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from minicrl import icrl, ppo
from minicrl.envs import ActionSpec, make_env
from test_continuous import PointReach   # a continuous JAX env (tests/ is on sys.path)
from minicrl.envs.host import HostEnv    # the maze behind a numpy, batched interface

GAE = jax.jit(ppo.compute_gae, static_argnums=(4, 5))
TINY = dict(num_envs=8, unroll_length=8, num_minibatches=2, update_epochs=2, eval_envs=8,
            eval_every=2, verbose=False)


@functools.lru_cache(maxsize=None)
def maze_setup():
    """IPPO's setup on the maze at the tiny config, shared by tests (compiling is the cost)."""
    config = ppo.Config(env="grid:maze", num_epochs=2, **TINY)
    return ppo.make_setup(config, make_env("grid:maze"), "ippo"), config


def gae_loop(rewards, values, dones, last_value, gamma, lam):
    """The textbook recursion, one column and one step at a time."""
    T, B = rewards.shape
    advantages = np.zeros((T, B))
    for b in range(B):
        running = 0.0
        for t in reversed(range(T)):
            next_value = last_value[b] if t == T - 1 else values[t + 1, b]
            live = 1.0 - float(dones[t, b])
            delta = rewards[t, b] + gamma * live * next_value - values[t, b]
            running = delta + gamma * lam * live * running
            advantages[t, b] = running
    return advantages, advantages + values


@pytest.mark.parametrize("seed", range(4))
def test_compute_gae_matches_a_plain_loop(seed):
    rng = np.random.default_rng(seed)
    T, B = 9, 6
    rewards, values = rng.normal(size=(T, B)), rng.normal(size=(T, B))
    dones = rng.random((T, B)) < 0.25
    dones[-1, :2] = True                 # episode ends at the window's edge: last_value unused
    dones[0, 2] = True                   # ... and at its start
    dones[:, 3] = False                  # one column never ends: bootstrapped from last_value
    last_value = rng.normal(size=B)
    gamma, lam = float(rng.uniform(0.8, 0.99)), float(rng.uniform(0.5, 1.0))
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    want_adv, want_ret = gae_loop(rewards, values, dones, last_value, gamma, lam)
    for d in (dones, dones.astype(np.float32)):          # bool or float dones
        adv, ret = GAE(f32(rewards), f32(values), jnp.asarray(d), f32(last_value), gamma, lam)
        np.testing.assert_allclose(adv, want_adv, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(ret, want_ret, rtol=1e-5, atol=1e-5)
    # At a done step nothing flows back from later steps, last_value included.
    other = GAE(f32(rewards), f32(values), jnp.asarray(dones), f32(last_value + 100.0), gamma, lam)[0]
    np.testing.assert_allclose(other[:, :2], adv[:, :2], atol=1e-5)
    assert not np.allclose(other[:, 3], adv[:, 3])


def test_compute_gae_names_a_bad_shape():
    with pytest.raises(ValueError, match="dones"):
        ppo.compute_gae(jnp.zeros((4, 3)), jnp.zeros((4, 3)), jnp.zeros((4, 2)), jnp.zeros(3), 0.9, 0.9)


# ---- the clipped objective: gradient on both sides of the clip -------------------------
CLIP_CONFIG = ppo.Config(vf_coef=0.0, ent_coef=0.0, clip_eps=0.2)


@jax.jit
def clip_grads(params, batch, advantage):
    """d loss / d params, and d ratio / d params with ratio = pi / pi_old of the one row."""
    g_star = jnp.zeros(2)
    loss = lambda p: ppo.ppo_loss(p, batch, advantage, jnp.zeros(1), g_star, CLIP_CONFIG, "discrete")[0]

    def ratio(p):
        out = icrl.mlp(p["actor"], ppo.with_goal(batch.obs, g_star))
        return jnp.exp(ppo.log_prob_entropy(out, batch.action, batch.mask, "discrete")[0] - batch.log_prob)[0]

    return jax.grad(loss)(params), jax.grad(ratio)(params), ratio(params)


@pytest.mark.parametrize("shift, advantage, clipped", [
    (-0.5, +1.0, True),    # ratio e^0.5 > 1 + eps, A > 0: clipped, no gradient
    (+0.5, -1.0, True),    # ratio e^-0.5 < 1 - eps, A < 0: clipped
    (-0.5, -1.0, False),   # ratio > 1 + eps but A < 0: the unclipped term is the min
    (+0.5, +1.0, False),   # ratio < 1 - eps but A > 0
    (0.0, +1.0, False),    # inside the clip
    (0.0, -2.0, False),
])
def test_clipped_objective_gradient(shift, advantage, clipped):
    spec = ActionSpec("discrete", 3)
    params = ppo.init_params(jax.random.PRNGKey(1), 4, spec, 2, 4, ppo.Config(hidden=(8,)))
    params["actor"][-1]["w"] = params["actor"][-1]["w"] * 100   # a policy far from uniform
    obs = jax.random.normal(jax.random.PRNGKey(2), (1, 4))
    out = icrl.mlp(params["actor"], ppo.with_goal(obs, jnp.zeros(2)))
    action = jnp.array([1])
    log_prob = ppo.log_prob_entropy(out, action, jnp.ones((1, 0), bool), "discrete")[0]
    batch = ppo.Transition(obs, obs, jnp.ones((1, 0), bool), action, log_prob + shift, jnp.zeros(1),
                           jnp.zeros(1), jnp.zeros(1, bool))
    g_loss, g_ratio, ratio = clip_grads(params, batch, jnp.array([advantage]))
    assert abs(float(ratio) - math.exp(-shift)) < 1e-4
    grad_norm = sum(float(jnp.abs(g).sum()) for g in jax.tree.leaves(g_ratio["actor"]))
    assert grad_norm > 1e-3, "the test needs a ratio that depends on the parameters"
    for got, dr in zip(jax.tree.leaves(g_loss), jax.tree.leaves(g_ratio)):
        # loss = -objective: the objective's gradient is 0 (clipped) or A * d ratio
        want = np.zeros_like(dr) if clipped else -advantage * np.asarray(dr)
        np.testing.assert_allclose(got, want, atol=1e-6)


# ---- action heads ----------------------------------------------------------------------
def test_masked_actions_are_never_taken():
    k_logits, k_mask, k_act = jax.random.split(jax.random.PRNGKey(0), 3)
    mask = jax.random.bernoulli(k_mask, 0.5, (4000, 5)).at[:, 0].set(True)   # one valid at least
    logits = jax.random.normal(k_logits, (4000, 5)) + 8.0 * ~mask            # masked ones look best
    for deterministic in (False, True):
        out = jax.jit(ppo.categorical_head, static_argnums=(3, 4))(k_act, logits, mask, ppo.Config(), deterministic)
        assert bool(jnp.all(jnp.take_along_axis(mask, out.action[:, None], 1))), "a masked action was taken"
        assert bool(jnp.all(jnp.isfinite(out.log_prob)))
    # and in the loop: walls are masked in the maze, and no collected action walks into one
    setup, _ = maze_setup()
    carry = ppo.init_run(setup, jax.random.PRNGKey(3))
    _, traj, _, _ = jax.jit(functools.partial(ppo.collect, setup))(carry.state.params, carry.envs, jax.random.PRNGKey(4))
    assert not bool(traj.mask.all()), "the test needs some masked moves"
    assert bool(jnp.all(jnp.take_along_axis(traj.mask, traj.action[..., None], -1)))


def test_categorical_log_prob_and_entropy():
    logits = jax.random.normal(jax.random.PRNGKey(0), (6, 5))
    mask = jnp.ones((6, 5), bool).at[:, 3].set(False)
    action = jnp.array([0, 1, 2, 4, 0, 1])
    log_prob, entropy = ppo.log_prob_entropy(logits, action, mask, "discrete")
    p = np.exp(np.where(mask, logits, -np.inf))
    p /= p.sum(1, keepdims=True)
    np.testing.assert_allclose(log_prob, np.log(p[np.arange(6), action]), rtol=1e-5)
    np.testing.assert_allclose(entropy, -np.sum(np.where(p > 0, p * np.log(np.where(p > 0, p, 1)), 0), 1),
                               rtol=1e-5)


def test_gaussian_head_clips_and_scores_its_sample():
    out = jnp.concatenate([2.0 * jax.random.normal(jax.random.PRNGKey(0), (500, 2)),
                           jnp.full((500, 2), -0.5)], axis=1)
    sample = ppo.gaussian_head(jax.random.PRNGKey(1), out, None, ppo.Config())
    assert float(jnp.abs(sample.action).max()) <= 1.0 and float(jnp.abs(sample.critic_action).max()) > 1.0
    np.testing.assert_array_equal(sample.action, jnp.clip(sample.critic_action, -1, 1))
    mean, std = np.asarray(out[:, :2]), math.exp(-0.5)
    want = (-0.5 * ((np.asarray(sample.critic_action) - mean) / std) ** 2 - math.log(std)
            - 0.5 * math.log(2 * math.pi)).sum(1)
    np.testing.assert_allclose(sample.log_prob, want, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(ppo.gaussian_head(None, out, None, ppo.Config(), True).action,
                               np.clip(mean, -1, 1))


# ---- the world state and the sparse reward of the grids --------------------------------
def test_grid_world_state_and_goal_reached():
    env = make_env("grid:switches")
    obs, state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    ws = jax.jit(env.world_state)(state)
    cells = env.num_cells
    assert ws.shape == (2, 2 * cells + 2)
    for i in range(2):
        assert int(jnp.argmax(ws[i, i * cells:(i + 1) * cells])) == int(env.cell_index(state.pos[i]))
        np.testing.assert_array_equal(ws[i, -2:], np.eye(2)[i])
    np.testing.assert_array_equal(ws[0, :-2], ws[1, :-2])   # the global part is the same for all
    _, _, _, info = jax.jit(env.step)(jax.random.PRNGKey(1), state, jnp.zeros(2, jnp.int32))
    assert set(info) >= {"success", "goal_reached"}


# ---- learning and bookkeeping ----------------------------------------------------------
def bfs_distances(env):
    """Steps from every free cell to the nearest target, (H*W,) (walls: 0)."""
    H, W = env.shape
    dist = np.full(H * W, -1)
    queue = deque(map(tuple, env.targets))
    for r, c in queue:
        dist[r * W + c] = 0
    while queue:
        r, c = queue.popleft()
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            if not env.walls[r + dr, c + dc] and dist[(r + dr) * W + c + dc] < 0:
                dist[(r + dr) * W + c + dc] = dist[r * W + c] + 1
                queue.append((r + dr, c + dc))
    return np.maximum(dist, 0).astype(np.float32)


@pytest.mark.learning
def test_ippo_learns_a_dense_reward():
    """Reward = how much closer (BFS steps) the agent got to the target, 1 at a success."""
    env = make_env("grid:maze")
    dist = jnp.asarray(bfs_distances(env))
    assert float(dist.max()) == 16.0
    to_go = lambda obs: dist[jnp.argmax(obs[:, 0, : env.num_cells], axis=-1)]     # (E,)

    def closer(obs, next_obs, done, info):   # next_obs at a done step is a reset's: use success
        return jnp.where(done, info["success"].astype(jnp.float32), to_go(obs) - to_go(next_obs))

    config = ppo.Config(env="grid:maze", num_epochs=12, eval_every=12, verbose=False)  # ~0.9 by 4-6
    untrained = ppo.init_params(jax.random.PRNGKey(0), env.obs_dim, env.action_spec, env.goal_dim,
                                env.obs_dim, config)
    params, metrics = ppo.make_train(config, env, reward_fn=closer)(jax.random.PRNGKey(0))
    before = ppo.evaluate(untrained, env, jax.random.PRNGKey(7), config, num_envs=256)
    after = ppo.evaluate(params, env, jax.random.PRNGKey(7), config, num_envs=256)
    print(f"dense-reward IPPO on the maze: untrained {before:.2f}, trained {after:.2f}")
    assert before < 0.3 and after >= 0.9, f"untrained {before:.2f}, trained {after:.2f}"


def train(algo="ippo", seed=0, env=None, reward_fn=None, **overrides):
    config = ppo.Config(**{"env": "grid:switches", "num_epochs": 4, **TINY, **overrides})
    return ppo.make_train(config, env, algo, reward_fn)(jax.random.PRNGKey(seed))


def test_same_seed_same_metrics():
    train_fn = ppo.make_train(ppo.Config(env="grid:switches", num_epochs=4, **TINY))  # compiled once
    (p1, m1), (p2, m2) = train_fn(jax.random.PRNGKey(0)), train_fn(jax.random.PRNGKey(0))
    assert m1["epoch"] == [1, 2, 3, 4] and m1["env_steps"] == [64, 128, 192, 256], "env steps, not agent steps"
    for name in ("episodes", "train_success", "eval_success", "policy_loss", "value_loss", "entropy",
                 "approx_kl", "clip_fraction", "wall_time"):
        assert name in m1, name
    for name in m1:
        if name != "wall_time":
            np.testing.assert_array_equal(m1[name], m2[name], err_msg=f"metric {name} differs")
    for a, b in zip(jax.tree.leaves(p1), jax.tree.leaves(p2)):
        np.testing.assert_array_equal(a, b)
    assert train_fn(jax.random.PRNGKey(1))[1]["value_loss"] != m1["value_loss"], "another seed, the same losses"
    env = make_env("grid:switches")
    assert p1["critic"][0]["w"].shape[0] == env.obs_dim + env.goal_dim, "V(o_i, g*)"


def test_train_seeds_matches_each_seed_alone():
    """MAPPO here: its critic sees the world state."""
    config = ppo.Config(env="grid:switches", num_epochs=2, **TINY)
    keys = jax.random.split(jax.random.PRNGKey(5), 2)
    params, metrics = ppo.train_seeds(config, keys, algo="mappo")
    env = make_env("grid:switches")
    assert params["critic"][0]["w"].shape[1:] == (2 * env.num_cells + 2 + env.goal_dim, 128), "V(s_i, g*)"
    assert metrics["eval_success"].shape == (2, 2) and metrics["env_steps"].shape == (2, 2)
    train_fn = ppo.make_train(config, algo="mappo")
    for k in range(2):
        alone_params, alone = train_fn(keys[k])
        for name in alone:
            if name != "wall_time":
                np.testing.assert_allclose(metrics[name][k], alone[name], rtol=1e-4, atol=1e-6, err_msg=name)
        for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(alone_params)):
            np.testing.assert_allclose(a[k], b, rtol=1e-4, atol=1e-5)


def test_host_env_trains_like_the_jax_env():
    _, config = maze_setup()
    _, host = ppo.make_train(config, HostEnv(make_env("grid:maze")))(jax.random.PRNGKey(0))
    _, native = ppo.make_train(config, make_env("grid:maze"))(jax.random.PRNGKey(0))
    for name in ("episodes", "train_success", "policy_loss", "value_loss", "entropy", "eval_success"):
        np.testing.assert_allclose(host[name], native[name], rtol=1e-4, err_msg=name)


def test_continuous_actions_run_through_the_loop():
    env = PointReach()
    center = lambda obs: -jnp.linalg.norm(obs[:, 0] - env.g_star, axis=-1)
    reward = lambda obs, next_obs, done, info: jnp.where(done, 0.0, center(next_obs) - center(obs))
    params, metrics = train(env=env, reward_fn=reward, num_epochs=2)
    assert params["actor"][-1]["w"].shape[-1] == 4, "mean and log std of 2 action dimensions"
    assert np.isfinite(metrics["policy_loss"]).all() and 0 <= metrics["eval_success"][-1] <= 1


# ---- errors that say what is wrong -----------------------------------------------------
class NoGoalReached:
    """The maze without info['goal_reached']."""
    def __init__(self):
        self.env = make_env("grid:maze")
        for name in ("num_agents", "obs_dim", "action_spec", "goal_dim", "g_star", "episode_limit",
                     "m_g", "is_jax", "reset", "action_mask"):
            setattr(self, name, getattr(self.env, name))

    def step(self, key, state, actions):
        obs, state, done, info = self.env.step(key, state, actions)
        return obs, state, done, {"success": info["success"]}


@pytest.mark.parametrize("make, words", [
    (lambda: train("appo"), ["algo", "ippo", "mappo"]),
    (lambda: train("mappo", env=HostEnv(make_env("grid:maze"))), ["mappo", "world_state"]),
    (lambda: ppo.train_seeds(ppo.Config(**TINY), jnp.zeros((2, 2), jnp.uint32), env=HostEnv(make_env("grid:maze"))),
     ["train_seeds", "JAX"]),
    (lambda: train(reward_fn=lambda o, n, d, i: jnp.zeros(o.shape[:2])), ["reward_fn", "(8,)"]),
    (lambda: train(env=NoGoalReached()), ["goal_reached", "reward_fn"]),
    (lambda: train(num_minibatches=3), ["num_minibatches"]),
    (lambda: train(clip_eps=0.0), ["clip_eps"]),
    (lambda: train(gae_lambda=1.5), ["gae_lambda"]),
])
def test_bad_input_is_named(make, words):
    with pytest.raises(ValueError) as error:
        make()
    for word in words:
        assert word in str(error.value), str(error.value)
