"""SMAX-lite: the world's rules on hand-built states, the env contract, the goal map, and a
short ICRL run that must beat random play on the tiny scenario."""
import functools
from functools import partial
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from minicrl import icrl, runner
from minicrl.envs import make_env
from minicrl.envs.smax import DT, NUM_MOVES, SCENARIOS, UNIT_FEATURES

MARINE = 0
FAR = [[2, 2], [2, 30], [30, 2], [30, 30]]   # corners, out of everyone's sight and range


@functools.lru_cache(maxsize=None)
def jitted(env):
    """Compiled step, tick, observe, action_mask and m_g of one env (eager JAX is slow)."""
    return types.SimpleNamespace(reset=jax.jit(env.reset), step=jax.jit(env.step), tick=jax.jit(env.tick),
                                 observe=jax.jit(env.observe), mask=jax.jit(env.action_mask),
                                 m_g=jax.jit(env.m_g))


def battle(env, xy, health=None, cooldown=None):
    """A hand-built state: units at xy (U, 2), allies first; full health unless given."""
    _, state = jitted(env).reset(jax.random.PRNGKey(0))
    xy = jnp.asarray(xy, jnp.float32)
    state = state._replace(x=xy[:, 0], y=xy[:, 1])
    if health is not None:
        state = state._replace(health=jnp.asarray(health, jnp.float32))
    if cooldown is not None:
        state = state._replace(cooldown=jnp.asarray(cooldown, jnp.float32))
    return state


def tick(env, state, target, move=None, jitter=0.0):
    U = env.num_units
    move = jnp.zeros((U, 2)) if move is None else jnp.asarray(move, jnp.float32)
    x, y, health, cooldown = jitted(env).tick(state.x, state.y, state.health, state.cooldown, move,
                                      jnp.asarray(target), jnp.full(U, jitter))
    return np.asarray(x), np.asarray(y), np.asarray(health), np.asarray(cooldown)


# ---- the world's rules --------------------------------------------------------------------
def test_damage_cooldown_and_range():
    env = make_env("smax:3m")
    # ally 0 in range (4.9 < 5), ally 1 out of range (5.1); both shoot enemy 0, it shoots ally 0
    state = battle(env, [[10.1, 16], [9.9, 16], FAR[0], [15, 16], *FAR[1:3]])
    _, _, health, cooldown = tick(env, state, [3, 3, -1, 0, -1, -1], jitter=0.01)
    np.testing.assert_allclose(health, [45 - 9, 45, 45, 45 - 9, 45, 45])   # flat, simultaneous
    np.testing.assert_allclose(cooldown[[0, 1, 3]], [0.61 + 0.01, -DT, 0.61 + 0.01], rtol=1e-6)
    # a weapon still cooling down does not fire; the cooldown counts down by one tick
    cooling = state._replace(cooldown=state.cooldown.at[0].set(0.3))
    _, _, health, cooldown = tick(env, cooling, [3, -1, -1, -1, -1, -1])
    assert health[3] == 45
    np.testing.assert_allclose(cooldown[0], 0.3 - DT, rtol=1e-6)
    # two attackers on one target add up
    both = battle(env, [[12, 16], [12, 17], FAR[0], [15, 16], *FAR[1:3]])
    assert tick(env, both, [3, 3, -1, -1, -1, -1])[2][3] == 45 - 18


def test_one_env_step_is_eight_ticks():
    """A marine (cooldown 0.61 s > 8 ticks of 1/16 s) fires exactly once per step, the next
    shot follows within the next step; the enemy fires back."""
    env = make_env("smax:3m")
    step = jitted(env).step
    state = battle(env, [[12, 16], FAR[0], FAR[1], [16, 16], FAR[2], FAR[3]])
    _, state, done, _ = step(jax.random.PRNGKey(1), state, jnp.array([NUM_MOVES, 4, 4]))
    np.testing.assert_allclose(np.asarray(state.health)[[0, 3]], [36, 36])
    assert 0.0 < float(state.cooldown[0]) <= 0.61 + 2 * DT - 7 * DT + 1e-6
    _, state, _, _ = step(jax.random.PRNGKey(2), state, jnp.array([NUM_MOVES, 4, 4]))
    np.testing.assert_allclose(np.asarray(state.health)[[0, 3]], [27, 27])
    assert int(state.t) == 2 and not bool(done)


