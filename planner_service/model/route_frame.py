"""Ego modes in the route's frame (`ModelConfig.ego_route_frame`; ours, beyond the paper).

With the flag, the trajectory head's per-step outputs for the ego (row 0) are read as
increments of (s, d, yaw offset, speed) in the Frenet frame of the route polyline: s the
progress along the route, d the lateral offset (left positive), both starting from the ego's
own projection onto the route, so a zero output keeps the ego where it is and a mode that only
moves s follows the route by construction. Learning picks the speeds and offsets (a lane change
is a change of d); where the route turns, the mode turns. Without valid route tokens a row keeps
the paper's parametrisation (deltas in the previous waypoint's frame).

The polyline is the ego's valid route tokens in token order (the featurizer's nearest-first
points ahead; the planner's re-selected ones in route order), extended backwards from the first
point and forwards from the last along their route yaw, so every s maps to a point.

Units: the featurizer's (x, y, s, d divided by scale_m; yaw in radians). Frames: the route
tokens' poses are in the frame of the scene (ctx.poses); outputs are in the ego's current frame
(the frame of `Prediction.mean` and of `rollout_step`'s deltas).
"""
from __future__ import annotations

import torch

BACK = 1.0
"""The polyline extends this far (in scale_m units: 50 m) behind the first route token."""
AHEAD = 4.0
"""... and this far (200 m) beyond the last one, so s never leaves it."""


def route_in_ego_frame(poses: torch.Tensor, valid: torch.Tensor, ego: torch.Tensor) -> tuple:
    """Route tokens into the ego's current frame, valid ones first (in their order).
    poses [B, Q, 3] (scene frame), valid [B, Q], ego [B, 3] (x, y, yaw, scene frame)
    -> xy [B, Q, 2], yaw [B, Q], n [B] (valid count)."""
    order = torch.argsort((~valid).to(torch.uint8), dim=-1, stable=True)
    p = poses.gather(1, order[..., None].expand(-1, -1, 3))
    c, s = torch.cos(ego[:, 2:3]), torch.sin(ego[:, 2:3])
    dx, dy = p[..., 0] - ego[:, 0:1], p[..., 1] - ego[:, 1:2]
    xy = torch.stack([c * dx + s * dy, -s * dx + c * dy], -1)
    return xy, p[..., 2] - ego[:, 2:3], valid.sum(-1)


