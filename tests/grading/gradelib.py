"""What the grading tests share: the oracle, statistical tests, messages, the two sides of a
graded call, and the runner that grades one exercise.

Student code never decides a verdict. Each exercise is graded in two child processes:
  * the *recording* child imports the graded file and runs the tests; each test hands the
    graded function to `learner.run(helper, *args)`, and only the outputs (arrays, and the
    trained parameters of a learning check) are written down, never a verdict;
  * the *checking* child never imports the graded file: it runs the same tests, and each
    `learner.run` returns the recorded outputs of that call, which it compares with the oracle.
The parent watches the recording child, kills it when a function exceeds its time limit or the
child dies, and gives that function's remaining tests the same reason at once.
"""
from __future__ import annotations

import base64
import collections
import functools
import hashlib
import importlib.util
import io
import json
import math
import os
import pathlib
import pwd
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from types import SimpleNamespace

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]

# exercise file -> the functions it asks for, in the order of the file
EXERCISES = {
    "ex01_infonce": ("energy", "infonce_loss"),
    "ex02_relabeling": ("episode_ends", "sample_future_indices", "sample_batch"),
    "ex03_goal_maps": ("make_rendezvous_goal", "make_switch_goal", "tag_goal", "smax_goal"),
    "ex04_soft_actions": ("gumbel_softmax", "discrete_head", "actor_loss"),
    "ex05_training_step": ("alpha_loss", "update_step", "record"),
}
FUNCTION_TO_EXERCISE = {f: ex for ex, fs in EXERCISES.items() for f in fs}

# Distribution tests: every chi-square / KS check rejects at this p-value. A test makes at
# most ~10 checks, so a correct answer fails a test with probability <= ~1e-4 per seed
# (measured over 200 seeds by tests/grading/false_fail_rate.py).
ALPHA = 1e-5


def resolve_impl(value):
    """'solutions', 'exercises', 'workspace' or any folder -> an absolute Path (checked)."""
    path = pathlib.Path(value)
    if not path.is_absolute():
        path = (ROOT / path) if (ROOT / path).exists() or not path.exists() else path.resolve()
    if not path.is_dir():
        raise SystemExit(f"--impl {value}: no such folder ({path}); expected a folder holding "
                         f"{', '.join(f + '.py' for f in EXERCISES)}"
                         + ("  (run `make workspace` first)" if value == "workspace" else ""))
    return path.resolve()


# ----------------------------------------------------------------------------------------
# The oracle, and how it refuses to be called while its namesake is graded
# ----------------------------------------------------------------------------------------
# True in the checking child, the only process that computes the oracle's expectations: a
# test's checks against the oracle sit under `if gradelib.CHECKING:`.
CHECKING = False


def oracle():
    """The oracle's own functions, captured before anything is patched."""
    from minicrl import icrl
    fns = {name: getattr(icrl, name) for ex, names in EXERCISES.items() for name in names
           if hasattr(icrl, name)}
    goal_maps = {f"{kind}_m_g": cls.m_g for kind, cls in goal_map_owners().items()}
    return SimpleNamespace(**fns, **goal_maps)


def goal_map_owners():
    """The env classes whose own m_g answers an exercise-03 function: {kind: class}."""
    from minicrl.envs.grid import GridEnv
    from minicrl.envs.smax import SmaxEnv
    from minicrl.envs.tag import TagEnv
    return {"grid": GridEnv, "tag": TagEnv, "smax": SmaxEnv}


def jitted_oracle():
    """The oracle's functions under jax.jit (eager JAX compiles every operation on its own),
    for the checking child's expectations; where graded code runs, calling one is the grader's bug."""
    import jax
    o = oracle()
    if not CHECKING:
        return SimpleNamespace(**{name: not_here(name) for name in vars(o)})
    return SimpleNamespace(
        energy=jax.jit(o.energy), episode_ends=jax.jit(o.episode_ends), infonce_loss=jax.jit(o.infonce_loss, static_argnums=1),
        sample_future_indices=jax.jit(o.sample_future_indices, static_argnums=2),
        sample_batch=jax.jit(o.sample_batch, static_argnums=3),
        gumbel_softmax=jax.jit(o.gumbel_softmax),
        discrete_head=jax.jit(o.discrete_head, static_argnums=(3, 4)),
        actor_loss=jax.jit(o.actor_loss, static_argnums=(4, 5)), alpha_loss=jax.jit(o.alpha_loss),
        update_step=jax.jit(o.update_step, static_argnums=(3, 4)), record=jax.jit(o.record, static_argnums=(4, 5)))


class OracleCalled(Exception):
    """The graded code called minicrl's own answer to the exercise."""


