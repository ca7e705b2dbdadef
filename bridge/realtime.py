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
from bridge.drivers import PlannerDrives
from planner_service.planners.base import PlannerUnavailable
from planner_service.wire import Scene, Target

PLAN_STEP_S = 0.5
"""Time between the points of Target.plan (the planners' 0.5 s step); point 0 is the ego."""


HOLD_EXTEND_S = 2.0
"""Beyond its last point a held plan (or a plan-less waypoint) continues this long along its
last heading at its last speed."""


def held_target(target: Target, planned: Scene, now: Scene, lookahead_s: float = PLAN_STEP_S,
                from_progress: bool = True) -> Target:
    """The answer `target` to scene `planned`, re-expressed for the later scene `now`: a point
    of its plan in now's ego frame as the waypoint, its speed there as the target speed, and
    the rest of the plan in that frame.

    Which point: `lookahead_s` after the moment of the plan at which the ego is now, i.e. the
    ego's projection on the plan's path (`plan_time_at`; the time elapsed since `planned` only
    decides between equally near points, e.g. of a plan that waits). The ego that follows a
    stale plan has driven the previous plan meanwhile, faster or slower than this one: the
    plan's point at elapsed + lookahead_s would then lie beside or behind it, and pure pursuit
    towards it steers hard (what sent realtime episodes off the road; docs/experiments/realtime-offroad.md).
    On the plan's schedule both are the same point. `from_progress=False` gives that old
    time-indexed point (for comparisons only). Without a plan, the waypoint is held: 0.5 s from
    the planned ego, and beyond it along its heading at its speed (it no longer stops at the
    waypoint for the ego to reach and circle)."""
    px, py, pyaw = (float(v) for v in planned.ego_world[:3])
    nx, ny, nyaw = (float(v) for v in now.ego_world[:3])
    plan = np.asarray(target.plan, np.float64).reshape(-1, 4)
    pts = np.concatenate([[[0.0, 0.0, 0.0, planned.ego_speed_mps]], plan]) if len(plan) else \
        np.array([[0.0, 0.0, 0.0, planned.ego_speed_mps], [target.x_m, target.y_m, target.yaw_rad, target.speed_mps]])
    ts = np.arange(len(pts)) * PLAN_STEP_S
    lx, ly, lyaw, lv = pts[-1]
    reach = max(lv, 0.0) * HOLD_EXTEND_S
    ext = np.array([[lx + reach * math.cos(lyaw), ly + reach * math.sin(lyaw), lyaw, lv]])
    ts_ext, pts_ext = np.append(ts, ts[-1] + HOLD_EXTEND_S), np.concatenate([pts, ext])
    c, s = math.cos(pyaw), math.sin(pyaw)
    wx, wy = px + c * pts_ext[:, 0] - s * pts_ext[:, 1], py + s * pts_ext[:, 0] + c * pts_ext[:, 1]  # world frame
    wyaw = np.unwrap(pts_ext[:, 2]) + pyaw
    age = (now.seq - planned.seq) * now.dt_s
    el = (plan_time_at(wx, wy, ts_ext, nx, ny, age) if from_progress else age) + lookahead_s
    c, s = math.cos(nyaw), math.sin(nyaw)

    def local(x: Any, y: Any) -> tuple[Any, Any]:
        dx, dy = x - nx, y - ny
        return c * dx + s * dy, -s * dx + c * dy

    x, y = local(np.interp(el, ts_ext, wx), np.interp(el, ts_ext, wy))
    yaw = (np.interp(el, ts_ext, wyaw) - nyaw + math.pi) % (2 * math.pi) - math.pi
    speed = max(float(np.interp(el, ts_ext, pts_ext[:, 3])), 0.0)
    n = len(pts)
    rest = np.stack([*local(wx[1:n], wy[1:n]), wyaw[1:n] - nyaw, pts[1:, 3]], 1) if len(plan) else np.zeros((0, 4))
    return replace(target, seq=now.seq, x_m=float(x), y_m=float(y), yaw_rad=float(yaw), speed_mps=speed,
                   plan=rest.astype(np.float32))


