"""One il episode traced every 10 ticks: seq, ego speed, target x and speed, the plan's 4 s progress, its
speeds at 1 s and 4 s, the chosen mode.    python results/expert_iteration/il_trace.py SCENARIO SEED CKPT"""
import sys, numpy as np, torch
torch.set_num_threads(1)
from bridge.episode import EpisodeConfig, run_episode
from planner_service import planners
from sumo_scenarios import variants
scen, seed, ck = sys.argv[1], int(sys.argv[2]), sys.argv[3]
class Obs:
    def __init__(s): s.rows=[]
    def on_start(s,*a): pass
    def on_scene(s, sc): pass
    def on_target(s, sc, t):
        if sc.seq % 10 == 0: s.rows.append((sc.seq, sc.ego_speed_mps, t.x_m, t.speed_mps, t.plan[-1,0], t.plan[1,3], t.plan[-1,3], t.mode))
    def on_end(s, r): pass
o=Obs()
r = run_episode(EpisodeConfig(scen, seed, "il"), planners.make("il", checkpoint=ck), [o], scenario=variants.load(scen, ""))
print(r.outcome)
for row in o.rows[:40]: print(" ".join(f"{v:7.2f}" if isinstance(v,float) else str(v) for v in row))
