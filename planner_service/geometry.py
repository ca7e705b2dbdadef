"""Planar geometry shared by the bridge's outcome rules and the planners (numpy only; the
torch twin of `to_frame`/`from_frame`, for batched rollouts, is planner_service/model/geometry.py).

Boxes are arrays [..., 5] of (cx_m, cy_m, yaw_rad, length_m, width_m) in any common frame.
"""
from __future__ import annotations

import numpy as np


def to_frame(xy: np.ndarray, yaw: np.ndarray, origin_xy: np.ndarray, origin_yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """Express points `xy` [N, 2] with headings `yaw` [N] in the frame at (origin_xy, origin_yaw)."""
    c, s = np.cos(origin_yaw), np.sin(origin_yaw)
    d = xy - origin_xy
    local = np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)
    return local, (yaw - origin_yaw + np.pi) % (2 * np.pi) - np.pi


def from_frame(local_xy: np.ndarray, local_yaw: np.ndarray, origin_xy: np.ndarray, origin_yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of `to_frame`."""
    c, s = np.cos(origin_yaw), np.sin(origin_yaw)
    xy = np.stack([c * local_xy[..., 0] - s * local_xy[..., 1], s * local_xy[..., 0] + c * local_xy[..., 1]], -1) + origin_xy
    return xy, (local_yaw + origin_yaw + np.pi) % (2 * np.pi) - np.pi


def boxes_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Two-sided separating-axis test of oriented boxes, broadcast over leading axes.

    a, b: [..., 5] (cx, cy, yaw, length, width). Returns bool [...]: True when the boxes
    overlap or touch. All four candidate axes (both boxes' long and short axes) are tested
    against the projections of BOTH boxes (the reference implementation tested one side only).
    """
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    t = b[..., :2] - a[..., :2]
    ua = np.stack([np.cos(a[..., 2]), np.sin(a[..., 2])], -1)
    va = np.stack([-ua[..., 1], ua[..., 0]], -1)
    ub = np.stack([np.cos(b[..., 2]), np.sin(b[..., 2])], -1)
    vb = np.stack([-ub[..., 1], ub[..., 0]], -1)
    hla, hwa = a[..., 3] / 2, a[..., 4] / 2
    hlb, hwb = b[..., 3] / 2, b[..., 4] / 2
    overlap = np.ones(np.broadcast_shapes(a.shape[:-1], b.shape[:-1]), bool)
    for axis in (ua, va, ub, vb):
        dist = np.abs((t * axis).sum(-1))
        ra = hla * np.abs((ua * axis).sum(-1)) + hwa * np.abs((va * axis).sum(-1))
        rb = hlb * np.abs((ub * axis).sum(-1)) + hwb * np.abs((vb * axis).sum(-1))
        overlap &= dist <= ra + rb + 1e-9
    return overlap
