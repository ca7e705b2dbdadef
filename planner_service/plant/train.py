"""Training PlanT by imitation on the forecasting model's sample store: the ego's logged future
(vehicle 0's `fut`), an L1 loss on its masked steps, AdamW with decay on Linear weights,
gradient clipping and a cosine schedule (PlanT's optimiser: lr 1e-4, betas (0.9, 0.95), decay
0.1, clip 1.0, batch 32, 50 epochs). Per epoch: validation ADE/FDE of the ego in metres to
OUT.csv and OUT.png, and the checkpoint (with the optimiser, so `--resume` continues).

    p2dbm train-plant --data DIR --out X.pt --epochs N
"""
from __future__ import annotations

import csv
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from planner_service.data.episodes import DataError
from planner_service.data.store import Store, ensure_store
from planner_service.model.checkpoint import CheckpointError, git_commit
from planner_service.model.config import FeatureConfig, from_dict
from planner_service.model.features import to_tensors
from planner_service.model.network import decay_groups
from planner_service.plant.model import PlanT, PlanTConfig, read_blob, save_plant

PLANT_FEATURES = FeatureConfig(route_points=12, route_stride=2)
"""The featurizer of the route-aware forecasting models (`p2dbm train --route-points 12
--route-stride 2`): 12 route tokens 4 m apart, so PlanT and they read the same store."""
YAW_WEIGHT = 0.2
SPEED_WEIGHT = 1.0
"""L1 weights of the yaw (rad) and speed-change (/ scale) terms against x and y (/ scale, 1 each;
ours: PlanT's loss is on x, y only, our Target also carries a speed)."""
BETAS, WEIGHT_DECAY, GRAD_CLIP = (0.9, 0.95), 0.1, 1.0  # PlanT's training config


def ego_l1(pred: torch.Tensor, fut: torch.Tensor, fut_mask: torch.Tensor,
           yaw_weight: float = YAW_WEIGHT, speed_weight: float = SPEED_WEIGHT) -> torch.Tensor:
    """Mean weighted L1 over the ego's valid future steps. pred [B, H, 4]; fut [B, A, H, 4],
    fut_mask [B, A, H] (the store's; the ego is vehicle 0)."""
    w = pred.new_tensor([1.0, 1.0, yaw_weight, speed_weight])
    m = fut_mask[:, 0].to(pred.dtype)  # [B, H]
    err = ((pred - fut[:, 0]).abs() * w).sum(-1)  # [B, H]
    return (err * m).sum() / m.sum().clamp(min=1.0)


def ego_errors(pred: torch.Tensor, fut: torch.Tensor, fut_mask: torch.Tensor, scale_m: float) -> dict[str, float]:
    """Sums for the ego's ADE (over valid steps) and FDE (at the last step, where valid), m."""
    d = torch.hypot(*(pred[..., :2] - fut[:, 0, :, :2]).unbind(-1)) * scale_m  # [B, H]
    m = fut_mask[:, 0]
    return {"ade_sum": float(d[m].sum()), "ade_n": float(m.sum()),
            "fde_sum": float(d[:, -1][m[:, -1]].sum()), "fde_n": float(m[:, -1].sum())}


@torch.no_grad()
def evaluate(model: PlanT, store: Store, batch_size: int, max_batches: int | None = None) -> dict[str, float]:
    """Validation loss and the ego's ADE/FDE (m) on the first max_batches batches (all: None)."""
    model.eval()
    tot, n, s = 0.0, 0, {"ade_sum": 0.0, "ade_n": 0.0, "fde_sum": 0.0, "fde_n": 0.0}
    for i, raw in enumerate(store.batches(batch_size)):
        if max_batches is not None and i >= max_batches:
            break
        b = to_tensors(raw)
        pred = model(b)
        tot, n = tot + float(ego_l1(pred, b["fut"], b["fut_mask"])), n + 1
        for k, v in ego_errors(pred, b["fut"], b["fut_mask"], model.fc.scale_m).items():
            s[k] += v
    return {"val_loss": tot / max(n, 1), "ade_m": s["ade_sum"] / max(s["ade_n"], 1.0),
            "fde_m": s["fde_sum"] / max(s["fde_n"], 1.0)}


