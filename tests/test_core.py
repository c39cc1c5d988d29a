"""Unit tests of the ICRL core (minicrl/icrl.py) and the grid worlds (minicrl/envs).

Every numerical check compares against an independent numpy reference written here, on
several seeded random inputs. Run:
    MINICRL_FAST=1 JAX_PLATFORMS=cpu .venv/bin/python -m pytest tests/test_core.py -q
"""
from __future__ import annotations

import functools
import math
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from minicrl import icrl, runner
from minicrl.envs import ActionSpec, make_env
from minicrl.envs.grid import MOVES, GridState
from minicrl.envs.smax import SCENARIOS as SMAX_SCENARIOS


# Jitted wrappers, built once: on CPU, op-by-op (eager) dispatch compiles every primitive for
# every new shape and is several times slower than one jit per shape.
INFONCE = jax.jit(icrl.infonce_loss, static_argnums=1)
ENERGY = jax.jit(icrl.energy)
SAMPLE_FUTURE = jax.jit(icrl.sample_future_indices, static_argnums=2)
SAMPLE_FUTURE_MANY = jax.jit(jax.vmap(icrl.sample_future_indices, in_axes=(0, None, None)),
                             static_argnums=2)
DISCRETE_HEAD = jax.jit(icrl.discrete_head, static_argnums=(3, 4))
DISCRETE_HEAD_MANY = jax.jit(jax.vmap(icrl.discrete_head, in_axes=(0, None, None, None, None)),
                             static_argnums=(3, 4))
TANH_HEAD = jax.jit(icrl.tanh_gaussian_head, static_argnums=(3, 4))
TANH_HEAD_MANY = jax.jit(jax.vmap(icrl.tanh_gaussian_head, in_axes=(0, None, None, None, None)),
                         static_argnums=(3, 4))
GUMBEL = jax.jit(icrl.gumbel_softmax)
INIT_PARAMS = jax.jit(icrl.init_params, static_argnums=(1, 2, 3, 4))
INIT_BUFFER = jax.jit(icrl.init_buffer, static_argnums=0)
ADD_TO_BUFFER = jax.jit(icrl.add_to_buffer)
SAMPLE_BATCH = jax.jit(icrl.sample_batch, static_argnums=3)


@jax.jit
def ENERGY_GRADS(x):
    """Gradients of energy at distance 0: d/dx sum energy(x, x), and d/dphi, d/dpsi of its trace."""
    g_both = jax.grad(lambda p: icrl.energy(p, p).sum())(x)
    g_phi, g_psi = jax.grad(lambda p, q: jnp.trace(icrl.energy(p, q)), argnums=(0, 1))(x, x)
    return g_both, g_phi, g_psi


@jax.jit
def STRAIGHT_THROUGH_GRADS(key, logits, tau, w):
    """d/dlogits of sum(w * hard), sum(w * soft) and sum(w * onehot critic action of the head)."""
    g_hard = jax.grad(lambda l: (w * icrl.gumbel_softmax(key, l, tau)[0]).sum())(logits)
    g_soft = jax.grad(lambda l: (w * icrl.gumbel_softmax(key, l, tau)[1]).sum())(logits)
    head = lambda l: icrl.discrete_head(key, l, None, icrl.Config(critic_action="onehot", tau=tau), False)
    g_head = jax.grad(lambda l: (w * head(l).critic_action).sum())(logits)
    return g_hard, g_soft, g_head


# ----------------------------------------------------------------------------------------
# numpy references
# ----------------------------------------------------------------------------------------
def np_logsumexp(x, axis):
    x = np.asarray(x, np.float64)
    m = x.max(axis=axis, keepdims=True)
    return (m + np.log(np.exp(x - m).sum(axis=axis, keepdims=True))).squeeze(axis)


def np_infonce(logits, kind, penalty):
    logits = np.asarray(logits, np.float64)
    diag = np.diagonal(logits)
    row = np_logsumexp(logits, 1)
    col = np_logsumexp(logits, 0)
    forward = np.mean(row - diag)
    backward = np.mean(col - diag)
    loss = {"forward": forward, "backward": backward, "symmetric": forward + backward}[kind]
    return loss + penalty * np.mean(row**2)


def np_softmax(x, axis=-1):
    x = np.asarray(x, np.float64)
    e = np.exp(x - x.max(axis=axis, keepdims=True))
    return e / e.sum(axis=axis, keepdims=True)


def np_episode_ends(ids):
    """Last index of the run of equal ids (per column) that each step belongs to."""
    ids = np.asarray(ids)
    T, B = ids.shape
    ends = np.empty((T, B), np.int64)
    ends[T - 1] = T - 1
    for t in range(T - 2, -1, -1):
        ends[t] = np.where(ids[t] == ids[t + 1], ends[t + 1], t)
    return ends


def truncated_geometric(gamma, L):
    """P(k) for k = 1..L, proportional to gamma^(k-1)."""
    p = gamma ** np.arange(L, dtype=np.float64)
    return p / p.sum()


# ----------------------------------------------------------------------------------------
# 1. InfoNCE
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["forward", "backward", "symmetric"])
@pytest.mark.parametrize("penalty", [0.0, 0.1])
@pytest.mark.parametrize("B,scale,seed", [(1, 1.0, 0), (2, 1.0, 1), (7, 3.0, 2), (32, 1.0, 3),
                                          (64, 30.0, 4)])
def test_infonce_matches_numpy(kind, penalty, B, scale, seed):
    rng = np.random.default_rng(seed)
    logits = (scale * rng.normal(size=(B, B)) - 2.0).astype(np.float32)
    got = float(INFONCE(jnp.asarray(logits), kind, penalty))
    want = np_infonce(logits, kind, penalty)
    assert np.isfinite(got), f"loss is not finite: {got}"
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-4 * max(1.0, scale),
                               err_msg=f"{kind} InfoNCE, penalty {penalty}, B={B}")


def test_infonce_under_jit_and_grad_matches_numpy():
    rng = np.random.default_rng(10)
    logits = rng.normal(size=(6, 6)).astype(np.float32)
    got = float(INFONCE(jnp.asarray(logits), "symmetric", 0.1))
    np.testing.assert_allclose(got, np_infonce(logits, "symmetric", 0.1), rtol=1e-5, atol=1e-5)
    # gradient of forward InfoNCE without penalty: softmax(rows) - I, divided by B
    g = jax.jit(jax.grad(lambda l: icrl.infonce_loss(l, "forward", 0.0)))(jnp.asarray(logits))
    np.testing.assert_allclose(np.asarray(g), (np_softmax(logits, 1) - np.eye(6)) / 6, atol=1e-6)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_forward_infonce_is_row_shift_invariant_only_without_penalty(seed):
    rng = np.random.default_rng(seed)
    B = 16
    logits = rng.normal(size=(B, B)).astype(np.float32)
    shift = rng.uniform(-5, 5, size=(B, 1)).astype(np.float32)
    shifted = logits + shift
    base = float(INFONCE(jnp.asarray(logits), "forward", 0.0))
    moved = float(INFONCE(jnp.asarray(shifted), "forward", 0.0))
    assert abs(base - moved) < 1e-4, f"forward InfoNCE changed under a row shift: {base} vs {moved}"
    with_pen = float(INFONCE(jnp.asarray(logits), "forward", 0.1))
    with_pen_moved = float(INFONCE(jnp.asarray(shifted), "forward", 0.1))
    assert abs(with_pen - with_pen_moved) > 1e-2, (
        f"the logsumexp penalty should break row-shift invariance: {with_pen} vs {with_pen_moved}")
    # and the backward loss is invariant to a shift of each column instead
    col_shift = rng.uniform(-5, 5, size=(1, B)).astype(np.float32)
    b0 = float(INFONCE(jnp.asarray(logits), "backward", 0.0))
    b1 = float(INFONCE(jnp.asarray(logits + col_shift), "backward", 0.0))
    assert abs(b0 - b1) < 1e-4, f"backward InfoNCE changed under a column shift: {b0} vs {b1}"


