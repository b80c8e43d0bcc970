#!/usr/bin/env bash
# The README's test command (and what .ci/run runs): install (if needed) with the dev extras, lint with
# ruff, type-check with pyright, then run the whole test suite, slow physics and browser tests included.
# Extra arguments go to pytest, e.g. `bash scripts/test.sh -m "not slow"` for the quick loop.
# A lint or type error fails the run before any test runs. So does a pytest run that collected no
# tests (exit 5): a green run must have run tests. Set ALLOW_NO_TESTS=1 to accept an empty selection
# that you narrowed on purpose (-k / -m / a path).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh --dev
export HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1

failed=()
echo "==> ruff check ."
.venv/bin/ruff check . || failed+=(ruff)
echo "==> pyright"
.venv/bin/pyright || failed+=(pyright)
if (( ${#failed[@]} )); then
  echo "error: ${failed[*]} failed; fix the findings above (tests not run)" >&2
  exit 1
fi

echo "==> pytest $*"
status=0
.venv/bin/python -m pytest "$@" || status=$?
if [[ $status == 5 ]]; then
  if [[ "${ALLOW_NO_TESTS:-0}" == 1 ]]; then
    echo "note: pytest selected no tests (accepted: ALLOW_NO_TESTS=1)" >&2
    exit 0
  fi
  echo "error: pytest collected no tests (exit 5); a run that tests nothing is not a pass" >&2
fi
exit "$status"
