"""`p2dbm forecast-eval`: minADE / minFDE of a checkpoint at K = 8 and K = 1 beside a
constant-velocity baseline on a split of a collection, as a markdown table."""
from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--data", type=Path, required=True, help="collection dir (output of p2dbm collect)")
    p.add_argument("--split", default="val", choices=("val", "train"))
    p.add_argument("--store", type=Path, help="sample store dir (default DATA/samples-<hash>)")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--samples", type=int, default=8, help="cvae: latents drawn from the prior (default 8)")
    p.add_argument("--threads", type=int, default=2)


def evaluate(model, store, batch_size: int, samples: int) -> dict[str, dict[str, float]]:
    import torch

    from planner_service.model.features import to_tensors
    from planner_service.model.loss import constant_velocity, metric_sums

    acc: dict[str, dict[str, list[float]]] = {"model": {}, "cv": {}}
    with torch.no_grad():
        for raw in store.batches(batch_size):
            b = to_tensors(raw)
            pred = model(b, num_samples=samples)
            cv = constant_velocity(b["veh"], model.cfg.horizon, model.fc.step_s)
            for name, mean, logits in (("model", pred.mean, pred.logits), ("cv", cv, cv[..., 0, 0])):
                for k, (s, n) in metric_sums(mean, logits, b["fut"], b["fut_mask"], b["veh_mask"], model.fc.scale_m).items():
                    a = acc[name].setdefault(k, [0.0, 0.0])
                    a[0], a[1] = a[0] + s, a[1] + n
    return {name: {k: s / max(n, 1.0) for k, (s, n) in d.items()} for name, d in acc.items()}


def table(res: dict[str, dict[str, float]], label: str, k: int) -> str:
    rows = [f"| model | minADE@{k} (m) | minFDE@{k} (m) | ADE@1 (m) | FDE@1 (m) | ego minFDE@{k} (m) |",
            "|---|---|---|---|---|---|"]
    for name, r in ((label, res["model"]), ("constant velocity", res["cv"])):
        rows.append(f"| {name} | {r['minADE']:.2f} | {r['minFDE']:.2f} | {r['ADE_ml']:.2f} | {r['FDE_ml']:.2f} | {r['ego_minFDE']:.2f} |")
    gain = 1 - res["model"]["minFDE"] / max(res["cv"]["minFDE"], 1e-9)
    rows.append(f"\nminFDE@{k}: {100 * gain:.0f} % below constant velocity.")
    return "\n".join(rows)


def main(args: argparse.Namespace) -> int:
    from planner_service.cli import UserError
    import torch

    from planner_service.data.episodes import DataError
    from planner_service.data.store import Store, ensure_store
    from planner_service.model import checkpoint

    torch.set_num_threads(args.threads)
    try:
        model, meta = checkpoint.load(args.checkpoint)
        store = Store(ensure_store(args.data, model.fc, args.store), args.split)
    except (checkpoint.CheckpointError, DataError) as e:
        raise UserError(str(e)) from None
    k = model.cfg.modes if model.cfg.variant != "cvae" else args.samples
    res = evaluate(model, store, args.batch_size, args.samples)
    label = f"{meta.get('variant', model.cfg.variant)} ({args.checkpoint.name})"
    print(f"{args.split} split of {args.data}: {len(store)} samples\n")
    print(table(res, label, k))
    return 0
