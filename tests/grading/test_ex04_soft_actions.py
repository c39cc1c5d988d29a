"""Grading exercise 04: gumbel_softmax, discrete_head and actor_loss.

The samplers are graded by distribution: the executed actions against softmax(logits)
(chi-square) and the soft samples against the oracle's (two-sample KS), with fixed seeds, so
any correct use of jax.random passes. Deterministic parts (log_prob, the noise-free critic
action, the loss for a given head and key) are compared with the oracle value for value.
"""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gradelib
from gradelib import expect, expect_close, expect_distribution, expect_shape, fail, jitted, show
from minicrl import icrl
from minicrl.envs import ActionSpec

ORACLE = gradelib.jitted_oracle()
PLAIN = gradelib.oracle()      # the oracle's own functions, to hand over as `head`
SEED = 40400
LOGITS = jnp.array([2.0, 0.5, -1.0, 0.0, 1.0])            # one row, five actions
MASK = jnp.array([True, True, False, True, True])         # action 2 is invalid
MODES = ("relaxed", "softmax", "onehot")


def config(mode="relaxed", tau=1.0):
    return icrl.Config(critic_action=mode, tau=tau, hidden=(16, 16), repr_dim=8)


def random_logits(seed, B, n, scale=2.0):
    return scale * jax.random.normal(jax.random.PRNGKey(seed), (B, n))


def random_mask(seed, B, n):
    mask = jax.random.bernoulli(jax.random.PRNGKey(seed + 99), 0.6, (B, n))
    return mask.at[:, 0].set(mask[:, 0] | ~mask.any(1))     # at least one valid action per row


def ks(name, got, want, inputs):
    p = gradelib.ks_pvalue(got, want)
    if p < gradelib.ALPHA:
        fail(f"{name}{inputs}: the soft samples do not follow the oracle's distribution (KS p = {p:.2g}); "
             f"their mean is {np.mean(got):.4f}, the oracle's {np.mean(want):.4f}, quartiles "
             f"{show(np.quantile(got, [0.25, 0.5, 0.75]))} vs {show(np.quantile(want, [0.25, 0.5, 0.75]))}")


# ----------------------------------------------------------------------------------------
# gumbel_softmax
# ----------------------------------------------------------------------------------------
def gumbel_draws(fn, logits_row, tau, n_keys, seed, rows=64):
    keys = jax.random.split(jax.random.PRNGKey(seed), n_keys)
    logits = jnp.tile(logits_row, (rows, 1))
    hard, soft = gradelib.vmapped(fn, (0, None, None), ())(keys, logits, tau)
    n = logits_row.shape[-1]
    return np.asarray(hard).reshape(-1, n), np.asarray(soft).reshape(-1, n)


@pytest.mark.grades("gumbel_softmax", points=1)
def test_gumbel_shapes(learner):
    for B, n in [(3, 5), (1, 2), (16, 7)]:
        out = learner.run(jitted, jax.random.PRNGKey(0), random_logits(0, B, n), 1.0)
        if not (isinstance(out, tuple) and len(out) == 2):
            fail(f"gumbel_softmax should return a pair (hard, soft), got {type(out).__name__}")
        for name, x in zip(("hard", "soft"), out):
            expect_shape(f"gumbel_softmax(...) {name}", x, (B, n), f" (logits of shape ({B}, {n}))")


@pytest.mark.grades("gumbel_softmax", points=1)
@pytest.mark.parametrize("tau", [0.5, 1.0, 2.0])
def test_gumbel_hard_is_the_one_hot_of_the_soft_argmax(learner, tau):
    hard, soft = learner.run(gumbel_draws, LOGITS, tau, 4, SEED, rows=16)
    inputs = f" (logits {show(LOGITS)}, tau {tau})"
    near = lambda x, v: np.abs(x - v) < 1e-5     # straight-through arithmetic may round by an ulp
    expect(np.all(near(hard, 0) | near(hard, 1)) and np.all(near(hard.sum(1), 1)),
           f"gumbel_softmax{inputs}: hard should be one-hot (its value), got rows like {show(hard[:2])}")
    expect(np.all(soft >= 0) and np.allclose(soft.sum(1), 1, atol=1e-5),
           f"gumbel_softmax{inputs}: soft should be a probability vector per row, got rows like {show(soft[:2])}")
    expect(np.all(hard.argmax(1) == soft.argmax(1)),
           f"gumbel_softmax{inputs}: hard must be the one-hot of argmax(soft) (the same sample); got "
           f"hard {show(hard[:2])} for soft {show(soft[:2])}")
    expect(np.mean(soft.max(1) > 1 - 1e-4) < 0.9, f"gumbel_softmax{inputs}: soft is (almost) one-hot in "
                                                  f"nearly every row: it should be the relaxed softmax((logits + g) / tau)")


