#!/bin/bash
cd /work/main
O=results/speed/quiet_s5
run(){ n=$1; shift; echo "== $(date -u +%H:%M:%S) load $(cut -d' ' -f1-3 /proc/loadavg) :: $*" >> $O/$n.txt; "$@" >> $O/$n.txt 2>&1; echo "== end $(date -u +%H:%M:%S) load $(cut -d' ' -f1-3 /proc/loadavg)" >> $O/$n.txt; }
run transport p2dbm bench transport
run planner_cpu30 python benchmarks/bench_planner.py --preset cpu --vehicles 30 --threads 2 --n 5 --naive-n 1
run train python benchmarks/bench_train.py --data data/collect_route --steps 5 --rounds 3 --configs before,after --threads 2
run planner_paper30 python benchmarks/bench_planner.py --preset paper --vehicles 30 --threads 2 --n 3 --naive-n 0 --no-variants
echo done > $O/DONE
