#!/usr/bin/env bash
# Ablations of the registered p2dbm_route (its defaults = the benchmark's settings: N = 4,
# replan every 0.5 s) on the five scenarios where it is weakest, dev seeds 250-259 (never the
# benchmark's 0-19): 50 episodes per row, the same episodes in every row, one change per row.
#   bash results/ablations/run.sh            # resumable: a finished row is kept
#   python results/selection/table.py results/ablations/route results/ablations/route_cv ...
set -euo pipefail
cd "$(dirname "$0")/../.."
OUT=${OUT:-results/ablations}
SEEDS=${SEEDS:-250-259}
SCENARIOS=cross_to_exit,onramp_short,lane_drop_zipper,onramp_then_drop,left_turn_far_stream
row() { local out=$1 planner=$2; shift 2; [ -f "$OUT/$out/results.csv" ] && return 0
  p2dbm eval --planners "$planner" --scenarios "$SCENARIOS" --seeds "$SEEDS" --workers 2 --inproc \
    --no-progress --planner-kw threads=1 --out "$OUT/$out" "$@"; }
row route p2dbm_route                                            # the registered planner
row route_open p2dbm_route --planner-kw others=open_loop         # others replay their t = 0 forecast
row route_cv p2dbm_route --planner-kw others=constant_velocity   # others at constant velocity
row route_both p2dbm_route --planner-kw learned_modes=true       # + the K = 8 learned ego modes
row route_modes p2dbm_route --planner-kw learned_modes=true --planner-kw proposals=false  # the learned modes alone
row route_noff p2dbm_route --no-feedforward                      # the PID stage without the plan's feed-forward
row route_replan10 p2dbm_route --planner-kw replan_every=10      # a replan every 1 s
row route_n2 p2dbm_route --planner-kw samples=2                  # N = 2 samples per candidate
