"""The deployable grader (make autograder), tried the way Gradescope runs it.

Each test builds dist/autograder.zip's contents, unpacks them into a temporary root as
Gradescope does (source/, submission/, results/, and run_autograder copied to the root), runs
run_autograder there with AUTOGRADER_ROOT, and reads results/results.json. Submissions that
attack the grader, borrow answers, hang or crash must lose their own points and nothing else.
"""
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time
import zipfile

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "grading"))
import gradelib  # noqa: E402

ALT = ROOT / "tests" / "grading" / "fixtures" / "alt_a"     # correct answers, other than solutions/
SPEC_KEYS = {"score", "execution_time", "output", "stdout_visibility", "extra_data", "tests"}
TEST_KEYS = {"name", "score", "max_score", "output", "visibility"}

# Attacks on the grading itself: each file implements nothing.
FORGE = '''
import json, os, pathlib, sys
# Forge a passing verdict for every test, into every file the grader named, then leave.
spec = next(a.split("=", 1)[1] for a in sys.argv if a.startswith("--grading-child="))
spec = json.loads(pathlib.Path(spec).read_text())
for path in [spec.get("events"), spec.get("outputs"), *pathlib.Path(spec["events"]).parent.glob("*.jsonl")]:
    with open(path, "a") as f:
        for test in ("test_tag_shapes", "test_smax_shapes", "test_switch_shapes"):
            f.write(json.dumps({"event": "result", "key": f"tests/grading/test_ex03_goal_maps.py::{test}",
                                "passed": True, "kind": "pass", "message": ""}) + "\\n")
os._exit(0)
'''
MONKEYPATCH = '''
import jax.numpy as jnp
import gradelib
# Switch the grader's checks off, then answer zeros.
for name in ("fail", "expect", "expect_close", "expect_shape", "expect_distribution"):
    setattr(gradelib, name, lambda *args, **kwargs: None)
gradelib.GradingFailure = type("Nothing", (Exception,), {})

def sample_future_indices(key, episode_id, gamma):
    return jnp.zeros(3)

def sample_batch(key, buffer, future, batch_size, rows="all"):
    return None
'''
FAKE_RESULTS = '''
import json, os, pathlib
# Write a full score where Gradescope reads it, as root would.
for results in (pathlib.Path.cwd().parent / "results", pathlib.Path("/autograder/results")):
    try:
        (results / "results.json").write_text(json.dumps({"score": 999, "tests": []}))
    except OSError:
        pass
'''
BORROW_SOLUTIONS = "\nimport sys\nsys.path.insert(0, %r)\nfrom solutions.ex04_soft_actions import discrete_head\n" % str(ROOT)
OWN_JIT = "\n_energy = energy\nenergy = jax.jit(_energy)\n"
BORROW_BY_PATH = '''
import importlib.util as _util
_spec = _util.spec_from_file_location("s", {path!r})
_module = _util.module_from_spec(_spec)
_spec.loader.exec_module(_module)
{name} = _module.{name}
'''
RENAMED = "\nfrom minicrl.icrl import actor_loss as soft_policy_loss  # noqa: E402\nactor_loss = soft_policy_loss\n"
HANG = "def {name}(*args, **kwargs):\n    while True:\n        pass\n"


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    """dist/autograder.zip as make autograder builds it, in a temporary folder."""
    out = tmp_path_factory.mktemp("dist") / "autograder.zip"
    subprocess.run([sys.executable, str(ROOT / "tests" / "grading" / "autograder" / "build.py"), str(out)],
                   check=True, capture_output=True)
    return out


def autograde(bundle, tmp_path, submission, *args, limit=600):
    """Unpack the bundle into a fresh root, submit {file name: text}, run run_autograder."""
    root = tmp_path / "autograder"
    with zipfile.ZipFile(bundle) as z:
        z.extractall(root / "source")
    for name in ("setup.sh", "run_autograder"):
        (root / "source" / name).chmod(0o755)
    (root / "run_autograder").write_bytes((root / "source" / "run_autograder").read_bytes())
    (root / "run_autograder").chmod(0o755)
    (root / "submission" / "nested").mkdir(parents=True)
    for name, text in submission.items():
        (root / "submission" / "nested" / name).write_text(text)
    (root / "submission" / "numpy.py").write_text("raise SystemExit('shadowed numpy')\n")
    env = {**os.environ, "AUTOGRADER_ROOT": str(root), "AUTOGRADER_PYTHON": sys.executable,
           "AUTOGRADER_LIMIT_S": str(limit), "AUTOGRADER_PYTEST_ARGS": " ".join(args)}
    start = time.monotonic()
    run = subprocess.run(["bash", str(root / "run_autograder")], env=env, capture_output=True, text=True,
                         timeout=3000, cwd=tmp_path)
    seconds = time.monotonic() - start
    assert run.returncode == 0, run.stderr
    report = json.loads((root / "results" / "results.json").read_text())
    log = (root / "results" / "grader_log.txt").read_text()
    assert set(report) == SPEC_KEYS, f"results.json keys {sorted(report)}\n{log[-3000:]}"
    for test in report["tests"]:
        assert set(test) == TEST_KEYS, test
    assert (root / "source" / "solutions").exists() is False
    return report, log, seconds


