"""Grading exercise 05: alpha_loss, update_step and record.

All three are deterministic, so they are compared with the oracle value for value on random
inputs. The gradients are checked by what each loss may move: alpha's loss only log_alpha,
the critic's only phi and psi, the actor's only the actor. Each is then plugged into the
oracle's training loop: alpha_loss and update_step on the one-agent room, record on the
two-agent hall with two targets, whose goal (the team's occupancy) only both agents reach.
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gradelib
from gradelib import expect, expect_close, expect_shape, fail, show
from minicrl import icrl
from minicrl.envs import ActionSpec

ORACLE = gradelib.jitted_oracle()
PLAIN = gradelib.oracle()          # the oracle's own functions, to build Pieces with
INFO_KEYS = ("critic_loss", "critic_accuracy", "actor_loss", "entropy", "alpha")


def config(mode="relaxed"):
    return icrl.Config(critic_action=mode, hidden=(16, 16), repr_dim=8, batch_size=24, lr=1e-2)


# ----------------------------------------------------------------------------------------
# alpha_loss
# ----------------------------------------------------------------------------------------
CASES = [(0.0, 1.2, 0.8), (-1.5, 0.3, 0.8), (0.7, 2.0, 2.5), (1.1, -0.4, -1.0)]  # log_alpha, H, target


def alpha_value_and_grads(fn, log_alpha, entropy, target):
    """The loss and its gradients with respect to log_alpha and to the entropy."""
    return jax.jit(jax.value_and_grad(fn, argnums=(0, 1)), static_argnums=2)(
        jnp.float32(log_alpha), jnp.float32(entropy), target)


@pytest.mark.grades("alpha_loss", points=1)
def test_alpha_loss_shape_is_a_scalar(learner):
    out = learner.run(lambda fn, *a: jax.jit(fn, static_argnums=2)(*a), jnp.float32(0.3), jnp.float32(1.0), 0.5)
    expect_shape("alpha_loss(0.3, 1.0, 0.5)", out, (), " (a scalar)")


@pytest.mark.grades("alpha_loss", points=2)
def test_alpha_loss_and_its_gradient_match_oracle(learner):
    for log_alpha, entropy, target in CASES:
        value, (g_log_alpha, _) = learner.run(alpha_value_and_grads, log_alpha, entropy, target)
        alpha, gap = np.exp(log_alpha), entropy - target
        inputs = f" (log_alpha {log_alpha}, entropy {entropy}, target_entropy {target})"
        if gradelib.CHECKING:
            want = ORACLE.alpha_loss(jnp.float32(log_alpha), jnp.float32(entropy), target)
            expect_close("alpha_loss", value, want, f"{inputs}: alpha * (entropy - target)", mistakes={
                "the gap with the wrong sign, alpha * (target - entropy)": -alpha * gap,
                "log_alpha * (entropy - target): alpha is exp(log_alpha)": log_alpha * gap})
            expect_close("the gradient of alpha_loss with respect to log_alpha", g_log_alpha, alpha * gap,
                         f"{inputs}: descending it must raise alpha when the entropy is below its target",
                         mistakes={"minus the right gradient: alpha would fall when the entropy is too low": -alpha * gap,
                                   "the gap alone (d/dlog_alpha of log_alpha * gap)": gap})


@pytest.mark.grades("alpha_loss", points=2)
def test_alpha_loss_does_not_train_the_policy(learner):
    for log_alpha, entropy, target in CASES[:2]:
        _, (_, g_entropy) = learner.run(alpha_value_and_grads, log_alpha, entropy, target)
        expect(abs(float(g_entropy)) < 1e-7,
               f"alpha_loss (log_alpha {log_alpha}, entropy {entropy}, target {target}): its gradient with "
               f"respect to the entropy is {float(g_entropy):.4g}, not 0. The entropy must be a constant "
               f"in alpha's loss (jax.lax.stop_gradient): otherwise alpha's loss also trains the actor, "
               f"towards a lower entropy")


@pytest.mark.grades("alpha_loss", points=1)
@pytest.mark.learning
def test_alpha_loss_plugged_into_training_still_learns(learner):
    learner.run(alpha_value_and_grads, *CASES[0])                      # fails fast
    success = gradelib.success_rate(gradelib.room_env(), learner.run(gradelib.train_patched, "alpha_loss", 0))
    gradelib.expect_learns("alpha_loss", success, gradelib.THRESHOLD["room"])


# ----------------------------------------------------------------------------------------
# update_step
# ----------------------------------------------------------------------------------------
def flat_critic_loss(logits, kind, logsumexp_penalty):
    """A critic loss with zero gradient everywhere: the critic must then not move."""
    return 0.0 * jnp.sum(logits)


def critic_only_actor_loss(actor_params, params, key, batch, config, head):
    """An 'actor loss' that depends on the critic only: the actor must then not move, and the
    critic must move by the critic's own loss alone."""
    return -jnp.mean(icrl.critic_f(params, batch.obs, batch.action, batch.goal)), jnp.float32(1.0)