@pytest.mark.grades("gumbel_softmax", points=2)
def test_gumbel_gradient_is_straight_through(learner):
    key, logits = jax.random.PRNGKey(3), random_logits(3, 6, 5)
    w = jax.random.normal(jax.random.PRNGKey(4), (6, 5))
    for tau in (0.5, 1.0):
        g_hard, g_soft = learner.run(gumbel_gradients, key, logits, w, tau)
        expect(np.abs(np.asarray(g_soft)).max() > 1e-6,
               f"gumbel_softmax (tau {tau}): the gradient of sum(w * soft) with respect to the logits is zero")
        expect_close(f"gumbel_softmax (tau {tau}): the gradient of sum(w * hard)", g_hard, g_soft,
                     " must equal the gradient of sum(w * soft) (straight-through: soft + "
                     "stop_gradient(one_hot - soft)); random (6, 5) logits and w", rtol=1e-4, atol=1e-6)


@pytest.mark.grades("gumbel_softmax", points=2)
@pytest.mark.parametrize("tau", [0.5, 1.0, 3.0])
def test_gumbel_samples_follow_softmax(learner, tau):
    check_gumbel_distribution(functools.partial(learner.run, gumbel_draws), tau, SEED)


def gumbel_gradients(fn, key, logits, w, tau):
    """The gradients of sum(w * hard) and of sum(w * soft) with respect to the logits."""
    grads = jax.jit(jax.grad(lambda l, i: (w * fn(key, l, tau)[i]).sum()), static_argnums=1)
    return grads(logits, 0), grads(logits, 1)


def check_gumbel_distribution(draw, tau, seed):
    """argmax of the sample ~ softmax(logits) at any tau; soft ~ the oracle's (KS).
    draw(logits_row, tau, n_keys, seed): gumbel_draws of the graded function."""
    logits = jnp.where(MASK, LOGITS, -1e9)
    hard, soft = draw(logits, tau, 100, seed)
    expect_distribution("gumbel_softmax", np.bincount(hard.argmax(1), minlength=5), jax.nn.softmax(logits),
                        f" (logits {show(logits)}, tau {tau}): the argmax of the sample should be "
                        f"distributed as softmax(logits)", labels=[f"action {i}" for i in range(5)])
    if gradelib.CHECKING:
        _, soft_oracle = gumbel_draws(ORACLE.gumbel_softmax, logits, tau, 100, seed + 1)
        for k in (0, 3):
            ks(f"gumbel_softmax: soft[:, {k}]", soft[:, k], soft_oracle[:, k], f" (logits {show(logits)}, tau {tau})")


@pytest.mark.grades("gumbel_softmax", points=1)
@pytest.mark.learning
def test_gumbel_plugged_into_training_still_learns(learner):
    learner.run(gumbel_draws, LOGITS, 1.0, 2, 0, rows=2)   # fails fast
    success = gradelib.success_rate(gradelib.room_env(), learner.run(gradelib.train_patched, "gumbel_softmax", 0))
    gradelib.expect_learns("gumbel_softmax", success, gradelib.THRESHOLD["room"])


# ----------------------------------------------------------------------------------------
# discrete_head
# ----------------------------------------------------------------------------------------
def head(fn, key, out, mask, mode="relaxed", tau=1.0, deterministic=False):
    return jax.jit(fn, static_argnums=(3, 4))(key, out, mask, config(mode, tau), deterministic)


def head_draws(fn, mode, tau, n_keys, seed, rows=64, mask=MASK):
    keys = jax.random.split(jax.random.PRNGKey(seed), n_keys)
    out, masks = jnp.tile(LOGITS, (rows, 1)), jnp.tile(mask, (rows, 1))
    res = gradelib.vmapped(fn, (0, None, None, None, None), (3, 4))(keys, out, masks, config(mode, tau), False)
    return np.asarray(res.action).ravel(), np.asarray(res.critic_action).reshape(-1, 5)