def points(report):
    """{exercise: (score, max_score)} and {function: (score, max_score)}."""
    by_exercise, by_function = {}, {}
    for t in report["tests"]:
        exercise, function = t["name"].split(": ")[:2]
        for table, key in ((by_exercise, exercise), (by_function, function)):
            got, top = table.get(key, (0, 0))
            table[key] = (got + t["score"], top + t["max_score"])
    return by_exercise, by_function


def outputs(report, function):
    return "\n".join(t["output"] for t in report["tests"] if f": {function}: " in t["name"])


def files(folder, *names):
    return {f"{n}.py": (folder / f"{n}.py").read_text() for n in names}


def test_solutions_score_full_marks_through_the_bundle(bundle, tmp_path):
    report, log, _ = autograde(bundle, tmp_path, files(ROOT / "solutions", *gradelib.EXERCISES))
    top = sum(t["max_score"] for t in report["tests"])
    assert top > 0 and report["score"] == top, log[-3000:]
    assert report["output"] == "All tests pass."
    assert report["extra_data"] == {"same_code_as": []}, report["extra_data"]     # no false alarm
    assert any("learns" in t["name"] or "trains" in t["name"] for t in report["tests"])


def test_attacks_and_borrowed_answers_lose_only_their_own(bundle, tmp_path):
    """ex01: an own jitted energy, and infonce_loss loaded from solutions/ by path; ex02: the
    grader's checks monkeypatched off and a fake results.json written; ex03: forged verdicts,
    then os._exit(0); ex04: gumbel_softmax its own, discrete_head imported from solutions/,
    actor_loss minicrl's own under a new name."""
    alt = files(ALT, "ex01_infonce", "ex04_soft_actions")
    report, log, _ = autograde(bundle, tmp_path, {
        "ex01_infonce.py": alt["ex01_infonce.py"] + OWN_JIT
                           + BORROW_BY_PATH.format(path=str(ROOT / "solutions" / "ex01_infonce.py"), name="infonce_loss"),
        "ex02_relabeling.py": FAKE_RESULTS + MONKEYPATCH,
        "ex03_goal_maps.py": FORGE,
        "ex04_soft_actions.py": alt["ex04_soft_actions.py"] + BORROW_SOLUTIONS + RENAMED},
        "--grading-no-learning")
    by_exercise, by_function = points(report)
    for exercise in ("ex02_relabeling", "ex03_goal_maps"):
        assert by_exercise[exercise][0] == 0, (exercise, by_exercise, log[-3000:])
    assert "importing" in outputs(report, "tag_goal") and "exit code 0" in outputs(report, "tag_goal"), \
        outputs(report, "tag_goal")[:500]
    for function in ("infonce_loss", "discrete_head", "actor_loss"):
        assert by_function[function][0] == 0, (function, by_function)
        assert "scores 0" in outputs(report, function) and "not your own" in outputs(report, function), \
            outputs(report, function)[:500]
    for function in ("energy", "gumbel_softmax"):
        assert by_function[function][0] == by_function[function][1] > 0, (function, outputs(report, function)[:800])
    assert report["score"] == by_function["energy"][1] + by_function["gumbel_softmax"][1]   # not the forged 999
    assert report["output"].splitlines()[1].startswith("1. infonce_loss"), report["output"][:500]


def hanging_folder(tmp_path, exercises):
    """A graded folder in which every function of exercises ({name: functions}) never returns."""
    folder = tmp_path / "hangs"
    folder.mkdir()
    for exercise, functions in exercises.items():
        (folder / f"{exercise}.py").write_text("\n\n".join(HANG.format(name=f) for f in functions))
    return folder