def pieces(loss_fn=None, actor_loss=None, target=0.8):
    """The oracle's pieces (relabeling, m_g and sampling are not used by a step), some replaced."""
    return icrl.Pieces(loss_fn or PLAIN.infonce_loss, None, None, PLAIN.discrete_head, target, None,
                       actor_loss or PLAIN.actor_loss)


def step_setup(seed, log_alpha, mode="relaxed", B=24, obs_dim=6, goal_dim=3, n=5, warm=True):
    k = jax.random.split(jax.random.PRNGKey(seed), 6)
    cfg = config(mode)
    params = icrl.init_params(k[0], obs_dim, ActionSpec("discrete", n), goal_dim, cfg)
    params["log_alpha"] = jnp.asarray(log_alpha, jnp.float32)
    # warm: an Adam state that has seen a step already, so that the step depends on it; a fresh
    # one moves a parameter exactly when its gradient is not zero
    opt = icrl.OPTIMIZER(cfg.lr)
    seen = jax.tree.map(lambda x: 0.1 * jax.random.normal(k[5], x.shape), params)
    opt_state = opt.update(seen, opt.init(params), params)[1] if warm else opt.init(params)
    mask = jax.random.bernoulli(k[4], 0.7, (B, n)).at[:, 0].set(True)
    batch = icrl.Batch(obs=jax.random.normal(k[1], (B, obs_dim)),
                       action=jax.nn.softmax(jax.random.normal(k[2], (B, n))), mask=mask,
                       goal=jax.random.normal(k[3], (B, goal_dim)))
    return icrl.TrainState(params, opt_state), batch, k[5], cfg


def stepped(fn, state, batch, key, cfg, pcs):
    new, info = jax.jit(fn, static_argnums=(3, 4))(state, batch, key, cfg, pcs)
    return new.params, info


def leaves(params):
    return {jax.tree_util.keystr(path): np.asarray(x) for path, x in jax.tree_util.tree_flatten_with_path(params)[0]}


def compare_params(got, want, inputs, what="after the step"):
    got_leaves, want_leaves = leaves(got), leaves(want)
    if sorted(got_leaves) != sorted(want_leaves):
        fail(f"update_step{inputs}: the new params should have the structure of state.params "
             f"({sorted(want_leaves)[:4]}...), got {sorted(got_leaves)[:4]}...")
    for name, w in want_leaves.items():
        part = "the critic (phi, psi)" if name.startswith(("['phi']", "['psi']")) else \
            "alpha" if name.startswith("['log_alpha']") else "the actor"
        expect_close(f"update_step: params{name} {what}", got_leaves[name], w,
                     f"{inputs}; this is {part}'s part", rtol=1e-4, atol=1e-6)


@pytest.mark.grades("update_step", points=1)
def test_update_step_shapes_new_params_and_info(learner):
    state, batch, key, cfg = step_setup(0, 0.0)
    params, info = learner.run(stepped, state, batch, key, cfg, pieces())
    expect(isinstance(info, dict), f"update_step should return (icrl.TrainState, info dict), got info "
                                   f"of type {type(info).__name__}")
    missing = [k for k in INFO_KEYS if k not in info]
    expect(not missing, f"update_step's info lacks {missing}: the progress line and the metrics read "
                        f"critic_loss, critic_accuracy, actor_loss, entropy and alpha")
    for k in INFO_KEYS:
        expect_shape(f"update_step's info[{k!r}]", np.asarray(info[k]), (), " (a scalar)")
    for name, x in leaves(state.params).items():
        got = leaves(params).get(name)
        if got is None:
            fail(f"update_step: the new params lack {name}; they should have the structure of state.params")
        expect_shape(f"update_step: the new params{name}", got, x.shape)


