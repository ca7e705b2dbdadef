#!/usr/bin/env bash
# Expert iteration, round 1: the search (p2dbm_route) drives, the model's ego modes learn from it.
#   bash results/expert_iteration/round1.sh STEP      STEP: collect | val | train | relax | forecast | il | p2dbm | route | plant
# DATA: the collection (about 17 KB a scene, outside the repo). Dev seeds only (>= 100); the
# collection's seeds start at 5000 (validation: 905000-). Every step resumes where it stopped.
set -euo pipefail
DATA=${DATA:-data/collect_search}
OUT=${OUT:-results/expert_iteration/round1}
CK=results/checkpoints
BASE=planner_service/checkpoints/cpu_multimodal_routeframe_relax.pt   # the route-frame model p2dbm_rf ships with
TARGET=${TARGET:-plan}                                                 # plan | logged (train --ego-target)
COLLECT=(p2dbm collect --planner p2dbm_route --variants --seeds 5000- --workers 2 --planner-kw threads=1 --out "$DATA")
case "${1:?step}" in
  collect) nice -n 10 "${COLLECT[@]}" --samples 40000 --val-samples 3000 ;;   # stopped by hand once long enough
  val)     "${COLLECT[@]}" --samples 1 --val-samples 1200 ;;                  # the validation split of a stopped collection
  train)   p2dbm train --preset cpu --variant multimodal --data "$DATA" --init "$BASE" --route-points 12 --route-stride 2 \
             --route-encoder --ego-route-frame --ego-target "$TARGET" --lr 3e-4 --epochs 16 --save-every 100 --threads 2 \
             --no-progress --out "$CK/ei1_$TARGET.pt" ;;
  relax)   python results/exp/routeframe/derive_relax.py "$CK/ei1_$TARGET.pt" "$CK/ei1_${TARGET}_relax.pt" 1.5 ;;
  forecast) for c in "$BASE" "$CK/ei1_${TARGET}_relax.pt"; do p2dbm forecast-eval --checkpoint "$c" --data "$DATA" --threads 2; done ;;
  il)      for c in "$BASE" "$CK/ei1_plan_relax.pt" "$CK/ei1_logged_relax.pt"; do [ -f "$c" ] || continue
             n=$(basename "$c" .pt); p2dbm eval --planners il --checkpoint "$c" --scenarios all --seeds 100-104 --inproc \
             --workers 2 --no-progress --out "$OUT/il_$n"; done ;;
  p2dbm)   for c in "$BASE" "$CK/ei1_${TARGET}_relax.pt"; do n=$(basename "$c" .pt)
             p2dbm eval --planners p2dbm --checkpoint "$c" --scenarios all --seeds 100-102 --inproc --workers 2 \
             --planner-kw threads=1 --no-progress --out "$OUT/p2dbm_$n"; done ;;
  route)   for c in "$BASE" "$CK/ei1_${TARGET}_relax.pt"; do n=$(basename "$c" .pt)   # the world model alone: route proposals
             p2dbm eval --planners p2dbm_route --checkpoint "$c" --scenarios all --seeds 100-102 --inproc --workers 2 \
             --planner-kw threads=1 --no-progress --out "$OUT/route_$n"; done ;;
  plant)   p2dbm train-plant --data "$DATA" --out planner_service/checkpoints/plant.pt --epochs 30 --no-progress
           p2dbm eval --planners plant --scenarios all --seeds 100-104 --inproc --workers 2 --no-progress --out "$OUT/plant" ;;
  *) echo "unknown step $1" >&2; exit 2 ;;
esac
