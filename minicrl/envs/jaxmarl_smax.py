"""JaxMARL's own SMAX (jaxmarl 0.2.0's HeuristicEnemySMAX) behind the course's env contract,
so that the same learners, configs and seeds train on both engines: make_env("jaxmarl:3m"),
or benchmarks/smax.py --engines smax jaxmarl. Needs the optional extra (pip install -e .[compare]).

JaxMARL's battle is used as it ships: its spawn, world ticks, heuristic enemy, observation
(get_obs, "unit_list"), action mask (get_avail_actions) and time-out. What this wrapper adds,
with the switches of SMAX-lite (minicrl.envs.smax), where the same names mean the same:
    dead_bits  True: a known-dead bit per enemy, read from JaxMARL's state (unit_alive), is
               appended to every ally's observation, as in SMAX-lite; False: JaxMARL's own
               observation (3m: 75 features);
    end        "after": the episode ends one step after the battle, so that ICRL's buffer stores
               the winning observation; "battle": it ends at the battle, as JaxMARL's own
               auto-reset does, and pays the reward there;
    auto-reset on done; info["success"] and info["goal_reached"] (the baselines' sparse reward)
    at the end of a won battle: all enemies dead and an ally alive, the condition of JaxMARL's
    won_battle_bonus; world_state(state) as JaxMARL's MAPPO wrapper builds it
    (get_world_state, then the agent's one-hot); m_g and g_star are SMAX-lite's, since the two
    observations share one layout.
Time-outs are JaxMARL's: is_terminal reads the step counter before it is incremented, so an
episode whose battle does not end lasts 101 steps (SMAX-lite's: 100).
"""
from __future__ import annotations

import contextlib
import dataclasses
import io
from functools import cached_property
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from minicrl.envs import smax

MAPS = ("3m", "2s3z", "8m", "3s_vs_5z", "6h_vs_8z")   # SMAX-lite's scenarios that JaxMARL has


def import_jaxmarl_smax():
    """jaxmarl.environments.smax, or an ImportError that says how to install it."""
    try:
        with contextlib.redirect_stdout(io.StringIO()):   # jaxmarl prints at import
            from jaxmarl.environments import smax as jaxmarl_smax
    except ImportError as error:
        raise ImportError("the JaxMARL engine needs jaxmarl, the optional extra: "
                          "pip install -e '.[compare]'") from error
    return jaxmarl_smax


class JaxmarlState(NamedTuple):
    inner: Any        # JaxMARL's HeuristicEnemySMAX state (its .state is the SMAX battle)
    over: jax.Array   # () bool, the battle ended at the last step (end="after": it ends now)
    won: jax.Array    # () bool, ... and the allies won it


@dataclasses.dataclass(frozen=True)
class JaxmarlSmax:
    scenario: str = "3m"
    dead_bits: bool = True    # append the known-dead bits (False: JaxMARL's observation)
    end: str = "after"        # "after": one step after the battle; "battle": at it (JaxMARL's)
    goal: str = "health"      # m_g, as SMAX-lite's
    is_jax = True

    def __post_init__(self):
        if self.scenario not in MAPS:
            raise ValueError(f"unknown JaxMARL SMAX scenario {self.scenario!r}; known: {', '.join(MAPS)}")
        self.lite                                            # checks dead_bits, end and goal
        self.jaxmarl          # built now, outside any jit: its constant arrays must not be tracers

    @cached_property
    def lite(self):
        """The SMAX-lite env of the same scenario and switches: it owns the layout and m_g."""
        return smax.make(self.scenario, dead_bits=self.dead_bits, end=self.end, goal=self.goal)

    @cached_property
    def jaxmarl(self):
        jaxmarl_smax = import_jaxmarl_smax()
        return jaxmarl_smax.HeuristicEnemySMAX(scenario=jaxmarl_smax.map_name_to_scenario(self.scenario))

    # ---- static facts: those of SMAX-lite, but for the time-out ------------------------
    num_agents = property(lambda self: self.lite.num_agents)
    num_enemies = property(lambda self: self.lite.num_enemies)
    obs_dim = property(lambda self: self.lite.obs_dim)
    action_spec = property(lambda self: self.lite.action_spec)
    goal_dim = property(lambda self: self.lite.goal_dim)
    g_star = property(lambda self: self.lite.g_star)
    columns_without_bits = property(lambda self: self.lite.columns_without_bits)

    @property
    def episode_limit(self):
        return self.jaxmarl.max_steps + 1 + (self.end == "after")

    def m_g(self, obs):
        """SMAX-lite's goal map (the same observation layout): (N, obs_dim) -> (N, 1)."""
        return self.lite.m_g(obs)

    # ---- the contract ------------------------------------------------------------------
    def observe(self, state: JaxmarlState):
        """(N, obs_dim): JaxMARL's get_obs for each ally, then the known-dead bits if dead_bits."""
        N, E = self.num_agents, self.num_enemies
        obs = self.jaxmarl.get_obs(state.inner)
        alive = state.inner.state.unit_alive
        bits = jnp.broadcast_to(~alive[N:], (N, E))[:, :E * self.dead_bits].astype(jnp.float32)
        return jnp.concatenate([jnp.stack([obs[a] for a in self.jaxmarl.agents]), bits], axis=1)

    def reset(self, key):
        _, inner = self.jaxmarl.reset(key)
        state = JaxmarlState(inner, jnp.array(False), jnp.array(False))
        return self.observe(state), state

    def step(self, key, state: JaxmarlState, actions):
        """actions: (N,) ints. Returns (obs, state, done, info), reset on done."""
        actions = self.lite.check_actions(actions)
        k_step, k_reset = jax.random.split(key)
        agents = self.jaxmarl.agents
        _, inner, _, dones, _ = self.jaxmarl.step_env(k_step, state.inner,
                                                      {a: actions[i] for i, a in enumerate(agents)})
        alive, N = inner.state.unit_alive, self.num_agents
        allies_dead, enemies_dead = ~alive[:N].any(), ~alive[N:].any()
        over = allies_dead | enemies_dead
        won = enemies_dead & ~allies_dead
        done, success = smax.episode_end(self.end, state, over, won, dones["__all__"])  # its time-out
        after = JaxmarlState(inner, over, won)
        _, reset_state = self.reset(k_reset)
        next_state = jax.tree.map(lambda r, s: jnp.where(done, r, s), reset_state, after)
        return self.observe(next_state), next_state, done, {"success": success, "goal_reached": success}

    def action_mask(self, state: JaxmarlState):
        """(N, 5 + E) bool, JaxMARL's get_avail_actions."""
        avail = self.jaxmarl.get_avail_actions(state.inner)
        return jnp.stack([avail[a] for a in self.jaxmarl.agents]).astype(bool)

    def world_state(self, state: JaxmarlState):
        """(N, ws_dim): JaxMARL's get_world_state, then the agent's one-hot (its MAPPO wrapper's)."""
        shared = self.jaxmarl.get_world_state(state.inner)
        N = self.num_agents
        return jnp.concatenate([jnp.broadcast_to(shared, (N, shared.shape[0])), jnp.eye(N)], axis=1)


def make(name: str, **kwargs):
    """JaxMARL's SMAX scenario by SMAC name, e.g. make("3m"); kwargs go to JaxmarlSmax."""
    return JaxmarlSmax(scenario=name, **kwargs)
