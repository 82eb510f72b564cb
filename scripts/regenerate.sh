#!/usr/bin/env bash
# Regenerate every shipped weight file from scratch: synthesize the training data, train
# the networks and copy the weights (and the JSON beside each) into src/safin/data.
#
#   bash scripts/regenerate.sh                 # full scale, the recipe of the shipped files
#   SCALE=small bash scripts/regenerate.sh     # the same steps on a few rows (a check)
#
# Resumable: the syntheses skip the shards they find, a training run resumes from its
# checkpoint, and a step whose weights exist is skipped; run it again after a stop.
# Settings (environment):
#   SCALE   full (default) or small
#   WORK    where data and training runs go (default runs/regenerate-SCALE; out of git)
#   DEST    where the weights are copied (default src/safin/data)
#   PYTHON  the interpreter with safin installed (default python)
#   JOBS    synthesis worker processes (default 0: one per core)
# Full scale on 2 cores: planner data 21-37 min (2 processes), each planner network
# 13-57 min (to its early stop), the assessors' data a few minutes, their training 2-6 min.
set -euo pipefail
cd "$(dirname "$0")/.."
SCALE=${SCALE:-full}
WORK=${WORK:-runs/regenerate-$SCALE}
DEST=${DEST:-src/safin/data}
PYTHON=${PYTHON:-python}
JOBS=${JOBS:-0}

case "$SCALE" in
  full)
    PLANNER_DATA=(--n-sims 360000)
    # every network trains until its validation loss stops improving: 5 epochs
    # without a relative gain of 1e-4 (3 stopped on noise; an 8-epoch cap stopped
    # NN_x of nn and of nn-paper while they were still improving)
    PLANNER_TRAIN=(--epochs 100 --batch-size 2048 --patience 5)
    PAPER_X_TRAIN=("${PLANNER_TRAIN[@]}")
    ASSESSOR_N=1000000
    # the assessor stopped at its 20-epoch default while still improving
    ASSESSOR_TRAIN=(--epochs 100 --patience 5)
    # the wide-range assessor was still improving at its 80-epoch cap
    WIDE_TRAIN=(--epochs 300 --patience 10)
    ;;
  small)
    PLANNER_DATA=(--n-sims 16 --shard-sims 8)
    PLANNER_TRAIN=(--epochs 1 --batch-size 256 --patience 1)
    PAPER_X_TRAIN=("${PLANNER_TRAIN[@]}")
    ASSESSOR_N=2000
    ASSESSOR_TRAIN=(--epochs 1 --batch-size 256 --patience 1)
    WIDE_TRAIN=(--epochs 1 --batch-size 256 --patience 1)
    ;;
  *)
    echo "SCALE: expected full or small, got '$SCALE'" >&2
    exit 2
    ;;
esac

safin() { "$PYTHON" -m safin "$@"; }
step() { echo "== $*" >&2; }

# train WHAT DATA OUT STEM ARGS...: skipped once OUT/STEM.safetensors exists
train() {
  local what=$1 data=$2 out=$3 stem=$4
  shift 4
  if [ -f "$out/$stem.safetensors" ] && [ -f "$out/$stem.json" ]; then
    step "$stem: done ($out)"
    return
  fi
  step "$stem: training into $out"
  safin train "$what" --data "$data" --out "$out" --quiet "$@"
}

step "planner data (MPC closed loop) into $WORK/planner"
safin synthesize planner-data "${PLANNER_DATA[@]}" --jobs "$JOBS" --out "$WORK/planner" --quiet
# nn: the seven inputs and L's acceleration; NN_y 8-32-32-1
train planners "$WORK/planner" "$WORK/planners-al-x" planner_al_x --head x "${PLANNER_TRAIN[@]}"
train planners "$WORK/planner" "$WORK/planners-al-y" planner_al_y --head y --hidden 32,32 "${PLANNER_TRAIN[@]}"
# nn-paper: the paper's seven inputs, 7-64-64-64-1
train planners "$WORK/planner" "$WORK/planners-x" planner_x --head x --inputs paper "${PAPER_X_TRAIN[@]}"
train planners "$WORK/planner" "$WORK/planners-y" planner_y --head y --inputs paper "${PLANNER_TRAIN[@]}"

# assessor data: manifest.json is written last, so its presence means complete
step "assessor data (the paper's ranges) into $WORK/assessor"
[ -f "$WORK/assessor/manifest.json" ] ||
  safin synthesize assessor-data --n "$ASSESSOR_N" --out "$WORK/assessor"
train assessor "$WORK/assessor" "$WORK/assessor-run" assessor "${ASSESSOR_TRAIN[@]}"
step "wide-range assessor data (the learned assessment) into $WORK/assessor_wide"
[ -f "$WORK/assessor_wide/manifest.json" ] ||
  safin synthesize assessor-data --n "$ASSESSOR_N" --dp-range 0,120 --v-range 0,50 \
    --out "$WORK/assessor_wide"
train assessor "$WORK/assessor_wide" "$WORK/assessor_wide-run" assessor_wide \
  --name assessor_wide "${WIDE_TRAIN[@]}"

step "copying the weights into $DEST"
mkdir -p "$DEST"
for pair in planners-al-x/planner_al_x planners-al-y/planner_al_y planners-x/planner_x \
  planners-y/planner_y assessor-run/assessor assessor_wide-run/assessor_wide; do
  for ext in safetensors json; do
    cp "$WORK/$pair.$ext" "$DEST/$(basename "$pair").$ext.tmp$$"
    mv "$DEST/$(basename "$pair").$ext.tmp$$" "$DEST/$(basename "$pair").$ext"
  done
done
step "done: $(ls "$DEST"/*.safetensors | wc -l) weight files in $DEST"
