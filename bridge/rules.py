"""Episode outcome rules (the paper's reference implementation, §6), pure and testable.

Checked every tick, in this order: crash (any ego collision with a vehicle or pedestrian:
SUMO's report or our own two-sided oriented-box test), offroad (the ego's centre is off every
lane by more than `offroad_margin_m`), success (ego centre within `success_radius_m` of the
goal), static (speed <= 1 km/h for more than `static_limit_s`), timeout (time limit).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner_service.geometry import boxes_overlap

OUTCOMES = ("success", "crash", "static", "offroad", "timeout", "planner_unavailable")
STATIC_SPEED_MPS = 1.0 / 3.6  # 1 km/h


@dataclass(frozen=True)
class RuleConfig:
    success_radius_m: float = 10.0  # reference: within 10 m of the destination
    static_limit_s: float = 6.0  # reference: <= 1 km/h for more than 60 ticks
    time_limit_s: float = 60.0
    offroad_margin_m: float = 1.5  # centre this far outside the nearest lane edge

    def __post_init__(self) -> None:
        if min(self.success_radius_m, self.static_limit_s, self.time_limit_s) <= 0:
            raise ValueError("rule limits must be positive")


def ego_hits(ego_box: np.ndarray, other_boxes: np.ndarray) -> np.ndarray:
    """Indices of other boxes [N, 5] that overlap the ego box [5] (same frame)."""
    if len(other_boxes) == 0:
        return np.zeros(0, np.int64)
    return np.flatnonzero(boxes_overlap(ego_box[None, :], other_boxes))


@dataclass
class OutcomeTracker:
    cfg: RuleConfig
    static_s: float = 0.0
    outcome: str | None = None
    detail: str = ""

    def update(self, t_s: float, dt_s: float, speed_mps: float, goal_dist_m: float,
               collided_with: list[str], lane_offset_m: float) -> str | None:
        """Feed one tick (t_s = time since the ego appeared); returns the outcome once decided."""
        if self.outcome is not None:
            return self.outcome
        self.static_s = self.static_s + dt_s if speed_mps <= STATIC_SPEED_MPS else 0.0
        if collided_with:
            self.outcome, self.detail = "crash", f"collided with {', '.join(sorted(set(collided_with)))}"
        elif lane_offset_m > self.cfg.offroad_margin_m:
            self.outcome, self.detail = "offroad", f"{lane_offset_m:.1f} m outside the nearest lane"
        elif goal_dist_m <= self.cfg.success_radius_m:
            self.outcome, self.detail = "success", f"{goal_dist_m:.1f} m from the goal"
        elif self.static_s > self.cfg.static_limit_s + 1e-9:
            self.outcome, self.detail = "static", f"stood still for {self.static_s:.1f} s"
        elif t_s >= self.cfg.time_limit_s - 1e-9:
            self.outcome, self.detail = "timeout", f"time limit {self.cfg.time_limit_s:g} s"
        return self.outcome


def collision_geometry(ego: np.ndarray, other: np.ndarray) -> dict:
    """Where the other road user was when it touched the ego: rows [6+] x, y (box centre),
    yaw, speed, length, width in one world frame -> the other's centre in the ego's frame
    (x forward, y left), its heading relative to the ego's, both speeds, and `kind` from the
    bearing of its centre: "front" (within 30 degrees ahead: the ego ran into it), "rear"
    (within 30 degrees behind: it ran into the ego), else "left" or "right" (a side-swipe,
    as in a merge)."""
    dx, dy = float(other[0] - ego[0]), float(other[1] - ego[1])
    c, s = math.cos(ego[2]), math.sin(ego[2])
    x, y = c * dx + s * dy, -s * dx + c * dy
    bearing = math.degrees(math.atan2(y, x))
    kind = "front" if abs(bearing) <= 30 else "rear" if abs(bearing) >= 150 else "left" if y > 0 else "right"
    rel_yaw = math.degrees((float(other[2] - ego[2]) + math.pi) % (2 * math.pi) - math.pi)
    return {"kind": kind, "x_m": round(x, 2), "y_m": round(y, 2), "rel_yaw_deg": round(rel_yaw, 1),
            "ego_speed_mps": round(float(ego[3]), 2), "other_speed_mps": round(float(other[3]), 2)}


def goal_distance(x: float, y: float, goal_xy: tuple[float, float]) -> float:
    return math.hypot(x - goal_xy[0], y - goal_xy[1])
