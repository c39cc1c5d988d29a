"""SMAX-lite against JaxMARL's own SMAX, on the same states, and the JaxMARL engine's env
contract. Needs the optional extra (pip install -e '.[compare]'); skipped cleanly without it."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from minicrl.envs import make_env
from minicrl.envs import jaxmarl_smax
from minicrl.envs.jaxmarl_smax import MAPS

pytest.importorskip("jaxmarl")
from jaxmarl.environments.smax.smax_env import State as JaxmarlBattle  # noqa: E402


def jaxmarl_battle(lite, state):
    """The JaxMARL battle state (SMAX's State) of a SMAX-lite state: the same units."""
    U, N = lite.num_units, lite.num_agents
    return JaxmarlBattle(
        unit_positions=state.pos, unit_alive=state.health > 0,
        unit_teams=(jnp.arange(U) >= N).astype(jnp.float32), unit_health=state.health,
        unit_types=jnp.asarray(lite.types, jnp.uint8), unit_weapon_cooldowns=state.cooldown,
        prev_movement_actions=state.last_move, prev_attack_actions=state.last_attack,
        step=state.t, done=jnp.array(False))


def lite_states(lite, key, steps=30):
    """States of SMAX-lite under random valid actions (moves, shots, cooldowns, deaths), plus
    one with ally 0 and enemy 0 dead and one with every ally but the last dead."""
    def body(carry, k):
        state = carry
        k_act, k_env = jax.random.split(k)
        actions = jax.random.categorical(k_act, jnp.where(lite.action_mask(state), 0.0, -jnp.inf))
        _, state, _, _ = lite.step(k_env, state, actions)
        return state, state

    _, first = lite.reset(key)
    states = jax.jit(lambda k: jax.lax.scan(body, first, jax.random.split(k, steps))[1])(key)
    pick = [jax.tree.map(lambda x: x[t], states) for t in (0, 5, 12, steps - 1)]
    N = lite.num_agents
    base = pick[1]
    pick.append(base._replace(health=base.health.at[0].set(0.0).at[N].set(0.0)))
    pick.append(base._replace(health=base.health.at[: N - 1].set(0.0)))
    return pick


@pytest.mark.parametrize("scenario", MAPS)
def test_without_bits_smax_lite_observes_as_jaxmarl(scenario):
    lite = make_env(f"smax:{scenario}", dead_bits=False)
    jaxmarl = make_env(f"jaxmarl:{scenario}").jaxmarl._env           # JaxMARL's SMAX itself
    observe, mask = jax.jit(lite.observe), jax.jit(lite.action_mask)
    jm_obs, jm_avail = jax.jit(jaxmarl.get_obs), jax.jit(jaxmarl.get_avail_actions)
    agents = [f"ally_{i}" for i in range(lite.num_agents)]
    cases = lite_states(lite, jax.random.PRNGKey(len(scenario)))
    assert any(bool((c.health[:lite.num_agents] <= 0).any()) for c in cases)
    assert any(bool((c.health[lite.num_agents:] <= 0).any()) for c in cases)
    for state in cases:
        battle = jaxmarl_battle(lite, state)
        theirs = np.stack([np.asarray(jm_obs(battle)[a]) for a in agents])
        np.testing.assert_allclose(np.asarray(observe(state)), theirs, atol=1e-5)
        avail = np.stack([np.asarray(jm_avail(battle)[a]) for a in agents]).astype(bool)
        np.testing.assert_array_equal(np.asarray(mask(state)), avail)


def near_win(env, key):
    """A JaxMARL 3m battle from reset with the enemies at 1 health, each within a marine's
    range of one ally: attacking them (actions 5, 6, 7) wins in one step."""
    _, state = jax.jit(env.reset)(key)
    battle = state.inner.state
    xy = jnp.array([[10, 16], [10, 17], [10, 18], [13, 16], [13, 17], [13, 18]], jnp.float32)
    health = battle.unit_health.at[3:].set(1.0)
    return state._replace(inner=state.inner.replace(state=battle.replace(unit_positions=xy, unit_health=health)))


@pytest.mark.parametrize("end", ["after", "battle"])
def test_jaxmarl_engine_keeps_the_contract(end):
    env = make_env("jaxmarl:3m", end=end)
    N, E = 3, 3
    assert env.num_agents == N and env.action_spec.size == 5 + E and env.obs_dim == 75 + E
    assert env.episode_limit == 101 + (end == "after")
    step, observe = jax.jit(env.step), jax.jit(env.observe)
    obs, state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    assert obs.shape == (N, env.obs_dim) and not obs[:, -E:].any()
    assert env.action_mask(state).shape == (N, 5 + E) and env.action_mask(state).dtype == jnp.bool_
    assert env.world_state(state).shape == (N, 72 + N)                # get_world_state + one-hot
    assert env.m_g(obs).shape == (N, 1) and np.allclose(env.m_g(obs), 1.0)

    state = near_win(env, jax.random.PRNGKey(1))
    assert env.action_mask(state)[:, 5:].all(), "every enemy must be in range of every ally"
    obs, state, done, info = step(jax.random.PRNGKey(2), state, jnp.array([5, 6, 7]))
    if end == "after":                            # the winning observation is shown first...
        assert not bool(done) and not bool(info["success"])
        assert obs[:, -E:].all() and np.array_equal(env.m_g(obs), np.zeros((N, 1)))
        obs, state, done, info = step(jax.random.PRNGKey(3), state, jnp.array([4, 4, 4]))
    assert bool(done) and bool(info["success"]) and bool(info["goal_reached"])   # ...then it pays
    assert int(state.inner.state.step) == 0 and state.inner.state.unit_alive.all(), "auto-reset"
    np.testing.assert_array_equal(obs, observe(state))

    # random play never wins 3m against the heuristic enemy: no success, though episodes end
    mask_fn, ends = jax.jit(env.action_mask), 0
    for k in range(60):
        key = jax.random.PRNGKey(10 + k)
        actions = jax.random.categorical(key, jnp.where(mask_fn(state), 0.0, -jnp.inf))
        obs, state, done, info = step(key, state, actions)
        ends += int(done)
        assert not bool(info["success"])
    assert ends >= 1


@pytest.mark.parametrize("end", ["after", "battle"])
def test_jaxmarl_engine_times_out_after_101_steps(end):
    env = make_env("jaxmarl:3m", end=end)
    _, state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    late = state._replace(inner=state.inner.replace(state=state.inner.state.replace(step=jnp.array(99))))
    step = jax.jit(env.step)
    _, state, done, info = step(jax.random.PRNGKey(1), late, jnp.array([4, 4, 4]))
    assert not bool(done) and int(state.inner.state.step) == 100
    _, state, done, info = step(jax.random.PRNGKey(2), state, jnp.array([4, 4, 4]))
    assert bool(done) and not bool(info["success"]) and int(state.inner.state.step) == 0


def test_without_bits_jaxmarl_engine_is_jaxmarls_observation():
    env = make_env("jaxmarl:3m", dead_bits=False)
    obs, state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    theirs = env.jaxmarl.get_obs(state.inner)
    np.testing.assert_array_equal(obs, np.stack([theirs[f"ally_{i}"] for i in range(3)]))
    with pytest.raises(ValueError, match="dead_bits=False"):
        env.m_g(obs)
    with pytest.raises(ValueError, match="unknown JaxMARL SMAX scenario 'tiny'"):
        jaxmarl_smax.make("tiny")