def test_sight_range_in_observations():
    env = make_env("smax:3m")
    # ally 0 at (10, 16): enemy 0 at distance 8.9 (seen), enemy 1 at 9.1 (unseen); ally 1 close
    state = battle(env, [[10, 16], [11, 16], [10, 30], [18.9, 16], [19.1, 16], [10, 4]])
    obs = np.asarray(jitted(env).observe(state))
    feats = obs[0, : UNIT_FEATURES * 5].reshape(5, UNIT_FEATURES)   # ally 1, ally 2, enemies 0-2
    np.testing.assert_allclose(feats[0, :3], [1.0, 1 / 9, 0.0], rtol=1e-5)   # health, relative x, y
    np.testing.assert_allclose(feats[2, :3], [1.0, 8.9 / 9, 0.0], rtol=1e-5)
    assert feats[2, 7 + MARINE] == 1.0                                       # the unit type
    for unseen in (1, 3, 4):                                                 # ally 2, enemies 1, 2
        assert not feats[unseen].any(), f"unit row {unseen} is out of sight but observed"
    own = obs[0, UNIT_FEATURES * 5: UNIT_FEATURES * 5 + 10]
    np.testing.assert_allclose(own[:4], [1.0, 10 / 32, 16 / 32, 0.0], rtol=1e-6)


def test_edge_kills_and_units_push_apart():
    env = make_env("smax:3m")
    state = battle(env, [[0.1, 16], [20, 16], FAR[0], [20.1, 16], *FAR[1:3]])
    x, y, health, _ = tick(env, state, [-1] * 6, move=[[-1, 0]] + [[0, 0]] * 5)
    assert health[0] == 0.0, "walking into the map's edge must kill"
    assert abs(x[3] - x[1]) >= 0.75 - 1e-4, "overlapping units must be pushed apart"


def test_dead_units_neither_act_nor_can_be_attacked():
    env = make_env("smax:3m")
    state = battle(env, [[12, 16], [12, 17], FAR[0], [15, 16], [15, 17], FAR[1]],
                   health=[0, 45, 45, 0, 45, 45])
    mask = np.asarray(jitted(env).mask(state))
    np.testing.assert_array_equal(mask[0], [False] * 4 + [True] + [False] * 3)  # dead: stop only
    np.testing.assert_array_equal(mask[1], [True] * 5 + [False, True, False])   # dead enemy: no
    # forced anyway: a dead attacker does not fire or move, a dead target takes no damage
    x, _, health, cooldown = tick(env, state, [4, 3, -1, 0, -1, -1], move=[[1, 0]] + [[0, 0]] * 5)
    np.testing.assert_allclose(health, [0, 45, 45, 0, 45, 45])
    assert x[0] == 12 and cooldown[1] == -DT, "an attack on a dead unit must not fire"
    obs = np.asarray(jitted(env).observe(state))
    np.testing.assert_array_equal(obs[:, -3:], [[1, 0, 0]] * 3)   # every ally knows
    assert not obs[0, :-3].any(), "a dead ally observes only the known-dead bits"


def test_action_mask_follows_attack_range():
    env = make_env("smax:3m")
    state = battle(env, [[10, 16], [10, 20], [10, 25], [14.9, 16], [15.1, 16], [10, 29.9]])
    mask = np.asarray(jitted(env).mask(state))
    assert mask.shape == (3, 8) and mask[:, :5].all()
    np.testing.assert_array_equal(mask[:, 5:], [[True, False, False], [False, False, False],
                                                [False, False, True]])


# ---- episodes, the goal map and the ICRL buffer -------------------------------------------
def attack_head(key, out, mask, config, deterministic=False):
    """A scripted action head: attack the first enemy in range, else stop."""
    attack = mask[:, NUM_MOVES:]
    action = jnp.where(attack.any(1), NUM_MOVES + jnp.argmax(attack, 1), NUM_MOVES - 1)
    return icrl.ActorOut(action, jax.nn.one_hot(action, mask.shape[1]), jnp.zeros(action.shape))


