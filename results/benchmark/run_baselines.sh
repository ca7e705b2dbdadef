#!/usr/bin/env bash
# The fast baselines of the benchmark on the full grid (10 scenarios x seeds 0-19 = 200
# episodes each), one folder per planner, then the summary over every planner folder that
# exists (the search planners' folders are filled by results/benchmark/run_search.sh).
#   bash results/benchmark/run_baselines.sh            # resumable: finished episodes are kept
set -euo pipefail
cd "$(dirname "$0")/../.."
OUT=results/benchmark
for p in autopilot data_policy sumo il il_unimodal pdm; do
  kw=()
  case $p in il|il_unimodal) kw=(--planner-kw threads=1) ;; esac
  p2dbm eval --planners "$p" --scenarios all --seeds 0-19 --workers 2 --inproc "${kw[@]}" --no-progress \
    --out "$OUT/$p" > "$OUT/$p.log" 2>&1
  tail -1 "$OUT/$p.log"
done
p2dbm summarize "$OUT"/*/ --out "$OUT"
