"""Episode statistics the benchmark reports beside the outcome: the closest gap between the
ego's box and any other vehicle's, and time-to-collision of the ego's conflicts.

An episode hook (numpy only): every scene is read in its ego frame.
  gap_m: the distance between the two oriented boxes (0 when they touch or overlap),
  ttc_s: the time until the two boxes would first overlap if both kept their speed and
         heading (exact: with fixed headings every separating axis is fixed and each box's
         projection moves linearly, so the overlap is an intersection of four time
         intervals); infinite when they would not within TTC_HORIZON_S.
A conflict is another road user (vehicle or pedestrian) with a finite ttc_s: a car beside
the ego in the next lane, however close, is none unless the two would touch. (The first
version divided the gap by the closing speed along the line of centres, which made every
overtaken car in the next lane a sub-second "TTC": ~0.2 s median for every planner.)
"""
from __future__ import annotations

import math

import numpy as np

from planner_service.geometry import boxes_overlap
from planner_service.wire import Scene

NEAR_M = 30.0  # road users farther than this (centre to centre) are not looked at
TTC_HORIZON_S = 5.0  # a constant-velocity overlap later than this is not a conflict
BOX = [0, 1, 2, 4, 5]  # x, y, yaw, length, width in the scene's vehicle and pedestrian rows


def _corners(b: np.ndarray) -> np.ndarray:
    """[N, 5] boxes (x, y, yaw, length, width) -> [N, 4, 2] corners, counter-clockwise."""
    c, s = np.cos(b[:, 2]), np.sin(b[:, 2])
    hl, hw = b[:, 3] / 2, b[:, 4] / 2
    loc = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], float)  # in units of (hl, hw)
    lx, ly = loc[None, :, 0] * hl[:, None], loc[None, :, 1] * hw[:, None]
    return np.stack([b[:, None, 0] + c[:, None] * lx - s[:, None] * ly, b[:, None, 1] + s[:, None] * lx + c[:, None] * ly], -1)


def _point_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances [...] from points p to segments a-b (all [..., 2], broadcast)."""
    d = b - a
    u = np.clip(((p - a) * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-12), 0.0, 1.0)
    q = a + u[..., None] * d
    return np.sqrt(((p - q) ** 2).sum(-1))


def box_gaps(ego: np.ndarray, others: np.ndarray) -> np.ndarray:
    """Gap [N] in metres between box ego [5] and each of others [N, 5]; 0 where they overlap."""
    if len(others) == 0:
        return np.zeros(0)
    ce = _corners(ego[None])[0]  # [4, 2]
    co = _corners(others)  # [N, 4, 2]
    ea, eb = ce, np.roll(ce, -1, 0)  # ego edges [4, 2]
    oa, ob = co, np.roll(co, -1, 1)  # others' edges [N, 4, 2]
    d1 = _point_segment(co[:, :, None], ea[None, None], eb[None, None])  # others' corners to ego edges [N, 4, 4]
    d2 = _point_segment(ce[None, :, None], oa[:, None], ob[:, None])  # ego corners to others' edges [N, 4, 4]
    gap = np.minimum(d1.reshape(len(others), -1).min(1), d2.reshape(len(others), -1).min(1))
    return np.where(boxes_overlap(ego[None], others), 0.0, gap)


def box_ttc(ego: np.ndarray, others: np.ndarray, horizon_s: float = TTC_HORIZON_S) -> np.ndarray:
    """Time [N] in seconds until box ego [6] and each of others [N, 6] (x, y, yaw, speed,
    length, width; one frame) first overlap at constant speed and heading: 0 where they
    overlap now, inf where they would not within horizon_s."""
    def axes_and_velocity(b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        u = np.stack([np.cos(b[..., 2]), np.sin(b[..., 2])], -1)
        return u, np.stack([-u[..., 1], u[..., 0]], -1), u * b[..., 3:4]

    ua, va, vel_a = axes_and_velocity(ego)
    ub, vb, vel_b = axes_and_velocity(others)
    d = others[:, :2] - ego[:2]  # [N, 2]
    dv = vel_b - vel_a  # [N, 2]
    lo, hi = np.zeros(len(others)), np.full(len(others), float(horizon_s))
    for axis in (ua, va, ub, vb):  # the separating-axis test of planner_service.geometry, over time
        reach = (ego[4] / 2 * np.abs((ua * axis).sum(-1)) + ego[5] / 2 * np.abs((va * axis).sum(-1))
                 + others[:, 4] / 2 * np.abs((ub * axis).sum(-1)) + others[:, 5] / 2 * np.abs((vb * axis).sum(-1)) + 1e-9)
        d0, rate = (d * axis).sum(-1), (dv * axis).sum(-1)  # projected distance: d0 + rate * t
        moving = np.abs(rate) > 1e-9
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-reach - d0) / rate, (reach - d0) / rate
        inside = np.abs(d0) <= reach
        lo = np.maximum(lo, np.where(moving, np.minimum(t1, t2), np.where(inside, -np.inf, np.inf)))
        hi = np.minimum(hi, np.where(moving, np.maximum(t1, t2), np.where(inside, np.inf, -np.inf)))
    return np.where(lo <= hi, lo, np.inf)


class EpisodeStats:
    """Hook: over an episode, the closest gap to any vehicle, and the smallest TTC of a
    conflict and the closest gap to a conflicting road user (`summary()` for episode.json
    "stats"; None where there was none)."""

    def __init__(self) -> None:
        self.min_gap_m = math.inf
        self.conflict_ttc_s = math.inf
        self.conflict_gap_m = math.inf

    def on_scene(self, scene: Scene) -> None:
        v = scene.vehicles[scene.vehicles_mask].astype(np.float64)
        ego, oth = v[0], v[1:]
        oth = oth[np.hypot(oth[:, 0], oth[:, 1]) < NEAR_M]
        if len(oth):
            self.min_gap_m = min(self.min_gap_m, float(box_gaps(ego[BOX], oth[:, BOX]).min()))
        peds = scene.pedestrians[scene.pedestrians_mask].astype(np.float64)
        users = np.concatenate([oth[:, :6], peds[np.hypot(peds[:, 0], peds[:, 1]) < NEAR_M, :6]])
        if len(users) == 0:
            return
        ttc = box_ttc(ego[:6], users)
        conflict = np.isfinite(ttc)
        if conflict.any():
            self.conflict_ttc_s = min(self.conflict_ttc_s, float(ttc[conflict].min()))
            gaps = box_gaps(ego[BOX], users[conflict][:, BOX])
            self.conflict_gap_m = min(self.conflict_gap_m, float(gaps.min()))

    def summary(self) -> dict:
        def r(x: float) -> float | None:
            return round(x, 3) if math.isfinite(x) else None

        return {"min_gap_m": r(self.min_gap_m), "conflict_ttc_s": r(self.conflict_ttc_s),
                "conflict_gap_m": r(self.conflict_gap_m)}
