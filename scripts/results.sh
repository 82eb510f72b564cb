#!/usr/bin/env bash
# Re-run every committed result that depends on the networks' weights, into $OUT
# (one folder per result, as under results/), with the shipped weights or with
# retrained ones given in $WEIGHTS (what `safin train` writes; comma-separated).
#
#   bash scripts/results.sh                         # full scale, the shipped weights
#   WEIGHTS=runs/regenerate-full/planners-al-x,... bash scripts/results.sh
#   SCALE=small bash scripts/results.sh             # every step on a few runs (a check)
#
# Resumable: Table 1 and the robustness table resume their chunks, every other step is
# skipped once its output exists (and starts over where a stop left it partial); run
# it again after a stop. Nothing is copied into results/: compare,
# then copy (the README's numbers come from these folders).
# Settings (environment):
#   SCALE    full (default) or small
#   OUT      where the results go (default runs/results-SCALE; out of git)
#   WEIGHTS  folders of retrained weights searched before the shipped ones (default none)
#   DATA     NGSIM / CommonRoad recordings for the real-world part
#            (default ../shared/data/commonroad-ngsim-us101; skipped if absent)
#   SAFIN_COMMONROAD_PYTHON  the CommonRoad venv's python for the real-world part's
#            independent collision check (default .venv-commonroad/bin/python here;
#            skipped, with a message, if absent)
#   PYTHON   the interpreter with safin installed (default python)
#   JOBS     worker processes (default 0: one per core)
#   PARTS    the parts to run, comma-separated (default all): table1, table2, figures,
#            robustness, realworld, realworld-falsify, falsify, falsify-world, ceiling,
#            sumo. Each falsifier runs in one process: a second run with
#            PARTS=realworld-falsify,falsify,falsify-world beside one with the rest
#            keeps both cores busy (two runs must not share a part)
# What does not depend on the weights is left out: the MPC and MOBIL rows of Table 1,
# the MPC falsifier, the oracle check (`safin verify`) and the clairvoyant ceiling's
# own table (its gap analysis against SafIn, RSS and the CBF is re-run).
# Full scale on 2 cores: several hours (Table 1's NN rows about 2-6 min per class and
# method, the robustness table 64 cells of 200,000).
set -euo pipefail
cd "$(dirname "$0")/.."
SCALE=${SCALE:-full}
OUT=${OUT:-runs/results-$SCALE}
WEIGHTS=${WEIGHTS:-}
DATA=${DATA:-../shared/data/commonroad-ngsim-us101}
PYTHON=${PYTHON:-python}
JOBS=${JOBS:-0}
ALL_PARTS=table1,table2,figures,robustness,realworld,realworld-falsify,falsify,falsify-world,ceiling,sumo
PARTS=${PARTS:-$ALL_PARTS}
for part in ${PARTS//,/ }; do
  case ",$ALL_PARTS," in
    *",$part,"*) ;;
    *)
      echo "PARTS: unknown part '$part' (expected some of $ALL_PARTS)" >&2
      exit 2
      ;;
  esac
done
# part NAME: whether PARTS selects NAME
part() { case ",$PARTS," in *",$1,"*) return 0 ;; *) return 1 ;; esac; }

case "$SCALE" in
  full)
    N=200000 BUDGET=200000 BUDGET_1M=1000000 RW_BUDGET=100000 POP=1024 RW_POP=256
    SUMO_N=200 SUMO_N_PAPER=300 T2_N=200000 LATENCIES=0,0.1,0.2,0.3 ERRORS=0,0.25,0.5,1
    ;;
  small)
    N=200 BUDGET=256 BUDGET_1M=256 RW_BUDGET=64 POP=32 RW_POP=32
    SUMO_N=2 SUMO_N_PAPER=2 T2_N=2000 LATENCIES=0,0.2 ERRORS=0,0.5
    ;;
  *)
    echo "SCALE: expected full or small, got '$SCALE'" >&2
    exit 2
    ;;
esac

W=()
if [ -n "$WEIGHTS" ]; then
  W=(--weights "$WEIGHTS")
  export SAFIN_WEIGHTS=$WEIGHTS # the modules run with python -m read it too
fi
safin() { "$PYTHON" -m safin "$@"; }
step() { echo "== $*" >&2; }
# done_in DIR FILE: skip a step whose output exists
done_in() { [ -f "$1/$2" ] && step "$1: done" && return 0; return 1; }
# again DIR: --force where a stopped step left a partial DIR (the step starts over)
again() { [ -d "$1" ] && echo --force; return 0; }
mkdir -p "$OUT"
# the world outside the ideal one, for the falsifier and SUMO
WORLD='{"latency": 0.2, "err_x": 0.5, "err_v": 0.5}'

if part table1; then
  NN_METHODS=nn,nn-paper,safin,safin-paper,safin-aggressive,safin-oracle,safin-nn-paper,safin-paper-nn-paper
  step "Table 1, classes 1-4, the networks' rows (both lateral limits)"
  safin reproduce table1 --n "$N" --classes 1,2,3,4 --methods "$NN_METHODS" \
    --a-y-evasion 2,1 --jobs "$JOBS" --out "$OUT/table1" --quiet "${W[@]}"
  step "Table 1, classes 1-4, RSS and CBF over the network"
  safin reproduce table1 --n "$N" --classes 1,2,3,4 --methods rss,cbf \
    --jobs "$JOBS" --out "$OUT/table1-baselines" --quiet "${W[@]}"
  step "class 5 (own-lane leader P), every weight-dependent method"
  safin reproduce table1 --n "$N" --classes 5 --methods "$NN_METHODS,rss,cbf" \
    --jobs "$JOBS" --out "$OUT/table1-class5" --quiet "${W[@]}"
