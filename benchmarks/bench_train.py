"""Training throughput (samples/s) of the cpu and paper presets on this machine.

    python benchmarks/bench_train.py [--data DIR | --store DIR] [--threads 2] [--steps 10]
        [--configs padded,before,after] [--no-trim] [--presets cpu]

One optimiser step = forward + backward + clipping + AdamW on a batch of the preset's size,
the same `planner_service.train.batch_grads` the training loop runs. Every configuration
starts from the same weights and sees the same batches, and the configurations take turns
(`--rounds`), so the ratios printed at the end compare them in the same process on the same
data under the same load. Configurations:

  padded  random batches, no trimming (every block at the store's caps), one pass per batch
  before  the training loop before issue 8's work: batches of similar scene size (`--batching`
          bucket), trimmed to the batch's longest block, one pass of `--threads` torch threads,
          the decoder's keys and values in one gather
  after   the same batches, keys and values gathered apart for the backward (`train_path`
          "split"), each batch cut into
          `--threads` chunks of similar size, each trimmed, on as many Python threads of one
          torch thread each (`p2dbm train`'s default)
  random  `after` on random batches (what batching by scene size adds)
  serial  `after`'s chunks one after the other on `--threads` torch threads

`--no-trim` turns trimming off in every configuration. Without --data or --store it uses
synthetic scenes (fixtures/scenes.py); `--data DIR` uses DIR's existing store that has a
training split (the one `p2dbm dataset` built; `--route-points/--route-stride` choose among
several) or builds the preset's. Prints per configuration the step p50 / p90 and samples/s at
the p50 step (batch / p50 step time), then every configuration's ratio to the first."""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

CONFIGS = {
    "padded": dict(bucket=False, trim=False, chunks=1, python_threads=1, path="gather"),
    "before": dict(bucket=True, trim=True, chunks=1, python_threads=1, path="gather"),
    "after": dict(bucket=True, trim=True, chunks=None, python_threads=None, path="split"),
    "random": dict(bucket=False, trim=True, chunks=None, python_threads=None, path="split"),
    "serial": dict(bucket=True, trim=True, chunks=None, python_threads=1, path="split"),
}
"""A name may take overrides: `after/path=dense/chunks=4` (path: gather, split, dense)."""


def parse_config(spec: str) -> dict:
    name, *over = spec.split("/")
    if name not in CONFIGS:
        raise SystemExit(f"unknown configuration {name!r}; valid: {', '.join(CONFIGS)}")
    cfg = dict(CONFIGS[name])
    for o in over:
        k, v = o.split("=")
        if k not in cfg:
            raise SystemExit(f"{spec}: no setting {k!r}; valid: {', '.join(cfg)}")
        cfg[k] = v if k == "path" else int(v)
    return cfg


