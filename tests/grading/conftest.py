"""The grader: which folder it grades, two child processes per exercise, points and a report.

    pytest tests/grading                       grades solutions/
    pytest tests/grading --impl exercises      grades the shipped stubs (or any folder: --impl PATH,
                                               or the environment variable MINICRL_IMPL)
    pytest tests/grading --results-json r.json writes the grade in Gradescope's results.json format

The test files are ordinary pytest files. In this (parent) process their tests are not run:
each exercise file gets a recording child, which imports the graded file, runs the tests and
writes down only the graded calls' outputs, then a checking child, which never imports it and
runs the same tests on those outputs against the oracle (gradelib.run_exercise; as many files
at once as the CPUs and the memory allow). Each test here reports the checking child's
verdict. So a hang, a crash or an import error costs that function's points, never the grade,
and nothing the graded code prints or writes can pass a test.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import threading
import time
import traceback

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).parent))
import gradelib  # noqa: E402
import similarity  # noqa: E402

HERE = pathlib.Path(__file__).parent
CHILD = None          # the child's spec (a dict) when this process is a child
RESULTS = {}          # parent: test file -> (done, {nodeid: child result}), see start_child
GRADES = {}           # parent (or xdist controller): nodeid -> grade of one test, for the summary


def pytest_addoption(parser):
    group = parser.getgroup("grading", "minicrl exercise grader")
    group.addoption("--impl", default=None,
                    help="folder to grade: solutions (default), exercises, workspace or a path "
                         "(env MINICRL_IMPL)")
    group.addoption("--results-json", default=None, help="write the grade as Gradescope JSON here")
    group.addoption("--grading-timeout", type=float, default=gradelib.TEST_LIMIT,
                    help="seconds one unit test may run before its function is failed (learning "
                         f"checks: {gradelib.LEARNING_LIMIT / gradelib.TEST_LIMIT:g}x; a child's start-up "
                         f"and the time between tests: {gradelib.STARTUP_LIMIT / gradelib.TEST_LIMIT:g}x, "
                         f"never under {gradelib.STARTUP_LIMIT:g} s, since that is the grader's own work)")
    group.addoption("--grading-deadline", type=float, default=None,
                    help="seconds for the whole submission; what is not graded by then scores 0")
    group.addoption("--grading-log", default=None,
                    help="append what the grader's children did (starts, hangs, crashes) to this file")
    group.addoption("--grading-no-learning", action="store_true",
                    help="leave out the learning checks (the unit tests only)")
    group.addoption("--grading-user", default=None,
                    help="run the graded code as this unprivileged user (the grader must be root)")
    group.addoption("--grading-child", default=None, help=argparse.SUPPRESS)  # internal


def option(config, name, default=None):
    try:
        value = config.getoption(name)
    except ValueError:        # this conftest was loaded after the options were parsed
        return default
    return default if value is None else value


def impl_value(config):
    return option(config, "impl") or os.environ.get("MINICRL_IMPL") or "solutions"


def pytest_configure(config):
    global CHILD
    config.addinivalue_line("markers", "grades(function, points=1): the exercise function a test grades")
    spec = option(config, "grading_child")
    if spec:
        CHILD = json.loads(pathlib.Path(spec).read_text())
        gradelib.CHECKING = CHILD["mode"] == "check"
        CHILD["file"] = open(CHILD["events_fd"], "w", buffering=1) if "events_fd" in CHILD else \
            open(CHILD["events"], "a", buffering=1)
        if CHILD["mode"] == "record":
            CHILD["outputs_file"] = open(CHILD["outputs"], "a", buffering=1)
        threading.Thread(target=exit_with_parent, args=(os.getppid(),), daemon=True).start()
    elif not is_grading_run(config) or (impl_value(config) == "solutions" and not (gradelib.ROOT / "solutions").is_dir()):
        config._grading_impl = None     # not grading, or a student copy (make handout): make grade
    else:
        config._grading_impl = gradelib.resolve_impl(impl_value(config))
        seconds = option(config, "grading_deadline")
        config._grading_deadline = None if seconds is None else time.monotonic() + seconds
        config._grading_started = time.monotonic()


def exit_with_parent(parent):
    """A child whose grader died (killed, timed out) stops too, instead of running on."""
    while os.getppid() == parent:
        time.sleep(1.0)
    os._exit(1)


def is_grading_run(config):
    return any(pathlib.Path(a.split("::")[0]).resolve().is_relative_to(HERE) or
               HERE.is_relative_to(pathlib.Path(a.split("::")[0]).resolve())
               for a in (config.args or ["."]))


def exercise_of(item):
    stem = pathlib.Path(str(item.fspath)).stem.removeprefix("test_")
    return stem if stem in gradelib.EXERCISES else None


def grades_marker(item):
    mark = item.get_closest_marker("grades")
    if mark is None:
        return None, 1.0
    return mark.args[0], float(mark.kwargs.get("points", 1))


def event(**fields):
    CHILD["file"].write(json.dumps(fields) + "\n")


# ----------------------------------------------------------------------------------------
# Fixtures the test files use. In the parent they are placeholders (nothing is imported).
# ----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def impl_entry(request):
    if CHILD is None:
        return None
    return getattr(request, "param", None) or CHILD["impls"][0]


LOADED = {}           # recording child: graded file -> (module, import error), imported before the first test


def load(path, exercise):
    """Import a graded file once; an import that raises becomes every test's failure message."""
    if path not in LOADED:
        event(event="importing", impl=str(path))
        try:
            LOADED[path] = gradelib.load_learner(path, exercise), None
        except BaseException as e:   # noqa: BLE001  (a learner's import may raise anything)
            frames = [f for f in traceback.extract_tb(e.__traceback__) if f.filename == str(path)]
            where = f" (line {frames[-1].lineno}: `{frames[-1].line}`)" if frames else ""
            why = str(e) if isinstance(e, FileNotFoundError) else f"{type(e).__name__}: {e}{where}"
            LOADED[path] = None, ImportError(f"could not import {path.name}: {why}")
        event(event="imported", impl=str(path))
    return LOADED[path]


