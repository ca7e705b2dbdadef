#!/usr/bin/env bash
# Expert iteration, round 1b: as round 1 (round1.sh), but the world model stays frozen: only the
# ego's own weights learn (its anchors and a new ego adapter, `--train-only ego-modes`), so the
# others' forecasts are bit-identical to the base model's and any change in driving comes from
# the ego's modes.
#   bash results/expert_iteration/round1b.sh STEP      STEP: train | relax | p2dbm | il
# DATA: round 1's collection (round1.sh collect; 421 episodes, seeds 5000-5042, when this ran).
set -euo pipefail
DATA=${DATA:-data/collect_search}
OUT=${OUT:-results/expert_iteration/round1b}
CK=${CK:-results/checkpoints}
BASE=planner_service/checkpoints/cpu_multimodal_routeframe_relax.pt
TARGET=${TARGET:-plan}
NAME=ei1b_$TARGET
case "${1:?step}" in
  train)  p2dbm train --preset cpu --variant multimodal --data "$DATA" --init "$BASE" --route-points 12 --route-stride 2 \
            --route-encoder --ego-route-frame --ego-adapter 64 --train-only ego-modes --ego-target "$TARGET" \
            --lr 5e-4 --epochs 10 --save-every 100 --threads 2 --no-progress --out "$CK/$NAME.pt" ;;
  relax)  python results/exp/routeframe/derive_relax.py "$CK/$NAME.pt" "$CK/${NAME}_relax.pt" 1.5 ;;
  p2dbm)  for c in "$BASE" "$CK/${NAME}_relax.pt"; do n=$(basename "$c" .pt)
            p2dbm eval --planners p2dbm --checkpoint "$c" --scenarios all --seeds 100-102 --inproc --workers 2 \
            --planner-kw threads=1 --no-progress --out "$OUT/p2dbm_$n"; done ;;
  il)     for c in "$BASE" "$CK/${NAME}_relax.pt"; do n=$(basename "$c" .pt)
            p2dbm eval --planners il --checkpoint "$c" --scenarios all --seeds 100-104 --inproc --workers 2 \
            --no-progress --out "$OUT/il_$n"; done ;;
  *) echo "unknown step $1" >&2; exit 2 ;;
esac
