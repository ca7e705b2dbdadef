#!/usr/bin/env bash
# Table II on the town: the 36 routes of sumo_scenarios/town.py x traffic seeds 0-4 (180
# episodes per planner), one folder per planner, then the summary (driving score beside the
# paper's Table II):
#   bash results/town/run.sh [planner ...]     # resumable: finished episodes are kept
#   SEEDS=100 ROUTES=town_00,town_01 bash results/town/run.sh sumo autopilot   # a smoke row on dev seeds
set -euo pipefail
cd "$(dirname "$0")/../.."
OUT=${OUT:-results/town}
TOWN=${TOWN:-runs/town}
SEEDS=${SEEDS:-0-4}
planners=("$@")
[ ${#planners[@]} -gt 0 ] || planners=(autopilot il plant p2dbm p2dbm_route sumo)
[ -f "$TOWN/town/net.net.xml" ] || python -m sumo_scenarios.town --out "$TOWN"
scenarios=$TOWN
[ -z "${ROUTES:-}" ] || scenarios=$(echo "$ROUTES" | tr ',' '\n' | sed "s|^|$TOWN/|" | paste -sd, -)
for p in "${planners[@]}"; do
  kw=()
  case $p in il|plant|p2dbm|p2dbm_route) kw=(--planner-kw threads=1) ;; esac
  p2dbm eval --planners "$p" --scenarios "$scenarios" --seeds "$SEEDS" --workers 2 --inproc "${kw[@]}" \
    --no-progress --out "$OUT/$p" > "$OUT/$p.log" 2>&1
  tail -1 "$OUT/$p.log"
done
p2dbm summarize "$OUT"/*/ --out "$OUT" --title "Town routes (Table II)"