RECORDS = {}          # checking child: the recorded outputs, read once


@pytest.fixture(scope="module")
def learner(request, impl_entry):
    """The graded file's side of each call: learner.run(helper, *args) (gradelib.Recorder in
    the recording child, gradelib.Replayer in the checking child; None in the parent)."""
    if CHILD is None:
        return None
    if CHILD["mode"] == "check":
        if not RECORDS:
            RECORDS.update(gradelib.read_records(CHILD["outputs"]))
        return gradelib.Replayer(RECORDS)
    exercise = pathlib.Path(str(request.fspath)).stem.removeprefix("test_")
    path = pathlib.Path(impl_entry["dir"]) / f"{exercise}.py"
    module, error = load(path, exercise)
    return gradelib.Recorder(module, error, path, impl_entry["name"], CHILD["outputs_file"])


@pytest.fixture(autouse=True)
def _oracle_refuses(request):
    """While a function is graded, the oracle's function of that name refuses; the graded
    file's calls to the other exercise functions of its file go to the oracle's versions."""
    function, _ = grades_marker(request.node)
    if CHILD is None or function is None:
        yield
        return
    learner = request.getfixturevalue("learner")
    learner.begin(key_of(request.node), function)
    changes = []
    if CHILD["mode"] == "record" and learner.module is not None:
        ours = gradelib.oracle()
        for other in gradelib.EXERCISES[gradelib.FUNCTION_TO_EXERCISE[function]]:
            if other != function and hasattr(learner.module, other) and hasattr(ours, other):
                changes.append((learner.module, other, getattr(ours, other)))
    with gradelib.Patched(changes), gradelib.refusing([function] if CHILD["mode"] == "record" else []):
        yield