def open_store(data: Path, fc: FeatureConfig = PLANT_FEATURES, progress: bool = True) -> Path:
    """A sample store directory as it is, or a `p2dbm collect` directory's store (built once
    with `fc` by the same code as `p2dbm train`)."""
    data = Path(data)
    if not data.is_dir():
        raise DataError(f"{data} is not a directory: pass a `p2dbm collect` output or a sample store")
    if (data / "meta.json").is_file():  # a store (a collection has manifest.json)
        return data
    return ensure_store(data, fc, progress=progress)


def _write_curve(rows: list[dict], out: Path) -> None:
    """OUT.csv (atomically) and OUT.png of the per-epoch rows."""
    import matplotlib  # here, not at the top: only a training run draws (start-up time of the planner side)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tmp = out.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[-1]))
        w.writeheader()
        w.writerows(rows)
    tmp.replace(out.with_suffix(".csv"))
    ep = [r["epoch"] for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.4))
    ax[0].plot(ep, [r["train_loss"] for r in rows], label="train")
    ax[0].plot(ep, [r["val_loss"] for r in rows], label="val")
    ax[0].set_title("PlanT L1 loss")
    ax[1].plot(ep, [r["ade_m"] for r in rows], label="ADE")
    ax[1].plot(ep, [r["fde_m"] for r in rows], label="FDE")
    ax[1].set_title("val ego displacement (m)")
    for a in ax:
        a.set_xlabel("epoch")
        a.grid(alpha=0.3)
        a.legend()
    fig.tight_layout()
    fig.savefig(out.with_suffix(".png"), dpi=90)
    plt.close(fig)


def _stores(data: Path, fc: FeatureConfig, progress: bool) -> tuple[Path, Store, Store]:
    sdir = open_store(data, fc, progress)
    try:
        return sdir, Store(sdir, "train"), Store(sdir, "val")
    except KeyError as e:
        raise DataError(f"sample store {sdir} has no {e} split: pass the collection directory instead") from None


def _train_epoch(model: PlanT, opt, sched, store: Store, order: np.ndarray, batch_size: int, desc: str,
                 progress: bool) -> float:
    """One pass over `order` (sample indices) in batches; -> the mean training loss."""
    model.train()
    loss_sum, n = 0.0, 0
    bar = tqdm(range(0, len(order), batch_size), desc=desc, disable=not progress, unit="batch")
    for s in bar:
        b = to_tensors(store.batch(order[s : s + batch_size]))
        loss = ego_l1(model(b), b["fut"], b["fut_mask"])
        if not torch.isfinite(loss):
            raise FloatingPointError(f"non-finite PlanT loss ({desc})")
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), GRAD_CLIP)
        opt.step()
        sched.step()
        loss_sum, n = loss_sum + float(loss.detach()), n + 1
        bar.set_postfix(loss=f"{loss_sum / n:.4f}")
    return loss_sum / max(n, 1)


