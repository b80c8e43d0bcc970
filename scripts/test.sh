#!/usr/bin/env bash
# Install (if needed) with the dev extras and run the whole test suite, slow and browser tests included.
# Extra arguments go to pytest (e.g. -m "not slow" for the quick edit-test loop).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh --dev
export HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1
exec .venv/bin/python -m pytest "$@"
