"""Environments of the course, all behind one functional interface (SPEC section 3).

Every environment declares
    num_agents, obs_dim, action_spec (ActionSpec), goal_dim, g_star (the commanded goal),
    episode_limit (the longest episode, in steps), is_jax,
    m_g(obs (N, obs_dim)) -> achieved goal (goal_dim,), the goal map,
and, for JAX environments (jit- and vmap-able, one environment per call):
    reset(key) -> (obs (N, obs_dim), state)
    step(key, state, actions (N, ...)) -> (obs, state, done, info)   auto-resets on done
    action_mask(state) -> (N, n) bool
info["success"] is True at the step that ends an episode which reached the goal. Host
(numpy) environments instead offer batched(num_envs) with the same three functions batched
(keys arrive as JAX keys: seed numpy from them). m_g is always a JAX function of the joint
observation, also for host environments: the loop vmaps it.
"""
from typing import NamedTuple


class ActionSpec(NamedTuple):
    kind: str   # "discrete" or "continuous"
    size: int   # number of actions, or action dimensions


def make_env(name: str, **kwargs):
    """An environment by name, e.g. make_env("grid:maze"); kwargs go to its constructor."""
    from minicrl.envs import grid, tag
    known = {"grid:maze": grid.maze, "grid:switches": grid.switches,
             "tag:3": tag.tag3, "tag:6": tag.tag6, "tag:tiny": tag.tiny}
    if name not in known:
        raise ValueError(f"unknown environment {name!r}; known environments: {', '.join(sorted(known))}")
    return known[name](**kwargs)
