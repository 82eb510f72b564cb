#!/usr/bin/env bash
# Set up .venv with the training, test, docs and integration extras, run the test suite,
# then build the documentation with warnings as errors (mkdocs build --strict).
# commonroad-io pins protobuf 3.20, which clashes with onnxruntime and Ray, so the
# cross-check of safin's CommonRoad reader against commonroad-io runs in its own
# small venv (.venv-commonroad) afterwards.
set -euo pipefail
cd "$(dirname "$0")/.."
SAFIN_EXTRAS=${SAFIN_EXTRAS:-train,test,docs,ray,envs,highway,onnx,sumo,rss} bash scripts/setup.sh
.venv/bin/python -m pytest -q "$@"
if [ "${SAFIN_SKIP_DOCS:-0}" != 1 ]; then
  SITE=$(mktemp -d)
  .venv/bin/python -m mkdocs build --strict --quiet -d "$SITE"
  rm -rf "$SITE"
fi
if [ "${SAFIN_SKIP_COMMONROAD:-0}" != 1 ]; then
  [ -x .venv-commonroad/bin/python ] || python3 -m venv .venv-commonroad
  .venv-commonroad/bin/python -m pip --disable-pip-version-check -q install -e ".[commonroad]" pytest hypothesis
  .venv-commonroad/bin/python -m pytest -q -p no:cacheprovider tests/integrations/test_commonroad.py
fi
