"""Grading exercise 02: episode_ends(episode_id), sample_future_indices(key, episode_id, gamma)
and sample_batch(key, buffer, future, batch_size).

episode_ends is deterministic: compared with obvious numpy loops on hand-made layouts and
random buffers. The other two are random, so they are graded by distribution: many fixed-seed
draws, chi-square tests against the exact probabilities (gradelib.ALPHA), and properties every
draw must satisfy. While sample_future_indices is graded, its calls to episode_ends go to the
oracle's, as for every sibling function.
"""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gradelib
from gradelib import expect, expect_distribution, expect_shape, fail, jitted, show

SEED = 20260


def episodes(lengths_per_column, T):
    """episode_id (T, C): column c holds episodes of the given lengths, cut at T (ids from 0)."""
    cols = []
    for lengths in lengths_per_column:
        ids = np.concatenate([np.full(n, i) for i, n in enumerate(lengths)])[:T]
        cols.append(np.pad(ids, (0, T - len(ids)), constant_values=ids[-1]))
    return jnp.asarray(np.stack(cols, 1), jnp.int32)


def steps_left(episode_id):
    """L[t, c]: steps left in t's episode (numpy, obvious loops)."""
    e = np.asarray(episode_id)
    T, C = e.shape
    L = np.zeros_like(e)
    for c in range(C):
        for t in range(T - 2, -1, -1):
            L[t, c] = L[t + 1, c] + 1 if e[t + 1, c] == e[t, c] else 0
    return L


# Layouts: many short episodes, one long one, episodes of length 1, a partly filled buffer
# (empty rows carry id -1), and episodes cut by the buffer's end.
LAYOUTS = {
    "mixed episodes": episodes([[3, 5, 1, 7, 16], [1, 1, 1, 29], [32], [10, 10, 12], [2] * 16], 32),
    "length-1 episodes": jnp.tile(jnp.arange(12, dtype=jnp.int32)[:, None], (1, 3)),
    "partly filled buffer": jnp.concatenate([jnp.full((10, 4), -1, jnp.int32),
                                             episodes([[4, 8, 10], [22], [1, 21], [6, 6, 10]], 22)]),
}


def draws(fn, episode_id, gamma, n, seed):
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    return np.asarray(gradelib.vmapped(fn, (0, None, None), 2)(keys, episode_id, gamma))


# ----------------------------------------------------------------------------------------
# episode_ends
# ----------------------------------------------------------------------------------------
def random_buffer(seed, T=24, C=6, empty=5):
    """Episode ids (T, C) of random lengths, the first `empty` rows unfilled (id -1)."""
    rng = np.random.default_rng(seed)
    ends = np.cumsum(rng.random((T - empty, C)) < 0.3, axis=0)          # a new episode w.p. 0.3
    return jnp.asarray(np.concatenate([np.full((empty, C), -1), ends]), jnp.int32)


def ends(fn, episode_id):
    return jax.jit(fn)(episode_id)


@pytest.mark.grades("episode_ends", points=1)
def test_episode_ends_shape(learner):
    for name, e in LAYOUTS.items():
        out = learner.run(ends, e)
        expect_shape("episode_ends", out, e.shape, f" (the {name!r} layout, episode_id {e.shape})")
        expect(np.issubdtype(np.asarray(out).dtype, np.integer),
               f"episode_ends: time indices should be integers, got dtype {np.asarray(out).dtype}")


@pytest.mark.grades("episode_ends", points=3)
def test_episode_ends_find_each_episodes_last_step(learner):
    cases = {**LAYOUTS, **{f"random buffer {s}": random_buffer(s) for s in (0, 1)}}
    for name, e in cases.items():
        got, want = np.asarray(learner.run(ends, e)), np.arange(e.shape[0])[:, None] + steps_left(e)
        t, c = np.nonzero(got != want) if got.shape == want.shape else ((), ())
        if len(t):
            t, c = int(t[0]), int(c[0])
            fail(f"episode_ends (the {name!r} layout): step {t} of column {c} (episode id "
                 f"{int(e[t, c])}) ends its episode at {want[t, c]}, got {got[t, c]}. An episode is a "
                 f"run of equal ids in a column, and the buffer's last row ({e.shape[0] - 1}) ends one; "
                 f"column {c}'s ids: {show(np.asarray(e[:, c]))}")