def test_win_ends_one_step_later_and_its_observation_reaches_the_buffer():
    env = make_env("smax:tiny")                  # a marine against a zergling with 5 health
    state = battle(env, [[10, 16], [13, 16]], health=[45, 5])
    config = icrl.Config(env="smax:tiny", num_envs=1, unroll_length=3, min_replay=3, max_replay=3)
    setup = icrl.make_setup(config, env, head=attack_head)
    carry = runner.EnvCarry(jax.tree.map(lambda x: x[None], state), jitted(env).observe(state)[None],
                            jnp.zeros(1, jnp.int32))
    params = icrl.init_params(jax.random.PRNGKey(0), env.obs_dim, env.action_spec, 1, config)
    rollout = jax.jit(lambda p, c, k: runner.rollout(setup.envs, partial(icrl.env_step, setup, p), c, k, 3))
    _, (tr, done, success) = rollout(params, carry, jax.random.PRNGKey(1))
    np.testing.assert_array_equal(done[:, 0], [False, True, False])   # won at step 1, ends at 2
    np.testing.assert_array_equal(success[:, 0], [False, True, False])
    goals = np.asarray(tr.goal[:, 0, 0, 0])
    np.testing.assert_allclose(goals[:2], [5 / 35, 0.0], rtol=1e-6)  # the winning goal is stored...
    np.testing.assert_array_equal(tr.episode_id[:, 0, 0], [0, 0, 1])  # ...inside its own episode
    assert goals[1] == float(env.g_star[0])
    buffer = icrl.add_to_buffer(icrl.init_buffer(3, jax.tree.map(lambda x: x[0].reshape(1, *x.shape[3:]), tr)),
                                jax.tree.map(lambda x: x.reshape(3, 1, *x.shape[3:]), tr))
    future = icrl.sample_future_indices(jax.random.PRNGKey(2), buffer.data.episode_id, config.gamma)
    assert int(future[0, 0]) == 1, "the first step's positive goal must be the win"


def test_end_at_the_battle_pays_there():
    """end="battle" (JaxMARL's ending): the winning step ends the episode and pays."""
    env = make_env("smax:tiny", end="battle")
    assert env.episode_limit == 100
    state = battle(env, [[10, 16], [13, 16]], health=[45, 5])
    obs, state, done, info = jitted(env).step(jax.random.PRNGKey(0), state, jnp.array([5]))
    assert bool(done) and bool(info["success"]) and bool(info["goal_reached"])
    assert int(state.t) == 0, "the episode must reset at the battle's end"
    lost = battle(env, [[10, 16], [11, 16]], health=[5, 35])
    _, _, done, info = jitted(env).step(jax.random.PRNGKey(1), lost, jnp.array([4]))
    assert bool(done) and not bool(info["success"]), "a lost battle ends at once, without success"


@pytest.mark.parametrize("end", ["after", "battle"])
def test_time_out_ends_the_episode_and_a_last_moment_win_still_pays(end):
    env = make_env("smax:tiny", end=end)
    far = battle(env, [[10, 16], [25, 16]])._replace(t=jnp.array(env.max_steps - 1))
    _, state, done, info = jitted(env).step(jax.random.PRNGKey(0), far, jnp.array([4]))
    assert bool(done) and not bool(info["success"]) and int(state.t) == 0, "the time-out ends it"
    near = battle(env, [[10, 16], [13, 16]], health=[45, 5])._replace(t=jnp.array(env.max_steps - 1))
    _, state, done, info = jitted(env).step(jax.random.PRNGKey(1), near, jnp.array([5]))
    if end == "after":      # won at the last battle step: the winning observation comes first
        assert not bool(done) and int(state.t) == env.max_steps == env.episode_limit - 1
        _, state, done, info = jitted(env).step(jax.random.PRNGKey(2), state, jnp.array([4]))
    assert bool(done) and bool(info["success"]) and int(state.t) == 0