def find_store(data: Path, route_points: int | None, route_stride: int | None) -> Path | None:
    """An existing store of collection `data` with a training split (matching the given route
    options), newest first; None if there is none."""
    found = []
    for meta in sorted(Path(data).glob("samples-*/meta.json"), key=lambda p: -p.stat().st_mtime):
        m = json.loads(meta.read_text())
        f = m.get("features", {})
        if "train" not in m.get("counts", {}):
            continue
        if route_points is not None and f.get("route_points") != route_points:
            continue
        if route_stride is not None and f.get("route_stride") != route_stride:
            continue
        found.append(meta.parent)
    return found[0] if found else None


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", type=Path, help="collection dir (default: synthetic)")
    ap.add_argument("--store", type=Path, help="an existing sample store (its feature config is used)")
    ap.add_argument("--route-points", type=int, help="with --data: the store with this many route tokens")
    ap.add_argument("--route-stride", type=int, help="with --data: the store with this route stride")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=10, help="timed steps per configuration and round")
    ap.add_argument("--rounds", type=int, default=2, help="the configurations take turns this many times")
    ap.add_argument("--warmup", type=int, default=2, help="untimed steps per configuration before the first round")
    ap.add_argument("--presets", default="cpu")
    ap.add_argument("--configs", default="before,after", help=f"comma-separated, first = reference: {', '.join(CONFIGS)}")
    ap.add_argument("--batching", default=None, help=argparse.SUPPRESS)  # the old switch: random,bucket
    ap.add_argument("--no-trim", action="store_true", help="no trimming of padding in any configuration")
    ap.add_argument("--curve", type=int, metavar="STEPS",
                    help="instead of timing: train each configuration STEPS steps from the same seed on the same "
                         "batches (the preset's AdamW, lr and clipping, cosine over STEPS) and write the losses")
    ap.add_argument("--curve-out", type=Path, default=Path("results/speed/training_curve.csv"),
                    help="with --curve: CSV of the per-step losses (a PNG beside it)")
    args = ap.parse_args()
    from planner_service.planners import set_torch_threads

    set_torch_threads(args.threads)  # as `p2dbm train`: before torch loads (OMP_WAIT_POLICY)
    import torch

    from planner_service.data.store import Store, ensure_store
    from planner_service.model import attention
    from planner_service.model.config import FeatureConfig, preset
    from planner_service.model.network import P2DBM, count_parameters, decay_groups
    from planner_service.train import batch_grads, epoch_batches

    torch.set_num_threads(args.threads)
    configs = args.configs.split(",")
    if args.batching:  # old command lines: --batching random,bucket
        configs = ["before/bucket=0" if b == "random" else "before" for b in args.batching.split(",")]
    specs = {c: parse_config(c) for c in configs}
    data, store_dir = args.data, args.store
    if data is None and store_dir is None:
        from fixtures.scenes import write_collection

        data = write_collection(Path(tempfile.mkdtemp()) / "syn", range(0, 30), range(100, 102), n_scenes=20)
    elif store_dir is None and (data / "manifest.json").is_file():
        store_dir = find_store(data, args.route_points, args.route_stride)
    for name in args.presets.split(","):
        p = preset(name)
        if store_dir is None:
            feats = {k: v for k, v in (("route_points", args.route_points), ("route_stride", args.route_stride)) if v}
            store_dir = ensure_store(data, dataclasses.replace(FeatureConfig(), **feats), progress=False)
        store = Store(store_dir, "train")
        p = dataclasses.replace(p, features=store.features)
        n_veh = np.asarray(store.fields["veh_mask"]).sum(1)
        bs = p.train.batch_size
        print(f"{name}: store {store_dir} ({len(store)} samples, {n_veh.mean():.1f} vehicles/scene, route "
              f"{store.features.route_points} tokens), batch {bs}, {args.threads} threads, "
              + (f"loss curve of {args.curve} steps" if args.curve else
                 f"{args.steps} steps x {args.rounds} rounds per configuration")
              + (", no trimming" if args.no_trim else ""))
        if args.curve:
            curve(store, p, configs, specs, args)
            continue
        runs = {}
        for c in configs:
            cfg = dict(specs[c])
            cfg["chunks"] = cfg["chunks"] or args.threads
            cfg["python_threads"] = cfg["python_threads"] or args.threads
            cfg["trim"] = cfg["trim"] and not args.no_trim
            torch.manual_seed(0)
            model = P2DBM(p.model, p.features).train()
            opt = torch.optim.AdamW(decay_groups(model, 0.1), lr=1e-4)
            rng = np.random.default_rng(0)
            batches = epoch_batches(rng.permutation(len(store)), n_veh, bs, rng, cfg["bucket"])
            runs[c] = dict(cfg=cfg, model=model, opt=opt, batches=batches, next=0, times=[], veh=[])

        def step(r: dict, timed: bool) -> None:
            cfg = r["cfg"]
            idx = r["batches"][r["next"] % len(r["batches"])]
            r["next"] += 1
            raw = store.batch(idx)
            attention.RelPoseCrossAttention.train_path = cfg["path"]
            t = time.perf_counter()
            r["opt"].zero_grad(set_to_none=True)
            batch_grads(r["model"], raw, 0.01, cfg["chunks"], cfg["python_threads"], cfg["trim"])
            torch.nn.utils.clip_grad_norm_(r["model"].parameters(), 1.0)
            r["opt"].step()
            if timed:
                r["times"].append((time.perf_counter() - t, len(idx)))
                r["veh"].append(raw["veh_mask"].sum(1).max())

        for r in runs.values():
            for _ in range(args.warmup):
                step(r, False)
        for _ in range(args.rounds):
            for r in runs.values():
                for _ in range(args.steps):
                    step(r, True)
        attention.RelPoseCrossAttention.train_path = "dense"
        p50s = {}
        for c, r in runs.items():
            t = np.array([x[0] for x in r["times"]])
            t50, t90 = np.percentile(t, 50), np.percentile(t, 90)
            p50s[c] = bs / t50
            cfg = r["cfg"]
            print(f"  {c:7s} ({'bucket' if cfg['bucket'] else 'random'} batches, {'trimmed' if cfg['trim'] else 'padded'}, "
                  f"{cfg['chunks']} chunk(s) on {cfg['python_threads']} Python thread(s), "
                  f"decoder attention: {cfg['path']}; {count_parameters(r['model']):,} params; "
                  f"widest scene of a batch ~{np.mean(r['veh']):.0f} vehicles): step p50 {t50 * 1e3:.0f} ms, "
                  f"p90 {t90 * 1e3:.0f} ms, **{bs / t50:.0f} samples/s** at p50")
        ref = configs[0]
        for c in configs[1:]:
            print(f"  {c} / {ref}: x{p50s[c] / p50s[ref]:.2f} samples/s (p50, same process, same batches)")
        store_dir = args.store if args.store else (None if args.data is None else store_dir)


