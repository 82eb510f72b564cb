#!/usr/bin/env bash
# Set up .venv, then run safin's main job on its built-in default.
set -euo pipefail
cd "$(dirname "$0")/.."
SAFIN_EXTRAS=${SAFIN_EXTRAS:-test} bash scripts/setup.sh
exec .venv/bin/safin simulate src/safin/data/example.json --planner feedback \
  --out out/example/result.json --plot out/example/example.png "$@"