# ----------------------------------------------------------------------------------------
# Children: select, run, and write one line per test
# ----------------------------------------------------------------------------------------
def pytest_generate_tests(metafunc):
    if CHILD is not None and len(CHILD["impls"]) > 1 and "impl_entry" in metafunc.fixturenames:
        metafunc.parametrize("impl_entry", CHILD["impls"], ids=[i["name"] for i in CHILD["impls"]],
                             indirect=True, scope="module")


def key_of(item):
    return item.nodeid


def impl_of(item):
    callspec = getattr(item, "callspec", None)
    entry = callspec.params.get("impl_entry") if callspec else None
    return entry or (CHILD["impls"][0] if CHILD else None)


def pytest_collection_modifyitems(config, items):
    if CHILD is None:
        if option(config, "grading_no_learning", False):
            left_out = [i for i in items if exercise_of(i) and i.get_closest_marker("learning")]
            config.hook.pytest_deselected(items=left_out)
            items[:] = [i for i in items if i not in left_out]
        for item in items:     # the child's watchdog times these out, not pytest-timeout
            if exercise_of(item):
                item.add_marker(pytest.mark.timeout(0))
                # one child per exercise file: under pytest-xdist (make test's -n 2) the file's
                # tests stay together on one worker (--dist loadgroup)
                item.add_marker(pytest.mark.xdist_group(exercise_of(item)))
                if config._grading_impl is None:
                    item.add_marker(pytest.mark.skip(reason="no solutions/ in a student copy: grade your "
                                                            "work with `make grade`"))
        return
    keep = []
    for item in items:
        function, _ = grades_marker(item)
        impl = impl_of(item)
        if CHILD["nodeids"] is not None and item.nodeid not in CHILD["nodeids"]:
            continue
        if item.nodeid in CHILD["exclude"]:
            continue
        if CHILD["skip_learning"] and item.get_closest_marker("learning"):
            continue
        if impl.get("functions") and function not in impl["functions"]:
            continue
        keep.append(item)
    config.hook.pytest_deselected(items=[i for i in items if i not in keep])
    items[:] = keep
    event(event="collected", keys=[[key_of(i), impl_of(i)["name"], grades_marker(i)[0]] for i in keep])
    if CHILD["mode"] == "record":
        for item in keep:      # import now, so that an import that hangs is timed as one
            exercise = exercise_of(item)
            load(pathlib.Path(impl_of(item)["dir"]) / f"{exercise}.py", exercise)


def describe(item):
    function, points = grades_marker(item)
    return {"key": key_of(item), "name": item.nodeid, "function": function, "points": points,
            "learning": item.get_closest_marker("learning") is not None,
            "impl": impl_of(item)["name"], "test": item.originalname}


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    if CHILD is not None:
        item._grading_start = time.perf_counter()
        event(event="start", **describe(item))


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if CHILD is not None:
        if call.when == "call" or (call.when == "setup" and report.failed):
            seconds = round(time.perf_counter() - item._grading_start, 1)
            if CHILD["mode"] == "record":          # the recording child's results count for nothing
                event(event="end", seconds=seconds, **describe(item))
            else:
                kind, message = ("pass", "") if report.passed else \
                    gradelib.describe_error(call.excinfo.value, grades_marker(item)[0])
                event(event="result", passed=report.passed, kind=kind, message=message, seconds=seconds,
                      **describe(item))
    elif exercise_of(item) and call.when == "call":
        # The grade travels on the report, so that it reaches the summary whichever process
        # ran the test (pytest-xdist runs tests in workers and reports them to a controller).
        message = "" if report.passed else getattr(item, "_grading_message", None) or str(report.longrepr)
        report.user_properties.append(("grading", {**describe_parent(item), "passed": report.passed,
                                                   "message": message, "label": item.name[len(item.originalname):]}))


def pytest_runtest_logreport(report):
    for name, value in report.user_properties:
        if name == "grading":
            GRADES[report.nodeid] = value