def curve(store, p, configs: list[str], specs: dict, args) -> None:
    """Loss per step of every configuration trained from the same seed on the same batches."""
    import math

    import torch

    from planner_service.model import attention
    from planner_service.model.network import P2DBM, decay_groups
    from planner_service.train import batch_grads, epoch_batches

    tc, n_veh = p.train, np.asarray(store.fields["veh_mask"]).sum(1)
    losses = {}
    for c in configs:
        cfg = dict(specs[c])
        chunks, threads = cfg["chunks"] or args.threads, cfg["python_threads"] or args.threads
        attention.RelPoseCrossAttention.train_path = cfg["path"]
        torch.manual_seed(tc.seed)
        rng = np.random.default_rng(tc.seed)
        model = P2DBM(p.model, p.features).train()
        opt = torch.optim.AdamW(decay_groups(model, tc.weight_decay), lr=tc.lr, betas=tc.betas)
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 0.5 * (1 + math.cos(math.pi * min(s, args.curve) / args.curve)))
        batches = epoch_batches(rng.permutation(len(store)), n_veh, tc.batch_size, rng, cfg["bucket"])
        out, t0 = [], time.time()
        for i in range(args.curve):
            opt.zero_grad(set_to_none=True)
            l, _ = batch_grads(model, store.batch(batches[i % len(batches)]), tc.kl_weight, chunks, threads,
                               cfg["trim"] and not args.no_trim)
            torch.nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip)
            opt.step()
            sched.step()
            out.append(float(l))
        losses[c] = out
        print(f"  {c}: {args.curve} steps in {time.time() - t0:.0f} s, loss first 10 {np.mean(out[:10]):.4f}, "
              f"last 20 {np.mean(out[-20:]):.4f}", flush=True)
    attention.RelPoseCrossAttention.train_path = "split"
    ref = configs[0]
    for c in configs[1:]:
        d = np.array(losses[c]) - np.array(losses[ref])
        print(f"  {c} - {ref}: per step mean {d.mean():+.4f}, max |diff| {np.abs(d).max():.4f}, "
              f"last 20 steps {np.mean(losses[c][-20:]) - np.mean(losses[ref][-20:]):+.4f}")
    out_csv = args.curve_out
    out_csv.parent.mkdir(parents=True, exist_ok=True)
    with open(out_csv, "w") as f:
        f.write("step," + ",".join(f"loss_{c.replace('/', '_').replace('=', '')}" for c in configs) + "\n")
        for i in range(args.curve):
            f.write(f"{i + 1}," + ",".join(f"{losses[c][i]:.6f}" for c in configs) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.6))
    for c in configs:
        ax.plot(range(1, args.curve + 1), losses[c], label=c, lw=1)
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("training loss (batch)")
    ax.set_title(f"{args.presets} preset, batch {tc.batch_size}, same seed and batches")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out_csv.with_suffix(".png"), dpi=90)
    print(f"  wrote {out_csv} and {out_csv.with_suffix('.png')}")


if __name__ == "__main__":
    main()
