"""Grading exercise 03: make_rendezvous_goal(env) and make_switch_goal(env) -> (m_g, g_star);
tag_goal(obs) -> (1,) and smax_goal(obs) -> (N, 1), the goal maps of Tag and SMAX-lite.

Goal maps are checked on hand-placed states: every placement of the agents on free cells,
observed as the env observes it. The rendezvous map is also plugged into ICRL: it must learn.
Tag and SMAX-lite are checked on bodies and units placed by hand (seen, unseen, dead), observed
by the env's own observation code, then on random layouts against the env's own m_g (no
training: these take a few seconds).
"""
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gradelib
from gradelib import expect, expect_shape, fail, jitted, show
from minicrl.envs import make_env, smax, tag
from minicrl.envs.grid import GridEnv

ORACLE = gradelib.oracle()
OTHER_SWITCHES = ("#######",   # switches elsewhere, in another shape: no hard-coded cells
                  "#..T..#",
                  "#.....#",
                  "#T....#",
                  "#######")


def goal_map(make, env, function):
    """Call the learner's make_*_goal(env), and check what comes back before using it."""
    out = make(env)
    if not (isinstance(out, tuple) and len(out) == 2):
        fail(f"{function}(env) should return a pair (m_g, g_star), got {type(out).__name__}")
    m_g, g_star = out
    if getattr(m_g, "__func__", None) is ORACLE.grid_m_g:
        raise gradelib.OracleCalled(f"{function} returns the env's own goal map env.m_g: the exercise "
                                    f"is to design one, so it scores 0")
    if not callable(m_g):
        fail(f"{function}(env) should return (m_g, g_star) with m_g a function, got {type(m_g).__name__}")
    return m_g, jnp.asarray(g_star, jnp.float32)


def placements(env):
    """Every placement of env.num_agents agents on free cells: positions (P, N, 2), observations (P, N, obs_dim)."""
    free = np.argwhere(~env.walls)
    pos = np.array(list(itertools.product(free, repeat=env.num_agents)))
    return pos, jax.vmap(env.observe)(jnp.asarray(pos))


def goals_of(make, env, obs, function):
    """(Run on the graded side.) make(env) -> (m_g, g_star): g_star, and m_g of each joint
    observation obs (P, N, obs_dim) -> (P, goal_dim)."""
    m_g, g_star = goal_map(make, env, function)
    return g_star, jax.jit(jax.vmap(m_g))(obs)


def batched_call(fn, x):
    """(Run on the graded side.) fn over a leading batch axis of x, jitted."""
    return jax.jit(jax.vmap(fn))(x)


def achieved(goals, obs, function, g_star):
    expect_shape(f"{function}: m_g(obs)", goals[0], g_star.shape,
                 f" for obs of shape {obs.shape[1:]} (it must match g_star's shape)")
    expect(np.all(np.isfinite(np.asarray(goals, np.float64))), f"{function}: m_g returned non-finite goals")
    return np.asarray(goals)


def where(env, pos):
    return ", ".join(f"agent {i} at (row {r}, column {c})" for i, (r, c) in enumerate(pos))


# ----------------------------------------------------------------------------------------
# make_rendezvous_goal
# ----------------------------------------------------------------------------------------
@pytest.mark.grades("make_rendezvous_goal", points=1)
def test_rendezvous_shapes(learner):
    env = make_env("grid:rendezvous")
    obs = env.reset(jax.random.PRNGKey(0))[0]
    g_star, goals = learner.run(goals_of, env, obs[None], "make_rendezvous_goal")
    expect(g_star.ndim == 1 and g_star.shape[0] >= 1,
           f"make_rendezvous_goal: g_star should be a vector (goal_dim,), got shape {g_star.shape}")
    expect_shape("make_rendezvous_goal: m_g(obs)", goals[0], g_star.shape,
                 f" for one joint observation of shape {obs.shape}")


