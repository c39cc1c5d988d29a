"""The seven lessons' prose keeps the course's rules (notebooks/README.md):

- the opening cell is a lesson's opening: what you will be able to do, the paper's sections,
  the full-mode time, and the one range the lesson ends on, in at most 250 words; a code cell
  asserts that range on the live run in full mode, so the opening cannot drift from the code;
- no run result is typed by hand: every decimal, percentage or exponent in a markdown cell
  (inside math and code spans too) is on the lesson's allowlist, tests/allowed_numbers/<lesson>.json,
  which gives each number its reason ("the paper's Table 1", "hyperparameter", "the opening's range");
- no provenance words: how many cores a run had, older runs, today.
"""
import json
import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).parents[1]
LESSONS = sorted((ROOT / "notebooks").glob("0[1-7]_*.ipynb"))
ALLOWED = ROOT / "tests" / "allowed_numbers"
OPENING_WORDS = 250
OPENING_PARTS = ("**You will be able to", "**The paper", "**Time", "**Where it ends")
# a decimal (0.77, .5), a number with an exponent (3e-4) or a percentage (72 %)
NUMBER = re.compile(r"(?<![\w.])(\d+(?:\.\d+)?[eE][-+]?\d+|\d*\.\d+|\d+(?:\.\d+)?\s?%)")
PROVENANCE = re.compile(r"\b(one|two|a single|single) cores?\b|\btoday\b|\byesterday\b|"
                        r"\b(earlier|older|previous) (small )?runs?\b", re.IGNORECASE)


def cells(path, kind):
    return [("".join(c["source"]), i) for i, c in enumerate(json.loads(path.read_text())["cells"])
            if c["cell_type"] == kind]


def opening(path):
    return cells(path, "markdown")[0][0]


def numbers(path):
    """{number as written: [(cell index, the words around it)]} over the lesson's markdown."""
    found = {}
    for text, i in cells(path, "markdown"):
        for m in NUMBER.finditer(text):
            number = re.sub(r"\s", "", m.group(1))
            found.setdefault(number, []).append((i, text[max(0, m.start() - 40):m.end() + 20].replace("\n", " ")))
    return found


@pytest.mark.parametrize("path", LESSONS, ids=[p.stem for p in LESSONS])
def test_opening_is_short_and_complete(path):
    text = opening(path)
    words = len(text.split())
    assert words <= OPENING_WORDS, f"{path.name}: the opening cell has {words} words, at most {OPENING_WORDS}"
    missing = [part for part in OPENING_PARTS if part not in text]
    assert not missing, f"{path.name}: the opening gives no {missing}"


def opening_range(path):
    """The two ends of the range the opening's "Where it ends" part states: "between A and B"."""
    part = opening(path).split("**Where it ends", 1)[1].split("\n\n", 1)[0]
    m = re.search(r"between \$?([-\d.]+)\$? and \$?([-\d.]+)\$?", part)
    assert m, f"{path.name}: the opening's 'Where it ends' part states no range 'between A and B'"
    return m.group(1), m.group(2).rstrip(".")


@pytest.mark.parametrize("path", LESSONS, ids=[p.stem for p in LESSONS])
def test_opening_range_is_asserted_in_full_mode(path):
    low, high = opening_range(path)
    checks = [src for src, _ in cells(path, "code")
              if "not FAST" in src and "assert" in src and re.search(rf"(?<![\d.]){re.escape(low)}(?![\d])", src)
              and re.search(rf"(?<![\d.]){re.escape(high)}(?![\d])", src)]
    assert checks, (f"{path.name}: no code cell asserts, in full mode (`if not FAST:`), that the live "
                    f"result lies between {low} and {high}, the range the opening states")


@pytest.mark.parametrize("path", LESSONS, ids=[p.stem for p in LESSONS])
def test_markdown_types_no_number_off_its_allowlist(path):
    allowed_file = ALLOWED / f"{path.stem}.json"
    allowed = json.loads(allowed_file.read_text()) if allowed_file.exists() else {}
    assert all(isinstance(why, str) and why.strip() for why in allowed.values()), \
        f"{allowed_file.name}: every allowed number needs its reason"
    found = numbers(path)
    typed = {n: where for n, where in found.items() if n not in allowed}
    assert not typed, f"{path.name}: numbers typed in markdown that {allowed_file.relative_to(ROOT)} does not allow:\n" + \
        "\n".join(f"  {n}: cell {i}: ...{context}..." for n, where in typed.items() for i, context in where)
    stale = sorted(set(allowed) - set(found))
    assert not stale, f"{allowed_file.name} allows numbers that {path.name} no longer types: {stale}"


@pytest.mark.parametrize("path", LESSONS, ids=[p.stem for p in LESSONS])
def test_markdown_has_no_provenance(path):
    said = [(i, m.group(0)) for text, i in cells(path, "markdown") for m in PROVENANCE.finditer(text)]
    assert not said, f"{path.name}: a lesson says nothing of how or when other runs were made: {said}"
