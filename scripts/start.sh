#!/usr/bin/env bash
# Install (if needed) and start the console on the embedded defaults; extra flags go to pick-console.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/pick-console "$@"