@pytest.mark.grades("episode_ends", points=1)
@pytest.mark.learning
def test_episode_ends_plugged_into_training_still_learns(learner):
    learner.run(ends, LAYOUTS["mixed episodes"])                        # fails fast
    success = gradelib.success_rate(gradelib.room_env(), learner.run(gradelib.train_patched, "episode_ends", 0))
    gradelib.expect_learns("episode_ends", success, gradelib.THRESHOLD["room"])


# ----------------------------------------------------------------------------------------
# sample_future_indices
# ----------------------------------------------------------------------------------------
@pytest.mark.grades("sample_future_indices", points=1)
def test_future_shape(learner):
    for name, e in LAYOUTS.items():
        out = learner.run(functools.partial(jitted, static=2), jax.random.PRNGKey(0), e, 0.9)
        expect_shape("sample_future_indices", out, e.shape, f"(episode_id of shape {e.shape}, {name})")
        expect(jnp.issubdtype(out.dtype, jnp.integer),
               f"sample_future_indices: expected integer indices, got dtype {out.dtype}")


@pytest.mark.grades("sample_future_indices", points=2)
@pytest.mark.parametrize("gamma", [0.3, 0.9, 0.99])
def test_future_stays_in_the_episode(learner, gamma):
    """Every draw: Delta >= 1 where the episode goes on, t' = t at its last step, never
    another episode, never past the buffer's end."""
    for name, e in LAYOUTS.items():
        fut = learner.run(draws, e, gamma, 200, SEED)       # (n, T, C)
        T, C = e.shape
        t = np.arange(T)[None, :, None]
        L = steps_left(e)[None]
        ids = np.asarray(e)
        inputs = f" (gamma {gamma}, {name}, episode_id column by column:\n{show(ids.T)})"
        bad = (fut < 0) | (fut >= T)
        if bad.any():
            fail(f"sample_future_indices{inputs}: t' = {fut[bad][0]} lies outside the buffer (0..{T - 1})")
        for what, wrong in [
                ("t' = t where the episode goes on (Delta must be >= 1)", (L > 0) & (fut == t)),
                ("t' < t (the future lies ahead)", fut < t),
                ("t' != t at an episode's last step (there t' = t)", (L == 0) & (fut != t)),
                ("t' in another episode (a goal must come from the same episode)",
                 np.take_along_axis(np.broadcast_to(ids, fut.shape), fut, axis=1) != ids[None])]:
            if wrong.any():
                k, tt, c = (int(i[0]) for i in np.nonzero(wrong))
                fail(f"sample_future_indices{inputs}: {what}: at t = {tt}, column {c} (episode id "
                     f"{ids[tt, c]}, {steps_left(e)[tt, c]} steps left) a draw gave t' = {fut[k, tt, c]}")


@pytest.mark.grades("sample_future_indices", points=3)
@pytest.mark.parametrize("gamma", [0.3, 0.5, 0.9, 0.99])
def test_future_offsets_are_truncated_geometric(learner, gamma):
    check_truncated_geometric(functools.partial(learner.run, draws), gamma, SEED)


