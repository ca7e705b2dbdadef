#!/usr/bin/env bash
# Settings of the route-anchored planner, chosen on seeds 100-102 (never the benchmark's 0-19):
# 10 scenarios x 3 seeds = 30 episodes per row, CPU, 2 workers, 1 torch thread each,
# replan every 0.5 s, N = 4. Each row: results/selection/<row>/results.csv and summary.md.
set -euo pipefail
cd "$(dirname "$0")/../.."
SEEDS=${SEEDS:-100-102}
common=(--scenarios all --seeds "$SEEDS" --workers 2 --inproc --no-progress)
kw=(--planner-kw replan_every=5 --planner-kw samples=4 --planner-kw threads=1)
row() { local out=$1 planner=$2; shift 2; [ -f "results/selection/$out/results.csv" ] && return 0
  p2dbm eval --planners "$planner" "${common[@]}" --out "results/selection/$out" "$@"; }
row autopilot autopilot
row route p2dbm_route "${kw[@]}"
row route_progress p2dbm_route "${kw[@]}" --planner-kw progress=1.0
row route_learned p2dbm_route "${kw[@]}" --planner-kw learned_modes=true
row route_lateral p2dbm_route "${kw[@]}" --planner-kw lateral_offsets_m=-3.2,0,3.2
row p2dbm_ff p2dbm "${kw[@]}"
