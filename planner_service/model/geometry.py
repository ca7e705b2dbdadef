"""The torch twin of planner_service/geometry.py: rotate poses into and out of a frame.

Same arithmetic as the numpy pair (x forward, y left, yaw relative to the origin's heading),
broadcast over leading axes so that a batch of rollouts can use one origin per row:
xy [..., 2], yaw [...], origin_xy [..., 2], origin_yaw [...] (any shapes that broadcast).
`wrap=False` leaves the relative yaw unwrapped (where only its cos/sin are used).
"""
from __future__ import annotations

import math

import torch


def wrap_angle(a: torch.Tensor) -> torch.Tensor:
    """Radians to [-pi, pi)."""
    return torch.remainder(a + math.pi, 2 * math.pi) - math.pi


def to_frame(xy: torch.Tensor, yaw: torch.Tensor, origin_xy: torch.Tensor, origin_yaw: torch.Tensor,
             wrap: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """Points `xy` with headings `yaw` expressed in the frame at (origin_xy, origin_yaw)."""
    c, s = torch.cos(origin_yaw), torch.sin(origin_yaw)
    dx, dy = xy[..., 0] - origin_xy[..., 0], xy[..., 1] - origin_xy[..., 1]
    local = torch.stack([c * dx + s * dy, -s * dx + c * dy], -1)
    dyaw = yaw - origin_yaw
    return local, wrap_angle(dyaw) if wrap else dyaw


def from_frame(local_xy: torch.Tensor, local_yaw: torch.Tensor, origin_xy: torch.Tensor, origin_yaw: torch.Tensor,
               wrap: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """Inverse of `to_frame`."""
    c, s = torch.cos(origin_yaw), torch.sin(origin_yaw)
    x, y = local_xy[..., 0], local_xy[..., 1]
    xy = torch.stack([origin_xy[..., 0] + c * x - s * y, origin_xy[..., 1] + s * x + c * y], -1)
    yaw = local_yaw + origin_yaw
    return xy, wrap_angle(yaw) if wrap else yaw
