"""What the grading tests share: the oracle, statistical tests, messages, and the runner that
grades one exercise in its own process.

The grader never trusts the graded code to return: each exercise's tests run in a child
pytest process (run_exercise), which writes one JSON line per test to a results file. The
parent watches that file, kills the child when a test exceeds its time limit or the child
dies, records the test that was running, and starts a fresh child for the tests left.
"""
from __future__ import annotations

import functools
import importlib.util
import json
import math
import os
import pathlib
import subprocess
import sys
import tempfile
import time
from types import SimpleNamespace

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]

# exercise file -> the functions it asks for, in the order of the file
EXERCISES = {
    "ex01_infonce": ("energy", "infonce_loss"),
    "ex02_relabeling": ("sample_future_indices", "sample_batch"),
    "ex03_goal_maps": ("make_rendezvous_goal", "make_switch_goal", "tag_goal", "smax_goal"),
    "ex04_soft_actions": ("gumbel_softmax", "discrete_head", "actor_loss"),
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
    """The oracle's functions under jax.jit (eager JAX compiles every operation on its own)."""
    import jax
    o = oracle()
    return SimpleNamespace(
        energy=jax.jit(o.energy), infonce_loss=jax.jit(o.infonce_loss, static_argnums=1),
        sample_future_indices=jax.jit(o.sample_future_indices, static_argnums=2),
        sample_batch=jax.jit(o.sample_batch, static_argnums=3),
        gumbel_softmax=jax.jit(o.gumbel_softmax),
        discrete_head=jax.jit(o.discrete_head, static_argnums=(3, 4)),
        actor_loss=jax.jit(o.actor_loss, static_argnums=(4, 5)))


class OracleCalled(Exception):
    """The graded code called minicrl's own answer to the exercise."""


def raiser(function, what):
    def refuse(*args, **kwargs):
        raise OracleCalled(f"{function} called {what}, the oracle. The exercise is to write it "
                           f"yourself: re-exporting or calling the oracle scores 0")
    refuse.__name__ = function
    return refuse


def oracle_targets(function):
    """(object, attribute) pairs that must refuse while `function` is graded."""
    from minicrl import icrl
    if FUNCTION_TO_EXERCISE[function] == "ex03_goal_maps":
        owner = goal_map_owners()[{"tag_goal": "tag", "smax_goal": "smax"}.get(function, "grid")]
        return [(owner, "m_g", f"the env's own goal map ({owner.__name__}.m_g)")]
    return [(icrl, function, f"minicrl.icrl.{function}")]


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


def refusing(functions):
    return Patched([(obj, attr, raiser(f, what)) for f in functions for obj, attr, what in oracle_targets(f)])


def load_learner(path: pathlib.Path, exercise: str):
    """Import the graded file while the oracle's functions of its exercise refuse, so that even
    `from minicrl.icrl import energy` at the top of the file captures a refusing function."""
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist: the graded folder must hold {exercise}.py")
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


def hall_config():
    """Two agents need a wider network and more updates than one."""
    return tiny_config(hidden=(64, 64), updates_per_epoch=16, num_epochs=20)


# The solution's worst final success over 5 seeds (tests/grading/false_fail_rate.py --learning)
# sits above these thresholds; the untrained policy sits below them.
THRESHOLD = {"room": 0.8, "hall": 0.75}


def expect_learns(function, success, threshold, task="a 12-cell room (one agent, 15 epochs)"):
    expect(success >= threshold,
           f"with your {function} plugged into the oracle's training loop, ICRL on {task} reached "
           f"a success rate of {success:.2f}; expected at least {threshold} (the solution reaches "
           f"more on 5 of 5 seeds). The unit tests above usually say why.")


def train_and_evaluate(env, seed, config=None, **pieces):
    """Train ICRL on env with some pieces replaced; the final deterministic success rate.
    (An answer that cannot run under jit fails in the first epoch's trace, a second or so.)"""
    import jax
    from minicrl import icrl
    jax.clear_caches()   # the oracle's jitted helpers must trace the graded function anew
    config = config or tiny_config()
    train = icrl.make_train(config, env, **pieces)
    params, metrics = train(jax.random.PRNGKey(seed))
    final = [v for v in metrics["eval_success"] if not math.isnan(v)][-1]
    return float(final), metrics


# ----------------------------------------------------------------------------------------
# Running one exercise's tests in a child process, with time limits
# ----------------------------------------------------------------------------------------
STARTUP_LIMIT = 300.0     # seconds to start, import JAX and the graded file, and collect


class Child(subprocess.Popen):
    """A child pytest that is killed however its parent leaves the `with` block."""

    def __init__(self, cmd, out, env):
        super().__init__(cmd, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT, env=env)

    def __exit__(self, *exc):
        if self.poll() is None:
            self.kill()
        self.wait()


# The graded functions are small and each test compiles them anew, so XLA's compile time is
# most of the grader's CPU time. Two settings cut it: no optimisation passes (about 40% less),
# and XLA:CPU's older elemental emitters instead of its fusion emitters (compiles ~3x
# faster, runs ~5% slower). The values are the same to float rounding, and the learning checks'
# thresholds were measured with these settings. tests/test_notebooks.py and `make test` use them.
CHILD_ENV = {"JAX_DISABLE_MOST_OPTIMIZATIONS": "1", "XLA_FLAGS": "--xla_cpu_use_fusion_emitters=false"}


def run_exercise(test_file, impls, nodeids=None, test_limit=300.0, learning_limit=900.0,
                 skip_learning=False, log=None):
    """Run test_file's tests in child pytest processes; returns {nodeid: result dict}.

    impls: [{"name", "dir", "functions"}]; functions limits that impl to the tests grading
    them (None: all). With one impl, nodeids are the parent's; with several, each result
    carries its impl's name. A child that hangs or dies fails the test it was running (or,
    while it imports a graded file, every test of that file); a fresh child then runs the
    tests left.
    """
    results, done = {}, set()
    workdir = pathlib.Path(tempfile.mkdtemp(prefix="grading_"))
    by_dir = {str(pathlib.Path(i["dir"]) / f"{pathlib.Path(test_file).stem.removeprefix('test_')}.py"): i["name"]
              for i in impls}
    for attempt in range(1000):
        spec = {"impls": impls, "nodeids": nodeids, "skip_learning": skip_learning,
                "exclude": sorted(done), "results": str(workdir / f"results{attempt}.jsonl")}
        spec_path = workdir / f"spec{attempt}.json"
        spec_path.write_text(json.dumps(spec))
        out_path, results_path = workdir / f"out{attempt}.txt", pathlib.Path(spec["results"])
        env = {**CHILD_ENV, **os.environ, "JAX_PLATFORMS": "cpu",   # always: on a GPU machine each
               # child would preallocate most of the GPU's memory, and parallel children collide
               "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
        cmd = [sys.executable, "-m", "pytest", str(test_file), "-q", "-p", "no:cacheprovider",
               "--no-header", "-o", "addopts=", "--timeout=0", f"--grading-child={spec_path}"]
        collected, current, seen = None, None, 0
        started, limit = time.monotonic(), STARTUP_LIMIT
        with open(out_path, "w") as out, Child(cmd, out, env) as child:
            while True:
                code = child.poll()
                lines = results_path.read_text().splitlines() if results_path.exists() else []
                for line in lines[seen:]:
                    if not line.endswith("}"):
                        break          # a line still being written
                    seen += 1
                    e = json.loads(line)
                    if e["event"] == "collected":
                        collected = e["keys"]
                    elif e["event"] in ("start", "importing"):
                        current, started = e, time.monotonic()
                        limit = learning_limit if e.get("learning") else test_limit
                    elif e["event"] in ("result", "imported"):
                        if e["event"] == "result":
                            results[e["key"]] = e
                            done.add(e["key"])
                        current, started, limit = None, time.monotonic(), test_limit
                if code is not None:
                    break
                if time.monotonic() - started > limit:
                    code = "timeout"
                    break
                time.sleep(0.05)
        if code == 0 or (collected is not None and {k for k, _ in collected} <= done):
            break
        tail = " | ".join(out_path.read_text(errors="replace").strip().splitlines()[-4:])
        why = (f"timed out after {limit:.0f} s (an infinite loop, or far too slow?)" if code == "timeout"
               else f"the test process died with exit code {code} (a crash?): {tail[-600:]}")
        left = [(k, name) for k, name in (collected or [[n, impls[0]["name"]] for n in nodeids or []])
                if k not in done]
        if current is not None and current["event"] == "importing":
            lost = [k for k, name in left if name == by_dir.get(current["impl"])]
            why = f"importing {current['impl']}: {why}"
        elif current is not None:
            lost = [current["key"]]
            why = f"{current['function']}: {why}"
        else:                          # died between tests, or before collecting any
            lost = [k for k, _ in left] or ["<start-up>"]
            why = f"not graded: {why}"
        for k in lost:
            results[k] = {"key": k, "passed": False, "kind": "error", "message": why,
                          "impl": dict(left).get(k, impls[0]["name"])}
            done.add(k)
        if log:
            log(f"{test_file}: {why}")
        if current is None or not [k for k, _ in left if k not in done]:
            break
    return results