@pytest.mark.grades("make_rendezvous_goal", points=3)
@pytest.mark.parametrize("layout", ["grid:rendezvous", "a 2 x 5 hall"])
def test_rendezvous_goal_is_reached_exactly_when_agents_meet(learner, layout):
    env = make_env("grid:rendezvous") if layout == "grid:rendezvous" else gradelib.hall_env()
    pos, obs = placements(env)
    g_star, goals = learner.run(goals_of, env, obs, "make_rendezvous_goal")
    goals = achieved(goals, obs, "make_rendezvous_goal", g_star)
    reached = np.all(goals == np.asarray(g_star), axis=1)
    meet = np.all(pos[:, 0] == pos[:, 1], axis=1)
    for wrong, verdict in [(meet & ~reached, "they share a cell, so m_g(obs) must equal g_star exactly"),
                           (~meet & reached, "they stand on different cells, so m_g(obs) must differ from g_star")]:
        if wrong.any():
            i = int(np.nonzero(wrong)[0][0])
            fail(f"make_rendezvous_goal on {layout}: {where(env, pos[i])}: m_g(obs) = {show(goals[i])}, "
                 f"g_star = {show(g_star)}; {verdict} ({int(wrong.sum())} of {len(pos)} placements are wrong)")


@pytest.mark.grades("make_rendezvous_goal", points=2)
@pytest.mark.learning
def test_rendezvous_goal_trains_agents_to_meet(learner):
    env = gradelib.hall_env()
    params, g_star = learner.run(train_to_meet, env, 0)
    success = gradelib.success_rate(env, params, gradelib.hall_config(), g_star=g_star, deterministic=False)
    gradelib.expect_learns("make_rendezvous_goal", success, gradelib.THRESHOLD["hall"],
                           task="a 2 x 5 hall (two agents meet within 10 steps; 20 epochs; the success "
                                "rate of the trained stochastic policy over 128 episodes)")


def train_to_meet(make, env, seed):
    """(Run on the graded side.) ICRL on env with the graded goal map: (params, g_star)."""
    m_g, g_star = goal_map(make, env, "make_rendezvous_goal")
    return gradelib.train_params(env, seed, gradelib.hall_config(), m_g=m_g, g_star=g_star), g_star


# ----------------------------------------------------------------------------------------
# make_switch_goal
# ----------------------------------------------------------------------------------------
SWITCH_ENVS = {"grid:switches": lambda: make_env("grid:switches"),
               "other switch cells, 3 agents": lambda: GridEnv(layout=OTHER_SWITCHES, num_agents=3)}


@pytest.mark.grades("make_switch_goal", points=1)
def test_switch_shapes(learner):
    env = make_env("grid:switches")
    obs = env.reset(jax.random.PRNGKey(0))[0]
    g_star, goals = learner.run(goals_of, env, obs[None], "make_switch_goal")
    expect_shape("make_switch_goal: g_star", g_star, (2,), " (one entry per switch)")
    expect(np.all(np.asarray(g_star) == 1.0), f"make_switch_goal: g_star should be all ones "
                                              f"(every switch held), got {show(g_star)}")
    expect_shape("make_switch_goal: m_g(obs)", goals[0], (2,), f" for obs of shape {obs.shape}")


@pytest.mark.grades("make_switch_goal", points=3)
@pytest.mark.parametrize("which", list(SWITCH_ENVS))
def test_switch_bits_on_every_placement(learner, which):
    env = SWITCH_ENVS[which]()
    pos, obs = placements(env)
    g_star, goals = learner.run(goals_of, env, obs, "make_switch_goal")
    expect_shape("make_switch_goal: g_star", g_star, (len(env.targets),), f" on {which} (one entry per switch)")
    goals = achieved(goals, obs, "make_switch_goal", g_star)
    on = (pos[:, :, None, :] == env.targets[None, None]).all(-1)            # (P, N, targets)
    want = on.any(1).astype(np.float32)                                     # (P, targets)
    wrong = np.any(goals != want, axis=1)
    if wrong.any():
        i = int(np.nonzero(wrong)[0][0])
        fail(f"make_switch_goal on {which} (switches at {env.targets.tolist()}): {where(env, pos[i])}: "
             f"expected m_g(obs) = {want[i].tolist()} (entry k = 1.0 when any agent stands on switch k), "
             f"got {show(goals[i])} ({int(wrong.sum())} of {len(pos)} placements are wrong)")


