"""The relabeling variants of minicrl/relabeling.py: each one's offset law, on the edge cases
of icrl.sample_future_indices' own tests (several gammas, an episode of length 1, an
episode still open at the buffer's end, never crossing an episode), and each one plugged
into the training loop unchanged."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from minicrl import icrl, relabeling

VARIANTS = ["uniform", "next", "final"]
# jitted once per variant and gamma (gamma is static, as in the loop)
MANY = {name: jax.jit(jax.vmap(f, in_axes=(0, None, None)), static_argnums=2)
        for name, f in relabeling.VARIANTS.items()}


def np_episode_ends(ids):
    """Last index of the run of equal ids (per column) that each step belongs to."""
    ends = np.empty(ids.shape, np.int64)
    ends[-1] = len(ids) - 1
    for t in range(len(ids) - 2, -1, -1):
        ends[t] = np.where(ids[t] == ids[t + 1], ends[t + 1], t)
    return ends


def random_episode_ids(rng, T, B, p_boundary, max_filler):
    """Nondecreasing ids per column with random boundaries, -1 filler rows on top."""
    ids = np.empty((T, B), np.int32)
    for b in range(B):
        col = rng.integers(0, 5) + np.cumsum(rng.random(T) < p_boundary)
        col[: rng.integers(0, max_filler + 1)] = -1
        ids[:, b] = col
    return ids


def draws(name, ids, gamma, n, seed=0):
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    return np.asarray(MANY[name](keys, jnp.asarray(ids), gamma))            # (n, T, B)


def test_the_geometric_variant_is_icrls():
    assert relabeling.geometric_future_indices is icrl.sample_future_indices
    assert set(relabeling.VARIANTS) == {"geometric", "uniform", "next", "final"}


@pytest.mark.parametrize("name", VARIANTS)
@pytest.mark.parametrize("seed,gamma,p_boundary", [(0, 0.9, 0.1), (1, 0.5, 0.4), (2, 0.99, 0.8)])
def test_exact_law_of_the_deterministic_variants_and_support_of_all(name, seed, gamma, p_boundary):
    rng = np.random.default_rng(seed)
    T, B = 48, 64
    ids = random_episode_ids(rng, T, B, p_boundary, max_filler=12)
    ends = np_episode_ends(ids)
    t = np.broadcast_to(np.arange(T)[:, None], (T, B))
    cols = np.broadcast_to(np.arange(B), (T, B))
    futures = draws(name, ids, gamma, 8, seed)
    has_future = ends > t
    for future in futures:
        assert future.shape == (T, B) and np.issubdtype(future.dtype, np.integer)
        assert np.all(ids[future, cols] == ids), f"{name}: t' crossed into another episode"
        assert np.all(future[has_future] > t[has_future]), f"{name}: t' must be later than t when it can be"
        assert np.all(future[has_future] <= ends[has_future]), f"{name}: t' ran past the episode's end"
        assert np.all(future[~has_future] == t[~has_future]), f"{name}: without a later step t' must be t"
        if name == "next":
            np.testing.assert_array_equal(future, np.minimum(t + 1, ends))
        if name == "final":
            np.testing.assert_array_equal(future, ends)
    # only the geometric law depends on gamma (and the keys only matter for "uniform")
    np.testing.assert_array_equal(futures[0], draws(name, ids, 0.3, 8, seed)[0])


@pytest.mark.parametrize("L", [1, 2, 5, 12])
def test_uniform_offsets_are_uniform_on_1_to_L(L):
    T, B = 8 * (L + 1), 400                   # episodes of L + 1 steps: step 0 has L steps left
    ids = np.broadcast_to((np.arange(T) // (L + 1))[:, None], (T, B)).astype(np.int32)
    k = draws("uniform", ids, 0.9, 4) - np.arange(T)[:, None]              # (n, T, B)
    offs = k[:, np.arange(T) % (L + 1) == 0].ravel()
    counts = np.bincount(offs, minlength=L + 1)
    assert counts[0] == 0 and len(counts) == L + 1, f"L={L}: offsets outside 1..{L}"
    expected = offs.size / L
    chi2 = ((counts[1:] - expected) ** 2 / expected).sum()
    assert chi2 < (L - 1) + 6 * np.sqrt(2 * max(L - 1, 1)) + 10, f"L={L}: chi2 {chi2:.1f}, counts {counts[1:]}"
    assert np.all(k[:, np.arange(T) % (L + 1) == L] == 0), "the last step of an episode keeps t' = t"


@pytest.mark.parametrize("name", VARIANTS)
def test_edge_cases(name):
    ids = np.array([
        # col0: length-1 episode at t=2   col1: filler on top   col2: boundary at buffer end
        # col3: one episode open at the buffer's end
        [0, -1, 0, 5],
        [0, -1, 0, 5],
        [1, -1, 0, 5],
        [2, 0, 0, 5],
        [2, 0, 0, 5],
        [2, 0, 1, 5],
    ], np.int32)
    T = len(ids)
    f = draws(name, ids, 0.9, 300)                                          # (300, T, 4)
    assert np.all(f[:, 2, 0] == 2), "a length-1 episode must keep t' = t"
    assert np.all(f[:, 0, 0] == 1), "t=0 of col0 has exactly one later step (t=1)"
    assert np.all(f[:, T - 1] == T - 1), "the last buffer row has no future"
    assert np.all((f[:, :2, 1] >= 1) & (f[:, :2, 1] <= 2)), "filler rows left the filler"
    assert np.all(f[:, 2, 1] == 2), "the last filler row must not point at real rows"
    assert np.all(f[:, 4, 2] == 4), "a step right before a boundary at the end keeps t' = t"
    reach = {"uniform": {1, 2, 3, 4, 5}, "next": {1}, "final": {5}}[name]
    assert set(f[:, 0, 3]) == reach, f"open episode: t=0 reached {set(f[:, 0, 3])}, expected {reach}"
    if name == "final":                      # HER's final: the last *filled* row of an open episode
        np.testing.assert_array_equal(f[0, :, 3], np.full(T, T - 1))
    one = np.asarray(relabeling.VARIANTS[name](jax.random.PRNGKey(1), jnp.zeros((1, 3), jnp.int32), 0.9))
    np.testing.assert_array_equal(one, np.zeros((1, 3)))


@pytest.mark.parametrize("name", VARIANTS)
@pytest.mark.parametrize("ids", [jnp.zeros((4, 2), jnp.float32), jnp.zeros((4,), jnp.int32)])
def test_bad_episode_ids_are_named(name, ids):
    with pytest.raises(ValueError, match="episode_id"):
        relabeling.VARIANTS[name](jax.random.PRNGKey(0), ids, 0.9)


@pytest.mark.parametrize("name", VARIANTS)
def test_each_variant_fits_the_loops_slot(name):
    """make_setup takes the variant as it is, and update_epoch's call (gamma a Python float,
    inside jit) works on a real buffer's episode ids. (The whole loop runs with them in
    tests/test_igcbc.py and notebook 07, so here no variant compiles a whole loop.)"""
    from minicrl.envs import make_env
    env, config = make_env("grid:maze"), icrl.Config(env="grid:maze")
    f = relabeling.VARIANTS[name]
    assert icrl.make_setup(config, env, relabel=f).pieces.relabel is f
    ids = jnp.asarray(np.repeat(np.arange(6), 5)[:, None] * np.ones((1, 3), np.int32) - 1)  # (30, 3)
    future = jax.jit(lambda k, e: f(k, e, config.gamma))(jax.random.PRNGKey(0), ids)
    assert future.shape == ids.shape and np.all(np.asarray(ids)[np.asarray(future), np.arange(3)] == ids)
