"""Tests of the grader in tests/grading (make test runs them; a learner's `make grade` does not).

- the shipped stubs fail every grading test, naming NotImplementedError (graded in the same
  child as the other answers, since the grader runs many impls at once);
- three other correct answers per function (fixtures/alt_*) score full marks;
- every plausible wrong answer in mutants.py is caught by a failed check, not by a crash;
- every alias of the oracle in mutants.py scores 0 for its own function and costs nothing to
  the functions its code also touches;
- a hanging import, a syntax error, a missing file, a crash and an endless loop cost only
  their own tests;
- the similarity report (similarity.py) names the oracle's and the lessons' code pasted into a
  submission, and none of the other correct answers.
The learning checks are left out here (they are run on solutions/ by the grader itself, and
over 5 seeds by false_fail_rate.py --learning).
"""
import ast
import json
import os
import pathlib
import re
import subprocess
import sys

import pytest

HERE = pathlib.Path(__file__).parent / "grading"     # the grader: its conftest, tests and fixtures
sys.path.insert(0, str(HERE))
import gradelib  # noqa: E402
import similarity  # noqa: E402
from mutants import ALIASES, MUTANTS, write_alias, write_mutant  # noqa: E402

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


@pytest.fixture(scope="module", params=[pytest.param(e, marks=pytest.mark.xdist_group(f"grader {e}"))
                                        for e in gradelib.EXERCISES])
def graded(request, tmp_path_factory):
    """One exercise graded once, in one recording child, for every impl at once: the shipped
    stubs, the other correct answers, each mutant (its own function only) and the cheat.
    Returns (exercise, mutants, {impl name: [result, ...]})."""
    exercise, tmp_path = request.param, tmp_path_factory.mktemp(request.param)
    mutants = [m for m in MUTANTS if m.exercise == exercise]
    impls = [{"name": "exercises", "dir": str(gradelib.ROOT / "exercises"), "functions": None}]
    impls += [{"name": a, "dir": str(FIXTURES / a), "functions": None} for a in ALTERNATIVES]
    for i, m in enumerate(mutants):
        impls.append({"name": f"mutant{i}", "dir": str(write_mutant(m, tmp_path / f"mutant{i}")),
                      "functions": [m.function]})
    for i, a in enumerate(x for x in ALIASES if x.exercise == exercise):
        impls.append({"name": f"alias{i}", "dir": str(write_alias(a, tmp_path / f"alias{i}")),
                      "functions": [f for f in (a.function, *a.also) if f]})
    cheat = FIXTURES / "cheat" / f"{exercise}.py"
    if cheat.exists():      # re-exports or calls the oracle
        impls.append({"name": "cheat", "dir": str(cheat.parent), "functions": None})
    results = gradelib.run_exercise(HERE / f"test_{exercise}.py", impls, skip_learning=True)
    by_impl = {}
    for r in results.values():
        by_impl.setdefault(r.get("impl"), []).append(r)
    return exercise, mutants, by_impl


@pytest.mark.timeout(3600)    # the grader's own watchdog limits every test it runs
def test_shipped_exercises_are_unsolved(graded):
    exercise, _, by_impl = graded
    stubs = by_impl.get("exercises", [])
    assert stubs and len(stubs) == len(by_impl["alt_a"]), f"{exercise}: {len(stubs)} tests graded the stubs"
    for r in stubs:
        assert not r["passed"], f"{r['key']} passes on the stubs"
        assert "NotImplementedError" in r["message"], f"{r['key']}: {r['message'][:300]}"


@pytest.mark.timeout(3600)
def test_alternatives_score_full_marks_and_mutants_are_caught(graded):
    exercise, mutants, by_impl = graded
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
def test_aliases_of_the_oracle_score_zero_for_their_function_only(graded):
    exercise, _, by_impl = graded
    for i, alias in enumerate(a for a in ALIASES if a.exercise == exercise):
        mine = by_impl.get(f"alias{i}", [])
        assert mine, f"alias {alias.name!r} was not graded"
        for r in mine:
            if r["function"] == alias.function:
                assert not r["passed"] and "scores 0" in r["message"], \
                    f"alias {alias.name!r} passes or fails for another reason: {r['key']}: {r['message'][:300]}"
            else:
                assert r["passed"], f"alias {alias.name!r} costs {r['key']}: {r['message'][:300]}"
        assert {r["function"] for r in mine} == {f for f in (alias.function, *alias.also) if f}


