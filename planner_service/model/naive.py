"""The P2DBM forward pass written as the paper's formula, pair by pair: the reference the
optimised network is tested against, and the baseline of `p2dbm bench planner`.

Per layer and pair (i, j): p_ij = W_2 relu(W_1 [x_ij, y_ij, cos, sin, type]) + b_2,
K_ij = W_k(LN(u_j) + p_ij), V_ij = W_v(LN(u_j) + p_ij) (paper III-B), every pair's keys and
values materialised at full width D; the static tokens are re-embedded and re-projected on
every call; every mode, step, std and logit is computed. Same weights and same slot choice
(every vehicle, the 50 nearest road points, every other token, masked beyond 50 m) as
`network.P2DBM`, none of its savings. Multimodal and unimodal models only.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import torch
from torch.nn import functional as F

from planner_service.model.network import CONTEXT, KINDS, P2DBM, Context, Prediction


def _slot_inputs(model: P2DBM, batch: dict) -> tuple:
    """-> tokens [B, T, D] (vehicles then context), per-pair inputs of the pose MLP
    [B, A, M, 4 + kinds], slot index [B, A, M] into the tokens, enc/dec masks [B, A, M]."""
    veh, vmask = batch["veh"], batch["veh_mask"]
    B, A = veh.shape[:2]
    toks, poses, valid, kinds = [], [], [], []
    for name in CONTEXT:
        a = batch[name]
        toks.append(model.embed[name](a[..., 3:]))
        poses.append(a[..., :3])
        valid.append(batch[name + "_mask"])
        kinds.append(torch.full((a.shape[1],), KINDS.index(name), dtype=torch.long))
    R = batch["road"].shape[1]
    cpose, cvalid, ckind = torch.cat(poses, 1), torch.cat(valid, 1), torch.cat(kinds)
    k = min(model.fc.road_neighbours, R)
    d = torch.cdist(veh[..., :2], cpose[:, :R, :2]).masked_fill(~cvalid[:, None, :R], float("inf"))
    road_idx = d.topk(k, dim=-1, largest=False).indices
    rest = torch.arange(R, cpose.shape[1])
    idx = torch.cat([torch.arange(A).expand(B, A, A), A + road_idx, (A + rest).expand(B, A, -1)], -1)
    bi = torch.arange(B)[:, None, None]
    pose = torch.cat([veh[..., :3], cpose], 1)[bi, idx]
    ok = torch.cat([vmask, cvalid], 1)[bi, idx]
    kind = torch.cat([torch.zeros(A, dtype=torch.long), ckind])[idx]
    xi, yi, ti = (veh[..., c, None] for c in range(3))
    dx, dy = pose[..., 0] - xi, pose[..., 1] - yi
    x_ij = torch.cos(ti) * dx + torch.sin(ti) * dy
    y_ij = -torch.sin(ti) * dx + torch.cos(ti) * dy
    th = pose[..., 2] - ti
    rel = torch.cat([torch.stack([x_ij, y_ij, torch.cos(th), torch.sin(th)], -1), F.one_hot(kind, len(KINDS)).float()], -1)
    base = ok & (x_ij ** 2 + y_ij ** 2 <= (model.fc.radius_m / model.fc.scale_m) ** 2)
    is_route, is_ego = kind == KINDS.index("route"), (torch.arange(A) == 0)[None, :, None]
    enc_route = is_ego if model.cfg.route_in_encoder else torch.zeros_like(is_ego)
    enc, dec = base & (~is_route | enc_route), base & (~is_route | is_ego)
    enc, dec = enc | ~enc.any(-1, keepdim=True), dec | ~dec.any(-1, keepdim=True)
    return torch.cat(toks, 1), rel, idx, enc, dec


def _attend(attn: Any, x: torch.Tensor, tokens: torch.Tensor, p: torch.Tensor, idx: torch.Tensor,
            mask: torch.Tensor) -> torch.Tensor:
    """x [B, A, K, D] queries; tokens [B, T, D]; p [B, A, M, D] pose embeddings of every pair."""
    B, A, K, D = x.shape
    H, dh = attn.heads, attn.dh
    u = attn.ln_mem(tokens)[torch.arange(B)[:, None, None], idx]  # [B, A, M, D]
    k_ij = attn.wk(u + p).view(B, A, -1, H, dh)  # [B, A, M, H, Dh]: one key per pair
    v_ij = attn.wv(u + p).view(B, A, -1, H, dh)
    q = attn.wq(attn.ln_q(x)).view(B, A, K, H, dh)
    s = torch.einsum("bakhd,bamhd->bahkm", q, k_ij) / math.sqrt(dh)
    a = s.masked_fill(~mask[:, :, None, None], float("-inf")).softmax(-1)
    o = torch.einsum("bahkm,bamhd->bakhd", a, v_ij).reshape(B, A, K, D)
    return x + attn.wo(o)


@torch.no_grad()
def naive_forward(model: P2DBM, batch: dict) -> Prediction:
    """The same `Prediction` as `model(batch)` (within float rounding), by the unfolded formula."""
    if model.cfg.variant == "cvae":
        raise ValueError("naive_forward covers the multimodal and unimodal variants")
    veh = batch["veh"]
    B, A = veh.shape[:2]
    ctx_tokens, rel, idx, enc_mask, dec_mask = _slot_inputs(model, batch)
    p = model.rel_w2(F.relu(model.rel_w1(rel)))  # [B, A, M, D]
    x = model._agents(veh)[:, :, None]
    for attn, ff in zip(model.enc_attn, model.enc_ff):
        x = ff(_attend(attn, x, torch.cat([x[:, :, 0], ctx_tokens], 1), p, idx, enc_mask))
    enc = x[:, :, 0]
    q = enc[:, :, None] + model._anchors(A)
    K = q.shape[2]
    for l, (attn, sa) in enumerate(zip(model.dec_attn, model.dec_self)):
        q = _attend(attn, q, torch.cat([enc, ctx_tokens], 1), p, idx, dec_mask)
        q = model.adapt_ego(sa(q.reshape(B * A, K, -1)).view(B, A, K, -1), l)
    mean, std = model._trajectories(model.traj_head(q).view(B, A, K, model.fc.horizon, 8))
    return Prediction(mean, std, model.logit_head(model.logit_queries(q))[..., 0])


@dataclass
class NaiveContext(Context):
    """A Context that also keeps the scene's feature batch (the naive pass re-embeds it)."""

    feats: dict | None = None


