"""The command line writes what it promises and fails with a sentence."""
import json
import subprocess
import sys

import pytest


def minicrl(*args):
    return subprocess.run([sys.executable, "-m", "minicrl", *args], capture_output=True, text=True, timeout=300)


def test_train_writes_metrics_params_and_curve(tmp_path):
    out = tmp_path / "run"
    result = minicrl("train", "--env", "grid:maze", "--seed", "0", "--epochs", "3", "--out", str(out))
    assert result.returncode == 0, result.stderr
    for name in ("metrics.json", "params.npz", "curve.png"):
        assert (out / name).stat().st_size > 0, f"{name} missing"
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["config"]["env"] == "grid:maze" and saved["metrics"]["epoch"] == [1, 2, 3]
    evaluated = minicrl("eval", "--env", "grid:maze", "--params", str(out / "params.npz"))
    assert evaluated.returncode == 0, evaluated.stderr
    rate = float(evaluated.stdout.split("evaluation success:")[1])
    assert 0.0 <= rate <= 1.0
    mismatched = minicrl("eval", "--env", "grid:switches", "--params", str(out / "params.npz"))
    assert mismatched.returncode == 2 and "Traceback" not in mismatched.stderr
    assert "features" in mismatched.stderr, mismatched.stderr


@pytest.mark.parametrize("args, words", [
    (("train", "--env", "grid:nope"), ["unknown environment", "grid:maze"]),
    (("train", "--env", "grid:maze", "--epochs", "-1"), ["num_epochs"]),
    (("eval", "--env", "grid:maze", "--params", "missing.npz"), ["missing.npz"]),
])
def test_bad_arguments_fail_with_a_sentence(args, words):
    result = minicrl(*args)
    assert result.returncode == 2
    assert "Traceback" not in result.stderr, result.stderr
    for word in words:
        assert word in result.stderr, result.stderr
