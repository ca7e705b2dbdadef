"""P2DBMPlanner: the search's five steps on a loaded model, inside the receding horizon (mpc).

With `lane_modes` (ours), where the route leaves the ego's lane, steps 1-4 run a second time on
the scene with the ego's own lane as its route (the learned modes only, the same draws of the
others' modes), and step 5 chooses among both passes' candidates.
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from planner_service.planners.learned import load_variant
from planner_service.planners.route_proposals import own_lane_route
from planner_service.planners.search.candidates import Candidates, propose
from planner_service.planners.search.config import DEFAULT_CHECKPOINT, P2DBMConfig
from planner_service.planners.search.forecast import Forecast, forecast
from planner_service.planners.search.mpc import RecedingHorizon
from planner_service.planners.search.reuse import Halving, Warm, carry, shifted
from planner_service.planners.search.rollout import simulate
from planner_service.planners.search.scoring import score
from planner_service.planners.search.selection import SearchTrace, select
from planner_service.wire import Scene
from planner_service.world_model import Judge


class P2DBMPlanner(RecedingHorizon):
    name = "p2dbm"

    def __init__(self, checkpoint: str | Path | None = None, name: str = "p2dbm", **overrides: Any):
        """overrides: flat keys of the config's parts (P2DBMConfig.of), e.g. samples=8,
        rollout_chunk=16, follow_accels_mps2="1.5,3", lane_gap=True."""
        self.name = name
        self.cfg = P2DBMConfig.of(**overrides)
        self.reward = self.cfg.reward
        self.path, loaded = load_variant(checkpoint, DEFAULT_CHECKPOINT, "multimodal", "p2dbm")
        self.model, self.meta, self.sha256 = loaded.model, loaded.meta, loaded.sha256
        self._torch = torch
        self._gen = torch.Generator().manual_seed(0)
        self.step_s = self.model.fc.step_s
        self._warm: Warm | None = None  # warm_plan, warm_modes: what the last replan leaves for the next

    def reset(self, run_id: str, seed: int) -> None:
        super().reset(run_id, seed)
        self._warm = None

    def info(self) -> dict[str, Any]:
        return {"planner": self.name, "model": f"P2DBM {self.model.cfg.variant} K={self.model.cfg.modes}",
                "checkpoint": str(self.path), "checkpoint_sha256": self.sha256, "config": self.cfg.flat(),
                "git_commit": self.meta.get("git_commit", "")}

    def search(self, scene: Scene) -> tuple[int, np.ndarray, np.ndarray]:
        """One replan: -> (the chosen candidate, values [C] (mean discounted return per ego
        candidate), the candidates' ego trajectories [C, L, 4] (metres, ego frame: x, y, yaw,
        speed; L = max(T, the model's horizon)))."""
        cfg, scale = self.cfg, self.model.fc.scale_m
        with torch.inference_mode():
            judge = Judge.of(scene, scale, self.step_s, self.reward)
            passes = [(scene, cfg)]
            lane = self._lane_scene(scene) if cfg.lane_modes else None
            if lane is not None:  # the learned modes once more, with the ego's own lane as their route
                passes.append((lane, replace(cfg, proposals=False, learned_modes=True)))
            gen_state = self._gen.get_state()
            warm = self._usable_warm(scene)
            runs = []
            for i, (sc, c) in enumerate(passes):
                if i:  # the same draws of the others' modes: their modes do not read the route
                    self._gen.set_state(gen_state)
                runs.append(self._pass(sc, c, judge, warm, shift=i == 0))
            values = np.concatenate([r[3] for r in runs])
            plans = np.concatenate([r[1].plans for r in runs])
            best = int(np.argmax(values))  # 5.
            i, k = 0, best
            while k >= len(runs[i][3]):
                k, i = k - len(runs[i][3]), i + 1
            fc, cand, states, _ = runs[i]
            N = cand.samples
            xy = states[:, k * N:(k + 1) * N, :, :2].permute(1, 0, 2, 3) * scale  # [N, T, A, 2]
            if cfg.rollout.warm_plan or cfg.rollout.warm_modes:
                f0, c0 = runs[0][0].feats, runs[0][1]
                self._warm = Warm(scene.seq, np.asarray(scene.ego_world, np.float64).copy(), plans[best].copy(),
                                  f0["veh_ids"][0].numpy().copy(), c0.z[:c0.samples].numpy().copy())
        self.last_search = SearchTrace(scene.seq, plans, values, best, xy.numpy(), fc.feats["veh_mask"][0].numpy())
        return best, values, plans

    def _usable_warm(self, scene: Scene) -> Warm | None:
        """The last replan's Warm (warm_plan, warm_modes) where it is older than this scene by less than the plan."""
        w = self._warm
        if w is None:
            return None
        el = (scene.seq - w.seq) * scene.dt_s
        return w if 0 < el < self.cfg.plan_steps * self.step_s else None

    def _pass(self, scene: Scene, cfg: P2DBMConfig, judge: Judge, warm: Warm | None = None,
              shift: bool = True) -> tuple[Forecast, Candidates, Any, np.ndarray]:
        """Steps 1-4 on one scene -> (forecast, candidates, states [T, B, A, 7], values [C]).
        warm: the others' modes carried over (warm_modes), and with `shift` the previous plan
        as one more candidate (warm_plan)."""
        scale, step_s = self.model.fc.scale_m, self.step_s
        # replayed forecasts end at the model's horizon
        steps = cfg.plan_steps if cfg.others == "reactive" else min(cfg.plan_steps, self.model.fc.horizon)
        # only the ego attends to route tokens: without a learned ego mode in the rollouts
        # (proposals replay their own trajectory) re-selecting them changes nothing
        reselect = self.cfg.reselect_route and self.cfg.others == "reactive" and self.cfg.learned_modes
        fc = forecast(self.model, scene, reselect)  # 1.
        w = cfg.rollout
        length = max(cfg.plan_steps, fc.mean.shape[2])
        extra = shifted(warm, scene, length, step_s) if warm and shift and w.warm_plan else None
        carried = carry(warm, fc.feats["veh_ids"][0].numpy()) if warm and w.warm_modes else None
        cand = propose(fc, scene, cfg, scale, step_s, self._gen, extra=extra, carry=carried)  # 2.
        B = cand.z.shape[0]
        vmask, start = fc.feats["veh_mask"].expand(B, -1), fc.feats["veh"].expand(B, -1, -1)
        halver = (Halving(start, vmask, judge, cand.samples, cfg.worst_weight, cfg.rollout)
                  if cfg.rollout.halve_after else None)
        states = simulate(self.model, fc, cand, steps, cfg.others, step_s,
                          judge if cfg.rollout.prune_collided else None, cfg.rollout, halver)  # 3.
        returns = score(start, states, vmask, judge)  # 4.
        values = select(returns, cand.samples, cfg.worst_weight)[1]
        return fc, cand, states, values if halver is None else halver.values(values)

    def _lane_scene(self, scene: Scene) -> Scene | None:
        """The scene with the ego's own lane as its route (lane_modes), where the route leaves
        that lane within the plan's reach; None elsewhere."""
        v0 = scene.ego_speed_mps
        ahead = max(v0 * self.cfg.plan_steps * self.step_s, 20.0)
        rows = own_lane_route(scene.route[scene.route_mask], scene.road[scene.road_mask], ahead)
        return None if rows is None else _with_route_rows(scene, rows)


def _with_route_rows(scene: Scene, rows: np.ndarray) -> Scene:
    """A copy of the scene whose route is `rows` [n, 4] (cut to the scene's route capacity)."""
    n = min(len(rows), len(scene.route))
    route = np.zeros_like(scene.route)
    route[:n] = rows[:n]
    mask = np.zeros_like(scene.route_mask)
    mask[:n] = True
    return replace(scene, route=route, route_mask=mask)
