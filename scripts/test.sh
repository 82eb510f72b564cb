#!/usr/bin/env bash
# Set up .venv with the training, test and integration extras, then run the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
SAFIN_EXTRAS=${SAFIN_EXTRAS:-train,test,ray,commonroad} bash scripts/setup.sh
exec .venv/bin/python -m pytest -q "$@"
