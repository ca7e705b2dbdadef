"""Route-anchored proposals and the lane tracer (numpy, no SUMO)."""
from dataclasses import replace

import numpy as np
import pytest

from planner_service import kinematics as kin
from planner_service.planners.route_proposals import (ProposalConfig, Tracker, leaves_lane, own_lane_route,
                                                      route_proposals, trace_lane, track_path)


def two_lanes():
    """Road points every 4 m of a straight two-lane road along +x (lanes at y = 0 and 3.5)."""
    xs = np.arange(-40.0, 120.0, 4.0)
    rows = []
    for y in (0.0, 3.5):
        for x in xs:
            rows.append((x, y, 0.0, 3.5, 0.0, 1.0, 1.0, 13.9))
    return np.asarray(rows)


def test_proposals_follow_the_route_with_their_speed_profiles():
    route = np.stack([np.arange(0.0, 100.0, 2.0), np.zeros(50)], 1)
    p = route_proposals(route, 10.0, 13.9, 8, 0.5, ProposalConfig((-7.0, 0.0, 3.0), (0.0,)))
    assert p.shape == (3, 8, 4)
    assert np.allclose(p[..., 1], 0.0, atol=1e-6) and np.allclose(p[..., 2], 0.0, atol=1e-6)
    brake, keep, accel = p
    assert brake[-1, 3] == 0.0 and abs(brake[-1, 0] - 10.0 ** 2 / (2 * 7.0)) < 0.2  # stops in v^2 / 2a
    assert np.allclose(keep[:, 0], 10.0 * 0.5 * np.arange(1, 9), atol=1e-6)
    assert accel[:, 3].max() <= 13.9 + 1e-9  # never above the limit


def test_a_lateral_offset_is_reached_while_rolling():
    route = np.stack([np.arange(0.0, 100.0, 2.0), np.zeros(50)], 1)
    p = route_proposals(route, 10.0, 13.9, 8, 0.5, ProposalConfig((0.0,), (3.5,)))[0]
    assert abs(p[0, 1]) < 1.0 and abs(p[-1, 1] - 3.5) < 1e-6  # smooth, then on the offset
    still = route_proposals(route, 0.0, 13.9, 8, 0.5, ProposalConfig((0.0,), (3.5,)))[0]
    assert np.allclose(still[:, :3], 0.0, atol=1e-6)  # no sideways motion at standstill


def test_tracked_proposals_are_drivable_where_the_route_jumps_sideways():
    # an on-ramp's lane connection: 5.3 m sideways within 4 m, as route_polyline gives it
    route = np.array([[x, 0.0] for x in range(-2, 10, 2)] + [[11, 2.0], [12, 4.0], [13, 5.3]]
                     + [[x, 5.3] for x in range(15, 80, 2)], float)
    tr = Tracker()
    raw = route_proposals(route, 12.5, 22.0, 8, 0.5, ProposalConfig((0.0,), (0.0,)))[0]
    driven = route_proposals(route, 12.5, 22.0, 8, 0.5, ProposalConfig((0.0,), (0.0,), track=tr))[0]
    assert np.abs(raw[:, 2]).max() > 1.0  # the geometric path swerves by more than 57 degrees
    # a car at 12.5 m/s turns at most v / wheelbase * tan(max steer) per second
    yaw_rate = np.abs(np.diff(np.concatenate([[0.0], driven[:, 2]]))) / 0.5
    assert yaw_rate.max() <= 12.5 / tr.wheelbase_m * np.tan(tr.max_steer_rad) + 1e-6
    assert np.abs(driven[:, 2]).max() < 0.6
    assert abs(driven[-1, 1] - 5.3) < 0.1 and np.allclose(driven[:, 3], raw[:, 3])  # it gets there, same speeds
    # on a straight route the driven proposal is the route itself
    line = np.stack([np.arange(0.0, 100.0, 2.0), np.zeros(50)], 1)
    a = route_proposals(line, 10.0, 13.9, 8, 0.5, ProposalConfig((-4.0, 0.0, 3.0), (0.0,)))
    b = route_proposals(line, 10.0, 13.9, 8, 0.5, ProposalConfig((-4.0, 0.0, 3.0), (0.0,), track=tr))
    assert np.allclose(a, b, atol=1e-6)


