"""Step 1 of the search: the model's t = 0 pass on the planned scene, and the route tokens
each rolled-out ego sees (scaled ego frame of the planned scene, see planner_service.world_model)."""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch

from planner_service.model.features import featurize, to_tensors
from planner_service.wire import Scene


@dataclass
class Forecast:
    """feats: the model's input (trimmed, batch of 1); ctx: the projected static context;
    mean [A, K, H, 4] and probs [A, K] of the t = 0 pass (scaled units). rollout_ctx: the same
    context with every route point of the scene (route_xy [Q, 2], scaled), from which each
    rollout step re-selects the route tokens of the moved ego (as the featurizer does at t = 0;
    reference 4.2); None when the rollouts keep the t = 0 ones."""

    feats: dict
    ctx: Any
    mean: Any
    probs: Any
    rollout_ctx: Any = None
    route_xy: Any = None


def forecast(model: Any, scene: Scene, reselect_route: bool = False) -> Forecast:
    f = to_tensors(featurize([scene], model.fc))
    ctx = model.encode_context(f)
    pred0 = model(f, context=ctx)
    out = Forecast(f, ctx, pred0.mean[0], torch.softmax(pred0.logits[0], -1))
    q = scene.route[scene.route_mask].astype(np.float32)
    if reselect_route and len(q):
        q[:, [0, 1, 3]] /= model.fc.scale_m  # the featurizer's units (x, y, lane width)
        route = torch.as_tensor(q)[None]
        fr = dict(f, route=route, route_mask=torch.ones(1, len(q), dtype=torch.bool))
        out.rollout_ctx, out.route_xy = model.encode_context(fr), route[0, :, :2]
    return out


def route_tokens(ego: Any, route_xy: Any, fc: Any) -> Any:
    """Which route points each rolled-out ego sees, by the featurizer's rule: points ahead of
    it within the radius, every route_stride-th of the nearest, at most route_points.
    ego [B, 7] (scaled), route_xy [Q, 2] (scaled) -> valid [B, Q] bool."""
    B, Q = ego.shape[0], route_xy.shape[0]
    c, s = torch.cos(ego[:, 2:3]), torch.sin(ego[:, 2:3])
    dx, dy = route_xy[None, :, 0] - ego[:, 0:1], route_xy[None, :, 1] - ego[:, 1:2]
    ahead_x = c * dx + s * dy
    d = torch.hypot(dx, dy)
    ahead = (ahead_x >= 0) & (d <= fc.radius_m / fc.scale_m)
    order = torch.where(ahead, d, torch.full_like(d, float("inf"))).argsort(dim=-1, stable=True)  # [B, Q]
    n = ahead.sum(-1, keepdim=True)  # [B, 1]
    picks = torch.arange(1, fc.route_points + 1) * fc.route_stride - 1  # [P]
    pos = torch.minimum(picks[None], (n - 1).clamp_min(0))  # [B, P]
    valid = torch.zeros(B, Q, dtype=torch.bool)
    valid.scatter_(1, order.gather(1, pos), True)
    return valid & (n > 0)


def with_route(fc: Forecast, ego: Any, feat_cfg: Any) -> Any:
    """The rollout context with the route tokens re-selected for every rolled-out ego [B, 7]."""
    ctx = fc.rollout_ctx
    B, Q = ego.shape[0], fc.route_xy.shape[0]
    valid = ctx.valid.expand(B, -1).clone()
    valid[:, -Q:] = route_tokens(ego, fc.route_xy, feat_cfg)  # route is the last context block
    return replace(ctx, valid=valid)


def rows(ctx: Any, keep: Any) -> Any:
    """A context whose per-rollout validity follows a subset `keep` [B] (mask or slice) of the rollouts."""
    return ctx if ctx.valid.shape[0] == 1 else replace(ctx, valid=ctx.valid[keep])
