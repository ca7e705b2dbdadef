import sys, numpy as np, torch
torch.set_num_threads(1)
from bridge.episode import EpisodeConfig, run_episode
from planner_service import planners
from planner_service.commands.forecast_eval import route_distance_m
scen, seed = sys.argv[1], int(sys.argv[2])
pl = planners.make("p2dbm", checkpoint="planner_service/checkpoints/cpu_multimodal_routeframe.pt", threads=1)
log = []
class W:
    def __init__(s, p): s.p = p
    def __getattr__(s, k): return getattr(s.p, k)
    def plan(s, sc):
        t = s.p.plan(sc)
        r = sc.route[sc.route_mask, :2].astype(float)
        plan = np.asarray(t.plan)
        fc = s.p.model.fc
        log.append((sc.seq, sc.ego_speed_mps, route_distance_m(np.zeros((1,2)), r)[0] if len(r) else -1,
                    route_distance_m(plan[:, :2], r).max() if len(r) else -1, int(sc.route_mask.sum()), t.mode, plan[-1,:2].round(1), plan[:,3].round(1)[[0,-1]]))
        return t
res = run_episode(EpisodeConfig(scen, seed, "p2dbm"), W(pl), [])
print(res.outcome if hasattr(res,'outcome') else res)
for l in log[::5] + log[-6:]: print(l)
