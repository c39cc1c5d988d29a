"""Grading exercise 03: make_rendezvous_goal(env) and make_switch_goal(env) -> (m_g, g_star).

Goal maps are checked on hand-placed states: every placement of the agents on free cells,
observed as the env observes it. The rendezvous map is also plugged into ICRL: it must learn.
(Tag and SMAX-lite goal maps join this file with their environments.)
"""
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gradelib
from gradelib import expect, expect_shape, fail, show
from minicrl.envs import make_env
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


def achieved(m_g, obs, function, g_star):
    goals = jax.jit(jax.vmap(m_g))(obs)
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
    m_g, g_star = goal_map(learner.make_rendezvous_goal, env, "make_rendezvous_goal")
    expect(g_star.ndim == 1 and g_star.shape[0] >= 1,
           f"make_rendezvous_goal: g_star should be a vector (goal_dim,), got shape {g_star.shape}")
    obs = env.reset(jax.random.PRNGKey(0))[0]
    expect_shape("make_rendezvous_goal: m_g(obs)", jax.jit(m_g)(obs), g_star.shape,
                 f" for one joint observation of shape {obs.shape}")


@pytest.mark.grades("make_rendezvous_goal", points=3)
@pytest.mark.parametrize("layout", ["grid:rendezvous", "a 2 x 5 hall"])
def test_rendezvous_goal_is_reached_exactly_when_agents_meet(learner, layout):
    env = make_env("grid:rendezvous") if layout == "grid:rendezvous" else gradelib.hall_env()
    m_g, g_star = goal_map(learner.make_rendezvous_goal, env, "make_rendezvous_goal")
    pos, obs = placements(env)
    goals = achieved(m_g, obs, "make_rendezvous_goal", g_star)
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
    m_g, g_star = goal_map(learner.make_rendezvous_goal, env, "make_rendezvous_goal")
    _, metrics = gradelib.train_and_evaluate(env, seed=0, config=gradelib.hall_config(), m_g=m_g, g_star=g_star)
    success = float(np.mean(metrics["train_success"][-3:]))
    gradelib.expect_learns("make_rendezvous_goal", success, gradelib.THRESHOLD["hall"],
                           task="a 2 x 5 hall (two agents meet within 10 steps; 20 epochs; the mean "
                                "success of the last 3 epochs' training episodes)")


# ----------------------------------------------------------------------------------------
# make_switch_goal
# ----------------------------------------------------------------------------------------
SWITCH_ENVS = {"grid:switches": lambda: make_env("grid:switches"),
               "other switch cells, 3 agents": lambda: GridEnv(layout=OTHER_SWITCHES, num_agents=3)}


@pytest.mark.grades("make_switch_goal", points=1)
def test_switch_shapes(learner):
    env = make_env("grid:switches")
    m_g, g_star = goal_map(learner.make_switch_goal, env, "make_switch_goal")
    expect_shape("make_switch_goal: g_star", g_star, (2,), " (one entry per switch)")
    expect(np.all(np.asarray(g_star) == 1.0), f"make_switch_goal: g_star should be all ones "
                                              f"(every switch held), got {show(g_star)}")
    obs = env.reset(jax.random.PRNGKey(0))[0]
    expect_shape("make_switch_goal: m_g(obs)", jax.jit(m_g)(obs), (2,), f" for obs of shape {obs.shape}")


@pytest.mark.grades("make_switch_goal", points=3)
@pytest.mark.parametrize("which", list(SWITCH_ENVS))
def test_switch_bits_on_every_placement(learner, which):
    env = SWITCH_ENVS[which]()
    m_g, g_star = goal_map(learner.make_switch_goal, env, "make_switch_goal")
    expect_shape("make_switch_goal: g_star", g_star, (len(env.targets),), f" on {which} (one entry per switch)")
    pos, obs = placements(env)
    goals = achieved(m_g, obs, "make_switch_goal", g_star)
    on = (pos[:, :, None, :] == env.targets[None, None]).all(-1)            # (P, N, targets)
    want = on.any(1).astype(np.float32)                                     # (P, targets)
    wrong = np.any(goals != want, axis=1)
    if wrong.any():
        i = int(np.nonzero(wrong)[0][0])
        fail(f"make_switch_goal on {which} (switches at {env.targets.tolist()}): {where(env, pos[i])}: "
             f"expected m_g(obs) = {want[i].tolist()} (entry k = 1.0 when any agent stands on switch k), "
             f"got {show(goals[i])} ({int(wrong.sum())} of {len(pos)} placements are wrong)")
