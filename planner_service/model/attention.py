"""Cross-attention with relative-pose keys and values, folded so per-pair work is narrow.

Paper III-B: K_ij = W_k(u_j + p_ij), V_ij = W_v(u_j + p_ij), p_ij = MLP(x_ij, y_ij, cos, sin).
The MLP's last layer is linear, p_ij = W_2 h_ij + b_2 with h_ij of width `rel_hidden`, so

    q_i . K_ij = q_i . W_k u_j  +  (W_k W_2)^T q_i . h_ij   (+ a term constant in j)
    sum_j a_ij V_ij = sum_j a_ij W_v u_j  +  (W_v W_2) sum_j a_ij h_ij  +  W_v b_2

Tokens are projected once per token; per pair only an h-wide dot product per head is left
(DESIGN.md, "Where the cost is"). The memory LayerNorm is applied to u_j (not u_j + p_ij),
which is what makes the fold exact.

Shapes: B batch, A agents (queries), K modes per agent, M memory slots per agent, T tokens in
the bank, H heads, Dh head width, h rel_hidden.
"""
from __future__ import annotations

import math

import torch
from torch import nn


class FeedForward(nn.Module):
    def __init__(self, dim: int, mult: int, dropout: float):
        super().__init__()
        self.net = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, dim * mult), nn.GELU(), nn.Dropout(dropout),
                                 nn.Linear(dim * mult, dim), nn.Dropout(dropout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.net(x)


class RelPoseCrossAttention(nn.Module):
    """Pre-LN cross-attention of agent queries over their own memory slots.

    `project(tokens)` gives the per-token keys/values of a bank [B, T, D] -> 2 x [B, T, H*Dh]
    (cacheable for static tokens); `forward` attends with gathered slots and pair hiddens.
    """

    def __init__(self, dim: int, heads: int, rel_w2: nn.Linear, dropout: float):
        super().__init__()
        self.heads, self.dh = heads, dim // heads
        self.ln_q, self.ln_mem = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.wq, self.wk, self.wv, self.wo = (nn.Linear(dim, dim) for _ in range(4))
        self.rel_w2 = [rel_w2]  # shared across layers; a list so it is not registered twice
        self.drop = nn.Dropout(dropout)

    def project(self, tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        u = self.ln_mem(tokens)
        return self.wk(u), self.wv(u)

    def _folded(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        w2 = self.rel_w2[0]
        fk = (self.wk.weight @ w2.weight).view(self.heads, self.dh, -1)  # [H, Dh, h]
        fv = (self.wv.weight @ w2.weight).view(self.heads, self.dh, -1)
        vb = self.wv.weight @ w2.bias  # [D]  W_v b_2, added to every output
        return fk, fv, vb

    def forward(self, x: torch.Tensor, kv: tuple[torch.Tensor, torch.Tensor], idx: torch.Tensor,
                hp: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """x [B, A, K, D] queries; kv 2 x [B, T, D] bank projections; idx [B, A, M] slot -> bank
        row; hp [B, A, M, h] pair hiddens; mask [B, A, M] bool (True = attend). -> [B, A, K, D]."""
        B, A, K, D = x.shape
        M, H, dh = idx.shape[-1], self.heads, self.dh
        fk, fv, vb = self._folded()
        q = self.wq(self.ln_q(x)).view(B, A, K, H, dh).transpose(2, 3)  # [B, A, H, K, Dh]
        # row gather on the flattened bank: ~15x faster on CPU than gather() with an expanded index
        T = kv[0].shape[1]
        rows = (idx + torch.arange(B, device=idx.device)[:, None, None] * T).reshape(-1)
        kg = kv[0].reshape(B * T, D).index_select(0, rows).view(B, A, M, H, dh)  # [B, A, M, H, Dh]
        vg = kv[1].reshape(B * T, D).index_select(0, rows).view(B, A, M, H, dh).transpose(2, 3)  # [B, A, H, M, Dh]
        qf = torch.einsum("bahkd,hdr->bahkr", q, fk).reshape(B, A, H * K, -1)  # [B, A, H*K, h]
        s = torch.einsum("bahkd,bamhd->bahkm", q, kg).reshape(B, A, H * K, M) + qf @ hp.transpose(-1, -2)  # [B, A, H*K, M]
        s = (s / math.sqrt(dh)).masked_fill(~mask[:, :, None, :], float("-inf"))
        a = self.drop(s.softmax(-1))
        ah = (a @ hp).view(B, A, H, K, -1)  # [B, A, H, K, h]: one h-wide sum per pair and head
        o = a.view(B, A, H, K, M) @ vg + torch.einsum("bahkr,hdr->bahkd", ah, fv)  # [B, A, H, K, Dh]
        o = o.transpose(2, 3).reshape(B, A, K, D) + vb
        return x + self.drop(self.wo(o))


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
