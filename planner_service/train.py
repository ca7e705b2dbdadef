"""Training loop: AdamW (decay on Linear weights), cosine to zero per step, clipping; per epoch
train/val loss and forecasting metrics to a CSV and a PNG; a checkpoint after every epoch."""
from __future__ import annotations

import csv
import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from planner_service.data.episodes import manifest_hash
from planner_service.data.store import Store, ensure_store
from planner_service.model import checkpoint
from planner_service.model.config import Preset
from planner_service.model.features import to_tensors
from planner_service.model.loss import METRICS, loss, metric_sums
from planner_service.model.network import P2DBM, count_parameters, decay_groups

EVAL_SAMPLES = 8  # cvae: latents drawn from the prior for the K = 8 metrics


def forward_loss(model: P2DBM, batch: dict, kl_weight: float):
    fut = (batch["fut"], batch["fut_mask"])
    pred = model(batch, future=fut if model.cfg.variant == "cvae" else None)
    return pred, loss(pred, batch["fut"], batch["fut_mask"], batch["veh_mask"], kl_weight)


@torch.no_grad()
def evaluate(model: P2DBM, store: Store, batch_size: int, kl_weight: float, max_batches: int | None = None,
             progress: bool = False) -> dict[str, float]:
    """Validation loss and metrics (cvae metrics from EVAL_SAMPLES prior samples)."""
    model.eval()
    sums: dict[str, list[float]] = {k: [0.0, 0.0] for k in METRICS}
    total, n = 0.0, 0
    for i, raw in enumerate(tqdm(store.batches(batch_size), desc="val", leave=False, disable=not progress)):
        if max_batches is not None and i >= max_batches:
            break
        b = to_tensors(raw)
        pred, (l, _) = forward_loss(model, b, kl_weight)
        total, n = total + float(l), n + 1
        if model.cfg.variant == "cvae":
            pred = model(b, num_samples=EVAL_SAMPLES)
        for k, (s, c) in metric_sums(pred.mean, pred.logits, b["fut"], b["fut_mask"], b["veh_mask"],
                                      model.fc.scale_m).items():
            sums[k][0] += s
            sums[k][1] += c
    out = {"val_loss": total / max(n, 1)}
    out.update({k: s / max(c, 1.0) for k, (s, c) in sums.items()})
    return out


