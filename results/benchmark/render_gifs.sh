#!/usr/bin/env bash
# One GIF per planner of the same hard episode (onramp_short, seed 0: the autopilot stalls
# there in 80 % of the seeds), in process so that searching planners show their candidates.
#   bash results/benchmark/render_gifs.sh [planner ...]
set -euo pipefail
cd "$(dirname "$0")/../.."
planners=("$@")
[ ${#planners[@]} -gt 0 ] || planners=(p2dbm p2dbm_route open_loop cvae pdm il il_unimodal autopilot data_policy sumo)
for p in "${planners[@]}"; do
  kw=(--planner-kw threads=1)  # torch: one thread, as in the grid
  case $p in sumo|autopilot|data_policy|pdm) kw=() ;; esac
  p2dbm run --scenario onramp_short --seed 0 --planner "$p" --inproc --quiet "${kw[@]}" \
    --out "runs/gif/$p" --render "results/benchmark/onramp_short_s0_$p.gif"
done