@pytest.mark.timeout(3600)
def test_broken_submissions_cost_only_their_own_points(tmp_path):
    """fixtures/broken, named by MINICRL_IMPL: an import that never ends (ex01), a syntax error
    (ex02), a missing file (ex03), and in ex04 a crash, then a stub, then an endless loop in jit."""
    run, report = grade(None, tmp_path, "-k", "shape or two_scalars", "--grading-timeout", "6",
                        env={"MINICRL_IMPL": str(FIXTURES / "broken")})
    assert report is not None, f"no report after a hang and a crash:\n{run.stdout[-3000:]}"
    outputs = {t["name"]: t["output"] for t in report["tests"]}
    for exercise in gradelib.EXERCISES:
        assert f"{exercise}: 0/" in run.stdout, run.stdout[-2000:]
    expected = {"ex01": ["importing", "timed out"], "ex02": ["SyntaxError"], "ex03": ["not in the graded folder"],
                "gumbel_softmax": ["died with exit code 3"], "discrete_head": ["NotImplementedError"],
                "actor_loss": ["timed out"]}
    for part, words in expected.items():
        mine = {k: v for k, v in outputs.items() if part in k}
        assert mine, f"no test of {part} was graded: {sorted(outputs)}"
        for name, output in mine.items():
            assert all(w in output for w in words), f"{name}: expected {words}, got {output[:300]}"


def pasted(source, name, new_name, renames):
    """The text of function `name` of a source, renamed and with some identifiers renamed."""
    node = dict(similarity.functions(source))[name]
    text = ast.get_source_segment(source, node).replace(f"def {name}(", f"def {new_name}(", 1)
    for old, new in renames.items():
        text = re.sub(rf"\b{old}\b", new, text)
    return text


def test_similarity_reports_pasted_code_and_no_other_correct_answer(tmp_path):
    icrl_source = (gradelib.ROOT / "minicrl" / "icrl.py").read_text()
    lesson = gradelib.ROOT / "notebooks" / "01_infonce_on_grids.ipynb"
    cell, lesson_fn = next((i, n) for i, src in similarity.cell_sources(lesson) for _, n in similarity.functions(src)
                           if similarity.statements(n) >= similarity.MIN_STATEMENTS)
    lesson_source = dict(similarity.cell_sources(lesson))[cell]
    folder = tmp_path / "pasted"
    folder.mkdir()
    (folder / "ex02_relabeling.py").write_text(
        "import jax\nimport jax.numpy as jnp\n\n\n"
        + pasted(icrl_source, "episode_ends", "episode_ends", {"episode_id": "ids", "same_as_next": "same"}))
    (folder / "ex01_infonce.py").write_text(
        "import numpy as np\n\n\n" + pasted(lesson_source, lesson_fn.name, "infonce_loss", {}))
    found = {r["function"]: r["same_as"] for r in similarity.report(folder, gradelib.EXERCISES)}
    assert "minicrl/icrl.py: episode_ends" in found.get("episode_ends", []), found
    assert any(f"cell {cell}: {lesson_fn.name}" in w for w in found.get("infonce_loss", [])), found
    checked = 0
    for alt in ["solutions", *(f"tests/grading/fixtures/{a}" for a in ALTERNATIVES)]:
        assert similarity.report(gradelib.ROOT / alt, gradelib.EXERCISES) == [], f"a false alarm on {alt}"
        checked += sum(len(fs) for fs in gradelib.EXERCISES.values())
    print(f"similarity: 0 false alarms on {checked} correct functions")
    # and through the grader: reported in results.json's extra_data, never scored
    run, report = grade(folder, tmp_path, "-k", "episode_ends and not learns")
    assert report is not None, run.stdout[-3000:]
    assert report["score"] == sum(t["max_score"] for t in report["tests"]) > 0, run.stdout[-3000:]
    assert [r["function"] for r in report["extra_data"]["same_code_as"]] == ["infonce_loss", "episode_ends"], \
        report["extra_data"]
    assert all(t["visibility"] == "visible" and "same_code" not in t["output"] for t in report["tests"])
