"""Loss (paper III-C; reference 3.1) and forecasting metrics.

Shapes: pred.mean/std [B, A, K, H, 4]; fut [B, A, H, 4]; fut_mask [B, A, H]; in the
featurizer's units (x, y, speed / 50). Metrics are in metres.
"""
from __future__ import annotations

import math

import torch

from planner_service.model.network import Prediction


def group_counts(fut_mask: torch.Tensor, veh_mask: torch.Tensor) -> tuple[float, float]:
    """(valid egos, valid others) of a batch: the denominators of `_split_mean`. A batch cut
    into chunks passes the whole batch's counts to `loss(..., counts=)` of every chunk, so the
    chunks' losses (and gradients) sum to the whole batch's."""
    valid = veh_mask & fut_mask.any(-1)
    return float(valid[:, :1].sum()), float(valid[:, 1:].sum())


def _split_mean(per_agent: torch.Tensor, valid: torch.Tensor, counts: tuple[float, float] | None = None) -> torch.Tensor:
    """0.5 * mean over valid egos + 0.5 * mean over valid others; an empty group adds 0
    (the reference's plain mean gives NaN with no other vehicles: reference 8, bug 5).
    counts: the (egos, others) to divide by (default: this batch's; see `group_counts`)."""
    v = valid.to(per_agent.dtype)
    total = per_agent.new_zeros(())
    for g, sl in enumerate((slice(0, 1), slice(1, None))):
        n = v[:, sl].sum() if counts is None else per_agent.new_tensor(counts[g])
        total = total + 0.5 * (per_agent[:, sl] * v[:, sl]).sum() / n.clamp(min=1.0)
    return total


def winners(mean: torch.Tensor, fut: torch.Tensor, fut_mask: torch.Tensor) -> torch.Tensor:
    """Per vehicle, the mode whose mean is closest to the truth: MSE summed over the 4 dims,
    averaged over valid steps (reference 3.1: by MSE, not NLL). -> [B, A] long."""
    m = fut_mask[:, :, None].to(mean.dtype)  # [B, A, 1, H]
    se = (mean - fut[:, :, None]).square().sum(-1)  # [B, A, K, H]
    mse = (se * m).sum(-1) / m.sum(-1).clamp(min=1.0)
    return mse.argmin(-1)


def loss(pred: Prediction, fut: torch.Tensor, fut_mask: torch.Tensor, veh_mask: torch.Tensor,
         kl_weight: float = 0.01, counts: tuple[float, float] | None = None,
         ego_logit_target: torch.Tensor | None = None) -> tuple[torch.Tensor, dict[str, float]]:
    """Total loss and its parts (floats). counts: (egos, others) to average over, when this
    batch is a chunk of a larger one (`group_counts` of the whole batch); default its own.
    ego_logit_target [B, 2] (mode, number of candidates; data/search_plans.py ego_choice): where
    the number is the model's K, the ego's mode logits learn that mode instead of the winner
    (the trajectories still learn from the winner)."""
    valid = veh_mask & fut_mask.any(-1)  # [B, A] vehicles with at least one future step
    fut = torch.where(fut_mask[..., None], fut, torch.zeros_like(fut))
    w = winners(pred.mean.detach(), fut, fut_mask)
    gi = w[:, :, None, None, None].expand(-1, -1, 1, *pred.mean.shape[3:])
    mu, std = pred.mean.gather(2, gi)[:, :, 0], pred.std.gather(2, gi)[:, :, 0]  # [B, A, H, 4]
    nll = ((fut - mu) / std).square() * 0.5 + std.log() + 0.5 * math.log(2 * math.pi)
    m = fut_mask.to(nll.dtype)
    nll = (nll.sum(-1) * m).sum(-1) / m.sum(-1).clamp(min=1.0)  # [B, A]
    per_agent = nll
    parts = {}
    if pred.logits.shape[-1] > 1:
        wc = w
        if ego_logit_target is not None:
            t = ego_logit_target.to(w.device).long()
            use = (t[:, 1] == pred.logits.shape[-1]) & (t[:, 0] >= 0)
            wc = w.clone()
            wc[:, 0] = torch.where(use, t[:, 0], w[:, 0])
        ce = torch.nn.functional.cross_entropy(pred.logits.flatten(0, 1), wc.flatten(), reduction="none")
        per_agent = per_agent + ce.view_as(nll)
        parts["ce"] = float(_split_mean(ce.view_as(nll), valid, counts).detach())
    total = _split_mean(per_agent, valid, counts)
    parts["nll"] = float(_split_mean(nll, valid, counts).detach())
    if pred.post_mu is not None:
        kl = 0.5 * (pred.post_mu.square() + (2 * pred.post_logstd).exp() - 1 - 2 * pred.post_logstd).sum(-1)
        kl_m = _split_mean(kl, valid, counts)
        total = total + kl_weight * kl_m
        parts["kl"] = float(kl_m.detach())
    return total, parts


METRICS = ("minADE", "minFDE", "ADE_ml", "FDE_ml", "mode_acc", "ego_minADE", "ego_minFDE")


def metric_sums(mean: torch.Tensor, logits: torch.Tensor, fut: torch.Tensor, fut_mask: torch.Tensor,
                veh_mask: torch.Tensor, scale_m: float = 50.0) -> dict[str, tuple[float, float]]:
    """Sums and counts (for exact averaging over batches) of: minADE / minFDE over the K modes,
    ADE / FDE of the most likely mode, mode accuracy (most likely == winner), and the ego's
    minADE / minFDE. ADE over vehicles with any valid step; FDE over vehicles valid at step H."""
    valid = veh_mask & fut_mask.any(-1)
    final = veh_mask & fut_mask[..., -1]
    m = fut_mask[:, :, None].to(mean.dtype)
    err = (mean[..., :2] - fut[:, :, None, :, :2]).norm(dim=-1) * scale_m  # [B, A, K, H]
    ade = (err * m).sum(-1) / m.sum(-1).clamp(min=1.0)  # [B, A, K]
    fde = err[..., -1]
    ml = logits.argmax(-1, keepdim=True)  # [B, A, 1]
    w = winners(mean, fut, fut_mask)
    vf, ff = valid.float(), final.float()
    out = {
        "minADE": ((ade.min(-1).values * vf).sum(), vf.sum()),
        "minFDE": ((fde.min(-1).values * ff).sum(), ff.sum()),
        "ADE_ml": ((ade.gather(-1, ml)[..., 0] * vf).sum(), vf.sum()),
        "FDE_ml": ((fde.gather(-1, ml)[..., 0] * ff).sum(), ff.sum()),
        "mode_acc": (((ml[..., 0] == w).float() * vf).sum(), vf.sum()),
        "ego_minADE": ((ade[:, 0].min(-1).values * vf[:, 0]).sum(), vf[:, 0].sum()),
        "ego_minFDE": ((fde[:, 0].min(-1).values * ff[:, 0]).sum(), ff[:, 0].sum()),
    }
    return {k: (float(s), float(n)) for k, (s, n) in out.items()}


def constant_velocity(veh: torch.Tensor, horizon: int, step_s: float) -> torch.Tensor:
    """Baseline: each vehicle keeps its speed and heading. veh [B, A, 7] -> mean [B, A, 1, H, 4]."""
    t = torch.arange(1, horizon + 1, dtype=veh.dtype, device=veh.device) * step_s
    x = veh[..., 3, None] * t  # speed / 50 * s = distance / 50
    zero = torch.zeros_like(x)
    return torch.stack([x, zero, zero, zero], -1)[:, :, None]