def refusing_code(function, what):
    """The code of a function that raises OracleCalled, whatever it is called with. It runs in
    the oracle's module, which does not import gradelib: hence the __import__."""
    message = (f"{function} called {what}, the oracle. The exercise is to write it yourself: "
               f"re-exporting or calling the oracle scores 0")
    namespace = {}
    exec(f"def {function}(*args, **kwargs):\n    raise __import__('gradelib').OracleCalled({message!r})\n",
         namespace)
    return namespace[function].__code__


def oracle_targets(function):
    """(function object, what to call it) of the oracle's answers that refuse while `function` is graded."""
    from minicrl import icrl
    if FUNCTION_TO_EXERCISE[function] == "ex03_goal_maps":
        owner = goal_map_owners()[{"tag_goal": "tag", "smax_goal": "smax"}.get(function, "grid")]
        return [(vars(owner)["m_g"], f"the env's own goal map ({owner.__name__}.m_g)")]
    return [(getattr(icrl, function), f"minicrl.icrl.{function}")]


class Patched:
    """Set attributes for a while: Patched([(obj, name, value), ...]) as a context manager."""

    def __init__(self, changes):
        self.changes, self.saved = changes, []

    def __enter__(self):
        for obj, name, value in self.changes:
            self.saved.append((obj, name, getattr(obj, name)))
            setattr(obj, name, value)
        return self

    def __exit__(self, *exc):
        for obj, name, value in reversed(self.saved):
            setattr(obj, name, value)


REFUSED_LAST = [()]     # the functions refusing() was last called with


def refusing(functions):
    """While graded, the oracle's function objects themselves refuse: their code is swapped for
    one that raises (and their defaults dropped), so every reference to them refuses too: the
    module's name, a default argument, a table, a partial, the garbage collector's list. JAX's
    compiled copies are dropped whenever the refused functions change, so that a jitted wrapper
    traced while another function was graded traces the refusing code anew (while the same
    ones refuse, nothing can compile them)."""
    if functions and tuple(functions) != REFUSED_LAST[0]:
        import jax
        jax.clear_caches()
        REFUSED_LAST[0] = tuple(functions)
    return Patched([change for f in functions for fn, what in oracle_targets(f)
                    for change in ((fn, "__defaults__", None), (fn, "__kwdefaults__", None),
                                   (fn, "__code__", refusing_code(f, what)))])


def not_here(name):
    def refuse(*args, **kwargs):
        raise RuntimeError(f"the grader computed ORACLE.{name} outside the checking child: put the "
                           f"check under `if gradelib.CHECKING:`")
    return refuse


def load_learner(path: pathlib.Path, exercise: str):
    """Import the graded file while the oracle's functions of its exercise refuse, so that even
    `from minicrl.icrl import energy` at the top of the file captures a refusing function."""
    if not path.exists():
        raise FileNotFoundError(f"{exercise}.py is not in the graded folder: submit it under exactly "
                                f"this name")
    name = f"graded_{exercise}_{abs(hash(str(path)))}"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    with refusing(EXERCISES[exercise]):
        spec.loader.exec_module(module)
    return module


# ----------------------------------------------------------------------------------------
# Messages and statistics
# ----------------------------------------------------------------------------------------
class GradingFailure(AssertionError):
    """A wrong answer (not a crash): the message says which input, expected and got."""


def fail(message):
    raise GradingFailure(message)


def expect(condition, message):
    if not bool(condition):
        fail(message)


def show(x, digits=4):
    """A short, readable rendering of an array for a failure message."""
    x = np.asarray(x)
    if x.ndim == 0:
        return f"{x.item():.{digits}g}" if x.dtype.kind == "f" else str(x.item())
    with np.printoptions(precision=digits, threshold=12, edgeitems=3, linewidth=100, suppress=True):
        return np.array2string(x, separator=", ")


def expect_shape(name, value, shape, inputs=""):
    got = getattr(value, "shape", None)
    if got is None:
        fail(f"{name}{inputs} should return an array of shape {shape}, got {type(value).__name__}")
    if tuple(got) != tuple(shape):
        fail(f"{name}{inputs}: expected shape {tuple(shape)}, got {tuple(got)}")


def diagnosis(got, candidates, rtol=1e-4, atol=1e-5):
    """' Your value equals <what>.' when the wrong value matches a known mistake, else ''."""
    got = np.asarray(got, np.float64)
    for what, value in candidates.items():
        value = np.asarray(value, np.float64)
        if value.shape == got.shape and np.allclose(got, value, rtol=rtol, atol=atol):
            return f" Your value equals {what}."
    return ""


