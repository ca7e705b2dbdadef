"""Cross-attention with relative-pose keys and values, folded so per-pair work is narrow.

Paper III-B: K_ij = W_k(u_j + p_ij), V_ij = W_v(u_j + p_ij), p_ij = MLP(x_ij, y_ij, cos, sin).
The MLP's last layer is linear, p_ij = W_2 h_ij + b_2 with h_ij of width `rel_hidden`, so

    q_i . K_ij = q_i . W_k u_j  +  (W_k W_2)^T q_i . h_ij   (+ a term constant in j)
    sum_j a_ij V_ij = sum_j a_ij W_v u_j  +  (W_v W_2) sum_j a_ij h_ij  +  W_v b_2

Tokens are projected once per token; per pair only an h-wide dot product per head is left
(the cost is in the per-pair work: M memory slots per query, against one projection per
token). The memory LayerNorm is applied to u_j (not u_j + p_ij),
which is what makes the fold exact. `planner_service.model.naive` computes the unfolded
formula pair by pair; the tests hold the two equal.

How the work is laid out (it decides the speed on a CPU, not the FLOPs):
  * the query and its folded relative part (W_k W_2)^T q come out of one matmul, W_q and the
    fold merged into one weight; 1/sqrt(Dh) is folded in too (a power of two for Dh = 16);
  * keys and values of a bank row are stored head-major, [H, (k | v), Dh], and one
    `index_select` gathers every slot of every query straight into the [BA, H, M, 2 Dh]
    layout the batched matmuls read: no permuted copy of the per-pair tensors;
  * the relative hiddens h_ij enter the scores by one in-place `baddbmm` and leave the
    values through the output projection, W_o and W_v W_2 merged into one weight.

Shapes: B batch, A agents (queries), K modes per agent, M memory slots per agent, N bank rows,
H heads, Dh head width, h rel_hidden, BA = B * A.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F


@dataclass
class Slots:
    """What every query attends to, shared by all layers of one forward pass.
    rows [BA * H * M]: the bank row (head-major) of every slot, bank = [B*A vehicle rows |
    Bc*Tc context rows]; cols [B, A, M]: the slot's column in [A vehicles | Tc context tokens];
    hp [BA, M, h] pair hiddens; enc_bias / dec_bias [BA, 1, M]: 0 where attended, -inf where
    masked."""

    rows: torch.Tensor
    cols: torch.Tensor
    hp: torch.Tensor
    enc_bias: torch.Tensor
    dec_bias: torch.Tensor

    @property
    def slots(self) -> int:
        return self.hp.shape[1]


class FeedForward(nn.Module):
    def __init__(self, dim: int, mult: int, dropout: float):
        super().__init__()
        self.net = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, dim * mult), nn.GELU(), nn.Dropout(dropout),
                                 nn.Linear(dim * mult, dim), nn.Dropout(dropout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.net(x)


class RelPoseCrossAttention(nn.Module):
    """Pre-LN cross-attention of agent queries over their own memory slots.

    `project(tokens)` gives the per-token keys and values of a bank [..., D] -> [..., 2D]
    (head-major, cacheable for static tokens); `forward` attends through `Slots`.
    """

    train_path = "split"
    """How the K > 1 (decoder) attention gathers its slots under autograd, i.e. in training;
    both give the same values. "gather": as in inference (no grad), every slot's keys and
    values in one `index_select` into [BA, H, M, 2 Dh] (its backward zero-fills and copies
    both halves of that large tensor); "split": keys and values from two banks, so the
    backward scatters into the small banks (~1.4x faster training steps)."""

    def __init__(self, dim: int, heads: int, rel_w2: nn.Linear, dropout: float):
        super().__init__()
        self.heads, self.dh = heads, dim // heads
        self.ln_q, self.ln_mem = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.wq, self.wk, self.wv, self.wo = (nn.Linear(dim, dim) for _ in range(4))
        self.rel_w2 = [rel_w2]  # shared across layers; a list so it is not registered twice
        self.drop = nn.Dropout(dropout)
        self._weight_cache: dict = {}  # `_cached`: merged weights of the gradient-free passes

    def project(self, tokens: torch.Tensor) -> torch.Tensor:
        """tokens [..., D] -> keys and values [..., H * 2 * Dh] (per head: Dh keys, Dh values)."""
        w, b = self._cached("kv", self._kv_weights)
        return F.linear(self.ln_mem(tokens), w, b)

    def _kv_weights(self) -> tuple[torch.Tensor, torch.Tensor]:
        H, dh, D = self.heads, self.dh, self.dh * self.heads
        w = torch.stack([self.wk.weight.view(H, dh, D), self.wv.weight.view(H, dh, D)], 1).reshape(2 * D, D)
        b = torch.stack([self.wk.bias.view(H, dh), self.wv.bias.view(H, dh)], 1).reshape(2 * D)
        return w, b

    def _cached(self, name: str, make) -> tuple:
        """make()'s merged weights, computed once while no parameter they come from changes
        (without gradients only: the planner's passes; a training step builds them anew).
        The key is every source parameter's storage and version counter, which every in-place
        update (an optimiser step, load_state_dict) bumps: the same weights, bit for bit."""
        if torch.is_grad_enabled():
            return make()
        src = (self.wq, self.wk, self.wv, self.wo, self.rel_w2[0])
        key = tuple((t.data_ptr(), t._version) for m in src for t in (m.weight, m.bias))
        hit = self._weight_cache.get(name)
        if hit is None or hit[0] != key:
            hit = self._weight_cache[name] = (key, make())
        return hit[1]

    def folded(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """-> W, b of [q | (W_k W_2)^T q] / sqrt(Dh) (per head), and W, b of the output
        projection over [o | sum_j a_ij h_ij] (per head), W_v W_2 and W_v b_2 folded in."""
        H, dh, D = self.heads, self.dh, self.dh * self.heads
        w2 = self.rel_w2[0]
        fk = (self.wk.weight @ w2.weight).view(H, dh, -1)  # [H, Dh, h]
        fv = (self.wv.weight @ w2.weight).view(H, dh, -1)
        wq, bq = self.wq.weight.view(H, dh, D), self.wq.bias.view(H, dh)
        scale = 1.0 / math.sqrt(dh)
        w_in = torch.cat([wq, torch.einsum("hdr,hdc->hrc", fk, wq)], 1).reshape(-1, D) * scale
        b_in = torch.cat([bq, torch.einsum("hdr,hd->hr", fk, bq)], 1).reshape(-1) * scale
        wo = self.wo.weight.view(D, H, dh)
        w_out = torch.cat([wo, torch.einsum("chd,hdr->chr", wo, fv)], 2).reshape(D, -1)
        b_out = self.wo.bias + self.wo.weight @ (self.wv.weight @ w2.bias)
        return w_in, b_in, w_out, b_out

    def forward(self, x: torch.Tensor, veh_kv: torch.Tensor, ctx_kv: torch.Tensor, slots: Slots,
                bias: torch.Tensor) -> torch.Tensor:
        """x [B, A, K, D] queries; veh_kv [B, A', 2D] and ctx_kv [Bc, Tc, 2D] `project`ed
        tokens (Bc = 1: one context for all B; A' >= A: the queries may be a subset of the
        vehicles, `P2DBM.rollout_step`'s `decode` and `frozen`); slots of the B*A agents; bias
        [BA, 1, M] (slots.enc_bias or dec_bias). -> [B, A, K, D]."""
        B, A, K, D = x.shape
        BA, H, dh, M = B * A, self.heads, self.dh, slots.slots
        w_in, b_in, w_out, b_out = self._cached("folded", self.folded)
        qq = F.linear(self.ln_q(x), w_in, b_in).view(BA, K, H, -1).transpose(1, 2).contiguous()  # [BA, H, K, Dh+h]
        q, qf = qq[..., :dh], qq[..., dh:]
        if K == 1:  # one query per agent: scores against every token, no per-pair gather of keys
            return x + self.drop(F.linear(self._dense(q, qf, veh_kv, ctx_kv, slots, bias), w_out, b_out)).view(B, A, 1, D)
        path = self.train_path if torch.is_grad_enabled() and (qq.requires_grad or ctx_kv.requires_grad) else "gather"
        bank = torch.cat([veh_kv.reshape(-1, veh_kv.shape[-1]), ctx_kv.reshape(-1, ctx_kv.shape[-1])])  # [N, 2D]
        if path == "split":  # keys and values gathered from two banks: the backward scatters into
            kv = bank.view(-1, H, 2, dh)  # the small banks, not into both halves of one large gather
            gk = kv[:, :, 0].reshape(-1, dh).index_select(0, slots.rows).view(BA, H, M, dh)
            gv = kv[:, :, 1].reshape(-1, dh).index_select(0, slots.rows).view(BA, H, M, dh)
        else:
            g = bank.view(-1, 2 * dh).index_select(0, slots.rows).view(BA, H, M, 2 * dh)  # [BA, H, M, 2 Dh]
            gk, gv = g[..., :dh], g[..., dh:]
        s = torch.matmul(q, gk.transpose(-1, -2)).view(BA, H * K, M)  # [BA, H*K, M]
        s = s.baddbmm_(qf.reshape(BA, H * K, -1), slots.hp.transpose(-1, -2)).add_(bias)
        a = self.drop(s.softmax(-1))
        o = torch.matmul(a.view(BA, H, K, M), gv)  # [BA, H, K, Dh]
        ah = torch.bmm(a, slots.hp).view(BA, H, K, -1)  # [BA, H, K, h]: one h-wide sum per pair and head
        o = torch.cat([o, ah], -1).transpose(1, 2).reshape(B, A, K, -1)  # [B, A, K, H*(Dh+h)]
        return x + self.drop(F.linear(o, w_out, b_out))

    def _dense(self, q: torch.Tensor, qf: torch.Tensor, veh_kv: torch.Tensor, ctx_kv: torch.Tensor,
               slots: Slots, bias: torch.Tensor) -> torch.Tensor:
        """K = 1: q [BA, H, 1, Dh], qf [BA, H, 1, h]. Scores of every agent against all
        A + Tc tokens of its row (small for one query per agent), then the slots' columns are
        picked out; the weights go back to token columns for one dense matmul with the values.
        -> [BA, H * (Dh + h)] (the input of the merged output projection)."""
        B, A, M = slots.cols.shape  # A queries (a subset of the A' >= A vehicles of veh_kv: `_slots`'s queries)
        H, dh = self.heads, self.dh
        Bc, Tc = ctx_kv.shape[:2]
        kv = torch.cat([veh_kv.view(B, veh_kv.shape[1], H, 2 * dh), ctx_kv.view(Bc, Tc, H, 2 * dh).expand(B, -1, -1, -1)], 1)
        kv = kv.transpose(1, 2)  # [B, H, A' + Tc, 2 Dh]
        qb = q.view(B, A, H, dh).transpose(1, 2)  # [B, H, A, Dh]
        dense = torch.matmul(qb, kv[..., :dh].transpose(-1, -2))  # [B, H, A, A' + Tc]
        cols = slots.cols[:, None].expand(B, H, A, M)
        s = dense.gather(3, cols).transpose(1, 2).reshape(B * A, H, M)  # [BA, H, M]
        s = s.baddbmm_(qf.view(B * A, H, -1), slots.hp.transpose(-1, -2)).add_(bias)
        a = self.drop(s.softmax(-1))  # [BA, H, M]
        w = torch.zeros_like(dense).scatter_(3, cols, a.view(B, A, H, M).transpose(1, 2))  # [B, H, A, A' + Tc]
        o = torch.matmul(w, kv[..., dh:]).transpose(1, 2).reshape(B * A, H, dh)  # [BA, H, Dh]
        ah = torch.bmm(a, slots.hp)  # [BA, H, h]
        return torch.cat([o, ah], -1).view(B, A, -1)


class CrossBlock(nn.Module):
    """Plain pre-LN cross-attention + feed-forward (the CVAE posterior over future tokens)."""

    def __init__(self, dim: int, heads: int, ff_mult: int, dropout: float):
        super().__init__()
        self.ln_q, self.ln_mem = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.attn = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        self.ff = FeedForward(dim, ff_mult, dropout)

    def forward(self, x: torch.Tensor, mem: torch.Tensor, pad: torch.Tensor) -> torch.Tensor:
        """x [N, 1, D], mem [N, S, D], pad [N, S] bool (True = ignore)."""
        m = self.ln_mem(mem)
        x = x + self.attn(self.ln_q(x), m, m, key_padding_mask=pad, need_weights=False)[0]
        return self.ff(x)
