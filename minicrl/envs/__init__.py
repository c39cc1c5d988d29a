"""Environments of the course, all behind one functional interface.

Every environment declares
    num_agents, obs_dim, action_spec (ActionSpec), goal_dim, g_star (the commanded goal),
    episode_limit (the longest episode, in steps), is_jax,
    m_g(obs (N, obs_dim)) -> achieved goal (goal_dim,), the goal map,
and, for JAX environments (jit- and vmap-able, one environment per call):
    reset(key) -> (obs (N, obs_dim), state)
    step(key, state, actions (N, ...)) -> (obs, state, done, info)   auto-resets on done
    action_mask(state) -> (N, n) bool
    world_state(state) -> (N, ws_dim), the centralised critic's input for MAPPO (minicrl.ppo):
        the global features, then the agent's one-hot (optional; JaxMARL's convention)
info["success"] is True at the step that ends an episode which reached the goal;
info["goal_reached"] (the baselines' sparse reward) is True at every step whose achieved
goal counts as the commanded goal (for the grids it equals info["success"]). Host
(numpy) environments instead offer batched(num_envs) -> BatchedEnv with the same
functions batched (world_state where they have one; keys arrive as JAX keys: seed numpy
from them). m_g is always a JAX function of the joint observation, also for host
environments: the loop vmaps it.

The contract lives here, with the envs: no module of minicrl/envs imports a learner.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import jax


class ActionSpec(NamedTuple):
    kind: str   # "discrete" or "continuous"
    size: int   # number of actions, or action dimensions


class BatchedEnv(NamedTuple):
    """`num_envs` environments behind one reset / step / action_mask, all batched."""
    reset: Callable        # key -> (obs (E, N, obs_dim), state)
    step: Callable         # key, state, actions (E, N, ...) -> (obs, state, done (E,), info)
    action_mask: Callable  # state -> (E, N, n) bool, (E, N, 0) without a mask
    is_jax: bool = True    # False: numpy on the host, stepped from a Python loop
    world_state: Callable | None = None  # state -> (E, N, ws_dim), MAPPO's critic input


def batched(env, num_envs):
    """JAX envs are vmapped here; host (numpy) envs batch themselves via env.batched(num_envs)."""
    if not env.is_jax:
        return env.batched(num_envs)
    world_state = getattr(env, "world_state", None)
    return BatchedEnv(
        reset=lambda key: jax.vmap(env.reset)(jax.random.split(key, num_envs)),
        step=lambda key, s, a: jax.vmap(env.step)(jax.random.split(key, num_envs), s, a),
        action_mask=jax.vmap(env.action_mask),
        world_state=None if world_state is None else jax.vmap(world_state))


def make_env(name: str, **kwargs):
    """An environment by name, e.g. make_env("grid:maze") or make_env("smax:3m", dead_bits=False);
    kwargs go to its constructor. "jaxmarl:<map>" is JaxMARL's SMAX (needs jaxmarl installed)."""
    from functools import partial

    from minicrl.envs import grid, jaxmarl_smax, smax, tag
    known = {"grid:maze": grid.maze, "grid:switches": grid.switches, "grid:rendezvous": grid.rendezvous,
             "tag:3": tag.tag3, "tag:6": tag.tag6, "tag:tiny": tag.tiny}
    known.update({f"smax:{scenario}": partial(smax.make, scenario) for scenario in smax.SCENARIOS})
    # JaxMARL's own SMAX engine (the optional extra .[compare]), for comparing the two
    known.update({f"jaxmarl:{scenario}": partial(jaxmarl_smax.make, scenario) for scenario in jaxmarl_smax.MAPS})
    if name not in known:
        raise ValueError(f"unknown environment {name!r}; known environments: {', '.join(sorted(known))}")
    return known[name](**kwargs)