def test_the_ego_lane_is_traced_and_a_lane_change_is_seen():
    road = two_lanes()
    lane, _ = trace_lane(road)
    assert len(lane) > 10 and np.allclose(lane[:, 1], 0.0) and lane[-1, 0] >= 75.0
    ahead = np.arange(0.0, 100.0, 2.0)
    stay = np.stack([ahead, np.zeros_like(ahead)], 1)
    change = np.stack([ahead, np.clip((ahead - 10.0) / 20.0, 0, 1) * 3.5], 1)
    assert not leaves_lane(stay, lane, 40.0)
    assert leaves_lane(change, lane, 40.0)
    assert len(trace_lane(road + np.array([0.0, 10.0, 0, 0, 0, 0, 0, 0]))[0]) == 0  # no lane under the ego


def test_own_lane_route_is_the_traced_lane_where_the_route_leaves_it():
    road = two_lanes()
    ahead = np.arange(0.0, 100.0, 2.0)
    width = np.full_like(ahead, 3.5)
    change = np.stack([ahead, np.clip(ahead / 30.0, 0, 1) * 3.5, np.zeros_like(ahead), width], 1)
    rows = own_lane_route(change, road, 20.0)
    assert rows is not None and rows.shape[1] == 4 and rows[-1, 0] >= 75.0
    assert np.allclose(rows[:, 1], 0.0) and np.allclose(rows[:, 2], 0.0) and np.allclose(rows[:, 3], 3.5)
    assert np.allclose(np.diff(rows[:, 0]), 2.0)  # the route's spacing
    stay = np.stack([ahead, np.zeros_like(ahead), np.zeros_like(ahead), width], 1)
    assert own_lane_route(stay, road, 20.0) is None
    assert own_lane_route(change, road + np.array([0.0, 10.0, 0, 0, 0, 0, 0, 0]), 20.0) is None  # no lane
    assert own_lane_route(change, road[road[:, 0] < 30.0], 40.0) is None  # the lane ends within the reach
    accel_lane = road[road[:, 0] < 64.0]  # 60 m of lane left: kept at 20 m of reach, not at 40 m (twice it)
    assert own_lane_route(change, accel_lane, 20.0) is not None and own_lane_route(change, accel_lane, 40.0) is None
    junction = road.copy()
    junction[junction[:, 0] > 50.0, 4] = 1.0  # the lane enters a junction 50 m ahead
    assert own_lane_route(change, junction, 20.0) is None