@pytest.mark.grades("update_step", points=3)
@pytest.mark.parametrize("mode", ["relaxed", "softmax"])
def test_update_step_matches_oracle(learner, mode):
    for seed, log_alpha in [(0, 0.0), (1, -1.2), (2, 0.6)]:
        state, batch, key, cfg = step_setup(seed, log_alpha, mode)
        inputs = (f" (random params, a warm Adam state and a batch of 24, log_alpha {log_alpha}, "
                  f"critic_action {mode!r}, the oracle's pieces, seed {seed})")
        params, info = learner.run(stepped, state, batch, key, cfg, pieces())
        if gradelib.CHECKING:
            want_state, want_info = ORACLE.update_step(state, batch, key, cfg, pieces())
            for k in INFO_KEYS:
                if k in info:
                    expect_close(f"update_step's info[{k!r}]", info[k], want_info[k],
                                 f"{inputs} (taken at the parameters the step starts from)", rtol=1e-4, atol=1e-5)
            compare_params(params, want_state.params, inputs)


@pytest.mark.grades("update_step", points=2)
def test_the_critic_moves_by_its_own_loss_only(learner):
    state, batch, key, cfg = step_setup(3, 0.0, warm=False)
    inputs = " (a critic loss that is flat: its gradient is zero everywhere; a fresh Adam state)"
    params, _ = learner.run(stepped, state, batch, key, cfg, pieces(loss_fn=flat_critic_loss))
    for name, x in leaves(state.params).items():
        if name.startswith(("['phi']", "['psi']")):
            moved = np.abs(leaves(params)[name] - x).max()
            expect(moved < 1e-7, f"update_step{inputs}: the critic's params{name} moved by {moved:.3g}. "
                                 f"Only the critic's loss may move phi and psi: differentiate the actor's "
                                 f"loss with respect to the actor's parameters alone")


@pytest.mark.grades("update_step", points=2)
def test_the_actor_moves_by_its_own_loss_only(learner):
    state, batch, key, cfg = step_setup(4, 0.0, warm=False)
    inputs = " (an actor loss that depends on the critic's parameters only; a fresh Adam state)"
    pcs = pieces(actor_loss=critic_only_actor_loss)
    params, _ = learner.run(stepped, state, batch, key, cfg, pcs)
    for name, x in leaves(state.params).items():
        if name.startswith("['actor']"):
            moved = np.abs(leaves(params)[name] - x).max()
            expect(moved < 1e-7, f"update_step{inputs}: the actor's params{name} moved by {moved:.3g}, "
                                 f"but its loss does not depend on them")
    if gradelib.CHECKING:
        want_state, _ = ORACLE.update_step(state, batch, key, cfg, pcs)
        critic = lambda p: {k: v for k, v in p.items() if k in ("phi", "psi")}
        compare_params(critic(params), critic(want_state.params), inputs + ": the critic must move by its own "
                       "loss alone, not by the actor's gradient with respect to phi and psi")


@pytest.mark.grades("update_step", points=1)
@pytest.mark.learning
def test_update_step_plugged_into_training_still_learns(learner):
    state, batch, key, cfg = step_setup(0, 0.0)                          # fails fast
    learner.run(stepped, state, batch, key, cfg, pieces())
    success = gradelib.success_rate(gradelib.room_env(), learner.run(gradelib.train_patched, "update_step", 0))
    gradelib.expect_learns("update_step", success, gradelib.THRESHOLD["room"])


# ----------------------------------------------------------------------------------------
# record
# ----------------------------------------------------------------------------------------
def team_goal(obs):
    """A collective goal map: (N, obs_dim) -> (2,), the team's sums of the last two features."""
    return obs[:, -2:].sum(0)


def second_agent_goal(obs):
    """A collective goal read from agent 1's observation only: (N, obs_dim) -> (3,)."""
    return obs[1, :3]


def own_goals(obs):
    """A per-agent goal map: (N, obs_dim) -> (N, 2), each agent's first two features."""
    return obs[:, :2]


def step_rows(seed, E=3, N=3, obs_dim=6, n=4):
    k = jax.random.split(jax.random.PRNGKey(seed), 3)
    obs = jax.random.normal(k[0], (E, N, obs_dim))
    action = jax.nn.softmax(jax.random.normal(k[1], (E, N, n)))
    mask = jax.random.bernoulli(k[2], 0.6, (E, N, n))
    return obs, action, mask, jnp.arange(E, dtype=jnp.int32) * 7 + seed


def recorded(fn, obs, action, mask, ids, m_g, columns=None):
    return jax.jit(fn, static_argnums=(4, 5))(obs, action, mask, ids, m_g, columns)


def field(rows, name):
    if not hasattr(rows, name):
        fail(f"record should return icrl.Transition(obs, action, mask, goal, episode_id), got "
             f"{type(rows).__name__}")
    return getattr(rows, name)