def plan_time_at(wx: np.ndarray, wy: np.ndarray, ts: np.ndarray, x: float, y: float, age_s: float,
                 tie_m: float = 0.05) -> float:
    """The time at which the plan (world points wx, wy at times ts) passes nearest to (x, y):
    the ego's projection on the plan's polyline. Segments within tie_m of the nearest (a plan
    that stands still, or one that waits and then drives) are decided by their time's
    closeness to age_s; on a segment shorter than 1 mm every time is as near."""
    ax, ay, bx, by = wx[:-1], wy[:-1], wx[1:], wy[1:]
    dx, dy = bx - ax, by - ay
    l2 = dx * dx + dy * dy
    f = np.clip(np.where(l2 > 1e-12, ((x - ax) * dx + (y - ay) * dy) / np.maximum(l2, 1e-12), 0.0), 0.0, 1.0)
    dist = np.hypot(ax + f * dx - x, ay + f * dy - y)
    t = np.where(l2 > 1e-6, ts[:-1] + f * (ts[1:] - ts[:-1]), np.clip(age_s, ts[:-1], ts[1:]))  # standing: any time
    near = dist <= dist.min() + tie_m
    return float(t[near][np.argmin(np.abs(t[near] - age_s))])


HOLD_FROM_PROGRESS = True
"""held_target's from_progress for the drivers below; False only to compare with the old
time-indexed hold (benchmarks/bench_realtime.py --time-indexed)."""


class _AgeStats:
    """The counters of a driver that applies the freshest answer (realtime and its emulation)."""

    ticks = misses = answers = 0
    ages_s: list[float]

    def _applied(self, planned: Scene, target: Target, scene: Scene) -> Target:
        """Count this tick and return what it applies: `target` itself when it answers this
        tick's scene, else the held plan re-expressed for it (held_target)."""
        self.ticks += 1
        self.misses += planned.seq != scene.seq
        self.ages_s.append(round((scene.seq - planned.seq) * scene.dt_s, 6))
        return target if planned.seq == scene.seq else held_target(target, planned, scene, from_progress=HOLD_FROM_PROGRESS)

    def _age_stats(self) -> dict[str, Any]:
        ages = np.asarray(self.ages_s) if self.ages_s else np.zeros(1)
        return {"ticks": self.ticks, "misses": self.misses, "answers": self.answers,
                "plan_age_s_p50": float(np.percentile(ages, 50)), "plan_age_s_p99": float(np.percentile(ages, 99)),
                "plan_age_s_max": float(ages.max())}


class LatencyDrives(_AgeStats, PlannerDrives):
    """Lockstep with an emulated planner latency of `latency_ticks` = d ticks (deterministic;
    EpisodeConfig.latency_ticks): what `RealtimeDrives` does with a planner that needs d ticks
    per answer, without the wall clock. The first scene's answer is applied at once (realtime
    waits for it); from then on the planner is given the scene of tick t only when it is idle,
    and its answer is first applied at tick t + d, the held plan re-expressed by the same
    `held_target` in between. So answers come every d ticks and the plan applied is d to
    2d - 1 ticks old, as in realtime. Recorded in wall.planner_stats.latency (realtime's
    counters, without overruns)."""

    def __init__(self, planner: Any, name: str, params: EgoParams, latency_ticks: int):
        if latency_ticks < 1:
            raise ValueError("latency_ticks must be >= 1")
        super().__init__(planner, name, params)
        self.latency_ticks = int(latency_ticks)
        self._fresh: tuple[Scene, Target] | None = None
        self._flight: tuple[int, Scene, Target] | None = None  # (the tick it is ready at, scene, answer)
        self.ages_s = []

    def plan(self, scene: Scene) -> Target:
        if self._flight is not None and scene.seq >= self._flight[0]:
            self._fresh, self._flight = self._flight[1:], None
            self.answers += 1
        if self._fresh is None:  # the first answer is waited for
            self._fresh = (scene, self.planner.plan(scene))
            self.answers += 1
        elif self._flight is None:  # idle: plans this scene, ready d ticks later
            self._flight = (scene.seq + self.latency_ticks, scene, self.planner.plan(scene))
        return self._applied(*self._fresh, scene)

    def stats(self) -> dict[str, Any]:
        return {**super().stats(), "latency": {"latency_ticks": self.latency_ticks, **self._age_stats()}}


class RealtimeDrives(_AgeStats, PlannerDrives):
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
        self.overruns = 0
        self.ages_s = []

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
        return self._applied(planned, target, scene)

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
        age = self._age_stats()
        rt = {k: age[k] for k in ("ticks", "misses", "answers")}
        rt = {**rt, "overruns": self.overruns, **{k: v for k, v in age.items() if k not in rt}}
        return {**super().stats(), "realtime": rt}
