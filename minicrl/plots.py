"""Pictures of a run: learning curves and an animation of the agents (matplotlib only)."""
from __future__ import annotations

import math
import textwrap

import jax
import jax.numpy as jnp
import matplotlib
import matplotlib.pyplot as plt
import numpy as np
from matplotlib import animation, ticker

from minicrl import icrl, runner
from minicrl.envs import BatchedEnv

STEPS = ticker.EngFormatter(sep="")   # step counts as 40k, 1.5M: six-digit ticks run together


def smooth(values, window=5):
    """Running mean over the last `window` finite values (deterministic evaluation is noisy)."""
    values = np.asarray(values, float)
    out = np.full_like(values, np.nan)
    finite = np.flatnonzero(np.isfinite(values))
    for n, i in enumerate(finite):
        out[i] = values[finite[max(0, n - window + 1): n + 1]].mean()
    return out


def learning_curve(metrics, path=None, title="ICRL"):
    """Success (deterministic evaluation and training episodes) and critic statistics against
    environment steps. metrics: the dict train() returns. Saves to `path` if given."""
    steps = np.asarray(metrics["env_steps"])
    fig, (ax_s, ax_c) = plt.subplots(1, 2, figsize=(10, 3.8))
    ev = np.asarray(metrics.get("eval_success", [math.nan] * len(steps)), float)
    shown = np.isfinite(ev)
    ax_s.plot(steps[shown], ev[shown], color="tab:blue", alpha=0.3, label="eval (deterministic)")
    ax_s.plot(steps[shown], smooth(ev)[shown], color="tab:blue", label="eval, running mean")
    ax_s.plot(steps, metrics["train_success"], color="tab:orange", alpha=0.7, label="training episodes")
    ax_s.set(xlabel="environment steps", ylabel="success rate", ylim=(-0.02, 1.02), title=title)
    ax_s.xaxis.set_major_formatter(STEPS)
    ax_s.legend(loc="lower right", fontsize=8)
    if "critic_loss" in metrics:
        ax_c.plot(steps, metrics["critic_loss"], color="tab:green", label="critic loss")
        ax_c.set(xlabel="environment steps", ylabel="InfoNCE loss", title="critic")
        ax_c.xaxis.set_major_formatter(STEPS)
        twin = ax_c.twinx()
        twin.plot(steps, metrics["entropy"], color="tab:red", alpha=0.7, label="policy entropy")
        twin.set_ylabel("entropy (nats)")
        lines = ax_c.get_lines() + twin.get_lines()
        ax_c.legend(lines, [line.get_label() for line in lines], loc="upper right", fontsize=8)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def seed_bands(ax, metrics, key="eval_success", label=None, color=None):
    """Mean +- 1 standard deviation over seeds of metrics[key] against environment steps.
    metrics: what train_seeds returns, {name: (S, epochs)}; epochs where no seed has a value
    are skipped (evaluations happen every eval_every epochs)."""
    values = np.asarray(metrics[key], float)                       # (S, epochs)
    steps = np.asarray(metrics["env_steps"], float).reshape(-1, values.shape[-1])[0]
    shown = np.isfinite(values).any(0)
    with np.errstate(all="ignore"):
        mean, std = np.nanmean(values[:, shown], 0), np.nanstd(values[:, shown], 0)
    n = len(values)
    line, = ax.plot(steps[shown], mean, color=color, label=f"{label or key} ({n} seed{'s' * (n != 1)})")
    ax.fill_between(steps[shown], mean - std, mean + std, color=line.get_color(), alpha=0.2)
    ax.set(xlabel="environment steps", ylabel=key.replace("_", " "))
    ax.xaxis.set_major_formatter(STEPS)
    return line


def grid_episodes(env, params, key, config=icrl.Config(), episodes=3):
    """Agents' cells (L, N, 2) along the first `episodes` deterministic episodes of one env,
    and each frame's episode number (L,)."""
    greedy = icrl.make_policy(env.g_star, config, icrl.default_head(env.action_spec), deterministic=True)
    keep = lambda carry, out, mask, done, info: (carry.obs[0], carry.episode_id[0], done[0])
    obs, episode, done = runner.from_reset(icrl.batched(env, 1), greedy, params, key,
                                           episodes * env.episode_limit, keep)
    ends = np.flatnonzero(np.asarray(done))
    length = ends[episodes - 1] + 1 if len(ends) >= episodes else len(done)
    cells = np.asarray(jnp.argmax(obs[:length, :, : env.num_cells], axis=-1))  # (L, N)
    return np.stack(np.divmod(cells, env.shape[1]), axis=-1), np.asarray(episode[:length])


def headline(fig, title):
    """A figure-wide title above the frames' own (what was commanded, what happened)."""
    if title is not None:
        lines = textwrap.wrap(title, 64)
        fig.suptitle("\n".join(lines), fontsize=7, y=0.99, va="top")
        fig.subplots_adjust(top=0.9 - 0.035 * len(lines))   # room for it and the frame's title


def animate(fig, frame, frames, path, fps):
    """frame(i) drawn `frames` times at `fps` frames per second; `path` saves a GIF. The figure
    is closed, so a notebook shows the animation only through its to_jshtml()."""
    anim = animation.FuncAnimation(fig, frame, frames=frames, interval=1000 / fps, blit=False)
    if path is not None:
        anim.save(path, writer=animation.PillowWriter(fps=max(1, round(fps))))
    plt.close(fig)
    return anim


