#!/usr/bin/env bash
# Install (first run only) and run the whole check: ruff format + lint, then pytest.
set -euo pipefail
cd "$(dirname "$0")"
bash scripts/bootstrap.sh
.venv/bin/ruff format --check .
.venv/bin/ruff check .
exec .venv/bin/python -m pytest "$@"
