"""Episode statistics the benchmark reports beside the outcome: the closest gap between the
ego's box and any other vehicle's, and the smallest time-to-collision.

An episode hook (numpy only): every scene is read in its ego frame.
  gap_m: the distance between the two oriented boxes (0 when they touch or overlap),
  ttc_s: gap / closing speed, the closing speed being the relative velocity (both vehicles at
         constant velocity) along the line between their centres; only vehicles closing in.
"""
from __future__ import annotations

import math

import numpy as np

from planner_service.wire import Scene

NEAR_M = 30.0  # vehicles farther than this (centre to centre) are not looked at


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
    from planner_service.geometry import boxes_overlap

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


class EpisodeStats:
    """Hook: the minimum gap and TTC over an episode (`summary()` for episode.json "stats")."""

    def __init__(self) -> None:
        self.min_gap_m = math.inf
        self.min_ttc_s = math.inf

    def on_scene(self, scene: Scene) -> None:
        v = scene.vehicles[scene.vehicles_mask].astype(np.float64)
        if len(v) < 2:
            return
        ego, oth = v[0], v[1:]
        oth = oth[np.hypot(oth[:, 0], oth[:, 1]) < NEAR_M]
        if len(oth) == 0:
            return
        gaps = box_gaps(ego[[0, 1, 2, 4, 5]], oth[:, [0, 1, 2, 4, 5]])
        self.min_gap_m = min(self.min_gap_m, float(gaps.min()))
        rel_v = np.stack([oth[:, 3] * np.cos(oth[:, 2]) - ego[3], oth[:, 3] * np.sin(oth[:, 2])], 1)
        dist = np.maximum(np.hypot(oth[:, 0], oth[:, 1]), 1e-6)
        closing = -(oth[:, 0] * rel_v[:, 0] + oth[:, 1] * rel_v[:, 1]) / dist  # m/s, > 0: getting closer
        ok = closing > 0.1
        if ok.any():
            self.min_ttc_s = min(self.min_ttc_s, float((gaps[ok] / closing[ok]).min()))

    def summary(self) -> dict:
        def r(x: float) -> float | None:
            return round(x, 3) if math.isfinite(x) else None

        return {"min_gap_m": r(self.min_gap_m), "min_ttc_s": r(self.min_ttc_s)}