@pytest.mark.grades("record", points=1)
def test_record_shapes(learner):
    obs, action, mask, ids = step_rows(0)
    E, N, obs_dim = obs.shape
    for m_g, goal_dim in [(team_goal, 2), (own_goals, 2), (second_agent_goal, 3)]:
        rows = learner.run(recorded, obs, action, mask, ids, m_g)
        inputs = f" (E = {E} envs, N = {N} agents, the goal map {m_g.__name__})"
        for name, shape in [("obs", (E, N, obs_dim)), ("action", action.shape), ("mask", mask.shape),
                            ("goal", (E, N, goal_dim)), ("episode_id", (E, N))]:
            expect_shape(f"record(...).{name}", np.asarray(field(rows, name)), shape, inputs)


@pytest.mark.grades("record", points=3)
@pytest.mark.parametrize("m_g", [team_goal, second_agent_goal], ids=["team_sum", "agent_1_reads"])
def test_record_puts_the_team_goal_in_every_row(learner, m_g):
    for seed in (0, 1):
        obs, action, mask, ids = step_rows(seed)
        rows = learner.run(recorded, obs, action, mask, ids, m_g)
        if gradelib.CHECKING:
            want = ORACLE.record(obs, action, mask, ids, m_g, None)
            own = {"each agent's goal from its own observation alone (the team's goal is meant)":
                   np.asarray(obs[..., -2:])} if m_g is team_goal else {}
            expect_close("record(...).goal", field(rows, "goal"), want.goal,
                         f" (random (3, 3, 6) observations, the collective goal map {m_g.__name__}: "
                         f"{m_g.__doc__.split(':')[0].lower()}): every agent's row holds m_g of its env's whole "
                         f"joint observation", mistakes={
                             **own, "the goal of env 0 in every env's rows": np.broadcast_to(want.goal[:1], want.goal.shape)})


@pytest.mark.grades("record", points=2)
def test_record_keeps_a_per_agent_goal_per_agent(learner):
    obs, action, mask, ids = step_rows(2)
    rows = learner.run(recorded, obs, action, mask, ids, own_goals)
    if gradelib.CHECKING:
        want = ORACLE.record(obs, action, mask, ids, own_goals, None)
        expect_close("record(...).goal", field(rows, "goal"), want.goal,
                     " (the per-agent goal map own_goals, (N, obs_dim) -> (N, 2)): agent i's row keeps its own "
                     "goal, row i of m_g's output", mistakes={
                         "agent 0's goal in every row": np.broadcast_to(want.goal[:, :1], want.goal.shape)})


@pytest.mark.grades("record", points=2)
def test_record_stores_what_the_networks_see(learner):
    obs, action, mask, ids = step_rows(3)
    for columns in [(0, 2, 3), (5,)]:
        rows = learner.run(recorded, obs, action, mask, ids, team_goal, columns)
        if gradelib.CHECKING:
            want = ORACLE.record(obs, action, mask, ids, team_goal, columns)
            inputs = f" (columns {columns}, the goal map team_goal reads columns 4 and 5)"
            expect_close("record(...).obs", field(rows, "obs"), want.obs,
                         f"{inputs}: the stored observation is obs[..., columns]")
            expect_close("record(...).goal", field(rows, "goal"), want.goal,
                         f"{inputs}: m_g reads the WHOLE observation, not the columns the networks see")
    rows = learner.run(recorded, obs, action, mask, ids, team_goal)
    for name in ("action", "mask", "episode_id"):
        if gradelib.CHECKING:
            want = np.asarray(getattr(ORACLE.record(obs, action, mask, ids, team_goal, None), name))
            got = np.asarray(field(rows, name))
            if got.shape != want.shape or not np.allclose(got.astype(np.float64), want.astype(np.float64)):
                fail(f"record(...).{name}: expected {show(want[:1])} ... (the critic action and the mask "
                     f"as given, the env's episode id in each of its agents' rows), got {show(got[:1])} ...")


@pytest.mark.grades("record", points=1)
@pytest.mark.learning
def test_record_plugged_into_training_still_learns(learner):
    learner.run(recorded, *step_rows(0), team_goal)                        # fails fast
    env = gradelib.pair_env()
    params = learner.run(gradelib.train_patched, "record", 0, env, gradelib.hall_config())
    success = gradelib.success_rate(env, params, gradelib.hall_config())
    gradelib.expect_learns("record", success, gradelib.THRESHOLD["pair"],
                           task="a 2 x 5 hall with two targets (the team's occupancy is the goal, 20 epochs)")
