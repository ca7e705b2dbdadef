"""Training throughput (samples/s) of the cpu and paper presets on this machine.

    python benchmarks/bench_train.py [--data DIR] [--threads 2] [--steps 10]

Without --data it uses synthetic scenes (tests/synthetic.py). Prints p50 / p90 step time and
samples/s per preset (forward + backward + AdamW step, batch of the preset)."""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", type=Path, help="collection dir (default: synthetic)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--presets", default="cpu,paper")
    args = ap.parse_args()
    import torch

    from planner_service.data.store import Store, ensure_store
    from planner_service.model.config import preset
    from planner_service.model.features import to_tensors
    from planner_service.model.network import P2DBM, count_parameters, decay_groups
    from planner_service.train import forward_loss

    torch.set_num_threads(args.threads)
    data = args.data
    if data is None:
        from tests.synthetic import write_collection

        data = write_collection(Path(tempfile.mkdtemp()) / "syn", range(0, 30), range(100, 102), n_scenes=20)
    for name in args.presets.split(","):
        p = preset(name)
        store = Store(ensure_store(data, p.features, progress=False), "train")
        model = P2DBM(p.model, p.features).train()
        opt = torch.optim.AdamW(decay_groups(model, 0.1), lr=1e-4)
        rng = np.random.default_rng(0)
        bs = p.train.batch_size
        times, n_veh = [], []
        for i in range(args.steps + 2):
            b = to_tensors(store.batch(rng.choice(len(store), size=min(bs, len(store)), replace=False)))
            t = time.perf_counter()
            _, (l, _) = forward_loss(model, b, 0.01)
            opt.zero_grad()
            l.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            if i >= 2:  # warm-up
                times.append(time.perf_counter() - t)
                n_veh.append(int(b["veh_mask"].sum(1).float().mean()))
        t50, t90 = np.percentile(times, 50), np.percentile(times, 90)
        print(f"{name}: {count_parameters(model):,} params, batch {bs}, {args.threads} threads, "
              f"~{np.mean(n_veh):.0f} vehicles/scene: step p50 {t50 * 1e3:.0f} ms, p90 {t90 * 1e3:.0f} ms, "
              f"{bs / t50:.0f} samples/s")


if __name__ == "__main__":
    main()
