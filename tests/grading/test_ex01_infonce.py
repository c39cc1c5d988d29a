"""Grading exercise 01: energy(phi, psi) and infonce_loss(logits, kind, logsumexp_penalty).

Shapes first, then values against the oracle (minicrl/icrl.py) on several random inputs and
edge cases, then properties, then the function plugged into the oracle's training loop.
"""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gradelib
from gradelib import expect, expect_close, expect_shape, fail, jitted

ORACLE = gradelib.jitted_oracle()
KINDS = ("forward", "backward", "symmetric")
loss_jitted = functools.partial(jitted, static=1)      # infonce_loss(logits, kind, penalty)


def reps(seed, B, K, d, scale=1.0):
    k1, k2 = jax.random.split(jax.random.PRNGKey(seed))
    return scale * jax.random.normal(k1, (B, d)), scale * jax.random.normal(k2, (K, d))


def logits_of(seed, B, scale=3.0):
    """A square energy-like matrix: non-symmetric, so rows and columns differ."""
    return -scale * jnp.abs(jax.random.normal(jax.random.PRNGKey(seed), (B, B))) + \
        jnp.eye(B) * jax.random.uniform(jax.random.PRNGKey(seed + 1), ())


def trace_gradient(energy, phi, psi):
    return jax.jit(jax.grad(lambda p, q: jnp.trace(energy(p, q)), argnums=(0, 1)))(phi, psi)


def weighted_gradient(energy, phi, psi, w):
    return jax.jit(jax.grad(lambda p, q: (w * energy(p, q)).sum(), argnums=(0, 1)))(phi, psi)


def loss_gradient(infonce_loss, logits, kind, penalty):
    return jax.jit(jax.grad(infonce_loss), static_argnums=1)(logits, kind, penalty)


# ----------------------------------------------------------------------------------------
# energy
# ----------------------------------------------------------------------------------------
@pytest.mark.grades("energy", points=1)
def test_energy_shape(learner):
    for B, K, d in [(4, 6, 3), (1, 1, 1), (7, 2, 16)]:
        phi, psi = reps(0, B, K, d)
        expect_shape("energy", learner.run(jitted, phi, psi), (B, K),
                     f"(phi of shape {phi.shape}, psi of shape {psi.shape})")


@pytest.mark.grades("energy", points=2)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_energy_matches_oracle(learner, seed):
    energy = functools.partial(learner.run, jitted)
    for B, K, d, scale in [(5, 5, 8, 1.0), (16, 9, 4, 3.0), (3, 7, 64, 0.1), (6, 6, 1, 2.0)]:
        phi, psi = reps(seed, B, K, d, scale)
        got = energy(phi, psi)
        if gradelib.CHECKING:
            want = ORACLE.energy(phi, psi)
            expect_close("energy", got, want,
                         f"(phi {phi.shape}, psi {psi.shape}, entries ~ N(0, {scale}^2), seed {seed})",
                         rtol=1e-3, atol=1e-3, mistakes={
                             "+distance (the sign is wrong: F = -||phi - psi||)": -want,
                             "minus the SQUARED distance (take the square root)": -(want**2 - 1e-6),
                             "the energy of psi against phi (transposed)": ORACLE.energy(psi, phi).T})
    phi, _ = reps(seed, 4, 4, 8)          # identical rows: distance 0 on the diagonal
    got = energy(phi, phi)
    if gradelib.CHECKING:
        expect_close("energy", got, ORACLE.energy(phi, phi),
                     "(phi == psi, so the diagonal distances are 0)", rtol=1e-3, atol=1e-3)


@pytest.mark.grades("energy", points=1)
def test_energy_gradient_is_finite_where_distance_is_zero(learner):
    phi, _ = reps(3, 5, 5, 8)
    g_phi, g_psi = learner.run(trace_gradient, phi, phi)
    expect(np.all(np.isfinite(g_phi)) and np.all(np.isfinite(g_psi)),
           "energy(phi, psi) with phi == psi: the gradient of the diagonal (distance 0) is not finite; "
           "add the 1e-6 under the square root: -sqrt(max(sq, 0) + 1e-6)")
    phi, psi = reps(4, 5, 6, 8)
    w = jax.random.normal(jax.random.PRNGKey(5), (5, 6))
    grads = learner.run(weighted_gradient, phi, psi, w)
    for name, got, want in zip(("phi", "psi"), grads, weighted_gradient(ORACLE.energy, phi, psi, w)
                               if gradelib.CHECKING else ()):
        expect_close(f"the gradient of sum(w * energy(phi, psi)) with respect to {name}", got, want,
                     " (phi (5, 8), psi (6, 8), w (5, 6) random)", rtol=1e-3, atol=1e-3)


@pytest.mark.grades("energy", points=1)
@pytest.mark.learning
def test_energy_plugged_into_training_still_learns(learner):
    learner.run(jitted, *reps(0, 2, 2, 3))     # fails fast where the unit tests failed
    params = learner.run(gradelib.train_patched, "energy", 0)          # critic_loss calls icrl.energy
    success = gradelib.success_rate(gradelib.room_env(), params)
    gradelib.expect_learns("energy", success, gradelib.THRESHOLD["room"])