# ----------------------------------------------------------------------------------------
# 2. Energy
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("B,K,d,seed", [(1, 1, 1, 0), (5, 3, 4, 1), (16, 16, 64, 2), (8, 20, 2, 3)])
def test_energy_is_negative_distance(B, K, d, seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(B, d)).astype(np.float32)
    b = rng.normal(size=(K, d)).astype(np.float32)
    got = np.asarray(ENERGY(jnp.asarray(a), jnp.asarray(b)))
    want = -np.linalg.norm(a[:, None, :].astype(np.float64) - b[None, :, :], axis=-1)
    assert got.shape == (B, K), f"energy shape {got.shape}, expected {(B, K)}"
    np.testing.assert_allclose(got, want, atol=1e-3, rtol=1e-4, err_msg="energy != -||phi_i - psi_j||")


@pytest.mark.parametrize("seed", [0, 1])
def test_energy_gradient_finite_at_zero_distance(seed):
    rng = np.random.default_rng(seed)
    x = jnp.asarray(rng.normal(size=(6, 8)).astype(np.float32))
    e = np.asarray(ENERGY(x, x))
    assert np.all(np.abs(np.diagonal(e)) < 1e-2), f"self-distance should be ~0, got {np.diagonal(e)}"
    g_both, g_phi, g_psi = ENERGY_GRADS(x)
    for name, g in [("d/dx energy(x, x)", g_both), ("d/dphi", g_phi), ("d/dpsi", g_psi)]:
        assert np.all(np.isfinite(np.asarray(g))), f"{name} is not finite at distance 0"
    # the diagonal alone (distance exactly 0) has a ~zero gradient, not a huge one
    assert float(jnp.abs(g_phi).max()) < 1.0, f"gradient at distance 0 is large: {jnp.abs(g_phi).max()}"


@pytest.mark.parametrize("phi_shape,psi_shape", [((4, 3), (4, 5)), ((4,), (4, 3)),
                                                 ((4, 3), (2, 4, 3)), ((2, 2, 3), (2, 3))])
def test_energy_shape_errors(phi_shape, psi_shape):
    with pytest.raises(ValueError, match="energy expects"):
        icrl.energy(jnp.zeros(phi_shape), jnp.zeros(psi_shape))


# ----------------------------------------------------------------------------------------
# 3. Hindsight relabeling
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("gamma,seed", [(0.5, 0), (0.9, 1), (0.97, 2)])
def test_future_offsets_follow_truncated_geometric_long_episode(gamma, seed):
    T, B = 200, 1000
    ids = jnp.zeros((T, B), jnp.int32)                     # one long episode per column
    future = np.asarray(SAMPLE_FUTURE(jax.random.PRNGKey(seed), ids, gamma))
    t = np.arange(T)[:, None]
    k = future - t
    assert np.all(k[:-1] >= 1) and np.all(future <= T - 1), "offsets must be 1..L"
    assert np.all(future[-1] == T - 1), "the last row has no future: t' must equal t"
    rows = np.arange(0, 100)                               # steps with L = 199 .. 100 left
    offs = k[rows].ravel()
    n = offs.size
    K = 60
    expected = np.zeros(K + 1)
    for L in T - 1 - rows:                                 # exact (barely truncated) reference
        expected[1:] += truncated_geometric(gamma, L)[:K]
    expected /= len(rows)
    freq = np.bincount(offs, minlength=T)[: K + 1] / n
    tol = 5 * np.sqrt(expected * (1 - expected) / n) + 2e-4
    worst = np.argmax(np.abs(freq - expected) - tol)
    assert np.all(np.abs(freq - expected) <= tol), (
        f"gamma={gamma}: P(k={worst}) empirical {freq[worst]:.4f} vs geometric {expected[worst]:.4f}")
    # chi-square over the bins with enough mass (tail merged into one bin)
    counts = np.bincount(offs, minlength=T).astype(float)
    exp_full = np.zeros(T)
    for L in T - 1 - rows:
        exp_full[1: L + 1] += truncated_geometric(gamma, L)
    exp_full *= n / len(rows)
    keep = exp_full >= 20
    obs_b = np.append(counts[keep], counts[~keep].sum())
    exp_b = np.append(exp_full[keep], exp_full[~keep].sum())
    obs_b, exp_b = obs_b[exp_b > 0], exp_b[exp_b > 0]
    chi2, dof = ((obs_b - exp_b) ** 2 / exp_b).sum(), len(obs_b) - 1
    assert chi2 < dof + 6 * math.sqrt(2 * dof) + 10, f"gamma={gamma}: chi2 {chi2:.1f} with {dof} dof"
    # mean offset of the untruncated geometric is 1 / (1 - gamma)
    if gamma <= 0.9:
        assert abs(offs.mean() - 1 / (1 - gamma)) < 0.05 / (1 - gamma), f"mean offset {offs.mean()}"