@pytest.mark.grades("discrete_head", points=1)
def test_head_shapes(learner):
    B, n = 7, 5
    out = random_logits(1, B, n)
    for mode in MODES:
        for mask_name, mask in [("(B, n) bool", random_mask(1, B, n)), ("(B, 0)", jnp.zeros((B, 0), bool)),
                                ("None", None)]:
            res = learner.run(head, jax.random.PRNGKey(0), out, mask, mode)
            inputs = f" (out ({B}, {n}), mask {mask_name}, critic_action {mode!r})"
            for field, shape in [("action", (B,)), ("critic_action", (B, n)), ("log_prob", (B,))]:
                if not hasattr(res, field):
                    fail(f"discrete_head should return icrl.ActorOut(action, critic_action, log_prob), "
                         f"got {type(res).__name__}")
                expect_shape(f"discrete_head(...).{field}", getattr(res, field), shape, inputs)
            expect(jnp.issubdtype(res.action.dtype, jnp.integer),
                   f"discrete_head{inputs}: action should be integer indices, got dtype {res.action.dtype}")


@pytest.mark.grades("discrete_head", points=2)
@pytest.mark.parametrize("seed", [0, 1])
def test_head_log_prob_softmax_and_deterministic_action_match_oracle(learner, seed):
    B, n = 16, 6
    out = random_logits(seed, B, n, 3.0)
    for mask_name, mask in [("random (B, n) mask", random_mask(seed, B, n)), ("no mask (B, 0)", jnp.zeros((B, 0), bool))]:
        key = jax.random.PRNGKey(seed)
        inputs = f" (random ({B}, {n}) logits, {mask_name}, seed {seed})"
        got = learner.run(head, key, out, mask, "softmax", deterministic=True)
        if gradelib.CHECKING:
            want = ORACLE.discrete_head(key, out, mask, config("softmax"), True)
            expect_close("discrete_head(...).log_prob", got.log_prob, want.log_prob,
                         f"{inputs}: log_prob is the exact E_pi[log pi] = sum_a pi(a) log pi(a) of the masked "
                         f"policy", rtol=1e-4, atol=1e-4)
            expect_close("discrete_head(..., critic_action 'softmax').critic_action", got.critic_action,
                         want.critic_action, f"{inputs}: softmax of the masked logits", rtol=1e-4, atol=1e-6)
            if not np.array_equal(got.action, want.action):
                fail(f"discrete_head(..., deterministic=True){inputs}: the action should be the argmax of the "
                     f"masked logits {show(want.action)}, got {show(got.action)}")


@pytest.mark.grades("discrete_head", points=2)
def test_head_relaxed_and_onehot_critic_actions(learner):
    B, n = 32, 5
    out, mask = random_logits(5, B, n), random_mask(5, B, n)
    key = jax.random.PRNGKey(5)
    relaxed = learner.run(head, key, out, mask, "relaxed")
    ca, a = np.asarray(relaxed.critic_action), np.asarray(relaxed.action)
    inputs = f" (random ({B}, {n}) logits and mask)"
    expect(np.allclose(ca.sum(1), 1, atol=1e-5) and np.all(ca >= 0),
           f"discrete_head(critic_action 'relaxed'){inputs}: critic_action should be the soft sample "
           f"(rows sum to 1), got rows like {show(ca[:2])}")
    expect(np.mean(ca.max(1) > 1 - 1e-4) < 0.9,
           f"discrete_head(critic_action 'relaxed'){inputs}: critic_action is one-hot in almost every row; "
           f"the critic should see the relaxed sample softmax((logits + g) / tau), not the hard action")
    expect(np.all(ca.argmax(1) == a),
           f"discrete_head(critic_action 'relaxed'){inputs}: the executed action must be the argmax of the "
           f"relaxed sample; actions {show(a[:6])}, argmax of critic_action {show(ca.argmax(1)[:6])}")
    onehot = learner.run(head, key, out, mask, "onehot")
    expect_close("discrete_head(critic_action 'onehot').critic_action", onehot.critic_action,
                 jax.nn.one_hot(onehot.action, n), f"{inputs}: the one-hot of the executed action", atol=1e-5)
    w = jax.random.normal(jax.random.PRNGKey(6), (B, n))
    for mode in ("relaxed", "onehot"):
        g = learner.run(head_gradient, key, out, mask, w, mode)
        expect(np.all(np.isfinite(g)) and np.abs(np.asarray(g)).max() > 1e-6,
               f"discrete_head(critic_action {mode!r}){inputs}: the gradient of the critic action with "
               f"respect to the logits is zero (or not finite): the actor could not learn through it "
               f"(straight-through for 'onehot')")


