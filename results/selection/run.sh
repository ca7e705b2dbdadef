#!/usr/bin/env bash
# Settings of the route-anchored planner, chosen on seeds 100-102 (never the benchmark's 0-19):
# 10 scenarios x 3 seeds = 30 episodes per row, CPU, 2 workers, 1 torch thread each,
# replan every 0.5 s, N = 4. Each row: results/selection/<row>/results.csv and summary.md.
# Row `route_noff` ran with this script's first version (`row route p2dbm_route "${kw[@]}"`) at
# commits 8bace77-754a482 (the same search), before the PID stage's plan feed-forward reached the episode loop: it is the
# feed-forward-off row. Every row below has the feed-forward.
set -euo pipefail
cd "$(dirname "$0")/../.."
OUT=${OUT:-results/selection}
SEEDS=${SEEDS:-100-102}
common=(--scenarios all --seeds "$SEEDS" --workers 2 --inproc --no-progress)
kw=(--planner-kw replan_every=5 --planner-kw samples=4 --planner-kw threads=1)
row() { local out=$1 planner=$2; shift 2; [ -f "$OUT/$out/results.csv" ] && return 0
  p2dbm eval --planners "$planner" "${common[@]}" --out "$OUT/$out" "$@"; }
row autopilot autopilot
row route_ff p2dbm_route "${kw[@]}"
row route_ff_learned p2dbm_route "${kw[@]}" --planner-kw learned_modes=true
row route_ff_lateral p2dbm_route "${kw[@]}" --planner-kw lateral_offsets_m=-3.2,0,3.2
row p2dbm_ff p2dbm "${kw[@]}"
# ablations of the route-anchored planner (same 30 episodes)
row route_ff_cv p2dbm_route "${kw[@]}" --planner-kw others=constant_velocity
row route_ff_open p2dbm_route "${kw[@]}" --planner-kw others=open_loop
row route_ff_n2 p2dbm_route --planner-kw replan_every=5 --planner-kw samples=2 --planner-kw threads=1
row route_ff_replan10 p2dbm_route --planner-kw replan_every=10 --planner-kw samples=4 --planner-kw threads=1
