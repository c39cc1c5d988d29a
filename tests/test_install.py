"""A lesson runs from an installed wheel, in a folder outside the repository: what a hosted
notebook service does (install the repository, open a lesson). The wheel carries the results
files the lessons read, and minicrl.results_file finds them there."""
import json
import os
import pathlib
import shutil
import site
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).parents[1]
LESSON = "07_ablations.ipynb"      # reads benchmarks/results/ablations.json through results_file


def build_wheel(tmp):
    """The wheel, built from a copy of what pyproject.toml packages (no build/ in the checkout)."""
    source = tmp / "source"
    for part in ["pyproject.toml", "README.md", "minicrl", "benchmarks/results"]:
        src, dst = ROOT / part, source / part
        if src.is_dir():
            shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp / "wheel"), str(source)],
                   check=True, capture_output=True, text=True, timeout=600)
    return next((tmp / "wheel").glob("minicrl-*.whl"))


def test_a_lesson_runs_from_the_wheel_in_an_empty_folder(tmp_path):
    wheel = build_wheel(tmp_path)
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True, timeout=300)
    python = venv / "bin" / "python"
    # the dependencies (jax, jupyter, ...) come from this test's environment, as --system-site-packages
    # would give them from a system Python: its site-packages on the path, its .pth files not run
    # (one of them is the editable install of this checkout)
    own = subprocess.run([python, "-c", "import site; print(site.getsitepackages()[0])"], capture_output=True,
                         text=True, check=True).stdout.strip()
    pathlib.Path(own, "dependencies.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    subprocess.run([python, "-m", "pip", "install", "--no-deps", "-q", str(wheel)], check=True, timeout=300)

    folder = tmp_path / "anywhere"
    folder.mkdir()
    notebook = json.loads((ROOT / "notebooks" / LESSON).read_text())
    notebook["cells"].append({"cell_type": "code", "metadata": {}, "execution_count": None, "outputs": [],
                              "source": "import minicrl\nprint('minicrl from', minicrl.__file__)"})
    (folder / LESSON).write_text(json.dumps(notebook))
    script = ("import nbclient, nbformat, sys\n"
              f"nb = nbformat.read({LESSON!r}, as_version=4)\n"
              "nbclient.NotebookClient(nb, timeout=600, kernel_name='python3').execute()\n"
              "print(nb.cells[-1].outputs[0]['text'])\n")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    # the kernel is this venv's interpreter: nbclient's python3 kernel is the one running it
    run = subprocess.run([python, "-c", script], cwd=folder, capture_output=True, text=True, timeout=900,
                         env={**env, "MINICRL_FAST": "1", "MPLBACKEND": "Agg", "JAX_PLATFORMS": "cpu"})
    assert run.returncode == 0, f"{LESSON} failed outside the repository:\n{run.stderr[-3000:]}"
    where = run.stdout.split("minicrl from", 1)[1].strip()
    assert pathlib.Path(where).resolve().is_relative_to(venv.resolve()), f"minicrl came from {where}, not the wheel"
