#!/usr/bin/env bash
# Set up .venv with the training and test extras, then run the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
SAFIN_EXTRAS=${SAFIN_EXTRAS:-train,test} bash scripts/setup.sh
exec .venv/bin/python -m pytest -q "$@"