def expect_close(name, got, expected, inputs="", rtol=1e-4, atol=1e-5, mistakes=None):
    """mistakes: {description: value} of known wrong answers, named in the message if matched."""
    got, expected = np.asarray(got, np.float64), np.asarray(expected, np.float64)
    expect_shape(name, got, expected.shape, inputs)
    if not np.all(np.isfinite(got)):
        fail(f"{name}{inputs}: got non-finite values {show(got)}; expected {show(expected)}")
    bad = ~np.isclose(got, expected, rtol=rtol, atol=atol)
    if bad.any():
        where = tuple(int(i[0]) for i in np.nonzero(bad)) if got.ndim else ()
        at = f" (first mismatch at index {where}: {got[where]:.6g} vs {expected[where]:.6g})" if where else ""
        # a recognised mistake is named first: the summary shows only a message's beginning
        fail(f"{name}{inputs}:{diagnosis(got, mistakes or {}, rtol, atol)} "
             f"Expected {show(expected)}, got {show(got)}{at}.")


def chi2_pvalue(counts, probs):
    """Pearson's chi-square test of counts against category probabilities; categories with an
    expected count below 5 are pooled. Returns (p-value, expected counts)."""
    from jax.scipy.stats import chi2
    counts, probs = np.asarray(counts, np.float64), np.asarray(probs, np.float64)
    n = counts.sum()
    expected = n * probs / probs.sum()
    if np.any((expected == 0) & (counts > 0)):
        return 0.0, expected            # a category of probability 0 was drawn
    keep = expected >= 5
    c = np.append(counts[keep], counts[~keep].sum())
    e = np.append(expected[keep], expected[~keep].sum())
    c, e = c[e > 0], e[e > 0]
    if len(c) < 2:
        return 1.0, expected
    stat = ((c - e) ** 2 / e).sum()
    return float(chi2.sf(stat, len(c) - 1)), expected


def ks_pvalue(a, b):
    """Two-sample Kolmogorov-Smirnov test (asymptotic p-value)."""
    a, b = np.sort(np.ravel(a)), np.sort(np.ravel(b))
    grid = np.concatenate([a, b])
    d = np.abs(np.searchsorted(a, grid, "right") / len(a) - np.searchsorted(b, grid, "right") / len(b)).max()
    ne = len(a) * len(b) / (len(a) + len(b))
    lam = (math.sqrt(ne) + 0.12 + 0.11 / math.sqrt(ne)) * d
    if lam < 0.2:
        return 1.0
    p = 2 * sum((-1) ** (k - 1) * math.exp(-2 * k * k * lam * lam) for k in range(1, 101))
    return float(min(max(p, 0.0), 1.0))


def expect_distribution(name, counts, probs, inputs="", labels=None):
    p, expected = chi2_pvalue(counts, probs)
    if p < ALPHA:
        labels = list(labels) if labels is not None else list(range(len(counts)))
        rows = ", ".join(f"{l}: {int(c)} vs {e:.0f}" for l, c, e in list(zip(labels, counts, expected))[:10])
        fail(f"{name}{inputs}: the frequencies do not follow the expected distribution "
             f"(chi-square p = {p:.2g}). counts vs expected: {rows}")


@functools.lru_cache(maxsize=None)
def vmapped(fn, in_axes, static_argnums):
    """jit(vmap(fn)), built once per function: many draws in one call, compiled once."""
    import jax
    return jax.jit(jax.vmap(fn, in_axes=in_axes), static_argnums=static_argnums)


# ----------------------------------------------------------------------------------------
# The plug-in learning checks: a task small enough to learn in a few seconds
# ----------------------------------------------------------------------------------------
ROOM = ("######",      # one agent, 12 cells, target in a corner, 10 steps
        "#....#",
        "#....#",
        "#...T#",
        "######")
HALL = ("#######",     # two agents meet anywhere in a 2 x 5 hall, 10 steps
        "#.....#",
        "#.....#",
        "#######")
PAIR = ("#######",     # two agents hold both targets of a 2 x 5 hall, 10 steps
        "#T...T#",
        "#.....#",
        "#######")


def tiny_config(**overrides):
    from minicrl import icrl
    return icrl.Config(**{"num_envs": 32, "unroll_length": 8, "num_epochs": 15, "updates_per_epoch": 8,
                          "batch_size": 64, "hidden": (32, 32), "repr_dim": 16, "min_replay": 8,
                          "max_replay": 64, "eval_envs": 128, "eval_every": 5, "lr": 3e-3,
                          "verbose": False, **overrides})


def room_env():
    from minicrl.envs.grid import GridEnv
    return GridEnv(layout=ROOM, num_agents=1, max_steps=10)


def hall_env():
    from minicrl.envs.grid import GridEnv
    return GridEnv(layout=HALL, num_agents=2, max_steps=10, goal="meet")


def pair_env():
    """The team's occupancy is the goal: only the two agents together hold both targets."""
    from minicrl.envs.grid import GridEnv
    return GridEnv(layout=PAIR, num_agents=2, max_steps=10, goal="occupancy")


def hall_config():
    """Two agents need a wider network and more updates than one."""
    return tiny_config(hidden=(64, 64), updates_per_epoch=16, num_epochs=20)


