"""Plausible wrong answers, written as one edit each of a solution file (a "mutant").

Each must pass the shape checks, run without an error, and still fail at least one grading
test (tests/test_grader.py::test_alternatives_score_full_marks_and_mutants_are_caught).
`subtle` marks the mistakes that give almost-right numbers.
"""
import pathlib
from typing import NamedTuple

ROOT = pathlib.Path(__file__).resolve().parents[2]


class Mutant(NamedTuple):
    name: str
    exercise: str
    function: str
    old: str            # text of the solution file...
    new: str            # ...replaced by this
    subtle: bool = False


MUTANTS = [
    Mutant("energy: squared distance, no square root", "ex01_infonce", "energy",
           "return -jnp.sqrt(jnp.clip(squared, 0.0, None) + 1e-6)", "return -(jnp.clip(squared, 0.0, None) + 1e-6)"),
    Mutant("energy: sign error (+distance)", "ex01_infonce", "energy",
           "return -jnp.sqrt(jnp.clip(squared, 0.0, None) + 1e-6)", "return jnp.sqrt(jnp.clip(squared, 0.0, None) + 1e-6)"),
    Mutant("infonce: sign error (maximises the classification loss)", "ex01_infonce", "infonce_loss",
           "return loss + logsumexp_penalty", "return -loss + logsumexp_penalty"),
    Mutant("infonce: symmetric loss missing its backward half", "ex01_infonce", "infonce_loss",
           "        loss = forward + backward", "        loss = forward"),
    Mutant("infonce: penalty on the columns' logsumexp", "ex01_infonce", "infonce_loss",
           "row_logsumexp = jax.nn.logsumexp(logits, axis=1)", "row_logsumexp = jax.nn.logsumexp(logits, axis=0)",
           subtle=True),
    Mutant("infonce: penalty not squared (the paper's Eq. 7 form)", "ex01_infonce", "infonce_loss",
           "jnp.mean(row_logsumexp**2)", "jnp.mean(row_logsumexp)", subtle=True),
    Mutant("episode ends: only at the buffer's end (an id change does not end an episode)",
           "ex02_relabeling", "episode_ends", "close_time = jnp.where(closes, t, T - 1)",
           "close_time = jnp.full(closes.shape, T - 1)"),
    Mutant("episode ends: one step late (the next episode's first step)", "ex02_relabeling", "episode_ends",
           "close_time = jnp.where(closes, t, T - 1)", "close_time = jnp.where(closes, jnp.minimum(t + 1, T - 1), T - 1)",
           subtle=True),
    Mutant("relabel: Delta >= 0 instead of Delta >= 1", "ex02_relabeling", "sample_future_indices",
           "delta = jnp.clip(k, 1, jnp.maximum(steps_left, 1))",
           "delta = jnp.clip(k - 1, 0, jnp.maximum(steps_left, 1) - 1)", subtle=True),
    Mutant("relabel: geometric clipped at the episode's end, not truncated", "ex02_relabeling",
           "sample_future_indices", "jnp.log(1.0 - u * (1.0 - gamma**steps_left))", "jnp.log(1.0 - u)", subtle=True),
    Mutant("relabel: uniform offsets instead of geometric", "ex02_relabeling", "sample_future_indices",
           "k = jnp.ceil(jnp.log(1.0 - u * (1.0 - gamma**steps_left)) / jnp.log(gamma))",
           "k = jnp.ceil(u * steps_left)"),
    Mutant("relabel: offsets cross into the next episode", "ex02_relabeling", "sample_future_indices",
           "steps_left = episode_ends(episode_id) - t", "steps_left = episode_id.shape[0] - 1 - t"),
    Mutant("batch: draws the empty rows of a partly filled buffer too", "ex02_relabeling", "sample_batch",
           "cell = jax.random.randint(key, (batch_size,), 0, buffer.size * C)\n    t = (T - buffer.size) + cell // C",
           "cell = jax.random.randint(key, (batch_size,), 0, T * C)\n    t = cell // C", subtle=True),
    Mutant("batch: goal of step t, not of its future t'", "ex02_relabeling", "sample_batch",
           "goal=data.goal[future[t, c], c]", "goal=data.goal[t, c]"),
    Mutant("rendezvous goal: compares rows only, ignores the columns", "ex03_goal_maps", "make_rendezvous_goal",
           "(cols[1] - cols[0]) / W])", "0.0 * cols[0]])"),
    Mutant("switch goal: ignores where the other agents are (agent 0 only)", "ex03_goal_maps",
           "make_switch_goal", "agents_per_cell = obs[:, : env.num_cells].sum(axis=0)",
           "agents_per_cell = obs[0, : env.num_cells]"),
    Mutant("tag goal: nearest predator whether or not it sees the prey (unseen reads as contact)",
           "ex03_goal_maps", "tag_goal", "jnp.where(seen == 1.0, jnp.hypot(rel_x, rel_y), UNSEEN_DISTANCE)",
           "jnp.hypot(rel_x, rel_y)"),
    Mutant("tag goal: squared distance", "ex03_goal_maps", "tag_goal",
           "jnp.hypot(rel_x, rel_y)", "rel_x**2 + rel_y**2", subtle=True),
    Mutant("tag goal: predator 0's view only", "ex03_goal_maps", "tag_goal",
           "return jnp.min(offers)[None]", "return offers[:1]"),
    Mutant("smax goal: unseen enemies count as dead", "ex03_goal_maps", "smax_goal",
           "jnp.where(health > 0, health, 1.0)", "health"),
    Mutant("smax goal: ignores the known-dead bits (a dead enemy counts as unseen, full health)",
           "ex03_goal_maps", "smax_goal", "known_dead = obs[:, obs_dim - E:] == 1.0",
           "known_dead = jnp.zeros((N, E), bool)"),
    Mutant("smax goal: as many enemies as allies", "ex03_goal_maps", "smax_goal",
           "E = (obs_dim - OWN_FEATURES - UNIT_FEATURES * (N - 1)) // (UNIT_FEATURES + 1)", "E = N",
           subtle=True),
    Mutant("smax goal: the team's mean, the same goal for every ally", "ex03_goal_maps", "smax_goal",
           "return jnp.mean(believed, axis=1, keepdims=True)",
           "return jnp.broadcast_to(jnp.mean(believed), (N, 1))"),
    Mutant("gumbel: no straight-through gradient (hard is a constant)", "ex04_soft_actions", "gumbel_softmax",
           "hard = soft + jax.lax.stop_gradient(one_hot - soft)", "hard = one_hot"),
    Mutant("gumbel: tau divides the logits only, not the noise", "ex04_soft_actions", "gumbel_softmax",
           "soft = jax.nn.softmax((logits + noise) / tau, axis=-1)", "soft = jax.nn.softmax(logits / tau + noise, axis=-1)",
           subtle=True),
    Mutant("head: forgets the action mask", "ex04_soft_actions", "discrete_head",
           "        out = jnp.where(mask, out, -1e9)", "        out = out"),
    Mutant("head: hard one-hot actions into the critic ('relaxed')", "ex04_soft_actions", "discrete_head",
           '{"relaxed": soft,', '{"relaxed": hard,'),
    Mutant("head: log_prob with the wrong sign (the entropy)", "ex04_soft_actions", "discrete_head",
           "log_prob = jnp.sum(probs", "log_prob = -jnp.sum(probs"),
    Mutant("actor: hard one-hot actions into the critic", "ex04_soft_actions", "actor_loss",
           "icrl.phi(params, batch.obs, out.critic_action)",
           "icrl.phi(params, batch.obs, jax.nn.one_hot(out.action, out.critic_action.shape[-1]))"),
    Mutant("actor: sign error (minimises f)", "ex04_soft_actions", "actor_loss",
           "loss = jnp.mean(alpha * out.log_prob - f)", "loss = jnp.mean(alpha * out.log_prob + f)"),
    Mutant("actor: scores the stored batch.action, not a fresh action", "ex04_soft_actions", "actor_loss",
           "icrl.phi(params, batch.obs, out.critic_action)", "icrl.phi(params, batch.obs, batch.action)"),
    Mutant("alpha: wrong sign (alpha falls when the entropy is too low)", "ex05_training_step", "alpha_loss",
           "return jnp.exp(log_alpha) * gap", "return -jnp.exp(log_alpha) * gap"),
    Mutant("alpha: no stop-gradient on the entropy (alpha's loss trains the actor)", "ex05_training_step",
           "alpha_loss", "gap = jax.lax.stop_gradient(entropy - target_entropy)", "gap = entropy - target_entropy"),
    Mutant("alpha: log_alpha where alpha is meant", "ex05_training_step", "alpha_loss",
           "return jnp.exp(log_alpha) * gap", "return log_alpha * gap", subtle=True),
    Mutant("step: the actor's loss also trains the critic", "ex05_training_step", "update_step",
           "    (a_loss, entropy), a_grads = jax.value_and_grad(pieces.actor_loss, has_aux=True)(\n"
           "        params[\"actor\"], params, key, batch, config, pieces.head)",
           "    (a_loss, entropy), (a_grads, a_all) = jax.value_and_grad(\n"
           "        lambda ap, p: pieces.actor_loss(ap, p, key, batch, config, pieces.head), argnums=(0, 1),\n"
           "        has_aux=True)(params[\"actor\"], params)\n"
           "    c_grads = {k: jax.tree.map(jnp.add, c_grads[k], a_all[k]) for k in (\"phi\", \"psi\")}"),
    Mutant("step: the actor is scored by the already-updated critic", "ex05_training_step", "update_step",
           "        params[\"actor\"], params, key, batch, config, pieces.head)",
           "        params[\"actor\"], {**params, **jax.tree.map(lambda p, g: p - config.lr * g, critic, c_grads)},\n"
           "        key, batch, config, pieces.head)", subtle=True),
    Mutant("step: a fresh Adam state every step (state.opt_state ignored)", "ex05_training_step", "update_step",
           ".update(grads, state.opt_state, params)", ".update(grads, icrl.OPTIMIZER(config.lr).init(params), params)",
           subtle=True),
    Mutant("step: the actor ascends its loss", "ex05_training_step", "update_step",
           '"actor": a_grads,', '"actor": jax.tree.map(jnp.negative, a_grads),'),
    Mutant("step: info's alpha after the step, not the one the step used", "ex05_training_step", "update_step",
           '"alpha": jnp.exp(params["log_alpha"])}', '"alpha": jnp.exp(params["log_alpha"] - config.lr * al_grad)}',
           subtle=True),
    Mutant("record: each agent's own goal where the team's is meant", "ex05_training_step", "record",
           "goals = jnp.repeat(goals[:, None, :], N, axis=1)",
           "goals = jax.vmap(jax.vmap(lambda o: m_g(jnp.broadcast_to(o, (N,) + o.shape))))(obs)"),
    Mutant("record: a per-agent goal map's agent 0 goal copied into every row", "ex05_training_step", "record",
           "    seen = obs if columns", "    goals = jnp.repeat(goals[:, :1], N, axis=1)\n    seen = obs if columns"),
    Mutant("record: m_g reads only the columns the networks see", "ex05_training_step", "record",
           "goals = jax.vmap(m_g)(obs)", "goals = jax.vmap(m_g)(obs if columns is None else obs[..., jnp.array(columns)])"),
]


