#!/usr/bin/env bash
# Every planner runs with `p2dbm run` and `p2dbm eval`, in process and over Zenoh, and on the
# Ray backend: one short episode of each (onramp_short seed 0, 2 s of simulated time), the
# outcome of each written to results/benchmark/planner_check.md (an episode that ran to its
# time limit ends `timeout`; anything else says what stopped it).
#   bash results/benchmark/check_planners.sh [planner ...]
set -uo pipefail
cd "$(dirname "$0")/../.."
planners=("$@")
[ ${#planners[@]} -gt 0 ] || planners=(p2dbm p2dbm_route open_loop cvae pdm il il_unimodal autopilot data_policy sumo)
out=${OUT:-runs/check}
rm -rf "$out"
ep=(--scenario onramp_short --seed 0 --time-limit 2 --quiet)
grid=(--scenarios onramp_short --seeds 0 --time-limit 2 --workers 2 --no-progress)
list=$(IFS=,; echo "${planners[*]}")
outcome() {  # the outcome, what ended it unless the time limit, and the transport a served planner was asked over
  python -c "
import json, sys
d = json.load(open(sys.argv[1]))
via = (d.get('wall') or {}).get('planner_stats', {}).get('transport')
print(d['outcome'] + ('' if d['outcome'] == 'timeout' else ' (' + d['detail'][:80] + ')') + (', via ' + via if via else ''))
" "$1" 2>/dev/null || echo "no episode.json"
}
for p in "${planners[@]}"; do
  p2dbm run "${ep[@]}" --planner "$p" --inproc --out "$out/run_inproc/$p" > "$out.run_inproc.$p.log" 2>&1
  p2dbm run "${ep[@]}" --planner "$p" --timeout-s 60 --namespace "check_$p" --out "$out/run_zenoh/$p" > "$out.run_zenoh.$p.log" 2>&1
done
p2dbm eval --planners "$list" "${grid[@]}" --inproc --out "$out/eval_inproc" > "$out.eval_inproc.log" 2>&1
p2dbm eval --planners "$list" "${grid[@]}" --namespace check_eval --out "$out/eval_zenoh" > "$out.eval_zenoh.log" 2>&1
p2dbm eval --planners "$list" "${grid[@]}" --backend ray --inproc --out "$out/eval_ray" > "$out.eval_ray.log" 2>&1
{
  echo "# Every planner, every way to run it (\`bash results/benchmark/check_planners.sh\`, $(date -u +%F))"
  echo
  echo "onramp_short seed 0, 2 s of simulated time; \`timeout\` = ran to the time limit."
  echo
  echo "| planner | run --inproc | run over Zenoh | eval --inproc | eval over Zenoh | eval --backend ray --inproc |"
  echo "|---|---|---|---|---|---|"
  for p in "${planners[@]}"; do
    row="| \`$p\`"
    for f in "$out/run_inproc/$p/episode.json" "$out/run_zenoh/$p/episode.json" \
             "$out/eval_inproc/episodes/$p/onramp_short/s0/episode.json" "$out/eval_zenoh/episodes/$p/onramp_short/s0/episode.json" \
             "$out/eval_ray/episodes/$p/onramp_short/s0/episode.json"; do
      row="$row | $(outcome "$f")"
    done
    echo "$row |"
  done
} > results/benchmark/planner_check.md
cat results/benchmark/planner_check.md