def test_without_bits_the_goal_map_refuses():
    env = make_env("smax:3m", dead_bits=False)
    assert env.obs_dim == 75 and env.columns_without_bits == tuple(range(75))
    obs, _ = jitted(env).reset(jax.random.PRNGKey(0))
    assert obs.shape == (3, 75)
    np.testing.assert_array_equal(obs, jitted(make_env("smax:3m")).reset(jax.random.PRNGKey(0))[0][:, :75])
    with pytest.raises(ValueError, match="dead_bits=False"):
        env.m_g(obs)
    with pytest.raises(ValueError, match="dead_bits=False"):
        make_env("smax:3m", dead_bits=False, goal="identity").g_star
    with pytest.raises(ValueError, match="end"):
        make_env("smax:3m", end="later")


def test_networks_only_view_keeps_the_goal_map_whole():
    """Config(obs_columns=env.columns_without_bits): the networks and the buffer see JaxMARL's
    75 columns, while m_g still reads the bits and reaches g* exactly at a win."""
    env = make_env("smax:tiny")                  # a marine against a zergling with 5 health
    state = battle(env, [[10, 16], [13, 16]], health=[45, 5])
    config = icrl.Config(env="smax:tiny", num_envs=1, unroll_length=2, min_replay=2, max_replay=2,
                         obs_columns=env.columns_without_bits)
    setup = icrl.make_setup(config, env, head=attack_head)
    carry = runner.EnvCarry(jax.tree.map(lambda x: x[None], state), jitted(env).observe(state)[None],
                            jnp.zeros(1, jnp.int32))
    width = env.obs_dim - env.num_enemies
    params = icrl.init_params(jax.random.PRNGKey(0), width, env.action_spec, 1, config)
    rollout = jax.jit(lambda p, c, k: runner.rollout(setup.envs, partial(icrl.env_step, setup, p), c, k, 2))
    _, (tr, done, success) = rollout(params, carry, jax.random.PRNGKey(1))
    assert tr.obs.shape[-1] == width, "the buffer keeps only the columns the networks see"
    np.testing.assert_allclose(tr.goal[:, 0, 0, 0], [5 / 35, 0.0], rtol=1e-6)   # the win is stored
    assert float(tr.goal[1, 0, 0, 0]) == float(env.g_star[0]) and bool(success[1, 0])
    with pytest.raises(ValueError, match="obs_columns"):
        icrl.make_train(icrl.Config(env="smax:3m", obs_columns=(0, 78)))


def test_icrl_trains_evaluates_and_acts_through_the_view():
    env = make_env("smax:tiny")
    config = icrl.Config(env="smax:tiny", num_envs=4, unroll_length=5, num_epochs=2, min_replay=5,
                         max_replay=20, updates_per_epoch=2, batch_size=16, eval_envs=4, eval_every=1,
                         verbose=False, obs_columns=env.columns_without_bits)
    params, metrics = icrl.make_train(config)(jax.random.PRNGKey(0))
    width = env.obs_dim - env.num_enemies
    assert params["actor"][0]["w"].shape[0] == params["phi"][0]["w"].shape[0] - env.action_spec.size + 1 \
        == width + 1, "actor and critic see the observation without the bits"
    assert np.isfinite(metrics["critic_loss"][-1]) and len(metrics["eval_success"]) == 2
    assert 0.0 <= icrl.evaluate(params, env, jax.random.PRNGKey(1), config, num_envs=4) <= 1.0
    obs, _ = jitted(env).reset(jax.random.PRNGKey(2))
    greedy = icrl.make_policy(jnp.zeros(1), config, icrl.discrete_head, deterministic=True)
    out = greedy(params, jax.random.PRNGKey(3), obs[None], jnp.ones((1, 1, 6), bool))
    assert out.action.shape == (1, 1)