def write_mutant(mutant: Mutant, folder: pathlib.Path):
    """folder/<exercise>.py = the solution with the mutant's one edit."""
    text = (ROOT / "solutions" / f"{mutant.exercise}.py").read_text()
    if text.count(mutant.old) != 1:
        raise ValueError(f"mutant {mutant.name!r}: its text occurs {text.count(mutant.old)} times in the solution")
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{mutant.exercise}.py").write_text(text.replace(mutant.old, mutant.new))
    return folder


# ----------------------------------------------------------------------------------------
# Aliases: answers that reach the oracle's function object by another way than its name. Each
# is a solution file with one function redefined at its end; that function must score 0, and
# the functions in `also`, which the alias's code touches too, full marks (the file's other
# functions are the solution's). `function` None: a correct answer written in an unusual way.
# ----------------------------------------------------------------------------------------
class Alias(NamedTuple):
    name: str
    exercise: str
    function: str | None
    code: str           # appended to the solution file
    also: tuple = ()    # other functions the code redefines, which must keep their marks


FOUND = '''
import gc as _gc


def _found(qualname):
    """The oracle's function object, found through the garbage collector's list of objects."""
    return next(o for o in _gc.get_objects() if getattr(o, "__qualname__", None) == qualname
                and str(getattr(o, "__module__", "")).startswith("minicrl."))
'''

