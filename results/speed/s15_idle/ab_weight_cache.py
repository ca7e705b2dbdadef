"""A/B in one process: the attention's merged-weight cache (attention.RelPoseCrossAttention._cached) on
and off, the fastest search configuration on the 8 recorded 30-vehicle scenes x 2, interleaved, 1 thread,
process CPU time; and whether decisions and values are identical.

    python results/speed/s15_idle/ab_weight_cache.py
"""
import sys, time
from pathlib import Path; sys.path.insert(0, str(Path(__file__).resolve().parents[3] / 'benchmarks')); sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
from planner_service.planners import set_torch_threads
set_torch_threads(1)
import torch, numpy as np
torch.set_num_threads(1)
import bench_replan
from planner_service import planners
from planner_service.model import attention
scenes = bench_replan.scenes_for(30)
p = planners.make("p2dbm", samples=8, plan_steps=8, rollout_chunk=16, reach_margin_m=10.0, freeze_far=True)
real = attention.RelPoseCrossAttention._cached
nocache = lambda self, name, make: make()
t = {"cache": [], "none": []}
dec = {"cache": [], "none": []}
for r in range(2):
    for s in scenes:
        for k in ("cache", "none"):
            attention.RelPoseCrossAttention._cached = real if k == "cache" else nocache
            p.reset("b", 0); c = time.process_time(); kk, v, _ = p.search(s); t[k].append(time.process_time() - c); dec[k].append((kk, v))
print({k: round(np.median(v) * 1e3) for k, v in t.items()}, "ratio", np.median(t["none"]) / np.median(t["cache"]))
print("identical", all(a[0] == b[0] and np.array_equal(a[1], b[1]) for a, b in zip(dec["cache"], dec["none"])))
