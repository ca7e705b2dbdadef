"""`p2dbm run --realtime`: the held plan re-expressed between answers (pure), and a wall-clock
episode with a planner slower than a tick (real SUMO)."""
import math
import threading
import time

import numpy as np
import pytest

from bridge.episode import EpisodeConfig, run_episode
from bridge.realtime import held_target
from fixtures.scenes import make_episode
from planner_service import planners
from planner_service.wire import Target


def _at(scene, seq, x, y, yaw):
    s = make_episode(0, n_scenes=1)[0]
    s.seq = seq
    s.ego_world = np.array([x, y, yaw, 10.0])
    return s


def test_held_plan_is_re_expressed_in_the_current_ego_frame():
    """A plan straight ahead at 10 m/s from a world pose heading north-east, answered for seq 0
    and applied at seq 3 (0.3 s later) with the ego moved 3 m along it: the waypoint 0.5 s
    ahead of now is 5 m straight ahead of the ego, the rest of the plan behind it lies ahead."""
    yaw = math.pi / 4
    planned = _at(None, 0, 100.0, 50.0, yaw)
    plan = np.array([[5.0 * (i + 1), 0.0, 0.0, 10.0] for i in range(8)], np.float32)  # 0.5 s apart
    t = Target(planned.run_id, 0, 5.0, 0.0, 0.0, 10.0, plan=plan)
    now = _at(None, 3, 100.0 + 3 * math.cos(yaw), 50.0 + 3 * math.sin(yaw), yaw)
    h = held_target(t, planned, now)
    assert h.seq == 3
    assert h.x_m == pytest.approx(5.0, abs=1e-6) and h.y_m == pytest.approx(0.0, abs=1e-6)
    assert h.yaw_rad == pytest.approx(0.0, abs=1e-9) and h.speed_mps == pytest.approx(10.0)
    np.testing.assert_allclose(h.plan[:, 0], plan[:, 0] - 3.0, atol=1e-5)


def test_held_plan_turns_with_the_ego():
    """The ego turned by 90 degrees since planning (without moving): a point ahead of the old
    heading is now on its right. It has not moved along the held waypoint's path, so the
    waypoint is still 0.5 s ahead of it: exactly the held waypoint."""
    planned = _at(None, 0, 0.0, 0.0, 0.0)
    t = Target(planned.run_id, 0, 5.0, 0.0, 0.0, 10.0)  # no plan: the waypoint is held
    now = _at(None, 1, 0.0, 0.0, math.pi / 2)
    h = held_target(t, planned, now)
    assert h.x_m == pytest.approx(0.0, abs=1e-6) and h.y_m == pytest.approx(-5.0, abs=1e-6)


class _TicksBehind:
    """The autopilot, answering LAG ticks after it was given a scene: once the episode has shown
    the scene LAG ticks after the newest one it had seen (the first scene, which realtime waits
    for, at once; the last tick releases all):
    slower than the clock by construction, however fast or loaded the machine. Lockstep would
    stall on it until PATIENCE_S (counted in `stalls`). Also the episode's hook (on_scene)."""

    LAG, LAST, PATIENCE_S = 3, 29, 30.0

    def __init__(self):
        self.inner = planners.make("autopilot")
        self.seen, self.stalls, self.first = -1, 0, True
        self._cv = threading.Condition()

    def reset(self, run_id, seed):
        self.inner.reset(run_id, seed)

    def on_scene(self, scene):
        with self._cv:
            self.seen = scene.seq
            self._cv.notify_all()

    def plan(self, scene):
        if not self.first:
            with self._cv:
                tick = min(self.seen + self.LAG, self.LAST)
                self.stalls += not self._cv.wait_for(lambda: self.seen >= tick, timeout=self.PATIENCE_S)
        self.first = False
        return self.inner.plan(scene)


class _Clock:
    """Wall time of every tick's scene."""

    def __init__(self):
        self.t = []

    def on_scene(self, scene):
        self.t.append(time.perf_counter())


@pytest.mark.integration
def test_realtime_episode_keeps_the_wall_clock_and_records_plan_ages():
    """A planner LAG ticks behind: the episode goes on without it (it never stalls), at the wall
    clock's pace, applying held plans LAG or more ticks old."""
    slow, clock = _TicksBehind(), _Clock()
    r = run_episode(EpisodeConfig("onramp_short", 0, "slow", time_limit_s=3.0, realtime=True), slow, [slow, clock])
    rt = r.wall.planner_stats["realtime"]
    assert r.ticks == 30 and rt["ticks"] == 30
    assert slow.stalls == 0  # never waited for the planner's answer to its own scene
    # the pace: one tick per 0.1 s of wall time at least (a lower bound: load only lengthens it)
    assert clock.t[-1] - clock.t[1] >= 2.8 - 0.05
    assert 6 <= rt["answers"] <= 15  # one answer per LAG ticks or a little more (the newest scene each time)
    assert rt["misses"] >= 30 - rt["answers"] - 1  # ticks without an answer for their own scene
    assert rt["plan_age_s_p50"] >= 0.1 and rt["plan_age_s_max"] >= 0.2
    assert r.config["episode"]["realtime"] is True
    assert r.distance_m > 1.0  # driven by held plans


@pytest.mark.integration
def test_lockstep_episode_json_has_no_realtime_keys():
    r = run_episode(EpisodeConfig("onramp_short", 0, "autopilot", time_limit_s=1.0), planners.make("autopilot"))
    assert not any(k.startswith("realtime") for k in r.config["episode"]) and "realtime" not in r.wall.planner_stats