# The solution's worst final success over 5 seeds (tests/grading/false_fail_rate.py --learning)
# sits above these thresholds; the untrained policy sits below them.
THRESHOLD = {"room": 0.8, "hall": 0.75, "pair": 0.6}


def expect_learns(function, success, threshold, task="a 12-cell room (one agent, 15 epochs)"):
    if success is None:       # the recording child
        return
    expect(success >= threshold,
           f"with your {function} plugged into the oracle's training loop, ICRL on {task} reached "
           f"a success rate of {success:.2f}; expected at least {threshold} (the solution reaches "
           f"more on 5 of 5 seeds). The unit tests above usually say why.")


def train_params(env, seed, config=None, **pieces):
    """(Recording child) Train ICRL on env with some pieces replaced; the trained parameters.
    Only these cross to the checking child, which evaluates them (success_rate)."""
    import jax
    from minicrl import icrl
    params, _ = icrl.make_train(config or tiny_config(), env, **pieces)(jax.random.PRNGKey(seed))
    return params


def train_patched(fn, name, seed, env=None, config=None):
    """(Recording child) train_params with minicrl.icrl.<name> replaced by the graded fn: for the
    pieces the loop reaches by name (critic_loss calls energy, update_epoch update_step, ...)."""
    from minicrl import icrl
    with Patched([(icrl, name, fn)]):
        return train_params(env or room_env(), seed, config)


def success_rate(env, params, config=None, g_star=None, deterministic=True, seed=0):
    """(Checking child) The oracle's own evaluation of trained parameters: the success rate of
    the first episode of config.eval_envs envs, the actor commanded g_star (default env.g_star).
    None in the recording child: the evaluation is the oracle's, and it never runs there."""
    if not CHECKING:
        return None
    import jax
    import jax.numpy as jnp
    from minicrl import icrl, runner
    config = config or tiny_config()
    policy = icrl.make_policy(env.g_star if g_star is None else g_star, config,
                              icrl.default_head(env.action_spec), deterministic=deterministic)
    rate = jax.jit(runner.evaluate_on(env, config.eval_envs, policy))
    return float(rate(jax.tree.map(jnp.asarray, params), jax.random.PRNGKey(10_000 + seed)))


def jitted(fn, *args, static=()):
    """A graded call under jax.jit, the usual helper of learner.run (static: argnums)."""
    import jax
    return jax.jit(fn, static_argnums=static)(*args)


# ----------------------------------------------------------------------------------------
# What a graded call may be: the submission's own code, and how its failures read
# ----------------------------------------------------------------------------------------
class LearnerError(Exception):
    """A graded call that raised, as the recording child described it: (kind, message)."""

    def __init__(self, kind, message):
        super().__init__(message)
        self.kind = kind


def code_origin(fn):
    """The file a function's code was compiled from, after unwrapping jax.jit, functools.wraps
    (__wrapped__), bound methods and functools.partial; None if it has no Python code."""
    for _ in range(20):
        inner = getattr(fn, "__wrapped__", None) or getattr(fn, "__func__", None) or \
            (fn.func if isinstance(fn, functools.partial) else None)
        if inner is None:
            break
        fn = inner
    code = getattr(fn, "__code__", None)
    return None if code is None else code.co_filename


def where_from(filename):
    path = pathlib.Path(filename).resolve()
    if path == (ROOT / "minicrl" / "icrl.py").resolve() or path.is_relative_to(ROOT / "minicrl"):
        return f"minicrl's own code ({path.relative_to(ROOT)}, the oracle)"
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def own_function(module, name, path):
    """The graded file's function `name`, if its code was written in that file."""
    fn = getattr(module, name, None)
    if fn is None:
        raise ImportError(f"{path.name} defines no function `{name}`: keep the stub's names and signatures")
    origin = code_origin(fn)
    if origin is None:
        raise OracleCalled(f"{name} is not a Python function written in {path.name} "
                           f"({type(fn).__name__}): answers must be your own code, so it scores 0")
    if pathlib.Path(origin).resolve() != pathlib.Path(path).resolve():
        raise OracleCalled(f"{name} is not your own: its code comes from {where_from(origin)}, not from "
                           f"{path.name}. Answers must be written in the submitted file, so it scores 0")
    return fn


TRACER_ERRORS = ("ConcretizationTypeError", "TracerBoolConversionError", "TracerArrayConversionError",
                 "TracerIntegerConversionError", "UnexpectedTracerError", "NonConcreteBooleanIndexError")


