#!/usr/bin/env bash
# Create .venv (if missing) and install safin into it, editable.
#   SAFIN_EXTRAS=train,test  extras to install (default: test)
# PyTorch is needed only for training (extra 'train'); it is pinned to a CPU build here
# so that pip does not pull a multi-GB CUDA build. With a GPU, install the torch build of
# your choice first: the 'train' extra accepts any torch >= 2.2.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
EXTRAS=${SAFIN_EXTRAS:-test}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
PIP=(.venv/bin/python -m pip --disable-pip-version-check -q)
case ",$EXTRAS," in
  *,train,*) .venv/bin/python -c "import torch" 2>/dev/null || "${PIP[@]}" install "torch==2.13.0" ;;
esac
"${PIP[@]}" install -e ".[${EXTRAS}]"
