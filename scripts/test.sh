#!/usr/bin/env bash
# Set up .venv with the training, test, docs and integration extras, run the test suite,
# then build the documentation with warnings as errors (mkdocs build --strict).
# commonroad-io pins protobuf 3.20, which clashes with onnxruntime and Ray, so the
# cross-check of safin's CommonRoad reader against commonroad-io and the real-world
# collision check with the CommonRoad drivability checker run in their own venv
# (.venv-commonroad) afterwards.
set -euo pipefail
cd "$(dirname "$0")/.."
SAFIN_EXTRAS=${SAFIN_EXTRAS:-train,test,docs,ray,envs,sb3,highway,onnx,sumo,rss} bash scripts/setup.sh
.venv/bin/python -m pytest -q "$@"
if [ "${SAFIN_SKIP_DOCS:-0}" != 1 ]; then
  SITE=$(mktemp -d)
  .venv/bin/python -m mkdocs build --strict --quiet -d "$SITE"
  rm -rf "$SITE"
fi
if [ "${SAFIN_SKIP_COMMONROAD:-0}" != 1 ]; then
  [ -x .venv-commonroad/bin/python ] || python3 -m venv .venv-commonroad
  # The CommonRoad tools' pins (osqp < 1 via commonroad-reach) clash with safin's own
  # requirements, which the checks here do not need: safin goes in without them.
  .venv-commonroad/bin/python -m pip --disable-pip-version-check -q install \
    "commonroad-io>=2024.1,<2026" "commonroad-drivability-checker==2025.3.1" \
    "commonroad-crime==0.4.5" pytest hypothesis
  .venv-commonroad/bin/python -m pip --disable-pip-version-check -q install --no-deps -e .
  # commonroad-io 2024.3's generated protobuf code warns on import (3.20 descriptors).
  .venv-commonroad/bin/python -m pytest -q -p no:cacheprovider \
    -W "ignore:Call to deprecated create function:DeprecationWarning" \
    tests/integrations/test_commonroad.py tests/integrations/test_realworld_checker.py
fi
