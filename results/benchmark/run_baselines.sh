#!/usr/bin/env bash
# The fast baselines of the benchmark on the full grid (10 scenarios x seeds 0-19 = 200
# episodes each), one folder per planner, then the summary over every planner folder that
# exists (the search planners' folders are filled by results/benchmark/run_search.sh).
#   bash results/benchmark/run_baselines.sh [planner ...]     # resumable: finished episodes are kept
#   SEEDS=0-4 bash results/benchmark/run_baselines.sh pdm    # a smaller grid
set -euo pipefail
cd "$(dirname "$0")/../.."
OUT=${OUT:-results/benchmark}
SEEDS=${SEEDS:-0-19}
planners=("$@")
[ ${#planners[@]} -gt 0 ] || planners=(pdm autopilot data_policy sumo il_unimodal il plant)
for p in "${planners[@]}"; do
  kw=()
  case $p in il|il_unimodal|plant) kw=(--planner-kw threads=1) ;; esac
  p2dbm eval --planners "$p" --scenarios all --seeds "$SEEDS" --workers 2 --inproc "${kw[@]}" \
    --no-progress --out "$OUT/$p" > "$OUT/$p.log" 2>&1
  tail -1 "$OUT/$p.log"
done
p2dbm summarize "$OUT"/*/ --out "$OUT"
