#!/usr/bin/env bash
# Quick start 2: set up .venv and run the whole test suite (what CI runs).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup_env.sh
# the test files run on NAVSAFE_TEST_WORKERS processes (default 2, one per core of the development
# VM; 0 runs them in this process), a file's tests on one process so that its module fixtures are
# built once (pytest-xdist, --dist loadfile)
exec .venv/bin/python -m pytest tests -n "${NAVSAFE_TEST_WORKERS:-2}" --dist loadfile "$@"