def test_the_tracker_drives_like_the_bridge_ego():
    # one car for both: the bridge's ego and the planner's tracker take their limits and
    # steering gains from planner_service.kinematics ...
    from bridge.ego import EgoParams, EgoState, PIDStage, step_bicycle

    p, tr = EgoParams(), Tracker()
    shared = (kin.WHEELBASE_M, kin.REAR_AXLE_TO_CENTRE_M, kin.MAX_STEER_RAD, kin.MAX_STEER_RATE_RADPS,
              kin.PLAN_LOOKAHEAD_S, kin.MIN_LOOKAHEAD_M, kin.HEADING_KP, kin.HEADING_KI, kin.HEADING_KD)
    assert (p.wheelbase_m, p.rear_axle_to_centre_m, p.max_steer_rad, p.max_steer_rate_radps, p.plan_lookahead_s,
            p.min_lookahead_m, p.steer_kp, p.steer_ki, p.steer_kd) == shared
    assert (tr.wheelbase_m, tr.rear_axle_to_centre_m, tr.max_steer_rad, tr.max_steer_rate_radps, tr.lookahead_s,
            tr.min_lookahead_m, tr.heading_kp, tr.heading_ki, tr.heading_kd) == shared
    assert tr.heading_gain == kin.HEADING_GAIN
    # ... and the tracker drives a path as the bridge's own PID stage and bicycle do, aimed at
    # the same point of the path every step: a lane change of 3.5 m in 4 m at 12 m/s (the
    # wheel hits its rate limit), speed constant (the tracker follows the path's speeds)
    dt_s, v0 = 0.1, 12.0
    t = np.arange(1, 91) * dt_s
    x = v0 * t
    u = np.clip((x - 10.0) / 4.0, 0.0, 1.0)
    xy = np.stack([x, 3.5 * u * u * (3.0 - 2.0 * u)], 1)
    heading = np.arctan2(np.gradient(xy[:, 1]), np.gradient(xy[:, 0]))
    want_xy, want_yaw = track_path(xy, heading, np.full(len(t), v0), v0, dt_s, 80, tr)
    pid, s, driven = PIDStage(p), EgoState(0.0, 0.0, 0.0, v0), []
    n_la = int(round(tr.lookahead_s / dt_s))
    for k in range(80):
        i = min(k + n_la - 1, len(xy) - 1)
        c, sn = np.cos(s.yaw_rad), np.sin(s.yaw_rad)
        dx, dy = xy[i, 0] - s.x_m, xy[i, 1] - s.y_m
        _, steer = pid.control(s, c * dx + sn * dy, -sn * dx + c * dy, heading[i] - s.yaw_rad, v0, dt_s, has_plan=True)
        s = step_bicycle(s, 0.0, steer, dt_s, p)
        driven.append((s.x_m, s.y_m, s.yaw_rad, s.steer_rad))
    driven = np.asarray(driven)
    assert np.abs(np.diff(driven[:, 3], prepend=0.0)).max() == pytest.approx(p.max_steer_rate_radps * dt_s)
    assert abs(driven[-1, 1] - 3.5) < 0.01  # it changed lanes
    np.testing.assert_allclose(driven[:, :2], want_xy, rtol=0, atol=1e-9)
    np.testing.assert_allclose(driven[:, 2], want_yaw, rtol=0, atol=1e-9)  # the ego's yaw is wrapped, here within +-pi


def test_the_lane_trace_reports_a_junction_ahead():
    road = two_lanes()
    lane, at_junction = trace_lane(road)
    assert len(lane) > 2 and not at_junction
    road = road.copy()
    road[(road[:, 0] > 30.0), 4] = 1.0  # the road is a junction from x = 30 m on
    lane, at_junction = trace_lane(road)
    assert at_junction and lane[-1, 0] < 30.0


def test_curve_speed_cap_slows_for_a_bend_and_not_for_a_lane_change_jump():
    """curve_lat_accel_mps2 = 3: a half circle of radius 15 m from 40 m ahead caps the speed at
    sqrt(3 x 15) = 6.7 m/s, braking at 3 m/s^2 from where that is needed (13.9 m/s is kept for
    the first 1.5 s, then every step is slower); a route whose lanes connect with a 5 m
    sideways jump within 2 m (the on-ramps) keeps its speed; off, nothing changes."""
    import numpy as np

    from planner_service.planners.route_proposals import ProposalConfig, curve_speed_cap, route_proposals, _polyline

    xs = np.arange(0.0, 40.0, 2.0)
    th = np.linspace(0.0, np.pi, 40)
    bend = np.concatenate([np.stack([xs, 0 * xs], 1), np.stack([40 + 15 * np.sin(th), 15 - 15 * np.cos(th)], 1)])
    q, cap = curve_speed_cap(*_polyline(bend), 3.0, 3.0)
    on_arc = (q > 40 + 20) & (q < 40 + 15 * np.pi - 20)  # both chords on the arc (the route ends with it)
    assert np.allclose(cap[on_arc], np.sqrt(3.0 * 15.0), rtol=0.1)
    v = route_proposals(bend, 13.9, 13.9, 8, 0.5, ProposalConfig(accels_mps2=(0.0,), curve_lat_accel_mps2=3.0))[0, :, 3]
    assert np.allclose(v[:3], 13.9) and np.all(np.diff(v[3:]) < 0) and v[-1] < 8.0
    off = route_proposals(bend, 13.9, 13.9, 8, 0.5, ProposalConfig(accels_mps2=(0.0,)))[0, :, 3]
    assert np.allclose(off, 13.9)
    x2 = np.arange(0.0, 100.0, 2.0)
    jump = np.stack([x2, np.where(x2 < 30, 0.0, 5.0)], 1)
    v = route_proposals(jump, 13.0, 13.9, 8, 0.5, ProposalConfig(accels_mps2=(0.0,), curve_lat_accel_mps2=3.0))[0, :, 3]
    assert np.allclose(v, 13.0)


