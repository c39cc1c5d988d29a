"""Tag on pymunk: physics, partial observation, the goal map, tag counting, the interface,
and that ICRL learns to tag (tag:tiny) with no reward."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from minicrl import icrl
from minicrl.envs import make_env, tag


def random_rollout(env, num_envs, steps, seed=0, one_space=True):
    """Observations (steps, E, N, obs_dim), positions (steps, E, M, 2), tags (steps, E)."""
    world = tag.TagWorld(env, num_envs, one_space)
    obs, state = world.reset(jax.random.PRNGKey(seed))
    rng = np.random.default_rng(seed)
    out = []
    for t in range(steps):
        actions = rng.choice([-1.0, 1.0], (num_envs, env.num_agents, 2))   # bang-bang: fastest bodies
        obs, state, done, info = world.step(jax.random.fold_in(jax.random.PRNGKey(seed), t), state, actions)
        out.append((obs, state.pos, info["tags"]))
    return [np.stack(x) for x in zip(*out)]


def hand_placed(env, pos, vel=None):
    """The observation of one arena with bodies at `pos` (M, 2): (1, N, obs_dim)."""
    pos = np.asarray(pos, float)[None]
    return tag.observe(env, pos, np.zeros_like(pos) if vel is None else np.asarray(vel, float)[None])


def test_same_seed_same_rollout():
    env = make_env("tag:3")
    a, b = random_rollout(env, 4, 60), random_rollout(env, 4, 60)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    other = random_rollout(env, 4, 60, seed=1)
    assert not np.array_equal(a[0], other[0])


def test_one_space_and_space_per_arena_agree():
    env = make_env("tag:3")
    one, many = random_rollout(env, 3, 30), random_rollout(env, 3, 30, one_space=False)
    np.testing.assert_allclose(one[1], many[1], atol=1e-6)


def test_no_body_leaves_the_walls():
    env = make_env("tag:3")
    _, pos, _ = random_rollout(env, 16, 300)
    # a body may sink into a wall by what it travels in one substep, before the contact acts
    limit = env.arena - env.radii + env.prey_speed * env.dt / env.substeps   # (M,)
    assert (np.abs(pos) <= limit[:, None]).all(), np.abs(pos).max(axis=(0, 1, 3)) - limit
    moved = np.linalg.norm(pos[1:] - pos[:-1], axis=-1)
    assert moved[..., : env.num_agents + 1].max() > 0.05, "the bodies should move"


def test_beyond_the_view_radius_is_masked_with_a_visibility_bit():
    env = make_env("tag:3")
    # predator 0 in one corner, predator 1 near it, predator 2 and the prey in the far corner,
    # obstacles: one near predator 0, one far
    pos = [[-0.9, -0.9], [-0.5, -0.9], [0.85, 0.9], [0.9, 0.6], [-0.6, -0.5], [0.5, 0.5]]
    vel = np.zeros((6, 2))
    vel[3] = [0.3, -0.2]
    obs = hand_placed(env, pos, vel)[0]                    # (N, obs_dim)
    p = env.prey_slot
    assert obs.shape == (3, env.obs_dim)
    np.testing.assert_allclose(obs[0, :4], [-0.9, -0.9, 0, 0])
    np.testing.assert_allclose(obs[0, 4:7], [0.4, 0.0, 1.0], atol=1e-6)       # predator 1 seen
    np.testing.assert_array_equal(obs[0, 7:10], [0, 0, 0])                    # predator 2 unseen
    np.testing.assert_array_equal(obs[0, p: p + 5], [0, 0, 0, 0, 0])          # prey unseen: all zero
    np.testing.assert_allclose(obs[2, p: p + 5], [0.05, -0.3, 0.3, -0.2, 1.0], atol=1e-6)
    np.testing.assert_allclose(obs[0, p + 5: p + 8], [0.3, 0.4, 1.0], atol=1e-6)  # near obstacle
    np.testing.assert_array_equal(obs[0, p + 8: p + 11], [0, 0, 0])              # far obstacle
    # a seen body at zero offset still carries seen = 1: zero offset alone means nothing
    touching = hand_placed(env, [[0, 0], [0.5, 0], [-0.5, 0], [0, 0], [0.5, 0.5], [-0.5, -0.5]])[0]
    assert touching[0, p + 4] == 1.0 and touching[0, p] == 0.0


# predators at (0, 0), (0.3, 0), (-0.2, 0.1), the prey at (0.6, 0.8), two obstacles: every
# predator sees the prey, at its own distance OWN_DISTANCES; the closest is predator 1
SEEN_BY_ALL = [[0.0, 0.0], [0.3, 0.0], [-0.2, 0.1], [0.6, 0.8], [0.5, -0.6], [-0.5, 0.6]]
OWN_DISTANCES = [1.0, np.hypot(0.3, 0.8), np.hypot(0.8, 0.7)]


def test_goal_map_on_hand_placed_states():
    env = make_env("tag:3")
    obstacles = [[0.5, -0.6], [-0.5, 0.6]]
    unseen = hand_placed(env, [[-0.9, -0.9], [-0.8, -0.9], [-0.9, -0.8], [0.9, 0.9], *obstacles])[0]
    assert float(env.m_g(jnp.asarray(unseen))[0]) == tag.UNSEEN_DISTANCE
    one = hand_placed(env, [[-0.9, -0.9], [-0.8, -0.9], [0.1, 0.5], [0.9, 0.9], *obstacles])[0]
    np.testing.assert_allclose(env.m_g(jnp.asarray(one)), [np.hypot(0.8, 0.4)], rtol=1e-5)
    several = hand_placed(env, SEEN_BY_ALL)[0]
    np.testing.assert_allclose(env.m_g(jnp.asarray(several)), [np.hypot(0.3, 0.8)], rtol=1e-5)
    assert env.m_g(jnp.asarray(several)).shape == (env.goal_dim,) == (1,)
    # the per-predator alternative: every predator's own distance, unseen ones far away
    np.testing.assert_allclose(env.predator_distances(jnp.asarray(several))[:, 0], OWN_DISTANCES,
                               rtol=1e-5)
    np.testing.assert_allclose(env.predator_distances(jnp.asarray(one))[:, 0],
                               [tag.UNSEEN_DISTANCE, tag.UNSEEN_DISTANCE, np.hypot(0.8, 0.4)], rtol=1e-5)


def test_a_forced_contact_counts_one_tag_per_step():
    env = make_env("tag:3")
    world = tag.TagWorld(env, 2)
    world.reset(jax.random.PRNGKey(0))
    touch = env.predator_radius + env.prey_radius - 0.01
    # arena 0: predator 0 overlaps the prey in a corner; arena 1: two predators touch it
    pos = np.array([[[-0.9 + touch, -0.9 + 0.01], [0.5, 0.8], [0.8, 0.5], [-0.9, -0.9], [0.4, -0.4], [-0.3, 0.5]],
                    [[-touch, 0], [touch, 0], [0.8, 0.8], [0, 0], [0.5, -0.5], [-0.5, 0.5]]])
    world.place(pos, np.ones(2, bool))
    obs, state = world.snapshot(np.zeros(2, int), np.zeros(2, int))
    push = np.zeros((2, 3, 2))
    push[0, 0] = [-1, 0]                                   # predator 0 keeps pressing into the corner
    _, state, _, info = world.step(jax.random.PRNGKey(1), state, push)
    np.testing.assert_array_equal(info["tags"], [1, 2])    # one per pair, not one per substep
    np.testing.assert_array_equal(info["goal_reached"], [True, True])
    np.testing.assert_array_equal(info["mpe_return"], [30.0, 60.0])  # +10 per contact to each of 3
    np.testing.assert_array_equal(state.episode_tags, [1, 2])
    far = np.array([[[-0.8, -0.8], [0.5, 0.8], [0.8, 0.5], [0.8, -0.8], [0.4, -0.4], [-0.3, 0.5]]] * 2)
    world.place(far, np.ones(2, bool))
    obs, state = world.snapshot(np.zeros(2, int), np.zeros(2, int))
    _, _, _, info = world.step(jax.random.PRNGKey(2), state, np.zeros((2, 3, 2)))
    np.testing.assert_array_equal(info["tags"], [0, 0])


def test_evaluation_counts_contact_steps_and_tags():
    """Greedy on tag:3: a step with contact holds 1 to N tags, and a caught prey stays caught
    for more than one step."""
    env = make_env("tag:3")
    s = tag.evaluate_policy(env, tag.greedy_policy(env), jax.random.PRNGKey(3), 32)
    assert s["episodes_with_tag"] == np.mean(s["tags"] > 0)
    assert s["steps_with_tag"] <= s["tags_per_episode"] <= env.num_predators * s["steps_with_tag"], s
    assert s["episodes_with_tag"] < s["steps_with_tag"] <= env.episode_limit, s


@pytest.mark.parametrize("name, predators", [("tag:3", 3), ("tag:6", 6), ("tag:tiny", 3)])
def test_interface_shapes(name, predators):
    env = make_env(name)
    E = 5
    envs = icrl.batched(env, E)
    obs, state = envs.reset(jax.random.PRNGKey(0))
    assert env.num_agents == predators and obs.shape == (E, predators, env.obs_dim)
    assert env.action_spec == ("continuous", 2) and not env.is_jax
    assert envs.action_mask(state).shape == (E, predators, 0)
    assert np.asarray(jax.vmap(env.m_g)(jnp.asarray(obs))).shape == (E, 1)
    assert env.world_state(state).shape == (E, predators, 4 * env.num_entities + 1 + predators)
    actions = jnp.zeros((E, predators, 2))
    for t in range(env.episode_limit):
        obs, state, done, info = envs.step(jax.random.PRNGKey(t), state, actions)
        assert obs.shape == (E, predators, env.obs_dim) and done.shape == (E,)
        for key in ("tags", "goal_reached", "success", "mpe_return"):
            assert info[key].shape == (E,), key
        assert done.all() == (t == env.episode_limit - 1)
    assert (state.t == 0).all(), "every arena was reset after its fixed-length episode"
    image = env.render(state, index=E - 1, size=64)
    assert image.shape == (64, 64, 3) and image.dtype == np.uint8


def test_bad_actions_get_a_clear_error():
    env = make_env("tag:3")
    envs = env.batched(2)
    _, state = envs.reset(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match=r"actions must have shape \(num_envs, num_predators, 2\)"):
        envs.step(jax.random.PRNGKey(1), state, np.zeros((2, 3)))
    bad = np.zeros((2, 3, 2))
    bad[1, 2, 0] = np.nan
    with pytest.raises(ValueError, match="nan"):
        envs.step(jax.random.PRNGKey(1), state, bad)
    with pytest.raises(ValueError, match="unknown environment"):
        make_env("tag:9")


# Small and fast: more updates per env step than the default, and a higher learning rate, so
# that alpha (which Adam moves by about lr per update) falls from 1 within a few hundred epochs.
TINY_CONFIG = dict(num_envs=32, unroll_length=4, updates_per_epoch=16, batch_size=128, hidden=(64, 64),
                   min_replay=25, num_epochs=200, lr=3e-3, eval_every=200, eval_envs=32, verbose=False)


@pytest.mark.learning
@pytest.mark.optimised
def test_icrl_learns_to_tag_without_reward():
    """tag:tiny, 2 seeds: the deterministic ICRL policy tags >= 10x as often as random play."""
    env = make_env("tag:tiny")
    random_tags = tag.evaluate_policy(env, tag.random_policy(env), jax.random.PRNGKey(7), 256)["tags_per_episode"]
    for seed in (0, 1):
        config = icrl.Config(env="tag:tiny", seed=seed, **TINY_CONFIG)
        params, _ = icrl.make_train(config, env)(jax.random.PRNGKey(seed))
        learned = tag.evaluate_policy(env, icrl.policy(params, env, config), jax.random.PRNGKey(7), 256)
        print(f"seed {seed}: ICRL {learned['tags_per_episode']:.2f} tags per episode, random {random_tags:.3f}")
        assert learned["tags_per_episode"] >= 10 * random_tags, (seed, learned, random_tags)


def test_one_goal_per_predator_reaches_the_buffer_per_agent():
    """icrl.record with env.predator_distances stores each predator's own distance as its
    achieved goal (what hindsight relabeling then hands that agent); the team's m_g gives
    every predator the same goal, the minimum."""
    env = make_env("tag:3")
    obs = jnp.asarray(hand_placed(env, SEEN_BY_ALL))                         # (1, N, obs_dim)
    args = (obs, jnp.zeros((1, 3, 2)), jnp.zeros((1, 3, 0), bool), jnp.zeros(1, jnp.int32))
    each = icrl.record(*args, m_g=env.predator_distances).goal
    team = icrl.record(*args, m_g=env.m_g).goal
    assert each.shape == team.shape == (1, 3, 1)
    np.testing.assert_allclose(each[0, :, 0], OWN_DISTANCES, rtol=1e-5)
    np.testing.assert_allclose(team[0, :, 0], [min(OWN_DISTANCES)] * 3, rtol=1e-5)