def test_ppo_with_the_view_is_ppo_without_the_bits():
    """The same columns two ways, the view or an env without them, train the same baseline."""
    from minicrl import ppo
    common = dict(num_envs=4, unroll_length=8, num_epochs=2, eval_envs=4, eval_every=2, verbose=False)
    viewed = ppo.Config(env="smax:tiny", obs_columns=make_env("smax:tiny").columns_without_bits, **common)
    p1, m1 = ppo.make_train(viewed)(jax.random.PRNGKey(0))
    p2, m2 = ppo.make_train(ppo.Config(env="smax:tiny", **common), env=make_env("smax:tiny", dead_bits=False))(
        jax.random.PRNGKey(0))
    assert p1["actor"][0]["w"].shape[0] == make_env("smax:tiny", dead_bits=False).obs_dim + 1
    # two programs, so equal to rounding: XLA may fuse the view into the first layer
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6), p1, p2)
    np.testing.assert_allclose(m1["value_loss"], m2["value_loss"], rtol=1e-4)


def test_sampling_can_skip_rows_without_a_choice():
    """Config(sample_rows="choice"): a dead ally's rows (only "stop" valid) stay out of a batch."""
    T, C, n = 20, 6, 8
    alive = np.arange(C) % 2 == 0                                  # odd columns: dead allies
    mask = np.zeros((T, C, n), bool)
    mask[:, :, 4] = True
    mask[:, alive, :5] = True
    example = icrl.Transition(jnp.zeros((C, 3)), jnp.zeros((C, n)), jnp.zeros((C, n), bool),
                              jnp.zeros((C, 1)), jnp.zeros(C, jnp.int32))
    chunk = example._replace(obs=jnp.broadcast_to(jnp.arange(C, dtype=jnp.float32)[None, :, None], (T, C, 3)),
                             action=jnp.zeros((T, C, n)), mask=jnp.asarray(mask), goal=jnp.zeros((T, C, 1)),
                             episode_id=jnp.zeros((T, C), jnp.int32))
    buffer = icrl.add_to_buffer(icrl.init_buffer(T, example), chunk)
    future = jnp.zeros((T, C), jnp.int32)
    key = jax.random.PRNGKey(0)
    with_choice = lambda batch: (np.asarray(batch.mask).sum(-1) > 1).mean()
    assert with_choice(icrl.sample_batch(key, buffer, future, 256, rows="choice")) > 0.9
    assert with_choice(icrl.sample_batch(key, buffer, future, 256)) < 0.6      # uniform: half
    with pytest.raises(ValueError, match="sample_rows"):
        icrl.check_config(icrl.Config(sample_rows="alive"))


def test_every_living_ally_reaches_g_star_at_a_win_and_not_before():
    env = make_env("smax:3m")
    state = battle(env, [[10, 16], [10, 17], [10, 18], [14, 16], [14, 17], [14, 18]],
                   health=[45, 0, 45, 9, 0, 9])
    fns = jitted(env)
    obs, state, done, info = fns.step(jax.random.PRNGKey(0), state, jnp.array([5, 4, 7]))
    assert bool(state.won) and bool(state.over) and not bool(done) and not bool(info["success"])
    np.testing.assert_array_equal(fns.m_g(obs), np.zeros((3, 1)))      # exactly g*, dead ally too
    _, state, done, info = fns.step(jax.random.PRNGKey(1), state, jnp.array([4, 4, 4]))
    assert bool(done) and bool(info["success"]) and bool(info["goal_reached"])
    assert int(state.t) == 0, "the episode must reset after the extra step"


def test_a_loss_ends_without_success():
    env = make_env("smax:tiny")
    state = battle(env, [[10, 16], [11, 16]], health=[5, 35])
    for k in range(3):
        _, state, done, info = jitted(env).step(jax.random.PRNGKey(k), state, jnp.array([4]))
        assert not bool(info["success"])
        if bool(done):
            break
    assert bool(done) and k == 1, "a lost battle ends one step later, without success"


