"""The P2DBM forecasting network (paper III-B; reference 2.2-2.5), one class for the three
variants: `multimodal` (K learned anchors), `unimodal` (K = 1) and `cvae` (a Gaussian latent in
place of the anchors, with a posterior that attends to the true future).

Input: a feature batch of torch tensors (planner_service.model.features, batch-first).
Output `Prediction`, per vehicle i and mode k, in **vehicle i's own current frame**, in the
featurizer's units (x, y and speed divided by 50, yaw in radians):
  mean, std [B, A, K, H, 4]  (x, y, yaw, speed - speed_now) at t = 0.5 s ... H * 0.5 s
  logits    [B, A, K]        mode logits (log P(z | x) up to a constant; zeros for cvae)

For the closed-loop planner: `encode_context(batch)` embeds and projects the static tokens
(road, lights, stops, pedestrians, route) once; `forward(batch, context=ctx)` then reuses them
for a batch of B rollouts (ctx built from one scene broadcasts over B).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from planner_service.model import route_frame
from planner_service.model.attention import CrossBlock, FeedForward, RelPoseCrossAttention, Slots
from planner_service.model.config import FeatureConfig, ModelConfig

CONTEXT = ("road", "lights", "stops", "peds", "route")
KINDS = ("veh",) + CONTEXT  # token type ids for the relative-pose MLP
# non-pose input columns per token type (pose = columns 0-2 always dropped: reference 2.2)
TYPE_INPUTS = {"ego": 4, "veh": 4, "road": 6, "lights": 5, "stops": 2, "peds": 3, "route": 1}


@dataclass
class Context:
    """Static tokens of a scene, embedded and projected once (per replan).
    poses [Bc, Tc, 3], valid [Bc, Tc], kind [Tc]; sizes: tokens per CONTEXT block;
    enc_kv / dec_kv: per layer, keys and values [Bc, Tc, 2D] (`RelPoseCrossAttention.project`)."""

    poses: torch.Tensor
    valid: torch.Tensor
    kind: torch.Tensor
    sizes: dict
    enc_kv: list
    dec_kv: list


@dataclass
class Frozen:
    """Every vehicle's keys and values in the t = 0 pass (`P2DBM.frozen_states`), standing in
    for the vehicles that a rollout step does not encode again: per encoder layer the
    projection of that layer's input, per decoder layer the projection of the encoding;
    [1, A, 2D] each. queries [n] long (increasing, the ego first): the vehicles that are
    encoded at every step."""

    enc_kv: list
    dec_kv: list
    queries: torch.Tensor


@dataclass
class Prediction:
    mean: torch.Tensor
    std: torch.Tensor
    logits: torch.Tensor
    post_mu: torch.Tensor | None = None  # cvae: posterior [B, A, latent]
    post_logstd: torch.Tensor | None = None


def _lin_relu(i: int, o: int) -> nn.Module:
    return nn.Sequential(nn.Linear(i, o), nn.ReLU())


def time_encoding(h: int, dim: int) -> torch.Tensor:
    """Sinusoidal encoding of steps 1..h -> [h, dim]."""
    t = torch.arange(1, h + 1, dtype=torch.float32)[:, None]
    f = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32) * (-math.log(1e4) / dim))
    pe = torch.zeros(h, dim)
    pe[:, 0::2], pe[:, 1::2] = torch.sin(t * f), torch.cos(t * f)
    return pe


class P2DBM(nn.Module):
    def __init__(self, cfg: ModelConfig, features: FeatureConfig = FeatureConfig()):
        super().__init__()
        self.cfg, self.fc = cfg, features
        D, L = cfg.dim, cfg.latent
        self.embed = nn.ModuleDict({k: _lin_relu(n, D) for k, n in TYPE_INPUTS.items()})
        self.rel_w1 = nn.Linear(4 + len(KINDS), cfg.rel_hidden)  # (x, y, cos, sin, one-hot type)
        self.rel_w2 = nn.Linear(cfg.rel_hidden, D)  # linear last layer: folded into W_k, W_v
        att = lambda: RelPoseCrossAttention(D, cfg.heads, self.rel_w2, cfg.dropout)  # noqa: E731
        self.enc_attn = nn.ModuleList(att() for _ in range(cfg.enc_layers))
        self.enc_ff = nn.ModuleList(FeedForward(D, cfg.ff_mult, cfg.dropout) for _ in range(cfg.enc_layers))
        self.dec_attn = nn.ModuleList(att() for _ in range(cfg.dec_layers))
        self.dec_self = nn.ModuleList(
            nn.TransformerEncoderLayer(D, cfg.heads, D * cfg.ff_mult, cfg.dropout, activation="gelu",
                                       batch_first=True, norm_first=True) for _ in range(cfg.dec_layers))
        self.traj_head = nn.Sequential(nn.LayerNorm(D), nn.Linear(D, features.horizon * 8))
        self.logit_head = nn.Sequential(nn.LayerNorm(D), nn.Linear(D, 1))
        self.apply(self._init)
        if cfg.variant == "cvae":
            self.z_proj = nn.Linear(L, D)
            self.post_embed = _lin_relu(5, D)
            self.post_blocks = nn.ModuleList(CrossBlock(D, cfg.heads, cfg.ff_mult, cfg.dropout)
                                             for _ in range(cfg.posterior_layers))
            self.post_out = nn.Sequential(nn.LayerNorm(D), nn.Linear(D, 2 * L))
            self.register_buffer("time_enc", time_encoding(features.horizon, D), persistent=False)
            for m in (self.z_proj, self.post_embed, self.post_blocks, self.post_out):
                m.apply(self._init)
        else:  # reference 2.4: two anchor sets, N(0, 1), not re-initialised
            self.anchors_ego = nn.Parameter(torch.randn(cfg.modes, D))
            self.anchors = nn.Parameter(torch.randn(cfg.modes, D))
        if cfg.ego_adapter:
            self.ego_adapter = nn.ModuleList(EgoAdapter(D, cfg.ego_adapter) for _ in range(cfg.dec_layers))
        if cfg.ego_logit_adapter:
            self.ego_logit_adapter = EgoAdapter(D, cfg.ego_logit_adapter)

    @staticmethod
    def _init(m: nn.Module) -> None:
        if isinstance(m, nn.Linear):  # reference 2.1: N(0, 0.02), zero bias
            nn.init.normal_(m.weight, 0.0, 0.02)
            if m.bias is not None:
                nn.init.zeros_(m.bias)

    # ---- static context: embedded and projected once ----
    def encode_context(self, batch: dict) -> Context:
        toks, poses, valid, kinds, sizes = [], [], [], [], {}
        for name in CONTEXT:
            a = batch[name]
            toks.append(self.embed[name](a[..., 3:]))
            poses.append(a[..., :3])
            valid.append(batch[name + "_mask"])
            kinds.append(torch.full((a.shape[1],), KINDS.index(name), dtype=torch.long, device=a.device))
            sizes[name] = a.shape[1]
        tok = torch.cat(toks, 1)
        return Context(torch.cat(poses, 1), torch.cat(valid, 1), torch.cat(kinds), sizes,
                       [layer.project(tok) for layer in self.enc_attn],
                       [layer.project(tok) for layer in self.dec_attn])

    # ---- per-agent memory slots: which tokens, their pair hiddens, masks ----
    def _slots(self, veh: torch.Tensor, vmask: torch.Tensor, ctx: Context, queries: torch.Tensor | None = None) -> Slots:
        """Slots of every agent: all A vehicles, its `road_neighbours` nearest road points,
        then every light, stop, pedestrian and route token, less the slots that no layer
        attends to (invalid or beyond the radius: their weight would be exactly 0), so M is the
        largest number of attended slots of any agent. Bank rows: vehicle j of batch row b is
        b*A + j; context token c of scene bc is B*A + bc*Tc + c (bc = 0 when one context
        serves all B rollouts). queries [n] long (increasing, the ego first; None = all A):
        the slots of these agents only, B * n rows (the keys are still all A vehicles)."""
        B, A = veh.shape[:2]
        dev = veh.device
        vq = veh if queries is None else veh[:, queries]  # the agents whose slots these are
        qidx = torch.arange(A, device=dev) if queries is None else queries
        n = vq.shape[1]
        Bc, Tc = ctx.poses.shape[:2]
        R = ctx.sizes["road"]
        k = min(self.fc.road_neighbours, R)
        cpose, cvalid = ctx.poses.expand(B, -1, -1), ctx.valid.expand(B, -1)
        d_road = torch.cdist(vq[..., :2], cpose[:, :R, :2])  # [B, n, R]
        d_road = d_road.masked_fill(~cvalid[:, None, :R], float("inf"))
        road_idx = _nearest_road(d_road, cvalid[:, :R], k) if Bc > 1 else d_road.topk(k, dim=-1, largest=False).indices
        n_rest = Tc - R
        bi = torch.arange(B, device=dev)[:, None, None]
        # columns in [A vehicles | Tc context tokens]
        cols = torch.cat([torch.arange(A, device=dev).expand(B, n, A), A + road_idx,
                          (A + R + torch.arange(n_rest, device=dev)).expand(B, n, n_rest)], 2)  # [B, n, M]
        # one context for all rows (the planner): a plain row gather, cheaper than [bi, road_idx]
        road_pose = (ctx.poses[0].index_select(0, road_idx.reshape(-1)).view(B, n, k, 3) if Bc == 1
                     else cpose[bi, road_idx])
        road_valid = ctx.valid[0][road_idx] if ctx.valid.shape[0] == 1 else cvalid[bi, road_idx]
        pose = torch.cat([veh[:, None, :, :3].expand(B, n, A, 3), road_pose,
                          cpose[:, None, R:].expand(B, n, n_rest, 3)], 2)  # [B, n, M, 3]
        valid = torch.cat([vmask[:, None].expand(B, n, A), road_valid,
                           cvalid[:, None, R:].expand(B, n, n_rest)], 2)  # [B, n, M]
        kind = torch.cat([torch.zeros(A, dtype=torch.long, device=dev),
                          torch.full((k,), KINDS.index("road"), dtype=torch.long, device=dev), ctx.kind[R:]])  # [M]
        # j's pose in i's frame (x, y in units of scale_m)
        xi, yi, ti = (vq[..., c, None] for c in range(3))
        dx, dy = pose[..., 0] - xi, pose[..., 1] - yi
        c, s = torch.cos(ti), torch.sin(ti)
        x_ij, y_ij, th = c * dx + s * dy, -s * dx + c * dy, pose[..., 2] - ti
        near = x_ij.square() + y_ij.square() <= (self.fc.radius_m / self.fc.scale_m) ** 2
        base = valid & near
        is_route = (kind == KINDS.index("route"))[None, None]
        is_ego = (qidx == 0)[None, :, None]
        enc_route = is_ego if self.cfg.route_in_encoder else torch.zeros_like(is_ego)
        enc_mask, dec_mask = base & (~is_route | enc_route), base & (~is_route | is_ego)
        # a query with nothing to attend to (padding) attends to everything: no NaN
        enc_mask = enc_mask | ~enc_mask.any(-1, keepdim=True)
        dec_mask = dec_mask | ~dec_mask.any(-1, keepdim=True)
        kind = kind.expand(B, n, -1)
        keep = enc_mask | dec_mask
        M = int(keep.sum(-1).max())
        if M < keep.shape[-1]:  # attended slots first (stable: same order), the rest dropped
            sel = torch.argsort((~keep).to(torch.uint8), dim=-1, stable=True)[..., :M]
            cols, kind, enc_mask, dec_mask, x_ij, y_ij, th = (
                t.gather(2, sel) for t in (cols, kind, enc_mask, dec_mask, x_ij, y_ij, th))
        rel = torch.stack([x_ij, y_ij, torch.cos(th), torch.sin(th)], -1)  # [B, n, M, 4]
        w1 = self.rel_w1.weight  # [h, 4 + kinds]: the one-hot type column is a bias per slot
        tb = w1[:, 4:].T + self.rel_w1.bias  # [kinds, h]: the bias of each token type
        hp = tb.index_select(0, kind.reshape(-1))  # [B*n*M, h], filled in place (no copies)
        hp = hp.addmm_(rel.reshape(-1, 4), w1[:, :4].T).relu_()
        # bank rows, then head-major rows of the [N * H, 2 Dh] view of the bank
        ctx_row = B * A + (torch.arange(B, device=dev) * Tc if Bc > 1 else torch.zeros(B, dtype=torch.long, device=dev))
        rows = torch.where(cols < A, (torch.arange(B, device=dev) * A)[:, None, None] + cols, ctx_row[:, None, None] + cols - A)
        H = self.cfg.heads
        rows = (rows[:, :, None, :] * H + torch.arange(H, device=dev)[:, None]).reshape(-1)  # [B*n*H*M]
        bias = lambda m: torch.zeros(B * n, 1, M, device=dev).masked_fill_(~m.view(B * n, 1, M), float("-inf"))  # noqa: E731
        return Slots(rows, cols, hp.reshape(B * n, M, -1), bias(enc_mask), bias(dec_mask))

    def _encode(self, veh: torch.Tensor, slots: Slots, ctx: Context, frozen: Frozen | None = None,
                kv_out: list | None = None) -> torch.Tensor:
        """-> the agents' encodings [B, A, D]. With `frozen` (slots of its queries only,
        `_slots`'s queries): only those n agents are encoded, [B, n, D]; the other vehicles'
        keys and values are the frozen ones. kv_out: collects every layer's keys and values of
        the agents [B, A, 2D] (`frozen_states`)."""
        x = self._agents(veh if frozen is None else veh[:, frozen.queries])[:, :, None]  # [B, A or n, 1, D] (the ego first)
        for l, (attn, ff) in enumerate(zip(self.enc_attn, self.enc_ff)):
            kv = attn.project(x[:, :, 0])
            if frozen is not None:
                kv = frozen.enc_kv[l].expand(veh.shape[0], -1, -1).index_copy(1, frozen.queries, kv)
            if kv_out is not None:
                kv_out.append(kv)
            x = ff(attn(x, kv, ctx.enc_kv[l], slots, slots.enc_bias))
        return x[:, :, 0]

    @torch.inference_mode()
    def frozen_states(self, batch: dict, ctx: Context, queries: torch.Tensor) -> Frozen:
        """The t = 0 keys and values of every vehicle of a scene (batch of 1), for
        `rollout_step(..., frozen=)` encoding the vehicles `queries` only."""
        veh, vmask = batch["veh"], batch["veh_mask"]
        enc_kv: list = []
        enc = self._encode(veh, self._slots(veh, vmask, ctx), ctx, kv_out=enc_kv)
        return Frozen(enc_kv, [attn.project(enc) for attn in self.dec_attn], queries)

    def _agents(self, veh: torch.Tensor) -> torch.Tensor:
        x = veh[..., 3:]
        is_ego = torch.zeros(veh.shape[1], 1, dtype=torch.bool, device=veh.device)
        is_ego[0] = True
        return torch.where(is_ego, self.embed["ego"](x), self.embed["veh"](x))  # [B, A, D]

    def posterior(self, enc: torch.Tensor, fut: torch.Tensor, fut_mask: torch.Tensor):
        """CVAE q(z | x, future): enc [B, A, D], fut [B, A, H, 4] -> mu, log_std [B, A, latent]."""
        B, A, D = enc.shape
        f = torch.stack([fut[..., 0], fut[..., 1], fut[..., 3], torch.cos(fut[..., 2]), torch.sin(fut[..., 2])], -1)
        mem = (self.post_embed(f) + self.time_enc).reshape(B * A, -1, D)
        pad = ~fut_mask.reshape(B * A, -1)
        pad = pad & ~pad.all(-1, keepdim=True)
        x = enc.reshape(B * A, 1, D)
        for blk in self.post_blocks:
            x = blk(x, mem, pad)
        mu, log_std = self.post_out(x).view(B, A, 2, -1).unbind(2)
        return mu, log_std.clamp(-6.0, 3.0)

    def forward(self, batch: dict, context: Context | None = None, future: tuple | None = None,
                num_samples: int = 1, z: torch.Tensor | None = None) -> Prediction:
        """future = (fut [B, A, H, 4], fut_mask [B, A, H]) for the CVAE posterior (training);
        without it a CVAE draws `num_samples` latents from the prior (or uses z [B, A, S, latent])."""
        cfg = self.cfg
        ctx = context if context is not None else self.encode_context(batch)
        veh, vmask = batch["veh"], batch["veh_mask"]
        B, A = veh.shape[:2]
        slots = self._slots(veh, vmask, ctx)
        enc = self._encode(veh, slots, ctx)  # [B, A, D]
        post = None
        if cfg.variant == "cvae":
            if z is None:
                if future is not None:
                    post = self.posterior(enc, *future)
                    z = (post[0] + post[1].exp() * torch.randn_like(post[0]))[:, :, None]
                else:
                    z = torch.randn(B, A, num_samples, cfg.latent, device=veh.device)
            q = enc[:, :, None] + self.z_proj(z)
        else:
            q = enc[:, :, None] + self._anchors(A)  # [B, A, K, D]
        K = q.shape[2]
        for l, (attn, sa) in enumerate(zip(self.dec_attn, self.dec_self)):
            q = attn(q, attn.project(enc), ctx.dec_kv[l], slots, slots.dec_bias)
            q = sa(q.reshape(B * A, K, -1)).view(B, A, K, -1)  # modes of one vehicle only
            q = self.adapt_ego(q, l)
        raw = self.traj_head(q).view(B, A, K, self.fc.horizon, 8)
        mean, std = self._trajectories(raw)
        if cfg.ego_route_frame:  # the ego's modes in the route's frame (route_frame.py)
            mean = route_frame.apply_to_ego(mean, raw, veh, ctx, cfg.ego_route_relax_s / self.fc.step_s)
        logits = self.logit_head(self.logit_queries(q))[..., 0] if cfg.variant != "cvae" else torch.zeros(B, A, K, device=veh.device)
        return Prediction(mean, std, logits, *(post or (None, None)))

    def adapt_ego(self, q: torch.Tensor, layer: int, has_ego: bool = True) -> torch.Tensor:
        """q [B, n, ...] after decoder layer `layer`, row 0 the ego's (if has_ego): the ego's row
        through its adapter (`ModelConfig.ego_adapter`), the others' rows untouched."""
        if not self.cfg.ego_adapter or not has_ego:
            return q
        return torch.cat([self.ego_adapter[layer](q[:, :1]), q[:, 1:]], 1)

    def logit_queries(self, q: torch.Tensor) -> torch.Tensor:
        """The decoder's output q [B, A, K, D] as the logit head reads it: the ego's row through
        its logit adapter (`ModelConfig.ego_logit_adapter`), if any."""
        if not self.cfg.ego_logit_adapter:
            return q
        return torch.cat([self.ego_logit_adapter(q[:, :1]), q[:, 1:]], 1)

    def _anchors(self, A: int) -> torch.Tensor:
        return torch.cat([self.anchors_ego[None], self.anchors[None].expand(A - 1, -1, -1)], 0)  # [A, K, D]

    @torch.inference_mode()
    def rollout_step(self, veh: torch.Tensor, vmask: torch.Tensor, ctx: Context, z: torch.Tensor,
                     decode: torch.Tensor | None = None, frozen: Frozen | None = None) -> torch.Tensor:
        """The closed-loop planner's per-step pass: the first predicted step (0.5 s) of mode
        z[b, a] of every vehicle, i.e. `forward(dict(feats, veh=veh, veh_mask=vmask),
        context=ctx).mean[b, a, z[b, a], 0]`, without the work nobody reads: the last decoder
        layer's self-attention query, output and feed-forward run for mode z only (its keys
        and values still see all K modes), the trajectory head for the first step's mean only,
        no mode logits, no stds. Multimodal models in eval mode.

        veh [B, A, 7], vmask [B, A] (the rollouts' current states), ctx from `encode_context`
        of the planned scene, z [B, A] long -> [B, A, 4] (dx, dy, dyaw, dspeed in each
        vehicle's current frame, featurizer units).

        decode [n] long (increasing vehicle indices; None = all A): only these vehicles are
        decoded and returned, [B, n, 4] in that order. The others are still encoded and
        attended to as keys: a vehicle's decoder reads the encodings of all vehicles but no
        other vehicle's decoder state (its self-attention runs over its own modes), so the
        decoded rows are those of the full pass (up to float rounding). The decoder with its
        K queries per vehicle is most of a pass (~85 % with 30 vehicles): a caller that needs
        some vehicles' steps only (the ego's is given by its candidate; vehicles that replay
        their forecast) skips theirs.

        Approximation (`P2DBMConfig.freeze_far`): with `frozen` (`frozen_states` of the planned
        scene; its queries [n] a superset of `decode`, default decode = queries), only the
        vehicles `frozen.queries` are encoded; the others enter every
        layer with their t = 0 keys and values (their token, not their pose: the pair terms
        use the rolled-out poses), and have no slots of their own."""
        if self.training or self.cfg.variant == "cvae":
            raise ValueError("rollout_step needs a multimodal or unimodal model in eval mode")
        B, A = veh.shape[:2]
        if frozen is not None:
            queries = frozen.queries
            slots = self._slots(veh, vmask, ctx, queries)
            enc = self._encode(veh, slots, ctx, frozen)  # [B, n, D]
            q = enc[:, :, None] + self._anchors(A)[queries]
            decode = queries if decode is None else decode
            pos, nq = torch.searchsorted(queries, decode), len(queries)
            keys = lambda l, attn: frozen.dec_kv[l].expand(B, -1, -1).index_copy(1, queries, attn.project(enc))  # noqa: E731
        else:
            slots = self._slots(veh, vmask, ctx)
            enc = self._encode(veh, slots, ctx)
            q = enc[:, :, None] + self._anchors(A)  # [B, A, K, D]
            pos, nq = decode, A
            keys = lambda l, attn: attn.project(enc)  # noqa: E731
        dec_slots = slots
        if decode is not None:
            q, z, dec_slots = q[:, pos], z[:, decode], _slot_rows(slots, pos, B, nq, self.cfg.heads)
        n, K, last = q.shape[1], q.shape[2], len(self.dec_attn) - 1
        has_ego = decode is None or int(decode[0]) == 0  # the ego's row is row 0 of q
        for l, (attn, sa) in enumerate(zip(self.dec_attn, self.dec_self)):
            q = attn(q, keys(l, attn), ctx.dec_kv[l], dec_slots, dec_slots.dec_bias)
            if l < last:
                q = self.adapt_ego(sa(q.reshape(B * n, K, -1)).view(B, n, K, -1), l, has_ego)
        x = _self_attend_one(self.dec_self[last], q.reshape(B * n, K, -1), z.reshape(-1))  # [Bn, D]
        x = self.adapt_ego(x.view(B, n, -1), last, has_ego).reshape(B * n, -1)
        ln, lin = self.traj_head
        out = F.linear(ln(x), lin.weight[:4], lin.bias[:4]).view(B, n, 4)  # step 0, mean: raw (dx, dy, dyaw, dv)
        if not self.cfg.ego_route_frame or (decode is not None and int(decode[0]) != 0):
            return out  # (without the ego in `decode` there is no ego row to re-read)
        return route_frame.first_step_ego(out, out[:, 0], veh, ctx, self.cfg.ego_route_relax_s / self.fc.step_s)

    def _trajectories(self, raw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-step deltas in the previous predicted waypoint's frame -> poses in the vehicle's
        current frame (reference 2.5). raw [..., H, 8] -> mean, std [..., H, 4]."""
        d, log_std = raw[..., :4], raw[..., 4:]
        yaw = d[..., 2].cumsum(-1)
        prev = yaw - d[..., 2]
        c, s = torch.cos(prev), torch.sin(prev)
        x = (c * d[..., 0] - s * d[..., 1]).cumsum(-1)
        y = (s * d[..., 0] + c * d[..., 1]).cumsum(-1)
        mean = torch.stack([x, y, yaw, d[..., 3].cumsum(-1)], -1)
        return mean, self.cfg.std_min + log_std.clamp(-7.0, 5.0).exp()


class EgoAdapter(nn.Module):
    """x + W2 gelu(W1 LN(x)), W2 and its bias zero at construction (the identity until trained)."""

    def __init__(self, dim: int, width: int):
        super().__init__()
        self.net = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, width), nn.GELU(), nn.Linear(width, dim))
        nn.init.normal_(self.net[1].weight, 0.0, 0.02)
        nn.init.zeros_(self.net[1].bias)
        nn.init.zeros_(self.net[3].weight)
        nn.init.zeros_(self.net[3].bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.net(x)


def _nearest_road(d_road: torch.Tensor, valid: torch.Tensor, k: int) -> torch.Tensor:
    """The k nearest road points of every agent, d_road [B, A, R], valid [B, R] (a prefix of
    each row), for a batch of scenes with their own contexts (training): per scene, `topk` over
    its valid points only, as that scene alone gets (trimmed to them), then padding columns
    (masked) if it has fewer than k. Road points often lie at equal distances (lanes that
    meet), and topk breaks such ties by where it runs, i.e. by how much padding follows: one
    topk over the padded batch would pick other points than the scene alone. -> [B, A, k]."""
    B, A, R = d_road.shape
    counts = valid.sum(1)
    n = counts.tolist()
    prefix = bool((valid == (torch.arange(R, device=valid.device) < counts[:, None])).all())
    if min(n) == R or not prefix:
        return d_road.topk(k, dim=-1, largest=False).indices
    out = []
    for b, nb in enumerate(n):
        kb = min(k, nb)
        idx = d_road[b, :, :nb].topk(kb, dim=-1, largest=False).indices if kb else d_road.new_zeros(A, 0, dtype=torch.long)
        if kb < k:  # padding columns after the valid ones (masked as invalid)
            idx = torch.cat([idx, (nb + torch.arange(k - kb, device=idx.device)).expand(A, -1)], 1)
        out.append(idx)
    return torch.stack(out)


def _slot_rows(slots: Slots, decode: torch.Tensor, B: int, A: int, heads: int) -> Slots:
    """The slots of the agents `decode` [n] of every batch row (the bank is unchanged: its
    rows still hold all A vehicles)."""
    M = slots.slots
    pick = lambda t: t.view(B, A, *t.shape[1:])[:, decode].reshape(-1, *t.shape[1:])  # noqa: E731
    rows = slots.rows.view(B, A, heads * M)[:, decode].reshape(-1)
    return Slots(rows, slots.cols[:, decode], pick(slots.hp), pick(slots.enc_bias), pick(slots.dec_bias))


def _self_attend_one(layer: nn.TransformerEncoderLayer, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """A pre-LN nn.TransformerEncoderLayer over the K modes of x [N, K, D], evaluated for the
    query of mode z [N] only (keys and values from all K) -> the output row [N, D] of mode z."""
    N, K, D = x.shape
    mha = layer.self_attn
    H = mha.num_heads
    h = layer.norm1(x)
    w, b = mha.in_proj_weight, mha.in_proj_bias
    kv = F.linear(h, w[D:], b[D:]).view(N, K, 2, H, D // H)  # [N, K, 2, H, Dh]
    rows = torch.arange(N, device=x.device)
    q = F.linear(h[rows, z], w[:D], b[:D]).view(N, H, 1, D // H)
    o = F.scaled_dot_product_attention(q, kv[:, :, 0].transpose(1, 2), kv[:, :, 1].transpose(1, 2))  # [N, H, 1, Dh]
    y = x[rows, z] + mha.out_proj(o.reshape(N, D))
    return y + layer.linear2(layer.activation(layer.linear1(layer.norm2(y))))


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def decay_groups(model: nn.Module, weight_decay: float) -> list[dict]:
    """AdamW groups: decay on nn.Linear weights only (reference 3.2)."""
    decay = {id(m.weight) for m in model.modules() if isinstance(m, nn.Linear)}
    params = list(model.parameters())
    return [{"params": [p for p in params if id(p) in decay], "weight_decay": weight_decay},
            {"params": [p for p in params if id(p) not in decay], "weight_decay": 0.0}]
