"""`p2dbm train-plant`: train the PlanT baseline on a `p2dbm collect` directory (the same sample
store as the forecasting models)."""
from __future__ import annotations

import argparse
from pathlib import Path

from planner_service.errors import UserError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", type=Path, required=True, help="a `p2dbm collect` directory or a sample store")
    p.add_argument("--out", type=Path, required=True, help="checkpoint; OUT.csv and OUT.png beside it")
    p.add_argument("--epochs", type=int, default=50, help="epochs in all (with --resume: the new total; default 50)")
    p.add_argument("--batch-size", type=int, default=32, help="default 32 (PlanT's)")
    p.add_argument("--lr", type=float, default=1e-4, help="peak learning rate, cosine to zero (default 1e-4, PlanT's)")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads (default 2)")
    p.add_argument("--max-samples", type=int, help="at most N training samples (a seeded random subset)")
    p.add_argument("--resume", action="store_true", help="continue the run saved in --out")
    p.add_argument("--val-batches", type=int, help="validation batches per epoch (default: all)")
    p.add_argument("--seed", type=int, default=0, help="the model seed (default 0)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def main(args: argparse.Namespace) -> int:
    from planner_service.data.episodes import DataError  # lazy: torch, only for this command
    from planner_service.model.checkpoint import CheckpointError
    from planner_service.plant.train import train_plant

    if args.epochs < 1 or args.batch_size < 1 or args.lr <= 0:
        raise UserError("--epochs, --batch-size and --lr must be positive")
    command = "p2dbm train-plant " + " ".join(f"--{k.replace('_', '-')} {v}" if v is not True else f"--{k.replace('_', '-')}"
                                             for k, v in vars(args).items() if v not in (None, False))
    try:
        meta = train_plant(args.data, args.out, args.epochs, args.batch_size, args.lr, args.threads, args.max_samples,
                           args.resume, seed=args.seed, val_batches=args.val_batches, progress=not args.no_progress,
                           command=command)
    except (DataError, CheckpointError, ValueError) as e:
        raise UserError(str(e)) from None
    if not meta["epochs_this_call"]:
        print(f"{args.out}: all {meta['epochs_done']} epochs already done; pass a larger --epochs to train on")
    else:
        f = meta["final"]
        print(f"wrote {args.out} ({meta['params']:,} params, {meta['epochs_done']} epochs): "
              f"val ego ADE {f['ade_m']:.2f} m, FDE {f['fde_m']:.2f} m")
    return 0
