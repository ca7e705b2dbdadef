"""The receding horizon around a search: replan every `replan_every` ticks; in between, the
held plan's point 0.5 s ahead of now, re-expressed in the current ego frame (the ego's world
pose is used for this bookkeeping only; the model never sees it)."""
from __future__ import annotations

import abc
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planner_service.planners.base import Planner
from planner_service.planners.search.selection import SearchTrace
from planner_service.wire import Scene, Target


@dataclass
class Held:
    """A plan held between replans, in the world frame, from the ego at planning time."""

    seq: int
    world_xy: np.ndarray  # [H+1, 2] metres
    world_yaw: np.ndarray  # [H+1] radians
    speed: np.ndarray  # [H+1] m/s
    target: Target
    values: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))


class RecedingHorizon(Planner):
    """plan(scene): `search` every cfg.replan_every ticks, the held plan in between. A subclass
    sets cfg (with replan_every), step_s (the plan's step, seconds), _torch and search()."""

    cfg: Any
    step_s: float
    _held: Held | None = None
    last_search: SearchTrace | None = None

    @abc.abstractmethod
    def search(self, scene: Scene) -> tuple[int, np.ndarray, np.ndarray]:
        """-> (the chosen candidate, values [C], the candidates' ego plans [C, L, 4]: metres,
        ego frame of the scene, x, y, yaw, speed at step_s, 2 step_s, ...)."""

    def reset(self, run_id: str, seed: int) -> None:
        self._gen = self._torch.Generator().manual_seed(int(seed))
        self._held = None
        self.last_search = None

    def plan(self, scene: Scene) -> Target:
        t0 = time.perf_counter()
        held = self._held
        if held is not None and scene.seq - held.seq < self.cfg.replan_every and scene.seq > held.seq:
            return self._follow(held, scene, t0)
        k, values, traj = self.search(scene)
        plan = traj[k]  # [T, 4] metres, ego frame: x, y, yaw, speed
        x, y, yaw, speed = (float(v) for v in plan[0])
        target = Target(scene.run_id, scene.seq, x, y, yaw, max(speed, 0.0), mode=k,
                        mode_values=values.astype(np.float32), plan=plan.astype(np.float32))
        ex, ey, eyaw = (float(v) for v in scene.ego_world[:3])
        c, s = math.cos(eyaw), math.sin(eyaw)
        pts = np.concatenate([[[0.0, 0.0]], plan[:, :2]])
        wxy = np.stack([ex + c * pts[:, 0] - s * pts[:, 1], ey + s * pts[:, 0] + c * pts[:, 1]], 1)
        self._held = Held(scene.seq, wxy, np.concatenate([[0.0], plan[:, 2]]) + eyaw,
                          np.concatenate([[scene.ego_speed_mps], plan[:, 3]]), target, values)
        target.compute_ms = (time.perf_counter() - t0) * 1e3
        return target

    def _follow(self, held: Held, scene: Scene, t0: float) -> Target:
        """Between replans: the held plan's point 0.5 s ahead of now, in the current ego frame."""
        el = (scene.seq - held.seq) * scene.dt_s + self.step_s
        ts = np.arange(len(held.world_xy)) * self.step_s
        wx, wy = np.interp(el, ts, held.world_xy[:, 0]), np.interp(el, ts, held.world_xy[:, 1])
        wyaw, v = np.interp(el, ts, np.unwrap(held.world_yaw)), np.interp(el, ts, held.speed)
        ex, ey, eyaw = (float(q) for q in scene.ego_world[:3])
        c, s = math.cos(eyaw), math.sin(eyaw)
        dx, dy = wx - ex, wy - ey
        yaw = (wyaw - eyaw + math.pi) % (2 * math.pi) - math.pi
        # the rest of the held plan, in the current ego frame
        px, py = held.world_xy[1:, 0] - ex, held.world_xy[1:, 1] - ey
        plan = np.stack([c * px + s * py, -s * px + c * py, held.world_yaw[1:] - eyaw, held.speed[1:]], 1)
        return Target(scene.run_id, scene.seq, c * dx + s * dy, -s * dx + c * dy, float(yaw), max(float(v), 0.0),
                      mode=held.target.mode, mode_values=held.values, plan=plan.astype(np.float32),
                      compute_ms=(time.perf_counter() - t0) * 1e3)