# ----------------------------------------------------------------------------------------
# Parent: start the child of each exercise file once, report its results, sum the points
# ----------------------------------------------------------------------------------------
def describe_parent(item):
    function, points = grades_marker(item)
    return {"exercise": exercise_of(item), "function": function, "points": points,
            "test": item.originalname, "learning": item.get_closest_marker("learning") is not None}


def pytest_collection_finish(session):
    if CHILD is None:
        session.config._grading_items = [i for i in session.items if exercise_of(i)]
        if session.config._grading_impl is not None and not os.environ.get("PYTEST_XDIST_WORKER"):
            # all files' children start now, one per core; an xdist worker starts only the
            # files that it is sent, at their first test
            for test_file in dict.fromkeys(str(i.fspath) for i in session.config._grading_items):
                start_child(session.config, test_file)


SLOTS = threading.Semaphore(gradelib.worker_count())    # children at once: CPUs and memory allow
LOG_LOCK = threading.Lock()


def start_child(config, test_file):
    """Start the child of one exercise file, once, in a daemon thread (so that a grader that is
    stopped stops its children too). RESULTS[test_file] = (done event, {nodeid: result})."""
    if test_file in RESULTS:
        return
    done, results = threading.Event(), {}
    impl, limit = config._grading_impl, option(config, "grading_timeout", gradelib.TEST_LIMIT)
    scale = limit / gradelib.TEST_LIMIT
    mine = [i.nodeid for i in config._grading_items if str(i.fspath) == test_file]
    log_path = option(config, "grading_log")

    def log(line):
        if log_path:
            with LOG_LOCK, open(log_path, "a") as f:
                f.write(line + "\n")

    def run():
        with SLOTS:
            try:
                results.update(gradelib.run_exercise(
                    test_file, [{"name": impl.name, "dir": str(impl), "functions": None}], nodeids=mine,
                    test_limit=limit, learning_limit=scale * gradelib.LEARNING_LIMIT,
                    startup_limit=max(1, scale) * gradelib.STARTUP_LIMIT, deadline=config._grading_deadline,
                    user=option(config, "grading_user"), log=log))
            except Exception as error:      # the grader's own failure: every test of the file says so
                results["<start-up>"] = {"passed": False, "message": f"the grader failed: {error!r}"}
            finally:
                done.set()
    RESULTS[test_file] = done, results
    threading.Thread(target=run, daemon=True).start()


@pytest.hookimpl(tryfirst=True)
def pytest_pyfunc_call(pyfuncitem):
    if CHILD is not None or not exercise_of(pyfuncitem):
        return None
    test_file = str(pyfuncitem.fspath)
    start_child(pyfuncitem.config, test_file)
    done, results = RESULTS[test_file]
    done.wait()
    result = results.get(pyfuncitem.nodeid) or results.get("<start-up>")
    if result is None:
        pytest.fail("the grader lost this test's result (the child never reported it)", pytrace=False)
    if not result["passed"]:
        pyfuncitem._grading_message = result["message"]
        pytest.fail(result["message"], pytrace=False)
    return True


def fmt(x):
    return f"{x:g}" if abs(x - round(x)) < 1e-9 else f"{x:.2f}"


def grade_table():
    """Per test function: points scored (a parametrized test's points are split over its cases)."""
    rows = {}
    for nodeid in sorted(GRADES, key=lambda n: list(gradelib.EXERCISES).index(GRADES[n]["exercise"])):
        grade = GRADES[nodeid]
        info = {k: grade[k] for k in ("exercise", "function", "points", "test", "learning")}
        row = rows.setdefault((info["exercise"], info["function"], info["test"]),
                              {"cases": 0, "passed": 0, "messages": [], **info})
        row["cases"] += 1
        row["passed"] += grade["passed"]
        if not grade["passed"]:
            row["messages"].append(f"{grade['label']} {grade['message']}".strip())
    for row in rows.values():
        row["score"] = round(row["points"] * row["passed"] / row["cases"], 2)
    return list(rows.values())


