"""Every notebook runs top to bottom in fast mode (MINICRL_FAST=1), headless, on the CPU,
and is committed without outputs."""
import json
import os
import pathlib
import sys

import pytest

ROOT = pathlib.Path(__file__).parents[1]
sys.path.insert(0, str(ROOT / "tests" / "grading"))
from gradelib import CHILD_ENV, EXERCISES  # noqa: E402  the grader's compile settings
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


sys.path.insert(0, str(ROOT / "docs"))
import build as site  # noqa: E402  docs/build.py, the course website's builder
# The lessons' executed copies are kept for tests/test_site.py, which builds the site from them
# instead of executing the lessons again: so the lessons and the site test share one worker.
SITE_CACHE = ROOT / ".pytest_cache" / "site"
LESSON = pytest.mark.xdist_group("lessons")


@pytest.mark.parametrize("path", [pytest.param(p, marks=LESSON if p in site.LESSONS else ()) for p in NOTEBOOKS],
                         ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, request):
    if path in site.LESSONS:
        site.executed(path, fast=True, cache=SITE_CACHE, fresh=True, env=fast_env())
        executed_here(request.config).add(path.stem)
    else:
        run_notebook(path, path.parent)


def executed_here(config):
    """The lessons this test session executed (tests/test_site.py reads it)."""
    if not hasattr(config, "minicrl_lessons_executed"):
        config.minicrl_lessons_executed = set()
    return config.minicrl_lessons_executed


def fast_env(extra=None):
    """Fast mode's tiny runs are mostly XLA compiling: the grader's settings make that cheaper
    (make test sets the same for the whole suite). Settings already in the environment win."""
    return {**{name: os.environ.get(name, value) for name, value in CHILD_ENV.items()}, **(extra or {})}


def run_notebook(path, folder, env=None):
    """Execute a notebook in fast mode with `folder` as its working folder, its figures not
    drawn (Agg); the executed notebook."""
    return site.execute(path, fast=True, folder=folder, env=fast_env({"MPLBACKEND": "Agg", **(env or {})}),
                        timeout=300)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_is_committed_without_outputs(path):
    cells = json.loads(path.read_text())["cells"]
    dirty = [i for i, c in enumerate(cells) if c["cell_type"] == "code" and (c.get("outputs") or c.get("execution_count"))]
    assert not dirty, f"{path.name}: code cells {dirty} carry outputs; strip them (jupyter nbconvert --clear-output --inplace)"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_code_fits_a_laptop_window(path):
    """JupyterLab shows about 100 columns of a code cell beside its file browser."""
    limit = 99
    cells = json.loads(path.read_text())["cells"]
    long = [(i, len(line)) for i, c in enumerate(cells) if c["cell_type"] == "code"
            for line in "".join(c["source"]).splitlines() if len(line) > limit]
    assert not long, (f"{path.name}: code lines longer than {limit} characters, as (cell, length): {long}; "
                      "reflow them to fit a laptop-width JupyterLab cell")


def test_a_results_reading_notebook_runs_from_the_repository_root():
    """Lessons find benchmarks/results/ through minicrl.results_file, never '../': notebook 06
    reads smax.json and the cause study's files, here with the repository root as its folder."""
    run_notebook(ROOT / "notebooks" / "06_smax_lite.ipynb", ROOT)


COMPANIONS = [p for p in NOTEBOOKS if p.stem in EXERCISES]   # exNN_*.ipynb, one per exercise


@pytest.mark.parametrize("path", COMPANIONS, ids=[p.stem for p in COMPANIONS])
def test_exercise_try_it_cells_accept_the_solutions(path):
    """A companion notebook's try-it checks run on solutions/ and print ok for every graded
    function: no check fails correct code (on the shipped stubs they print "not written yet")."""
    notebook = run_notebook(path, ROOT / "notebooks", env={"MINICRL_EXERCISES": str(ROOT / "solutions")})
    printed = "".join(o.get("text", "") for c in notebook.cells if c.cell_type == "code" for o in c.get("outputs", []))
    for function in EXERCISES[path.stem]:
        assert f"{function}: ok" in printed, f"the try-it cell of {function} did not accept the solution:\n{printed}"
