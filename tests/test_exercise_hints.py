"""The exercises' hints teach without answering (exercises/README.md):

- a stub's NotImplementedError message says in words what to write and points to its companion
  notebook;
- the companion notebook holds folded hints, tier 1 (the idea) and tier 2 (the shapes and the
  steps), for every graded function;
- neither contains the answer's code: no library call or attribute (jnp.where(...), jax.random,
  icrl.episode_ends, ...) and no assignment of a computed value. Math in words or symbols
  ("P(Delta = k) ~ gamma^(k-1)") is fine, and so is the task's math in a stub's docstring.
"""
import ast
import json
import pathlib
import re
import sys

import pytest

ROOT = pathlib.Path(__file__).parents[1]
sys.path.insert(0, str(ROOT / "tests" / "grading"))
from gradelib import EXERCISES  # noqa: E402

CODE = re.compile(r"\b(?:jnp|jax|np|numpy|icrl|optax|lax|math)\.[A-Za-z_]\w*"   # a library call or attribute
                  r"|\b\w+\s*=\s*[\w.\[\]]+\s*\(")                              # name = call(...)
HINT = re.compile(r"<details><summary>Hint, tier (\d)[^<]*</summary>(.*?)</details>", re.S)


def stub_messages(exercise):
    """{function: its NotImplementedError message} of exercises/<exercise>.py."""
    tree = ast.parse((ROOT / "exercises" / f"{exercise}.py").read_text())
    messages = {}
    for fn in (n for n in tree.body if isinstance(n, ast.FunctionDef)):
        for node in ast.walk(fn):
            if isinstance(node, ast.Raise) and isinstance(node.exc, ast.Call) and node.exc.args:
                messages[fn.name] = ast.literal_eval(node.exc.args[0])
    return messages


def hints(exercise):
    """[(tier, text)] of the folded hints in notebooks/<exercise>.ipynb."""
    cells = json.loads((ROOT / "notebooks" / f"{exercise}.ipynb").read_text())["cells"]
    text = "\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "markdown")
    return [(int(tier), body) for tier, body in HINT.findall(text)]


@pytest.mark.parametrize("exercise", list(EXERCISES))
def test_stub_messages_are_words_that_point_to_the_notebook(exercise):
    messages = stub_messages(exercise)
    assert set(messages) == set(EXERCISES[exercise]), f"{exercise}: stubs without a message: " \
        f"{set(EXERCISES[exercise]) - set(messages)}"
    for function, message in messages.items():
        code = CODE.findall(message)
        assert not code, f"{exercise}.{function}: the stub's message holds the answer's code {code}: say it in words"
        assert f"{exercise}.ipynb" in message, f"{exercise}.{function}: the message should point to {exercise}.ipynb"


@pytest.mark.parametrize("exercise", list(EXERCISES))
def test_companion_notebook_has_two_tiers_of_hints_without_code(exercise):
    found = hints(exercise)
    tiers = sorted(tier for tier, _ in found)
    n = len(EXERCISES[exercise])
    assert tiers.count(1) >= n and tiers.count(2) >= n, \
        f"{exercise}.ipynb: expected a tier-1 and a tier-2 hint for each of its {n} functions, found tiers {tiers}"
    for tier, body in found:
        code = CODE.findall(body)
        assert not code, f"{exercise}.ipynb: a tier-{tier} hint holds the answer's code {code}"
