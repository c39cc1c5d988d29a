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


# The README's hyperparameter table, row by row: what each cell says of a Config.
HYPERPARAMETER_CELLS = {
    "networks": lambda c: f"{len(c.hidden)} x {c.hidden[0]}, LayerNorm, swish",
    "representation d": lambda c: f"{c.repr_dim}",
    "learning rate (actor, critic, alpha)": lambda c: f"{c.lr:.0e}".replace("e-0", "e-"),
    "batch": lambda c: f"{c.batch_size}",
    "gamma": lambda c: f"{c.gamma:g}",
    "environments, unroll": lambda c: f"{c.num_envs}, {c.unroll_length}",
    "gradient steps per epoch": lambda c: f"{c.updates_per_epoch}",
    "replay max / min (rollout steps)": lambda c: f"{c.max_replay} / {c.min_replay}",
    "epochs (env steps)": lambda c: f"{c.num_epochs} ({steps_text(c.num_epochs * c.num_envs * c.unroll_length)})",
}


def steps_text(n):
    """307200 -> '307k', 50003712 -> '50M'."""
    return f"{round(n / 1e6)}M" if n >= 1e6 else f"{round(n / 1e3)}k"


def test_readme_hyperparameters_are_the_presets():
    from minicrl import icrl, presets
    cells = {}
    for line in (ROOT / "README.md").read_text().splitlines():
        parts = [p.strip() for p in line.strip().strip("|").split("|")]
        if parts[0] in HYPERPARAMETER_CELLS:
            cells[parts[0]] = parts[1:3]
    assert set(cells) == set(HYPERPARAMETER_CELLS), "the README's hyperparameter table lost a row"
    paper, default = icrl.Config(**presets.PAPER), icrl.Config()
    for row, cell in HYPERPARAMETER_CELLS.items():
        # a cell may go on after its value, as "300 (~100 x agents: 3m's 3)" does
        assert cells[row][0].startswith(cell(paper)), f"README {row!r}: paper column should say {cell(paper)!r}"
        assert cells[row][1].startswith(cell(default)), f"README {row!r}: default column should say {cell(default)!r}"
