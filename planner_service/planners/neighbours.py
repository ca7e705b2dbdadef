"""Ours, beyond the paper: drivers beside the ego do not yield to a cut-in before it happens.

SUMO's drivers (and many human ones) react to the ego only once it is in their lane: a car
in the next lane keeps its speed while the ego drifts towards it, and brakes only when the
ego's centre has crossed into its lane. The learned model predicts a gentler, earlier
reaction (its training scenes never show the ego drifting in beside a car), so a lane change
beside a car looked free in the rollouts and ended as a side-swipe (cross_to_exit seed 114:
the ego moved into the lane of a car 1 m behind it, alongside, at 9 m/s).

`hold_neighbours` replaces, per rollout and step, the predicted step of every vehicle that
has the ego beside it (about parallel, within a few metres sideways but not in its lane,
not behind it) by a constant-velocity step. torch, scaled ego frame (see world_model).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class NeighbourRule:
    lane_half_m: float = 1.6  # the ego's centre closer than this sideways: it is in their lane
    beside_m: float = 5.0  # farther than this sideways: not a neighbour
    ahead_m: float = 25.0  # the ego farther ahead than this: not a neighbour
    heading_rad: float = 0.6  # only about parallel drivers (not crossing streams)


def beside_not_in_lane(veh: Any, vmask: Any, scale: float, rule: NeighbourRule = NeighbourRule()) -> Any:
    """veh [B, A, 7] (scaled), vmask [B, A] -> [B, A] bool: vehicle a (never the ego) has the
    ego beside it in a neighbouring lane, level with it or ahead of it, about parallel."""
    import torch

    ego, oth = veh[:, :1], veh
    c, s = torch.cos(oth[..., 2]), torch.sin(oth[..., 2])
    dx_w, dy_w = (ego[..., 0] - oth[..., 0]) * scale, (ego[..., 1] - oth[..., 1]) * scale
    dx = c * dx_w + s * dy_w  # the ego in the vehicle's frame
    dy = -s * dx_w + c * dy_w
    dyaw = torch.remainder(ego[..., 2] - oth[..., 2] + torch.pi, 2 * torch.pi) - torch.pi
    behind = -(oth[..., 4] + ego[..., 4]) * scale / 2  # the ego's front level with their rear
    out = ((dy.abs() > rule.lane_half_m) & (dy.abs() < rule.beside_m) & (dx > behind) & (dx < rule.ahead_m)
           & (dyaw.abs() < rule.heading_rad) & vmask)
    out[:, 0] = False
    return out


def hold_neighbours(veh: Any, delta: Any, vmask: Any, scale: float, cv_step: float,
                    rule: NeighbourRule = NeighbourRule()) -> Any:
    """delta [B, A, 4] with the neighbours' steps (see `beside_not_in_lane`) replaced by
    constant velocity (cv_step: one step's duration, seconds)."""
    from planner_service.world_model import constant_velocity_step

    hold = beside_not_in_lane(veh, vmask, scale, rule)
    if not hold.any():
        return delta
    cv = constant_velocity_step(veh, cv_step)
    return delta.where(~hold[..., None], cv)
