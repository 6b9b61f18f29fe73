#!/usr/bin/env bash
# Set up (idempotently) and run: `bash scripts/dev.sh run [hydra overrides]` or `bash scripts/dev.sh test [pytest args]`.
# Setup: a venv in .venv, torch==2.13.0 first (the CPU wheel; an open torch requirement would pull a
# multi-GB CUDA build), then this project with its dev extras. Re-run whenever pyproject.toml changes.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
VENV=.venv
STAMP=$VENV/.installed-$(sha1sum pyproject.toml | cut -c1-12)

setup() {
    if [ ! -x "$VENV/bin/python" ]; then
        "$PYTHON" -m venv "$VENV"
    fi
    if [ ! -f "$STAMP" ]; then
        "$VENV/bin/python" -m pip install --quiet --upgrade pip
        "$VENV/bin/python" -m pip install --quiet "torch==2.13.0"
        "$VENV/bin/python" -m pip install --quiet -e ".[dev]"
        rm -f "$VENV"/.installed-*
        touch "$STAMP"
    fi
}

command=${1:-}
shift || true
case "$command" in
    setup) setup ;;
    run) setup; exec "$VENV/bin/baornn" "$@" ;;
    test) setup; exec "$VENV/bin/python" -m pytest "$@" ;;
    *) echo "usage: bash scripts/dev.sh {setup|run|test} [args]" >&2; exit 2 ;;
esac