def test_follow_profiles_stop_behind_the_car_on_the_path_and_ignore_the_one_beside_it():
    route = np.stack([np.arange(0.0, 100.0, 2.0), np.zeros(50)], 1)
    standing = np.array([20.0, 0.3, 0.0, 0.0, 4.5, 1.8])
    beside = np.array([6.0, 3.5, 0.0, 0.0, 4.5, 1.8])  # the next lane: not on the path
    cfg = ProposalConfig((0.0, 3.0), (0.0,), follow_gap_m=2.0)
    for others in (standing[None], np.stack([standing, beside])):
        p = route_proposals(route, 10.0, 13.9, 8, 0.5, cfg, others, (4.5, 1.8))
        stop = 20.0 - 2.25 - 2.25 - 2.0  # the ego's front 2 m behind the standing car's rear
        assert np.all(p[:, -1, 3] == 0.0) and np.all(np.abs(p[:, -1, 0] - stop) < 0.6)
        assert np.all(np.diff(p[..., 3], axis=1) >= -kin.MAX_BRAKE_MPS2 * 0.5 - 1e-9)  # within the ego's braking
    free = route_proposals(route, 10.0, 13.9, 8, 0.5, cfg, beside[None], (4.5, 1.8))
    assert np.allclose(free, route_proposals(route, 10.0, 13.9, 8, 0.5, ProposalConfig((0.0, 3.0), (0.0,))))
    off = route_proposals(route, 10.0, 13.9, 8, 0.5, ProposalConfig((0.0, 3.0), (0.0,)), standing[None])
    assert off[1, -1, 0] > 30.0  # without follow_gap_m the others are not read


def test_a_follow_profile_merges_behind_a_moving_car_in_the_target_lane():
    route = np.stack([np.arange(0.0, 100.0, 2.0), np.full(50, 3.5)], 1)  # the route: the lane to the left
    lead = np.array([[8.0, 3.5, 0.0, 4.0, 4.5, 1.8]])
    p = route_proposals(route, 0.0, 13.9, 8, 0.5, ProposalConfig((3.0,), (0.0,), follow_gap_m=2.0, track=Tracker()),
                        lead, (4.5, 1.8))[0]
    assert abs(p[-1, 1] - 3.5) < 0.3  # it has changed lanes
    lead_rear = 8.0 + 4.0 * 0.5 * np.arange(1, 9) - 2.25
    assert np.all(p[:, 0] + 2.25 <= lead_rear + 1e-6)  # never past the car it merges behind
    free = route_proposals(route, 0.0, 13.9, 8, 0.5, ProposalConfig((3.0,), (0.0,), track=Tracker()))[0]
    assert free[-1, 0] + 2.25 > lead_rear[-1]  # where the constant acceleration runs into it


def test_a_follow_headway_keeps_seconds_of_the_leaders_speed_behind_it():
    route = np.stack([np.arange(0.0, 200.0, 2.0), np.zeros(100)], 1)
    lead = np.array([[12.0, 0.0, 0.0, 10.0, 4.5, 1.8]])
    rear = 12.0 - 2.25 + 10.0 * 0.5 * np.arange(1, 9)
    gaps = {}
    for h in (0.0, 1.0):
        p = route_proposals(route, 10.0, 13.9, 8, 0.5, ProposalConfig((3.0,), (0.0,), follow_gap_m=2.0, follow_headway_s=h),
                            lead)[0]
        gaps[h] = rear - (p[:, 0] + 2.25)
    assert np.all(gaps[0.0] > 0.5) and gaps[0.0][-1] < 3.0  # closes up to about 2 m
    assert np.all(gaps[1.0] > 8.0) and abs(gaps[1.0][-1] - 12.0) < 1.5  # 2 m + 1 s x 10 m/s, about