class NaiveModel:
    """Stands in for a P2DBM in the planner: every call runs `naive_forward` on the full
    batch, static tokens included. `encode_context` keeps the features; a context's per-rollout
    validity (`Context.valid` [B, Tc], e.g. route tokens re-selected per rollout) is honoured."""

    def __init__(self, model: P2DBM):
        self.model, self.cfg, self.fc = model, model.cfg, model.fc

    def encode_context(self, batch: dict) -> NaiveContext:
        c = self.model.encode_context(batch)
        return NaiveContext(**{f.name: getattr(c, f.name) for f in fields(Context)}, feats=batch)

    def __call__(self, batch: dict, context: Any = None) -> Prediction:
        B = batch["veh"].shape[0]
        return naive_forward(self.model, {k: v.expand(B, *v.shape[1:]) for k, v in batch.items()})

    def rollout_step(self, veh: torch.Tensor, vmask: torch.Tensor, ctx: NaiveContext, z: torch.Tensor,
                     decode: torch.Tensor | None = None) -> torch.Tensor:
        """As `P2DBM.rollout_step`, by the full naive pass (every vehicle decoded, then the
        rows `decode` picked)."""
        B, A = z.shape
        batch = {k: v.expand(B, *v.shape[1:]) for k, v in ctx.feats.items()}
        valid, off = ctx.valid.expand(B, -1), 0
        for name in CONTEXT:
            n = ctx.sizes[name]
            batch[name + "_mask"] = valid[:, off:off + n]
            off += n
        mean = self(dict(batch, veh=veh, veh_mask=vmask)).mean
        out = mean[torch.arange(B)[:, None], torch.arange(A)[None], z, 0]
        return out if decode is None else out[:, decode]
