#!/usr/bin/env bash
# Expert iteration, round 2: the paper's planner (p2dbm: the model's K learned ego modes, the
# reactive learned others) on round 1b's model (TEACHER) drives; its choices (which of the
# model's own ego modes the search picked, every scene) teach that model's ego mode logits
# (--ego-target choice, --train-only ego-logits: every trajectory stays the teacher's), so
# that the one-pass imitation planner `il` picks the mode the search would have picked.
#   bash results/expert_iteration/round2.sh STEP      STEP: collect | val | logits | il
# DATA: the collection (outside the repo). Dev seeds only (>= 100); the collection's seeds start
# at 6000 (validation: 906000-). Every step resumes where it stopped.
set -euo pipefail
DATA=${DATA:-data/collect_p2dbm}
OUT=${OUT:-results/expert_iteration/round2}
CK=${CK:-results/checkpoints}
BASE=planner_service/checkpoints/cpu_multimodal_routeframe_relax.pt
TEACHER=${TEACHER:-results/checkpoints/ei1b_plan_relax.pt}   # round 1b: p2dbm 90.0 % on its 30 dev episodes (base 83.3)
COLLECT=(p2dbm collect --planner p2dbm --planner-kw "checkpoint=$TEACHER" --planner-kw threads=1 --variants
         --seeds 6000- --workers 2 --out "$DATA")
case "${1:?step}" in
  collect) nice -n 10 "${COLLECT[@]}" --samples 40000 --val-samples 3000 ;;   # stopped by hand once long enough
  val)     "${COLLECT[@]}" --samples 1 --val-samples 600 ;;                   # the validation split of a stopped collection
  logits)  p2dbm train --preset cpu --variant multimodal --data "$DATA" --init "$TEACHER" --route-points 12 --route-stride 2 \
             --route-encoder --ego-route-frame --ego-adapter 64 --ego-logit-adapter 64 --train-only ego-logits --ego-target choice \
             --lr 1e-3 --epochs 10 --save-every 100 --threads 2 --no-progress --out "$CK/ei2_choice.pt"
           python results/exp/routeframe/derive_relax.py "$CK/ei2_choice.pt" "$CK/ei2_choice_relax.pt" 1.5 ;;
  il)      for c in "$TEACHER" "$CK/ei2_choice_relax.pt" "$BASE"; do n=$(basename "$c" .pt)
             p2dbm eval --planners il --checkpoint "$c" --scenarios all --seeds 100-104 --inproc --workers 2 \
             --no-progress --out "$OUT/il_$n"; done ;;
  *) echo "unknown step $1" >&2; exit 2 ;;
esac
