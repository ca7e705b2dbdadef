"""The ego: a kinematic bicycle model of our own, and the PID stage that drives it.

Pure numpy/math (no SUMO): the bridge places the resulting pose in SUMO every tick.
Frames: the state is in SUMO's world frame; x_m, y_m are the bounding-box centre.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class EgoParams:
    """Vehicle and controller limits (a mid-size passenger car)."""

    length_m: float = 4.5
    width_m: float = 1.8
    wheelbase_m: float = 2.8
    rear_axle_to_centre_m: float = 1.4
    max_accel_mps2: float = 3.0
    max_brake_mps2: float = 7.0  # a firm stop; SUMO's passenger emergency decel is 9
    max_steer_rad: float = 0.6
    max_steer_rate_radps: float = 1.2
    max_speed_mps: float = 40.0
    # PID gains: speed loop (accel from speed error) and heading loop (steering from heading error)
    speed_kp: float = 1.2
    speed_ki: float = 0.1
    speed_kd: float = 0.05
    steer_kp: float = 1.0
    steer_ki: float = 0.0
    steer_kd: float = 0.1
    min_lookahead_m: float = 3.0
    # Plan tracking (issue 7 of the study: a P gain on a speed 0.5 s ahead reaches only 60-70 %
    # of a planned acceleration, so a plan that brakes is replanned before the braking happens).
    # With a target that carries a plan, the acceleration is the one that reaches the target
    # speed in `plan_lookahead_s` (the Target contract: the waypoint is ~0.5 s ahead): exactly
    # the plan's own acceleration when the ego is on its profile. Targets without a plan
    # (autopilot, data policy) keep the PID.
    accel_feedforward: bool = True
    plan_lookahead_s: float = 0.5

    def __post_init__(self) -> None:
        if not 0 < self.rear_axle_to_centre_m < self.length_m:
            raise ValueError("rear_axle_to_centre_m must lie inside the car")
        if min(self.max_accel_mps2, self.max_brake_mps2, self.max_steer_rad, self.wheelbase_m) <= 0:
            raise ValueError("limits and wheelbase must be positive")
        if self.plan_lookahead_s <= 0:
            raise ValueError("plan_lookahead_s must be positive")


@dataclass
class EgoState:
    x_m: float
    y_m: float
    yaw_rad: float
    speed_mps: float
    steer_rad: float = 0.0
    accel_mps2: float = 0.0


def step_bicycle(s: EgoState, accel_mps2: float, steer_rad: float, dt_s: float, p: EgoParams) -> EgoState:
    """Advance the kinematic bicycle (integrated at the rear axle) by dt_s; returns a new state."""
    accel = float(np.clip(accel_mps2, -p.max_brake_mps2, p.max_accel_mps2))
    max_d = p.max_steer_rate_radps * dt_s
    steer = float(np.clip(steer_rad, s.steer_rad - max_d, s.steer_rad + max_d))
    steer = float(np.clip(steer, -p.max_steer_rad, p.max_steer_rad))
    v = float(np.clip(s.speed_mps + accel * dt_s, 0.0, p.max_speed_mps))
    v_mid = 0.5 * (s.speed_mps + v)
    c = p.rear_axle_to_centre_m
    rx, ry = s.x_m - c * math.cos(s.yaw_rad), s.y_m - c * math.sin(s.yaw_rad)
    yaw = s.yaw_rad + v_mid / p.wheelbase_m * math.tan(steer) * dt_s
    yaw_mid = 0.5 * (s.yaw_rad + yaw)
    rx += v_mid * math.cos(yaw_mid) * dt_s
    ry += v_mid * math.sin(yaw_mid) * dt_s
    yaw = (yaw + math.pi) % (2 * math.pi) - math.pi
    return EgoState(rx + c * math.cos(yaw), ry + c * math.sin(yaw), yaw, v, steer, accel)


@dataclass
class PIDStage:
    """Turns a target (waypoint x, y, yaw in the ego frame + target speed) into (accel, steer).

    Steering: pure pursuit on the waypoint (pushed out to at least `min_lookahead_m`), plus a
    PID on the remaining heading error. Speed: PID on (target - current) speed, or, for a
    target that carries a plan (`has_plan`) with `accel_feedforward`, the plan's acceleration
    (target - current) / plan_lookahead_s.
    """

    params: EgoParams = field(default_factory=EgoParams)
    _speed_int: float = 0.0
    _speed_prev: float | None = None
    _head_int: float = 0.0
    _head_prev: float | None = None

    def reset(self) -> None:
        self._speed_int, self._speed_prev, self._head_int, self._head_prev = 0.0, None, 0.0, None

    def control(self, state: EgoState, x_m: float, y_m: float, yaw_rad: float, speed_mps: float, dt_s: float,
                has_plan: bool = False) -> tuple[float, float]:
        p = self.params
        # speed loop
        err = float(speed_mps) - state.speed_mps
        self._speed_int = float(np.clip(self._speed_int + err * dt_s, -5.0, 5.0))
        d = 0.0 if self._speed_prev is None else (err - self._speed_prev) / dt_s
        self._speed_prev = err
        if has_plan and p.accel_feedforward:
            accel = err / p.plan_lookahead_s
        else:
            accel = p.speed_kp * err + p.speed_ki * self._speed_int + p.speed_kd * d
        if speed_mps <= 0.05 and state.speed_mps < 0.5:
            accel = -p.max_brake_mps2  # hold still
        # steering: pure pursuit towards the waypoint seen from the rear axle
        c = p.rear_axle_to_centre_m
        dist = math.hypot(x_m, y_m)
        if dist < 1e-3:
            return float(accel), 0.0
        ux, uy = x_m / dist, y_m / dist
        la = max(dist, p.min_lookahead_m)
        px, py = ux * la + c, uy * la  # the aim point relative to the rear axle
        alpha = math.atan2(py, px)
        ld = math.hypot(px, py)
        pursuit = math.atan2(2.0 * p.wheelbase_m * math.sin(alpha), ld)
        herr = (float(yaw_rad) + math.pi) % (2 * math.pi) - math.pi
        self._head_int = float(np.clip(self._head_int + herr * dt_s, -1.0, 1.0))
        hd = 0.0 if self._head_prev is None else (herr - self._head_prev) / dt_s
        self._head_prev = herr
        steer = pursuit + 0.2 * (p.steer_kp * herr + p.steer_ki * self._head_int + p.steer_kd * hd)
        if state.speed_mps < 0.1 and speed_mps <= 0.05:
            steer = state.steer_rad  # do not wiggle the wheel at standstill
        return float(accel), float(np.clip(steer, -p.max_steer_rad, p.max_steer_rad))
