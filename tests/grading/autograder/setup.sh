#!/usr/bin/env bash
# Gradescope runs this once, as root, when it builds the assignment's image (Ubuntu 22.04,
# whose Python 3.10 is too old for jax 0.10): Python 3.11 through uv, exactly the package
# versions that the grader's thresholds were measured with (constraints.txt, CPU only), and
# the unprivileged user that runs the students' code.
set -euo pipefail
ROOT="${AUTOGRADER_ROOT:-/autograder}"
export UV_INSTALL_DIR=/usr/local/bin UV_PYTHON_INSTALL_DIR=/opt/uv-python   # readable by every user
apt-get update -qq && apt-get install -y -qq curl ca-certificates procps > /dev/null
curl -LsSf https://astral.sh/uv/install.sh | sh
uv python install 3.11
uv venv --python 3.11 "$ROOT/venv"
uv pip install --python "$ROOT/venv/bin/python" --no-deps -r "$ROOT/source/constraints.txt"
id student > /dev/null 2>&1 || useradd --system --no-create-home --shell /usr/sbin/nologin student
chmod -R a+rX "$ROOT/source" "$ROOT/venv" /opt/uv-python