def describe_error(e, function):
    """A failure as (kind, one readable message). kind "assert": a wrong answer; "error": the
    graded code raised (or the oracle refused, or the answer is borrowed)."""
    if isinstance(e, LearnerError):
        return e.kind, str(e)
    if isinstance(e, (GradingFailure, AssertionError)):
        return "assert", str(e).split("\nassert ")[0]
    if isinstance(e, OracleCalled):
        return "error", str(e)
    if isinstance(e, NotImplementedError):
        return "error", f"{function}: NotImplementedError: {e} (the stub is not filled in yet)"
    if isinstance(e, ImportError) and ("could not import" in str(e) or "defines no function" in str(e)):
        return "error", str(e)
    name = type(e).__name__
    first = str(e).strip().splitlines()[0] if str(e).strip() else ""
    graded = [f for f in traceback.extract_tb(e.__traceback__)
              if "/tests/grading/" not in f.filename and f.filename.endswith(tuple(f"{ex}.py" for ex in EXERCISES))]
    where = f" at line {graded[-1].lineno} of {pathlib.Path(graded[-1].filename).name}: `{graded[-1].line}`" \
        if graded else ""
    if name in TRACER_ERRORS:
        return "error", (f"{function} must run under jax.jit, and it does not{where}: it turns a "
                         f"traced array into a Python value (an `if` or `while` on an array, float(x), "
                         f"int(x), np.asarray(x), x.item()...). Use jnp.where, jnp.maximum or "
                         f"jax.lax.cond instead. JAX said: {name}: {first[:200]}")
    return "error", f"{function} raised {name}: {first[:400]}{where}"


# ----------------------------------------------------------------------------------------
# What crosses from the recording child to the checking child: outputs, never verdicts
# ----------------------------------------------------------------------------------------
def encode(x, what="the output"):
    """A graded call's outputs as JSON: arrays (as .npy bytes), numbers, strings, None, and
    tuples, lists, dicts and NamedTuples of them. Anything else is a wrong answer."""
    if isinstance(x, (bool, int, float, str)) or x is None:
        return x
    if isinstance(x, tuple) and hasattr(x, "_fields"):
        return {"namedtuple": type(x).__name__, "fields": list(x._fields), "items": [encode(v, what) for v in x]}
    if isinstance(x, (tuple, list)):
        return {"tuple" if isinstance(x, tuple) else "list": [encode(v, what) for v in x]}
    if isinstance(x, dict):
        return {"dict": [[str(k), encode(v, what)] for k, v in x.items()]}
    if hasattr(x, "shape") and hasattr(x, "dtype"):
        buffer = io.BytesIO()
        np.save(buffer, np.asarray(x), allow_pickle=False)
        return {"array": base64.b64encode(buffer.getvalue()).decode()}
    raise GradingFailure(f"{what} is a {type(x).__name__}; expected arrays (or tuples of arrays)")


def decode(x):
    if not isinstance(x, dict):
        return x
    if "array" in x:
        return np.load(io.BytesIO(base64.b64decode(x["array"])), allow_pickle=False)
    if "namedtuple" in x:
        return collections.namedtuple(x["namedtuple"], x["fields"])(*map(decode, x["items"]))
    if "tuple" in x:
        return tuple(map(decode, x["tuple"]))
    if "list" in x:
        return list(map(decode, x["list"]))
    return {k: decode(v) for k, v in x["dict"]}


def digest(helper, args):
    """A fingerprint of a call's inputs, so the checking child knows it replays the same call."""
    h = hashlib.sha256(getattr(helper, "__qualname__", type(helper).__name__).encode())

    def walk(x):
        if hasattr(x, "shape") and hasattr(x, "dtype") and not isinstance(x, type):
            a = np.asarray(x)
            h.update(f"{a.dtype}{a.shape}".encode() + np.ascontiguousarray(a).tobytes())
        elif isinstance(x, (tuple, list)):
            for v in x:
                walk(v)
        elif isinstance(x, dict):
            for k, v in x.items():
                h.update(str(k).encode())
                walk(v)
        elif isinstance(x, (bool, int, float, str)) or x is None:
            h.update(repr(x).encode())
        else:
            h.update(getattr(x, "__qualname__", type(x).__name__).encode())
    walk(args)
    return h.hexdigest()[:16]


class Recorder:
    """The recording child's `learner`: runs the graded function and writes its outputs down.

    run(helper, *args, **kwargs) calls helper(graded_function, *args, **kwargs), where graded_function is the
    function that the test grades (its `grades` marker), and returns its outputs as numpy."""

    def __init__(self, module, error, path, impl, channel):
        self.module, self.error, self.path, self.impl, self.channel = module, error, path, impl, channel
        self.key, self.function, self.calls = None, None, 0

    def begin(self, key, function):
        self.key, self.function, self.calls = key, function, 0

    def write(self, **record):
        self.channel.write(json.dumps({"key": self.key, "call": self.calls, **record}) + "\n")
        self.channel.flush()

    def run(self, helper, *args, **kwargs):
        stamp = digest(helper, (args, kwargs))
        try:
            if self.error is not None:
                raise self.error
            out = encode(helper(own_function(self.module, self.function, self.path), *args, **kwargs),
                         f"{self.function}'s output")
        except BaseException as e:  # noqa: BLE001  (graded code may raise anything)
            kind, message = describe_error(e, self.function)
            self.write(digest=stamp, raised=kind, message=message)
            self.calls += 1
            raise LearnerError(kind, message) from None
        self.write(digest=stamp, out=out)
        self.calls += 1
        return decode(out)


