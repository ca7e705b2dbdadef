#!/usr/bin/env bash
# The restructuring's reproduction check: the same episodes (planner x scenario x dev seed) run
# from two checkouts, compared on outcome, simulated time and distance driven.
#   bash results/reproduction/run.sh BASE_CHECKOUT OUT_DIR
# BASE_CHECKOUT: a worktree of the commit before the change (git worktree add /tmp/base <commit>);
# the checkout this script lies in is the other side. Prints the table; writes OUT_DIR/{base,head}/.
set -euo pipefail
base=$(cd "$1" && pwd); out=$(mkdir -p "$2" && cd "$2" && pwd)
head=$(cd "$(dirname "$0")/../.." && pwd)
PAIRS="autopilot:onramp_short:100 data_policy:roundabout_entry:101 pdm:cross_to_exit:102 il:lane_drop_zipper:103
il_unimodal:stop_right_turn:104 cvae:driveway_exit:105 open_loop:onramp_yield:106 p2dbm:left_turn_far_stream:107
p2dbm_route:roundabout_far_exit:108 p2dbm_rf:onramp_then_drop:109 p2dbm_route:cross_to_exit:110 sumo:onramp_short:111"
run() {  # checkout module side
  local dir=$1 mod=$2 side=$3
  for p in $PAIRS; do
    IFS=: read -r planner scen seed <<< "$p"
    local kw=(--planner-kw threads=1); [ "$planner" = sumo ] && kw=()  # the bridge-side driver takes none
    [ -f "$out/$side/$planner-$scen-$seed/episode.json" ] && continue  # a rerun goes on where it stopped
    (cd "$dir" && python -m "$mod" run --inproc --quiet --planner "$planner" --scenario "$scen" --seed "$seed" \
       "${kw[@]}" --out "$out/$side/$planner-$scen-$seed" > /dev/null)
  done
}
base_mod=planner_service.cli; [ -d "$base/p2dbm_cli" ] && base_mod=p2dbm_cli
run "$base" "$base_mod" base
run "$head" p2dbm_cli head
python - "$out" <<'PY'
import json, sys
from pathlib import Path
out = Path(sys.argv[1]); same = 0; rows = []
for b in sorted((out / "base").iterdir()):
    h = out / "head" / b.name
    eb, eh = (json.loads((d / "episode.json").read_text()) for d in (b, h))
    key = lambda e: (e["outcome"], e.get("sim_time_s"), e.get("distance_m"))
    strip = lambda e: {k: v for k, v in e.items() if k not in ("wall", "config")}
    ident = strip(eb) == strip(eh)
    same += ident
    rows.append(f"| {b.name} | {eb['outcome']} | {eh['outcome']} | {eb.get('sim_time_s')} | {eh.get('sim_time_s')} | "
                f"{eb.get('distance_m')} | {eh.get('distance_m')} | {'yes' if ident else 'NO'} |")
print("| episode | outcome before | after | sim time s before | after | distance m before | after | episode.json identical (but wall, config) |")
print("|---|---|---|---:|---:|---:|---:|---|")
print("\n".join(rows))
print(f"\n{same}/{len(rows)} identical")
PY
