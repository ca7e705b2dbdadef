#!/bin/bash
# The route-frame run (issue 7 point 1), at low priority on the shared 2-core machine.
echo 5 > /proc/$$/autogroup
cd "$(dirname "$0")/../../.."
if [ "$1" = resume ]; then  # the run goes on in cpu_multimodal_routeframe_e1.pt (its step-100 state: cpu_multimodal_routeframe.pt)
  exec p2dbm train --resume results/checkpoints/cpu_multimodal_routeframe_e1.pt --data data/collect_route --save-every 25 --threads 1 --no-progress
fi
exec p2dbm train --preset cpu --variant multimodal --data data/collect_route \
  --out results/checkpoints/cpu_multimodal_routeframe.pt --init planner_service/checkpoints/cpu_multimodal.pt \
  --route-points 12 --route-stride 2 --route-encoder --ego-route-frame --lr 3e-4 --epochs 10 --save-every 25 \
  --threads 1 --no-progress