class Replayer:
    """The checking child's `learner`: returns the recorded outputs, call by call."""

    def __init__(self, records):
        self.records, self.key, self.function, self.calls = records, None, None, 0

    def begin(self, key, function):
        self.key, self.function, self.calls = key, function, 0

    def run(self, helper, *args, **kwargs):
        mine = self.records.get(self.key, [])
        if self.calls >= len(mine):
            raise LearnerError("error", f"{self.function}: no output came back for this call "
                                        f"(the graded process stopped during it)")
        record = mine[self.calls]
        self.calls += 1
        if record.get("digest") != digest(helper, (args, kwargs)) or record.get("call") != self.calls - 1:
            raise LearnerError("error", f"{self.function}: the recorded call does not match the test's "
                                        f"inputs (the graded process did not run this test as written)")
        if "raised" in record:
            raise LearnerError(record["raised"], str(record.get("message", ""))[:2000])
        try:
            return decode(record["out"])
        except Exception as e:  # noqa: BLE001  (a forged record)
            raise LearnerError("error", f"{self.function}: its output could not be read back ({e!r})")


def read_records(path):
    """{test key: [records in call order]} from the recording child's outputs file(s); a line
    that is not a record (printed, forged, cut off) is skipped."""
    records = {}
    for file in sorted(pathlib.Path(path).glob("outputs*.jsonl")):
        for line in file.read_text(errors="replace").splitlines():
            try:
                r = json.loads(line)
                records.setdefault(str(r["key"]), []).append(r)
            except (ValueError, KeyError, TypeError):
                continue
    for key, rs in records.items():      # a test rerun after a restart: keep its last full attempt
        starts = [i for i, r in enumerate(rs) if r.get("call") == 0]
        records[key] = rs[starts[-1]:] if starts else rs
    return records


# ----------------------------------------------------------------------------------------
# Running one exercise: the recording child (watched), then the checking child
# ----------------------------------------------------------------------------------------
# Defaults sized for Gradescope (10 minutes for a submission, half a vCPU): seconds one unit
# test, one learning check, and one child's start-up (Python, pytest, JAX) or the time between
# its tests may take.
TEST_LIMIT, LEARNING_LIMIT, STARTUP_LIMIT = 30.0, 120.0, 60.0
CHILD_PEAK_MB = 650        # a child's peak RSS, measured on the learning checks (tests/grading/README.md)


class Child(subprocess.Popen):
    """A child pytest, in a session of its own, killed with its whole group however its parent
    leaves the `with` block."""

    def __init__(self, cmd, out, env, user=None, pass_fds=()):
        super().__init__(cmd, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT, env=env, start_new_session=True,
                         pass_fds=pass_fds, **({"user": user, "group": user, "extra_groups": []} if user else {}))

    def __exit__(self, *exc):
        try:
            os.killpg(self.pid, 9)
        except (ProcessLookupError, PermissionError):
            pass
        self.wait()


# The graded functions are small and each test compiles them anew, so XLA's compile time is
# most of the grader's CPU time. Two settings cut it: no optimisation passes (about 40% less),
# and XLA:CPU's older elemental emitters instead of its fusion emitters (compiles ~3x
# faster, runs ~5% slower). The values are the same to float rounding, and the learning checks'
# thresholds were measured with these settings. tests/test_notebooks.py and `make test` use them.
CHILD_ENV = {"JAX_DISABLE_MOST_OPTIMIZATIONS": "1", "XLA_FLAGS": "--xla_cpu_use_fusion_emitters=false"}