def animate_grid(env, positions, episode, path=None, fps=4, title=None):
    """A GIF of agents (coloured dots) moving through walls (grey) to targets (stars).
    positions: (L, N, 2) cells; episode: (L,) the episode of each frame."""
    fig, ax = plt.subplots(figsize=(3.6, 3.6 * env.shape[0] / env.shape[1]))
    headline(fig, title)
    ax.imshow(env.walls, cmap="Greys", vmin=0, vmax=1.3)
    ax.scatter(env.targets[:, 1], env.targets[:, 0], marker="*", s=260, color="gold", edgecolor="k")
    colors = matplotlib.colormaps["tab10"](np.arange(env.num_agents))
    dots = ax.scatter(positions[0, :, 1], positions[0, :, 0], s=160, c=colors, edgecolor="k")
    ax.set_xticks([]), ax.set_yticks([])

    starts = np.searchsorted(episode, episode)  # first frame of each frame's episode

    def frame(i):
        dots.set_offsets(positions[i][:, ::-1])
        ax.set_title(f"episode {episode[i] + 1}, step {i - starts[i]}")
        return (dots,)

    return animate(fig, frame, len(positions), path, fps)


def tag_states(env, policy, key, steps=None):
    """Snapshots (tag.TagState, a batch of one arena) along `steps` env steps of `policy`
    (default: one episode). policy: (key, obs (1, N, obs_dim)) -> actions (1, N, 2), e.g.
    tag.greedy_policy(env) or icrl.policy(params, env, config)."""
    envs = env.batched(1)
    k_reset, key = jax.random.split(key)
    obs, state = envs.reset(k_reset)
    states = [state]
    for k in jax.random.split(key, steps or env.episode_limit):
        k_act, k_env = jax.random.split(k)
        obs, state, _, _ = envs.step(k_env, state, policy(k_act, obs))
        states.append(state)
    return states


def animate_tag(env, states, path=None, fps=10, max_frames=100, size=200, title=None):
    """An animation of Tag frames rendered by env.render (predators red, prey green). At most
    `max_frames` frames, evenly spaced; `path` saves a GIF. In a notebook show it inline with
    IPython.display.HTML(animate_tag(...).to_jshtml())."""
    every = max(1, math.ceil(len(states) / max_frames))
    shown = states[::every]
    fig, ax = plt.subplots(figsize=(3.4, 3.4))
    headline(fig, title)
    image = ax.imshow(env.render(shown[0], size=size))
    ax.set_xticks([]), ax.set_yticks([])

    def frame(i):
        image.set_data(env.render(shown[i], size=size))
        ax.set_title(f"step {int(shown[i].t[0])}, tags this episode {int(shown[i].episode_tags[0])}", fontsize=9)
        return (image,)

    return animate(fig, frame, len(shown), path, fps / every)


# ---- SMAX-lite battles ----------------------------------------------------------------------
def random_valid(params, key, obs, mask):
    """A policy of uniformly random valid actions (params unused), as icrl.make_policy's are called."""
    return icrl.ActorOut(jax.random.categorical(key, jnp.where(mask, 0.0, -jnp.inf)), None, None)


def one_env(env):
    """A JAX env as a batch of one whose keys pass through unsplit, so that a rollout from
    reset replays env.reset(key) itself, as a demo's GIF promises."""
    add, first = (lambda tree: jax.tree.map(lambda x: x[None], tree)), (lambda tree: jax.tree.map(lambda x: x[0], tree))
    return BatchedEnv(reset=lambda key: add(env.reset(key)),
                      step=lambda key, state, action: add(env.step(key, first(state), action[0])),
                      action_mask=lambda state: env.action_mask(first(state))[None])


def battle_states(env, key, params=None, config=icrl.Config()):
    """The env states of one SMAX-lite episode from reset, up to its last step: the
    deterministic actor commanded g* where params are given, else random valid actions.
    Returns a SmaxState whose leaves are numpy arrays (L, ...). The states are those before
    each step, so the battle's end is among them with end="after" (the default) only."""
    policy = random_valid if params is None else \
        icrl.make_policy(env.g_star, config, icrl.default_head(env.action_spec), deterministic=True)
    keep = lambda carry, out, mask, done, info: (jax.tree.map(lambda x: x[0], carry.env_state), done[0])
    run = jax.jit(lambda params, key: runner.from_reset(one_env(env), policy, params, key, env.episode_limit, keep))
    states, done = jax.tree.map(np.asarray, run(params, key))
    length = int(np.argmax(done)) + 1 if done.any() else len(done)
    return jax.tree.map(lambda x: x[:length], states)


def animate_battle(env, states, path=None, fps=4, max_frames=120, title=None):
    """A battle as an animation, one frame per env step (at most max_frames), drawn by
    env.render. states: what battle_states returns. In a notebook, show it inline with
    IPython.display.HTML(anim.to_jshtml()); path="battle.gif" also saves it."""
    frames = min(len(states.t), max_frames)
    fig, ax = plt.subplots(figsize=(4, 4))
    headline(fig, title)
    N = env.num_agents

    def frame(i):
        state = type(states)(*(x[i] for x in states))
        alive = state.health > 0
        env.render(state, ax, title=f"step {int(state.t)}: {alive[:N].sum()} allies, "
                                    f"{alive[N:].sum()} enemies alive")
        return ()

    return animate(fig, frame, frames, path, fps)
