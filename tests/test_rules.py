import numpy as np
import pytest

from bridge.rules import OutcomeTracker, RuleConfig, ego_hits

DT = 0.1


def tick(tr, t, speed=5.0, goal=50.0, hits=(), lane=-1.0):
    return tr.update(t, DT, speed, goal, list(hits), lane)


def test_success_within_10_m():
    tr = OutcomeTracker(RuleConfig())
    assert tick(tr, 1.0, goal=10.5) is None
    assert tick(tr, 1.1, goal=9.9) == "success"


def test_crash_beats_success():
    tr = OutcomeTracker(RuleConfig())
    assert tick(tr, 1.0, goal=5.0, hits=["f0.3"]) == "crash"
    assert "f0.3" in tr.detail


def test_static_after_more_than_6_s():
    tr = OutcomeTracker(RuleConfig(static_limit_s=6.0))
    out = [tick(tr, k * DT, speed=0.2) for k in range(1, 61)]
    assert all(o is None for o in out)  # exactly 6 s is not yet 'more than 6 s'
    assert tick(tr, 6.1, speed=0.2) == "static"


def test_static_counter_resets_when_moving():
    tr = OutcomeTracker(RuleConfig(static_limit_s=6.0))
    for k in range(50):
        tick(tr, k * DT, speed=0.0)
    tick(tr, 5.0, speed=2.0)
    assert all(tick(tr, 5.0 + k * DT, speed=0.0) is None for k in range(1, 60))


def test_offroad_and_timeout():
    tr = OutcomeTracker(RuleConfig(offroad_margin_m=1.5))
    assert tick(tr, 1.0, lane=1.0) is None
    assert tick(tr, 1.1, lane=2.0) == "offroad"
    tr = OutcomeTracker(RuleConfig(time_limit_s=3.0))
    assert tick(tr, 2.9) is None
    assert tick(tr, 3.0) == "timeout"


def test_outcome_is_sticky():
    tr = OutcomeTracker(RuleConfig())
    tick(tr, 1.0, hits=["x"])
    assert tick(tr, 1.1, goal=1.0) == "crash"


def test_ego_hits_side_swipe():
    ego = np.array([0.0, 0.0, 0.0, 4.5, 1.8])
    others = np.array([[1.0, 1.6, 0.05, 4.5, 1.8], [10.0, 0.0, 0.0, 4.5, 1.8], [0.0, 3.5, 0.0, 4.5, 1.8]])
    assert list(ego_hits(ego, others)) == [0]


def test_config_validation():
    with pytest.raises(ValueError):
        RuleConfig(time_limit_s=0)


def test_collision_geometry_tells_rear_end_front_and_side():
    from bridge.rules import collision_geometry

    ego = np.array([10.0, 5.0, np.pi / 2, 8.0, 4.5, 1.8])  # heading north
    behind = np.array([10.0, 0.8, np.pi / 2, 12.0, 4.5, 1.8])
    g = collision_geometry(ego, behind)
    assert g["kind"] == "rear" and g["x_m"] == pytest.approx(-4.2) and abs(g["y_m"]) < 1e-9
    assert g["ego_speed_mps"] == 8.0 and g["other_speed_mps"] == 12.0 and g["rel_yaw_deg"] == 0.0
    assert collision_geometry(ego, np.array([10.0, 9.0, np.pi / 2, 2.0, 4.5, 1.8]))["kind"] == "front"
    left = collision_geometry(ego, np.array([8.3, 6.0, np.pi / 2 + 0.2, 9.0, 4.5, 1.8]))  # west of a northbound ego
    assert left["kind"] == "left" and left["y_m"] == pytest.approx(1.7) and left["rel_yaw_deg"] == pytest.approx(11.5)
    assert collision_geometry(ego, np.array([11.8, 4.0, np.pi / 2, 9.0, 4.5, 1.8]))["kind"] == "right"


def test_waiting_at_a_red_light_is_not_static_until_the_wait_limit():
    tr = OutcomeTracker(RuleConfig(static_limit_s=6.0, wait_limit_s=60.0, time_limit_s=100.0))
    assert all(tr.update(k * DT, DT, 0.0, 50.0, [], -1.0, waiting_for="red light 2 m ahead") is None
               for k in range(1, 601))  # 60 s at the light
    assert tr.update(60.1, DT, 0.0, 50.0, [], -1.0, waiting_for="red light 2 m ahead") == "static"
    assert "60.1 s in all" in tr.detail and "red light" in tr.detail  # a robot frozen at the light is still caught


def test_static_runs_once_the_way_ahead_is_free():
    tr = OutcomeTracker(RuleConfig(static_limit_s=6.0, time_limit_s=100.0))
    for k in range(1, 201):  # 20 s behind a standing car
        assert tr.update(k * DT, DT, 0.0, 50.0, [], -1.0, waiting_for="f1.2 standing 2 m ahead") is None
    out = [tr.update(20.0 + k * DT, DT, 0.0, 50.0, [], -1.0) for k in range(1, 62)]
    assert out[:60] == [None] * 60 and out[60] == "static"  # the leader left: 6 s to start
    assert tr.detail == "stood still for 6.1 s with the way ahead free"


def test_the_end_of_the_route_counts_as_success():
    tr = OutcomeTracker(RuleConfig())
    assert tr.update(1.0, DT, 5.0, 25.0, [], -1.0, route_end_m=10.5) is None
    assert tr.update(1.1, DT, 5.0, 24.0, [], -1.0, route_end_m=9.9) == "success"  # another lane, far from the goal
    assert "end of the route" in tr.detail


def test_waiting_reason_light_and_standing_road_users():
    from bridge.rules import waiting_reason

    ego = np.array([0.0, 0.0, 0.0, 0.0, 4.5, 1.8])  # x, y, yaw, speed, length, width; route along +x
    route = np.stack([np.arange(0.0, 60.0, 2.0), np.zeros(30)], 1)
    none = np.zeros((0, 6))
    assert waiting_reason(ego, route, none, [], (3.0, "r"), 20.0) == "red light 3 m ahead"
    assert waiting_reason(ego, route, none, [], (3.0, "y"), 20.0) == "yellow light 3 m ahead"
    assert waiting_reason(ego, route, none, [], (3.0, "G"), 20.0) == ""  # green: the way is free
    assert waiting_reason(ego, route, none, [], (35.0, "r"), 20.0) == ""  # too far to stand for
    assert waiting_reason(ego, route, none, [], None, 20.0) == ""
    queue = np.array([[8.0, 0.2, 0.0, 0.0, 4.5, 1.8]])  # 3.5 m ahead of the ego's front, standing
    assert waiting_reason(ego, route, queue, ["f3.1"], None, 20.0) == "f3.1 standing 4 m ahead"
    moving = queue.copy()
    moving[0, 3] = 5.0
    beside = queue.copy()
    beside[0, 1] = 3.5  # the next lane
    far = queue.copy()
    far[0, 0] = 30.0
    for other in (moving, beside, far):
        assert waiting_reason(ego, route, other, ["f3.1"], None, 20.0) == ""
    bend = np.stack([10 * np.sin(np.linspace(0, 1.5, 30)), 10 - 10 * np.cos(np.linspace(0, 1.5, 30))], 1)
    on_bend = np.array([[bend[8, 0], bend[8, 1], 0.8, 0.0, 4.5, 1.8]])  # the corridor follows the route
    assert waiting_reason(ego, bend, on_bend, ["p0"], None, 20.0).startswith("p0 standing")


def test_wait_limit_is_validated():
    with pytest.raises(ValueError):
        RuleConfig(static_limit_s=10.0, wait_limit_s=5.0)