@pytest.mark.grades("discrete_head", points=2)
def test_head_never_samples_a_masked_action(learner):
    for mode in ("relaxed", "onehot"):
        actions, ca = learner.run(head_draws, mode, 1.0, 30, SEED)
        expect(not np.any(actions == 2), f"discrete_head(critic_action {mode!r}): with mask {show(MASK)} "
                                         f"the masked action 2 was sampled {int(np.sum(actions == 2))} times "
                                         f"in {len(actions)} draws")
        expect(np.all(ca[:, 2] < 1e-6), f"discrete_head(critic_action {mode!r}): the critic action gives the "
                                        f"masked action 2 a weight up to {ca[:, 2].max():.3g}; expected 0")
    B, n = 4, 5                                   # a fully masked row: finite, any action
    res = learner.run(head, jax.random.PRNGKey(1), random_logits(2, B, n),
               jnp.zeros((B, n), bool).at[1:, 0].set(True))
    for field in ("critic_action", "log_prob"):
        x = np.asarray(getattr(res, field), np.float64)
        expect(np.all(np.isfinite(x)), f"discrete_head with a fully masked row 0 (no valid action): "
                                       f"{field} is not finite: {show(x)} (use -1e9 for masked logits, not -inf)")
    expect(0 <= int(res.action[0]) < n, f"discrete_head with a fully masked row: action {int(res.action[0])} "
                                         f"is not an action index 0..{n - 1}")


@pytest.mark.grades("discrete_head", points=2)
@pytest.mark.parametrize("tau", [0.5, 2.0])
def test_head_samples_follow_the_masked_policy(learner, tau):
    check_head_distribution(functools.partial(learner.run, head_draws), tau, SEED)


def head_gradient(fn, key, out, mask, w, mode):
    """The gradient of sum(w * critic_action) with respect to the logits."""
    return jax.jit(jax.grad(lambda o: (w * fn(key, o, mask, config(mode)).critic_action).sum()))(out)


def check_head_distribution(draw, tau, seed):
    """draw(mode, tau, n_keys, seed): head_draws of the graded function."""
    actions, ca = draw("relaxed", tau, 100, seed)
    probs = jax.nn.softmax(jnp.where(MASK, LOGITS, -1e9))
    expect_distribution("discrete_head", np.bincount(actions, minlength=5), probs,
                        f" (logits {show(LOGITS)}, mask {show(MASK)}, tau {tau}): actions should follow the "
                        f"masked softmax(logits)", labels=[f"action {i}" for i in range(5)])
    if gradelib.CHECKING:
        _, ca_oracle = head_draws(ORACLE.discrete_head, "relaxed", tau, 100, seed + 1)
        ks("discrete_head: critic_action[:, 0]", ca[:, 0], ca_oracle[:, 0],
           f" (critic_action 'relaxed', tau = config.tau = {tau}, logits {show(LOGITS)})")


@pytest.mark.grades("discrete_head", points=1)
@pytest.mark.learning
def test_head_plugged_into_training_still_learns(learner):
    learner.run(head_draws, "relaxed", 1.0, 2, 0, rows=2)   # fails fast
    params = learner.run(lambda fn, seed: gradelib.train_params(gradelib.room_env(), seed, head=fn), 0)
    success = gradelib.success_rate(gradelib.room_env(), params)
    gradelib.expect_learns("discrete_head", success, gradelib.THRESHOLD["room"])


# ----------------------------------------------------------------------------------------
# actor_loss
# ----------------------------------------------------------------------------------------
def actor_setup(seed, log_alpha, B=24, obs_dim=6, goal_dim=3, n=5):
    k = jax.random.split(jax.random.PRNGKey(seed), 5)
    params = icrl.init_params(k[0], obs_dim, ActionSpec("discrete", n), goal_dim, config())
    params["log_alpha"] = jnp.asarray(log_alpha)
    batch = icrl.Batch(obs=jax.random.normal(k[1], (B, obs_dim)),
                       action=jax.nn.softmax(jax.random.normal(k[2], (B, n))),
                       mask=random_mask(seed, B, n), goal=jax.random.normal(k[3], (B, goal_dim)))
    return params, batch, k[4]