def child_env(extra=None):
    return {**CHILD_ENV, **os.environ, "JAX_PLATFORMS": "cpu",   # always: on a GPU machine each
            # child would preallocate most of the GPU's memory, and parallel children collide
            "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]), **(extra or {})}


def pytest_cmd(test_file, spec_path):
    return [sys.executable, "-m", "pytest", str(test_file), "-q", "-p", "no:cacheprovider", "--no-header",
            "-o", "addopts=", "--timeout=0", f"--grading-child={spec_path}"]


def file_lines(path):
    return lambda: path.read_text(errors="replace").splitlines() if path.exists() else []


def pipe_lines(fd):
    """A pipe's lines so far, read by a thread (the child writes to the other end)."""
    lines = []

    def read():
        with open(fd, errors="replace") as pipe:
            for line in pipe:
                lines.append(line.rstrip("\n"))
    threading.Thread(target=read, daemon=True).start()
    return lambda: list(lines)


def watch(child, lines_so_far, limits, deadline, on_event):
    """Poll a child and its events until it exits (its code), a limit passes ("timeout") or
    the deadline does ("deadline"). on_event(e) -> the limit of what starts now, or None."""
    seen, started, limit = 0, time.monotonic(), limits["startup"]
    while True:
        code = child.poll()
        lines = lines_so_far()
        for line in lines[seen:]:
            if not line.endswith("}"):
                break          # a line still being written
            seen += 1
            try:
                new = on_event(json.loads(line))
            except (ValueError, KeyError, TypeError):
                continue       # not an event (the graded code wrote to the file)
            if new is not None:
                started, limit = time.monotonic(), new
        if code is not None:
            return code
        if deadline is not None and time.monotonic() > deadline:
            return "deadline"
        if time.monotonic() - started > limit:
            return "timeout"
        time.sleep(0.05)


def record_exercise(test_file, impls, workdir, nodeids, limits, deadline, skip_learning, user, log):
    """Run the recording child until every test has run or is lost: a fresh child takes the
    tests left. Returns the lost tests' results by key (a hang, a crash, the deadline)."""
    lost, done, collected = {}, set(), None
    outdir = workdir / "graded"                  # the only place the graded code may write
    outdir.mkdir(exist_ok=True)
    if user:                                     # it may enter workdir, not list or write it
        entry = pwd.getpwnam(user)
        os.chown(outdir, entry.pw_uid, entry.pw_gid)
        os.chmod(workdir, 0o711)
    extra = {"HOME": str(outdir), "MPLCONFIGDIR": str(outdir),
             "JAX_COMPILATION_CACHE_DIR": str(outdir / "xla")} if user else {}
    env = {k: v for k, v in child_env(extra).items() if not k.startswith("AUTOGRADER")}
    stem = pathlib.Path(test_file).stem.removeprefix("test_")
    by_dir = {str(pathlib.Path(i["dir"]) / f"{stem}.py"): i["name"] for i in impls}
    for attempt in range(1000):
        spec = {"mode": "record", "impls": impls, "nodeids": nodeids, "skip_learning": skip_learning,
                "exclude": sorted(done | set(lost)), "events": str(outdir / f"events{attempt}.jsonl"),
                "outputs": str(outdir / f"outputs{attempt}.jsonl")}
        spec_path = outdir / f"record{attempt}.json"
        spec_path.write_text(json.dumps(spec))
        events_path, state = pathlib.Path(spec["events"]), {"current": None}
        if log:
            log(f"{pathlib.Path(test_file).name}: recording child {attempt} starts")

        def on_event(e):
            # The graded code runs between "importing" and "imported", and between a test's
            # "start" and "end": those get the test's limit. The time outside them is pytest's
            # and the grader's own work, which gets the start-up limit.
            nonlocal collected
            if e["event"] == "collected":
                collected = collected or [tuple(k) for k in e["keys"]]
                return limits["startup"]
            if e["event"] in ("start", "importing"):
                state["current"] = e
                return limits["learning"] if e.get("learning") else limits["test"]
            if e["event"] in ("end", "imported"):
                if e["event"] == "end":
                    done.add(e["key"])
                state["current"] = None
                return limits["startup"]
            return None
        with open(workdir / f"record{attempt}.txt", "w") as out, \
                Child(pytest_cmd(test_file, spec_path), out, env, user) as child:
            code = watch(child, file_lines(events_path), limits, deadline, on_event)
        keys = collected or [(n, impls[0]["name"], None) for n in nodeids or []]
        left = [(k, name, f) for k, name, f in keys if k not in done and k not in lost]
        if collected is not None and not left:
            break
        tail = " | ".join((workdir / f"record{attempt}.txt").read_text(errors="replace").strip().splitlines()[-4:])
        why = {"timeout": "timed out (an infinite loop, or far too slow?)",
               "deadline": "not graded: the grader's time for the whole submission ran out"}.get(
            code, f"the test process died with exit code {code} (a crash, or an exit?): {tail[-600:]}")
        current = state["current"]
        if code == "deadline":
            gone = [k for k, _, _ in left]
        elif current is not None and current["event"] == "importing":
            gone = [k for k, name, _ in left if name == by_dir.get(current["impl"])]
            why = f"importing {current['impl']}: {why}"
        elif current is not None:      # the function that hung or crashed: all its tests left
            gone = [k for k, name, f in left if name == current["impl"] and f == current["function"]]
            gone = gone or [current["key"]]
            why = f"{current['function']}: {why}"
        else:                          # died between tests, or before collecting any
            gone = [k for k, _, _ in left] or ["<start-up>"]
            why = f"not graded: {why}"
        impl_of_key = {k: name for k, name, _ in keys}
        for k in gone:
            lost[k] = {"key": k, "passed": False, "kind": "error", "message": why,
                       "impl": impl_of_key.get(k, impls[0]["name"])}
        if log:
            log(f"{test_file}: {why}")
        if code == "deadline" or not [k for k, _, _ in left if k not in lost]:
            break
    return lost


def run_exercise(test_file, impls, nodeids=None, test_limit=TEST_LIMIT, learning_limit=LEARNING_LIMIT,
                 startup_limit=STARTUP_LIMIT, deadline=None, skip_learning=False, user=None, log=None):
    """Grade test_file's tests: returns {nodeid: result dict}.

    impls: [{"name", "dir", "functions"}]; functions limits that impl to the tests grading
    them (None: all). With one impl, nodeids are the parent's; with several, each result
    carries its impl's name. deadline: a time.monotonic() after which nothing more is graded.
    user: run the graded code as this (unprivileged) user. The recording child runs the graded
    code; the checking child, which never imports it, compares its outputs with the oracle.
    """
    limits = {"test": test_limit, "learning": learning_limit, "startup": startup_limit}
    workdir = pathlib.Path(tempfile.mkdtemp(prefix="grading_"))      # mode 0700: the parent's
    try:
        return grade_in(workdir, test_file, impls, nodeids, limits, deadline, skip_learning, user, log)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)