def test_goal_map_counts_seen_unseen_and_dead_enemies():
    env = make_env("smax:3m")
    first = UNIT_FEATURES * 2
    obs = np.zeros((3, env.obs_dim), np.float32)
    obs[0, first] = 0.5                            # ally 0 sees enemy 0 at half health
    obs[0, first + UNIT_FEATURES] = 0.2            # ... and enemy 1 at 0.2
    obs[1, first + 2 * UNIT_FEATURES] = 0.7        # ally 1 sees only enemy 2, which is...
    obs[:, -3:] = [0, 0, 1]                        # ...known to be dead: counts 0, whatever it shows
    goal = np.asarray(jitted(env).m_g(jnp.asarray(obs)))
    assert goal.shape == (3, 1)
    np.testing.assert_allclose(goal[:, 0], [(0.5 + 0.2 + 0) / 3, (1 + 1 + 0) / 3, 2 / 3], rtol=1e-6)
    # from a state: a damaged enemy out of sight still counts as full health
    state = battle(env, [[10, 16], [10, 17], [10, 18], [14, 16], [30, 30], [14, 18]],
                   health=[45, 45, 45, 9, 9, 0])
    goal = np.asarray(jitted(env).m_g(jitted(env).observe(state)))[:, 0]
    np.testing.assert_allclose(goal, [(0.2 + 1 + 0) / 3] * 3, rtol=1e-5)


def test_same_key_same_battle():
    env = make_env("smax:3m")

    @jax.jit
    def run(key):
        def body(carry, key):
            obs, state = carry
            k_act, k_env = jax.random.split(key)
            mask = env.action_mask(state)
            actions = jax.random.categorical(k_act, jnp.where(mask, 0.0, -jnp.inf))
            obs, state, done, _ = env.step(k_env, state, actions)
            return (obs, state), (obs, done)
        return jax.lax.scan(body, env.reset(key), jax.random.split(key, 60))[1]

    keys = jax.random.PRNGKey(0), jax.random.PRNGKey(1)
    (obs1, done1), (obs2, done2), (obs3, _) = run(keys[0]), run(keys[0]), run(keys[1])
    assert done1.any(), "no episode ended in 60 random steps"
    np.testing.assert_array_equal(obs1, obs2)
    np.testing.assert_array_equal(done1, done2)
    assert not np.array_equal(obs1, obs3)


# ---- the interface ----------------------------------------------------------------------
@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
def test_interface_shapes(scenario):
    env = make_env(f"smax:{scenario}")
    N, E = len(SCENARIOS[scenario][0]), len(SCENARIOS[scenario][1])
    assert env.num_agents == N and env.action_spec.size == 5 + E and env.is_jax
    assert env.obs_dim == 13 * (N + E - 1) + 10 + E                 # JaxMARL's, + dead bits
    assert env.goal_dim == 1 and env.g_star.shape == (1,) and env.episode_limit == 101
    shapes = lambda f, *args: jax.eval_shape(jax.vmap(f), *args)   # traced, not compiled
    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    obs, state = shapes(env.reset, keys)
    assert obs.shape == (4, N, env.obs_dim)
    assert shapes(env.action_mask, state).shape == (4, N, 5 + E)
    assert shapes(env.world_state, state).shape == (4, N, env.ws_dim)
    assert shapes(env.m_g, obs).shape == (4, N, 1)
    obs, state, done, info = shapes(env.step, keys, state, jax.ShapeDtypeStruct((4, N), jnp.int32))
    assert obs.shape == (4, N, env.obs_dim) and done.shape == (4,)
    assert info["success"].shape == info["goal_reached"].shape == (4,)


def test_known_sizes_match_jaxmarl():
    assert make_env("smax:3m").obs_dim == 75 + 3 and make_env("smax:2s3z").obs_dim == 127 + 5
    assert make_env("smax:3m").ws_dim == 12 * 6 + 3


def test_unknown_scenario_lists_the_known_ones():
    with pytest.raises(ValueError, match="smax:3m"):
        make_env("smax:4m")
    with pytest.raises(ValueError, match="unit_types"):
        make_env("smax:3m", unit_types="some")
    with pytest.raises(ValueError, match="goal"):
        make_env("smax:3m", goal="health_sum")


