"""The tanh-squashed Gaussian: continuous actions in [-1, 1]^dim (Tag's), SAC's policy head.

The actor outputs a mean and a log standard deviation per action dimension; the action is
a = tanh(u), u ~ N(mean, std): icrl.tanh_gaussian_head. PPO (minicrl/ppo.py) and IGCBC
(minicrl/igcbc.py) reuse the densities.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp


def gaussian_params(out):
    """Actor output (B, 2 dim) -> mean, log std, each (B, dim); log std clipped to [-5, 2]."""
    mean, log_std = jnp.split(out, 2, axis=-1)
    return mean, jnp.clip(log_std, -5.0, 2.0)


def gaussian_log_density(u, mean, log_std):
    """log N(u; mean, exp(log_std)), coordinate by coordinate: all (B, dim) -> (B, dim)."""
    return -0.5 * (((u - mean) / jnp.exp(log_std)) ** 2 + 2 * log_std + jnp.log(2 * jnp.pi))


def gaussian_entropy(log_std):
    """Entropy of N(mean, exp(log_std)): (B, dim) -> (B,)."""
    return (log_std + 0.5 * jnp.log(2 * jnp.pi * jnp.e)).sum(-1)


def tanh_gaussian_log_prob(u, mean, log_std):
    """log-density of a = tanh(u) where u ~ N(mean, exp(log_std)): (B, dim) -> (B,)."""
    # change of variables through tanh: log(1 - tanh(u)^2), in a form stable for large |u|
    log_det = 2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u))
    return (gaussian_log_density(u, mean, log_std) - log_det).sum(-1)
