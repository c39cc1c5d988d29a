"""How to compare two methods over seeds: a score per run, and the probability of improvement.

RL curves are noisy and seeds are few, so a comparison reports how often one method's run
beats the other's, with a bootstrap interval, rather than the best seed (Agarwal et al.,
"Deep RL at the edge of the statistical precipice", 2021).
"""
from __future__ import annotations

import numpy as np


def final_score(evals, last=3):
    """Score of each run: the mean of its last `last` evaluations (nan entries skipped).
    evals: (epochs,) or (S, epochs) -> () or (S,)."""
    evals = np.asarray(evals, float)
    rows = np.atleast_2d(evals)
    scores = np.array([row[np.isfinite(row)][-last:].mean() if np.isfinite(row).any() else np.nan
                       for row in rows])
    return scores if evals.ndim == 2 else scores[0]


def probability_of_improvement(x, y, resamples=2000, seed=0):
    """P(X > Y) for a run X of method x against a run Y of method y, ties counted as 1/2,
    with a 95% bootstrap interval from resampling the seeds of each method.
    x: (n,), y: (m,) scores -> (p, lo, hi)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    if x.ndim != 1 or y.ndim != 1 or not len(x) or not len(y):
        raise ValueError(f"x and y must be non-empty 1-d arrays of scores, got shapes {x.shape} and {y.shape}")

    def p_of(a, b):  # a: (..., n), b: (..., m) -> (...)
        diff = a[..., :, None] - b[..., None, :]
        return ((diff > 0) + 0.5 * (diff == 0)).mean(axis=(-2, -1))

    rng = np.random.default_rng(seed)
    boot = p_of(x[rng.integers(0, len(x), (resamples, len(x)))],
                y[rng.integers(0, len(y), (resamples, len(y)))])
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return float(p_of(x, y)), float(lo), float(hi)
