"""docs/paper_to_code.md stays true: every function it names exists, every function of
icrl.py's module docstring has a row, and so does every line of Algorithm 1."""
import importlib
import pathlib
import re

import pytest

from minicrl import icrl

ROOT = pathlib.Path(__file__).parents[1]
MAP = (ROOT / "docs" / "paper_to_code.md").read_text()
NAMED = set(re.findall(r"`((?:icrl|ppo|plots|stats|runner|presets)\.\w+)`", MAP)) - {"icrl.py", "ppo.py"}

# Algorithm 1 of the paper, one key phrase per line (the LaTeX source is in shared/seed/).
ALGORITHM_1 = [
    "Initialize policy", "while not converged", "Sample goal", "Collect episode",
    "Store episode", "achieved future collective goals", "Update critic", "Update policy",
    "return policy",
]


def rows():
    return [line for line in MAP.splitlines() if line.startswith("|") and not line.startswith("|---")]


@pytest.mark.parametrize("name", sorted(NAMED))
def test_every_named_function_exists(name):
    module, attr = name.split(".")
    assert hasattr(importlib.import_module(f"minicrl.{module}"), attr), \
        f"docs/paper_to_code.md names `{name}`, which minicrl.{module} does not define"


def test_every_function_of_the_module_docstring_has_a_row():
    listed = set()
    for line in icrl.__doc__.splitlines():
        match = re.match(r"\s+\d\.\s+\w+\s{2,}(.+?)(\s{2,}|$)", line)
        if match:
            listed |= {n.strip().split(" ")[0] for n in match.group(1).split(",")}
    assert len(listed) > 15, f"could not read icrl's module map, found {listed}"
    missing = sorted(n for n in listed if f"`icrl.{n}`" not in MAP)
    assert not missing, f"icrl.py's docstring lists {missing}, which docs/paper_to_code.md has no row for"
    unknown = sorted(n for n in listed if not hasattr(icrl, n))
    assert not unknown, f"icrl.py's docstring lists {unknown}, which icrl.py does not define"


def test_every_line_of_algorithm_1_has_a_row():
    for phrase in ALGORITHM_1:
        matching = [r for r in rows() if phrase.lower() in r.lower()]
        assert matching, f"Algorithm 1's line '{phrase} ...' has no row in docs/paper_to_code.md"
        assert "`icrl." in matching[0], f"the row for '{phrase}' names no function of icrl.py"


def test_the_phrases_are_the_papers():
    seeds = sorted((ROOT.parent / "shared" / "seed").glob("*.txt"))
    if not seeds:
        pytest.skip("the paper's source (shared/seed) is not beside this checkout")
    text = " ".join(p.read_text() for p in seeds)
    start = text.index("label{alg:icrl}")
    box = re.sub(r"\\(While|State)\{?|[{}]", lambda m: m.group(1) + " " if m.group(1) else "",
                 text[start:text.index("end{algorithm}", start)])
    for phrase in ALGORITHM_1:
        assert phrase.lower() in box.lower(), f"'{phrase}' is not a phrase of the paper's Algorithm 1"


def test_reward_equations_say_there_is_no_code():
    for eq in ("Eq. 1 (", "Eq. 4 |", "Eq. 5 ("):
        row = next(r for r in rows() if r.startswith(f"| {eq}"))
        assert "no code" in row, f"the row of {eq} must say the course has no code for it, and why"


def test_notebooks_named_exist():
    for stem in set(re.findall(r"\| (0[1-7])\b", MAP)) | set(re.findall(r", (0[1-7])\b", MAP)):
        if stem in ("01", "02", "03", "04"):
            assert list((ROOT / "notebooks").glob(f"{stem}_*.ipynb")), f"notebook {stem} is named but missing"
