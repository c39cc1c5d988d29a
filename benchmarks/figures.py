"""The README's front picture: ICRL learning both grid tasks over seeds, with no reward, and
the paths the learned agents take. Trains 4 seeds of each task together (train_seeds).

    python benchmarks/figures.py [--out docs/front.png] [--seeds 4]
"""
import argparse
import pathlib

import jax
import matplotlib
import matplotlib.pyplot as plt
import numpy as np

from minicrl import icrl, plots
from minicrl.envs import make_env

EPOCHS = {"grid:maze": 120, "grid:switches": 200}


def draw_paths(ax, env, positions, episode):
    """The first episode's path of each agent over the walls; stars mark the targets."""
    first = positions[episode == episode[0]]                      # (L, N, 2)
    ax.imshow(env.walls, cmap="Greys", vmin=0, vmax=1.3)
    ax.scatter(env.targets[:, 1], env.targets[:, 0], marker="*", s=300, color="gold", edgecolor="k", zorder=3)
    for i, color in enumerate(matplotlib.colormaps["tab10"](np.arange(env.num_agents))):
        rows, cols = first[:, i, 0], first[:, i, 1]
        ax.plot(cols, rows, color=color, lw=2.5, alpha=0.8)
        ax.scatter(cols[0], rows[0], s=120, color=color, edgecolor="k", zorder=4, label=f"agent {i + 1} start")
    agents = "1 agent" if env.num_agents == 1 else f"{env.num_agents} agents"
    ax.set(xticks=[], yticks=[], title=f"{agents}, learned policy: goal in {len(first) - 1} steps")


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("docs/front.png"))
    parser.add_argument("--seeds", type=int, default=4)
    args = parser.parse_args()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), gridspec_kw={"width_ratios": [1.6, 1, 1]})
    for name, ax_path in zip(EPOCHS, axes[1:]):
        config = icrl.Config(env=name, num_epochs=EPOCHS[name], eval_every=5, verbose=False)
        keys = jax.random.split(jax.random.PRNGKey(0), args.seeds)
        params, metrics = icrl.train_seeds(config, keys)
        plots.seed_bands(axes[0], metrics, label=name)
        env = make_env(name)
        seed0 = jax.tree.map(lambda x: x[0], params)
        positions, episode = plots.grid_episodes(env, seed0, jax.random.PRNGKey(1), config, episodes=1)
        draw_paths(ax_path, env, positions, episode)
        ax_path.set_title(f"{name}: " + ax_path.get_title(), fontsize=9)
    axes[0].set(ylim=(-0.02, 1.02), ylabel="success (deterministic eval)",
                title="ICRL, no reward: success, mean ± 1 sd over seeds")
    axes[0].legend(loc="lower right")
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=100)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