def polyline(xy: torch.Tensor, yaw: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
    """[back point, the n valid points, the last one extended ...] -> vertices [B, Q + 2, 2]:
    slots past n repeat the extension at growing distances (no zero-length segment)."""
    B, Q = xy.shape[:2]
    dev = xy.device
    i = torch.arange(Q, device=dev)[None]  # [1, Q]
    last = (n - 1).clamp(min=0)[:, None]  # [B, 1]
    lxy = xy.gather(1, last[..., None].expand(-1, -1, 2))[:, 0]  # [B, 2]
    lyaw = yaw.gather(1, last)[:, 0]
    ldir = torch.stack([torch.cos(lyaw), torch.sin(lyaw)], -1)
    step = (AHEAD / (Q + 1)) * (i - last).clamp(min=0).to(xy.dtype)  # [B, Q] beyond the last
    ext = lxy[:, None] + step[..., None] * ldir[:, None]
    pts = torch.where((i < n[:, None])[..., None], xy, ext)
    f = torch.stack([torch.cos(yaw[:, 0]), torch.sin(yaw[:, 0])], -1)
    back = pts[:, 0] - BACK * f
    end = lxy + (AHEAD + 1.0) * ldir
    return torch.cat([back[:, None], pts, end[:, None]], 1)


def _segments(v: torch.Tensor) -> tuple:
    seg = v[:, 1:] - v[:, :-1]  # [B, S, 2]
    length = seg.norm(dim=-1).clamp(min=1e-6)
    cum = torch.cat([torch.zeros_like(length[:, :1]), length.cumsum(-1)], -1)  # [B, S + 1]
    return seg / length[..., None], length, cum


def project_origin(v: torch.Tensor) -> tuple:
    """The ego (the origin of its frame) onto polyline v [B, V, 2] -> s0, d0 [B]."""
    u, length, cum = _segments(v)
    a = -v[:, :-1]  # origin - segment start
    t = ((a * u).sum(-1)).clamp(min=0.0)
    t = torch.minimum(t, length)
    foot = v[:, :-1] + t[..., None] * u
    best = foot.norm(dim=-1).argmin(-1, keepdim=True)  # [B, 1]
    ub = u.gather(1, best[..., None].expand(-1, -1, 2))[:, 0]
    ab = a.gather(1, best[..., None].expand(-1, -1, 2))[:, 0]
    s0 = cum.gather(1, best)[:, 0] + t.gather(1, best)[:, 0]
    d0 = ub[:, 0] * ab[:, 1] - ub[:, 1] * ab[:, 0]  # cross(u, origin - a): left positive
    return s0, d0


def frenet_to_xy(v: torch.Tensor, s: torch.Tensor, d: torch.Tensor) -> tuple:
    """Points at progress s, offset d along polyline v [B, V, 2]; s, d [B, ...] (any trailing
    shape) -> x, y, heading [B, ...]. Past either end: along the end segment."""
    u, length, cum = _segments(v)
    B = s.shape[0]
    sf = s.reshape(B, -1)
    idx = (torch.searchsorted(cum.contiguous(), sf.detach().contiguous()) - 1).clamp(0, u.shape[1] - 1)  # [B, N]
    g = lambda t: t.gather(1, idx[..., None].expand(-1, -1, 2))  # noqa: E731
    a, ui = g(v[:, :-1]), g(u)
    local = sf - cum.gather(1, idx)
    df = d.reshape(B, -1)
    x = a[..., 0] + local * ui[..., 0] - df * ui[..., 1]
    y = a[..., 1] + local * ui[..., 1] + df * ui[..., 0]
    head = torch.atan2(ui[..., 1], ui[..., 0])
    return x.view_as(s), y.view_as(s), head.view_as(s)


def _wrap(a: torch.Tensor) -> torch.Tensor:
    return torch.atan2(torch.sin(a), torch.cos(a))


def ego_route_poses(raw: torch.Tensor, ego: torch.Tensor, poses: torch.Tensor, valid: torch.Tensor,
                    relax_steps: float = 0.0) -> tuple:
    """raw [B, K, H, >=3] the ego's per-step (ds, dd, dyaw, ...) -> (x, y, yaw) [B, K, H, 3] in
    the ego's current frame, and has_route [B] (rows without a valid route token: use the
    paper's parametrisation). ego [B, 3] and the route tokens' poses [B, Q, 3] / valid [B, Q]
    in the scene frame. relax_steps > 0: the initial offset d0 decays as exp(-k / relax_steps)
    at step k (memoryless, so rollout_step's one step at a time matches forward)."""
    xy, yaw, n = route_in_ego_frame(poses, valid, ego)
    v = polyline(xy, yaw, n)
    s0, d0 = project_origin(v)
    _, _, h0 = frenet_to_xy(v, s0[:, None], d0[:, None])
    s = s0[:, None, None] + raw[..., 0].cumsum(-1)
    k = torch.arange(1, raw.shape[-2] + 1, dtype=raw.dtype, device=raw.device)
    keep = torch.exp(-k / relax_steps) if relax_steps > 0 else torch.ones_like(k)  # [H]
    d = d0[:, None, None] * keep + raw[..., 1].cumsum(-1)
    x, y, head = frenet_to_xy(v, s, d)
    out_yaw = _wrap(head - h0[:, :, None]) + raw[..., 2].cumsum(-1)
    return torch.stack([x, y, out_yaw], -1), n > 0


def route_tokens(ctx) -> tuple:
    """The route block of a network Context (the last block): poses [Bc, Q, 3], valid [Bv, Q]."""
    q = ctx.sizes["route"]
    return ctx.poses[:, ctx.poses.shape[1] - q:], ctx.valid[:, ctx.valid.shape[1] - q:]


def apply_to_ego(mean: torch.Tensor, raw: torch.Tensor, veh: torch.Tensor, ctx, relax_steps: float = 0.0) -> torch.Tensor:
    """Prediction mean [B, A, K, H, 4] with the ego's (x, y, yaw) replaced by its route-frame
    reading of raw [B, A, K, H, >=3] where the scene has route tokens."""
    B = veh.shape[0]
    poses, valid = route_tokens(ctx)
    xyz, has = ego_route_poses(raw[:, 0], veh[:, 0, :3], poses.expand(B, -1, -1), valid.expand(B, -1), relax_steps)
    ego = torch.where(has[:, None, None, None], torch.cat([xyz, mean[:, 0, ..., 3:]], -1), mean[:, 0])
    return torch.cat([ego[:, None], mean[:, 1:]], 1)


def first_step_ego(delta: torch.Tensor, raw0: torch.Tensor, veh: torch.Tensor, ctx, relax_steps: float = 0.0) -> torch.Tensor:
    """rollout_step's output delta [B, A, 4] with the ego's first step (dx, dy, dyaw in its
    current frame) from the route-frame reading of its raw step raw0 [B, >=3]."""
    B = veh.shape[0]
    poses, valid = route_tokens(ctx)
    xyz, has = ego_route_poses(raw0[:, None, None], veh[:, 0, :3], poses.expand(B, -1, -1), valid.expand(B, -1),
                               relax_steps)
    ego = torch.where(has[:, None], torch.cat([xyz[:, 0, 0], delta[:, 0, 3:]], -1), delta[:, 0])
    return torch.cat([ego[:, None], delta[:, 1:]], 1)
