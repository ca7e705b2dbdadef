"""`p2dbm train`: train a forecasting checkpoint from a `p2dbm collect` directory."""
from __future__ import annotations

import argparse
import time
from pathlib import Path

from planner_service.model.config import PRESETS, VARIANTS


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", choices=sorted(PRESETS), default="cpu", help="model/optimiser sizes (default cpu)")
    p.add_argument("--variant", choices=VARIANTS, default="multimodal")
    p.add_argument("--data", type=Path, required=True, help="collection dir (output of p2dbm collect)")
    p.add_argument("--out", type=Path, required=True, help="checkpoint path; FILE.csv and FILE.png beside it")
    p.add_argument("--epochs", type=int, help="override the preset's epochs")
    p.add_argument("--max-samples", type=int, help="use at most N training samples (a seeded random subset)")
    p.add_argument("--batch-size", type=int, help="override the preset's batch size")
    p.add_argument("--lr", type=float, help="override the preset's peak learning rate")
    p.add_argument("--store", type=Path, help="sample store dir (default DATA/samples-<hash>, built if missing)")
    p.add_argument("--val-batches", type=int, default=64, help="validation batches per epoch (default 64)")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads (default 2)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def main(args: argparse.Namespace) -> int:
    from bridge.cli import UserError
    import torch

    from planner_service.data.episodes import DataError
    from planner_service.model.config import preset
    from planner_service.train import train

    torch.set_num_threads(args.threads)
    try:
        p = preset(args.preset, args.variant, epochs=args.epochs, batch_size=args.batch_size, lr=args.lr)
    except ValueError as e:
        raise UserError(str(e)) from None
    t0 = time.time()
    try:
        meta = train(args.data, args.out, p, args.preset, max_samples=args.max_samples, store_dir=args.store,
                     progress=not args.no_progress, val_batches=args.val_batches,
                     extra_meta={"command": "p2dbm train " + " ".join(_argv(args))})
    except DataError as e:
        raise UserError(str(e)) from None
    f = meta["final"]
    print(f"wrote {args.out} ({meta['params']:,} params, {meta['epochs_done']} epochs, {time.time() - t0:.0f} s): "
          f"val minADE {f['minADE']:.2f} m, minFDE {f['minFDE']:.2f} m, mode acc {f['mode_acc']:.2f}")
    return 0


def _argv(args: argparse.Namespace) -> list[str]:
    out = []
    for k, v in vars(args).items():
        if v is None or v is False:
            continue
        flag = "--" + k.replace("_", "-")
        out += [flag] if v is True else [flag, str(v)]
    return out
