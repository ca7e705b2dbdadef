"""A stale plan held between answers (bridge/realtime.py held_target) and the deterministic
latency emulation of the lockstep loop (EpisodeConfig.latency_ticks, LatencyDrives).

The bug these tests pin down (results/speed/realtime.md): the held plan used to be indexed by
the time elapsed since its scene, so an ego that had driven faster than the stale plan (it
followed the previous plan meanwhile) was given a waypoint right beside or behind it, and pure
pursuit steered hard towards it; a plan-less target (the autopilot) was held as one world point
that the ego reached after 0.5 s and then circled. Both sent realtime episodes off the road."""
import math

import numpy as np
import pytest

from bridge.episode import EpisodeConfig, run_episode
from bridge.realtime import held_target, plan_time_at
from fixtures.scenes import make_episode
from planner_service import planners
from planner_service.wire import Target


def _at(seq, x, y, yaw, speed):
    s = make_episode(0, n_scenes=1)[0]
    s.seq = seq
    s.ego_world = np.array([x, y, yaw, speed])
    s.vehicles[0, 3] = speed
    return s


def test_stale_plan_is_followed_from_where_the_ego_is_on_it():
    """A plan straight ahead at 5 m/s, applied 0.5 s later to an ego that drove 10 m/s (5 m)
    and is 0.6 m left of it: the waypoint is 0.5 s of the plan ahead of the ego's place on it
    (7.5 m of the plan: 2.5 m ahead, 0.6 m right), not the plan's point at 1.0 s, which lies
    right beside the ego (x = 0) and would make pure pursuit steer 90 degrees."""
    planned = _at(0, 0.0, 0.0, 0.0, 5.0)
    plan = np.array([[2.5 * (i + 1), 0.0, 0.0, 5.0] for i in range(8)], np.float32)
    t = Target(planned.run_id, 0, 2.5, 0.0, 0.0, 5.0, plan=plan)
    now = _at(5, 5.0, 0.6, 0.0, 10.0)
    h = held_target(t, planned, now)
    assert h.x_m == pytest.approx(2.5, abs=1e-6) and h.y_m == pytest.approx(-0.6, abs=1e-6)
    assert h.speed_mps == pytest.approx(5.0)
    np.testing.assert_allclose(h.plan[:, 0], plan[:, 0] - 5.0, atol=1e-5)  # the rest: the whole plan, re-expressed


def test_stale_plan_on_schedule_is_unchanged():
    """An ego exactly on the plan's schedule gets the plan's point at elapsed + 0.5 s, as before."""
    planned = _at(0, 10.0, -3.0, 0.3, 8.0)
    plan = np.array([[4.0 * (i + 1) + 0.1 * i * i, 0.2 * i, 0.01 * i, 8.0 + 0.4 * i] for i in range(8)], np.float32)
    t = Target(planned.run_id, 0, *plan[0], plan=plan)
    c, s = math.cos(0.3), math.sin(0.3)
    # the ego at the plan's point of 0.7 s (between 0.5 and 1.0 s), heading along it
    px, py = np.interp(0.7, [0.5, 1.0], plan[:2, 0]), np.interp(0.7, [0.5, 1.0], plan[:2, 1])
    now = _at(7, 10.0 + c * px - s * py, -3.0 + s * px + c * py, 0.3, 9.0)
    h = held_target(t, planned, now)
    ex, ey = np.interp(1.2, [1.0, 1.5], plan[1:3, 0]) - px, np.interp(1.2, [1.0, 1.5], plan[1:3, 1]) - py
    assert h.x_m == pytest.approx(ex, abs=1e-4) and h.y_m == pytest.approx(ey, abs=1e-4)
    assert h.speed_mps == pytest.approx(np.interp(1.2, [1.0, 1.5], plan[1:3, 3]), abs=1e-5)


def test_plan_that_stands_still_advances_with_time():
    """A plan that waits 1 s at the ego's place and then drives: the ego standing there is
    placed on it by the time elapsed (all the waiting points are equally near)."""
    ts = np.arange(6) * 0.5
    wx = np.array([0.0, 0.0, 0.0, 1.0, 3.0, 6.0])
    assert plan_time_at(wx, np.zeros(6), ts, 0.0, 0.0, 0.7) == pytest.approx(0.7, abs=0.05)
    assert plan_time_at(wx, np.zeros(6), ts, 0.0, 0.0, 0.2) == pytest.approx(0.2, abs=0.05)


def test_plan_less_target_is_held_along_its_heading():
    """The autopilot answers a waypoint without a plan. Held 0.8 s later by an ego that has
    passed it, the waypoint continues along its heading at its speed: it stays ahead."""
    planned = _at(0, 0.0, 0.0, 0.0, 10.0)
    t = Target(planned.run_id, 0, 5.0, 0.0, 0.0, 10.0)  # 5 m ahead, 10 m/s
    now = _at(8, 8.0, 0.0, 0.0, 10.0)  # 3 m past the waypoint
    h = held_target(t, planned, now)
    assert h.x_m == pytest.approx(5.0, abs=1e-6) and h.y_m == pytest.approx(0.0, abs=1e-6)
    assert h.speed_mps == pytest.approx(10.0) and len(h.plan) == 0


@pytest.mark.integration
def test_latency_emulation_records_answers_and_ages_and_keeps_lockstep():
    """latency_ticks = 3: an answer every 3 ticks after the first, ages 0.3-0.5 s; the option
    appears in episode.json only when set, and the lockstep result is the same without it."""
    r = run_episode(EpisodeConfig("onramp_short", 0, "autopilot", time_limit_s=3.0, latency_ticks=3),
                    planners.make("autopilot"))
    lat = r.wall.planner_stats["latency"]
    assert r.ticks == 30 and lat["ticks"] == 30 and lat["latency_ticks"] == 3
    assert lat["answers"] == 1 + (30 - 1) // 3  # the first at once, then one per 3 ticks from tick 1
    assert lat["plan_age_s_p50"] == pytest.approx(0.4) and lat["plan_age_s_max"] == pytest.approx(0.5)
    assert r.config["episode"]["latency_ticks"] == 3
    a = run_episode(EpisodeConfig("onramp_short", 0, "autopilot", time_limit_s=3.0), planners.make("autopilot"))
    b = run_episode(EpisodeConfig("onramp_short", 0, "autopilot", time_limit_s=3.0, latency_ticks=0),
                    planners.make("autopilot"))
    assert "latency_ticks" not in a.config["episode"] and "latency" not in a.wall.planner_stats
    da, db = a.to_dict(), b.to_dict()
    da.pop("wall"), db.pop("wall")
    assert da == db


@pytest.mark.integration
def test_held_waypoint_keeps_the_ego_on_the_road():
    """Real SUMO: the autopilot with its answers 0.5 s late (latency_ticks = 5). With the held
    waypoint as one world point the ego reached it and circled: offroad at 4.0 s."""
    r = run_episode(EpisodeConfig("onramp_short", 0, "autopilot", time_limit_s=8.0, latency_ticks=5),
                    planners.make("autopilot"))
    assert r.outcome == "timeout", r.detail
    assert r.distance_m > 20.0