actor_jitted = functools.partial(jitted, static=(4, 5))     # actor_loss(..., config, head)


def actor_gradient(fn, actor_params, params, key, batch, cfg, head):
    """The gradient of the loss with respect to actor_params."""
    return jax.jit(jax.grad(lambda ap, p: fn(ap, p, key, batch, cfg, head)[0]))(actor_params, params)


@pytest.mark.grades("actor_loss", points=1)
def test_actor_loss_returns_two_scalars(learner):
    params, batch, key = actor_setup(0, 0.0)
    out = learner.run(actor_jitted, params["actor"], params, key, batch, config(), PLAIN.discrete_head)
    if not (isinstance(out, tuple) and len(out) == 2):
        fail(f"actor_loss should return a pair (loss, entropy), got {type(out).__name__}")
    for name, x in zip(("loss", "entropy"), out):
        expect_shape(f"actor_loss(...) {name}", x, (), " (a scalar)")


@pytest.mark.grades("actor_loss", points=3)
@pytest.mark.parametrize("mode", ["softmax", "relaxed"])
def test_actor_loss_and_gradient_match_oracle(learner, mode):
    for seed, log_alpha in [(0, 0.0), (1, -1.5), (2, 0.7)]:
        params, batch, key = actor_setup(seed, log_alpha)
        cfg = config(mode)
        inputs = (f" (random params and batch of 24, log_alpha {log_alpha}, head discrete_head with "
                  f"critic_action {mode!r}, the same key, seed {seed})")
        got = learner.run(actor_jitted, params["actor"], params, key, batch, cfg, PLAIN.discrete_head)
        grad = learner.run(actor_gradient, params["actor"], params, key, batch, cfg, PLAIN.discrete_head)
        if gradelib.CHECKING:
            want = ORACLE.actor_loss(params["actor"], params, key, batch, cfg, PLAIN.discrete_head)
            expect_close("actor_loss(...) loss", got[0], want[0],
                         f"{inputs}: mean(alpha * log_prob - f(o, critic_action, g))", rtol=1e-4, atol=1e-4)
            expect_close("actor_loss(...) entropy", got[1], want[1], f"{inputs}: -mean(log_prob)", rtol=1e-4, atol=1e-4)
            want_grad = actor_gradient(PLAIN.actor_loss, params["actor"], params, key, batch, cfg, PLAIN.discrete_head)
            for (path, g), w in zip(jax.tree_util.tree_flatten_with_path(grad)[0], jax.tree.leaves(want_grad)):
                expect_close(f"the gradient of actor_loss with respect to actor_params{jax.tree_util.keystr(path)}",
                             g, w, inputs, rtol=1e-3, atol=1e-5)


@pytest.mark.grades("actor_loss", points=1)
def test_actor_gradient_reaches_the_actor_through_the_soft_action(learner):
    """With alpha ~ 0 only the critic term is left: its gradient must reach the actor."""
    params, batch, key = actor_setup(4, -30.0)
    for mode in ("relaxed", "softmax"):
        grad = learner.run(actor_gradient, params["actor"], params, key, batch, config(mode), PLAIN.discrete_head)
        size = max(float(np.abs(np.asarray(g)).max()) for g in jax.tree.leaves(grad))
        expect(size > 1e-6, f"actor_loss with alpha = exp(-30) ~ 0 (critic_action {mode!r}): the gradient "
                            f"with respect to actor_params is zero, so the critic cannot teach the actor; "
                            f"score the actor's fresh out.critic_action with the critic, not batch.action")


@pytest.mark.grades("actor_loss", points=1)
@pytest.mark.learning
def test_actor_loss_plugged_into_training_still_learns(learner):
    params, batch, key = actor_setup(0, 0.0)                           # fails fast
    learner.run(actor_jitted, params["actor"], params, key, batch, config(), PLAIN.discrete_head)
    params = learner.run(lambda fn, seed: gradelib.train_params(gradelib.room_env(), seed, actor_loss=fn), 0)
    success = gradelib.success_rate(gradelib.room_env(), params)
    gradelib.expect_learns("actor_loss", success, gradelib.THRESHOLD["room"])
