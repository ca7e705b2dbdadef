"""The search planner (paper IV; reference 4) as a pipeline of parts, one module each:

  config.py      P2DBMConfig: the search's settings (nested: the proposal profiles, the rollout's
                 speed switches), built from the flat `--planner-kw` keys;
  forecast.py    1. forecast: the model's t = 0 pass (K modes per vehicle, P(z | x0));
  candidates.py  2. propose: the ego candidates, one source per family (the learned ego modes,
                 the route proposals, the follow profiles, lane keeping), and the others' modes
                 drawn once for every candidate (common random numbers);
  rollout.py     3. simulate: how the others move (reactive / open loop / constant velocity),
                 with the exact speed switches and the approximations;
  scoring.py     4. score: the discounted reward of every rollout (planner_service.world_model);
  selection.py   5. select: the candidate with the best value; the trace for pictures;
  reuse.py       opt-in: the previous replan's plan and sampled modes reused (warm_plan,
                 warm_modes), and successive halving of the candidates (halve_after);
  mpc.py         the receding horizon around a search: replan every `replan_every` ticks,
                 hold and re-express the plan in between;
  planner.py     P2DBMPlanner: the five steps, once per pass (lane_modes adds a second).
The registered planners are named presets of these parts (planners/p2dbm.py). torch is
imported by forecast, candidates, rollout, scoring and planner only, when a planner is built.
"""