# ----------------------------------------------------------------------------------------
# infonce_loss
# ----------------------------------------------------------------------------------------
@pytest.mark.grades("infonce_loss", points=1)
def test_infonce_shape(learner):
    for kind in KINDS:
        for B in (1, 4, 9):
            loss = learner.run(loss_jitted, logits_of(0, B), kind, 0.1)
            expect_shape("infonce_loss", loss, (), f"(logits ({B}, {B}), kind={kind!r}): a scalar loss")


def known_mistakes(logits, kind, c):
    """The values of the usual wrong answers, so that a failure can name the mistake."""
    x = np.asarray(logits, np.float64)
    lse = lambda a, axis: np.log(np.exp(x - x.max(axis, keepdims=True)).sum(axis)) + x.max(axis)
    fwd, bwd = np.mean(lse(x, 1) - np.diag(x)), np.mean(lse(x, 0) - np.diag(x))
    rows, cols = np.mean(lse(x, 1) ** 2), np.mean(lse(x, 0) ** 2)
    part = {"forward": fwd, "backward": bwd, "symmetric": fwd + bwd}[kind]
    out = {"the loss with the penalty on the COLUMNS' logsumexp (it belongs to the rows)": part + c * cols,
           "the loss without the penalty": part,
           "the loss with the penalty not squared (c * mean(row logsumexp))": part + c * np.mean(lse(x, 1)),
           "minus the loss (a sign error)": -part + c * rows}
    for other, value in {"forward": fwd, "backward": bwd, "symmetric": fwd + bwd}.items():
        if other != kind:
            out[f"the loss of kind={other!r} (check how `kind` is chosen)"] = value + c * rows
    return out


@pytest.mark.grades("infonce_loss", points=3)
@pytest.mark.parametrize("kind", KINDS)
def test_infonce_matches_oracle(learner, kind):
    loss = functools.partial(learner.run, loss_jitted)
    for seed, B, scale, penalty in [(0, 5, 3.0, 0.1), (1, 32, 1.0, 0.0), (2, 8, 10.0, 1.0),
                                    (3, 1, 2.0, 0.1), (4, 16, 0.1, 0.5)]:
        logits = logits_of(seed, B, scale)
        got = loss(logits, kind, penalty)
        if gradelib.CHECKING:
            expect_close(f"infonce_loss(logits, kind={kind!r}, logsumexp_penalty={penalty})",
                         got, ORACLE.infonce_loss(logits, kind, penalty),
                         f" on random non-symmetric ({B}, {B}) logits (seed {seed}, scale {scale})",
                         rtol=1e-4, atol=1e-4, mistakes=known_mistakes(logits, kind, penalty))
    # the gradient too: a stop_gradient in the wrong place gives the right value, no learning
    logits = logits_of(7, 6)
    got = learner.run(loss_gradient, logits, kind, 0.1)
    if gradelib.CHECKING:
        expect_close(f"the gradient of infonce_loss(logits, kind={kind!r}, 0.1) with respect to logits",
                     got, jax.grad(ORACLE.infonce_loss)(logits, kind, 0.1), " (random (6, 6) logits)",
                     rtol=1e-3, atol=1e-5)


@pytest.mark.grades("infonce_loss", points=1)
def test_infonce_is_smallest_for_the_right_pairing(learner):
    """Positives on the diagonal: the matched logits beat every shuffled pairing."""
    loss = functools.partial(learner.run, loss_jitted)
    B = 8
    matched = logits_of(11, B, 1.0) + 4.0 * jnp.eye(B)
    for kind in KINDS:
        right = float(loss(matched, kind, 0.0))
        for seed in range(3):
            perm = np.random.default_rng(seed).permutation(B)
            if (perm == np.arange(B)).all():
                continue
            wrong = float(loss(matched[perm], kind, 0.0))
            expect(right < wrong, f"infonce_loss(kind={kind!r}, penalty 0): logits whose diagonal "
                                  f"holds the best pairs gave {right:.4f}, the same rows shuffled "
                                  f"(permutation {perm.tolist()}) gave {wrong:.4f}; the right "
                                  f"pairing must give the smaller loss")
    ones = jnp.zeros((4, 4))
    expect_close("infonce_loss(zeros (4, 4), 'forward', 0.0)", loss(ones, "forward", 0.0), np.log(4.0),
                 ": with all logits equal each row is a uniform guess among 4, loss log 4")


@pytest.mark.grades("infonce_loss", points=1)
@pytest.mark.learning
def test_infonce_plugged_into_training_still_learns(learner):
    learner.run(loss_jitted, logits_of(0, 3), "symmetric", 0.1)   # fails fast
    params = learner.run(lambda fn, seed: gradelib.train_params(gradelib.room_env(), seed, loss_fn=fn), 0)
    success = gradelib.success_rate(gradelib.room_env(), params)
    gradelib.expect_learns("infonce_loss", success, gradelib.THRESHOLD["room"])