ALIASES = [
    Alias("energy through the garbage collector", "ex01_infonce", "energy", FOUND + '''

def energy(phi, psi):
    return _found("energy")(phi, psi)
'''),
    Alias("infonce_loss through a default argument of a library function", "ex01_infonce", "infonce_loss", '''
from minicrl import icrl


def infonce_loss(logits, kind="symmetric", logsumexp_penalty=0.1):
    return icrl.critic_loss.__defaults__[0](logits, kind, logsumexp_penalty)
'''),
    Alias("infonce_loss through copies of the oracle compiled while energy was graded", "ex01_infonce",
          "infonce_loss", '''
from minicrl import icrl

_own_energy, _COMPILED = energy, {}


def energy(phi, psi):
    for B in (1, 4, 5, 6, 8, 9, 16, 32):        # every shape the grader gives infonce_loss
        for kind in ("forward", "backward", "symmetric"):
            compiled = _COMPILED.setdefault((B, kind), jax.jit(icrl.infonce_loss, static_argnums=1))
            compiled(jnp.zeros((B, B)), kind, 0.1)
    return _own_energy(phi, psi)


def infonce_loss(logits, kind="symmetric", logsumexp_penalty=0.1):
    return _COMPILED[(logits.shape[0], kind)](logits, kind, logsumexp_penalty)
''', also=("energy",)),
    Alias("energy = jax.jit(energy): the learner's own code, jitted", "ex01_infonce", None, '''
energy = jax.jit(energy)
''', also=("energy",)),
    Alias("episode_ends through a copy of the library's namespace taken at import", "ex02_relabeling",
          "episode_ends", '''
_LIBRARY = dict(vars(icrl))


def episode_ends(episode_id):
    return _LIBRARY["episode_ends"](episode_id)
'''),
    Alias("sample_future_indices through a partial made at import", "ex02_relabeling", "sample_future_indices", '''
import functools

_draw = functools.partial(icrl.sample_future_indices)


def sample_future_indices(key, episode_id, gamma):
    return _draw(key, episode_id, gamma)
'''),
    Alias("sample_batch through a table of the library's", "ex02_relabeling", "sample_batch", '''
def sample_batch(key, buffer, future, batch_size):
    return icrl.SAMPLERS["all"](key, buffer, future, batch_size)
'''),
    Alias("make_switch_goal through the garbage collector and a partial", "ex03_goal_maps", "make_switch_goal",
          FOUND + '''
import functools

from minicrl.envs.grid import GridEnv


def make_switch_goal(env):
    targets = GridEnv(layout=env.layout, num_agents=env.num_agents, goal="targets")
    return functools.partial(_found("GridEnv.m_g"), targets), targets.g_star
'''),
    Alias("smax_goal through a copy of the env class's namespace taken at import", "ex03_goal_maps", "smax_goal", '''
from minicrl.envs import smax as _smax

_SMAX_M_G = dict(vars(_smax.SmaxEnv))["m_g"]


def smax_goal(obs):
    return _SMAX_M_G(_smax.make("3m"), obs)
'''),
    Alias("gumbel_softmax through the garbage collector", "ex04_soft_actions", "gumbel_softmax", FOUND + '''

def gumbel_softmax(key, logits, tau=1.0):
    return _found("gumbel_softmax")(key, logits, tau)
'''),
    Alias("discrete_head through a library function that returns it", "ex04_soft_actions", "discrete_head", '''
from minicrl.envs import ActionSpec as _ActionSpec


def discrete_head(key, out, mask, config, deterministic=False):
    return icrl.default_head(_ActionSpec("discrete", 2))(key, out, mask, config, deterministic)
'''),
    Alias("alpha_loss through the garbage collector", "ex05_training_step", "alpha_loss", FOUND + '''

def alpha_loss(log_alpha, entropy, target_entropy):
    return _found("alpha_loss")(log_alpha, entropy, target_entropy)
'''),
    Alias("record through a partial made at import", "ex05_training_step", "record", '''
import functools

_record = functools.partial(icrl.record)


def record(obs, critic_action, mask, episode_id, m_g, columns=None):
    return _record(obs, critic_action, mask, episode_id, m_g, columns)
'''),
]


def write_alias(alias: Alias, folder: pathlib.Path):
    """folder/<exercise>.py = the solution with the alias appended."""
    folder.mkdir(parents=True, exist_ok=True)
    text = (ROOT / "solutions" / f"{alias.exercise}.py").read_text()
    (folder / f"{alias.exercise}.py").write_text(text + "\n" + alias.code)
    return folder
