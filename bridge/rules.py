"""Episode outcome rules (the paper's reference implementation, §6), pure and testable.

Checked every tick, in this order: crash (any ego collision with a vehicle or pedestrian:
SUMO's report or our own two-sided oriented-box test), offroad (the ego's centre is off every
lane by more than `offroad_margin_m`), success (ego centre within `success_radius_m` of the
goal, or on the route's last edge within that radius of its end), static, timeout (time limit).

Static is a frozen robot, not a car that waits: standing (<= 1 km/h) for more than
`static_limit_s` while the way ahead is free, or for more than `wait_limit_s` in all. The way
ahead is not free while a red or yellow light's stop line, or a standing road user (<= 1 m/s)
in the corridor of the ego's route, is within `wait_ahead_m` of the ego's front
(`waiting_reason`). A stop sign or a yield line is no reason: waiting there for a gap is the
merge decision the suite measures, and keeps the 6 s rule.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner_service.geometry import boxes_overlap

OUTCOMES = ("success", "crash", "static", "offroad", "timeout", "planner_unavailable")
STATIC_SPEED_MPS = 1.0 / 3.6  # 1 km/h
STANDING_MPS = 1.0  # a road user ahead this slow or slower stands (a queue); the ego may wait behind it
WAIT_LIGHT_STATES = "ryu"  # SUMO link states red, yellow, red-yellow


@dataclass(frozen=True)
class RuleConfig:
    success_radius_m: float = 10.0  # reference: within 10 m of the destination
    static_limit_s: float = 6.0  # reference: <= 1 km/h for more than 60 ticks
    time_limit_s: float = 60.0
    offroad_margin_m: float = 1.5  # centre this far outside the nearest lane edge
    wait_limit_s: float = 60.0  # standing in all, a reason ahead or not: a robot frozen in a queue is caught
    wait_ahead_m: float = 20.0  # a light or a standing road user this far ahead of the ego's front is a reason to stand

    def __post_init__(self) -> None:
        if min(self.success_radius_m, self.static_limit_s, self.time_limit_s, self.wait_limit_s, self.wait_ahead_m) <= 0:
            raise ValueError("rule limits must be positive")
        if self.wait_limit_s < self.static_limit_s:
            raise ValueError("wait_limit_s must be >= static_limit_s")


def ego_hits(ego_box: np.ndarray, other_boxes: np.ndarray) -> np.ndarray:
    """Indices of other boxes [N, 5] that overlap the ego box [5] (same frame)."""
    if len(other_boxes) == 0:
        return np.zeros(0, np.int64)
    return np.flatnonzero(boxes_overlap(ego_box[None, :], other_boxes))


@dataclass
class OutcomeTracker:
    cfg: RuleConfig
    static_s: float = 0.0  # standing with the way ahead free
    standing_s: float = 0.0  # standing in all
    outcome: str | None = None
    detail: str = ""
    collisions_end: bool = True  # False: a collision is no outcome (route scoring, bridge/route_score.py)

    def update(self, t_s: float, dt_s: float, speed_mps: float, goal_dist_m: float,
               collided_with: list[str], lane_offset_m: float, waiting_for: str = "",
               route_end_m: float = math.inf) -> str | None:
        """Feed one tick (t_s = time since the ego appeared); returns the outcome once decided.
        waiting_for: why the ego may stand ("" = the way ahead is free; `waiting_reason`);
        route_end_m: the ego's distance to the end of its route's last edge (inf: not on it)."""
        if self.outcome is not None:
            return self.outcome
        standing = speed_mps <= STATIC_SPEED_MPS
        self.standing_s = self.standing_s + dt_s if standing else 0.0
        self.static_s = self.static_s + dt_s if standing and not waiting_for else 0.0
        radius = self.cfg.success_radius_m
        if collided_with and self.collisions_end:
            self.outcome, self.detail = "crash", f"collided with {', '.join(sorted(set(collided_with)))}"
        elif lane_offset_m > self.cfg.offroad_margin_m:
            self.outcome, self.detail = "offroad", f"{lane_offset_m:.1f} m outside the nearest lane"
        elif goal_dist_m <= radius:
            self.outcome, self.detail = "success", f"{goal_dist_m:.1f} m from the goal"
        elif route_end_m <= radius:
            self.outcome, self.detail = "success", f"{max(route_end_m, 0.0):.1f} m from the end of the route"
        elif self.static_s > self.cfg.static_limit_s + 1e-9:
            self.outcome, self.detail = "static", f"stood still for {self.static_s:.1f} s with the way ahead free"
        elif self.standing_s > self.cfg.wait_limit_s + 1e-9:
            self.outcome, self.detail = "static", (f"stood still for {self.standing_s:.1f} s in all"
                                                   f" (waiting: {waiting_for or 'no longer'})")
        elif t_s >= self.cfg.time_limit_s - 1e-9:
            self.outcome, self.detail = "timeout", f"time limit {self.cfg.time_limit_s:g} s"
        return self.outcome


def waiting_reason(ego: np.ndarray, route_xy: np.ndarray, others: np.ndarray, other_ids: list[str],
                   signal: tuple[float, str] | None, ahead_m: float) -> str:
    """Why a standing ego may stand, "" if the way ahead is free (all in one world frame).

    ego [6] x, y (box centre), yaw, speed, length, width; route_xy [R, 2] the route from the
    ego's progress point on; others [N, 6] the other road users, same columns, named by
    other_ids; signal (distance from the ego's front to the stop line of its next traffic
    light, that link's SUMO state) or None. Reasons: that light red or yellow within ahead_m;
    a road user at most STANDING_MPS fast whose box meets the corridor (the ego's width) along
    the route from the ego's front to ahead_m beyond it."""
    if signal is not None and signal[1] and signal[1][0] in WAIT_LIGHT_STATES and -1.0 <= signal[0] <= ahead_m:
        return f"{'yellow' if signal[1][0] in 'yu' else 'red'} light {max(signal[0], 0.0):.0f} m ahead"
    slow = np.flatnonzero(others[:, 3] <= STANDING_MPS) if len(others) else np.zeros(0, np.int64)
    if len(slow) == 0 or len(route_xy) < 2:
        return ""
    seg = np.diff(route_xy, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    s = np.concatenate([[0.0], np.cumsum(seg_len)])
    front = float(ego[4]) / 2  # the route starts near the ego's centre
    keep = (s[1:] > front - 1.0) & (s[:-1] < front + ahead_m) & (seg_len > 1e-6)
    if not keep.any():
        return ""
    mid = (route_xy[:-1] + route_xy[1:])[keep] / 2
    corridor = np.stack([mid[:, 0], mid[:, 1], np.arctan2(seg[keep, 1], seg[keep, 0]), seg_len[keep] + 0.5,
                         np.full(len(mid), float(ego[5]))], 1)  # [K, 5]
    boxes = others[slow][:, [0, 1, 2, 4, 5]]
    hit = boxes_overlap(corridor[:, None, :], boxes[None, :, :]).any(0)  # [S]
    if not hit.any():
        return ""
    j = int(slow[np.flatnonzero(hit)[0]])
    gap = max(float(np.hypot(*(others[j, :2] - ego[:2]))) - (float(ego[4]) + float(others[j, 4])) / 2, 0.0)
    return f"{other_ids[j]} standing {gap:.0f} m ahead"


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
