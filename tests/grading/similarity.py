"""Which graded functions are the oracle's or a lesson's code, retyped: a signal for instructors.

The grader refuses the oracle's function objects (gradelib.refusing), but students hold
minicrl/icrl.py, which contains every answer's text, and the lessons. A submitted function whose
syntax tree equals one of theirs once names are normalised (every variable, argument and
function name replaced by its order of first appearance; docstrings and annotations dropped;
attributes such as `jnp.where`, keywords and constants kept) is reported in the instructor-only
part of results.json (`extra_data`), never scored. Functions of fewer than MIN_STATEMENTS
statements are left out: short answers are written alike by everyone.

The submission is parsed, never imported: this runs in the grader's parent process.
"""
import ast
import functools
import json
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[2]
MIN_STATEMENTS = 4     # shorter answers are written alike by everyone (false alarms: tests/grading/README.md)


class Normalise(ast.NodeTransformer):
    """Rename every identifier by its order of first appearance; drop docstrings and annotations."""

    def __init__(self):
        self.names = {}

    def rename(self, name):
        return self.names.setdefault(name, f"_{len(self.names)}")

    def visit_FunctionDef(self, node):
        node.name, node.returns = self.rename(node.name), None
        if ast.get_docstring(node, clean=False) is not None:
            node.body = node.body[1:] or [ast.Pass()]
        return self.generic_visit(node)

    def visit_Name(self, node):
        node.id = self.rename(node.id)
        return node

    def visit_arg(self, node):
        node.arg, node.annotation = self.rename(node.arg), None
        return node


def statements(node):
    """Statements inside a function, its docstring left out."""
    body = [n for n in ast.walk(node) if isinstance(n, ast.stmt) and n is not node]
    return len(body) - (ast.get_docstring(node, clean=False) is not None)


def fingerprint(node):
    """The normalised syntax tree of one function, as text (two functions match if equal)."""
    copy = ast.parse(ast.unparse(node)).body[0]
    return ast.dump(Normalise().visit(copy), annotate_fields=False)


def functions(source):
    """Every function defined in a source text, at any depth: [(name, node)]."""
    try:
        tree = ast.parse(source)
    except SyntaxError:
        return []
    return [(n.name, n) for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)]


def cell_sources(notebook):
    """The code cells of a notebook, with IPython's magics and shell lines left out."""
    cells = json.loads(notebook.read_text())["cells"]
    for i, cell in enumerate(cells):
        if cell["cell_type"] == "code":
            text = "".join(cell["source"])
            yield i, "\n".join(l for l in text.splitlines() if not l.lstrip().startswith(("%", "!")))


@functools.lru_cache(maxsize=None)
def known(root=ROOT):
    """{fingerprint: [where]} of every function of minicrl/ and of the lessons' cells."""
    table = {}
    for path in sorted((root / "minicrl").rglob("*.py")):
        for name, node in functions(path.read_text()):
            table.setdefault(fingerprint(node), []).append(f"{path.relative_to(root)}: {name}")
    for notebook in sorted((root / "notebooks").glob("[0-9]*.ipynb")):
        for i, source in cell_sources(notebook):
            for name, node in functions(source):
                table.setdefault(fingerprint(node), []).append(f"{notebook.relative_to(root)}, cell {i}: {name}")
    return table


def report(folder, exercises, root=ROOT):
    """[{exercise, function, statements, same_as: [where]}] for the graded functions of the
    files in folder whose normalised syntax tree equals a known one."""
    found = []
    for exercise, names in exercises.items():
        path = pathlib.Path(folder) / f"{exercise}.py"
        if not path.exists():
            continue
        mine = {name: node for name, node in functions(path.read_text(errors="replace"))}
        for name in names:
            node = mine.get(name)
            if node is None or statements(node) < MIN_STATEMENTS:
                continue
            same = known(root).get(fingerprint(node))
            if same:
                found.append({"exercise": exercise, "function": name, "statements": statements(node),
                              "same_as": same})
    return found
