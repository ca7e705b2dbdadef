"""`p2dbm run --realtime`: the episode ticks on the wall clock, the planner plans as fast as it can.

Lockstep (the default) waits for the planner's answer to every scene, so a slow planner slows
the simulation down and never sees the cost of its own latency. In real time the bridge ticks
every dt_s of wall time; each tick it hands the planner its newest scene (a planner still busy
takes the newest one when it is done, older ones are dropped), waits for the answer to this
tick's scene at most `answer_wait_s` after the tick's start, and otherwise applies the freshest
answer it has: the held plan, re-expressed in the current ego frame at the time elapsed since
its scene (`held_target`). Recorded in episode.json (wall.planner_stats.realtime): ticks,
misses (ticks whose applied plan was made for an older scene), the age of the plan applied
(p50, p99, max, seconds), answers, and overruns (ticks that started late because the
simulation itself took longer than dt_s).

The result depends on the wall clock: episode.json of a realtime run is not reproducible.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import replace
from typing import Any

import numpy as np

from bridge.ego import EgoParams
from bridge.episode import _PlannerDrives
from planner_service.planners.base import PlannerUnavailable
from planner_service.wire import Scene, Target

PLAN_STEP_S = 0.5
"""Time between the points of Target.plan (the planners' 0.5 s step); point 0 is the ego."""


def held_target(target: Target, planned: Scene, now: Scene, lookahead_s: float = PLAN_STEP_S) -> Target:
    """The answer `target` to scene `planned`, re-expressed for the later scene `now`: the
    point of its plan `lookahead_s` ahead of now (now - planned elapsed), in now's ego frame,
    and the rest of the plan in that frame. Without a plan, its waypoint and speed are held."""
    px, py, pyaw = (float(v) for v in planned.ego_world[:3])
    nx, ny, nyaw = (float(v) for v in now.ego_world[:3])
    plan = np.asarray(target.plan, np.float64).reshape(-1, 4)
    pts = np.concatenate([[[0.0, 0.0, 0.0, planned.ego_speed_mps]], plan]) if len(plan) else \
        np.array([[0.0, 0.0, 0.0, planned.ego_speed_mps], [target.x_m, target.y_m, target.yaw_rad, target.speed_mps]])
    c, s = math.cos(pyaw), math.sin(pyaw)
    wx, wy = px + c * pts[:, 0] - s * pts[:, 1], py + s * pts[:, 0] + c * pts[:, 1]  # world frame
    wyaw = np.unwrap(pts[:, 2]) + pyaw
    el = (now.seq - planned.seq) * now.dt_s + lookahead_s
    ts = np.arange(len(pts)) * PLAN_STEP_S
    c, s = math.cos(nyaw), math.sin(nyaw)

    def local(x: Any, y: Any) -> tuple[Any, Any]:
        dx, dy = x - nx, y - ny
        return c * dx + s * dy, -s * dx + c * dy

    x, y = local(np.interp(el, ts, wx), np.interp(el, ts, wy))
    yaw = (np.interp(el, ts, wyaw) - nyaw + math.pi) % (2 * math.pi) - math.pi
    speed = max(float(np.interp(el, ts, pts[:, 3])), 0.0)
    rest = np.stack([*local(wx[1:], wy[1:]), wyaw[1:] - nyaw, pts[1:, 3]], 1) if len(plan) else np.zeros((0, 4))
    return replace(target, seq=now.seq, x_m=float(x), y_m=float(y), yaw_rad=float(yaw), speed_mps=speed,
                   plan=rest.astype(np.float32))


class RealtimeDrives(_PlannerDrives):
    """A planner drives at wall-clock pace (see the module docstring). The planner runs on one
    worker thread; `plan(scene)` is called once per tick by the episode and paces it."""

    def __init__(self, planner: Any, name: str, params: EgoParams, dt_s: float, answer_wait_s: float = 0.08):
        super().__init__(planner, name, params)
        self.dt_s, self.answer_wait_s = dt_s, answer_wait_s
        self._cv = threading.Condition()
        self._pending: Scene | None = None
        self._fresh: tuple[Scene, Target] | None = None  # the newest answer and its scene
        self._error: BaseException | None = None
        self._stop = False
        self._thread: threading.Thread | None = None
        self._t0: float | None = None
        self._next_tick = 0.0
        self.ticks = self.misses = self.answers = self.overruns = 0
        self.ages_s: list[float] = []

    def start(self, world: Any, pose: Any, run_id: str, seed: int) -> dict:
        info = super().start(world, pose, run_id, seed)
        self._thread = threading.Thread(target=self._work, name="realtime-planner", daemon=True)
        self._thread.start()
        return info

    def _work(self) -> None:
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._pending is not None or self._stop)
                if self._stop:
                    return
                scene, self._pending = self._pending, None
            try:
                target = self.planner.plan(scene)
            except BaseException as e:  # noqa: BLE001 - handed to the episode's thread
                with self._cv:
                    self._error = e
                    self._cv.notify_all()
                return
            with self._cv:
                self._fresh = (scene, target)
                self.answers += 1
                self._cv.notify_all()

    def plan(self, scene: Scene) -> Target:
        now = time.perf_counter()
        if self._t0 is None:
            self._t0 = now - scene.seq * self.dt_s
        tick_start = self._t0 + scene.seq * self.dt_s  # `act` of the tick before slept until then
        if now - tick_start > 0.5 * self.dt_s:
            self.overruns += 1
        self._next_tick = tick_start + self.dt_s
        first = self._fresh is None
        deadline = tick_start + self.answer_wait_s
        with self._cv:
            self._pending = scene  # replaces a scene the planner has not started
            self._cv.notify_all()
            answered = lambda: self._error is not None or (self._fresh is not None and self._fresh[0].seq == scene.seq)  # noqa: E731
            if first:  # nothing to hold yet: the first answer is waited for, and the clock starts then
                self._cv.wait_for(lambda: self._error is not None or self._fresh is not None)
                self._t0 = time.perf_counter() - scene.seq * self.dt_s
                self._next_tick = self._t0 + (scene.seq + 1) * self.dt_s
            else:
                self._cv.wait_for(answered, timeout=max(deadline - time.perf_counter(), 0.0))
            if self._error is not None:
                err = self._error
                raise err if isinstance(err, PlannerUnavailable) else PlannerUnavailable(f"planner failed: {err}")
            planned, target = self._fresh
        self.ticks += 1
        self.misses += planned.seq != scene.seq
        self.ages_s.append(round((scene.seq - planned.seq) * self.dt_s, 6))
        return target if planned.seq == scene.seq else held_target(target, planned, scene)

    def act(self, world: Any, target: Target, dt_s: float) -> None:
        super().act(world, target, dt_s)
        wait = self._next_tick - time.perf_counter()
        if wait > 0:  # the pace: one tick per dt_s of wall time
            time.sleep(wait)

    def close(self) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=30.0)  # a replan in flight finishes first

    def stats(self) -> dict[str, Any]:
        ages = np.asarray(self.ages_s) if self.ages_s else np.zeros(1)
        rt = {"ticks": self.ticks, "misses": self.misses, "answers": self.answers, "overruns": self.overruns,
              "plan_age_s_p50": float(np.percentile(ages, 50)), "plan_age_s_p99": float(np.percentile(ages, 99)),
              "plan_age_s_max": float(ages.max())}
        return {**super().stats(), "realtime": rt}
