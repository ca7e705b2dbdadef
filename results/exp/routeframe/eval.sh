#!/bin/bash
# p2dbm (the paper's planner: the K learned ego modes) with the route-frame checkpoint, seeds 100-101.
# default priority (its own session: setsid), not the training run's nice 5
cd "$(dirname "$0")/../../.."
exec p2dbm eval --planners p2dbm --planner-kw checkpoint=$1 --planner-kw threads=1 \
  --scenarios all --seeds 100-101 --inproc --workers 2 --no-progress --out results/exp/$2