fi
if part table2; then
  done_in "$OUT/table2" table2.md ||
    safin reproduce table2 --n "$T2_N" --out "$OUT/table2" --quiet $(again "$OUT/table2") "${W[@]}"
fi
if part figures; then
  done_in "$OUT/figures" fig3_example_snapshots.png ||
    safin reproduce figures --out "$OUT/figures" --quiet $(again "$OUT/figures") "${W[@]}"
fi
if part robustness; then
  step "the price of robustness (resumes cell by cell, chunk by chunk)"
  safin reproduce robustness --n "$N" --latencies "$LATENCIES" --errors "$ERRORS" \
    --noise uniform --jobs "$JOBS" --out "$OUT/robustness" --quiet "${W[@]}"
fi
if part realworld || part realworld-falsify; then
  [ -d "$DATA" ] || step "no recordings at $DATA: the real-world part is skipped"
fi
if part realworld && [ -d "$DATA" ]; then
  # the independent collision check runs in the CommonRoad venv (scripts/test.sh makes it)
  CR=${SAFIN_COMMONROAD_PYTHON:-$PWD/.venv-commonroad/bin/python}
  CHECK=(--checker none)
  if [ -x "$CR" ]; then
    CHECK=(--checker "$CR")
  else
    step "no CommonRoad venv at $CR: the real-world collision check is skipped"
  fi
  done_in "$OUT/realworld" realworld.md ||
    safin reproduce realworld --data "$DATA" --modes replay,reactive,challenging \
      --out "$OUT/realworld" --quiet "${CHECK[@]}" $(again "$OUT/realworld") "${W[@]}"
fi
if part realworld-falsify && [ -d "$DATA" ]; then
  # F at its recorded acceleration plus the perturbation (never reacting to E), and
  # F at its fitted IDM plus the perturbation (-f-reactive)
  for others in replay reactive; do
    for follower in recorded reactive; do
      d="$OUT/realworld-falsify-$others"
      [ "$follower" = recorded ] || d="$d-f-reactive"
      done_in "$d" summary.json ||
        safin falsify --planner safin --assess aggressive --realworld "$DATA" \
          --others "$others" --follower "$follower" --budget "$RW_BUDGET" \
          --population "$RW_POP" --out "$d" --quiet $(again "$d") "${W[@]}"
    done
  done
fi
if part falsify; then
  # falsifier, the paper's world: every weight-dependent planner
  for pa in nn:learned rss:learned cbf:learned mobil:learned safin:learned; do
    p=${pa%%:*} a=${pa##*:}
    d="$OUT/falsify/$p-$a"
    done_in "$d" summary.json ||
      safin falsify --planner "$p" --assess "$a" --budget "$BUDGET" --population "$POP" \
        --out "$d" --quiet $(again "$d") "${W[@]}"
  done
  for wp in "safin-aggressive:" "safin-aggressive-p:--with-p"; do
    name=${wp%%:*} extra=${wp##*:}
    d="$OUT/falsify/$name"
    # shellcheck disable=SC2086 # $extra is one flag or none
    done_in "$d" summary.json ||
      safin falsify --planner safin --assess aggressive --budget "$BUDGET_1M" \
        --population "$POP" $extra --out "$d" --quiet $(again "$d") "${W[@]}"
  done
fi
if part falsify-world; then
  # ... and outside the ideal world (latency 0.2 s, errors 0.5, the falsifier's errors)
  for wp in "safin-aggressive:safin:" "safin-aggressive-p:safin:--with-p" \
    "safin-nominal:safin-nominal:"; do
    name=${wp%%:*} rest=${wp#*:} planner=${rest%%:*} extra=${rest#*:}
    d="$OUT/falsify-world/$name"
    budget=$BUDGET_1M
    [ "$planner" = safin-nominal ] && budget=$((POP * 100))
    # shellcheck disable=SC2086
    done_in "$d" summary.json ||
      safin falsify --planner "$planner" --assess aggressive --budget "$budget" \
        --population "$POP" --params "$WORLD" --noise adversarial $extra --out "$d" \
        --quiet $(again "$d") "${W[@]}"
  done
fi
if part ceiling; then
  # where SafIn, RSS and the CBF lose against the clairvoyant ceiling (its search does
  # not depend on the weights; the methods' runs do)
  CEIL_N=2000
  [ "$SCALE" = small ] && CEIL_N=20
  done_in "$OUT/ceiling" gap.md ||
    "$PYTHON" -m safin.experiments.ceiling_gap --n "$CEIL_N" --out "$OUT/ceiling"
fi
if part sumo; then
  if "$PYTHON" -c "import traci; from safin.integrations.sumo import sumo_binary; sumo_binary()" \
    2>/dev/null; then
    # cosim NAME ARGS...: one co-simulation into $OUT/NAME, skipped once it is done
    cosim() {
      local d="$OUT/$1"
      shift
      done_in "$d" summary.json ||
        safin cosim sumo "$@" --out "$d" $(again "$d") "${W[@]}"
    }
    cosim cosim-sumo-robust --planner nn,safin,safin-nominal --n "$SUMO_N" \
      --params "$WORLD" --noise uniform
    cosim cosim-sumo-baselines --planner rss,mobil,cbf --n "$SUMO_N"
    cosim cosim-sumo --planner nn,nn-paper,safin,feedback --n "$SUMO_N_PAPER"
    # SUMO's own model mismatch as the robust supervisor's bound, and without it
    cosim cosim-sumo-derived --planner safin --n "$SUMO_N_PAPER" \
      --params '{"err_x": 0.0125}' --noise none
    cosim cosim-sumo-derived-without --planner safin --n "$SUMO_N_PAPER"
  else
    step "no SUMO (pip install eclipse-sumo traci): the co-simulation is skipped"
  fi
fi
step "done: $OUT"
