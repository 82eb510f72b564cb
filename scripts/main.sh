#!/usr/bin/env bash
# Set up .venv, then run safin's main job on its built-in default: the paper's
# reproduction (Table 1 for MPC, only NN and SafIn NN, Table 2, the figures, and the
# NGSIM real-world replay when ../shared/data/commonroad-ngsim-us101 exists) at a
# reduced scale of 2,000 simulations per class, into out/quick/report.md.
# The paper's scale is `safin reproduce all` without --n (200,000 per class).
# A second run resumes Table 1 and refuses to overwrite the other parts: pass --force
# (bash scripts/main.sh --force) to redo them.
set -euo pipefail
cd "$(dirname "$0")/.."
SAFIN_EXTRAS=${SAFIN_EXTRAS:-test} bash scripts/setup.sh
DATA=../shared/data/commonroad-ngsim-us101
ARGS=(reproduce all --n "${SAFIN_N:-2000}" --out "${SAFIN_OUT:-out/quick}")
[ -d "$DATA" ] && ARGS+=(--data "$DATA")
exec .venv/bin/safin "${ARGS[@]}" "$@"
