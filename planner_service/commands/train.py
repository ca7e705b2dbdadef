"""`p2dbm train`: train a forecasting checkpoint from a `p2dbm collect` directory."""
from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

from planner_service.data.episodes import DataError
from planner_service.errors import UserError
from planner_service.model.config import PRESETS, VARIANTS, preset
from planner_service.planners import set_torch_threads


RUN_SETTINGS = ("preset", "variant", "max_samples", "batch_size", "lr", "init", "route_points", "route_stride",
                "route_encoder", "ego_route_frame", "no_bucket", "ego_target", "train_only", "ego_adapter", "ego_logit_adapter")
"""Options that define a run: taken from the checkpoint with --resume (giving them is an error)."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", choices=sorted(PRESETS), help="model/optimiser sizes (default cpu)")
    p.add_argument("--variant", choices=VARIANTS, help="default multimodal")
    p.add_argument("--data", type=Path, help="collection dir (output of p2dbm collect); with --resume, default: the run's")
    p.add_argument("--out", type=Path, help="checkpoint path; FILE.csv, FILE.png and FILE.md beside it")
    p.add_argument("--resume", type=Path, metavar="CKPT",
                   help="continue the run saved in CKPT (optimiser, schedule, RNG, curve); writes CKPT")
    p.add_argument("--new-data", action="store_true",
                   help="with --resume: go on although --data is not the run's collection (same episodes, other files)")
    p.add_argument("--init", type=Path, metavar="CKPT", help="a new run starting from CKPT's weights")
    p.add_argument("--epochs", type=int, help="override the preset's epochs (with --resume: the run's new total)")
    p.add_argument("--save-every", type=int, default=500, help="also checkpoint every N optimiser steps (default 500)")
    p.add_argument("--max-samples", type=int, help="use at most N training samples (a seeded random subset)")
    p.add_argument("--batch-size", type=int, help="override the preset's batch size")
    p.add_argument("--lr", type=float, help="override the preset's peak learning rate")
    p.add_argument("--route-points", type=int, help="route tokens the ego sees (default 4)")
    p.add_argument("--route-stride", type=int, help="every N-th 2 m route point (default 5: 10 m apart)")
    p.add_argument("--route-encoder", action="store_true", help="the ego also attends to the route in the encoder")
    p.add_argument("--ego-route-frame", action="store_true",
                   help="the ego's modes are progress and offset along its route (ours; default: the paper's deltas)")
    p.add_argument("--ego-target", choices=("logged", "plan", "choice"),
                   help="what the ego's modes learn: its logged future (default); where the collection has "
                        "the driver's targets (a search planner's), the trajectory the search planned (plan), "
                        "or, for the mode logits, the mode the search chose (choice: a p2dbm driver on this model)")
    p.add_argument("--ego-adapter", type=int, metavar="WIDTH",
                   help="a residual MLP of this width on the ego's mode queries after every decoder layer "
                        "(its own weights; default none)")
    p.add_argument("--ego-logit-adapter", type=int, metavar="WIDTH",
                   help="a residual MLP of this width on the ego's mode queries before the logit head only "
                        "(default none)")
    p.add_argument("--train-only", choices=("all", "ego-modes", "ego-logits"),
                   help="what the run trains: every weight (default); only the ego's anchors and adapter "
                        "(ego-modes: the others' forecasts stay those of --init); only the ego's logit adapter "
                        "(ego-logits: every trajectory stays that of --init)")
    p.add_argument("--no-bucket", action="store_true", help="random batches (default: batches of similar scene size)")
    p.add_argument("--store", type=Path, help="sample store dir (default DATA/samples-<hash>, built if missing)")
    p.add_argument("--val-batches", type=int, default=64, help="validation batches per epoch (default 64)")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads (default 2)")
    p.add_argument("--chunks", type=int, default=0,
                   help="cut each batch into N pieces of similar scene size, run on --threads Python threads of "
                        "one torch thread each (same gradient up to rounding; default 0: as many as --threads)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def _new_preset(args: argparse.Namespace):
    p = preset(args.preset or "cpu", args.variant or "multimodal", epochs=args.epochs, batch_size=args.batch_size,
               lr=args.lr)
    feats = {k: v for k, v in (("route_points", args.route_points), ("route_stride", args.route_stride)) if v is not None}
    model = dataclasses.replace(p.model, route_in_encoder=True) if args.route_encoder else p.model
    model = dataclasses.replace(model, ego_route_frame=True) if args.ego_route_frame else model
    model = dataclasses.replace(model, ego_adapter=args.ego_adapter) if args.ego_adapter else model
    model = dataclasses.replace(model, ego_logit_adapter=args.ego_logit_adapter) if args.ego_logit_adapter else model
    return dataclasses.replace(p, model=model, features=dataclasses.replace(p.features, **feats))


def main(args: argparse.Namespace) -> int:
    set_torch_threads(args.threads)  # before torch loads (OMP_WAIT_POLICY: see there)
    # lazy: these import torch, which must load after set_torch_threads
    from planner_service.model.checkpoint import CheckpointError
    from planner_service.train import resume_preset, train

    try:
        if args.resume:
            given = [k for k in RUN_SETTINGS if getattr(args, k) not in (None, False)]
            if given:
                raise UserError(f"--resume takes the run's settings from {args.resume}; drop --"
                                + ", --".join(g.replace("_", "-") for g in given))
            if args.out and args.out.resolve() != args.resume.resolve():
                raise UserError("--resume writes the checkpoint it continues: drop --out")
            p, preset_name, old = resume_preset(args.resume, args.epochs)
            data, out, max_samples = args.data or Path(old["data"]["dir"]), args.resume, old["data"].get("max_samples")
            if old.get("epochs_done", 0) >= p.train.epochs and not old["progress"]["step"]:
                print(f"{out}: all {p.train.epochs} epochs done; pass --epochs N (> {p.train.epochs}) to train on")
                return 0
        else:
            if args.data is None or args.out is None:
                raise UserError("--data and --out are required (or --resume CKPT)")
            p, preset_name = _new_preset(args), args.preset or "cpu"
            data, out, max_samples = args.data, args.out, args.max_samples
        if args.save_every < 0:
            raise UserError("--save-every must be >= 0 (0: only at epoch ends)")
        if args.chunks < 0:
            raise UserError("--chunks must be >= 0 (0: as many as --threads)")
    except (ValueError, CheckpointError) as e:
        raise UserError(str(e)) from None
    t0 = time.time()
    try:
        meta = train(data, out, p, preset_name, max_samples=max_samples, store_dir=args.store,
                     progress=not args.no_progress, val_batches=args.val_batches, resume=bool(args.resume),
                     save_every=args.save_every, init=args.init, bucket=not args.no_bucket, new_data=args.new_data,
                     chunks=args.chunks or max(args.threads, 1), threads=max(args.threads, 1),
                     ego_target=args.ego_target or "logged", train_only=args.train_only or "all",
                     extra_meta={"command": "p2dbm train " + " ".join(_argv(args))})
    except (DataError, CheckpointError) as e:
        raise UserError(str(e)) from None
    f = meta["final"]
    print(f"wrote {out} ({meta['params']:,} params, {meta['epochs_done']} epochs, {time.time() - t0:.0f} s): "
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