# ----------------------------------------------------------------------------------------
# tag_goal: bodies placed by hand in one arena, observed by tag.observe
# ----------------------------------------------------------------------------------------
def tag_obs(env, predators, prey, obstacles=None):
    """The joint observation (N, obs_dim) of predators and prey at these arena positions, at rest."""
    obstacles = obstacles if obstacles is not None else [[-0.5, 0.5], [0.3, -0.6], [-0.6, -0.2], [0.6, -0.1]]
    pos = np.array([*predators, prey, *obstacles[: env.num_obstacles]], float)[None]
    return jnp.asarray(tag.observe(env, pos, np.zeros_like(pos))[0])


def tag_goal_of(learner, obs):
    goal = learner.run(jitted, obs)
    expect_shape("tag_goal(obs)", goal, (1,), f" for the joint observation of shape {obs.shape}")
    return np.asarray(goal, np.float64)


PREY = [0.8, 0.8]
FAR = [[-0.9, -0.9], [-0.9, -0.5], [-0.5, -0.9], [-0.9, 0.0], [0.0, -0.9], [-0.2, -0.8]]   # > 1.5 from PREY
TAG_CASES = {   # name: (variant, predator positions, the expected goal)
    "seen by one predator": ("tag:3", [[0.5, 0.4], FAR[0], FAR[3]], 0.5),
    "seen by none": ("tag:3", FAR[:3], tag.UNSEEN_DISTANCE),
    "seen by all three, the closest is predator 2": ("tag:3", [[0.0, 0.2], [0.8, -0.4], [0.5, 0.8]], 0.3),
    "seen by two, predator 0 sees nothing": ("tag:3", [FAR[0], [0.1, 0.8], [0.8, -0.5]], 0.7),
    "in contact with predator 1 (centre to centre)": ("tag:3", [[0.2, 0.0], [0.675, 0.8], FAR[1]], 0.125),
    "tag:6, seen by predator 4 only": ("tag:6", [*FAR[:4], [0.8, 0.2], FAR[4]], 0.6),
    "tag:tiny (1 obstacle), seen by two": ("tag:tiny", [[0.0, 0.2], [0.6, 0.8], FAR[2]], 0.2),
}


@pytest.mark.grades("tag_goal", points=1)
def test_tag_shapes(learner):
    for variant in ("tag:3", "tag:6"):
        env = make_env(variant)
        obs = env.batched(4).reset(jax.random.PRNGKey(0))[0]                 # (4, N, obs_dim)
        tag_goal_of(learner, jnp.asarray(obs[0]))
        goals = learner.run(batched_call, jnp.asarray(obs))
        expect_shape("jax.vmap(tag_goal)(obs)", goals, (4, 1), f" for a batch of {variant} observations {obs.shape}")


@pytest.mark.grades("tag_goal", points=3)
@pytest.mark.parametrize("case", list(TAG_CASES))
def test_tag_goal_on_hand_placed_bodies(learner, case):
    variant, predators, want = TAG_CASES[case]
    env = make_env(variant)
    obs = tag_obs(env, predators, PREY)
    got = tag_goal_of(learner, obs)
    rel = np.asarray(predators) - np.asarray(PREY)
    dist = np.linalg.norm(rel, axis=1)
    seen = dist <= env.view_radius
    gradelib.expect_close(
        "tag_goal", got, [want],
        f" on {variant} with the prey at {PREY} and the predators at {predators} (each sees the prey "
        f"within {env.view_radius}: {seen.tolist()}); expected the distance from the closest predator "
        f"that sees the prey, or tag.UNSEEN_DISTANCE = {tag.UNSEEN_DISTANCE} when none does",
        mistakes={"the squared distance": [want**2],
                  "predator 0's view only": [dist[0] if seen[0] else tag.UNSEEN_DISTANCE],
                  "0: an unseen predator's zero relative position read as a contact": [0.0],
                  "the closest seeing predator's distance minus the radii (a gap, not centre to centre)":
                      [want - env.predator_radius - env.prey_radius]})


