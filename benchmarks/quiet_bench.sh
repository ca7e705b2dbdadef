#!/bin/bash
# The speed figures of the README's Benchmarks table, one after the other, on a machine that runs
# nothing else:  bash benchmarks/quiet_bench.sh OUT_DIR
# Every command's output is appended to OUT_DIR/<name>.txt between lines that give its start and
# end time, the load average and the CPU steal. The training row reads data/collect_route's store
# (README: `p2dbm collect ... --out data/collect_route` and `p2dbm dataset`); it is skipped without it.
set -u
out=${1:?usage: bash benchmarks/quiet_bench.sh OUT_DIR}
cd "$(dirname "$0")/.." && mkdir -p "$out"
jobs=(
  "transport|p2dbm bench transport"
  "planner_cpu30|python benchmarks/bench_planner.py --preset cpu --vehicles 30 --threads 2 --n 5 --naive-n 1"
  "train|python benchmarks/bench_train.py --data data/collect_route --steps 20 --rounds 3 --configs before,after --threads 2"
  "planner_paper30|python benchmarks/bench_planner.py --preset paper --vehicles 30 --threads 2 --n 2 --naive-n 0 --variant-scenes 1"
  "transport|p2dbm bench transport"
)
stamp() { echo "$(date -u +%H:%M:%S) load $(cut -d' ' -f1-3 /proc/loadavg) steal $(vmstat 1 2 | tail -1 | awk '{print $NF}')%"; }
for job in "${jobs[@]}"; do
  name=${job%%|*} cmd=${job#*|}
  if [[ $name == train && ! -d data/collect_route ]]; then echo "skipped $name: no data/collect_route" >&2; continue; fi
  { echo "== $(stamp) :: $cmd"; $cmd 2>&1; echo "== end $(stamp)"; } >> "$out/$name.txt"
done
echo done > "$out/DONE"
