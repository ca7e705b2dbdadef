#!/usr/bin/env bash
# The search planners of the benchmark on the full grid (10 scenarios x seeds 0-19 = 200
# episodes each; CPU, 2 workers, 1 torch thread each), with each planner's registered
# defaults = the benchmark's settings (N = 4 samples per candidate, replan every 0.5 s):
#   bash results/benchmark/run_search.sh [planner ...]     # resumable: finished episodes are kept
# then the summary over every planner folder (as run_baselines.sh).
set -euo pipefail
cd "$(dirname "$0")/../.."
OUT=${OUT:-results/benchmark}
mkdir -p "$OUT"
SEEDS=${SEEDS:-0-19}
planners=("$@")
[ ${#planners[@]} -gt 0 ] || planners=(p2dbm_route p2dbm open_loop cvae)
for p in "${planners[@]}"; do
  p2dbm eval --planners "$p" --scenarios all --seeds "$SEEDS" --workers 2 --inproc \
    --planner-kw threads=1 --no-progress --out "$OUT/$p" > "$OUT/$p.log" 2>&1
  tail -1 "$OUT/$p.log"
done
p2dbm summarize "$OUT"/*/ --out "$OUT"
