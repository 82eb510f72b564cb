#!/usr/bin/env bash
# Set up .venv with the training, test and integration extras, then run the test suite.
# commonroad-io pins protobuf 3.20, which clashes with onnxruntime and Ray, so the
# cross-check of safin's CommonRoad reader against commonroad-io runs in its own
# small venv (.venv-commonroad) afterwards.
set -euo pipefail
cd "$(dirname "$0")/.."
SAFIN_EXTRAS=${SAFIN_EXTRAS:-train,test,ray,envs,sb3,highway,onnx,sumo} bash scripts/setup.sh
.venv/bin/python -m pytest -q "$@"
if [ "${SAFIN_SKIP_COMMONROAD:-0}" != 1 ]; then
  [ -x .venv-commonroad/bin/python ] || python3 -m venv .venv-commonroad
  .venv-commonroad/bin/python -m pip --disable-pip-version-check -q install -e ".[commonroad]" pytest hypothesis
  .venv-commonroad/bin/python -m pytest -q -p no:cacheprovider tests/integrations/test_commonroad.py
fi
