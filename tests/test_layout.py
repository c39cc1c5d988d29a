"""The house's structure: the env contract lives with the envs, and the exercises' README
lists exactly the functions the grader grades."""
import ast
import pathlib
import re
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
LEARNERS = {"minicrl.icrl", "minicrl.ppo", "minicrl.igcbc"}
sys.path.insert(0, str(ROOT / "tests" / "grading"))
import gradelib  # noqa: E402


def imported_modules(path):
    """Every module a file imports, at its top or inside a function: 'from minicrl import icrl'
    counts as minicrl.icrl."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


def test_no_env_module_imports_a_learner():
    modules = sorted((ROOT / "minicrl" / "envs").glob("*.py"))
    assert len(modules) >= 5
    offenders = {m.name: sorted(imported_modules(m) & LEARNERS) for m in modules}
    assert not {k: v for k, v in offenders.items() if v}, \
        f"env modules must not import a learner (the contract lives in minicrl/envs): {offenders}"


def test_the_checker_sees_imports_inside_functions(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("def f():\n    from minicrl import icrl\n    import minicrl.ppo\n")
    assert imported_modules(probe) & LEARNERS == {"minicrl.icrl", "minicrl.ppo"}


def test_exercises_readme_lists_the_graded_functions():
    table = {}
    for line in (ROOT / "exercises" / "README.md").read_text().splitlines():
        row = re.match(r"\| `(ex\d\d_\w+)\.py` \| (.*?) \|", line)
        if row:
            table[row.group(1)] = tuple(re.findall(r"`(\w+)[(`]", row.group(2)))
    assert table == {ex: tuple(fns) for ex, fns in gradelib.EXERCISES.items()}
