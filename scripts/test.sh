#!/usr/bin/env bash
# Set up, lint, and run the test suite: the README's test command.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export HF_HUB_OFFLINE=1 DVC_NO_ANALYTICS=1
.venv/bin/ruff check .
.venv/bin/ruff format --check .
# The slowest tests are listed at the end, to keep the suite well under 10 minutes on 2 cores.
.venv/bin/python -m pytest --durations=15 "$@"