def _plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [r["epoch"] for r in rows]
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
    ax[0].plot(ep, [r["train_loss"] for r in rows], label="train")
    ax[0].plot(ep, [r["val_loss"] for r in rows], label="val")
    ax[0].set_title("loss")
    for k in ("minADE", "minFDE", "ADE_ml", "FDE_ml"):
        ax[1].plot(ep, [r[k] for r in rows], label=k)
    ax[1].set_title("val displacement (m)")
    ax[2].plot(ep, [r["mode_acc"] for r in rows])
    ax[2].set_title("val mode accuracy")
    for a in ax:
        a.set_xlabel("epoch")
        a.grid(alpha=0.3)
    ax[0].legend()
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def train(data_dir: Path, out: Path, preset: Preset, preset_name: str, max_samples: int | None = None,
          store_dir: Path | None = None, progress: bool = True, val_batches: int | None = 64,
          extra_meta: dict[str, Any] | None = None) -> dict[str, Any]:
    """Train from scratch; writes out (checkpoint), out.csv, out.png. Returns the final meta."""
    tc = preset.train
    torch.manual_seed(tc.seed)
    rng = np.random.default_rng(tc.seed)
    sdir = ensure_store(data_dir, preset.features, store_dir, progress=progress)
    tr, va = Store(sdir, "train"), Store(sdir, "val")
    subset = rng.permutation(len(tr))[:max_samples] if max_samples else None
    n_train = len(tr) if subset is None else len(subset)
    model = P2DBM(preset.model, preset.features)
    opt = torch.optim.AdamW(decay_groups(model, tc.weight_decay), lr=tc.lr, betas=tc.betas)
    steps = tc.epochs * math.ceil(n_train / tc.batch_size)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 0.5 * (1 + math.cos(math.pi * min(s, steps) / steps)))
    out = Path(out)
    csv_path, png_path = out.with_suffix(".csv"), out.with_suffix(".png")
    meta = {"preset": preset_name, "variant": preset.model.variant, "train": dataclasses.asdict(tc),
            "data": {"dir": str(data_dir), "manifest_sha256": manifest_hash(data_dir),
                     "train_samples": n_train, "val_samples": len(va)},
            "git_commit": checkpoint.git_commit(), "params": count_parameters(model), **(extra_meta or {})}
    rows: list[dict] = []
    t0 = time.time()
    for epoch in range(1, tc.epochs + 1):
        model.train()
        tl, tn, te = 0.0, 0, time.time()
        bar = tqdm(tr.batches(tc.batch_size, rng, subset), total=math.ceil(n_train / tc.batch_size),
                   desc=f"epoch {epoch}/{tc.epochs}", disable=not progress, unit="batch")
        for raw in bar:
            b = to_tensors(raw)
            _, (l, parts) = forward_loss(model, b, tc.kl_weight)
            if not torch.isfinite(l):
                raise FloatingPointError(f"non-finite loss at epoch {epoch}: {parts}")
            opt.zero_grad(set_to_none=True)
            l.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip)
            opt.step()
            sched.step()
            tl, tn = tl + float(l.detach()), tn + 1
            bar.set_postfix(loss=f"{tl / tn:.3f}")
        train_s = time.time() - te
        row = {"epoch": epoch, "train_loss": tl / max(tn, 1), "lr": sched.get_last_lr()[0],
               "train_samples_per_s": n_train / max(train_s, 1e-9)}
        row.update(evaluate(model, va, tc.batch_size, tc.kl_weight, val_batches))
        row["wall_s"] = time.time() - t0
        rows.append(row)
        with open(csv_path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(row))
            w.writeheader()
            w.writerows(rows)
        _plot(rows, png_path)
        meta.update(epochs_done=epoch, wall_s=row["wall_s"], final=row)
        checkpoint.save(out, model, meta)
        write_model_card(out.with_suffix(".md"), meta)
        if progress:
            tqdm.write(f"epoch {epoch}: " + " ".join(f"{k}={v:.4g}" for k, v in row.items() if k != "epoch"))
    return meta


def write_model_card(path: Path, meta: dict[str, Any]) -> None:
    """A markdown card beside the checkpoint: how it was made and how well it does."""
    f, d = meta["final"], meta["data"]
    manifest = Path(d["dir"]) / "manifest.json"
    collect = json.loads(manifest.read_text()).get("command", "?") if manifest.is_file() else "?"
    lines = [
        f"# {meta['preset']} / {meta['variant']} forecasting checkpoint", "",
        f"- collect: `{collect}` (manifest sha256 `{d['manifest_sha256'][:16]}`)",
        f"- train: `{meta.get('command', '?')}`",
        f"- git commit: `{meta['git_commit']}`; {meta['params']:,} parameters",
        f"- samples: {d['train_samples']} train, {d['val_samples']} val; epochs {meta['epochs_done']}; "
        f"wall time {meta['wall_s'] / 60:.1f} min; seed {meta['train']['seed']}", "",
        "| val metric (first val batches, m) | value |", "|---|---|",
        *(f"| {k} | {f[k]:.3f} |" for k in ("val_loss", "minADE", "minFDE", "ADE_ml", "FDE_ml", "mode_acc",
                                             "ego_minADE", "ego_minFDE")),
        "", "Full validation split vs constant velocity: `p2dbm forecast-eval --checkpoint THIS --data DIR`.",
    ]
    Path(path).write_text("\n".join(lines) + "\n")