def train_plant(data: Path | str, out_ckpt: Path | str, epochs: int = 50, batch_size: int = 32, lr: float = 1e-4,
                threads: int = 2, max_samples: int | None = None, resume: bool = False,
                cfg: PlanTConfig = PlanTConfig(), fc: FeatureConfig = PLANT_FEATURES, seed: int = 0,
                val_batches: int | None = None, progress: bool = True, command: str = "",
                stop_after_epochs: int | None = None) -> dict[str, Any]:
    """Train (or with resume=True continue the run saved in out_ckpt up to `epochs` in all:
    the cosine schedule then spans the new total); `data`: a collection or a sample store
    directory. Writes out_ckpt after every epoch, OUT.csv and OUT.png. `stop_after_epochs`
    ends this call after that many epochs, as an interruption would (for tests). Returns
    the checkpoint's meta."""
    if epochs < 1 or batch_size < 1 or lr <= 0:
        raise ValueError("epochs, batch_size and lr must be positive")
    if threads > 0:
        torch.set_num_threads(threads)
    out = Path(out_ckpt)
    old = read_blob(out) if resume else None
    if old is not None:  # the run's settings, not the arguments' (only `epochs` extends it)
        om = old["meta"]
        if "train_state" not in old:
            raise CheckpointError(f"checkpoint {out} holds no training state: it cannot be resumed")
        cfg, fc = from_dict(PlanTConfig, om["plant"]), from_dict(FeatureConfig, om["features"])
        batch_size, lr, seed, max_samples = om["batch_size"], om["lr"], om["seed"], om["max_samples"]
    sdir, tr, va = _stores(Path(data), fc, progress)
    fc = tr.features
    torch.manual_seed(seed)
    subset = np.random.default_rng(seed).permutation(len(tr))[:max_samples] if max_samples else np.arange(len(tr))
    model = PlanT(cfg, fc)
    opt = torch.optim.AdamW(decay_groups(model, WEIGHT_DECAY), lr=lr, betas=BETAS)
    per_epoch = math.ceil(len(subset) / batch_size)
    total = epochs * per_epoch
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 0.5 * (1 + math.cos(math.pi * min(s, total) / total)))
    meta: dict[str, Any] = {
        "command": command, "git_commit": git_commit(), "epochs": epochs, "batch_size": batch_size, "lr": lr,
        "seed": seed, "max_samples": max_samples, "params": sum(p.numel() for p in model.parameters()),
        "data": {"dir": str(data), "store": str(sdir), "manifest_sha256": tr.meta.get("manifest_sha256", ""),
                 "train_samples": len(subset), "val_samples": len(va)},
        "epochs_done": 0, "rows": []}
    if old is not None:
        if om["data"]["train_samples"] != len(subset):
            raise CheckpointError(f"checkpoint {out} was trained on {om['data']['train_samples']} samples of "
                                  f"{om['data']['dir']}, here {len(subset)}: resume with its --data")
        model.load_state_dict(old["state_dict"])
        opt.load_state_dict(old["train_state"]["optimizer"])
        sched.load_state_dict(old["train_state"]["scheduler"])
        torch.set_rng_state(old["train_state"]["torch_rng"])
        meta.update(epochs_done=om["epochs_done"], rows=om["rows"], final=om.get("final"), command=om["command"],
                    resumed=om.get("resumed", []) + [command])
    t0 = time.time() - (meta["rows"][-1]["wall_s"] if meta["rows"] else 0.0)
    todo = range(meta["epochs_done"] + 1, epochs + 1)
    todo = todo[:stop_after_epochs] if stop_after_epochs is not None else todo
    for epoch in todo:
        order = np.random.default_rng([seed, epoch]).permutation(subset)
        loss = _train_epoch(model, opt, sched, tr, order, batch_size, f"PlanT epoch {epoch}/{epochs}", progress)
        row = {"epoch": epoch, "train_loss": loss, "lr": sched.get_last_lr()[0],
               **evaluate(model, va, batch_size, val_batches), "wall_s": time.time() - t0}
        meta["rows"].append(row)
        meta.update(epochs_done=epoch, final=row)
        state = {"optimizer": opt.state_dict(), "scheduler": sched.state_dict(), "torch_rng": torch.get_rng_state()}
        save_plant(out, model, meta, state)
        _write_curve(meta["rows"], out)
        if progress:
            tqdm.write(f"epoch {epoch}: " + " ".join(f"{k}={v:.4g}" for k, v in row.items() if k != "epoch"))
    return {**meta, "epochs_this_call": len(todo)}
