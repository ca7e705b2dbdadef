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