def pytest_terminal_summary(terminalreporter, config):
    if CHILD is not None or not GRADES:
        return
    rows = grade_table()
    impl = config._grading_impl
    write = terminalreporter.write_line
    terminalreporter.section(f"grade of {impl.relative_to(gradelib.ROOT) if impl.is_relative_to(gradelib.ROOT) else impl}")
    total = maximum = 0.0
    for exercise in gradelib.EXERCISES:
        mine = [r for r in rows if r["exercise"] == exercise]
        if not mine:
            continue
        got, top = sum(r["score"] for r in mine), sum(r["points"] for r in mine)
        total, maximum = total + got, maximum + top
        parts = []
        for function in gradelib.EXERCISES[exercise]:
            fr = [r for r in mine if r["function"] == function]
            if fr:
                parts.append(f"{function} {fmt(sum(r['score'] for r in fr))}/{fmt(sum(r['points'] for r in fr))}")
        write(f"{exercise}: {fmt(got)}/{fmt(top)}   ({', '.join(parts)})")
    write(f"total: {fmt(total)}/{fmt(maximum)}")
    missed = [r for r in rows if r["score"] < r["points"]]
    # A stub not yet filled in is one line, so that the wrong answers are not lost among them
    unstarted = [r for r in missed if all("NotImplementedError" in m for m in r["messages"])]
    missed = [r for r in missed if r not in unstarted]
    if unstarted:
        write("")
        write("not started yet (the stub raises NotImplementedError): "
              + ", ".join(dict.fromkeys(r["function"] for r in unstarted)))
    if missed:
        write("")
        write("what to fix first (the first message of each failed test, repeats left out):")
        shown = set()
        for r in missed:
            message = r["messages"][0]
            body = message.split(" ", 1)[-1] if message.startswith("[") else message
            if body not in shown and len(shown) < 12:
                shown.add(body)
                write(f"  {r['function']} / {r['test']}: {message[:600]}")
    path = option(config, "results_json")
    if path:
        user = option(config, "grading_user")
        if user:       # no graded process may outlive the grade, nor write beside it
            subprocess.run(["pkill", "-KILL", "-u", user], check=False)
        write_results(path, rows, total, impl, time.monotonic() - config._grading_started)
        write(f"results written to {path}")


def fix_order(rows):
    """The functions that lost points, in the order to fix them: exercise by exercise, each
    file's functions in its order (the later ones build on the earlier), with the first reason."""
    lines = []
    for exercise, functions in gradelib.EXERCISES.items():
        for function in functions:
            mine = [r for r in rows if r["exercise"] == exercise and r["function"] == function]
            got, top = sum(r["score"] for r in mine), sum(r["points"] for r in mine)
            if mine and got < top:
                first = next(m for r in mine for m in r["messages"])
                lines.append(f"{len(lines) + 1}. {function} ({exercise}.py), {fmt(got)}/{fmt(top)}: "
                             f"{first.split(' ', 1)[-1] if first.startswith('[') else first}"[:400])
    return lines


def write_results(path, rows, total, impl, seconds):
    """The grade in Gradescope's results.json format (its specification's keys, no others);
    extra_data, which Gradescope stores and shows to instructors only, holds the similarity report."""
    order = fix_order(rows)
    output = ("All tests pass." if not order else
              "Fix these functions in this order (each line: points, then the first failed check):\n"
              + "\n".join(order))
    report = {"score": total, "execution_time": round(seconds, 1), "output": output,
              "stdout_visibility": "hidden",
              # instructors only, never scored: functions whose code is the oracle's or a lesson's
              "extra_data": {"same_code_as": similarity.report(impl, gradelib.EXERCISES)},
              "tests": [{"name": f"{r['exercise']}: {r['function']}: {r['test']}", "score": r["score"],
                         "max_score": r["points"], "output": "\n".join(r["messages"]) or "passed",
                         "visibility": "visible"} for r in rows]}
    pathlib.Path(path).write_text(json.dumps(report, indent=1))