def check_truncated_geometric(draw, gamma, seed):
    """For steps with L = 1, 2, 3, 6 and 25 steps left: Delta ~ gamma^(k-1) on 1..L (chi-square).
    draw(episode_id, gamma, n, seed): n draws of the future indices (n, T, C)."""
    e = episodes([[2, 3, 4, 7, 26]] * 16, 42)   # 16 identical columns, L from 0 up to 25
    L = steps_left(e)
    fut = draw(e, gamma, 400, seed)
    delta = fut - np.arange(e.shape[0])[None, :, None]
    for left in (1, 2, 3, 6, 25):
        rows = np.nonzero(L[:, 0] == left)[0]
        d = delta[:, rows, :].ravel()
        if d.min() < 1 or d.max() > left:
            fail(f"sample_future_indices (gamma {gamma}): at a step with {left} steps left in its "
                 f"episode Delta must lie in 1..{left}, got {d.min()}..{d.max()}")
        k = np.arange(1, left + 1)
        probs = gamma ** (k - 1)
        expect_distribution(f"sample_future_indices (gamma {gamma})", np.bincount(d, minlength=left + 1)[1:],
                            probs, f": Delta at steps with {left} steps left should follow "
                            f"P(Delta = k) ~ gamma^(k-1), k = 1..{left} (a geometric truncated at the "
                            f"episode's end, renormalised; not clipped)", labels=[f"Delta={i}" for i in k])


@pytest.mark.grades("sample_future_indices", points=1)
@pytest.mark.learning
def test_future_plugged_into_training_still_learns(learner):
    learner.run(draws, LAYOUTS["mixed episodes"], 0.9, 2, 0)   # fails fast
    params = learner.run(lambda fn, seed: gradelib.train_params(gradelib.room_env(), seed, relabel=fn), 0)
    success = gradelib.success_rate(gradelib.room_env(), params)
    gradelib.expect_learns("sample_future_indices", success, gradelib.THRESHOLD["room"])


