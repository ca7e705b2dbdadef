"""The ego's kinematics, in one place for the bridge and the planner.

bridge/ego.py drives the ego in SUMO with them; planners/route_proposals.track_path drives a
proposal as that ego would. Both call the functions here, with the default limits here, so
the planner's copy of the car cannot drift from the car. Pure math (no numpy arrays, no
torch, no SUMO: the bridge imports this module).

  bicycle_move    the kinematic bicycle, integrated at the rear axle over one step
  limit_steer     the steering wheel's rate and angle limits
  SteeringPID     the steering command: pure pursuit on an aim point plus a PID on the
                  heading error
Frames: a pose (x_m, y_m, yaw_rad) is the bounding-box centre and heading; an aim point is in
the ego frame (x forwards, y left, origin at the centre). Metres, seconds, radians.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

# a mid-size passenger car
WHEELBASE_M = 2.8
REAR_AXLE_TO_CENTRE_M = 1.4
MAX_ACCEL_MPS2 = 3.0
MAX_BRAKE_MPS2 = 7.0  # a firm stop; SUMO's passenger emergency decel is 9
MAX_STEER_RAD = 0.6
MAX_STEER_RATE_RADPS = 1.2
MAX_SPEED_MPS = 40.0
# the steering command (SteeringPID)
MIN_LOOKAHEAD_M = 3.0
HEADING_GAIN = 0.2
HEADING_KP = 1.0
HEADING_KI = 0.0
HEADING_KD = 0.1
PLAN_LOOKAHEAD_S = 0.5
"""How far ahead a planner's Target lies on its plan (the Target contract: ~0.5 s ahead)."""


def limit_steer(steer_rad: float, command_rad: float, dt_s: float, max_steer_rad: float,
                max_steer_rate_radps: float) -> float:
    """The steering angle after one step of dt_s from steer_rad (within +-max_steer_rad)
    towards command_rad: at most max_steer_rate_radps x dt_s away, and within +-max_steer_rad."""
    max_d = max_steer_rate_radps * dt_s
    return min(max(command_rad, steer_rad - max_d, -max_steer_rad), steer_rad + max_d, max_steer_rad)


def bicycle_move(x_m: float, y_m: float, yaw_rad: float, speed_mps: float, new_speed_mps: float, steer_rad: float,
                 dt_s: float, wheelbase_m: float, rear_axle_to_centre_m: float,
                 wrap_yaw: bool) -> tuple[float, float, float]:
    """Advance the kinematic bicycle by dt_s at the mean of the two speeds, the rear axle
    moving along the mean heading -> the new centre (x_m, y_m) and yaw_rad. wrap_yaw: the yaw
    wrapped to [-pi, pi) (a pose in SUMO's world), else continuous (a driven path's headings)."""
    v_mid = 0.5 * (speed_mps + new_speed_mps)
    c = rear_axle_to_centre_m
    rx, ry = x_m - c * math.cos(yaw_rad), y_m - c * math.sin(yaw_rad)
    yaw = yaw_rad + v_mid / wheelbase_m * math.tan(steer_rad) * dt_s
    yaw_mid = 0.5 * (yaw_rad + yaw)
    rx += v_mid * math.cos(yaw_mid) * dt_s
    ry += v_mid * math.sin(yaw_mid) * dt_s
    if wrap_yaw:
        yaw = (yaw + math.pi) % (2 * math.pi) - math.pi
    return rx + c * math.cos(yaw), ry + c * math.sin(yaw), yaw


@dataclass
class SteeringPID:
    """The steering command towards an aim point: pure pursuit from the rear axle on the aim
    point (pushed out to at least `min_lookahead_m`), plus `heading_gain` x PID on the
    remaining heading error (the integral held within +-1 rad s). Not limited: the angle and
    rate limits act where the wheel turns (limit_steer)."""

    wheelbase_m: float = WHEELBASE_M
    rear_axle_to_centre_m: float = REAR_AXLE_TO_CENTRE_M
    min_lookahead_m: float = MIN_LOOKAHEAD_M
    heading_gain: float = HEADING_GAIN
    kp: float = HEADING_KP
    ki: float = HEADING_KI
    kd: float = HEADING_KD
    _int: float = 0.0
    _prev: float | None = None

    def reset(self) -> None:
        self._int, self._prev = 0.0, None

    def command(self, x_m: float, y_m: float, heading_err_rad: float, dt_s: float) -> float | None:
        """The steering angle wanted for the aim point (x_m, y_m) and the heading error (aim
        heading - ego heading, any multiple of 2 pi); None for an aim point on the ego itself
        (within 1 mm: no direction), which leaves the PID as it was."""
        dist = math.hypot(x_m, y_m)
        if dist < 1e-3:
            return None
        la = max(dist, self.min_lookahead_m)
        px, py = x_m / dist * la + self.rear_axle_to_centre_m, y_m / dist * la  # the aim point from the rear axle
        pursuit = math.atan2(2.0 * self.wheelbase_m * math.sin(math.atan2(py, px)), math.hypot(px, py))
        herr = (heading_err_rad + math.pi) % (2 * math.pi) - math.pi
        self._int = min(max(self._int + herr * dt_s, -1.0), 1.0)
        hd = 0.0 if self._prev is None else (herr - self._prev) / dt_s
        self._prev = herr
        return pursuit + self.heading_gain * (self.kp * herr + self.ki * self._int + self.kd * hd)