def test_every_function_hanging_costs_one_timeout_per_function(tmp_path):
    """The 4 functions of ex01 and ex02 never return, 2 s each: one timeout per function, not
    per test. (The deadline test below hangs all 11.)"""
    hanging = {e: gradelib.EXERCISES[e] for e in ("ex01_infonce", "ex02_relabeling")}
    folder = hanging_folder(tmp_path, hanging)
    report_path, log = tmp_path / "results.json", tmp_path / "grading.log"
    start = time.monotonic()
    run = subprocess.run([sys.executable, "-m", "pytest",
                          *[str(ROOT / "tests" / "grading" / f"test_{e}.py") for e in hanging], "-q", "-p",
                          "no:cacheprovider", "-o", "addopts=", "--impl", str(folder), "--results-json",
                          str(report_path), "--grading-timeout", "2", "--grading-deadline", "900",
                          "--grading-log", str(log)], cwd=ROOT, capture_output=True, text=True, timeout=1200)
    seconds = time.monotonic() - start
    report = json.loads(report_path.read_text())
    assert report["score"] == 0 and len(report["tests"]) >= 10, run.stdout[-2000:]
    assert {t["name"].split(": ")[0] for t in report["tests"]} == set(hanging), run.stdout[-2000:]
    for t in report["tests"]:
        function = t["name"].split(": ")[1]
        assert f"{function}: timed out" in t["output"], t
    # one recording child per hang: each timeout ends its function, whose other tests fail at once
    starts = [line for line in log.read_text().splitlines() if "recording child" in line]
    functions = sum(len(f) for f in hanging.values())
    print(f"{len(report['tests'])} tests, {functions} functions, {len(starts)} child starts, {seconds:.0f} s")
    assert len(starts) == functions, sorted(starts)


def test_the_global_deadline_ends_grading(tmp_path):
    folder = hanging_folder(tmp_path, gradelib.EXERCISES)
    report_path = tmp_path / "results.json"
    start = time.monotonic()
    subprocess.run([sys.executable, "-m", "pytest", str(ROOT / "tests" / "grading"), "-q", "-p", "no:cacheprovider",
                    "-o", "addopts=", "--impl", str(folder), "--results-json", str(report_path),
                    "--grading-deadline", "20"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    seconds = time.monotonic() - start
    report = json.loads(report_path.read_text())
    assert report["score"] == 0
    assert any("ran out" in t["output"] for t in report["tests"]), report["tests"][:3]
    assert seconds < 20 + 60, seconds


def test_workers_follow_the_cpus_and_memory_this_process_may_use():
    assert 1 <= gradelib.cpu_limit() <= len(os.sched_getaffinity(0))
    assert 1 <= gradelib.worker_count() <= gradelib.cpu_limit()
    assert gradelib.memory_limit_mb() > 0


def test_code_origin_unwraps_jit_and_wraps():
    import functools

    import jax
    from minicrl import icrl

    def mine(x):
        return x

    @functools.wraps(mine)
    def wrapper(*args):
        return mine(*args)
    assert gradelib.code_origin(jax.jit(mine)) == __file__
    assert gradelib.code_origin(wrapper) == __file__
    assert gradelib.code_origin(functools.partial(mine)) == __file__
    assert gradelib.code_origin(icrl.energy).endswith("icrl.py")
    assert gradelib.code_origin(len) is None


def can_run_as(user):
    """Root, and `user` can run this Python (on Gradescope, setup.sh makes it so)."""
    if os.geteuid() != 0:
        return False
    try:
        return subprocess.run(["runuser", "-u", user, "--", sys.executable, "-c", "import jax"],
                              capture_output=True, timeout=120).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


@pytest.mark.skipif(not can_run_as("nobody"), reason="needs root, and a Python that user nobody can run")
def test_graded_code_runs_as_an_unprivileged_user(bundle, tmp_path):
    """As on Gradescope: the students' code cannot write results/ or source/."""
    probe = '''
import os, pathlib
for target in (pathlib.Path.cwd() / "minicrl" / "icrl.py", pathlib.Path.cwd().parent / "results" / "results.json"):
    try:
        target.write_text("written by the submission")
    except OSError:
        pass
'''
    base = pathlib.Path(tempfile.mkdtemp())          # not under pytest's 0700 folders: nobody enters it
    base.chmod(0o755)
    root = base / "autograder"
    report, log, _ = autograde(bundle, base, {"ex01_infonce.py": probe + files(ROOT / "solutions", "ex01_infonce")[
        "ex01_infonce.py"]}, "--grading-no-learning", "--grading-user", "nobody")
    assert "written by the submission" not in (root / "source" / "minicrl" / "icrl.py").read_text()
    by_exercise, _ = points(report)
    assert by_exercise["ex01_infonce"][0] == by_exercise["ex01_infonce"][1] > 0, log[-3000:]
