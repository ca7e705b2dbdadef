"""`p2dbm forecast-eval`: minADE / minFDE of a checkpoint at K = 8 and K = 1 (and the ego's
minFDE@K) beside a constant-velocity baseline on a split of a collection, as a markdown table;
then, per scenario, how well the ego's modes follow the ego's route: the share of scenes in
which at least one ego mode, and the most likely one, stays within 1 m of the route at every
step of the horizon (next to the logged future of the demonstrator and constant velocity)."""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from planner_service.data.episodes import DataError, episode_files, futures, read_episode
from planner_service.data.store import Store, ensure_store
from planner_service.errors import UserError
from planner_service.model import checkpoint
from planner_service.model.features import featurize_scene, to_tensors
from planner_service.model.loss import constant_velocity, metric_sums


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--data", type=Path, required=True, help="collection dir (output of p2dbm collect)")
    p.add_argument("--split", default="val", choices=("val", "train"))
    p.add_argument("--store", type=Path, help="sample store dir (default DATA/samples-<hash>)")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--samples", type=int, default=8, help="cvae: latents drawn from the prior (default 8)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--route-tol-m", type=float, default=1.0, help="route-following tolerance (default 1 m)")
    p.add_argument("--no-route", action="store_true", help="skip the per-scenario route-following table")


def evaluate(model, store, batch_size: int, samples: int) -> dict[str, dict[str, float]]:
    acc: dict[str, dict[str, list[float]]] = {"model": {}, "cv": {}}
    with torch.no_grad():
        for raw in store.batches(batch_size):
            b = to_tensors(raw)
            pred = model(b, num_samples=samples)
            cv = constant_velocity(b["veh"], model.fc.horizon, model.fc.step_s)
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


def route_distance_m(xy_m: np.ndarray, route_m: np.ndarray) -> np.ndarray:
    """Distance of points xy [..., 2] to the polyline route [Q, 2] (same frame, metres)."""
    if len(route_m) == 1:
        return np.linalg.norm(xy_m - route_m[0], axis=-1)
    a, b = route_m[:-1], route_m[1:]  # segments [Q-1, 2]
    ab = b - a
    t = ((xy_m[..., None, :] - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-9)
    proj = a + np.clip(t, 0.0, 1.0)[..., None] * ab
    return np.linalg.norm(xy_m[..., None, :] - proj, axis=-1).min(-1)


def route_following(model, data_dir: Path, split: str, batch_size: int, samples: int, tol_m: float) -> dict:
    """Per scenario (variants under their benchmark name) over scenes whose ego has its whole
    future: counts of scenes where any ego mode / the most likely ego mode / the logged future /
    constant velocity stays within tol_m of the scene's route at all H steps."""
    fc, H = model.fc, model.fc.horizon
    acc: dict[str, np.ndarray] = {}
    pending: list[tuple[str, dict, np.ndarray]] = []

    def flush() -> None:
        feats = {k: np.stack([f[k] for _, f, _ in pending]) for k in pending[0][1]}
        with torch.no_grad():
            pred = model(to_tensors(feats), num_samples=samples)
        ego = pred.mean[:, 0, :, :, :2].numpy() * fc.scale_m  # [B, K, H, 2], ego frame = scene frame
        ml = pred.logits[:, 0].argmax(-1).numpy()
        for b, (name, f, route) in enumerate(pending):
            d = route_distance_m(ego[b], route).max(-1)  # [K]: worst step of each mode
            truth = route_distance_m(f["fut"][0, :, :2] * fc.scale_m, route).max()
            v = f["veh"][0, 3] * fc.scale_m
            cv = np.stack([v * fc.step_s * np.arange(1, H + 1), np.zeros(H)], -1)
            row = np.array([1.0, d.min() <= tol_m, d[ml[b]] <= tol_m, truth <= tol_m,
                            route_distance_m(cv, route).max() <= tol_m])
            acc[name] = acc.get(name, 0) + row
        pending.clear()

    for path in episode_files(data_dir, split):
        scenes = read_episode(path)
        for i, sc in enumerate(scenes):
            if sc.route_mask.sum() < 2:
                continue
            f = featurize_scene(sc, fc)
            f["fut"], f["fut_mask"] = futures(scenes, i, f["veh_ids"], fc)
            if not f["fut_mask"][0].all():
                continue
            pending.append((sc.scenario.split("@")[0], f, sc.route[sc.route_mask, :2].astype(np.float64)))
            if len(pending) == batch_size:
                flush()
    if pending:
        flush()
    return acc


def route_table(acc: dict, tol_m: float) -> str:
    rows = [f"| scenario | scenes | any ego mode within {tol_m:g} m | most likely ego mode | logged future | "
            "constant velocity |", "|---|---:|---:|---:|---:|---:|"]
    total = sum(acc.values()) if acc else np.zeros(5)
    for name, a in sorted(acc.items()) + [("**all**", total)]:
        n = max(a[0], 1.0)
        rows.append(f"| {name} | {int(a[0])} | " + " | ".join(f"{100 * a[j] / n:.0f} %" for j in range(1, 5)) + " |")
    return "\n".join(rows)


def main(args: argparse.Namespace) -> int:
    torch.set_num_threads(args.threads)
    try:
        model, meta = checkpoint.load(args.checkpoint)
        store = Store(ensure_store(args.data, model.fc, args.store, splits=(args.split,)), args.split)
    except (checkpoint.CheckpointError, DataError) as e:
        raise UserError(str(e)) from None
    k = model.cfg.modes if model.cfg.variant != "cvae" else args.samples
    res = evaluate(model, store, args.batch_size, args.samples)
    label = f"{meta.get('variant', model.cfg.variant)} ({args.checkpoint.name})"
    print(f"{args.split} split of {args.data}: {len(store)} samples\n")
    print(table(res, label, k))
    if not args.no_route:
        acc = route_following(model, args.data, args.split, args.batch_size, args.samples, args.route_tol_m)
        print(f"\nEgo route following (scenes with the ego's whole {model.fc.horizon * model.fc.step_s:g} s future; "
              f"a trajectory counts if every step is within {args.route_tol_m:g} m of the route):\n")
        print(route_table(acc, args.route_tol_m))
    return 0
