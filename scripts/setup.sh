#!/usr/bin/env bash
# Idempotent set-up of the development environment in .venv (called by `make setup`).
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-$(command -v python3.11 || command -v python3)}
if [ ! -x .venv/bin/python ]; then
    "$PYTHON" -m venv .venv
fi
PIP=(.venv/bin/python -m pip --disable-pip-version-check -q)
"${PIP[@]}" install --upgrade pip
# torch first and pinned: the CPU build lies on this disk; an open range would pull a CUDA build.
"${PIP[@]}" install torch==2.13.0
"${PIP[@]}" install -e '.[ros,dev]'
# The message package, then the ament layout for `ros2 run` and setup.bash.
bash scripts/build_msgs.sh
bash scripts/install_ament.sh