# ----------------------------------------------------------------------------------------
# sample_batch
# ----------------------------------------------------------------------------------------
def coded_buffer(T, C, filled):
    """A buffer whose every entry names its own (t, c): obs = [t, c, 1], action = [c, t],
    mask = [t odd, c odd, True], goal = [100 + t, c]. The last `filled` rows are filled."""
    from minicrl import icrl
    t, c = np.meshgrid(np.arange(T), np.arange(C), indexing="ij")
    data = icrl.Transition(
        obs=jnp.asarray(np.stack([t, c, np.ones_like(t)], -1), jnp.float32),
        action=jnp.asarray(np.stack([c, t], -1), jnp.float32),
        mask=jnp.asarray(np.stack([t % 2 == 1, c % 2 == 1, np.ones_like(t, bool)], -1)),
        goal=jnp.asarray(np.stack([100 + t, c], -1), jnp.float32),
        episode_id=jnp.asarray(np.where(t >= T - filled, t // 4, -1), jnp.int32))
    return icrl.Buffer(data, jnp.asarray(filled))


def future_of(T, C):
    """A fixed future index per (t, c): t' = min(t + 1 + c, T - 1)."""
    t, c = np.meshgrid(np.arange(T), np.arange(C), indexing="ij")
    return jnp.asarray(np.minimum(t + 1 + c, T - 1), jnp.int32)


BUFFERS = {"a full buffer (12 of 12 rows)": (12, 5, 12), "a partly filled buffer (7 of 12 rows)": (12, 5, 7),
           "a buffer with 1 filled row": (6, 3, 1)}


def batches(fn, buffer, future, batch_size, n, seed):
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    return gradelib.vmapped(fn, (0, None, None, None), 3)(keys, buffer, future, batch_size)


@pytest.mark.grades("sample_batch", points=1)
def test_batch_shape(learner):
    T, C, filled = 12, 5, 7
    batch = learner.run(functools.partial(jitted, static=3), jax.random.PRNGKey(0), coded_buffer(T, C, filled),
                        future_of(T, C), 9)
    for field, size in [("obs", 3), ("action", 2), ("mask", 3), ("goal", 2)]:
        if not hasattr(batch, field):
            fail(f"sample_batch should return an icrl.Batch(obs, action, mask, goal), got {type(batch).__name__}")
        expect_shape(f"sample_batch(...).{field}", getattr(batch, field), (9, size),
                     f" (batch_size 9, buffer leaves ({T}, {C}, {size}))")


@pytest.mark.grades("sample_batch", points=2)
@pytest.mark.parametrize("which", list(BUFFERS))
def test_batch_rows_belong_together(learner, which):
    """Each row's obs, action and mask come from one (t, c) of the filled rows, and its goal
    from (future[t, c], c)."""
    T, C, filled = BUFFERS[which]
    b = learner.run(batches, coded_buffer(T, C, filled), future_of(T, C), 64, 50, SEED)
    obs, action, mask, goal = (np.asarray(x).reshape(-1, np.shape(x)[-1]) for x in (b.obs, b.action, b.mask, b.goal))
    t, c = obs[:, 0].astype(int), obs[:, 1].astype(int)
    for what, wrong in [
            (f"an empty row t < {T - filled} (only the last buffer.size = {filled} rows are filled)", t < T - filled),
            ("an action from another (t, c) than its observation", (action[:, 0] != c) | (action[:, 1] != t)),
            ("a mask from another (t, c) than its observation", (mask[:, 0] != (t % 2 == 1)) | (mask[:, 1] != (c % 2 == 1)))]:
        if wrong.any():
            i = int(np.nonzero(wrong)[0][0])
            fail(f"sample_batch on {which} ({T} rows, {C} columns): drew {what}: obs says (t, c) = "
                 f"({t[i]}, {c[i]}), action {action[i].tolist()}, mask {mask[i].tolist()}")
    fut = np.asarray(future_of(T, C))
    want = np.stack([100 + fut[t, c], c], -1)
    wrong = np.any(goal != want, axis=1)
    if wrong.any():
        i = int(np.nonzero(wrong)[0][0])
        fail(f"sample_batch on {which}: the row drawn at (t, c) = ({t[i]}, {c[i]}) has goal "
             f"{goal[i].tolist()} (= goal at t = {int(goal[i][0]) - 100}, column {int(goal[i][1])}); expected the goal "
             f"at (future[t, c], c) = ({fut[t[i], c[i]]}, {c[i]}), i.e. {want[i].tolist()}")


@pytest.mark.grades("sample_batch", points=2)
@pytest.mark.parametrize("which", list(BUFFERS))
def test_batch_draws_filled_cells_uniformly(learner, which):
    check_uniform_batch(functools.partial(learner.run, batches), which, SEED)


def check_uniform_batch(batch_draws, which, seed):
    """batch_draws(buffer, future, batch_size, n, seed): n batches (leaves (n, batch_size, ...))."""
    T, C, filled = BUFFERS[which]
    b = batch_draws(coded_buffer(T, C, filled), future_of(T, C), 128, 150, seed)
    obs = np.asarray(b.obs).reshape(-1, 3)
    t, c = obs[:, 0].astype(int), obs[:, 1].astype(int)
    cells = (t - (T - filled)) * C + c
    if cells.min() < 0:
        fail(f"sample_batch on {which}: drew an empty row (t = {t.min()} < {T - filled})")
    counts = np.bincount(cells, minlength=filled * C)
    expect_distribution("sample_batch", counts, np.ones(filled * C),
                        f" on {which}: every filled (t, c) should be drawn equally often",
                        labels=[f"(t={T - filled + i // C}, c={i % C})" for i in range(filled * C)])


@pytest.mark.grades("sample_batch", points=1)
@pytest.mark.learning
def test_batch_plugged_into_training_still_learns(learner):
    learner.run(batches, coded_buffer(6, 3, 4), future_of(6, 3), 4, 2, 0)   # fails fast
    params = learner.run(lambda fn, seed: gradelib.train_params(gradelib.room_env(), seed, sample_batch=fn), 0)
    success = gradelib.success_rate(gradelib.room_env(), params)
    gradelib.expect_learns("sample_batch", success, gradelib.THRESHOLD["room"])
