#!/usr/bin/env bash
# Ablations of p2dbm_route (its registered defaults = the benchmark's settings) on the same
# 30 episodes as results/selection (10 scenarios x seeds 100-102), one change per row.
set -euo pipefail
cd "$(dirname "$0")/../.."
OUT=${OUT:-results/selection}
row() { local out=$1; shift; [ -f "$OUT/$out/results.csv" ] && return 0
  p2dbm eval --planners p2dbm_route --scenarios all --seeds 100-102 --workers 2 --inproc --no-progress \
    --planner-kw threads=1 --out "$OUT/$out" "$@"; }
row route_keep                                              # the defaults
row route_keep_cv --planner-kw others=constant_velocity     # others at constant velocity
row route_keep_open --planner-kw others=open_loop           # others replay their t = 0 forecast
row route_keep_both --planner-kw learned_modes=true         # + the K learned ego modes
row route_keep_n2 --planner-kw samples=2                    # N = 2
row route_keep_replan10 --planner-kw replan_every=10        # replan every 1 s
