"""Tests of the grader in tests/grading (make test runs them; a learner's `make grade` does not).

- the shipped stubs fail every grading test, naming NotImplementedError, and the JSON report
  reads back with score 0;
- three other correct answers per function (fixtures/alt_*) score full marks;
- every plausible wrong answer in mutants.py is caught by a failed check, not by a crash;
- a hanging import, a syntax error, an endless loop and a crash cost only their own tests.
The learning checks are left out here (they are run on solutions/ by the grader itself, and
over 5 seeds by false_fail_rate.py --learning).
"""
import json
import os
import pathlib
import subprocess
import sys

import pytest

HERE = pathlib.Path(__file__).parent / "grading"     # the grader: its conftest, tests and fixtures
sys.path.insert(0, str(HERE))
import gradelib  # noqa: E402
from mutants import MUTANTS, write_mutant  # noqa: E402

FIXTURES = HERE / "fixtures"
ALTERNATIVES = ["alt_a", "alt_b", "alt_c"]


def grade(impl, tmp_path, *args, env=None):
    """The grader as a learner runs it: pytest tests/grading --impl ... --results-json ..."""
    report = tmp_path / "results.json"
    cmd = [sys.executable, "-m", "pytest", str(HERE), "-q", "-p", "no:cacheprovider", "-o", "addopts=",
           "--results-json", str(report), *args] + (["--impl", str(impl)] if impl else [])
    run = subprocess.run(cmd, cwd=gradelib.ROOT, capture_output=True, text=True, timeout=3000,
                         env={**os.environ, **(env or {})})
    return run, json.loads(report.read_text()) if report.exists() else None


@pytest.mark.timeout(3600)    # the grader's own watchdog limits every test it runs
def test_shipped_exercises_are_unsolved(tmp_path):
    run, report = grade("exercises", tmp_path)
    assert report is not None, f"no JSON report was written:\n{run.stdout[-3000:]}"
    assert report["score"] == 0 and sum(t["max_score"] for t in report["tests"]) > 0, f"the stubs score {report['score']}"
    assert len(report["tests"]) >= 30
    for test in report["tests"]:
        assert test["score"] == 0, f"{test['name']} passes on the stubs"
        assert "NotImplementedError" in test["output"], f"{test['name']}: {test['output'][:300]}"
    for exercise in gradelib.EXERCISES:
        assert f"{exercise}: 0/" in run.stdout, run.stdout[-2000:]


@pytest.mark.timeout(3600)
@pytest.mark.parametrize("exercise", list(gradelib.EXERCISES))
def test_alternatives_score_full_marks_and_mutants_are_caught(exercise, tmp_path):
    mutants = [m for m in MUTANTS if m.exercise == exercise]
    impls = [{"name": a, "dir": str(FIXTURES / a), "functions": None} for a in ALTERNATIVES]
    for i, m in enumerate(mutants):
        impls.append({"name": f"mutant{i}", "dir": str(write_mutant(m, tmp_path / f"mutant{i}")),
                      "functions": [m.function]})
    cheat = FIXTURES / "cheat" / f"{exercise}.py"
    if cheat.exists():      # re-exports or calls the oracle
        impls.append({"name": "cheat", "dir": str(cheat.parent), "functions": None})
    results = gradelib.run_exercise(HERE / f"test_{exercise}.py", impls, skip_learning=True)
    by_impl = {}
    for r in results.values():
        by_impl.setdefault(r.get("impl"), []).append(r)
    for alt in ALTERNATIVES:
        failed = [f"{r['key']}: {r['message'][:300]}" for r in by_impl.get(alt, []) if not r["passed"]]
        assert by_impl.get(alt) and not failed, f"the correct answer {alt} fails:\n" + "\n".join(failed)
    for r in by_impl.get("cheat", []):
        assert not r["passed"] and "scores 0" in r["message"], f"the oracle's own function passes: {r}"
    lines = []
    for i, m in enumerate(mutants):
        mine = by_impl.get(f"mutant{i}", [])
        crashed = [r for r in mine if r["kind"] == "error"]
        shapes = [r for r in mine if "shape" in r["key"] or "two_scalars" in r["key"]]
        caught = sorted({r["key"].split("::")[-1].split("[")[0] for r in mine if r["kind"] == "assert"})
        assert not crashed, f"mutant {m.name!r} crashed instead of being caught: {crashed[0]['message'][:300]}"
        assert shapes and all(r["passed"] for r in shapes), f"mutant {m.name!r} fails the shape checks"
        assert caught, f"mutant {m.name!r} is not caught by any test"
        lines.append(f"| {m.name}{' (subtle)' if m.subtle else ''} | {', '.join(caught)} |")
    print("\n" + "\n".join(lines))


@pytest.mark.timeout(3600)
def test_broken_submissions_cost_only_their_own_points(tmp_path):
    run, report = grade(None, tmp_path, "-k", "shape", "--grading-timeout", "15",
                        env={"MINICRL_IMPL": str(FIXTURES / "broken")})
    assert report is not None, f"no report after a hang and a crash:\n{run.stdout[-3000:]}"
    outputs = {t["name"]: t["output"] for t in report["tests"]}
    text = "\n".join(outputs.values())
    for exercise in gradelib.EXERCISES:
        assert f"{exercise}: 0/" in run.stdout, run.stdout[-2000:]
    assert "importing" in text and "timed out" in text, "the hanging import is not named"
    assert "SyntaxError" in text, "the syntax error is not named"
    assert any("make_switch_goal" in k and "timed out" in v for k, v in outputs.items()), outputs
    assert any("gumbel_softmax" in k and "died with exit code 3" in v for k, v in outputs.items()), outputs
    assert any("discrete_head" in k and "NotImplementedError" in v for k, v in outputs.items()), \
        "the tests after the crash were not run"