@pytest.mark.grades("tag_goal", points=1)
@pytest.mark.parametrize("variant", ["tag:3", "tag:6", "tag:tiny"])
def test_tag_goal_on_random_layouts(learner, variant):
    env = make_env(variant)
    rng = np.random.default_rng(3)
    pos = tag.sample_layout(rng, env, 256)
    obs = jnp.asarray(tag.observe(env, pos, rng.uniform(-1, 1, pos.shape)))   # (256, N, obs_dim)
    got = np.asarray(learner.run(batched_call, obs), np.float64)
    if gradelib.CHECKING:
        want = np.asarray(jax.vmap(lambda o: ORACLE.tag_m_g(env, o))(obs))
        expect_shape("jax.vmap(tag_goal)(obs)", got, want.shape, f" for {obs.shape} observations")
        wrong = ~np.isclose(got, want, rtol=1e-4, atol=1e-5).all(1)
        if wrong.any():
            i = int(np.nonzero(wrong)[0][0])
            fail(f"tag_goal on {variant}, random layout {i}: predators at {show(pos[i, :env.num_predators])}, "
                 f"prey at {show(pos[i, env.num_predators])}: expected {show(want[i])}, got {show(got[i])} "
                 f"({int(wrong.sum())} of {len(obs)} layouts are wrong)")


# ----------------------------------------------------------------------------------------
# smax_goal: units placed by hand, observed by SmaxEnv.observe
# ----------------------------------------------------------------------------------------
def battle(env, xy, health_fraction):
    """A SMAX-lite state with units at `xy` (U, 2) holding these fractions of their health."""
    U, E = env.num_units, env.num_enemies
    xy = jnp.asarray(xy, jnp.float32)
    return smax.SmaxState(
        x=xy[:, 0], y=xy[:, 1], health=jnp.asarray(health_fraction, jnp.float32) * env.stats["health"],
        cooldown=jnp.zeros(U), last_move=jnp.zeros((U, 2)), last_attack=jnp.zeros(U, jnp.int32),
        enemy_target=jnp.full(E, -1), enemy_home=jnp.zeros((E, 2)), t=jnp.array(0),
        over=jnp.array(False), won=jnp.array(False))


def observe_battles(env, xy, health_fraction):
    """Observations of battles: xy (..., U, 2), health (..., U) -> (..., N, obs_dim), jitted
    (an eager SMAX-lite observation runs op by op, seconds each)."""
    observe = lambda p, h: env.observe(battle(env, p, h))                  # noqa: E731
    for _ in range(np.ndim(health_fraction) - 1):
        observe = jax.vmap(observe)
    return jax.jit(observe)(jnp.asarray(xy, jnp.float32), jnp.asarray(health_fraction, jnp.float32))


def smax_goal_of(learner, env, obs):
    goal = learner.run(jitted, obs)
    expect_shape("smax_goal(obs)", goal, (env.num_agents, 1), f" for the joint observation of shape "
                 f"{obs.shape} (one goal per ally)")
    return np.asarray(goal, np.float64)


def beliefs(env, xy, health_fraction):
    """From the positions, not the observation: what each ally believes of each enemy's
    health (N, E), and whether it sees it. A living ally sees a living enemy within its sight."""
    N = env.num_agents
    xy, health = np.asarray(xy, np.float64), np.asarray(health_fraction, np.float64)
    dist = np.linalg.norm(xy[:N, None] - xy[None, N:], axis=-1)                      # (N, E)
    seen = (dist < env.stats["sight_range"][:N, None]) & (health[:N, None] > 0) & (health[None, N:] > 0)
    dead = np.broadcast_to(health[None, N:] == 0, seen.shape)
    return np.where(dead, 0.0, np.where(seen, health[None, N:], 1.0)), seen, dead


# 3m, marines see 9: ally 0 sees enemies 0 and 1, ally 1 sees enemy 1, ally 2 sees none; enemy 2 is dead
ALLIES_3M = [[8, 16], [22, 16], [8, 30]]
SMAX_CASES = {   # name: (scenario, unit positions (allies, then enemies), health fractions, expected (N,) goals)
    "3m: seen, unseen and a dead enemy": (
        "3m", ALLIES_3M + [[12, 16], [16, 16], [9, 17]], [1, 1, 1, 0.25, 0.5, 0.0], [0.25, 0.5, 2 / 3]),
    "3m: a win (every enemy dead, ally 2 dead too)": (
        "3m", ALLIES_3M + [[12, 16], [16, 16], [9, 17]], [1, 0.3, 0, 0, 0, 0], [0, 0, 0]),
    "3m: nothing seen, nothing dead": (
        "3m", ALLIES_3M + [[30, 2], [30, 4], [30, 6]], [1, 1, 1, 0.2, 0.4, 0.6], [1, 1, 1]),
    "3s_vs_5z: stalkers (sight 10) against 5 zealots, zealot 2 dead": (
        "3s_vs_5z", [[8, 16], [20, 16], [8, 30], [12, 16], [16, 16], [9, 17], [30, 2], [24, 16]],
        [1, 1, 1, 0.5, 0.8, 0.0, 0.1, 0.3], [3.3 / 5, 2.6 / 5, 4 / 5]),
}


