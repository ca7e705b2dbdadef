#!/usr/bin/env bash
# The held-out family's table: the 50 reserved networks of sumo_scenarios/heldout.py (ids 0-49)
# x traffic seeds 0-3 (200 episodes per planner), one folder per planner, then the summary.
# Nothing is ever chosen on these episodes: settings are chosen on the suite's dev seeds and on
# held-out ids >= 1000.
#   bash results/heldout/run.sh [planner ...]      # resumable: finished episodes are kept
#   IDS=1000-1019 SEEDS=100 OUT=runs/heldout_dev bash results/heldout/run.sh sumo autopilot   # development
set -euo pipefail
cd "$(dirname "$0")/../.."
OUT=${OUT:-results/heldout}
IDS=${IDS:-0-49}
NETS=${NETS:-runs/heldout_$IDS}
SEEDS=${SEEDS:-0-3}
planners=("$@")
[ ${#planners[@]} -gt 0 ] || planners=(sumo autopilot data_policy pdm p2dbm_route p2dbm_rf p2dbm il plant)
[ -d "$NETS" ] || python -m sumo_scenarios.heldout --out "$NETS" --ids "$IDS"
mkdir -p "$OUT"
for p in "${planners[@]}"; do
  kw=()
  case $p in il|plant|p2dbm*|open_loop|cvae) kw=(--planner-kw threads=1) ;; esac
  p2dbm eval --planners "$p" --scenarios "$NETS" --seeds "$SEEDS" --workers 2 --inproc "${kw[@]}" \
    --no-progress --out "$OUT/$p" > "$OUT/$p.log" 2>&1
  tail -1 "$OUT/$p.log"
done
p2dbm summarize "$OUT"/*/ --out "$OUT" --title "Held-out family (50 networks x 4 seeds)"
