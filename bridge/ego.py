"""The ego: a kinematic bicycle model of our own, and the PID stage that drives it.

Pure numpy/math (no SUMO): the bridge places the resulting pose in SUMO every tick. The
bicycle, the steering limits, the steering command and the default limits are those of
planner_service.kinematics, which the planner drives its proposals with (route_proposals).
Frames: the state is in SUMO's world frame; x_m, y_m are the bounding-box centre.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from planner_service import kinematics as kin


@dataclass(frozen=True)
class EgoParams:
    """Vehicle and controller limits (a mid-size passenger car; defaults: planner_service.kinematics)."""

    length_m: float = 4.5
    width_m: float = 1.8
    wheelbase_m: float = kin.WHEELBASE_M
    rear_axle_to_centre_m: float = kin.REAR_AXLE_TO_CENTRE_M
    max_accel_mps2: float = kin.MAX_ACCEL_MPS2
    max_brake_mps2: float = kin.MAX_BRAKE_MPS2
    max_steer_rad: float = kin.MAX_STEER_RAD
    max_steer_rate_radps: float = kin.MAX_STEER_RATE_RADPS
    max_speed_mps: float = kin.MAX_SPEED_MPS
    # PID gains: speed loop (accel from speed error) and heading loop (steering from heading error)
    speed_kp: float = 1.2
    speed_ki: float = 0.1
    speed_kd: float = 0.05
    steer_kp: float = kin.HEADING_KP
    steer_ki: float = kin.HEADING_KI
    steer_kd: float = kin.HEADING_KD
    min_lookahead_m: float = kin.MIN_LOOKAHEAD_M
    # Plan tracking (issue 7 of the study: a P gain on a speed 0.5 s ahead reaches only 60-70 %
    # of a planned acceleration, so a plan that brakes is replanned before the braking happens).
    # With a target that carries a plan, the acceleration is the one that reaches the target
    # speed in `plan_lookahead_s` (the Target contract: the waypoint is ~0.5 s ahead): exactly
    # the plan's own acceleration when the ego is on its profile. Targets without a plan
    # (autopilot, data policy) keep the PID.
    accel_feedforward: bool = True
    plan_lookahead_s: float = kin.PLAN_LOOKAHEAD_S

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
    steer = float(kin.limit_steer(s.steer_rad, steer_rad, dt_s, p.max_steer_rad, p.max_steer_rate_radps))
    v = float(np.clip(s.speed_mps + accel * dt_s, 0.0, p.max_speed_mps))
    x, y, yaw = kin.bicycle_move(s.x_m, s.y_m, s.yaw_rad, s.speed_mps, v, steer, dt_s, p.wheelbase_m,
                                 p.rear_axle_to_centre_m, wrap_yaw=True)
    return EgoState(x, y, yaw, v, steer, accel)


@dataclass
class PIDStage:
    """Turns a target (waypoint x, y, yaw in the ego frame + target speed) into (accel, steer).

    Steering: kinematics.SteeringPID, pure pursuit on the waypoint (pushed out to at least
    `min_lookahead_m`), plus a PID on the remaining heading error. Speed: PID on (target -
    current) speed, or, for a target that carries a plan (`has_plan`) with `accel_feedforward`,
    the plan's acceleration (target - current) / plan_lookahead_s.
    """

    params: EgoParams = field(default_factory=EgoParams)
    _speed_int: float = 0.0
    _speed_prev: float | None = None
    _steering: kin.SteeringPID = field(init=False)

    def __post_init__(self) -> None:
        p = self.params
        self._steering = kin.SteeringPID(p.wheelbase_m, p.rear_axle_to_centre_m, p.min_lookahead_m, kin.HEADING_GAIN,
                                         p.steer_kp, p.steer_ki, p.steer_kd)

    def reset(self) -> None:
        self._speed_int, self._speed_prev = 0.0, None
        self._steering.reset()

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
        steer = self._steering.command(x_m, y_m, float(yaw_rad), dt_s)
        if steer is None:  # the waypoint is on the ego: no direction
            return float(accel), 0.0
        if state.speed_mps < 0.1 and speed_mps <= 0.05:
            steer = state.steer_rad  # do not wiggle the wheel at standstill
        return float(accel), float(np.clip(steer, -p.max_steer_rad, p.max_steer_rad))