def test_bad_actions_get_a_sentence():
    env = make_env("smax:3m")
    _, state = jitted(env).reset(jax.random.PRNGKey(0))
    key = jax.random.PRNGKey(1)
    with pytest.raises(ValueError, match=r"\(3,\) integers"):
        env.step(key, state, jnp.zeros(4, jnp.int32))
    with pytest.raises(ValueError, match="integers"):
        env.step(key, state, jnp.array([0.5, 1.0, jnp.nan]))
    with pytest.raises(ValueError, match="0..7"):
        env.step(key, state, jnp.array([0, 8, 1]))


def test_ablation_flags():
    xy = [[10, 16], [11, 16], [10, 18], [14, 16], [14, 17], [14, 18]]
    types = {}
    for unit_types in ("all", "teammates", "none"):
        env = make_env("smax:3m", unit_types=unit_types)
        obs = np.asarray(jitted(env).observe(battle(env, xy)))
        rows = obs[0, : UNIT_FEATURES * 5].reshape(5, UNIT_FEATURES)
        own = obs[0, UNIT_FEATURES * 5 + 4: UNIT_FEATURES * 5 + 10]
        types[unit_types] = (own.sum(), rows[:2, 7:].sum(), rows[2:, 7:].sum())
    assert types == {"all": (1, 2, 3), "teammates": (0, 2, 3), "none": (0, 0, 3)}
    env = make_env("smax:3m", goal="identity")
    assert env.goal_dim == 3 * env.obs_dim and env.g_star.shape == (env.goal_dim,)
    g_star = env.g_star.reshape(3, env.obs_dim)
    assert not g_star[:, UNIT_FEATURES * 2: UNIT_FEATURES * 5: UNIT_FEATURES].any()  # enemy health 0
    assert (g_star[:, -3:] == 1).all() and g_star[:, UNIT_FEATURES * 5].all()        # dead; allies alive
    obs = jitted(env).observe(battle(env, xy))
    np.testing.assert_array_equal(jitted(env).m_g(obs), obs.reshape(-1))


def test_render_and_animation():
    from minicrl import plots
    env = make_env("smax:tiny")
    states = plots.battle_states(env, jax.random.PRNGKey(0))        # random valid actions
    assert 1 <= len(states.t) <= env.episode_limit and states.x.shape[1:] == (2,)
    ax = env.render(type(states)(*(x[-1] for x in states)))
    assert len(ax.patches) >= 1
    html = plots.animate_battle(env, states, max_frames=3).to_jshtml()   # what a notebook shows
    assert html.count("data:image") == min(3, len(states.t)), "the animation must cap its frames"


# ---- learning ----------------------------------------------------------------------------
def random_win_rate(env, num_envs=256):
    """Win rate of uniformly random valid actions over the first episode of each env."""
    envs = icrl.batched(env, num_envs)

    def body(state, key):
        k_act, k_env = jax.random.split(key)
        mask = envs.action_mask(state)
        _, state, done, info = envs.step(k_env, state, jax.random.categorical(k_act, jnp.where(mask, 0.0, -jnp.inf)))
        return state, (done, info["success"])

    _, state = envs.reset(jax.random.PRNGKey(5))
    done, success = jax.jit(lambda s: jax.lax.scan(body, s, jax.random.split(jax.random.PRNGKey(6), env.episode_limit))[1])(state)
    first = (jnp.cumsum(done, axis=0) - done) == 0
    return float(jnp.mean(jnp.any(success & done & first, axis=0)))


@pytest.mark.learning
def test_icrl_beats_random_play_on_the_tiny_battle():
    env = make_env("smax:tiny")
    baseline = random_win_rate(env)
    config = icrl.Config(env="smax:tiny", num_envs=32, unroll_length=16, num_epochs=24,
                         updates_per_epoch=16, gamma=0.9, hidden=(64, 64), min_replay=16,
                         max_replay=256, eval_every=24, eval_envs=32, verbose=False)
    train = icrl.make_train(config, env=env)           # compiled once, trained from two seeds
    for seed in (0, 1):
        params, _ = train(jax.random.PRNGKey(seed))
        win = icrl.evaluate(params, env, jax.random.PRNGKey(100 + seed), config, num_envs=256)
        assert win >= baseline + 0.3, f"seed {seed}: ICRL wins {win:.2f}, random play {baseline:.2f}"
