"""Build dist/autograder.zip for Gradescope (make autograder).

The zip holds, at its root, setup.sh and run_autograder (Gradescope's autograder
specification), constraints.txt (the exact versions installed here, which the grader's
thresholds were measured with), and the grading tree: minicrl/, tests/grading's grader and
its five test files and similarity report, the lessons' notebooks (whose functions the
report compares with), and pyproject.toml. It holds no solutions/ and none of the grader's
fixtures of correct or mutated answers: the oracle is minicrl itself.
"""
import importlib.metadata as metadata
import os
import pathlib
import re
import sys
import zipfile

ROOT = pathlib.Path(__file__).resolve().parents[3]
HERE = pathlib.Path(__file__).parent
# what the grader imports; their dependencies are pinned too
NEEDED = ["jax", "jaxlib", "optax", "numpy", "pymunk", "matplotlib", "pytest", "pytest-timeout"]
GRADER = ["tests/grading/conftest.py", "tests/grading/gradelib.py", "tests/grading/similarity.py",
          *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "tests/grading").glob("test_ex*.py"))]


def pinned(names):
    """name==version for names and everything they require (extras left out), from this venv."""
    seen, todo = {}, list(names)
    while todo:
        name = re.split(r"[ ;<>=!~\[(]", todo.pop())[0].lower().replace("_", "-")
        if name in seen:
            continue
        try:
            dist = metadata.distribution(name)
        except metadata.PackageNotFoundError:
            continue               # a requirement of another platform or Python
        seen[name] = dist.version
        todo += [r for r in dist.requires or [] if "extra ==" not in r]
    return [f"{n}=={v}" for n, v in sorted(seen.items())]


def files():
    yield from sorted(p for p in (ROOT / "minicrl").rglob("*.py"))
    yield from (ROOT / f for f in GRADER)
    yield from sorted((ROOT / "notebooks").glob("[0-9]*.ipynb"))      # the lessons, for similarity.py
    yield ROOT / "pyproject.toml"


def main(out=ROOT / "dist" / "autograder.zip", timeout_s=600):
    """timeout_s: the assignment's timeout set on Gradescope; the grader stops 90 s before it."""
    out.parent.mkdir(exist_ok=True)
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
        for name in ("setup.sh", "run_autograder"):
            info = zipfile.ZipInfo(name)
            info.external_attr = 0o755 << 16           # executable once unpacked
            text = (HERE / name).read_text().replace("AUTOGRADER_LIMIT_S:-600}", f"AUTOGRADER_LIMIT_S:-{timeout_s}}}")
            z.writestr(info, text)
        z.writestr("constraints.txt", "\n".join(pinned(NEEDED)) + "\n")
        for path in files():
            z.write(path, path.relative_to(ROOT))
    print(f"wrote {out} ({out.stat().st_size // 1024} KB): setup.sh, run_autograder, constraints.txt, "
          f"minicrl/, {len(GRADER)} grader files, the lessons; no solutions/, no fixtures. Set the assignment's "
          f"timeout on Gradescope to {timeout_s} s (make autograder TIMEOUT=...)")


if __name__ == "__main__":
    main(pathlib.Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "dist" / "autograder.zip",
         int(os.environ.get("TIMEOUT", 600)))
