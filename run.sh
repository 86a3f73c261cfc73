#!/usr/bin/env bash
# Install (first run only) and start the browser app on its embedded default:
# TALOS standing, `paper` F/T layout, K_O = 500. Extra arguments go to `python -m app`.
set -euo pipefail
cd "$(dirname "$0")"
bash scripts/bootstrap.sh
exec .venv/bin/python -m app "$@"
