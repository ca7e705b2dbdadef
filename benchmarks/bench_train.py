"""Training throughput (samples/s) of the cpu and paper presets on this machine.

    python benchmarks/bench_train.py [--data DIR | --store DIR] [--threads 2] [--steps 10]

Without --data it uses synthetic scenes (tests/synthetic.py). Prints p50 / p90 step time and
samples/s per preset and batching (forward + backward + AdamW step, batch of the preset), for
random batches and for the training loop's batches of similar scene size (`--batching`)."""
from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", type=Path, help="collection dir (default: synthetic)")
    ap.add_argument("--store", type=Path, help="an existing sample store (its feature config is used)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--presets", default="cpu,paper")
    ap.add_argument("--batching", default="random,bucket",
                    help="random batches and/or the training loop's batches of similar scene size")
    args = ap.parse_args()
    from planner_service.planners import set_torch_threads

    set_torch_threads(args.threads)  # as `p2dbm train`: before torch loads (OMP_WAIT_POLICY)
    import torch

    from planner_service.data.store import Store, ensure_store
    from planner_service.model.config import preset
    from planner_service.model.features import to_tensors
    from planner_service.model.network import P2DBM, count_parameters, decay_groups
    from planner_service.train import epoch_batches, forward_loss

    torch.set_num_threads(args.threads)
    data = args.data
    if data is None and args.store is None:
        from tests.synthetic import write_collection

        data = write_collection(Path(tempfile.mkdtemp()) / "syn", range(0, 30), range(100, 102), n_scenes=20)
    for name in args.presets.split(","):
        p = preset(name)
        store = Store(args.store or ensure_store(data, p.features, progress=False), "train")
        p = dataclasses.replace(p, features=store.features)
        n_veh = np.asarray(store.fields["veh_mask"]).sum(1)
        bs = p.train.batch_size
        for batching in args.batching.split(","):
            torch.manual_seed(0)
            model = P2DBM(p.model, p.features).train()
            opt = torch.optim.AdamW(decay_groups(model, 0.1), lr=1e-4)
            rng = np.random.default_rng(0)
            batches = epoch_batches(rng.permutation(len(store)), n_veh, bs, rng, batching == "bucket")
            times, n_veh_b, n_samples = [], [], []
            for i in range(min(args.steps + 2, len(batches))):
                b = to_tensors(store.batch(batches[i]))
                t = time.perf_counter()
                _, (l, _) = forward_loss(model, b, 0.01)
                opt.zero_grad()
                l.backward()
                torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
                opt.step()
                if i >= 2:  # warm-up
                    times.append(time.perf_counter() - t)
                    n_veh_b.append(int(b["veh_mask"].sum(1).float().mean()))
                    n_samples.append(len(batches[i]))
            t50, t90 = np.percentile(times, 50), np.percentile(times, 90)
            print(f"{name} ({batching} batches): {count_parameters(model):,} params, batch {bs}, {args.threads} threads, "
                  f"~{np.mean(n_veh_b):.0f} vehicles/scene: step p50 {t50 * 1e3:.0f} ms, p90 {t90 * 1e3:.0f} ms, "
                  f"{sum(n_samples) / sum(times):.0f} samples/s (total samples / total step time)")


if __name__ == "__main__":
    main()