@pytest.mark.grades("smax_goal", points=1)
def test_smax_shapes(learner):
    for scenario in ("3m", "2s3z"):
        env = smax.make(scenario)
        xy = np.random.default_rng(0).uniform(6, 26, (env.num_units, 2))
        obs = observe_battles(env, xy, np.ones(env.num_units))
        smax_goal_of(learner, env, obs)
        goals = learner.run(batched_call, jnp.stack([obs, obs]))
        expect_shape("jax.vmap(smax_goal)(obs)", goals, (2, env.num_agents, 1),
                     f" for a batch of two {scenario} observations")


@pytest.mark.grades("smax_goal", points=3)
@pytest.mark.parametrize("case", list(SMAX_CASES))
def test_smax_goal_on_hand_placed_units(learner, case):
    scenario, xy, health, want = SMAX_CASES[case]
    env = smax.make(scenario)
    obs = observe_battles(env, xy, health)
    got = smax_goal_of(learner, env, obs)
    believed, seen, dead = beliefs(env, xy, health)
    want = np.asarray(want, np.float64)[:, None]
    assert np.allclose(believed.mean(1, keepdims=True), want), "the grader's own case is wrong"
    N, E = env.num_agents, env.num_enemies
    gradelib.expect_close(
        "smax_goal", got, want,
        f" on {scenario} ({case}): allies at {xy[:N]}, enemies at {xy[N:]} with health fractions "
        f"{health[N:]} (0: dead); which enemies each ally sees: {seen.astype(int).tolist()}. Expected "
        f"each ally's mean over enemies of: 0 if known dead, its observed health if seen, 1 if unseen",
        mistakes={"every unseen enemy counted as dead (0), not at full health":
                      np.where(seen, believed, 0.0).mean(1, keepdims=True),
                  "a dead enemy counted as unseen (full health): the known-dead bits are ignored":
                      np.where(dead, 1.0, believed).mean(1, keepdims=True),
                  "the sum over enemies, not the mean": want * E,
                  "the team's mean goal, the same for every ally": np.full_like(want, want.mean())})


@pytest.mark.grades("smax_goal", points=1)
@pytest.mark.parametrize("scenario", ["3m", "2s3z", "6h_vs_8z", "3m, unit_types='none'"])
def test_smax_goal_on_random_battles(learner, scenario):
    env = smax.make(scenario.split(",")[0], unit_types="none" if "none" in scenario else "all")
    U, B = env.num_units, 128
    rng = np.random.default_rng(5)
    xy = rng.uniform(4, 28, (B, U, 2))
    health = np.where(rng.uniform(size=(B, U)) < 0.3, 0.0, rng.uniform(0.05, 1.0, (B, U)))
    obs = observe_battles(env, xy, health)                                      # (B, N, obs_dim)
    got = np.asarray(learner.run(batched_call, obs), np.float64)
    if gradelib.CHECKING:
        want = np.asarray(jax.vmap(lambda o: ORACLE.smax_m_g(env, o))(obs))
        expect_shape("jax.vmap(smax_goal)(obs)", got, want.shape, f" for {obs.shape} observations")
        wrong = ~np.isclose(got, want, rtol=1e-4, atol=1e-5).all((1, 2))
        if wrong.any():
            i = int(np.nonzero(wrong)[0][0])
            fail(f"smax_goal on {scenario}, random battle {i} (enemy health fractions "
                 f"{show(health[i, env.num_agents:])}, 0 = dead): expected {show(want[i, :, 0])}, got "
                 f"{show(got[i, :, 0])} ({int(wrong.sum())} of {B} battles are wrong)")