@pytest.mark.parametrize("gamma,seed", [(0.3, 0), (0.9, 1), (0.999, 2)])
def test_future_offsets_truncated_short_episodes(gamma, seed):
    T, B = 400, 500
    ids = jnp.asarray(np.broadcast_to((np.arange(T) // 4)[:, None], (T, B)).astype(np.int32))
    future = np.asarray(SAMPLE_FUTURE(jax.random.PRNGKey(seed), ids, gamma))
    k = future - np.arange(T)[:, None]
    phase = np.arange(T) % 4                               # steps left L = 3 - phase
    for ph, L in [(0, 3), (1, 2)]:
        offs = k[phase == ph].ravel()
        assert offs.min() >= 1 and offs.max() <= L, f"L={L}: offsets outside 1..{L}"
        freq = np.bincount(offs, minlength=L + 1)[1:] / offs.size
        want = truncated_geometric(gamma, L)
        np.testing.assert_allclose(freq, want, atol=0.01,
                                   err_msg=f"gamma={gamma}, L={L}: truncated geometric mismatch")
    assert np.all(k[phase == 2] == 1), "with one step left, t' must be t + 1"
    assert np.all(k[phase == 3] == 0), "the last step of an episode must keep t' = t"


def random_episode_ids(rng, T, B, p_boundary, max_filler):
    """Nondecreasing ids per column with random boundaries, -1 filler rows on top."""
    ids = np.empty((T, B), np.int32)
    for b in range(B):
        col = rng.integers(0, 5) + np.cumsum(rng.random(T) < p_boundary)
        filler = rng.integers(0, max_filler + 1)
        col[:filler] = -1
        ids[:, b] = col
    return ids


@pytest.mark.parametrize("seed,gamma,p_boundary", [(0, 0.9, 0.1), (1, 0.5, 0.4), (2, 0.99, 0.05),
                                                   (3, 0.9, 0.8)])
def test_future_indices_never_cross_episode_boundaries(seed, gamma, p_boundary):
    rng = np.random.default_rng(seed)
    T, B = 64, 200
    ids = random_episode_ids(rng, T, B, p_boundary, max_filler=20)
    ends = np_episode_ends(ids)
    t = np.broadcast_to(np.arange(T)[:, None], (T, B))
    cols = np.broadcast_to(np.arange(B)[None], (T, B))
    futures = np.asarray(SAMPLE_FUTURE_MANY(jax.random.split(jax.random.PRNGKey(seed), 5),
                                            jnp.asarray(ids), gamma))
    for future in futures:
        assert future.shape == (T, B) and np.issubdtype(future.dtype, np.integer)
        has_future = ends > t
        assert np.all(future[has_future] > t[has_future]), "t' must be later than t when it can be"
        assert np.all(future[has_future] <= ends[has_future]), "t' ran past the episode's end"
        assert np.all(ids[future, cols] == ids), "t' crossed into another episode"
        assert np.all(future[~has_future] == t[~has_future]), "without a later step t' must equal t"
        filler = ids == -1
        assert np.all(ids[future[filler], cols[filler]] == -1), "filler rows mixed with real rows"


def test_future_indices_edge_cases():
    ids = np.array([
        # col0: length-1 episode at t=2   col1: filler on top   col2: boundary at buffer end
        [0, -1, 0, 5],
        [0, -1, 0, 5],
        [1, -1, 0, 5],
        [2, 0, 0, 5],
        [2, 0, 0, 5],
        [2, 0, 1, 5],
    ], np.int32)
    T = ids.shape[0]
    keys = jax.random.split(jax.random.PRNGKey(0), 300)
    futures = np.asarray(SAMPLE_FUTURE_MANY(keys, jnp.asarray(ids), 0.9))
    assert futures.shape == (300, T, 4)
    assert np.all(futures[:, 2, 0] == 2), "a length-1 episode must keep t' = t"
    assert set(futures[:, 0, 0]) == {1}, "t=0 of col0 has exactly one later step (t=1)"
    assert np.all(futures[:, T - 1] == T - 1), "the last buffer row has no future"
    assert np.all((futures[:, :2, 1] >= 1) & (futures[:, :2, 1] <= 2)), "filler rows left the filler"
    assert np.all(futures[:, 2, 1] == 2), "the last filler row must not point at real rows"
    assert np.all((futures[:, 3:5, 1] > np.arange(3, 5)) & (futures[:, 3:5, 1] <= 5))
    assert np.all(futures[:, 4, 2] == 4), "a step right before a boundary at the end keeps t' = t"
    assert set(futures[:, 0, 2]) == {1, 2, 3, 4}, "all of 1..4 should be reachable from t=0"
    assert set(futures[:, 0, 3]) == {1, 2, 3, 4, 5}
    # a single-row buffer: nothing has a future
    one = np.asarray(SAMPLE_FUTURE(jax.random.PRNGKey(1), jnp.zeros((1, 3), jnp.int32), 0.9))
    np.testing.assert_array_equal(one, np.zeros((1, 3)))


@pytest.mark.parametrize("gamma", [0.0, 1.0, 1.5, -0.1, float("nan")])
def test_future_indices_reject_bad_gamma(gamma):
    with pytest.raises(ValueError, match="gamma"):
        icrl.sample_future_indices(jax.random.PRNGKey(0), jnp.zeros((4, 2), jnp.int32), gamma)


@pytest.mark.parametrize("ids", [jnp.zeros((4, 2), jnp.float32), jnp.zeros((4,), jnp.int32),
                                 jnp.zeros((4, 2, 1), jnp.int32), np.zeros((3, 3), np.float64)])
def test_future_indices_reject_bad_episode_ids(ids):
    with pytest.raises(ValueError, match="episode_id"):
        icrl.sample_future_indices(jax.random.PRNGKey(0), ids, 0.9)


# ----------------------------------------------------------------------------------------
# 4. Discrete action head and Gumbel-softmax
# ----------------------------------------------------------------------------------------
def random_logits(seed, B=16, n=5, scale=2.0):
    return jnp.asarray((scale * np.random.default_rng(seed).normal(size=(B, n))).astype(np.float32))


@pytest.mark.parametrize("tau", [0.5, 1.0, 2.0])
@pytest.mark.parametrize("mask_kind", ["none", "empty"])
def test_relaxed_critic_action_is_gumbel_softmax(tau, mask_kind):
    logits = random_logits(0)
    B, n = logits.shape
    mask = None if mask_kind == "none" else jnp.ones((B, 0), bool)
    cfg = icrl.Config(critic_action="relaxed", tau=tau)
    not_one_hot = 0
    for i, key in enumerate(jax.random.split(jax.random.PRNGKey(1), 4)):
        out = DISCRETE_HEAD(key, logits, mask, cfg, False)
        want = np_softmax((np.asarray(logits) + np.asarray(jax.random.gumbel(key, (B, n)))) / tau)
        soft = np.asarray(out.critic_action)
        np.testing.assert_allclose(soft, want, atol=1e-5, err_msg=f"relaxed action, key {i}, tau {tau}")
        np.testing.assert_allclose(soft.sum(-1), 1.0, atol=1e-5, err_msg="relaxed action must sum to 1")
        np.testing.assert_array_equal(np.argmax(soft, -1), np.asarray(out.action),
                                      err_msg="executed action must be the argmax of the relaxed one")
        assert out.action.shape == (B,) and jnp.issubdtype(out.action.dtype, jnp.integer)
        not_one_hot += int((soft.max(-1) < 0.99).sum())
        # log_prob is E_pi[log pi] = -entropy of softmax(logits), the same for every key
        p = np_softmax(logits)
        np.testing.assert_allclose(np.asarray(out.log_prob), (p * np.log(p)).sum(-1), atol=1e-5)
    assert not_one_hot > 0, "the relaxed critic action should not be one-hot in general"


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_onehot_and_softmax_critic_actions(seed):
    logits = random_logits(seed)
    B, n = logits.shape
    cfg_hot = icrl.Config(critic_action="onehot")
    cfg_soft = icrl.Config(critic_action="softmax")
    cfg_rel = icrl.Config(critic_action="relaxed")
    probs = np.asarray(jax.nn.softmax(logits, axis=-1))
    seen_soft = []
    for key in jax.random.split(jax.random.PRNGKey(seed + 10), 3):
        hot = DISCRETE_HEAD(key, logits, None, cfg_hot, False)
        np.testing.assert_allclose(np.asarray(hot.critic_action),
                                   np.eye(n)[np.asarray(hot.action)], atol=1e-6,
                                   err_msg="onehot critic action must be one_hot(executed action)")
        rel = DISCRETE_HEAD(key, logits, None, cfg_rel, False)
        np.testing.assert_array_equal(np.asarray(hot.action), np.asarray(rel.action),
                                      err_msg="the critic view must not change the executed action")
        sm = DISCRETE_HEAD(key, logits, None, cfg_soft, False)
        np.testing.assert_allclose(np.asarray(sm.critic_action), probs, atol=1e-6,
                                   err_msg="softmax critic action must be softmax(logits)")
        seen_soft.append(np.asarray(sm.critic_action))
    np.testing.assert_array_equal(seen_soft[0], seen_soft[1], err_msg="softmax view must be noise-free")
    np.testing.assert_array_equal(seen_soft[0], seen_soft[2])
    det = DISCRETE_HEAD(jax.random.PRNGKey(0), logits, None, cfg_rel, True)
    np.testing.assert_array_equal(np.asarray(det.action), np.argmax(np.asarray(logits), -1),
                                  err_msg="deterministic mode must pick argmax(logits)")


@pytest.mark.parametrize("seed,tau", [(0, 1.0), (1, 0.5), (2, 3.0)])
def test_gumbel_softmax_straight_through_gradient(seed, tau):
    logits = random_logits(seed, B=8, n=6)
    w = jnp.asarray(np.random.default_rng(seed + 100).normal(size=logits.shape).astype(np.float32))
    key = jax.random.PRNGKey(seed)
    hard, soft = GUMBEL(key, logits, tau)
    np.testing.assert_allclose(np.asarray(hard), np.eye(6)[np.argmax(np.asarray(soft), -1)], atol=1e-6,
                               err_msg="hard must be the one-hot of argmax(soft)")
    g_hard, g_soft, g_head = STRAIGHT_THROUGH_GRADS(key, logits, tau, w)
    assert float(jnp.abs(g_hard).max()) > 1e-4, "straight-through gradient vanished"
    np.testing.assert_allclose(np.asarray(g_hard), np.asarray(g_soft), atol=1e-6,
                               err_msg="straight-through gradient must equal the soft gradient")
    # and through the head: the onehot critic action is differentiable (straight-through)
    np.testing.assert_allclose(np.asarray(g_head), np.asarray(g_soft), atol=1e-6)


@pytest.mark.parametrize("tau", [1.0, 0.3])
def test_executed_action_frequencies_match_softmax(tau):
    logits = jnp.asarray(np.array([[0.0, 0.0, 0.0, 0.0, 0.0],
                                   [2.0, 1.0, 0.0, -1.0, -2.0],
                                   [-3.0, 1.5, 1.4, 0.0, 0.5],
                                   [5.0, 4.0, -1.0, 0.0, 4.5]], np.float32))
    cfg = icrl.Config(tau=tau)
    N = 20000
    keys = jax.random.split(jax.random.PRNGKey(7), N)
    actions = np.asarray(DISCRETE_HEAD_MANY(keys, logits, None, cfg, False).action)
    probs = np_softmax(logits)
    for r in range(logits.shape[0]):
        freq = np.bincount(actions[:, r], minlength=5) / N
        tol = 5 * np.sqrt(probs[r] * (1 - probs[r]) / N) + 1e-3
        assert np.all(np.abs(freq - probs[r]) <= tol), (
            f"row {r}, tau {tau}: frequencies {np.round(freq, 3)} vs softmax {np.round(probs[r], 3)}")


# ----------------------------------------------------------------------------------------
# 5. Action masks
# ----------------------------------------------------------------------------------------
def random_mask(rng, B, n, p_valid=0.4):
    mask = rng.random((B, n)) < p_valid
    mask[np.arange(B), rng.integers(0, n, B)] = True      # at least one valid action per row
    return mask


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_masked_actions_are_never_taken(seed):
    rng = np.random.default_rng(seed)
    B, n = 12, 6
    mask = random_mask(rng, B, n)
    mask[0] = False
    mask[0, 3] = True                                      # one row with a single valid action
    # make masked actions tempting: they get the largest logits
    logits = rng.normal(size=(B, n)) + 4.0 * ~mask
    logits = jnp.asarray(logits.astype(np.float32))
    jmask = jnp.asarray(mask)
    N = 2000
    keys = jax.random.split(jax.random.PRNGKey(seed), N)
    for critic_action in icrl.CRITIC_ACTIONS:
        cfg = icrl.Config(critic_action=critic_action)
        out = DISCRETE_HEAD_MANY(keys, logits, jmask, cfg, False)
        actions = np.asarray(out.action)                   # (N, B)
        taken_valid = np.take_along_axis(np.broadcast_to(mask, (N, B, n)), actions[..., None], -1)
        assert np.all(taken_valid), f"{critic_action}: a masked action was executed"
        assert np.all(actions[:, 0] == 3), "a row with a single valid action must always take it"
        seen = np.asarray(out.critic_action)
        assert np.all(np.abs(seen[:, ~mask]) < 1e-6), f"{critic_action}: mass on masked entries"
        np.testing.assert_allclose(seen.sum(-1), 1.0, atol=1e-5)
        assert np.all(np.isfinite(np.asarray(out.log_prob))), "log_prob not finite under a mask"
    # executed frequencies follow the softmax over the valid actions only
    masked = np.where(mask, np.asarray(logits), -np.inf)
    probs = np_softmax(masked)
    for r in range(B):
        freq = np.bincount(actions[:, r], minlength=n) / N
        assert np.all(np.abs(freq - probs[r]) < 5 * np.sqrt(probs[r] * (1 - probs[r]) / N) + 2e-3), (
            f"row {r}: {np.round(freq, 3)} vs {np.round(probs[r], 3)}")
    p = probs
    want_logp = np.where(mask, p * np.log(np.where(mask, p, 1.0)), 0.0).sum(-1)
    np.testing.assert_allclose(np.asarray(out.log_prob[0]), want_logp, atol=1e-5,
                               err_msg="log_prob must be E[log pi] of the masked policy")


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_deterministic_picks_best_valid_action(seed):
    rng = np.random.default_rng(seed)
    B, n = 32, 7
    mask = random_mask(rng, B, n)
    logits = rng.normal(size=(B, n)).astype(np.float32) + 3.0 * ~mask
    out = DISCRETE_HEAD(jax.random.PRNGKey(seed), jnp.asarray(logits), jnp.asarray(mask),
                        icrl.Config(), True)
    want = np.argmax(np.where(mask, logits, -np.inf), -1)
    np.testing.assert_array_equal(np.asarray(out.action), want,
                                  err_msg="deterministic mode must pick the argmax among valid actions")


# ----------------------------------------------------------------------------------------
# 6. tanh-Gaussian head
# ----------------------------------------------------------------------------------------
def np_tanh_gaussian_logp(a, mean, log_std):
    a, mean, log_std = (np.asarray(x, np.float64) for x in (a, mean, log_std))
    log_std = np.clip(log_std, -5.0, 2.0)
    u = np.arctanh(a)
    std = np.exp(log_std)
    gauss = -0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * np.log(2 * np.pi)
    return (gauss - np.log(1.0 - a**2)).sum(-1)


@pytest.mark.parametrize("seed,dim", [(0, 1), (1, 3), (2, 6)])
def test_tanh_gaussian_log_prob_matches_numpy(seed, dim):
    rng = np.random.default_rng(seed)
    B = 64
    mean = rng.uniform(-1, 1, (B, dim)).astype(np.float32)
    log_std = rng.uniform(-3, -0.5, (B, dim)).astype(np.float32)
    out_vec = jnp.asarray(np.concatenate([mean, log_std], -1))
    for key in jax.random.split(jax.random.PRNGKey(seed), 3):
        out = TANH_HEAD(key, out_vec, None, icrl.Config(), False)
        a = np.asarray(out.action)
        assert a.shape == (B, dim)
        assert np.all(np.abs(a) < 1.0), "tanh-Gaussian actions must lie in (-1, 1)"
        np.testing.assert_array_equal(np.asarray(out.critic_action), a)
        np.testing.assert_allclose(np.asarray(out.log_prob), np_tanh_gaussian_logp(a, mean, log_std),
                                   atol=2e-3 * dim, rtol=1e-4, err_msg="tanh-Gaussian log density")


def test_tanh_gaussian_samples_have_the_right_pre_tanh_moments():
    mean = np.array([[0.3, -0.8]], np.float32)
    log_std = np.array([[-1.0, -2.0]], np.float32)
    out_vec = jnp.asarray(np.concatenate([mean, log_std], -1))
    keys = jax.random.split(jax.random.PRNGKey(3), 8000)
    a = np.asarray(TANH_HEAD_MANY(keys, out_vec, None, icrl.Config(), False).action)
    u = np.arctanh(a.astype(np.float64))[:, 0]             # (N, 2)
    np.testing.assert_allclose(u.mean(0), mean[0], atol=0.02)
    np.testing.assert_allclose(u.std(0), np.exp(log_std[0]), rtol=0.05)


@pytest.mark.parametrize("seed", [0, 1])
def test_tanh_gaussian_deterministic_and_log_std_clipping(seed):
    rng = np.random.default_rng(seed)
    mean = rng.uniform(-2, 2, (10, 2)).astype(np.float32)
    log_std = rng.uniform(-1, 1, (10, 2)).astype(np.float32)
    head = lambda m, s: TANH_HEAD(jax.random.PRNGKey(seed), jnp.asarray(np.concatenate([m, s], -1)),
                                  None, icrl.Config(), True)
    out = head(mean, log_std)
    np.testing.assert_allclose(np.asarray(out.action), np.tanh(mean), atol=1e-6,
                               err_msg="deterministic action must be tanh(mean)")
    want = (-log_std - 0.5 * np.log(2 * np.pi) - np.log(1 - np.tanh(mean.astype(np.float64)) ** 2)).sum(-1)
    np.testing.assert_allclose(np.asarray(out.log_prob), want, atol=1e-3)
    # log std is clipped to [-5, 2]
    np.testing.assert_allclose(np.asarray(head(mean, np.full_like(log_std, 7.0)).log_prob),
                               np.asarray(head(mean, np.full_like(log_std, 2.0)).log_prob), atol=1e-5)
    np.testing.assert_allclose(np.asarray(head(mean, np.full_like(log_std, -9.0)).log_prob),
                               np.asarray(head(mean, np.full_like(log_std, -5.0)).log_prob), atol=1e-4)


# ----------------------------------------------------------------------------------------
# 7. Save / load
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("spec,hidden,seed", [(ActionSpec("discrete", 5), (128, 128), 0),
                                              (ActionSpec("continuous", 3), (8,) * 11, 1)])
def test_save_load_round_trip(tmp_path, spec, hidden, seed):
    cfg = icrl.Config(hidden=hidden, repr_dim=16)
    params = INIT_PARAMS(jax.random.PRNGKey(seed), 10, spec, 7, cfg)
    params["log_alpha"] = jnp.asarray(-0.37)               # a non-default scalar leaf
    path = tmp_path / "p.npz"
    icrl.save(path, params)
    loaded = icrl.load(path)
    assert jax.tree.structure(loaded) == jax.tree.structure(params), (
        f"tree structure changed:\n{jax.tree.structure(loaded)}\nvs\n{jax.tree.structure(params)}")
    for (p, a), b in zip(jax.tree_util.tree_flatten_with_path(params)[0], jax.tree.leaves(loaded)):
        assert a.shape == b.shape and a.dtype == b.dtype, f"{jax.tree_util.keystr(p)}: {a.shape} vs {b.shape}"
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=jax.tree_util.keystr(p))


# ----------------------------------------------------------------------------------------
# 8. Errors
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("gamma", [1.0, 0.0, 1.2, -0.5])
def test_bad_gamma_in_config(gamma):
    cfg = icrl.Config(gamma=gamma)
    with pytest.raises(ValueError, match="gamma"):
        icrl.check_config(cfg)
    with pytest.raises(ValueError, match="gamma"):
        icrl.make_train(cfg)
    with pytest.raises(ValueError, match="gamma"):
        icrl.make_train(cfg, make_env("grid:maze"))


@pytest.mark.parametrize("field", ["loss_kind", "critic_action"])
def test_unknown_loss_kind_or_critic_action(field):
    cfg = icrl.Config(**{field: "nope"})
    with pytest.raises(ValueError, match=field):
        icrl.check_config(cfg)
    with pytest.raises(ValueError, match=field):
        icrl.make_train(cfg, make_env("grid:maze"))


def test_infonce_unknown_kind_and_non_square_logits():
    with pytest.raises(ValueError, match="kind"):
        icrl.infonce_loss(jnp.zeros((3, 3)), "sideways", 0.1)
    for shape in [(3, 4), (3,), (2, 2, 2)]:
        with pytest.raises(ValueError, match="shape"):
            icrl.infonce_loss(jnp.zeros(shape), "symmetric", 0.1)


def test_unknown_env_lists_known_names():
    with pytest.raises(ValueError, match="grid:maze") as err:
        make_env("grid:nope")
    assert "grid:switches" in str(err.value) and "grid:nope" in str(err.value)


@pytest.mark.parametrize("name,g_star", [("grid:maze", np.zeros(5)), ("grid:switches", np.zeros((1, 63)))])
def test_wrong_g_star_size(name, g_star):
    env = make_env(name)
    with pytest.raises(ValueError, match="g_star"):
        icrl.make_train(icrl.Config(), env, g_star=g_star)
    icrl.make_train(icrl.Config(), env, g_star=env.g_star)   # the right size is accepted


def test_check_finite():
    with pytest.raises(FloatingPointError, match="critic_loss") as err:
        runner.check_finite({"critic_loss": float("nan")}, 3)
    assert "3" in str(err.value)
    with pytest.raises(FloatingPointError, match="actor_loss"):
        runner.check_finite({"critic_loss": jnp.asarray(1.0), "actor_loss": jnp.asarray(jnp.inf)}, 1)
    runner.check_finite({"critic_loss": jnp.asarray(0.5), "alpha": 1.0}, 2)  # finite: no error


# ----------------------------------------------------------------------------------------
# 9. Replay buffer
# ----------------------------------------------------------------------------------------
C, OBS, ACT, GOAL = 3, 3, 2, 4


def example_transition():
    return icrl.Transition(jnp.zeros((C, OBS)), jnp.zeros((C, ACT)), jnp.zeros((C, 2), bool),
                           jnp.zeros((C, GOAL)), jnp.zeros(C, jnp.int32))


def chunk_at(start, U):
    """U rows whose every leaf encodes its global time index start..start+U-1 and column."""
    t = np.arange(start, start + U, dtype=np.float32)[:, None]
    c = np.arange(C, dtype=np.float32)[None]
    tc = t + 0 * c                                              # (U, C)
    return icrl.Transition(
        jnp.asarray(np.stack([tc, c + 0 * t, tc * 2], -1)),
        jnp.asarray(np.stack([tc, c + 0 * t], -1)),
        jnp.asarray(np.stack([tc % 2 == 0, tc % 2 == 1], -1)),
        jnp.asarray(np.stack([tc, c + 0 * t, -tc, np.ones_like(tc)], -1)),
        jnp.asarray((tc // 5).astype(np.int32)))


def test_buffer_init():
    buf = INIT_BUFFER(10, example_transition())
    assert int(buf.size) == 0
    assert buf.data.obs.shape == (10, C, OBS) and buf.data.mask.shape == (10, C, 2)
    assert buf.data.mask.dtype == jnp.bool_ and buf.data.episode_id.dtype == jnp.int32
    assert np.all(np.asarray(buf.data.episode_id) == -1), "unfilled rows must carry episode id -1"


@pytest.mark.parametrize("U,max_size", [(4, 10), (3, 9), (5, 5)])
def test_buffer_is_fifo_in_time_order(U, max_size):
    buf = INIT_BUFFER(max_size, example_transition())
    add = ADD_TO_BUFFER
    for n in range(1, 7):
        buf = add(buf, chunk_at((n - 1) * U, U))
        filled = min(n * U, max_size)
        assert int(buf.size) == filled, f"after {n} chunks size {int(buf.size)}, expected {filled}"
        assert buf.data.obs.shape == (max_size, C, OBS), "the buffer must keep max_size rows"
        newest = n * U
        want = chunk_at(newest - filled, filled)            # the newest `filled` rows, oldest first
        for name, got, exp in zip(icrl.Transition._fields, buf.data, want):
            np.testing.assert_array_equal(np.asarray(got)[max_size - filled:], np.asarray(exp),
                                          err_msg=f"{name} after {n} chunks")
        assert np.all(np.asarray(buf.data.episode_id)[: max_size - filled] == -1), "filler rows lost id -1"
        assert np.all(np.diff(np.asarray(buf.data.obs)[max_size - filled:, 0, 0]) == 1), "rows out of order"


def test_buffer_chunk_larger_than_buffer_keeps_newest_rows():
    max_size, U = 6, 10
    buf = INIT_BUFFER(max_size, example_transition())
    buf = ADD_TO_BUFFER(buf, chunk_at(0, U))
    assert int(buf.size) == max_size
    assert buf.data.obs.shape[0] == max_size, (
        f"a chunk of {U} rows grew the buffer to {buf.data.obs.shape[0]} rows (max_size {max_size})")
    np.testing.assert_array_equal(np.asarray(buf.data.obs), np.asarray(chunk_at(U - max_size, max_size).obs))


@pytest.mark.parametrize("seed,filled", [(0, 6), (1, 10), (2, 1)])
def test_sample_batch_uses_filled_rows_and_future_goal(seed, filled):
    max_size = 10
    buf = ADD_TO_BUFFER(INIT_BUFFER(max_size, example_transition()), chunk_at(100, filled))
    T = max_size
    rng = np.random.default_rng(seed)
    future = jnp.asarray(rng.integers(T - filled, T, (T, C)).astype(np.int32))
    batch = SAMPLE_BATCH(jax.random.PRNGKey(seed), buf, future, 3000)
    obs = np.asarray(batch.obs)
    t_global, c = obs[:, 0].astype(int), obs[:, 1].astype(int)
    row = t_global - 100 + (T - filled)                     # buffer row of each sample
    assert np.all((row >= T - filled) & (row < T)), "sampled an unfilled row"
    assert set(row) == set(range(T - filled, T)), "not every filled row was sampled"
    assert set(c) == set(range(C)), "not every column was sampled"
    np.testing.assert_array_equal(obs[:, 2], 2 * obs[:, 0])
    np.testing.assert_array_equal(np.asarray(batch.action), np.stack([t_global, c], -1).astype(np.float32))
    np.testing.assert_array_equal(np.asarray(batch.mask)[:, 0], t_global % 2 == 0)
    goal = np.asarray(batch.goal)
    fut = np.asarray(future)[row, c]
    np.testing.assert_array_equal(goal[:, 0], fut - (T - filled) + 100, err_msg="goal not from t'")
    np.testing.assert_array_equal(goal[:, 1], c, err_msg="goal taken from another column")


# ----------------------------------------------------------------------------------------
# 10. Grid worlds
# ----------------------------------------------------------------------------------------
ENV_NAMES = ["grid:maze", "grid:switches"]


@functools.lru_cache(maxsize=None)
def grid(name, goal="occupancy"):
    """The env and its jitted functions, built once per (name, goal)."""
    env = make_env(name, goal=goal)
    return SimpleNamespace(
        env=env, step=jax.jit(env.step), vstep=jax.jit(jax.vmap(env.step)),
        vreset=jax.jit(jax.vmap(env.reset)), observe=jax.jit(env.observe),
        vobserve=jax.jit(jax.vmap(env.observe)),
        goal_of=jax.jit(lambda pos: env.m_g(env.observe(pos))),
        occupied=jax.jit(env.all_targets_occupied))


def state(pos, t=0, reached=False):
    return GridState(jnp.asarray(np.asarray(pos, np.int32)), jnp.asarray(t), jnp.asarray(reached))


@pytest.mark.parametrize("name", ENV_NAMES)
def test_grid_reset_and_step_under_jit_and_vmap(name):
    g = grid(name)
    env = g.env
    E, N = 32, env.num_agents
    obs, st = g.vreset(jax.random.split(jax.random.PRNGKey(0), E))
    assert obs.shape == (E, N, env.obs_dim) and st.pos.shape == (E, N, 2)
    start = {tuple(c) for c in env.start_cells}
    assert all(tuple(p) in start for p in np.asarray(st.pos).reshape(-1, 2)), "reset off a free cell"
    rng = np.random.default_rng(0)
    moved_somewhere = False
    for i in range(12):
        actions = jnp.asarray(rng.integers(0, 5, (E, N)).astype(np.int32))
        prev, prev_t = np.asarray(st.pos), np.asarray(st.t)
        obs, st, done, info = g.vstep(jax.random.split(jax.random.PRNGKey(i + 1), E), st, actions)
        assert done.shape == (E,) and info["success"].shape == (E,)
        pos, done = np.asarray(st.pos), np.asarray(done)
        assert not env.walls[pos[..., 0], pos[..., 1]].any(), "an agent stands in a wall"
        step_len = np.abs(pos - prev).sum(-1)[~done]        # done envs were reset: they jump
        assert np.all(step_len <= 1), "an agent moved more than one cell"
        moved_somewhere |= bool((step_len == 1).any())
        np.testing.assert_array_equal(np.asarray(obs), np.asarray(g.vobserve(st.pos)),
                                      err_msg="observation does not match the state")
        np.testing.assert_array_equal(np.asarray(st.t), np.where(done, 0, prev_t + 1),
                                      err_msg="t counts steps and restarts at 0 on done")
    assert moved_somewhere, "random actions never moved an agent"
    mask = np.asarray(jax.vmap(env.action_mask)(st))
    assert mask.shape == (E, N, len(MOVES))
    target = np.asarray(st.pos)[:, :, None, :] + MOVES[None, None]     # (E, N, 5, 2)
    np.testing.assert_array_equal(mask, ~env.walls[target[..., 0], target[..., 1]],
                                  err_msg="exactly the moves into a wall are masked")
    assert mask[..., 0].all(), "staying is always allowed"


JAX_ENV_NAMES = ENV_NAMES + [f"smax:{scenario}" for scenario in sorted(SMAX_SCENARIOS)]


@pytest.mark.parametrize("name", JAX_ENV_NAMES)
def test_a_step_keeps_every_state_leaf_type(name):
    """Shape, dtype and weak type survive a step, so the loop's jitted collect compiles once
    (SMAX-lite's reset once made two leaves weakly typed, and collect compiled twice)."""
    env = make_env(name)
    shapes = lambda f, *args: jax.eval_shape(jax.vmap(f), *args)      # traced, not compiled
    types = lambda tree: jax.tree.map(lambda a: (a.shape, a.dtype, a.weak_type), tree)
    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    _, state = shapes(env.reset, keys)
    actions = jax.ShapeDtypeStruct((4, env.num_agents), jnp.int32)
    assert types(shapes(env.step, keys, state, actions)[1]) == types(state)


@pytest.mark.parametrize("name", ENV_NAMES)
def test_grid_walls_block_movement(name):
    g = grid(name)
    env = g.env
    free = np.argwhere(~env.walls)
    N = env.num_agents
    other = np.array([3, 4])                                # a free cell in both layouts
    assert not env.walls[tuple(other)]
    cells = np.repeat(free, 5, axis=0)                      # every free cell x every move
    acts = np.tile(np.arange(5), len(free))
    pos = np.stack([cells] + [np.broadcast_to(other, cells.shape)] * (N - 1), 1)   # (M, N, 2)
    actions = np.stack([acts] + [np.zeros_like(acts)] * (N - 1), 1)                # others stay
    M = len(cells)
    states = GridState(jnp.asarray(pos.astype(np.int32)), jnp.zeros(M, jnp.int32), jnp.zeros(M, bool))
    _, nxt, done, _ = g.vstep(jax.random.split(jax.random.PRNGKey(0), M), states,
                              jnp.asarray(actions.astype(np.int32)))
    assert not np.asarray(done).any()
    want = cells + MOVES[acts]
    blocked = env.walls[want[:, 0], want[:, 1]]
    want[blocked] = cells[blocked]
    assert blocked.sum() > 0 and (~blocked).sum() > 0
    np.testing.assert_array_equal(np.asarray(nxt.pos)[:, 0], want, err_msg="walls must block, free cells admit")
    if N > 1:
        np.testing.assert_array_equal(np.asarray(nxt.pos)[:, 1], np.broadcast_to(other, (M, 2)))


def test_maze_episode_ends_one_step_after_reaching_target():
    g = grid("grid:maze")
    env = g.env
    (target,) = env.targets
    assert tuple(target) == (7, 7)
    for i, second_action in enumerate([0, 1, 4]):
        key = jax.random.PRNGKey(i)
        obs, s1, done, info = g.step(key, state([[6, 7]], t=5), jnp.array([3]))   # move down onto it
        assert bool(s1.reached) and not bool(done) and not bool(info["success"]), "done too early"
        np.testing.assert_array_equal(np.asarray(s1.pos), [[7, 7]])
        assert int(s1.t) == 6
        obs, s2, done, info = g.step(key, s1, jnp.array([second_action]))
        assert bool(done) and bool(info["success"]), f"episode must end with success (action {second_action})"
        assert int(s2.t) == 0 and not bool(s2.reached), "state must be reset on done"
        assert tuple(np.asarray(s2.pos)[0]) in {tuple(c) for c in env.start_cells}
        np.testing.assert_array_equal(np.asarray(obs), np.asarray(g.observe(s2.pos)),
                                      err_msg="the observation on done must be the reset one")


def test_switches_need_both_targets():
    g = grid("grid:switches")
    key = jax.random.PRNGKey(0)
    targets = {tuple(t) for t in g.env.targets}
    assert targets == {(1, 1), (5, 7)}
    # both agents step onto different targets
    _, s1, done, info = g.step(key, state([[1, 2], [5, 6]]), jnp.array([4, 2]))
    assert bool(s1.reached) and not bool(done) and not bool(info["success"])
    _, s2, done, info = g.step(key, s1, jnp.array([0, 0]))
    assert bool(done) and bool(info["success"]) and int(s2.t) == 0
    # either assignment of agents to targets counts
    _, s1, _, _ = g.step(key, state([[5, 6], [1, 2]]), jnp.array([2, 4]))
    assert bool(s1.reached)
    # one target only, or both agents on the same target: not reached, no success
    for pos, acts in [([[1, 2], [5, 5]], [4, 0]), ([[1, 2], [1, 1]], [4, 0]), ([[1, 1], [1, 1]], [0, 0])]:
        _, s1, done, _ = g.step(key, state(pos), jnp.array(acts))
        assert not bool(s1.reached), f"{pos} + {acts} should not count as reached"
        _, _, done, info = g.step(key, s1, jnp.array([0, 0]))
        assert not bool(done) and not bool(info["success"])


@pytest.mark.parametrize("name", ENV_NAMES)
def test_grid_timeout_without_success(name):
    g = grid(name)
    env = g.env
    key = jax.random.PRNGKey(0)
    pos = [[3, 3]] * env.num_agents
    stay = jnp.zeros(env.num_agents, jnp.int32)
    _, s, done, info = g.step(key, state(pos, t=env.max_steps - 2), stay)
    assert not bool(done) and int(s.t) == env.max_steps - 1
    _, s, done, info = g.step(key, s, stay)
    assert bool(done) and not bool(info["success"]), "max_steps must end the episode without success"
    assert int(s.t) == 0 and not bool(s.reached)


@pytest.mark.parametrize("name", ENV_NAMES)
def test_grid_rollout_with_stay_policy_times_out_exactly(name):
    g = grid(name)
    env = g.env
    E, steps = 4, 2 * env.max_steps + 3
    obs, st = g.vreset(jax.random.split(jax.random.PRNGKey(1), E))
    stay = jnp.zeros((E, env.num_agents), jnp.int32)

    def body(s, k):
        _, s, done, info = jax.vmap(env.step)(jax.random.split(k, E), s, stay)
        return s, (done, info["success"])

    _, (done, success) = jax.jit(lambda s: jax.lax.scan(body, s, jax.random.split(jax.random.PRNGKey(2), steps)))(st)
    done, success = np.asarray(done), np.asarray(success)
    want = np.zeros(steps, bool)
    want[env.max_steps - 1] = want[2 * env.max_steps - 1] = True
    np.testing.assert_array_equal(done, np.broadcast_to(want[:, None], (steps, E)),
                                  err_msg="episodes of a standing agent must end every max_steps steps")
    assert not success.any()


def test_maze_goal_reached_on_last_step_still_counts():
    g = grid("grid:maze")
    env = g.env
    key = jax.random.PRNGKey(0)
    _, s, done, _ = g.step(key, state([[6, 7]], t=env.max_steps - 1), jnp.array([3]))
    assert not bool(done) and bool(s.reached) and int(s.t) == env.max_steps
    _, s, done, info = g.step(key, s, jnp.array([0]))
    assert bool(done) and bool(info["success"]), "a goal reached at max_steps is credited one step later"
    assert env.episode_limit == env.max_steps + 1


@pytest.mark.parametrize("name,seed", [("grid:maze", 0), ("grid:switches", 1), ("grid:switches", 2)])
def test_grid_goal_map_is_occupancy(name, seed):
    g = grid(name)
    env = g.env
    rng = np.random.default_rng(seed)
    free = np.argwhere(~env.walls)
    N = env.num_agents
    for _ in range(10):
        pos = free[rng.integers(0, len(free), N)]
        if N > 1 and rng.random() < 0.3:
            pos[1] = pos[0]                                 # shared cell
        obs = np.asarray(g.observe(jnp.asarray(pos)))
        assert obs.shape == (N, env.obs_dim)
        goal = np.asarray(g.goal_of(jnp.asarray(pos)))
        assert goal.shape == (env.goal_dim,) == (env.num_cells,)
        assert goal.sum() == N, f"occupancy sums to {goal.sum()}, expected {N} agents"
        want = np.bincount(env.cell_index(pos), minlength=env.num_cells)
        np.testing.assert_array_equal(goal, want)
        if N > 1:                                           # the others' block and the index block
            H = env.num_cells
            for i in range(N):
                np.testing.assert_array_equal(obs[i, H:2 * H], want - np.eye(H)[env.cell_index(pos[i])])
            np.testing.assert_array_equal(obs[:, 2 * H:], np.eye(N))


@pytest.mark.parametrize("name", ENV_NAMES)
def test_grid_g_star(name):
    g = grid(name)
    env = g.env
    g_star = np.asarray(env.g_star)
    assert g_star.shape == (env.goal_dim,)
    assert g_star.sum() == len(env.targets)
    pos = jnp.asarray(np.asarray(env.targets)[np.arange(env.num_agents) % len(env.targets)])
    np.testing.assert_array_equal(np.asarray(g.goal_of(pos)), g_star,
                                  err_msg="agents on every target must achieve g*")
    assert bool(g.occupied(pos))


@pytest.mark.parametrize("name", ENV_NAMES)
def test_grid_targets_goal_variant(name):
    g = grid(name, goal="targets")
    env = g.env
    assert env.goal_dim == len(env.targets)
    np.testing.assert_array_equal(np.asarray(env.g_star), np.ones(len(env.targets)))
    N = env.num_agents
    targets = np.asarray(env.targets)
    pos = np.array([[3, 3]] * N)
    np.testing.assert_array_equal(np.asarray(g.goal_of(jnp.asarray(pos))), np.zeros(len(targets)))
    pos[0] = targets[0]
    want = np.zeros(len(targets))
    want[0] = 1
    np.testing.assert_array_equal(np.asarray(g.goal_of(jnp.asarray(pos))), want)
    pos = targets[np.arange(N) % len(targets)]
    np.testing.assert_array_equal(np.asarray(g.goal_of(jnp.asarray(pos))), np.asarray(env.g_star))


# ---------------------------------------------------------------------------------------
# More bad input: each mistake ends in a sentence naming the argument
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("field, value", [
    ("updates_per_epoch", 0), ("tau", 0.0), ("lr", -1e-3), ("unroll_length", 600),
])
def test_more_config_errors_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        icrl.check_config(icrl.Config(**{field: value}))


def test_hidden_widths_may_be_a_list():
    config = icrl.Config(hidden=[32, 32])
    assert config.hidden == (32, 32) and hash(config) == hash(icrl.Config(hidden=(32, 32)))


def test_layout_without_border_walls_is_refused():
    from minicrl.envs.grid import GridEnv
    with pytest.raises(ValueError, match="surrounded by walls"):
        GridEnv(layout=("...", ".T.", "..."))


def test_network_input_size_mismatch_is_a_sentence():
    params = icrl.init_params(jax.random.PRNGKey(0), 7, ActionSpec("discrete", 5), 3, icrl.Config())
    with pytest.raises(ValueError, match="inputs of 12 features"):
        icrl.phi(params, jnp.zeros((4, 9)), jnp.zeros((4, 5)))


def test_start_cells_choose_where_episodes_begin():
    from minicrl.envs.grid import MAZE, GridEnv
    corner = ((1, 1),)
    env = GridEnv(layout=MAZE, start_cells=corner)
    _, st = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 64))
    assert {tuple(p) for p in np.asarray(st.pos).reshape(-1, 2)} == {(1, 1)}
    two = GridEnv(layout=MAZE, start_cells=[(1, 1), (1, 3)])
    _, st = jax.vmap(two.reset)(jax.random.split(jax.random.PRNGKey(0), 256))
    assert {tuple(p) for p in np.asarray(st.pos).reshape(-1, 2)} == {(1, 1), (1, 3)}
    assert len(GridEnv(layout=MAZE).start_cells) == (np.array([list(r) for r in MAZE]) == ".").sum()
    hash(env)  # hashable, so compiled evaluations can be cached per env
    for bad in ([(0, 0)], [(7, 7)], []):  # a wall, the target, nothing
        with pytest.raises(ValueError, match="start_cells"):
            GridEnv(layout=MAZE, start_cells=bad)
