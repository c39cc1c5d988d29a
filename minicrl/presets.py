"""Every run's hyperparameters, in one table: the CLI, the demos, the benchmarks and the
notebooks read them here, so a run's settings never depend on where it was started.

    presets.config("icrl", "smax:3m", seed=10)   -> icrl.Config with ICRL's SMAX settings
    presets.config("ippo", "grid:maze")          -> ppo.Config with the sweep's ent_coef and lr

PRESETS is keyed by (algorithm, env name) and (algorithm, env family); an env's own entry is
laid over its family's. JaxMARL's SMAX ("jaxmarl:3m") takes SMAX-lite's ("smax:3m"). What a
table leaves out is the learner's Config default. Budgets (epochs, seconds) are each entry
point's own. The measurements behind each choice are in benchmarks/results/, named below.
"""
from __future__ import annotations

import dataclasses

PRESETS = {
    # min_replay = one Tag episode (50 steps), so every column holds a whole episode before training.
    # benchmarks/results/tag.json holds its runs.
    ("icrl", "tag"): dict(num_envs=64, unroll_length=16, updates_per_epoch=16, min_replay=50, eval_every=20),
    # Tuned on smax:3m, seeds 0-1 (held-out seeds 10-12): benchmarks/results/settings_history.txt and
    # smax_tuning_3m.txt. sample_rows="choice" keeps dead allies, who can only stop, out of the
    # entropy target; lr 1e-3 lets alpha fall within minutes; target_entropy 0.5 nats closes the
    # gap between the stochastic and the deterministic win rate.
    ("icrl", "smax"): dict(num_envs=64, unroll_length=25, updates_per_epoch=40, batch_size=256, gamma=0.99,
                           hidden=(256, 256), lr=1e-3, min_replay=50, max_replay=500, sample_rows="choice",
                           target_entropy=0.5, eval_envs=256, eval_every=10),
    # PPO's pre-declared sweep, ent_coef {0, 0.01, 0.05} x lr {3e-4, 1e-3}, tuning seed 0: its
    # tables are in benchmarks/baselines.py's docstring (grids) and benchmarks/results/smax_sweep_2s3z.txt.
    ("ippo", "grid:maze"): dict(ent_coef=0.01, lr=1e-3),
    ("mappo", "grid:maze"): dict(ent_coef=0.05, lr=1e-3),
    ("ippo", "grid:switches"): dict(ent_coef=0.0, lr=3e-4),
    ("mappo", "grid:switches"): dict(ent_coef=0.0, lr=1e-3),
    # on smax:2s3z every setting ended without a win, so the tie kept ppo.Config's defaults
    ("ippo", "smax:2s3z"): dict(ent_coef=0.01, lr=3e-4),
    ("mappo", "smax:2s3z"): dict(ent_coef=0.01, lr=3e-4),
    # an evaluation every ~16k env steps, as ICRL's every 10 epochs of 1,600 on SMAX-lite
    ("ippo", "smax"): dict(eval_envs=256, eval_every=16),
    ("mappo", "smax"): dict(eval_envs=256, eval_every=16),
}

# The paper's scale (Appendix B and its code), for a GPU: 50M env steps = 3151 epochs of
# 256 x 62. Its code takes one pass over the new rows, ~100 x agents gradient steps per epoch;
# 300 is smax:3m's. benchmarks/paper_preset.py measures its FLOPs and memory.
PAPER = dict(hidden=(1024, 1024, 1024, 1024), repr_dim=64, num_envs=256, unroll_length=62,
             batch_size=256, gamma=0.99, lr=3e-4, max_replay=5000, min_replay=1000,
             updates_per_epoch=300, num_epochs=3151, eval_envs=64)


def family(env_name):
    """'smax:3m' -> 'smax'; JaxMARL's SMAX ('jaxmarl:3m') is of SMAX-lite's family."""
    name = env_name.split(":")[0]
    return "smax" if name == "jaxmarl" else name


def settings(algo, env_name):
    """The table's settings for one algorithm on one env: its family's, then its own."""
    own = env_name.replace("jaxmarl:", "smax:", 1)
    return {**PRESETS.get((algo, family(env_name)), {}), **PRESETS.get((algo, own), {})}


def config(algo, env_name, **changes):
    """The learner's Config for `env_name` with the table's settings, then `changes`; checked."""
    from minicrl import icrl, ppo
    learner = icrl if algo == "icrl" else ppo
    if algo not in ("icrl", *ppo.ALGOS):
        raise ValueError(f"algo must be one of {('icrl', *ppo.ALGOS)}, got {algo!r}")
    fields = {f.name for f in dataclasses.fields(learner.Config)}
    unknown = set(changes) - fields
    if unknown:
        raise ValueError(f"{algo}'s Config has no field {', '.join(sorted(unknown))}")
    config = learner.Config(**{"env": env_name, **settings(algo, env_name), **changes})
    learner.check_config(config)
    return config
