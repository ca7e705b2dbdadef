#!/bin/bash
# Issue 8's figures, session 15 (AMD EPYC, 2 vCPUs), run when nothing else ran: bash results/speed/s15_idle/quiet_bench.sh
# (each file holds one block per run; data/collect_route: `p2dbm collect --planner autopilot,data_policy --variants
#  --seeds 2000- --samples 3000 --val-samples 300 --workers 2 --out data/collect_route` + `p2dbm dataset --data
#  data/collect_route --route-points 12 --route-stride 2`, 3,212 training samples)
cd "$(dirname "$0")/../../.."
O=results/speed/s15_idle
run(){ n=$1; shift; echo "== $(date -u +%H:%M:%S) load $(cut -d' ' -f1-3 /proc/loadavg) steal $(vmstat 1 2 | tail -1 | awk '{print $NF}')% :: $*" >> $O/$n.txt; "$@" >> $O/$n.txt 2>&1; echo "== end $(date -u +%H:%M:%S) load $(cut -d' ' -f1-3 /proc/loadavg)" >> $O/$n.txt; }
run transport p2dbm bench transport
run planner_cpu30 python benchmarks/bench_planner.py --preset cpu --vehicles 30 --threads 2 --n 5 --naive-n 1
run train python benchmarks/bench_train.py --data data/collect_route --steps 20 --rounds 3 --configs before,after --threads 2
run planner_paper30 python benchmarks/bench_planner.py --preset paper --vehicles 30 --threads 2 --n 2 --naive-n 0 --variant-scenes 1
run transport p2dbm bench transport
echo done > $O/DONE
