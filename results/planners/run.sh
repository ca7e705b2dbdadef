#!/usr/bin/env bash
# The learned planners on the merge suite (CPU, 2 workers, torch 1 thread per worker).
# p2dbm and open_loop replan every 5 ticks (0.5 s, the model's step) and hold the plan between
# replans; p2dbm uses N = 4 samples per ego mode (the paper: 8) so that it fits this CPU.
set -euo pipefail
cd "$(dirname "$0")/../.."
p2dbm eval --planners p2dbm --scenarios all --seeds 0-9 --workers 2 --inproc --out results/planners/p2dbm \
  --planner-kw replan_every=5 --planner-kw samples=4 --planner-kw threads=1 --no-progress
p2dbm eval --planners il --scenarios all --seeds 0-19 --workers 2 --inproc --out results/planners/il \
  --planner-kw threads=1 --no-progress
p2dbm eval --planners open_loop --scenarios all --seeds 0-19 --workers 2 --inproc --out results/planners/open_loop \
  --planner-kw replan_every=5 --planner-kw threads=1 --no-progress
