#!/usr/bin/env bash
# One GIF per planner of the same hard episode (onramp_short, seed 0: the autopilot stalls
# there in 80 % of the seeds), in process so that searching planners show their candidates.
#   bash results/benchmark/render_gifs.sh [planner ...]
set -euo pipefail
cd "$(dirname "$0")/../.."
planners=("$@")
[ ${#planners[@]} -gt 0 ] || planners=(autopilot pdm cvae)
for p in "${planners[@]}"; do
  python -m bridge.cli run --scenario onramp_short --seed 0 --planner "$p" --inproc --quiet \
    --out "runs/gif/$p" --render "results/benchmark/onramp_short_s0_$p.gif"
done