def grade_in(workdir, test_file, impls, nodeids, limits, deadline, skip_learning, user, log):
    lost = record_exercise(test_file, impls, workdir, nodeids, limits, deadline, skip_learning, user, log)
    results = dict(lost)
    # The verdicts come back through a pipe, never a file that the graded code could write to.
    read_end, write_end = os.pipe()
    spec = {"mode": "check", "impls": impls, "nodeids": nodeids, "skip_learning": skip_learning,
            "exclude": sorted(lost), "outputs": str(workdir / "graded"), "events_fd": write_end}
    spec_path = workdir / "check.json"
    spec_path.write_text(json.dumps(spec))

    def on_event(e):
        if e["event"] == "result":
            results[e["key"]] = e
        return None
    check_limits = {"startup": max(limits.values()) * 10, "test": 0, "learning": 0}
    with open(workdir / "check.txt", "w") as out, \
            Child(pytest_cmd(test_file, spec_path), out, child_env(), pass_fds=(write_end,)) as child:
        os.close(write_end)
        code = watch(child, pipe_lines(read_end), check_limits, deadline, on_event)
    if code != 0 and code != 1:
        tail = " | ".join((workdir / "check.txt").read_text(errors="replace").strip().splitlines()[-4:])
        why = ("not graded: the grader's time for the whole submission ran out" if code == "deadline"
               else f"the grader's checking process stopped ({code}): {tail[-600:]}")
        for k in (nodeids or []):
            results.setdefault(k, {"key": k, "passed": False, "kind": "error", "message": why,
                                   "impl": impls[0]["name"]})
        if log:
            log(f"{test_file}: {why}")
    return results


# ----------------------------------------------------------------------------------------
# How many children at once: the CPUs and the memory this process may use
# ----------------------------------------------------------------------------------------
def read_number(path):
    try:
        return pathlib.Path(path).read_text().split()
    except OSError:
        return None


def cpu_limit():
    """CPUs this process may use: its affinity, capped by a cgroup CPU quota (v2 or v1)."""
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    v2, v1 = read_number("/sys/fs/cgroup/cpu.max"), read_number("/sys/fs/cgroup/cpu/cpu.cfs_quota_us")
    if v2 and v2[0] != "max":
        cpus = min(cpus, float(v2[0]) / float(v2[1]))
    elif v1 and int(v1[0]) > 0:
        cpus = min(cpus, int(v1[0]) / int(read_number("/sys/fs/cgroup/cpu/cpu.cfs_period_us")[0]))
    return max(1, int(cpus))


def memory_limit_mb():
    """Memory this process may use (MB): the cgroup's limit (v2 or v1) or what is available."""
    limits = []
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        value = read_number(path)
        if value and value[0].isdigit() and int(value[0]) < 1 << 60:
            limits.append(int(value[0]) / 2**20)
    meminfo = read_number("/proc/meminfo") or []
    if "MemAvailable:" in meminfo:
        limits.append(int(meminfo[meminfo.index("MemAvailable:") + 1]) / 1024)
    return min(limits) if limits else math.inf


def worker_count():
    """Children that run at once: one per usable CPU, as many as the memory holds (one child
    of CHILD_PEAK_MB each, beside this process), at least one."""
    return max(1, min(cpu_limit(), int(memory_limit_mb() // CHILD_PEAK_MB) - 1))
