import numpy as np
import pytest

from bridge.ego import EgoParams, EgoState, PIDStage, step_bicycle
from planner_service.geometry import to_frame

DT = 0.1


def drive(state, pid, target_fn, seconds, p=EgoParams()):
    out = []
    for _ in range(int(seconds / DT)):
        x, y, yaw, v = target_fn(state)
        a, d = pid.control(state, x, y, yaw, v, DT)
        state = step_bicycle(state, a, d, DT, p)
        out.append(state)
    return out


def test_speed_step_is_tracked_within_limits():
    p = EgoParams()
    pid = PIDStage(p)
    traj = drive(EgoState(0, 0, 0, 0), pid, lambda s: (10.0, 0.0, 0.0, 15.0), 15.0)
    speeds = np.array([s.speed_mps for s in traj])
    accels = np.diff(np.concatenate([[0.0], speeds])) / DT
    assert abs(speeds[-1] - 15.0) < 0.3
    assert speeds.max() < 15.0 * 1.08  # little overshoot
    assert accels.max() <= p.max_accel_mps2 + 1e-6
    # braking to a stop
    traj2 = drive(traj[-1], pid, lambda s: (10.0, 0.0, 0.0, 0.0), 8.0)
    assert traj2[-1].speed_mps < 0.05
    dec = np.diff([s.speed_mps for s in traj2]) / DT
    assert dec.min() >= -p.max_brake_mps2 - 1e-6


def test_lane_offset_converges():
    """A lane centre 3.5 m to the left (y = 3.5, heading +x): the ego settles on it."""
    pid = PIDStage()

    def target(s):
        lxy, lyaw = to_frame(np.array([[s.x_m + max(0.5 * s.speed_mps, 2.0), 3.5]]), np.zeros(1), np.array([s.x_m, s.y_m]), s.yaw_rad)
        return float(lxy[0, 0]), float(lxy[0, 1]), float(lyaw[0]), 10.0

    traj = drive(EgoState(0, 0, 0, 10.0), pid, target, 12.0)
    ys = np.array([s.y_m for s in traj])
    assert abs(ys[-1] - 3.5) < 0.15
    assert ys.max() < 3.5 + 0.6  # bounded overshoot
    assert abs(traj[-1].yaw_rad) < 0.03
    steer = np.array([s.steer_rad for s in traj])
    assert np.abs(steer).max() <= EgoParams().max_steer_rad + 1e-9
    assert np.abs(np.diff(steer)).max() <= EgoParams().max_steer_rate_radps * DT + 1e-9


def test_bicycle_turns_left_with_positive_steer():
    s = EgoState(0, 0, 0, 5.0, steer_rad=0.3)
    for _ in range(10):
        s = step_bicycle(s, 0.0, 0.3, DT, EgoParams())
    assert s.yaw_rad > 0.2 and s.y_m > 0


def test_params_validation():
    with pytest.raises(ValueError):
        EgoParams(rear_axle_to_centre_m=5.0)


@pytest.mark.parametrize("accel_mps2", [-6.0, -3.0, 2.0])
def test_plan_feedforward_tracks_a_speed_profile(accel_mps2):
    """A planner replans every tick a constant-acceleration plan whose speed 0.5 s ahead is the
    target: with feed-forward the ego follows the profile within 0.15 m/s; the bare PID (the
    study's 60-70 % of the planned acceleration) lags several times more."""
    v0, seconds = 14.0, 2.0

    def profile(t):
        return max(v0 + accel_mps2 * t, 0.0)

    errors = {}
    for ff in (True, False):
        p = EgoParams(accel_feedforward=ff)
        pid, s, worst = PIDStage(p), EgoState(0, 0, 0, v0), 0.0
        for i in range(int(seconds / DT)):
            t = i * DT
            a, d = pid.control(s, 7.0, 0.0, 0.0, profile(t + 0.5), DT, has_plan=True)
            s = step_bicycle(s, a, d, DT, p)
            worst = max(worst, abs(s.speed_mps - profile(t + DT)))
        errors[ff] = worst
    assert errors[True] < 0.15
    assert errors[False] > 3 * errors[True]
