#!/usr/bin/env bash
# Set up (idempotently) and run: `bash scripts/dev.sh run [hydra overrides]` or `bash scripts/dev.sh test [--fast] [pytest args]`.
# Setup: a venv in .venv, torch==2.13.0 first, then this project with its dev, docs and cluster extras. Re-run whenever
# pyproject.toml changes. On this project's machines pip finds a local CPU wheel of torch 2.13.0; an
# open torch requirement would pull a multi-GB CUDA build. Elsewhere `pip install torch==2.13.0` also
# resolves to a CUDA build (it works on the CPU too, only larger): for the CPU build alone, install it
# first from PyTorch's CPU wheel index (pip's --index-url, as PyTorch's install selector gives it),
# then run this script, which keeps the torch it finds.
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
        "$VENV/bin/python" -m pip install --quiet -e ".[dev,docs,cluster]"
        rm -f "$VENV"/.installed-*
        touch "$STAMP"
    fi
}

command=${1:-}
shift || true
case "$command" in
    setup) setup ;;
    run) setup; exec "$VENV/bin/baornn" "$@" ;;
    # two workers by default (pytest-xdist; PYTEST_WORKERS=0 runs in one process), then the tests marked
    # realtime alone: the node against its sim or an rclpy robot, whose loop must not share the cores with
    # other tests (beside two workers its deadlines slip and the tool rings off the port's line). --fast
    # leaves out the tests marked slow (the edit loop's tier). Their times on 2 cores: docs/contributing.md
    test)
        setup
        args=()
        fast=0
        for arg in "$@"; do
            if [ "$arg" = "--fast" ]; then fast=1; else args+=("$arg"); fi
        done
        pytest=("$VENV/bin/python" -m pytest)
        if [ "$fast" = 1 ]; then
            exec "${pytest[@]}" -n "${PYTEST_WORKERS:-auto}" --dist worksteal -m "not slow" ${args[@]+"${args[@]}"}
        fi
        status=0
        "${pytest[@]}" -n "${PYTEST_WORKERS:-auto}" --dist worksteal -m "not realtime" ${args[@]+"${args[@]}"} || status=$?
        alone=0
        "${pytest[@]}" -n 0 -m realtime ${args[@]+"${args[@]}"} || alone=$?
        # pytest's 5: no test collected, which one phase may well find among the tests asked for
        if [ "$status" = 5 ] && [ "$alone" != 5 ]; then status=0; fi
        if [ "$alone" = 5 ] && [ "$status" != 5 ]; then alone=0; fi
        if [ "$status" = 0 ]; then status=$alone; fi
        exit "$status" ;;
    *) echo "usage: bash scripts/dev.sh {setup|run|test} [args]" >&2; exit 2 ;;
esac
